"""The camera gate of the 2D ball tracker (ball2d.gate) and the tracker with a camera, on synthetic cases."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.video_annotation.ball2d import gate as gate_mod
from pipeline.video_annotation.ball2d.candidates import patch_width
from pipeline.video_annotation.ball2d.gate import CameraGate
from pipeline.video_annotation.ball2d.tracker import BallTracker
from pipeline.video_annotation.camera import Camera
from world.ball import GRAVITY, RADIUS

FPS = 25.0


def side_camera(f=1300.0):
    """A broadcast side camera 9 m from the table's centre line, 4 m up."""
    return Camera.look_at((0.0, -9.0, 4.0), (0.0, 0.0, 0.0), f, 1280, 720)


def test_depths_are_where_the_ray_crosses_the_play_volume():
    cam = side_camera()
    g = CameraGate(cam, FPS)
    # the table's centre: its ray enters the box at y = -(w/2 + 1.5), leaves at y = +(w/2 + 1.5) (or the floor)
    uv = cam.project(np.array([[0.0, 0.0, 0.0]]))
    near, far = g.depths(uv)
    ray = -cam.centre / np.linalg.norm(cam.centre)
    y_lo = gate_mod.PLAY_VOLUME[1][0]
    s_near = (y_lo - cam.centre[1]) / ray[1]
    depth_near = (cam.R @ (ray * s_near))[2]
    assert near[0] == pytest.approx(depth_near, rel=1e-6)
    assert far[0] > np.linalg.norm(cam.centre) * (cam.R @ ray)[2]       # beyond the table
    # a small volume round the table's centre: the image's corner misses it, its centre does not
    small = CameraGate(cam, FPS, volume=((-0.5, 0.5), (-0.5, 0.5), (0.0, 0.5)))
    near_c, far_c = small.depths([[0.0, 0.0], [639.5, 359.5]])
    assert not np.isfinite(near_c[0]) and not np.isfinite(far_c[0])
    assert 0 < far_c[1] - near_c[1] < 1.5


def test_ball_size_and_the_size_gate():
    cam = side_camera()
    g = CameraGate(cam, FPS)
    assert g.diameter_px(10.0) == pytest.approx(2 * RADIUS * 1300.0 / 10.0)
    uv = cam.project(np.array([0.5, 0.2, 0.3]))
    near, _ = g.depths([uv])
    biggest = gate_mod.SIZE_TOL * float(g.diameter_px(near[0])) + gate_mod.SIZE_PX
    assert g.admits(uv[0], uv[1], 4.0)
    assert g.admits(uv[0], uv[1], biggest - 0.1)
    assert not g.admits(uv[0], uv[1], biggest + 0.1)       # a shoe, a shirt's logo
    small = CameraGate(cam, FPS, volume=((-0.5, 0.5), (-0.5, 0.5), (0.0, 0.5)))
    assert not small.admits(0.0, 0.0, 4.0)                 # the ray misses the volume


def test_admits_all_is_admits_for_each():
    cam = side_camera()
    rng = np.random.default_rng(3)
    uv = np.c_[rng.uniform(-50, 1330, 400), rng.uniform(-50, 770, 400)]
    widths = rng.uniform(0.0, 40.0, 400)
    for g in (CameraGate(cam, FPS), CameraGate(cam, FPS, volume=((-0.5, 0.5), (-0.5, 0.5), (0.0, 0.5)))):
        each = [g.admits(u, v, w) for (u, v), w in zip(uv, widths)]
        assert g.admits_all(uv, widths).tolist() == each
        assert 0 < sum(each) < len(each)                    # both verdicts occur
    assert g.admits_all(np.zeros((0, 2)), []).shape == (0,)


def test_gravity_in_the_image():
    cam = side_camera()
    g = CameraGate(cam, FPS)
    X = np.array([0.3, 0.1, 0.4])
    uv = cam.project(X)
    depth = float(cam.to_camera(X)[2])
    acc = g.gravity_px([uv], [depth])[0]
    # the same from projecting a free fall over +-1 frame: (p(+1) - 2 p(0) + p(-1))
    dt = 1 / FPS
    p = cam.project(np.array([X + (0, 0, -0.5 * GRAVITY * dt * dt), X, X + (0, 0, -0.5 * GRAVITY * dt * dt)]))
    # a ball at rest at the top of its arc falls 0.5 g dt^2 in the frames either side
    assert np.allclose(acc, p[0] + p[2] - 2 * p[1], atol=0.02)
    assert acc[1] > 0 and abs(acc[0]) < 0.05 * acc[1]     # down the image
    assert acc[1] == pytest.approx(1300.0 * GRAVITY / depth / FPS ** 2, rel=0.1)


