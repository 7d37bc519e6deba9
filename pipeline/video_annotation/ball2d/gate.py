"""The camera gate of the 2D ball tracker: what a calibrated camera says a ball can look like.

With the frame's camera known (annotate calibrates a shot before it tracks its
ball), a pixel's ray crosses the gate's volume (GATE_VOLUMES: PLAY_VOLUME, the
box over and round the table where a ball in play flies, and FLOOR_VOLUME, the
floor round it low down, where a ball that left play bounces; table frame, m)
between two depths (the nearest and the farthest of the boxes it crosses);
there a 40 mm ball is between ``diameter_px`` at the far and at the near depth
wide, and gravity pulls its image by between ``gravity_px`` at the
far and at the near depth (px per frame squared, along the image of -z).

- ``CameraGate.admits(u, v, width)`` (``admits_all`` for a frame's candidates at
  once): a candidate whose ray misses the volume,
  or whose blob is wider than a ball at the nearest depth (a shoe, a shirt's
  logo close to the camera) by more than blur and the centroid's spread
  allow (SIZE_TOL times plus SIZE_PX), is not the ball.
- ``CameraGate.ballistic(points)``: whether a track's last detected points are
  a ball flying (gravity and at most DRAG_G times g of drag and lift) with
  at most one bounce or hit between them: the median over consecutive triples
  of the divided second difference's distance from the image's gravity is
  within ACC_TOL px/frame^2 of that bound (a player's part, jumping from one
  highlight to another, is tens of px/frame^2 off; one kink, a bounce, sits in
  at most two of the five triples of BALLISTIC_POINTS points and the median ignores it),
  and it falls (``fall``: the median acceleration along gravity's image direction,
  at least MIN_FALL of gravity's image pull at the far depth, SLOW_FALL for a track
  slower than MIN_FLIGHT_MS across the view: a logo on a walking player's shirt
  moves steadily and does not fall). None while a track has fewer than
  MIN_BALLISTIC_POINTS points. Not contradicted by ``long_flight``: a least-
  squares fit of the last LONG_POINTS detections (one shared image acceleration,
  at most one kink) must pass the same acceleration and fall tests, with a
  tolerance (LONG_ACC_TOL) matched to the fit's much smaller noise; a window that
  fits badly (two kinks: a bounce and a hit) gives no verdict.
A camera that is not ``upright`` (rolled over: a bad calibration) must not gate:
the tracker then runs as without a camera.
"""
from __future__ import annotations

import math

import numpy as np

from pipeline.video_annotation.ball3d.geometry import rays
from pipeline.video_annotation.camera import Camera
from world.ball import GRAVITY, RADIUS
from world.scene import FLOOR_Z, TABLE_LENGTH, TABLE_WIDTH

# x along the table, y across, z up from the playing surface (docs/reference.md §2)
PLAY_VOLUME = ((-TABLE_LENGTH / 2 - 3.5, TABLE_LENGTH / 2 + 3.5), (-TABLE_WIDTH / 2 - 1.5, TABLE_WIDTH / 2 + 1.5),
               (FLOOR_Z + RADIUS, 3.5))
# the floor round the table out to a big event's court (ITTF's minimum playing space is 14 x 7 m): a ball
# that left play bounces there, beside the table, low (from table height it rebounds about half way)
FLOOR_VOLUME = ((-8.0, 8.0), (-4.5, 4.5), (FLOOR_Z + RADIUS, FLOOR_Z + 1.5))
GATE_VOLUMES = (PLAY_VOLUME, FLOOR_VOLUME)
SIZE_TOL = 1.0            # a candidate's blob may be this many times the nearest ball's diameter wide ...
SIZE_PX = 2.0             # ... plus this (px: the bright patch's threshold, blur across a curved path)
DRAG_G = 2.0              # drag and lift pull a ball by at most this many g (drag alone: 1.4 g at 10 m/s; more in a smash)
ACC_TOL = 3.0             # px/frame^2: the centres' own noise in a second difference (1 px each: about 2.4)
MIN_FALL = 0.4            # a flight falls at least this share of gravity's image acceleration at the far depth
MIN_FLIGHT_MS = 1.5       # m/s: slower across the view than this (a player's part drifts) ...
SLOW_FALL = 0.7           # ... a flight must fall at least this share of gravity's image acceleration at the far depth
BALLISTIC_POINTS = 7      # the last detected points of a track the ballistic test looks at ...
MIN_BALLISTIC_POINTS = 6  # ... and the fewest it judges (4 triples: a kink in 2 of them moves the median half way)
LONG_POINTS = 12          # the longer window of the least-squares flight test ...
MIN_LONG_POINTS = 9       # ... judged from this many detections
LONG_RMS_PX = 3.0         # px: a window fitted worse than this (two kinks: a bounce and a hit) is not judged
                          # (a fast ball's centre is off by 2-2.5 px RMS along its streak)
