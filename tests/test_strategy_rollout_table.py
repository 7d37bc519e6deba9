"""Saved physics rollout tables (training.strategy.rollout_table): round trip, bad files, reuse by train."""
import json

import numpy as np
import pytest

from data_schemas.skills import SKILL_REGISTRY
from training.strategy import rollout_table, stroke_model


def _table(n=40, seed=0):
    rng = np.random.default_rng(seed)
    outcome = rng.integers(0, 4, n)
    ok = outcome == stroke_model.SUCCESS
    landing = np.where(ok[:, None], rng.uniform(0.1, 1.2, (n, 2)), np.nan)
    return {"pos": rng.normal(size=(n, 3)), "vel": rng.normal(size=(n, 3)), "spin": rng.normal(size=(n, 3)),
            "skill": rng.integers(0, 5, n), "target": rng.uniform(0, 1.3, (n, 2)), "outcome": outcome,
            "landing": landing, "speed": np.where(ok, 5.0, np.nan), "topspin": np.where(ok, 10.0, np.nan)}


META = {"players": "interception", "seed": 3, "skills": list(SKILL_REGISTRY.names)}


def test_round_trip_keeps_every_column_and_the_meta(tmp_path):
    table = _table()
    path = rollout_table.save(tmp_path / "r.npz", table, META)
    got, meta = rollout_table.load(path)
    assert meta["players"] == "interception" and meta["strokes"] == 40 and meta["kind"] == "stroke_rollouts"
    for k, v in table.items():
        np.testing.assert_array_equal(got[k], v)
    assert [p.name for p in tmp_path.iterdir()] == ["r.npz"]     # no temp file left


@pytest.mark.parametrize("change, message", [
    (lambda t, m: t.pop("landing"), "missing column"),
    (lambda t, m: t.__setitem__("target", t["target"][:-1]), "column target has shape"),
    (lambda t, m: t["skill"].__setitem__(0, 9), "out of range"),
    (lambda t, m: t["target"].__setitem__((0, 0), np.inf), "not finite"),
    (lambda t, m: m.__setitem__("skills", ["a", "b"]), "not this code's"),
])
def test_bad_tables_are_refused_naming_the_file(tmp_path, change, message):
    table, meta = _table(), dict(META)
    change(table, meta)
    arrays = {k: v for k, v in table.items()}
    head = {"kind": "stroke_rollouts", "version": 1, "strokes": 40, **meta}
    np.savez(tmp_path / "bad.npz", meta=np.array(json.dumps(head)), **arrays)
    with pytest.raises(ValueError, match=message) as err:
        rollout_table.load(tmp_path / "bad.npz")
    assert "bad.npz" in str(err.value)


def test_not_a_table_and_pickles_are_refused(tmp_path):
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(ValueError, match="not a rollout table"):
        rollout_table.load(tmp_path / "text.npz")
    np.savez(tmp_path / "obj.npz", meta=np.array([{"kind": "stroke_rollouts"}], dtype=object))
    with pytest.raises(ValueError, match="obj.npz"):
        rollout_table.load(tmp_path / "obj.npz")
    with pytest.raises(ValueError, match="no such rollout table"):
        rollout_table.load(tmp_path / "absent.npz")


def test_train_fits_on_a_saved_table_without_rolling_out(tmp_path, capsys):
    import yaml

    from training.strategy import train

    table = _table(200, seed=1)
    table["outcome"][:100] = stroke_model.SUCCESS           # enough successes per skill to fit its own
    table["landing"][:100] = table["target"][:100] + 0.05
    table["speed"][:100], table["topspin"][:100] = 5.0, 10.0
    path = rollout_table.save(tmp_path / "rollouts.npz", table, META)
    cfg = yaml.safe_load(open("configs/strategy_tiny.yaml"))
    cfg["stroke_model"].update(rollouts=300)
    cfg["demos"]["points"] = 20
    cfg["iterate"].update(iterations=1, points=20, modes=["competition"], opponents=["random"])
    cfg["ppo"].update(updates=1, points=20)
    cfg["cvae"].update(steps_init=5, steps_iter=5)
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    run = tmp_path / "run"
    assert train.main(["--config", str(tmp_path / "c.yaml"), "--out", str(run), "--rollouts", str(path), "-q"]) == 0
    fit = json.loads((run / "stroke_fit.json").read_text())
    assert fit["players"] == "interception" and fit["rollouts"] == 200 and fit["rollouts_file"] == str(path)
    assert not (run / "rollouts.npz").exists()          # nothing rolled out, nothing written
    info = json.loads((run / "run.json").read_text())
    assert info["players"] == "interception" and info["config"]["stroke_model"]["rollouts_path"] == str(path)
    # a table of other players than asked for is refused, and nothing is written
    code = train.main(["--config", str(tmp_path / "c.yaml"), "--out", str(tmp_path / "run2"), "--rollouts",
                       str(path), "--players", "ours", "-q"])
    assert code == 2 and "rollouts of players 'interception'" in capsys.readouterr().err
    assert not (tmp_path / "run2").exists()


def test_merge_cli_keeps_rows_in_order_and_records_its_inputs(tmp_path, capsys):
    from core.cli import run_main

    a = rollout_table.save(tmp_path / "a.npz", _table(40, 0), META)
    b = rollout_table.save(tmp_path / "b.npz", _table(25, 1), {**META, "row": "iteration_5", "strokes_of": "ours"})
    out = tmp_path / "ab.npz"
    assert run_main(rollout_table.main, ["--out", str(out), str(a), str(b)]) == 0
    got, meta = rollout_table.load(out)
    assert meta["strokes"] == 65 and [m["strokes"] for m in meta["merged_from"]] == [40, 25]
    assert meta["merged_from"][1]["row"] == "iteration_5" and len(meta["merged_from"][0]["sha256"]) == 64
    np.testing.assert_array_equal(got["target"][40:], _table(25, 1)["target"])
    other = rollout_table.save(tmp_path / "c.npz", _table(10, 2), {**META, "players": "ours"})
    for argv, message in (([str(a), str(other)], "different players"), ([str(out)], "is one of the inputs"),
                          ([str(tmp_path / "absent.npz")], "no such rollout table")):
        assert run_main(rollout_table.main, ["--out", str(out), *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1
    assert rollout_table.load(out)[1]["strokes"] == 65       # a refused merge leaves the old file