def _flight(cam, p0, v0, frames, bounce_at=None):
    """Pixels (frame, u, v) of a drag-free flight, bouncing (vz reversed, 0.9) at frame bounce_at."""
    out, p, v = [], np.array(p0, float), np.array(v0, float)
    dt = 1 / FPS
    for k in range(frames):
        out.append((k, *cam.project(p)))
        if bounce_at is not None and k == bounce_at:
            v[2] = -0.9 * v[2]
        p = p + v * dt + (0, 0, -0.5 * GRAVITY * dt * dt)
        v = v + (0, 0, -GRAVITY * dt)
    return out


def test_a_ballistic_flight_passes_and_a_player_part_does_not():
    cam = side_camera()
    g = CameraGate(cam, FPS)
    flight = _flight(cam, (-1.2, 0.0, 0.3), (6.0, 0.5, 1.0), 7)
    assert g.ballistic(flight) is True
    assert g.ballistic(flight[:4]) is None                  # too few points to judge
    rng = np.random.default_rng(3)
    noisy = [(f, u + rng.normal(0, 0.7), v + rng.normal(0, 0.7)) for f, u, v in flight]
    assert g.ballistic(noisy) is True
    # one bounce inside the window: the median ignores its kink
    bounced = _flight(cam, (-0.8, 0.0, 0.25), (6.0, 0.3, -1.0), 7, bounce_at=3)
    assert g.ballistic(bounced) is True
    # a highlight jumping between a player's parts: tens of px/frame^2
    jumpy = [(k, 400 + 6 * k + (25 if k % 2 else -25), 300 + 3 * k) for k in range(7)]
    assert g.ballistic(jumpy) is False
    # smooth but slow in the scene (a player's shirt): under MIN_FLIGHT_MS at the nearest depth
    slow = [(k, 400 + 2.0 * k, 300.0 + 0.02 * k * k) for k in range(7)]
    assert g.ballistic(slow, speed_px=2.0) is False
    near, _ = g.depths([slow[-1][1:]])
    fast_px = 1.2 * gate_mod.MIN_FLIGHT_MS * cam.fx / near[0] / FPS
    assert g.speed_ms(slow[-1][1], slow[-1][2], fast_px) == pytest.approx(1.2 * gate_mod.MIN_FLIGHT_MS)
    assert g.ballistic(flight, speed_px=fast_px) is True


def test_bad_gate_arguments():
    with pytest.raises(ValueError, match="camera must be a Camera"):
        CameraGate("camera.json", FPS)
    with pytest.raises(ValueError, match="fps must be a positive number"):
        CameraGate(side_camera(), 0.0)
    tracker = BallTracker(320, 240, FPS)
    with pytest.raises(ValueError, match="camera must be a Camera or None"):
        tracker.update(np.zeros((240, 320, 3), np.uint8), 0.0, 0, camera={"fx": 1})


def test_patch_width():
    disc = np.zeros((40, 40), np.uint8)
    cv2.circle(disc, (20, 20), 5, 1, -1)
    assert patch_width(disc) == pytest.approx(11.0, abs=1.0)          # its diameter, 2 r + 1 px
    bar = np.zeros((40, 80), np.uint8)
    bar[18:22, 10:70] = 1                                             # a streak 4 px wide
    assert patch_width(bar) == pytest.approx(4.0 * 1.155, abs=0.3)
    assert patch_width(np.zeros((5, 5), np.uint8)) == 0.0


def _frames(flight_px, decoy_px, n, start, size=(640, 360)):
    """Grey frames with a white ball on a flight from frame ``start`` and a white decoy (a shirt's logo)."""
    w, h = size
    out = []
    for k in range(n):
        img = np.full((h, w, 3), 60, np.uint8)
        if 0 <= k - start < len(flight_px):
            cv2.circle(img, (int(round(flight_px[k - start][1])), int(round(flight_px[k - start][2]))), 2,
                       (255, 255, 255), -1)                    # a 40 mm ball 8-9 m off at f = 650 px: 3 px
        cv2.circle(img, (int(round(decoy_px[k][0])), int(round(decoy_px[k][1]))), 2, (255, 255, 255), -1)
        out.append(img)
    return out