LONG_ACC_TOL = 0.8        # px/frame^2: the fitted acceleration's own noise (about 0.15 px/frame^2 per px over 9-12 points)


def _box_depths(origin: np.ndarray, dirs: np.ndarray, box) -> tuple[np.ndarray, np.ndarray]:
    """(near, far) ray parameters (N,) where rays origin + s dirs (dirs (N, 3))
    cross an axis-aligned box (slab method); near > far where a ray misses it."""
    near = np.zeros(len(dirs))
    far = np.full(len(dirs), np.inf)
    for axis, (lo, hi) in enumerate(box):
        d = dirs[:, axis]
        with np.errstate(divide="ignore", invalid="ignore"):
            a, b = (lo - origin[axis]) / d, (hi - origin[axis]) / d
        flat = np.abs(d) < 1e-12
        inside = lo <= origin[axis] <= hi
        a = np.where(flat, -np.inf if inside else np.inf, a)
        b = np.where(flat, np.inf if inside else -np.inf, b)
        near = np.maximum(near, np.minimum(a, b))
        far = np.minimum(far, np.maximum(a, b))
    return near, far


class CameraGate:
    """A frame's camera and what it allows a ball candidate and track (see the module doc)."""

    def __init__(self, camera: Camera, fps: float, volume=GATE_VOLUMES):
        if not isinstance(camera, Camera):
            raise ValueError(f"camera must be a Camera, got {type(camera).__name__}")
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        # one box ((lo, hi) per axis) or several (their union)
        boxes = (volume,) if np.ndim(volume[0]) == 1 else tuple(volume)
        if not boxes or any(np.shape(box) != (3, 2) or not all(lo < hi for lo, hi in box) for box in boxes):
            raise ValueError(f"volume must be a box ((lo, hi) for x, y, z, lo < hi) or a sequence of them, got {volume!r}")
        self.camera, self.fps, self.volume = camera, float(fps), boxes
        self._down = camera.R @ np.array([0.0, 0.0, -1.0])     # world -z in the camera frame

    @property
    def upright(self) -> bool:
        """Whether the camera has the world's up towards the image's top: a
        broadcast camera always does (the four coplanar corners of an end view
        can calibrate one rolled over, that reprojects them within tens of px:
        it would turn gravity round and put the volume elsewhere)."""
        return bool(self._down[1] > 0.0)

    def depths(self, uv) -> tuple[np.ndarray, np.ndarray]:
        """(near, far) depths (m along the optical axis, (N,)) where the rays of
        pixels uv (N, 2) cross the play volume; NaN where a ray misses it."""
        uv = np.atleast_2d(np.asarray(uv, float))
        ray = np.c_[rays(self.camera, uv), np.ones(len(uv))]   # camera frame, depth 1 (undistorted)
        world = ray @ self.camera.R                              # R^T ray: table-frame directions
        near, far = np.full(len(uv), np.inf), np.full(len(uv), -np.inf)
        for box in self.volume:             # the union's span along each ray (a gap between boxes counts in)
            n, f = _box_depths(self.camera.centre, world, box)
            hit = (f > n) & np.isfinite(f)
            near, far = np.where(hit, np.minimum(near, n), near), np.where(hit, np.maximum(far, f), far)
        miss = ~(far > near) | ~np.isfinite(far)
        return np.where(miss, np.nan, near), np.where(miss, np.nan, far)

    def diameter_px(self, depth) -> np.ndarray:
        """A ball's image diameter (px) at ``depth`` (m)."""
        return 2 * RADIUS * self.camera.fx / np.asarray(depth, float)

    def gravity_px(self, uv, depth) -> np.ndarray:
        """Gravity's image acceleration (N, 2) px/frame^2 of a ball at pixels uv
        (N, 2) and depths (N,): the pixel's motion under g over a frame, twice."""
        uv = np.atleast_2d(np.asarray(uv, float))
        depth = np.asarray(depth, float).reshape(-1)
        X = np.c_[rays(self.camera, uv), np.ones(len(uv))] * depth[:, None]      # camera frame
        g = GRAVITY / self.fps ** 2 * self._down                                # m/frame^2
        Y = X + 0.5 * g
        p0 = X[:, :2] / X[:, 2:] * [self.camera.fx, self.camera.fy]
        p1 = Y[:, :2] / Y[:, 2:] * [self.camera.fx, self.camera.fy]
        return 2 * (p1 - p0)

    def admits(self, u: float, v: float, width: float) -> bool:
        """Whether a candidate at (u, v) with a blob ``width`` px wide (across its
        motion) may be the ball: its ray crosses the play volume and the blob is
        not much wider than the ball at the volume's nearest depth."""
        return bool(self.admits_all([[u, v]], [width])[0])

    def admits_all(self, uv, widths) -> np.ndarray:
        """``admits`` for many candidates at once (bool (N,)): pixels uv (N, 2),
        blob widths (N,); one pass over the volume for a frame's candidates."""
        widths = np.asarray(widths, float).reshape(-1)
        if not len(widths):
            return np.zeros(0, bool)
        near, _ = self.depths(uv)
        ok = np.isfinite(near)
        limit = SIZE_TOL * self.diameter_px(np.maximum(np.where(ok, near, 1.0), 0.1)) + SIZE_PX
        return ok & (widths <= limit)

    def speed_ms(self, u: float, v: float, px_per_frame: float) -> float:
        """The least speed across the view (m/s) of a thing at (u, v) moving
        ``px_per_frame`` in the scene: at the play volume's nearest depth on its
        ray (0 where the ray misses the volume)."""
        near, _ = self.depths([[u, v]])
        if not np.isfinite(near[0]):
            return 0.0
        return float(px_per_frame * max(near[0], 0.1) / self.camera.fx * self.fps)

    def flight_off(self, points) -> float | None:
        """How far (px/frame^2, the median over consecutive triples of a track's
        last detected points ((frame, u, v), oldest first)) the image
        acceleration is from gravity's at any depth in the play volume, less
        what drag and lift allow (DRAG_G g at the nearest depth, plus ACC_TOL):
        at most 0 for a ball's flight with at most one kink; inf where a point's
        ray misses the volume; None with fewer than MIN_BALLISTIC_POINTS points."""
        pts = np.asarray(points, float)[-BALLISTIC_POINTS:]
        if len(pts) < MIN_BALLISTIC_POINTS:
            return None
        f, p = pts[:, 0], pts[:, 1:]
        v01 = (p[1:-1] - p[:-2]) / (f[1:-1] - f[:-2])[:, None]
        v12 = (p[2:] - p[1:-1]) / (f[2:] - f[1:-1])[:, None]
        acc = 2 * (v12 - v01) / (f[2:] - f[:-2])[:, None]       # px/frame^2 at the middle points
        mid = p[1:-1]
        near, far = self.depths(mid)
        if not np.isfinite(near).all():
            return math.inf
        near = np.maximum(near, 0.1)
        g_near, g_far = self.gravity_px(mid, near), self.gravity_px(mid, far)
        # off the nearest image of gravity at some depth in the volume (the segment between the two)
        seg = g_near - g_far
        s = np.clip(np.einsum("ij,ij->i", acc - g_far, seg) / np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-12), 0, 1)
        off = np.linalg.norm(acc - (g_far + s[:, None] * seg), axis=1)
        allowed = DRAG_G * np.linalg.norm(g_near, axis=1) + ACC_TOL
        return float(np.median(off - allowed))

    def fall(self, points) -> float | None:
        """How much a track's last detected points fall: the median over
        consecutive triples of the image acceleration along gravity's image
        direction, over gravity's image acceleration at the volume's far depth
        (a ball about 1, more nearer; a logo on a walking player's shirt about
        0); None with fewer than MIN_BALLISTIC_POINTS points or a ray off the volume."""
        pts = np.asarray(points, float)[-BALLISTIC_POINTS:]
        if len(pts) < MIN_BALLISTIC_POINTS:
            return None
        f, p = pts[:, 0], pts[:, 1:]
        acc = 2 * ((p[2:] - p[1:-1]) / (f[2:] - f[1:-1])[:, None] - (p[1:-1] - p[:-2]) / (f[1:-1] - f[:-2])[:, None]) \
            / (f[2:] - f[:-2])[:, None]
        _, far = self.depths(p[1:-1])
        if not np.isfinite(far).all():
            return None
        g_far = self.gravity_px(p[1:-1], far)
        norm = np.maximum(np.linalg.norm(g_far, axis=1), 1e-9)
        return float(np.median(np.einsum("ij,ij->i", acc, g_far) / norm ** 2))

    def long_fit(self, points) -> tuple[np.ndarray, float, float] | None:
        """A least-squares fit of a track's last LONG_POINTS detections ((frame,
        u, v), oldest first): one image acceleration shared by the whole window
        and at most one kink (a velocity step between two detections: a bounce
        or a hit), the kink where the residual is least. (acceleration (2,)
        px/frame^2, RMS px, the middle frame) or None with fewer than
        MIN_LONG_POINTS points. Over 9-12 points the fitted acceleration is
        about ten times steadier than a second difference of three: a shirt's
        logo bobbing with a player's gait does not fit a fall there."""
        pts = np.asarray(points, float)[-LONG_POINTS:]
        if len(pts) < MIN_LONG_POINTS:
            return None
        t = pts[:, 0] - pts[len(pts) // 2, 0]
        y = pts[:, 1:]                                           # (n, 2)
        base = np.c_[np.ones_like(t), t, 0.5 * t * t]
        pinv = np.linalg.pinv(base)                              # (3, n)
        coef = pinv @ y                                          # (3, 2): the fit without a kink
        resid = y - base @ coef
        # a kink after detection k-1 (3 or more points either side): the hinge column
        # max(t - t[k-1], 0) added, each fitted at once on what the base fit leaves
        ks = np.arange(3, len(pts) - 2)
        hinge = np.maximum(t[None] - t[ks - 1, None], 0.0)      # (K, n)
        h_coef = hinge @ pinv.T                                  # (K, 3)
        h_res = hinge - h_coef @ base.T                          # (K, n)
        step = (h_res @ resid) / np.maximum(np.einsum("kn,kn->k", h_res, h_res), 1e-12)[:, None]   # (K, 2)
        sse = np.r_[np.sum(resid ** 2), np.sum((resid[None] - h_res[:, :, None] * step[:, None]) ** 2, axis=(1, 2))]
        acc = np.r_[coef[2][None], coef[2][None] - h_coef[:, 2:3] * step]   # (K + 1, 2)
        best = int(np.argmin(sse))
        return acc[best], float(np.sqrt(sse[best] / len(pts))), float(pts[len(pts) // 2, 0])

    def long_flight(self, points) -> bool | None:
        """Whether ``long_fit`` of a track's last detections is a ball's flight:
        its acceleration within drag and lift's reach (DRAG_G g at the nearest
        depth, plus LONG_ACC_TOL) of gravity's image at some depth in the
        volume, and falling at least MIN_FALL of gravity's image pull at the far
        depth; None with too few points, a fit worse than LONG_RMS_PX (two kinks
        in the window: a bounce and a hit; the short test judges alone) or the
        middle point's ray off the volume."""
        fit = self.long_fit(points)
        if fit is None or fit[1] > LONG_RMS_PX:
            return None
        acc = fit[0]
        pts = np.asarray(points, float)[-LONG_POINTS:]
        mid = pts[len(pts) // 2, 1:][None]
        near, far = self.depths(mid)
        if not np.isfinite(near[0]):
            return None
        g_near, g_far = self.gravity_px(mid, np.maximum(near, 0.1))[0], self.gravity_px(mid, far)[0]
        seg = g_near - g_far
        s = float(np.clip((acc - g_far) @ seg / max(float(seg @ seg), 1e-12), 0, 1))
        off = float(np.linalg.norm(acc - (g_far + s * seg))) - DRAG_G * float(np.linalg.norm(g_near)) - LONG_ACC_TOL
        fall = float(acc @ g_far) / max(float(g_far @ g_far), 1e-18)
        return bool(off <= 0.0 and fall >= MIN_FALL)

    def ballistic(self, points, speed_px: float | None = None) -> bool | None:
        """Whether a track's last detected points ((frame, u, v), oldest first)
        are a ball's flight with at most one kink (``flight_off`` at most 0,
        falling: ``fall``; not contradicted by ``long_flight``) and, if
        ``speed_px`` (its speed in the scene, px/frame: the image's less the
        camera's motion) is given and under MIN_FLIGHT_MS at the nearest depth,
        falling at least SLOW_FALL (a player's part drifts slower); None with
        fewer than MIN_BALLISTIC_POINTS points."""
        off = self.flight_off(points)
        if off is None:
            return None
        last = points[-1]
        fall = self.fall(points)
        slow = speed_px is not None and self.speed_ms(last[1], last[2], speed_px) < MIN_FLIGHT_MS
        # a slow ball (a serve's toss, a lob's top) falls clearly; a drifting player's part does not
        short = off <= 0.0 and fall is not None and fall >= (SLOW_FALL if slow else MIN_FALL)
        return bool(short and self.long_flight(points) is not False)
