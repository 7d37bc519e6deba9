"""The multi-start's depth-set starts (``multistart.depth_starts``): from a far
camera behind one end (TT3D's back view: 25 m, nearly orthographic) the rays
fix a bounce point's x, the depth, only within tens of centimetres, so the
coupled starts of a deep ball bounce beyond the table's end and the fit runs
from them to a flight past the table; starts with the bounce's x set across
the table find it."""
import numpy as np
import pytest

from pipeline.video_annotation.ball3d import multistart
from pipeline.video_annotation.ball3d.geometry import rays
from pipeline.video_annotation.ball3d.reconstruct import reconstruct_ball_3d
from pipeline.video_annotation.camera import Camera
from world.ball import HALF_L, BallParams, rollout

FPS = 25
BACK = Camera.look_at((-24.8, 0.0, 4.5), (0.0, 0.0, -0.2), 5600.0)
# a deep topspin ball (TT3D back 019's flight, fitted to its 3D truth): the bounce
# at x = 1.23, 0.14 m from the end, two samples before the track's end
DEEP = [-1.72, -0.13, 0.33, 10.69, 1.5, 2.0, -180.0, 1439.0, -67.5]


def shot(state, duration):
    _, traj = rollout(np.array(state, float)[None], BallParams(), duration=duration, dt=1 / FPS)
    return traj[:, 0, 0], traj[:, 0, 1:4]


def test_depth_starts_cover_the_table():
    t, p = shot(DEEP, 0.42)
    tau = t - t[0]
    starts = multistart.depth_starts(BACK, tau, rays(BACK, BACK.project(p)), 1 / FPS)
    assert starts and all(f == 2 for _, _, f in starts)
    assert np.all(np.abs(multistart.DEPTH_XS) < HALF_L)
    # some start is near the flight (the coupled grid's nearest is 0.67 m off on TT3D 019)
    assert min(np.linalg.norm(s[:3] - p[0]) for _, s, _ in starts) < 0.3


def test_deep_ball_from_the_back_is_found(monkeypatch):
    """Noise-free pixels of the deep ball: the fit without the depth-set starts
    flies past the table's end, no bounce, 4.2 m off; with them, the bounce at
    the truth's and the flight within 0.4 m."""
    t, p = shot(DEEP, 0.42)
    uv = BACK.project(p)
    traj = reconstruct_ball_3d(BACK, t, uv)
    err = np.linalg.norm(traj.pos - p, axis=1).mean()
    assert err < 0.4
    assert len(traj.bounces) == 1 and np.linalg.norm(traj.bounces[0].position[:2] - (1.23, 0.27)) < 0.1
    monkeypatch.setattr(multistart, "depth_starts", lambda *a, **k: [])
    old = reconstruct_ball_3d(BACK, t, uv)
    assert np.linalg.norm(old.pos - p, axis=1).mean() > 5 * err


@pytest.mark.parametrize("name", ["side", "oblique"])
def test_near_views_unchanged_without_a_low_winner(name, monkeypatch):
    """The depth-set starts are tried only when the winning flight goes below
    the table's level: a short drive in a near view is not refitted."""
    cams = {"side": Camera.look_at((0.1, -4.3, 1.3), (0, 0, 0.2), 1280.0),
            "oblique": Camera.look_at((-2.3, -3.3, 0.7), (0, 0, 0.2), 1090.0)}
    t, p = shot([-1.9, 0.1, 0.35, 7.0, -0.5, 1.15, 0, -300, 0], 0.6)
    calls = []
    real = multistart.depth_starts
    monkeypatch.setattr(multistart, "depth_starts", lambda *a, **k: calls.append(1) or real(*a, **k))
    traj = reconstruct_ball_3d(cams[name], t, cams[name].project(p))
    assert np.linalg.norm(traj.pos - p, axis=1).mean() < 0.02
    assert not calls


def test_depth_starts_without_the_batched_solve(monkeypatch):
    """Where the batched normal equations are singular somewhere, every system
    is solved by least squares instead: the same starts where both work."""
    t, p = shot(DEEP, 0.42)
    args = (BACK, t - t[0], rays(BACK, BACK.project(p)), 1 / FPS)
    batched = multistart.depth_starts(*args)

    def singular(*a, **k):
        raise np.linalg.LinAlgError("Singular matrix")
    monkeypatch.setattr(multistart.np.linalg, "solve", singular)
    one_by_one = multistart.depth_starts(*args)
    assert len(one_by_one) == len(batched) > 100
    for (t1, s1, _), (t2, s2, _) in zip(batched, one_by_one):
        assert t1 == t2 and np.allclose(s1, s2, atol=1e-6)
