"""Rollouts of rally balls (training.strategy.rally_rollouts) and the version-2 rollout table."""
import json

import numpy as np
import pytest
import torch

from core.cli import run_main
from data_schemas.skills import SKILL_REGISTRY
from world import humanoid
from world.env import EnvConfig
from world.obs import O_LAYOUT
from training.strategy import physics, rally_rollouts, rollout_table, stroke_model

ENV = EnvConfig(num_envs=2, nthread=1, launch_pool=8, seed=5)
K = len(SKILL_REGISTRY)


class HoldController:
    """Keeps the default pose: never reaches the ball."""

    def reset(self, ids):
        pass

    def act(self, obs, skill, target_xy, deterministic=True):
        return torch.tensor(humanoid.DEFAULT_POSE, dtype=torch.float32).repeat(obs.s.shape[0], 1)


def test_feeder_drives_on_the_contact_side_and_explores_its_share():
    o = np.zeros((4000, 18))
    o[:, O_LAYOUT["ball_pos"].start + 1] = np.where(np.arange(4000) % 2, 0.3, -0.3)    # contact y, own frame
    c = rally_rollouts.Feeder(explore=0.0).act(o, np.random.default_rng(0))
    skill = np.argmax(c[:, :K], 1)
    names = np.array(SKILL_REGISTRY.names)[skill]
    assert set(names[::2]) == {"forehand_drive"} and set(names[1::2]) == {"backhand_drive"}
    assert np.all((c[:, K] >= 0.5) & (c[:, K] <= 1.0)) and abs(np.std(c[:, K + 1]) - 0.2) < 0.02
    c = rally_rollouts.Feeder(explore=0.4).act(o, np.random.default_rng(0))
    drive = np.isin(np.argmax(c[:, :K], 1), [SKILL_REGISTRY.index_of("forehand_drive"),
                                              SKILL_REGISTRY.index_of("backhand_drive")])
    # a random command is a drive in 2 of 5 cases: 0.6 + 0.4 * 0.4 = 0.76 drives
    assert abs(drive.mean() - 0.76) < 0.03
    with pytest.raises(ValueError, match="explore 1.5"):
        rally_rollouts.Feeder(explore=1.5)


def test_feeder_explores_only_the_named_skills():
    o = np.zeros((4000, 18))
    o[:, O_LAYOUT["ball_pos"].start + 1] = np.where(np.arange(4000) % 2, 0.3, -0.3)
    few = ["forehand_push", "forehand_smash", "backhand_push"]
    c = rally_rollouts.Feeder(explore=0.5, explore_skills=few).act(o, np.random.default_rng(1))
    assert np.allclose(c[:, :K].sum(1), 1.0)
    names = np.array(SKILL_REGISTRY.names)[np.argmax(c[:, :K], 1)]
    drive = np.isin(names, ["forehand_drive", "backhand_drive"])
    assert abs(drive.mean() - 0.5) < 0.03            # the drives are only the feeder's own half
    for s in few:                                      # the explored half, a third each
        assert abs((names == s).mean() - 0.5 / 3) < 0.03
    assert np.all(np.abs(c[~drive, K + 1]) <= 0.7625)  # random op's targets, on the table
    with pytest.raises(ValueError, match="not skills"):
        rally_rollouts.Feeder(explore=0.5, explore_skills=["lob"])


def _records():
    """Two points: point 0 strokes success, success, miss; point 1 a net ball."""
    c = np.zeros((4, K + 2))
    c[np.arange(4), [0, 3, 1, 2]] = 1
    c[:, K:] = [[0.7, 0.1], [0.8, -0.2], [0.5, 0.0], [2.0, 0.0]]     # the last one clipped onto the table
    return {"rally": np.array([0, 0, 0, 1]), "player": np.array([1, 0, 1, 0]), "stroke": np.array([0, 1, 2, 0]),
            "o": np.zeros((4, 18)), "c": c,
            "outcome": np.array([stroke_model.SUCCESS, stroke_model.SUCCESS, stroke_model.MISS, stroke_model.NET]),
            "ball_in": np.arange(36.0).reshape(4, 9), "landing": np.ones((4, 2)), "speed": np.full(4, 5.0),
            "topspin": np.full(4, 20.0)}


def test_table_from_records_marks_the_source_and_whether_the_next_player_returned():
    table = rally_rollouts.table_from_records(_records())
    assert table["source"].tolist() == [rollout_table.LAUNCHED, rollout_table.RALLY, rollout_table.RALLY,
                                        rollout_table.LAUNCHED]
    assert table["next_returned"].tolist() == [1, 0, -1, -1]
    assert table["skill"].tolist() == [0, 3, 1, 2] and table["target"][3, 0] == pytest.approx(1.37 - 0.02)
    assert np.isnan(table["speed"][2:]).all() and np.isnan(table["landing"][2:]).all()
    np.testing.assert_array_equal(table["vel"][1], np.arange(12.0, 15.0))
    capped = dict(_records(), capped=np.array([False, False, True, False]))   # point 0's third stroke: the time cap
    table, player = rally_rollouts.table_from_records(capped, with_player=True)
    assert table["next_returned"].tolist() == [1, -1, -1] and table["skill"].tolist() == [0, 3, 2]
    assert player.tolist() == [1, 0, 0]
    unknown = _records()
    unknown["ball_in"][1, 4] = np.nan      # a ball never measured: no features, not a row
    table = rally_rollouts.table_from_records(unknown)
    assert table["skill"].tolist() == [0, 1, 2] and np.isfinite(table["vel"]).all()


