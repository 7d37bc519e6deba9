"""Which 2D ball points a 3D flight explains: the tracker's last check, with each frame's camera.

The camera gate (``gate.CameraGate``) judges a track in the image: its
acceleration within gravity's image pull at some depth on its rays. A
player's shoe or shirt logo moving from rest passes that test over 6-8
frames (it spans every depth the volume allows). A ball is one body in 3D:
its points, seen through their frames' cameras, lie on one flight that stays
in the play volume at a ball's speed. So every run of WINDOW detected points
(spanning at most MAX_SPAN frames) is fitted with a 3D flight (initial
position and velocity, and a constant Magnus pull of at most MAX_LIFT: 9
unknowns; gravity and drag in closed form, ``flight``) by least squares on
the pixel residuals through each point's own camera (a pan and a zoom are in
the cameras; one reference camera would add the shot's camera drift to the
residuals), with positions outside the gate's volume, speeds over MAX_SPEED
and pulls over MAX_LIFT penalised; starts at STARTS x STARTS pairs of depths
along the first and last point's rays through the volume. A window is a
flight when its best fit reprojects within RMS_PX, stays in the volume
(VOLUME_TOL) and keeps to those bounds. Five points (10 residuals for 9
unknowns) is a weak test of the path's shape on its own: what it refuses
is a path that only a ball outside the volume or faster than MAX_SPEED
(moving along the line of sight) would draw, or one that is not smooth.
A point is explained when some window holding it is; at a hit or a
bounce the window ending there and the one starting there each are, and a
point between two turns too close for a window of its own (25 frames/s: a
bounce 4-5 frames after a hit) is kept when explained points lie within
BRACKET frames both before and after it (the rally goes on round it).

``unexplained(points, fps)``: the frames of the detected points that lie in
some window, in no explained one and not bracketed. All windows are fitted
at once (batched Levenberg-Marquardt in numpy).
"""
from __future__ import annotations

import math

import numpy as np

from pipeline.video_annotation.ball2d.gate import GATE_VOLUMES, CameraGate
from pipeline.video_annotation.ball3d.geometry import rays
from pipeline.video_annotation.camera import Camera
from world.ball import AREA, GRAVITY, MASS, BallParams

WINDOW = 5                # detected points a flight window holds ...
MAX_SPAN = 8              # ... within this many frames (a miss or two between them)
BRACKET = 9               # frames: an unexplained point with explained ones this near before and after is kept
STARTS = (0.15, 0.5, 0.85)   # shares of the volume's depth span on the first and the last ray (all pairs)
RMS_PX = 1.5              # px: a flight's window reprojects within this (a ball's centre: about 0.1-0.5 px on real clips)
VOLUME_TOL = 0.15         # m: a flight may leave the gate's volume by this (the volume's edges are not walls)
MAX_SPEED = 25.0          # m/s: a broadcast rally's ball (smashes leave the racket at up to about 30; drag takes
                          # a few m/s within 0.2 s); fitted to the clips: test_01's shirt logo needs 36 (see results)
MAX_LIFT = 1.0 * GRAVITY  # m/s^2: spin's Magnus pull (a hard topspin at 10-15 m/s: about 0.7-1 g)
OUT_WEIGHT = 100.0        # px of residual per m outside the volume or m/s over MAX_SPEED (the fit's penalty)
ITERATIONS = 25           # Levenberg-Marquardt steps (4 x 4 starts and 40 steps: the same verdicts on both clips)
# drag per unit speed (1/m): the ball model's quadratic drag, a = -DRAG |v| v
DRAG = BallParams().air_density * AREA * BallParams().drag_coefficient / (2.0 * MASS)


def flight(p0: np.ndarray, v0: np.ndarray, t: np.ndarray, lift: np.ndarray | None = None) -> np.ndarray:
    """Positions (N, K, 3) at times t (N, K) s of balls from p0, v0 (N, 3)
    under gravity, quadratic drag and a constant ``lift`` (N, 3) m/s^2 (spin's
    Magnus force, held over the window). Closed form: the speed decays as
    |v0| / (1 + c t) (c = DRAG |v0|, drag along the launch velocity), and the
    fall, dragged at that rate, is -g (t^2 / 4 + (t - ln(1 + c t) / c) / (2 c))
    (from (1 + c t) w' + c w = -g (1 + c t)); exact without drag; against the
    ball model's flown (no spin) over a window's 0.32 s: within 5-11 mm (the most on a slow lob, whose
    speed gravity changes most; tests/test_video_ball_flights.py): about a pixel, and smooth (the fitted
    Magnus term takes most of it up), at a broadcast camera's 8-12 m."""
    c = DRAG * np.linalg.norm(v0, axis=1)[:, None]                      # (N, 1)
    c = np.maximum(c, 1e-6)
    log = np.log1p(c * t)
    along = (log / c)[..., None] * v0[:, None, :]
    fall = GRAVITY * (t * t / 4 + (t - log / c) / (2 * c))
    out = p0[:, None, :] + along
    out[..., 2] -= fall
    if lift is not None:
        out += 0.5 * (t * t)[..., None] * lift[:, None, :]
    return out


