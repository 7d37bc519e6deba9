"""Per-stroke logs of physics points (training.strategy.stroke_log) and the bench's competition --strokes."""
import json

import numpy as np
import pytest

from data_schemas.skills import SKILL_REGISTRY
from world.env import EnvConfig
from training.strategy import match, opponents, physics, stroke_log, stroke_model

K = len(SKILL_REGISTRY)


def _model():
    return stroke_model.StrokeModel.fit(stroke_model.prior_rollouts(1500, np.random.default_rng(0)))


def _result():
    """Point 0 (won by us, we served): theirs lands, ours lands, theirs misses.
    Point 1 (won by them): ours into the net. Point 2 (undecided): theirs capped."""
    c = np.zeros((5, K + 2))
    c[np.arange(5), [0, 3, 1, 2, 4]] = 1
    c[:, K:] = [[0.7, 0.1], [0.8, -0.2], [0.5, 0.0], [2.0, 0.0], [0.6, 0.3]]   # the fourth clipped onto the table
    ball_in = np.tile([-1.6, 0.1, 0.25, 5.0, 0.3, 1.0, 0.0, 20.0, 0.0], (5, 1))
    ball_in[2, :] = np.nan     # a ball never measured (not met in the real match; the log must cope)
    rec = {"rally": np.array([0, 0, 0, 1, 2]), "player": np.array([1, 0, 1, 0, 1]),
           "stroke": np.array([0, 1, 2, 0, 0]), "o": np.zeros((5, 18)), "c": c,
           "outcome": np.array([stroke_model.SUCCESS, stroke_model.SUCCESS, stroke_model.MISS, stroke_model.NET,
                                stroke_model.MISS]),
           "ball_in": ball_in, "landing": np.array([[0.75, 0.0], [0.9, -0.1], [np.nan] * 2, [np.nan] * 2,
                                                    [np.nan] * 2]),
           "speed": np.array([6.0, 7.0, np.nan, np.nan, np.nan]), "topspin": np.array([30.0, 40.0] + [np.nan] * 3),
           "capped": np.array([False, False, False, False, True])}
    return match.MatchResult(np.array([0, 1, -1]), np.array([2, 0, 0]), np.array([0, 1, 0]), rec)


def test_log_rows_carry_the_stroke_the_point_and_the_models_prediction(tmp_path):
    model = _model()
    log = stroke_log.build(_result(), model)
    assert set(log) == set(stroke_log.COLUMNS)
    assert log["winner"].tolist() == [0, 0, 0, 1, -1] and log["server"].tolist() == [0, 0, 0, 1, 0]
    assert log["skill"].tolist() == [0, 3, 1, 2, 4]
    assert log["target"][3, 0] == pytest.approx(1.37 - stroke_model.LAND_MARGIN)
    np.testing.assert_allclose(log["landing_error"][:2], [[0.05, -0.1], [0.1, 0.1]])
    assert np.isnan(log["landing_error"][2:]).all() and np.isnan(log["speed"][2:]).all()
    want = model.success_prob(log["pos"][[0, 1, 3, 4]], log["vel"][[0, 1, 3, 4]], log["spin"][[0, 1, 3, 4]],
                              log["skill"][[0, 1, 3, 4]], log["target"][[0, 1, 3, 4]])
    np.testing.assert_allclose(log["predicted"][[0, 1, 3, 4]], want)
    assert np.isnan(log["predicted"][2]) and np.isnan(stroke_log.build(_result())["predicted"]).all()
    sd = model.success_logit_sd(log["pos"][[0, 1]], log["vel"][[0, 1]], log["spin"][[0, 1]], log["skill"][[0, 1]],
                                log["target"][[0, 1]])
    np.testing.assert_allclose(log["predicted_sd"][[0, 1]], sd)
    assert np.all(sd > 0) and np.isnan(log["predicted_sd"][2])
    path = stroke_log.save(tmp_path / "log.npz", log, {"run": "x"})
    got, meta = stroke_log.load(path)
    assert meta["strokes"] == 5 and meta["run"] == "x"
    for k in stroke_log.COLUMNS:
        np.testing.assert_array_equal(got[k], log[k])


