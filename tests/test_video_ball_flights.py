"""ball2d.flights: 2D points a 3D flight through each frame's camera explains."""
from __future__ import annotations

import numpy as np

from pipeline.video_annotation.ball2d import flights
from pipeline.video_annotation.ball2d.tracker import BallTracker
from pipeline.video_annotation.camera import Camera
from world.ball import BallParams, acceleration

FPS = 25.0
CAMERA = Camera.look_at(eye=(0.0, -9.0, 3.0), target=(0.0, 0.0, 0.0), f=1400.0)   # a raised side view


def rk4_flight(p0, v0, times, substeps=40):
    """The ball model's flight (gravity and drag, no spin) by RK4."""
    params, p, v, t, out = BallParams(), np.array([p0], float), np.array([v0], float), 0.0, []
    w = np.zeros((1, 3))
    for target in times:
        h = (target - t) / substeps
        for _ in range(substeps):
            k1v, k1p = acceleration(v, w, params), v
            k2v, k2p = acceleration(v + 0.5 * h * k1v, w, params), v + 0.5 * h * k1v
            k3v, k3p = acceleration(v + 0.5 * h * k2v, w, params), v + 0.5 * h * k2v
            k4v, k4p = acceleration(v + h * k3v, w, params), v + h * k3v
            p = p + h / 6 * (k1p + 2 * k2p + 2 * k3p + k4p)
            v = v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        t = target
        out.append(p[0].copy())
    return np.array(out)


def test_the_closed_form_flight_is_within_millimetres_of_the_ball_model():
    times = np.arange(1, 9) / FPS                                    # a window's 0.32 s
    for v0 in ((12.0, 1.0, 2.0), (20.0, -2.0, -1.0), (4.0, 0.5, 3.0)):
        truth = rk4_flight((-1.2, 0.1, 0.3), v0, times)
        got = flights.flight(np.array([[-1.2, 0.1, 0.3]]), np.array([v0]), times[None])[0]
        assert np.abs(got - truth).max() < 0.012, v0                # m: about a pixel at 8-12 m, smooth
    # without drag's speed (c -> 0) it is the parabola
    got = flights.flight(np.zeros((1, 3)), np.array([[1e-9, 0.0, 0.0]]), times[None])[0]
    assert np.allclose(got[:, 2], -0.5 * 9.81 * times ** 2, atol=1e-6)


def ball_points(frames, p0=(-1.0, 0.0, 0.4), v0=(9.0, 0.8, 1.5)):
    times = (np.asarray(frames, float) - frames[0]) / FPS
    X = rk4_flight(p0, v0, np.maximum(times, 1e-9))
    uv = CAMERA.project(X)
    return [(int(f), float(u), float(v), CAMERA) for f, (u, v) in zip(frames, uv)]


def test_a_ball_in_flight_is_explained_and_a_jittering_blob_is_not():
    ball = ball_points(list(range(10, 22)))
    assert flights.unexplained(ball, FPS) == []
    rng = np.random.default_rng(3)
    # a player's part: drifting across the image with 5 px of jitter a frame
    start = CAMERA.project(np.array([[0.5, -0.3, 0.6]]))[0]
    blob = [(f, float(start[0] + 4.0 * k + rng.normal(0, 5)), float(start[1] + rng.normal(0, 5)), CAMERA)
            for k, f in enumerate(range(40, 50))]
    assert flights.unexplained(blob, FPS) == list(range(40, 50))
    # a streak 250 px a frame across the view: over 30 m/s even at the volume's nearest depth (6.7 m)
    fast = [(f, float(100.0 + 250.0 * k), float(start[1] + 0.5 * k * k), CAMERA)
            for k, f in enumerate(range(60, 65))]
    fits = flights.fit_windows(flights.windows_of(fast), FPS)
    assert fits and not any(fit["ok"] for fit in fits)
    assert flights.fit_windows([], FPS) == []


def test_a_bad_point_between_explained_flights_is_kept_but_one_far_off_at_the_end_is_not():
    ball = ball_points(list(range(10, 26)))
    off_middle = [(f, u + (9.0 if f == 18 else 0.0), v, c) for f, u, v, c in ball]
    assert flights.unexplained(off_middle, FPS) == []              # bracketed within BRACKET frames
    off_end = [(f, u, v + (30.0 if f == 25 else 0.0), c) for f, u, v, c in ball]    # (9 px the Magnus term takes up)
    assert flights.unexplained(off_end, FPS) == [25]


def test_finish_judges_only_frames_with_a_camera():
    tracker = BallTracker(1280, 720, FPS)
    assert tracker.finish() == []                                   # nothing tracked, nothing withdrawn
