"""The 3D fit's stretches in two processes (ball3d.parallel): the same
trajectory and the same log lines as one process, the child's results
carried bit for bit, a child that fails replaced by this process."""
import logging
import os
import time

import numpy as np
import pytest

from pipeline.video_annotation.ball3d import parallel
from pipeline.video_annotation.ball3d.flight_fit import FlightFit
from pipeline.video_annotation.ball3d.reconstruct import reconstruct_ball_3d
from tests.test_video_ball3d import END_ON, SHOTS, observe, rally

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork here")

THREE = SHOTS + [([None, None, None, 6.0, 0.4, 1.9, 0, -200, 0], 0.75)]


def _same(a, b):
    for name in ("pos", "vel", "sigma", "residual_px", "segment"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert [(s.start, s.stop, s.n_obs, s.rms_px) for s in a.segments] == [
        (s.start, s.stop, s.n_obs, s.rms_px) for s in b.segments]
    assert all(np.array_equal(s.state, r.state) for s, r in zip(a.segments, b.segments))
    assert [(x.t, tuple(x.position)) for x in a.bounces] == [(x.t, tuple(x.position)) for x in b.bounces]


def test_two_processes_give_the_same_trajectory_and_log(caplog):
    t, pos, bounces, hits = rally(THREE)
    uv, _ = observe(END_ON, pos, np.random.default_rng(4))
    uv[[15, 70]] += [25.0, -20.0]                  # outliers: the same warnings expected from both
    caplog.set_level(logging.DEBUG, logger="pipeline.video_annotation.ball3d")
    one = reconstruct_ball_3d(END_ON, t, uv, events=hits, jobs=1)
    lines_one = [(r.name, r.levelno, r.getMessage()) for r in caplog.records]
    caplog.clear()
    two = reconstruct_ball_3d(END_ON, t, uv, events=hits, jobs=2)
    lines_two = [(r.name, r.levelno, r.getMessage()) for r in caplog.records]
    assert parallel.LAST.child_stretches >= 1 and not parallel.LAST.child_failed
    assert parallel.LAST.child_cpu_s > 0
    assert len(one.segments) == 3
    _same(one, two)
    # the child's debug lines come back, in the stretches' order: the same lines as one process
    assert len(lines_one) > 10
    assert lines_two == lines_one


def test_one_stretch_is_not_shared_out():
    t, pos, bounces, hits = rally(SHOTS[:1])
    uv, _ = observe(END_ON, pos, np.random.default_rng(5))
    one = reconstruct_ball_3d(END_ON, t, uv, jobs=1)
    two = reconstruct_ball_3d(END_ON, t, uv, jobs=2)
    assert parallel.LAST == parallel.Stats()          # no child started
    _same(one, two)


def _fit(seed, k=9, m=7):
    rng = np.random.default_rng(seed)
    return FlightFit(rng.normal(size=9), rng.normal(size=(k, k)), rng.random(m), 0.875, bool(seed % 2),
                     float(rng.random()) * 10, seed % 3, bool(seed % 2 == 0))


def test_encoding_round_trip_is_bit_for_bit():
    segs = [[0, 7, _fit(1)], [7, 9, None], [9, 20, _fit(2, k=6, m=11)]]
    records = [(logging.WARNING, 1234.5678, "pipeline.video_annotation.ball3d", "samples 1-2: é 50 %"),
               (logging.DEBUG, 1234.9, "pipeline.video_annotation.ball3d.flight_fit", "")]
    got, recs = parallel.decode_fits(parallel.encode_fits(segs, records))
    assert recs == records
    for (a, b, f), (c, d, g) in zip(segs, got):
        assert (a, b) == (c, d)
        if f is None:
            assert g is None
            continue
        for name in ("state", "cov", "resid"):
            assert getattr(g, name).tobytes() == getattr(f, name).tobytes()
        assert (g.ok_fraction, g.plausible, g.cost, g.bounces, g.low) == (
            f.ok_fraction, f.plausible, f.cost, f.bounces, f.low)
    data = parallel.encode_fits(segs, records)
    with pytest.raises(ValueError, match="cut short"):
        parallel.decode_fits(data[:-3])
    with pytest.raises(ValueError, match="left over"):
        parallel.decode_fits(data + b"\0")


def _solve(task):
    a, b = task
    return [[a, b, _fit(a)]]


def test_a_failed_child_is_replaced_and_said_once(caplog):
    parent = os.getpid()
    tasks = [(0, 8), (8, 20), (20, 21), (21, 30), (30, 44)]

    def solve(task):
        if os.getpid() != parent:
            os._exit(3)                              # the child dies on its first stretch
        time.sleep(0.2)                              # (the child has time to start and take one)
        return _solve(task)

    caplog.set_level(logging.WARNING, logger="pipeline.video_annotation.ball3d")
    got = parallel.solve_stretches(tasks, solve, lambda ab: ab[1] - ab[0] if ab[1] - ab[0] > 1 else 0, jobs=2)
    want = [_solve(t) for t in tasks]
    assert [[(a, b, f.state.tobytes()) for a, b, f in s] for s in got] == [
        [(a, b, f.state.tobytes()) for a, b, f in s] for s in want]
    assert parallel.LAST.child_failed and parallel.LAST.child_stretches == 0
    lines = [r.getMessage() for r in caplog.records if "second process" in r.getMessage()]
    assert lines == ["3D fit: the second process exited with status 3; its stretches fitted here"]


def test_the_child_takes_stretches_from_the_shared_queue():
    tasks = [(10 * i, 10 * i + 9) for i in range(6)]
    parent = os.getpid()
    where = {}

    def solve(task):
        a, b = task
        time.sleep(0.1)
        return [[a, b, _fit(a + (1000 if os.getpid() != parent else 0))]]     # marks the child's work

    got = parallel.solve_stretches(tasks, solve, lambda ab: ab[1] - ab[0], jobs=2)
    for (a, b), segs in zip(tasks, got):
        where[a] = "child" if np.array_equal(segs[0][2].state, _fit(a + 1000).state) else "parent"
        assert segs[0][:2] == [a, b]
    assert parallel.LAST.child_stretches == sum(w == "child" for w in where.values()) >= 1
    assert "parent" in where.values()