def test_collection_with_still_players_is_seeded_and_validated(tmp_path):
    """Players that never move miss every launched ball: one row per point, each a
    launched miss with the ball's closest approach in the striker's own frame."""
    def once(seed):
        return rally_rollouts.collect((HoldController(), HoldController()), 3, np.random.default_rng(seed), ENV,
                                      max_time=2.5)

    table = once(4)
    assert len(table["skill"]) == 3 and set(table) == set(rollout_table.COLUMNS)
    assert (table["outcome"] == stroke_model.MISS).all() and (table["source"] == rollout_table.LAUNCHED).all()
    assert (table["next_returned"] == -1).all()
    assert np.isfinite(table["pos"]).all() and (table["pos"][:, 0] < 0).all()      # own frame: x < 0 for both sides
    again = once(4)
    for k in rollout_table.COLUMNS:
        np.testing.assert_array_equal(table[k], again[k])
    assert not np.array_equal(once(5)["target"], table["target"])
    path = rollout_table.save(tmp_path / "r.npz", table, {"players": "hold", "skills": list(SKILL_REGISTRY.names)})
    got, meta = rollout_table.load(path)
    assert meta["version"] == 2 and meta["strokes"] == 3
    np.testing.assert_array_equal(got["next_returned"], table["next_returned"])


def test_interception_players_return_balls_and_the_table_says_which():
    """A few strokes of the real players: the tracked records agree with the match's rounds."""
    game = physics.PhysicsMatch(physics.make_players("interception"), ENV, max_time=3.0, track_balls=True)
    feeder = rally_rollouts.Feeder(explore=0.0)
    res = game.play((feeder, feeder), 2, np.random.default_rng(3))
    table = rally_rollouts.table_from_records(res.records)
    ok = table["outcome"] == stroke_model.SUCCESS
    assert ok.sum() == res.returns.sum() >= 1
    assert np.isfinite(table["landing"][ok]).all() and (table["landing"][ok, 0] > 0).all()
    assert np.all((table["speed"][ok] > 1) & (table["speed"][ok] < 20))
    assert (table["pos"][:, 0] < 0).all()
    assert (table["source"] == rollout_table.RALLY).sum() == len(ok) - 2


def _v2(n=30):
    rng = np.random.default_rng(0)
    outcome = np.where(np.arange(n) % 2, stroke_model.SUCCESS, stroke_model.OUT)
    ok = outcome == stroke_model.SUCCESS
    return {"pos": rng.normal(size=(n, 3)), "vel": rng.normal(size=(n, 3)), "spin": rng.normal(size=(n, 3)),
            "skill": np.arange(n) % K, "target": rng.uniform(0, 1.3, (n, 2)), "outcome": outcome,
            "landing": np.where(ok[:, None], np.full((n, 2), 0.5), np.nan), "speed": np.where(ok, 5.0, np.nan),
            "topspin": np.where(ok, 1.0, np.nan), "source": np.arange(n) % 2,
            "next_returned": np.where(ok, np.arange(n) % 4 == 1, -1).astype(int)}


@pytest.mark.parametrize("change, message", [
    (lambda t: t.pop("source"), "missing column"),
    (lambda t: t["source"].__setitem__(0, 2), "a source is not"),
    (lambda t: t["next_returned"].__setitem__(1, 3), "next_returned not"),
    (lambda t: t["next_returned"].__setitem__(0, 1), "did not land"),
])
def test_bad_version_2_tables_are_refused_in_one_line(tmp_path, change, message):
    table = _v2()
    change(table)
    head = {"kind": "stroke_rollouts", "version": 2, "strokes": 30, "players": "interception",
            "skills": list(SKILL_REGISTRY.names)}
    np.savez(tmp_path / "bad.npz", meta=np.array(json.dumps(head)), **table)
    with pytest.raises(ValueError, match=message) as err:
        rollout_table.load(tmp_path / "bad.npz")
    assert "bad.npz" in str(err.value) and "\n" not in str(err.value)


def test_version_1_tables_load_as_launched_balls_and_merge(tmp_path):
    v1 = {k: v for k, v in _v2().items() if k not in ("source", "next_returned")}
    head = {"kind": "stroke_rollouts", "version": 1, "strokes": 30, "players": "interception",
            "skills": list(SKILL_REGISTRY.names)}
    np.savez(tmp_path / "v1.npz", meta=np.array(json.dumps(head)), **v1)
    got, meta = rollout_table.load(tmp_path / "v1.npz")
    assert meta["version"] == 1 and (got["source"] == rollout_table.LAUNCHED).all() and (got["next_returned"] == -1).all()
    both = rollout_table.concatenate([got, _v2()])
    assert len(both["skill"]) == 60 and both["source"][30:].tolist() == (np.arange(30) % 2).tolist()
    head["version"] = 3
    np.savez(tmp_path / "v3.npz", meta=np.array(json.dumps(head)), **v1)
    with pytest.raises(ValueError, match="version 1 or 2"):
        rollout_table.load(tmp_path / "v3.npz")


def test_cli_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "r.npz"
    (tmp_path / "junk.npz").write_text("no")
    for argv, message in ((["--explore", "2"], "--explore 2.0: not in [0, 1]"),
                          (["--points", "0"], "must be positive"),
                          (["--merge", str(tmp_path / "junk.npz")], "junk.npz: not a rollout table"),
                          (["--merge", str(tmp_path / "absent.npz")], "absent.npz: no such rollout table")):
        assert run_main(rally_rollouts.main, ["--out", str(out), "-q", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1
    assert run_main(rally_rollouts.main, ["--out", str(tmp_path / "r.txt"), "-q"]) == 2
    assert "must end in .npz" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["junk.npz"]