def test_the_tracker_with_a_camera_reports_the_flight_not_the_drifting_logo():
    cam = Camera.look_at((0.0, -9.0, 4.0), (0.0, 0.0, 0.0), 650.0, 640, 360)
    start, n = 8, 22
    flight = _flight(cam, (-1.3, 0.0, 0.35), (6.5, 0.3, 1.2), 14)
    decoy = [(120 + 4.0 * k, 260 - 1.0 * k) for k in range(n)]      # 4 px/frame: about 1 m/s in the scene
    frames = _frames(flight, decoy, n, start)
    truth = {k + start: (u, v) for k, u, v in flight}

    def run(camera):
        tracker = BallTracker(640, 360, FPS)
        rows = {}
        for k, img in enumerate(frames):
            det = tracker.update(img, k / FPS, k, camera=camera)
            for j in tracker.retracted:
                rows.pop(j, None)
            for d in tracker.recovered + ([det] if det is not None else []):
                if d.kind == "detected":
                    rows[d.index] = (d.u, d.v)
        return rows

    def on_ball(rows):
        return [k for k, p in rows.items() if k in truth and np.hypot(p[0] - truth[k][0], p[1] - truth[k][1]) <= 2.0]

    plain, gated = run(None), run(cam)
    assert len(plain) - len(on_ball(plain)) >= 4              # without a camera the logo is reported
    assert len(on_ball(gated)) >= 9                           # with it, the flight ...
    assert len(on_ball(gated)) == len(gated)                  # ... and nothing on the logo


def test_fall_and_flight_off():
    cam = side_camera()
    g = CameraGate(cam, FPS)
    flight = _flight(cam, (-1.2, 0.0, 0.3), (6.0, 0.5, 1.0), 7)
    X = np.array([-1.2 + 6.0 * 3 / FPS, 0.5 * 3 / FPS, 0.3])
    near, far = g.depths([cam.project(X)])
    depth = float(cam.to_camera(X)[2])
    # gravity alone: the fall is the far depth over the ball's (image acceleration ~ 1 / depth)
    assert g.fall(flight) == pytest.approx(far[0] / depth, rel=0.15)
    assert g.flight_off(flight) < -gate_mod.ACC_TOL               # well inside what drag and lift allow
    steady = [(k, 500.0 + 9.0 * k, 300.0 - 1.0 * k) for k in range(7)]   # a logo on a walking player
    assert abs(g.fall(steady)) < 0.05
    assert g.ballistic(steady) is False
    assert g.fall(steady[:4]) is None and g.flight_off(steady[:4]) is None


def test_a_slow_toss_is_a_flight_if_it_falls():
    cam = side_camera()
    g = CameraGate(cam, FPS)
    toss = _flight(cam, (-1.5, 0.0, 0.2), (0.0, 0.0, 0.3), 7)      # a serve's toss near its top
    speed_px = float(np.median(np.hypot(*np.diff(np.array(toss)[:, 1:], axis=0).T)))
    assert g.speed_ms(toss[-1][1], toss[-1][2], speed_px) < gate_mod.MIN_FLIGHT_MS
    assert g.ballistic(toss, speed_px=speed_px) is True


def test_a_rolled_over_camera_does_not_gate():
    cam = side_camera(650.0)
    cam = Camera(640, 360, 650.0, 650.0, 319.5, 179.5, np.diag([-1.0, -1.0, 1.0]) @ cam.R,
                 np.diag([-1.0, -1.0, 1.0]) @ cam.t)              # turned half round its optical axis
    assert CameraGate(side_camera(), FPS).upright and not CameraGate(cam, FPS).upright
    tracker = BallTracker(640, 360, FPS)
    for k in range(3):
        tracker.update(np.full((360, 640, 3), 60, np.uint8), k / FPS, k, camera=cam)
    assert tracker.gated_frames == 0
    tracker.update(np.full((360, 640, 3), 60, np.uint8), 3 / FPS, 3, camera=side_camera(650.0))
    assert tracker.gated_frames == 1


def test_a_flight_goes_on_through_a_few_unballistic_detections():
    from pipeline.video_annotation.ball2d.tracker import FLEW_RUN, _Kalman, _Track
    tracker = BallTracker(640, 360, FPS)
    tr = _Track(_Kalman(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])))
    assert not tr.flying                                     # never judged
    tr.ballistic, tr.ballistic_run, tr.flew = True, FLEW_RUN, True
    assert tr.flying
    for run in range(1, gate_mod.BALLISTIC_POINTS + 1):      # a bounce near the camera, then a hijack
        tr.ballistic, tr.unballistic_run = False, run
        assert tr.flying == (run < gate_mod.BALLISTIC_POINTS)
    # one called a flight now ranks before one going on through a bounce; both before one never a flight
    now = _Track(_Kalman(np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0]])))
    now.ballistic = True
    grace = _Track(_Kalman(np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0]])))
    grace.ballistic, grace.flew, grace.unballistic_run, grace.hits, grace.colour = False, True, 1, 10, 1.0
    never = _Track(_Kalman(np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0]])))
    never.ballistic, never.hits, never.colour = False, 10, 1.0
    assert sorted([never, grace, now], key=tracker._rank) == [now, grace, never]


