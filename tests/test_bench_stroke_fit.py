"""bench/bench_stroke_fit.py: k-fold held-out predictions on a table the stroke model's own class made."""
import importlib.util
from pathlib import Path

import numpy as np

from data_schemas.skills import SKILL_REGISTRY
from training.strategy import rollout_table

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("bench_stroke_fit", ROOT / "bench/bench_stroke_fit.py")
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)


def test_held_out_predictions_match_a_known_model(tmp_path, capsys):
    from test_strategy_stroke_model import _known, _table

    rng = np.random.default_rng(3)
    n = 8000
    target = np.stack([rng.uniform(0.1, 1.3, n), rng.uniform(-0.7, 0.7, n)], 1)
    table = _table(_known(), rng, n, target)
    path = rollout_table.save(tmp_path / "r.npz", table, {"players": "interception", "seed": 3,
                                                          "skills": list(SKILL_REGISTRY.names)})
    pred = bench.held_out_predictions(rollout_table.load(path)[0], folds=4, seed=0)
    truth = _known().success_prob(table["pos"], table["vel"], table["spin"], table["skill"], table["target"])
    assert np.abs(pred - truth).mean() < 0.03          # each stroke predicted by a model that never saw it
    assert bench.main([str(path)]) == 0
    out = capsys.readouterr().out
    assert "| all | 8000 |" in out and "held-out log-loss" in out


def test_bad_input_is_one_line(tmp_path, capsys):
    assert bench.run_main(bench.main, [str(tmp_path / "absent.npz")]) == 2
    assert "no such rollout table" in capsys.readouterr().err
    assert bench.run_main(bench.main, [str(tmp_path / "absent.npz"), "--folds", "1"]) == 2


def test_a_table_with_rally_balls_reports_them_apart(tmp_path, capsys):
    from test_strategy_stroke_model import _known, _table

    rng = np.random.default_rng(4)
    n = 3000
    target = np.stack([rng.uniform(0.1, 1.3, n), rng.uniform(-0.7, 0.7, n)], 1)
    table = _table(_known(), rng, n, target)
    table["source"] = (np.arange(n) % 3 == 0).astype(int)          # a third rally balls
    landed = table["outcome"] == 0
    # the other player returns a ball aimed at the middle, misses one aimed wide
    table["next_returned"] = np.where(landed, (np.abs(target[:, 1]) < 0.25).astype(int), -1)
    path = rollout_table.save(tmp_path / "r.npz", table, {"players": "interception", "seed": 4,
                                                          "skills": list(SKILL_REGISTRY.names)})
    assert bench.main([str(path), "--feeder-points", "300"]) == 0
    out = capsys.readouterr().out
    rounds = float(out.split("rounds per point ")[1].split(" ")[0])
    assert 0.2 < rounds < 20 and "forehand_drive: " in out.split("stroke model vs physics")[1]
    assert f"| rally balls | {n // 3} |" in out and f"| launched balls | {n - n // 3} |" in out
    assert "fitted on the launched balls only" in out
    mid = [line for line in out.splitlines() if "target |y| in [0, 0.25)" in line][0]
    wide = [line for line in out.splitlines() if "target |y| in [0.5, 0.8)" in line][0]
    assert mid.split(": ")[1].split(", ")[1].startswith("1.000") and wide.split(": ")[1].split(", ")[1].startswith("0.000")


def test_against_another_table_shows_what_a_refit_buys(tmp_path, capsys):
    from test_strategy_stroke_model import _known, _table

    rng = np.random.default_rng(5)
    n = 2000
    target = np.stack([rng.uniform(0.1, 1.3, n), rng.uniform(-0.7, 0.7, n)], 1)
    table = _table(_known(), rng, n, target)
    meta = {"players": "interception", "seed": 5, "skills": list(SKILL_REGISTRY.names)}
    path = rollout_table.save(tmp_path / "new.npz", table, meta)
    # earlier players: the same balls, every stroke's outcome flipped to a miss for half the strokes
    old = {c: np.asarray(v).copy() for c, v in table.items()}
    old["outcome"][::2] = 1
    old["landing"][::2], old["speed"][::2], old["topspin"][::2] = np.nan, np.nan, np.nan
    old_path = rollout_table.save(tmp_path / "old.npz", old, meta)
    assert bench.main([str(path), "--against", str(old_path)]) == 0
    out = capsys.readouterr().out
    all_row = [line for line in out.splitlines() if line.startswith("| all | 2000 | ") and line.count("|") == 8][0]
    cells = [c.strip() for c in all_row.split("|")[1:-1]]
    held_gap, old_gap = float(cells[4]), float(cells[6])
    assert abs(held_gap) < 3 and old_gap < -15          # the other table's players land far less
    assert bench.run_main(bench.main, [str(path), "--against", str(tmp_path / "absent.npz")]) == 2
    assert "no such rollout table" in capsys.readouterr().err
