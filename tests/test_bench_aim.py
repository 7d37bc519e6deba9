"""bench/bench_aim.py: random op's targets, the regions, and the landed shares counted per region."""
import importlib.util
import sys
from pathlib import Path

import numpy as np

from training.strategy import stroke_model
from world import ball

REPO = Path(__file__).resolve().parents[1]


def _bench():
    sys.path.insert(0, str(REPO / "bench"))
    spec = importlib.util.spec_from_file_location("bench_aim", REPO / "bench" / "bench_aim.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_targets_cover_the_whole_half_as_random_op_draws_them():
    b = _bench()
    t = b.random_op_targets(np.random.default_rng(0), 4000)
    m = stroke_model.LAND_MARGIN
    assert t[:, 0].min() >= m and t[:, 0].max() <= ball.HALF_L - m
    assert np.abs(t[:, 1]).max() <= ball.HALF_W - m
    # uniform on the half: about 0.3 / 1.37 of them just past the net, a quarter of them wide
    assert abs(np.mean(t[:, 0] < 0.3) - 0.3 / ball.HALF_L) < 0.03
    assert abs(np.mean(np.abs(t[:, 1]) > ball.HALF_W / 2) - 0.5) < 0.03


def test_regions_and_counts():
    b = _bench()
    t = np.array([[0.1, 0.0], [0.2, 0.72], [1.3, 0.0], [0.8, -0.7], [0.8, 0.0], [0.5, 0.6]])
    np.testing.assert_array_equal(b.region(t), [0, 0, 1, 1, 2, 2])
    result = {"skills": {"forehand_drive": {"target": t.tolist(), "hit": [True, True, True, False, True, True],
                                            "returned": [True, False, True, False, False, True],
                                            "landing_error_m": [0.3, None, 0.1, None, None, 0.2]}}}
    s = b.summarise(result)["forehand_drive"]
    assert (s["all"]["hit"], s["all"]["landed"]) == (5, 3)
    assert (s["near net"]["hit"], s["near net"]["landed"], s["near net"]["median_error_m"]) == (2, 1, 0.3)
    assert (s["edge"]["hit"], s["edge"]["landed"]) == (1, 1)          # the ball not hit is not counted
    assert s["inside"]["landed_of_hit"] == 0.5 and s["inside"]["ci"][0] < 0.5 < s["inside"]["ci"][1]
