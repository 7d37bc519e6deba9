"""bench/bench_rally.py: two interception players keep a cooperative rally going in full physics."""
import importlib.util
import json
from pathlib import Path

import numpy as np

from data_schemas.skills import SKILLS

REPO = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("bench_rally", REPO / "bench" / "bench_rally.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


bench_rally = _bench()


def test_fixed_strategy_commands_one_skill_and_target():
    strategy = bench_rally.FixedStrategy("backhand_drive", (0.8, -0.2))
    c = strategy.act(np.zeros((3, 5)), None)
    assert c.shape == (3, len(SKILLS) + 2)
    np.testing.assert_array_equal(np.argmax(c[:, :len(SKILLS)], 1), [SKILLS.index("backhand_drive")] * 3)
    np.testing.assert_allclose(c[:, len(SKILLS):], [[0.8, -0.2]] * 3)


def test_two_players_return_balls_to_each_other(tmp_path, capsys):
    out = tmp_path / "rally.json"
    # four points in one batch (of the two-point draw, both launches are lost by the first
    # receiver from the ready place 0.15 m in, one return out and one missed: too few to judge)
    assert bench_rally.main(["--points", "4", "--num-envs", "4", "--max-time", "2.5", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    # 2.5 s hold a launch and two strokes at most; the planned backhands return most balls
    assert len(result["rounds"]) == 4 and all(0 <= r <= 3 for r in result["rounds"])
    assert sum(result["rounds"]) >= 4
    assert result["falls"] == 0 and result["strokes"] == sum(result["rounds"]) + 4
    assert result["raw_wall_per_sim_s"] > 0 and result["wall_per_sim_s"] > result["raw_wall_per_sim_s"]
    assert "mean rounds per point" in capsys.readouterr().out


def test_bad_arguments_exit_2_with_one_line(capsys):
    from core.cli import run_main

    assert run_main(bench_rally.main, ["--points", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--points" in err[0]


def test_falls_are_counted_apart_once_the_point_is_decided():
    counter = bench_rally.FallCounter(3)
    up, down = 0.0, bench_rally.FALLEN_PELVIS - 0.1
    counter.update(np.array([[up, up], [down, up], [up, up]]), np.array([False, False, True]))
    assert (counter.in_play, counter.after) == (1, 0)
    # world 1 stays down (no new fall); world 2 falls after its point was decided
    counter.update(np.array([[up, up], [down, up], [down, down]]), np.array([False, False, True]))
    assert (counter.in_play, counter.after) == (1, 2)
    # world 0's point ends in this step: a fall in it still counts as in play
    counter.update(np.array([[down, up], [down, up], [down, down]]), np.array([True, False, True]))
    assert (counter.in_play, counter.after) == (2, 2)