def test_summary_compares_physics_with_the_prediction_per_player():
    log = stroke_log.build(_result(), _model())
    s = stroke_log.summary(log)
    # ours: the landed rally stroke and the net ball of point 1; theirs: one landed launch (the
    # unmeasured miss has no prediction, the capped stroke no outcome)
    assert s["ours"]["all"]["strokes"] == 2 and s["ours"]["all"]["landed"] == 0.5
    assert s["ours"]["rally"]["strokes"] == 1 and s["ours"]["rally"]["landed"] == 1.0
    assert s["ours"]["launched"]["landed"] == 0.0
    assert s["ours"]["all"]["predicted"] == pytest.approx(np.mean(log["predicted"][[1, 3]]))
    assert s["ours"]["all"]["gap_points"] == pytest.approx(100 * (s["ours"]["all"]["predicted"] - 0.5))
    assert s["theirs"]["all"]["strokes"] == 1 and s["theirs"]["per_skill"]["forehand_push"]["strokes"] == 0
    assert s["points"] == {"logged": 3, "won": 1, "decided": 2}
    json.dumps(s)     # the bench prints it


def test_an_untracked_match_is_refused():
    res = _result()
    del res.records["ball_in"]
    with pytest.raises(ValueError, match="track_balls"):
        stroke_log.build(res)


def test_bad_logs_are_refused_in_one_line(tmp_path):
    log = stroke_log.build(_result())
    path = stroke_log.save(tmp_path / "log.npz", log, {})
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["target"] = arrays["target"][:, :1]
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ValueError, match="column target") as err:
        stroke_log.load(tmp_path / "bad.npz")
    assert "bad.npz" in str(err.value) and "\n" not in str(err.value)
    (tmp_path / "junk.npz").write_text("no")
    with pytest.raises(ValueError, match="not a stroke log"):
        stroke_log.load(tmp_path / "junk.npz")


def test_a_physics_competition_is_logged_stroke_by_stroke():
    """The interception players against random op on both sides, a few points: every logged
    stroke of a decided point has a prediction, the landed ones a landing near the far half,
    and the log's landed strokes are the match's rounds."""
    env = EnvConfig(num_envs=2, nthread=1, launch_pool=8, seed=5)
    game = physics.PhysicsMatch(physics.make_players("interception"), env, max_time=3.0, track_balls=True)
    rnd = opponents.RandomOpponent()
    res = game.play((rnd, rnd), 2, np.random.default_rng(3))
    log = stroke_log.build(res, _model())
    ok = log["outcome"] == stroke_model.SUCCESS
    assert ok.sum() == res.returns.sum()
    assert np.isfinite(log["predicted"][~log["capped"]]).all()
    assert np.all((log["predicted"] >= 0) & (log["predicted"] <= 1) | np.isnan(log["predicted"]))
    assert (log["landing"][ok, 0] > 0).all() and (np.abs(log["landing_error"][ok]) < 1.6).all()
    assert set(np.unique(log["point"])) <= {0, 1}
    for p in np.unique(log["point"]):
        assert len(set(log["winner"][log["point"] == p])) == 1


def _bench():
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("bench_stroke_log", root / "bench/bench_stroke_log.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_log_bench_pools_files_and_compares_per_player(tmp_path, capsys):
    bench = _bench()
    log = stroke_log.build(_result(), _model())
    a = stroke_log.save(tmp_path / "a_log.npz", log, {})
    b = stroke_log.save(tmp_path / "b_log.npz", log, {})
    pooled = bench.pooled([a, b])
    assert len(pooled["point"]) == 10 and sorted(set(pooled["point"].tolist())) == [0, 1, 2, 3, 4, 5]
    assert bench.run_main(bench.main, [str(a), str(b)]) == 0
    out = capsys.readouterr().out
    # two files of 3 points: we won 2 of the 4 decided; ours: 4 strokes, half landed
    assert "6 points" in out and "we won 2/4 = 0.500" in out
    p = np.mean(log["predicted"][[1, 3]])
    sd = np.mean(log["predicted_sd"][[1, 3]])
    assert f"| all | 4 | 0.500 [0.010, 0.990] | {p:.3f} | {100 * (p - 0.5):+.1f} | {sd:.2f} |" in out
    for argv, message in (([str(a), "--run", str(tmp_path)], "--run and --checkpoint go together"),
                          ([str(tmp_path / "absent.npz")], "no such stroke log")):
        assert bench.run_main(bench.main, argv) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1
