"""bench/bench_players.py: paddle hits, legal returns, landing error and falls counted
from physics with stand-in controllers; the CLI on a tiny trained folder, with cases."""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from data_schemas import eval_cases
from training.skills import eval as skills_eval
from training.skills import motions, train as train_skills
from world import ball, ballistics, humanoid, launch
from world.referee import AGENT, BOUNCED, NONE, OPP, OUTGOING

REPO = Path(__file__).resolve().parents[1]
SK = ("forehand_drive", "backhand_push")
HC = skills_eval.HarnessConfig(episodes=4, num_envs=4, max_hits=3, nthread=1)


def _bench():
    spec = importlib.util.spec_from_file_location("bench_players", REPO / "bench" / "bench_players.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


bench_players = _bench()


class Pose:
    """Stand-in holding fixed PD targets (the default pose unless given)."""
    skills, mode = SK, "et"

    def __init__(self, targets=None):
        self.targets = humanoid.DEFAULT_POSE if targets is None else targets

    def reset(self, ids):
        pass

    def act(self, obs, skill, target_xy):
        return torch.as_tensor(np.tile(self.targets, (obs.s.shape[0], 1)), dtype=torch.float32)


class Returner(Pose):
    """Stand-in that 'returns' each ball once it bounced on the agent's half: the ball
    put at rest just above target + (offset, 0), the referee told the agent hit it."""

    def __init__(self, env, offset):
        super().__init__()
        self.env, self.offset = env, offset

    def act(self, obs, skill, target_xy):
        ref, t = self.env.referee, target_xy.numpy()
        ids = np.flatnonzero((ref.striker == OPP) & (ref.phase == BOUNCED) & (ref.winner == NONE))
        if ids.size:
            pos = np.stack([t[ids, 0] + self.offset, t[ids, 1], np.full(ids.size, ball.RADIUS + 0.03)], 1)
            self.env.ball.set(pos, np.zeros_like(pos), np.zeros_like(pos), ids)
            ref.striker[ids], ref.phase[ids] = AGENT, OUTGOING
        return super().act(obs, skill, target_xy)


def _random(n, seed=3):
    pos, vel, spin = launch.LaunchDistribution().sample(np.random.default_rng(seed), n, ball.BallParams())
    return skills_eval.Launches("random", pos, vel, spin, 4)


def _env():
    return skills_eval.make_env(HC)


def test_a_ball_sent_at_the_paddle_is_a_hit_but_no_legal_return():
    env = _env()
    env.reset()
    paddle = env.state()[0]["paddle"][0]
    n = 6
    pos = np.tile(paddle + np.array([0.0, 0.25, 0.0]), (n, 1))   # off the blade's face (its normal: +y
    vel = np.tile(np.array([0.0, -2.5, 0.5]), (n, 1))            # in the ready pose), moving at it
    src = skills_eval.Launches("at the paddle", pos, vel, np.zeros((n, 3)), 4)
    counts = bench_players.single_balls(Pose(), "forehand_drive", src, HC, env, np.random.default_rng(0))
    assert counts["balls"] == n and counts["paddle_hits"] == n
    assert counts["legal_returns"] == 0          # hit before its bounce: a volley, the point lost
    assert counts["falls"] == 0


def test_returns_and_landing_error_are_measured():
    env = _env()
    counts = bench_players.single_balls(Returner(env, offset=0.12), "forehand_drive", _random(10), HC, env,
                                        np.random.default_rng(0))
    assert counts["legal_returns"] == 10 and counts["paddle_hits"] == 0   # the stand-in never touches it
    s = bench_players.summarise(counts)
    assert s["landing_error_median_m"] == pytest.approx(0.12, abs=0.03)
    assert s["legal_returns"]["value"] == 1.0 and s["legal_returns"]["ci"][0] > 0.65   # Wilson, n = 10


def test_falls_are_counted_per_100_strokes():
    env = _env()
    knees = humanoid.DEFAULT_POSE.copy()   # legs folded: the humanoid sinks
    for j, name in enumerate(humanoid.JOINT_NAMES):
        if "knee" in name or "hip_y" in name:
            knees[j] = humanoid.JOINT_RANGES[j, 0] if "hip" in name else humanoid.JOINT_RANGES[j, 1]
    counts = bench_players.single_balls(Pose(knees), "forehand_drive", _random(4), HC, env, np.random.default_rng(0))
    standing = bench_players.single_balls(Pose(), "forehand_drive", _random(4), HC, env, np.random.default_rng(0))
    assert counts["falls"] == 4 and standing["falls"] == 0
    assert bench_players.summarise(counts)["falls_per_100_strokes"]["value"] == 100.0


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny train-skills folder: two skills, one imitation and one ball-control update each."""
    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("players")
    lib = motions.synthetic_library(tmp / "lib", skills=SK, motions_per_skill=1, n_frames=30)
    cfg = yaml.safe_load((REPO / "configs" / "skills_tiny.yaml").read_text())
    cfg["env"].update(num_envs=4, nthread=1, launch_pool=32)
    cfg["held_out"]["steps"] = 20
    cfg["imitation"].update(policies=list(SK), updates=1, checkpoint_every=1, eval_steps=0)
    cfg["imitation"]["ppo"]["horizon"] = 8
    bc = cfg["ball_control"]
    bc.update(updates=1, checkpoint_every=1, eval_episodes=0)
    bc["ppo"].update(horizon=8, minibatch_size=16)
    del cfg["mixer"]
    (tmp / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    out = tmp / "out"
    assert train_skills.main(["--config", str(tmp / "cfg.yaml"), "--motions", str(lib), "--out", str(out)]) == 0
    rng = np.random.default_rng(4)
    params = ball.BallParams()
    pos, vel, spin = launch.LaunchDistribution().sample(rng, 4, params)
    land = ballistics.first_bounce(pos, vel, spin, params, dt=1 / 30, steps=45).pos
    arrays = {"ball_pos": pos, "ball_vel": vel, "ball_spin": spin, "spin_known": np.ones(4, bool),
              "landing_point": land[:, :2], "side": np.full(4, -1), "player": np.zeros(4, int),
              "residual_net": np.zeros(4), "residual_land": np.zeros(4), "rally_id": np.arange(4),
              "shot_index": np.ones(4, int)}
    cases = tmp / "eval_cases.json"
    eval_cases.save(cases, {"n": 4, "sources": ["synthetic"], "physics": {"aerodynamics": True},
                            "max_residual_m": 0.05, "rejected": []}, arrays)
    return out, cases, tmp


def test_cli_on_a_tiny_trained_folder(trained, capsys):
    out, cases, tmp = trained
    path = tmp / "players.json"
    rc = bench_players.main([str(out), "--cases", str(cases), "--launches", "8", "--episodes", "4", "--max-hits", "2",
                             "--num-envs", "4", "--out", str(path)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "(>= 90)" in text and "(>= 75)" in text and "(<= 0.30)" in text and "(>= 10)" in text
    doc = json.loads(path.read_text())
    assert doc["schema_version"] == 1 and doc["mode"] == "et"
    assert doc["provenance"]["checkpoints"] and doc["targets"]["paddle_hits"] == [">=", 0.9]
    assert set(doc["skills"]) == set(SK)
    for row in doc["skills"].values():
        for src in ("random", "cases"):
            r = row[src]
            assert r["balls"] == (8 if src == "random" else 4)
            assert 0 <= r["paddle_hits"]["count"] <= r["balls"]
            assert r["legal_returns"]["count"] <= r["paddle_hits"]["count"]   # a return is a hit first
            lo, hi = r["paddle_hits"]["ci"]
            assert 0 <= lo <= r["paddle_hits"]["value"] <= hi <= 1
        assert row["rallies"]["episodes"] == 4 and row["rallies"]["avg_hits"]["value"] >= 0


def test_cli_bad_input(trained, tmp_path, capsys):
    out, _, _ = trained
    assert bench_players.main([str(tmp_path / "nope")]) == 2
    assert "not a train-skills output folder" in capsys.readouterr().err
    assert bench_players.main([str(out), "--mode", "ours"]) == 2   # no mixer trained
    assert "mixer" in capsys.readouterr().err
    bad = tmp_path / "cases.json"
    bad.write_text("{not json")
    assert bench_players.main([str(out), "--cases", str(bad), "--launches", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "cases.json" in err and "\n" not in err


def test_miss_kinds_put_every_missed_ball_in_one_kind():
    hit = np.array([True, False, False, False, False, False, False])
    fell = np.array([False, True, False, False, False, False, False])
    alone = {"bounces_twice": np.array([False, True, True, False, False, False, False])}
    planned = np.array([True, True, True, False, True, True, True])
    frozen = np.array([[0.4, -0.5, 0], [0, 0, 0], [0, 0, 0], [np.nan] * 3, [0.4, 0.8, 0], [0.4, -0.9, 0], [0.4, 0.1, 0]])
    residual = np.array([0.0, 0.0, 0.0, np.nan, 0.2, 0.1, 0.01])
    kinds = bench_players.miss_kinds(hit, fell, alone, planned, frozen, residual)
    assert list(kinds) == list(bench_players.MISS_KINDS)
    got = {k: np.flatnonzero(m).tolist() for k, m in kinds.items() if m.any()}
    assert got == {"fell": [1], "bounces twice on the table": [2], "no contact planned": [3],
                   "out of reach, left of the pelvis": [4], "out of reach, right of the pelvis": [5],
                   "in reach, the swing missed": [6]}
    blind = bench_players.miss_kinds(hit, fell, alone, None, frozen, residual)   # a controller without plans
    assert {k: int(m.sum()) for k, m in blind.items() if m.any()} == {
        "fell": 1, "bounces twice on the table": 1, "missed (no plan to read)": 4}


def test_blade_speed_ratio_summary():
    """The hits' blade speed over the planned one: balls not hit (NaN) left out, the share
    within 20 % of the plan, the fast and slow outliers counted."""
    got = bench_players._ratio_summary(np.array([1.0, 1.1, 0.5, 1.5, np.nan, 0.9]))
    assert got["hits"] == 5 and got["median"] == pytest.approx(1.0)
    assert got["within_band"] == pytest.approx(3 / 5)
    assert (got["over_1_4"], got["under_0_6"]) == (1, 1)
    assert got["p10_p90"][0] == pytest.approx(np.percentile([1.0, 1.1, 0.5, 1.5, 0.9], 10))
    assert bench_players._ratio_summary(np.array([np.nan])) is None


def test_ball_alone_finds_short_balls_and_faults():
    params = ball.BallParams()
    fixed = dict(start_x=(1.5, 1.5), start_y=(0.0, 0.0), start_z=(0.2, 0.2), land_y=(0.0, 0.3), sidespin=(0, 0))
    long_ball = launch.LaunchDistribution(land_x=(-1.0, -1.0), flight_time=(0.4, 0.4), topspin=(50, 50), **fixed)
    # slow, landing by the net with backspin: it bounces again on the agent's half
    short_ball = launch.LaunchDistribution(land_x=(-0.35, -0.35), flight_time=(0.7, 0.7), topspin=(-120, -120),
                                           **fixed)
    rows = [d.sample(np.random.default_rng(0), 2, params) for d in (long_ball, short_ball)]
    pos, vel, spin = (np.concatenate([r[j] for r in rows]) for j in range(3))
    far = launch.mirror(pos[:1]), launch.mirror(vel[:1]), launch.mirror(spin[:1])   # sent away from the agent
    pos, vel, spin = (np.concatenate([a, b]) for a, b in zip((pos, vel, spin), far))
    alone = bench_players.ball_alone(skills_eval.Launches("mixed", pos, vel, spin, 4), params)
    assert alone["bounces_twice"].tolist() == [False, False, True, True, False]
    assert alone["fault"].tolist() == [False, False, False, False, True]


def test_single_balls_classify_every_miss():
    env = _env()
    src = _random(12, seed=5)
    counts = bench_players.single_balls(Pose(), "forehand_drive", src, HC, env, np.random.default_rng(0))
    alone = bench_players.ball_alone(src, ball.BallParams())
    assert counts["paddle_hits"] == 0 and sum(counts["misses"].values()) == 12   # the still pose meets nothing
    assert counts["misses"]["bounces twice on the table"] == int(alone["bounces_twice"].sum())
    assert counts["misses"]["missed (no plan to read)"] == 12 - int(alone["bounces_twice"].sum())
    assert counts["hit_not_returned"] == {} and len(counts["per_ball"]["miss"]) == 12