def _project(X, cams):
    """Pixels (N, K, 2) of points X (N, K, 3), each through its own camera
    (cams: R (N, K, 3, 3), t (N, K, 3), f (N, K, 2), c (N, K, 2), k1 (N, K))."""
    R, t, f, c, k1 = cams
    Xc = np.einsum("nkij,nkj->nki", R, X) + t
    z = np.maximum(Xc[..., 2], 0.05)                  # behind the camera: far off, not NaN
    xy = Xc[..., :2] / z[..., None]
    r2 = (xy * xy).sum(-1)
    return f * xy * (1 + k1 * r2)[..., None] + c


def _outside(X, boxes):
    """Distance (N, K) m of points X (N, K, 3) from the union of the boxes."""
    best = None
    for box in boxes:
        lo, hi = np.array([b[0] for b in box]), np.array([b[1] for b in box])
        d = np.linalg.norm(np.maximum(np.maximum(lo - X, X - hi), 0.0), axis=-1)
        best = d if best is None else np.minimum(best, d)
    return best


def _residuals(q, t, uv, cams, boxes):
    """(N, M) residuals of parameters q (N, 9): pixels, then the penalties."""
    X = flight(q[:, :3], q[:, 3:6], t, q[:, 6:])
    px = (_project(X, cams) - uv).reshape(len(q), -1)
    out = np.maximum(_outside(X, boxes) - VOLUME_TOL, 0.0) * OUT_WEIGHT
    fast = np.maximum(np.linalg.norm(q[:, 3:6], axis=1) - MAX_SPEED, 0.0)[:, None] * OUT_WEIGHT
    spin = np.maximum(np.linalg.norm(q[:, 6:], axis=1) - MAX_LIFT, 0.0)[:, None] * OUT_WEIGHT
    return np.concatenate([px, out, fast, spin], axis=1)


def _levenberg_marquardt(q, args, iterations=ITERATIONS):
    """Batched LM on independent problems q (N, P); forward-difference Jacobians."""
    r = _residuals(q, *args)
    cost = (r * r).sum(1)
    lam = np.full(len(q), 1e-3)
    steps = np.array([1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2])[:q.shape[1]]
    eye = np.eye(q.shape[1])
    for _ in range(iterations):
        cols = []
        for j in range(q.shape[1]):
            dq = q.copy()
            dq[:, j] += steps[j]
            cols.append((_residuals(dq, *args) - r) / steps[j])
        J = np.stack(cols, axis=2)                       # (N, M, P)
        JtJ = np.einsum("nmi,nmj->nij", J, J)
        g = np.einsum("nmi,nm->ni", J, r)
        A = JtJ + lam[:, None, None] * (eye * np.maximum(np.diagonal(JtJ, axis1=1, axis2=2), 1e-9)[:, None, :])
        try:
            delta = -np.linalg.solve(A, g[..., None])[..., 0]
        except np.linalg.LinAlgError:
            delta = -np.stack([np.linalg.lstsq(a, b, rcond=None)[0] for a, b in zip(A, g)])
        trial = q + delta
        rt = _residuals(trial, *args)
        ct = (rt * rt).sum(1)
        better = np.isfinite(ct) & (ct < cost)
        q = np.where(better[:, None], trial, q)
        r = np.where(better[:, None], rt, r)
        cost = np.where(better, ct, cost)
        lam = np.where(better, lam / 3, lam * 4)
    return q, r


def _world(camera: Camera, uv, depth):
    """Table-frame point at ``depth`` (m along the optical axis) on pixel uv's ray."""
    ray = np.r_[rays(camera, np.asarray(uv, float)[None])[0], 1.0] * depth
    return camera.R.T @ (ray - camera.t)


