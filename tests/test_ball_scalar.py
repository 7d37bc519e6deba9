"""The ball's scalar step (world.ball._step_scalar, a few balls, no blade in reach) gives
the array step's floats bit for bit: state and every event, over flights that bounce,
hit and clip the net, fall past the table, reach the floor and come to rest."""
import dataclasses

import numpy as np
import pytest

from training.skills.interception.paddle_ik import cross3
from world import ball, ballistics


def _play(params, pos, vel, spin, steps, scalar, monkeypatch):
    monkeypatch.setattr(ball, "SCALAR_MAX_BALLS", 10 ** 9 if scalar else 0)
    sim = ball.BallSim(len(pos), params)
    sim.set(pos, vel, spin)
    out = []
    for _ in range(steps):
        ev = sim.step(1 / 120)
        out.append([sim.pos, sim.vel, sim.spin, sim.time] + [getattr(ev, f.name) for f in dataclasses.fields(ev)])
    return out


def _balls(rng, n, kind):
    pos = np.column_stack([rng.uniform(-1.6, 1.6, n), rng.uniform(-1.0, 1.0, n), rng.uniform(0.0, 0.6, n)])
    vel = np.column_stack([rng.normal(0, 6, n), rng.normal(0, 2, n), rng.normal(0, 3, n)])
    spin = rng.normal(0, 80, (n, 3)) * (rng.random((n, 1)) < 0.8)
    if kind == "resting":      # on the table, no vertical speed: rests, rolls off
        pos[:, 2], vel[:, 2] = ball.RADIUS, 0.0
    elif kind == "net":        # at the net plane, low: touches, clips, crosses
        pos[:, 0], pos[:, 2] = rng.uniform(-0.3, 0.3, n), rng.uniform(0.0, 0.25, n)
    return pos, vel, spin


@pytest.mark.parametrize("params", [ball.BallParams(), ball.BallParams(aero=False),
                                    ball.BallParams(substeps=3, table_restitution_slope=0.02)],
                         ids=["aero", "vacuum", "substeps_slope"])
def test_scalar_step_is_the_array_step_bit_for_bit(params, monkeypatch):
    rng = np.random.default_rng(11)
    seen = dict.fromkeys(("table", "net_touch", "net_cross", "floor", "out"), 0)
    names = [f.name for f in dataclasses.fields(ball.StepEvents)]
    for rep in range(12):
        n = int(rng.integers(1, 18))
        pos, vel, spin = _balls(rng, n, ("free", "resting", "net")[rep % 3])
        a = _play(params, pos, vel, spin, 120, False, monkeypatch)
        b = _play(params, pos, vel, spin, 120, True, monkeypatch)
        for step_a, step_b in zip(a, b):
            for x, y in zip(step_a, step_b):
                assert x.dtype == y.dtype and x.shape == y.shape
                assert np.array_equal(x, y, equal_nan=True)
                if x.dtype.kind == "f":     # the same bits, signs of zero included
                    assert np.array_equal(np.signbit(x), np.signbit(y))
            for k in seen:
                seen[k] += int(np.count_nonzero(step_b[4 + names.index(k)]))
    assert all(v > 0 for v in seen.values()), seen      # every kind of event was met


def test_scalar_path_is_taken_and_faster(monkeypatch):
    import time
    pos, vel, spin = np.array([[-1.2, 0.1, 0.3]]), np.array([[5.0, 0.2, 1.0]]), np.array([[0.0, 60.0, 0.0]])
    cost = {}
    for scalar in (False, True):
        monkeypatch.setattr(ball, "SCALAR_MAX_BALLS", 10 ** 9 if scalar else 0)
        t = time.process_time()
        for _ in range(5):
            f = ballistics.fly(pos, vel, spin, ball.BallParams(), t_max=1.5, until=("floor",))
        cost[scalar] = time.process_time() - t
        assert f.kind[0] == "floor" and f.bounce.happened[0]
    assert cost[True] < cost[False]


def test_blades_in_reach_keep_the_array_path(monkeypatch):
    """A blade near the ball: the swept test runs (the array step), the ball is struck."""
    calls = []
    monkeypatch.setattr(ball, "_step_scalar", lambda *a: calls.append(a))
    sim = ball.BallSim(1)
    sim.set(np.array([[0.0, 0.0, 0.3]]), np.array([[-3.0, 0.0, 0.0]]))
    R = np.array([[[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]])   # the face towards +x
    ev = None
    for _ in range(10):
        c = np.array([[-0.2, 0.0, 0.3]])
        ev = sim.step(1 / 120, [(c, R, c, R)])
        if ev.paddle[0] == 0:
            break
    assert not calls and ev.paddle[0] == 0 and sim.vel[0, 0] > 0


def test_cross3_is_numpys_cross():
    rng = np.random.default_rng(3)
    for _ in range(2000):
        a, b = rng.normal(size=3) * 10.0 ** rng.integers(-4, 4), rng.normal(size=3)
        assert np.array_equal(cross3(a, b), np.cross(a, b))


def test_other_layouts_take_the_array_step(monkeypatch):
    """A sim whose arrays were rebound to a strided or float32 layout is stepped by the array code."""
    calls = []
    monkeypatch.setattr(ball, "_step_scalar", lambda *a: calls.append(a))
    sim = ball.BallSim(2)
    sim.set(np.array([[-1.0, 0.0, 0.3]] * 2), np.array([[4.0, 0.0, 1.0]] * 2))
    sim.vel = np.asfortranarray(sim.vel)        # last axis strided
    sim.step(1 / 120)
    assert not calls
    sim = ball.BallSim(1)
    sim.step(1 / 120)
    assert len(calls) == 1