def test_the_floor_beside_the_table_is_in_the_gate():
    """A ball bouncing on the floor after the rally, 3.5 m beside the table, is in the floor zone (not in the
    play box); a point over the table is in both; one high beside the table in neither."""
    cam = Camera.look_at((-40.0, 0.0, 12.0), (0.0, 0.0, 0.0), 6000.0, 1280, 720)     # a long end view
    floor_ball = np.array([6.0, -3.5, gate_mod.FLOOR_Z + 0.1])
    uv = cam.project(floor_ball)
    play_only = CameraGate(cam, FPS, volume=gate_mod.PLAY_VOLUME)
    both = CameraGate(cam, FPS)
    assert not np.isfinite(play_only.depths([uv])[0][0])
    near, far = both.depths([uv])
    depth = float(cam.to_camera(floor_ball)[2])
    assert near[0] < depth < far[0]
    assert both.admits(uv[0], uv[1], 3.0) and not play_only.admits(uv[0], uv[1], 3.0)
    # the union's span along a ray through the table's centre is the play box's (the floor zone lies inside it there)
    centre = cam.project(np.zeros(3))
    assert np.allclose(both.depths([centre]), play_only.depths([centre]), rtol=0.05)
    high = cam.project(np.array([0.0, -4.0, 3.0]))          # above the floor zone, beside the play box
    assert not np.isfinite(CameraGate(cam, FPS, volume=gate_mod.FLOOR_VOLUME).depths([high])[0][0])
    with pytest.raises(ValueError, match="volume"):
        CameraGate(cam, FPS, volume=((0.0, 1.0), (0.0, 1.0)))


def test_the_long_fit_finds_the_acceleration_through_a_bounce():
    cam = side_camera()
    g = CameraGate(cam, FPS)
    bounced = _flight(cam, (-1.4, 0.0, 0.45), (6.0, 0.3, 0.5), 12, bounce_at=6)
    acc, rms, _ = g.long_fit(bounced)
    assert rms < 0.3                                              # one kink: the fit takes it
    mid = np.array(bounced)[6, 1:]
    depth = float(cam.to_camera(np.array([-1.4 + 6.0 * 6 / FPS, 0.3 * 6 / FPS, 0.0]))[2])
    assert acc == pytest.approx(g.gravity_px([mid], [depth])[0], abs=0.25)
    assert g.long_flight(bounced) is True
    rng = np.random.default_rng(5)
    noisy = [(f, u + rng.normal(0, 1.0), v + rng.normal(0, 1.0)) for f, u, v in bounced]
    assert g.long_flight(noisy) is True
    assert g.long_fit(bounced[:gate_mod.MIN_LONG_POINTS - 1]) is None
    # a logo on a walking player: steady across the view, bobbing 4 px (3-4 cm) with the gait (2 steps a
    # second); its last 7 points fall as a ball would, the 12 do not
    gait = [(k, 500.0 + 9.0 * k, 300.0 + 4.0 * np.sin(2 * np.pi * 2.0 * k / FPS)) for k in range(12)]
    assert g.fall(gait[-7:]) > gate_mod.MIN_FALL and g.ballistic(gait[-7:]) is True
    assert g.long_flight(gait) is False and g.ballistic(gait) is False
    # two kinks (a bounce and a hit in 12 frames) fit badly: no verdict from the long window
    twice = [(k, 400.0 + 15.0 * k, 300.0 + 25.0 * abs(k - 4) - 20.0 * max(0, k - 8)) for k in range(12)]
    assert g.long_fit(twice)[1] > gate_mod.LONG_RMS_PX and g.long_flight(twice) is None


def test_with_a_camera_speed_counts_less_in_a_tracks_standing():
    """The gate's flight test, not the image speed, tells the ball from a player's part: with a camera a
    track's standing gains GATED_SPEED_STANDING per px/frame, without one SPEED_STANDING."""
    from pipeline.video_annotation.ball2d import tracker as tracker_mod
    cam = Camera.look_at((0.0, -9.0, 4.0), (0.0, 0.0, 0.0), 650.0, 640, 360)
    flight = _flight(cam, (-1.3, 0.0, 0.35), (6.5, 0.3, 1.2), 14)
    frames = _frames(flight, [(120 + 4.0 * k, 260 - 1.0 * k) for k in range(12)], 12, 2)
    standings = {}
    for camera in (None, cam):
        tracker = BallTracker(640, 360, FPS)
        for k, img in enumerate(frames):
            tracker.update(img, k / FPS, k, camera=camera)
        assert tracker._tracks
        standings[camera is None] = [(tr.standing, min(tr.hits, 10) * tr.colour, min(tr.kf.speed, 15.0))
                                     for tr in tracker._tracks]
    for plain, weight in ((True, tracker_mod.SPEED_STANDING), (False, tracker_mod.GATED_SPEED_STANDING)):
        for standing, seen, speed in standings[plain]:
            assert standing == pytest.approx(seen + weight * speed)
    assert tracker_mod.GATED_SPEED_STANDING < tracker_mod.SPEED_STANDING