def fit_windows(windows, fps: float, boxes=GATE_VOLUMES) -> list[dict]:
    """Each window ((frame, u, v, camera) rows, oldest first, all of one
    length) fitted with a flight from every start; per window the best fit's
    ``rms_px``, ``inside`` (never more than VOLUME_TOL out of the volume),
    ``speed`` (m/s at the first point) and ``ok`` (a flight)."""
    if not windows:
        return []
    K = len(windows[0])
    problems, t_rows, uv_rows, cam_rows, owner = [], [], [], [], []
    for w, rows in enumerate(windows):
        frames = np.array([r[0] for r in rows], float)
        uv = np.array([[r[1], r[2]] for r in rows], float)
        cams = [r[3] for r in rows]
        t = (frames - frames[0]) / fps
        (n0,), (f0,) = CameraGate(cams[0], fps, boxes).depths(uv[:1])
        (n1,), (f1,) = CameraGate(cams[-1], fps, boxes).depths(uv[-1:])
        if not (np.isfinite(n0) and np.isfinite(n1)):
            continue
        cam = (np.stack([c.R for c in cams]), np.stack([c.t for c in cams]),
               np.array([[c.fx, c.fy] for c in cams]), np.array([[c.cx, c.cy] for c in cams]),
               np.array([c.dist[0] if len(c.dist) else 0.0 for c in cams]))
        for s0 in STARTS:
            p0 = _world(cams[0], uv[0], n0 + s0 * (f0 - n0))
            for s1 in STARTS:
                p1 = _world(cams[-1], uv[-1], n1 + s1 * (f1 - n1))
                v0 = (p1 - p0) / t[-1] + np.array([0.0, 0.0, 0.5 * GRAVITY * t[-1]])
                problems.append(np.r_[p0, v0, 0.0, 0.0, 0.0])
                t_rows.append(t)
                uv_rows.append(uv)
                cam_rows.append(cam)
                owner.append(w)
    out = [{"rms_px": math.inf, "inside": False, "speed": math.nan, "ok": False} for _ in windows]
    if not problems:
        return out
    q = np.array(problems)
    cams = tuple(np.stack([c[i] for c in cam_rows]) for i in range(5))
    args = (np.array(t_rows), np.array(uv_rows), cams, boxes)
    q, r = _levenberg_marquardt(q, args)
    px = r[:, :2 * K]
    rms = np.sqrt((px * px).sum(1) / K)                 # px per point (both axes)
    X = flight(q[:, :3], q[:, 3:6], args[0], q[:, 6:])
    inside = _outside(X, boxes).max(1) <= VOLUME_TOL + 1e-6
    speed = np.linalg.norm(q[:, 3:6], axis=1)
    good = inside & (speed <= MAX_SPEED * 1.01) & (np.linalg.norm(q[:, 6:], axis=1) <= MAX_LIFT * 1.01)
    for i, w in enumerate(owner):
        key = (not good[i], rms[i])
        cur = out[w]
        if cur.get("_key") is None or key < cur["_key"]:
            out[w] = {"rms_px": float(rms[i]), "inside": bool(inside[i]), "speed": float(speed[i]),
                      "ok": bool(good[i] and rms[i] <= RMS_PX), "_key": key}
    for o in out:
        o.pop("_key", None)
    return out


def windows_of(points) -> list[list]:
    """The runs of WINDOW consecutive points ((frame, u, v, camera), by frame)
    spanning at most MAX_SPAN frames."""
    return [points[i:i + WINDOW] for i in range(len(points) - WINDOW + 1)
            if points[i + WINDOW - 1][0] - points[i][0] <= MAX_SPAN]


def unexplained(points, fps: float, boxes=GATE_VOLUMES) -> list[int]:
    """Frames of the detected points ((frame, u, v, camera) with an upright
    camera, any order) that lie in some window but in no window a flight
    explains and have no explained point within BRACKET frames on both sides
    (see the module doc); points in no window are not judged."""
    points = sorted(points, key=lambda p: p[0])
    wins = windows_of(points)
    fits = fit_windows(wins, fps, boxes)
    judged, explained = set(), set()
    for rows, fit in zip(wins, fits):
        frames = {r[0] for r in rows}
        judged |= frames
        if fit["ok"]:
            explained |= frames
    seen = np.array(sorted(explained), int)

    def bracketed(f):
        before = seen[(seen < f) & (seen >= f - BRACKET)]
        after = seen[(seen > f) & (seen <= f + BRACKET)]
        return len(before) > 0 and len(after) > 0

    return sorted(f for f in judged - explained if not bracketed(f))
