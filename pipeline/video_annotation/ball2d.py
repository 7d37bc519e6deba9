"""Detect and track the ball in broadcast frames (2D, pixels).

Streaming API::

    tracker = BallTracker(width, height, fps, table_mask=None)
    for frame in video:                                   # video_io.Frame or images
        det = tracker.update(frame.image, frame.time, frame.index)   # Detection or None
        tracker.recovered                                 # earlier frames' points this update settled
        tracker.retracted                                 # earlier frames whose points it withdrew

``track_ball(frames, fps) -> BallTrack`` runs it over an iterable of frames
(arrays frame, t, u, v, conf, kind), ``write_track_csv(track, path)`` writes
the ``ball3d.read_track`` CSV (t,u,v,conf, plus frame and kind columns),
atomically. Memory is O(1) in the clip length (two past frames at reduced
size, the last three frames' candidates, at most MAX_TRACKS hypotheses of
HISTORY points each).

Candidates, per frame. The ball is small, bright, ball coloured and moving:
- motion, at half size from about 720p up (speed): where the image became
  brighter than both one and two frames before (the signed double
  difference > DIFF_THRESH grey levels), so the ball's old positions and
  still things (the scoreboard, the table's lines) drop out; on the first
  frame after a cut, than the one frame before;
- colour: a blob is kept if its brightest pixels are ball coloured (orange:
  hue 4-24, saturation >= 145; white: unsaturated and bright, or bluish
  over the blue table; skin and wood of the players are less saturated) or
  if the object's pixels (below) changed the way an orange ball changes a
  pixel (red up, blue down: a blurred, washed-out streak keeps that; a
  player's part moving over the floor changes the pixels round it that
  way, not its highlight); the score 0..1 is the fraction that do, under
  MIN_COLOUR the blob is dropped;
- shape: in a window round the blob, the connected patch of ``_ballness``
  (how far a pixel's colour went from the window's background towards a
  ball colour, white or orange, less how far off that line: a washed-out
  streak keeps its share of the contrast, the red blade and skin do not)
  round its peak, above half-way from the window's border level to the
  peak, must not reach the border (lines, the net, a player's edge do) and
  holds at least MIN_PATCH px (not a speck); its weighted centroid is the
  ball's centre: the whole ball, and a
  blur streak's middle (mid-exposure). If it does reach the border, the
  same test on the pixels that moved: a "weak" candidate (a ball over a
  table line or a white shirt; also a line's edge sliding in a pan), which
  feeds a believed track only near its prediction (WEAK_GATE of its gate),
  at most MAX_WEAK_RUN frames in a row, and starts one only as one of its
  two earlier points (the ball coming out from behind a player's head).
  Blobs up to
  ``max_area`` px;
- faint: a fast white ball over the floor is a pale grey streak, under
  the white colour class; a fast orange one hardly raises the grey level
  (under the motion mask). Where a track may take it (one that lost the
  ball, or follows a fast one: near it), the pixels that rose the way a
  white ball's cover raises them (every channel by a like share of its
  room to white, ``_white_change``), or changed the orange way since both
  earlier frames (``_change_colour``), make candidates too, if their patch is
  a streak (FAINT_LENGTH px long, FAINT_ELONG times longer than wide).
  A highlight sliding over a player rises that way too, so a faint
  candidate never starts a track and feeds a believed one (or a restart)
  only when it lies along the motion (FAINT_ANGLE) of a fast ball
  (FAINT_SPEED);
- ``table_mask`` (bool (H, W), optional): where the ball may be;
  candidates outside it are dropped.
A frame where over CUT_FRACTION of the pixels change is a shot cut: the
history and the tracks restart.

Tracker: up to MAX_TRACKS hypotheses, each a constant-acceleration Kalman
filter per image axis (pixels, frames). A track starts from a candidate now
and one in each of two of the last three frames (one frame may be missing)
that move consistently (speed under ``max_speed`` px/frame, off a straight
line by under START_ACCEL plus START_ACCEL_SPEED times the speed
px/frame^2, mostly ball coloured: at most one weakly coloured or weak). Each frame the
tracks, best first, take the candidate nearest their prediction inside the
gate (GATE_PX + GATE_SPEED * speed + GATE_MISS * missed frames: hits and
bounces change the velocity at once) if it is at least TRACK_COLOUR ball
coloured; a track that misses more than ``max_bridge`` frames ends.
Restarts, before that: a hit or a bounce turns the ball at once, so the
prediction runs the wrong way and the candidates the ball leaves are off
the gate (or taken by the paddle's track). A track of RESTART_HITS
detections (a fast ball in a close-up is seen in few frames) that missed
the last frames is restarted from its last detection c0 through a
candidate c1 since and one now, c2, when c0 -> c1 fits a corner path (on
with the track's velocity, then with c1 -> c2's; within KINK_PX, or
KINK_SIZE times the root of c1's blob area for a big ball, plus gravity's
drift, c0 at most KINK_BACK frames back); c1 and c2 may be taken
back from a track of less standing; c2 may be weak (a streak over a
table line) only right after c1 and on a corner within KINK_PX. The
restart keeps the track's points
and standing, so the turned ball is reported from the second frame after
the hit. Reporting: the best track (score: hits times colour, plus speed:
a ball flies, a player's highlight drifts; less per miss) with MIN_HITS
detections reports its detection; on a change of track its recent points
replace the previous one's. While the reported track is alive but missing
the ball, another takes over only if it beats that track's score without
the miss penalty: a miss is reported rather than something else that
lines up (downstream bridges misses). A gap a track bridges is reported
when it finds the ball again
(``recovered``), the points on the chord between the two detections; a
track that never does reports no guesses. Confidence: detected points
0.5..1 from the candidate's colour score and its distance to the
prediction; bridged points 0.4 * 0.7^k at the k-th missed frame.

Evaluation against fixture truth: ``track_counts`` and ``f1_of`` (used by the
tests and bench/bench_ball2d.py).
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable

import cv2
import numpy as np

DIFF_THRESH = 22          # grey levels: the ball is this much brighter than before
LAGS = (1, 2)             # frames back it is compared with
MIN_PATCH = 8             # px: the ball's bright patch at full size is at least this big
MIN_AREA = 2              # px
BALL_BGR = np.array([(255, 255, 255), (0, 128, 255)], np.float32)   # white, orange (nominal)
OFF_WEIGHT = 1.0          # ballness: colour change off the ball-colour line counts against, this much
MAX_EDGE_FRACTION = 0.0   # of a candidate window's border that may be bright (else not a compact object)
WHITE_ALIKE = 0.6         # a white ball's cover raises a pixel's channels alike: least / most share of their room
FAINT_LENGTH = 16         # px: a faint candidate is a streak at least this long ...
FAINT_ELONG = 2.0         # ... this many times longer than wide ...
FAINT_SPEED = 0.012       # ... of a ball faster than this share of the image diagonal per frame at 50 frames/s ...
FAINT_ANGLE = 20.0        # ... moving along it (degrees)
MIN_COLOUR = 0.25         # candidates less ball-coloured than this are dropped
TRACK_COLOUR = 0.45       # and a live track takes only candidates at least this ball-coloured
CUT_FRACTION = 0.08       # changed pixels of a shot cut
START_ACCEL = 6.0         # px/frame^2: three starting points must be near a line ...
START_ACCEL_SPEED = 0.1   # ... plus this per px/frame of speed (a fast ball slows, or is drawn off its centre)
GATE_PX = 8.0             # px: gate around the prediction ...
GATE_SPEED = 0.5          # ... plus this times the speed in px/frame
GATE_MISS = 6.0           # ... plus this per missed frame
MAX_TRACKS = 4            # hypotheses kept at once
HISTORY = 8               # points each keeps (reported when it becomes the best)
MAX_WEAK_RUN = 2          # a track takes at most this many weak candidates in a row ...
WEAK_GATE = 0.5           # ... each within this share of its gate
MIN_HITS = 4              # detections before a track is believed (its earlier points come back then)
RESTART_HITS = 3          # detections a track needs to be restarted at a turn (a close-up shows a fast ball briefly)
KINK_PX = 4.0             # px: a restart's first point may miss the corner of its two straight flights by this
KINK_SIZE = 0.4           # ... or this times the root of its blob area, if more (a close-up's big ball)
KINK_BACK = 4             # frames: a restart's corner point lies at most this far back
MEAS_SIGMA = 1.0          # px: candidate centre noise
ACCEL_SIGMA = 1.5         # px/frame^2: process noise (jerk integrated over a frame)


@dataclasses.dataclass
class Detection:
    index: int
    t: float
    u: float
    v: float
    conf: float
    kind: str                 # "detected" or "bridged"


@dataclasses.dataclass
class BallTrack:
    frame: np.ndarray         # (N,) int frame index
    t: np.ndarray             # (N,) s
    u: np.ndarray             # (N,) px
    v: np.ndarray
    conf: np.ndarray          # (N,) 0..1
    kind: np.ndarray          # (N,) str "detected"/"bridged"

    def __len__(self) -> int:
        return len(self.frame)


@dataclasses.dataclass
class _Candidate:
    u: float
    v: float
    area: int
    colour: float             # 0..1 ball-colour score
    weak: bool = False        # found on its moved pixels only: may feed a believed track, never start one
    faint: bool = False       # a pale streak found by its white change only: see BallTracker._along
    axis: tuple = (1.0, 0.0)  # a faint one's patch: major axis (unit) and elongation
    elong: float = 1.0
    owner: object = dataclasses.field(default=None, compare=False, repr=False)   # the track that took it


def _ballness(patch: np.ndarray) -> np.ndarray:
    """float32 image of a window, high on the ball: how far each pixel's
    colour went from the window's background (its border's median colour)
    towards a ball colour (BALL_BGR, the better of the two), less how far
    it went off that direction. A ball covering a share a of a pixel moves
    it a of the way along that line, so a washed-out streak (a fast ball
    over the floor) still stands out by a times the colour distance; the
    red paddle, skin and wood, off the line, do not."""
    p = patch.astype(np.float32)
    border = np.concatenate([p[0], p[-1], p[1:-1, 0], p[1:-1, -1]])
    level = np.partition(border, len(border) // 2, axis=0)[len(border) // 2]     # the median, fast
    d = p - level
    dd = np.einsum("...c,...c->...", d, d)
    best = np.full(p.shape[:2], -255.0, np.float32)
    for colour in BALL_BGR:
        way = colour - level
        norm = float(np.sqrt(way @ way))
        if norm < 1.0:
            continue
        along = d @ (way / norm)
        off = np.sqrt(np.maximum(dd - along * along, 0.0))      # the rest of the change, off that line
        best = np.maximum(best, along - OFF_WEIGHT * off)
    return best


def _object(win: np.ndarray, moved=None):
    """(weights, mask, weak) of the compact bright object in a window, or None: the
    connected pixels round the peak above half-way from the border's level to
    the peak (other bright things may share the window), none of them on the
    border; the peak at least DIFF_THRESH above the level. If that patch
    reaches the border and ``moved`` (a function giving the window's pixels
    that became brighter, bool) is given, the same test on the moved bright
    pixels alone (the third value, weak, is then True): a ball over a table
    line or in front of a white shirt joins them in brightness but not in
    motion."""
    border = np.concatenate([win[0], win[-1], win[1:-1, 0], win[1:-1, -1]])
    level = float(np.median(border))
    peak = float(win.max())
    if peak - level < DIFF_THRESH:
        return None
    bright = (win > 0.5 * (level + peak)).astype(np.uint8)
    found, weak = _patch(win, bright), False
    if found is None and moved is not None:
        moved = moved()
    if found is None and moved is not None and moved.any():
        peak = float(win[moved].max())
        if peak - level < DIFF_THRESH:
            return None
        found = _patch(np.where(moved, win, 0), ((win > 0.5 * (level + peak)) & moved).astype(np.uint8))
        weak = True
    if found is None:
        return None
    return np.where(found, win - level, 0.0), found, weak


def _patch(win, bright):
    """The bright patch (bool mask) holding the window's peak, None if it reaches
    the border or is smaller than MIN_PATCH px (a speck: a paddle's marking, noise)."""
    _, lab = cv2.connectedComponents(bright, connectivity=8)
    bright = lab == lab.flat[int(np.argmax(win))]
    edge = np.concatenate([bright[0], bright[-1], bright[1:-1, 0], bright[1:-1, -1]])
    if edge.mean() > MAX_EDGE_FRACTION or np.count_nonzero(bright) < MIN_PATCH:
        return None
    return bright


def _change_colour(now: np.ndarray, before: np.ndarray) -> np.ndarray:
    """uint8 mask of pixels whose change from ``before`` to ``now`` (BGR) is
    the change an orange ball brings (the ball's colour minus the
    background's, scaled by how much of the pixel it covers): red up, green
    not much down, blue down. A blurred orange streak keeps that even where
    its own colour is washed out; a player getting brighter (shading, skin,
    wood) raises blue too. (A white ball's change looks like a player's
    brightening over the blue table, so white is judged by its colour only.)"""
    d = now.astype(np.int16) - before.astype(np.int16)
    db, dg, dr = d[..., 0], d[..., 1], d[..., 2]
    orange = (dr > DIFF_THRESH) & (20 * db < -3 * dr) & (5 * dg > -dr)
    return orange.astype(np.uint8) * 255


def _white_change(now: np.ndarray, before: np.ndarray) -> np.ndarray:
    """uint8 mask of pixels that changed from ``before`` to ``now`` (BGR) the
    way a white ball's cover changes them: every channel up by the same share
    of its room to white (least share at least WHITE_ALIKE of the most), at
    least DIFF_THRESH grey levels. A washed-out white streak over the floor
    or the table does; so does a highlight sliding over a player, so these
    only make faint candidates (see the module doc)."""
    d = cv2.subtract(now, before)                    # the rise per channel, 0 where it fell
    b, g, r = cv2.split(d)
    cand = np.flatnonzero(cv2.min(cv2.min(b, g), r).reshape(-1) > DIFF_THRESH)   # few: the exact test on them only
    out = np.zeros(now.shape[:2], np.uint8)
    if len(cand):
        rise = d.reshape(-1, 3)[cand].astype(np.float32)
        share = rise / (256.0 - before.reshape(-1, 3)[cand].astype(np.float32))
        out.reshape(-1)[cand[share.min(1) >= WHITE_ALIKE * share.max(1)]] = 255
    return out


def _streak_axis(mask: np.ndarray) -> tuple[np.ndarray, float]:
    """(unit major axis (u, v), elongation: the root of the ratio of the
    second moments along and across it) of a patch."""
    m = cv2.moments(mask.astype(np.uint8), binaryImage=True)
    if m["m00"] < 2:
        return np.array([1.0, 0.0]), 1.0
    a, b, c = m["mu20"] / m["m00"], m["mu11"] / m["m00"], m["mu02"] / m["m00"]
    half, mid = math.hypot((a - c) / 2, b), (a + c) / 2
    angle = 0.5 * math.atan2(2 * b, a - c)
    return np.array([math.cos(angle), math.sin(angle)]), math.sqrt(max(mid + half, 0.0) / max(mid - half, 0.25))


class _Kalman:
    """Constant acceleration, both axes share the matrices; units px and frames."""

    def __init__(self, p3: np.ndarray):
        # p3: (3, 2) consecutive positions, oldest first
        vel = p3[2] - p3[1]
        acc = p3[2] - 2 * p3[1] + p3[0]
        self.x = np.stack([p3[2], vel, acc])              # (3, 2): pos, vel, acc
        self.P = np.diag([MEAS_SIGMA ** 2, 2 * MEAS_SIGMA ** 2, 6 * MEAS_SIGMA ** 2])
        self.F = np.array([[1, 1, 0.5], [0, 1, 1], [0, 0, 1.0]])
        g = np.array([[1 / 6], [0.5], [1.0]])
        self.Q = ACCEL_SIGMA ** 2 * (g @ g.T)

    def predict(self):
        self.x = self.F @ self.x
        self.P = self.F @ self.P @ self.F.T + self.Q
        return self.x[0]

    def update(self, z):
        S = self.P[0, 0] + MEAS_SIGMA ** 2
        K = self.P[:, 0] / S
        self.x = self.x + K[:, None] * (np.asarray(z) - self.x[0])[None]
        self.P = self.P - np.outer(K, self.P[0])

    @property
    def speed(self) -> float:
        return float(np.linalg.norm(self.x[1]))


def _check_frame(frame, width, height) -> np.ndarray:
    if not isinstance(frame, np.ndarray):
        raise ValueError(f"frame must be a numpy array (H, W, 3) uint8 BGR, got {type(frame).__name__}")
    if frame.dtype != np.uint8:
        raise ValueError(f"frame must be uint8 BGR, got dtype {frame.dtype}")
    if frame.shape != (height, width, 3):
        raise ValueError(f"frame must have shape ({height}, {width}, 3), got {frame.shape}")
    return frame


class BallTracker:
    """Streaming ball detector and tracker (see the module doc)."""

    def __init__(self, width: int, height: int, fps: float, table_mask: np.ndarray | None = None,
                 max_bridge: int = 5, max_area: int | None = None, max_speed: float | None = None):
        for name, val in (("width", width), ("height", height)):
            if not isinstance(val, (int, np.integer)) or val < 16:
                raise ValueError(f"{name} must be a whole number of pixels >= 16, got {val!r}")
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        if table_mask is not None:
            table_mask = np.asarray(table_mask)
            if table_mask.shape != (height, width):
                raise ValueError(f"table_mask must have shape ({height}, {width}), got {table_mask.shape}")
            table_mask = table_mask.astype(bool)
        self.width, self.height, self.fps = int(width), int(height), float(fps)
        self.table_mask = table_mask
        self.ds = 2 if width >= 960 else 1          # motion at half size from about 720p up
        self.max_bridge = int(max_bridge)
        diag = math.hypot(width, height)
        # the largest blob: a blurred ball streak at 1080p is a few hundred px
        self.max_area = int(max_area if max_area is not None else 0.003 * width * height)
        # fastest image motion: a 30 m/s smash seen across the frame
        self.max_speed = float(max_speed if max_speed is not None else 0.1 * diag * 50 / fps)
        self.faint_speed = FAINT_SPEED * diag * 50 / fps
        self.reset()

    def reset(self) -> None:
        self._grey: list[np.ndarray] = []           # the last LAGS[-1] grey frames (reduced size)
        self._small: list[np.ndarray] = []          # and in colour
        # the last three frames' candidates: (index, t, those no track took, all)
        self._cands: list[tuple[int, float, list[_Candidate], list[_Candidate]]] = []
        self._tracks: list[_Track] = []
        self._shown: _Track | None = None          # the track reported last
        self._shown_index = -1                      # and the frame it last reported
        self.recovered: list[Detection] = []
        self.retracted: list[int] = []

    # ---------------------------------------------------------------- candidates
    def _candidates(self, frame, small) -> tuple[list[_Candidate], np.ndarray] | None:
        """(Ball candidates of this frame, its reduced-size grey image); None at
        a shot cut. The motion and colour masks are computed at 1 / self.ds of
        the size (speed), the centre and the colour score at full size."""
        # one frame back only on the first frame after a cut (its ball is then seen a frame sooner)
        g1, g2 = (self._grey[-min(lag, len(self._grey))] for lag in LAGS)
        sgrey = cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)
        if np.count_nonzero(cv2.absdiff(sgrey[::2, ::2], g1[::2, ::2]) > 40) > CUT_FRACTION * sgrey[::2, ::2].size:
            return None
        # saturating subtraction: only what became brighter than both frames before counts
        moving = cv2.min(cv2.subtract(sgrey, g1), cv2.subtract(sgrey, g2))
        _, mask = cv2.threshold(moving, DIFF_THRESH, 255, cv2.THRESH_BINARY)
        hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
        coloured = cv2.inRange(hsv, (4, 120, 110), (24, 255, 255))          # loose: refined below
        coloured |= cv2.inRange(hsv, (0, 0, 150), (180, 80, 255))
        coloured |= cv2.inRange(hsv, (95, 0, 140), (130, 140, 255))
        changed = _change_colour(small, self._small[0])
        moving = mask
        mask = cv2.dilate(mask & (coloured | changed), np.ones((3, 3), np.uint8))
        n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        ds = self.ds
        area = stats[1:, cv2.CC_STAT_AREA] * ds * ds
        side = np.maximum(stats[1:, cv2.CC_STAT_WIDTH], stats[1:, cv2.CC_STAT_HEIGHT]) * ds
        keep = np.flatnonzero((area >= MIN_AREA) & (area <= self.max_area) & (side <= 4 * math.sqrt(self.max_area))) + 1
        out = []
        strict = cv2.inRange(hsv, (4, 145, 120), (24, 255, 255))           # _colour's classes, reduced size
        strict |= cv2.inRange(hsv, (0, 0, 170), (180, 50, 255))
        strict |= cv2.inRange(hsv, (95, 0, 150), (130, 130, 255))
        for k in keep:
            # ball coloured itself, or what changed there changed the way a
            # passing ball changes a pixel (a blurred streak keeps little colour)
            sx, sy, sw, sh = stats[k, :4]
            mov = moving[sy:sy + sh, sx:sx + sw] > 0
            if not mov.any():
                continue
            chg = float(np.mean(changed[sy:sy + sh, sx:sx + sw][mov] > 0))
            if max(chg, float(np.mean(strict[sy:sy + sh, sx:sx + sw][mov] > 0))) < 0.5 * MIN_COLOUR:
                continue                                 # cheap test first: most player blobs stop here
            x, y, w, h, a = stats[k] * ds
            found = self._centre(frame, x, y, w, h, moving)
            if found is None:
                continue
            u, v, sl, bright, weak = found
            # the change test on the object itself: a player's part moving over
            # the floor changes pixels the orange way too, its highlight does not
            ys, xs = np.nonzero(bright)
            chg = float(np.mean(changed[(ys + sl[0].start) // ds, (xs + sl[1].start) // ds] > 0))
            colour = max(self._colour(frame[sl], bright), chg)
            if colour < MIN_COLOUR:
                continue
            if self.table_mask is not None and not self.table_mask[min(int(round(v)), self.height - 1),
                                                                   min(int(round(u)), self.width - 1)]:
                continue
            out.append(_Candidate(u, v, int(a), colour, weak))
        # faint candidates only near a track that may take them (speed): round the
        # prediction of one following a fast ball, within reach of the last point of one that lost it
        near = []
        for tr in self._tracks:
            last = next((d for d in reversed(tr.history) if d.kind == "detected"), None)
            if tr.hits >= RESTART_HITS and tr.missed and last is not None:
                near.append((last.u, last.v, self.max_speed * (tr.missed + 1)))
            elif tr.hits >= MIN_HITS and tr.kf.speed >= self.faint_speed:
                pred = tr.kf.x[0] + tr.kf.x[1]
                gate = GATE_PX + GATE_SPEED * tr.kf.speed
                if not any(math.hypot(c.u - pred[0], c.v - pred[1]) <= gate for c in out):   # else it has one
                    near.append((pred[0], pred[1], gate + tr.kf.speed))
        if near:
            out += [f for f in self._faint(frame, small, moving, near)
                    if all(math.hypot(f.u - c.u, f.v - c.v) > GATE_PX for c in out)]     # not one found already
        return out, sgrey

    def _faint(self, frame, small, moving, near) -> list[_Candidate]:
        """Faint candidates: pale, elongated streaks where the pixels rose the
        way a white ball's cover raises them (``_white_change``) or changed
        the way an orange ball's does since both earlier frames
        (``_change_colour``), inside one of the circles ``near`` ((u, v,
        radius) px). A fast ball washed out into the floor (after a hit, a
        smash) is found only this way."""
        ds = self.ds
        hs, ws = small.shape[:2]          # only round the circles (speed): reduced-size box of them all
        x0 = max(0, int(min(u - r for u, _, r in near) // ds))
        y0 = max(0, int(min(v - r for _, v, r in near) // ds))
        x1 = min(ws, int(max(u + r for u, _, r in near) // ds) + 2)
        y1 = min(hs, int(max(v + r for _, v, r in near) // ds) + 2)
        white = np.zeros((hs, ws), np.uint8)
        if x1 <= x0 or y1 <= y0:
            return []
        box = (slice(y0, y1), slice(x0, x1))
        now, two, one = small[box], self._small[0][box], self._small[-1][box]
        # an orange streak over the floor raises red but hardly the grey level (under the motion
        # mask): the orange change since both earlier frames marks it
        white[box] = (_white_change(now, two) & moving[box]) | (_change_colour(now, two) & _change_colour(now, one))
        n, lab, stats, _ = cv2.connectedComponentsWithStats(cv2.dilate(white, np.ones((3, 3), np.uint8)),
                                                            connectivity=8)
        out = []
        for k in range(1, n):
            x, y, w, h, a = stats[k] * ds
            if not (MIN_AREA <= a <= self.max_area) or max(w, h) < FAINT_LENGTH:
                continue
            if not any(math.hypot(x + w / 2 - u, y + h / 2 - v) <= r for u, v, r in near):
                continue
            sx, sy, sw, sh = stats[k, :4]                # cheap first: the blob itself must be a streak
            if _streak_axis(lab[sy:sy + sh, sx:sx + sw] == k)[1] < FAINT_ELONG:
                continue
            found = self._centre(frame, x, y, w, h, moving)
            if found is None or found[4]:
                continue
            u, v, sl, bright, _ = found
            ys, xs = np.nonzero(bright)
            colour = float(np.mean(white[(ys + sl[0].start) // ds, (xs + sl[1].start) // ds] > 0))
            axis, elong = _streak_axis(bright)
            if colour >= TRACK_COLOUR and elong >= FAINT_ELONG:
                out.append(_Candidate(u, v, int(a), colour, False, True, tuple(axis), elong))
        return out

    def _along(self, c: _Candidate, vel) -> bool:
        """A faint candidate may be the ball moving at ``vel`` (px/frame): a
        fast ball (FAINT_SPEED of the image diagonal per frame at 50 frames/s)
        whose streak lies along its motion (within FAINT_ANGLE degrees)."""
        speed = float(np.hypot(*vel))
        if speed < self.faint_speed:
            return False
        return abs(float(np.dot(c.axis, vel))) / speed >= math.cos(math.radians(FAINT_ANGLE))

    def _centre(self, frame, x, y, w, h, moving):
        """(u, v, window slices, object mask, weak) of the ball near a moving
        blob (box x, y, w, h; ``moving``: the motion mask at 1 / ds of the
        size), or None if nothing there is a compact object (see ``_object``;
        the window is the box grown by half its size). The
        weighted centroid is the whole ball's centre, not just the part that
        moved, and a blur streak's middle."""
        m = max(3, max(w, h) // 2 + 2)
        x0, y0 = max(0, x - m), max(0, y - m)
        x1, y1 = min(self.width, x + w + m), min(self.height, y + h + m)
        sl = (slice(y0, y1), slice(x0, x1))
        win = _ballness(frame[sl])
        ds = self.ds

        def moved():                                # computed only when needed
            m = moving[np.arange(y0, y1)[:, None] // ds, np.arange(x0, x1)[None] // ds]
            return cv2.dilate(m, np.ones((3, 3), np.uint8)) > 0

        found = _object(win, moved)
        if found is None:
            return None
        wgt, bright, weak = found
        tot = wgt.sum()
        ys, xs = np.mgrid[y0:y1, x0:x1]
        return float((wgt * xs).sum() / tot), float((wgt * ys).sum() / tot), sl, bright, weak

    @staticmethod
    def _colour(patch, blob) -> float:
        """0..1: how ball-coloured the blob's brightest pixels are."""
        px = patch[blob]
        if len(px) > 4:
            px = px[np.argsort(px.sum(1))[-max(2, len(px) // 3):]]
        hsv = cv2.cvtColor(px.reshape(-1, 1, 3), cv2.COLOR_BGR2HSV).reshape(-1, 3).astype(float)
        hue, sat, val = hsv[:, 0], hsv[:, 1], hsv[:, 2]
        # orange stays saturated even half blurred into the table; skin and
        # wood of the same hue are much less saturated
        orange = (hue >= 4) & (hue <= 24) & (sat >= 145) & (val >= 120)
        # white, or white blurred into a blue table (bluish, brighter than the table)
        white = ((sat <= 50) & (val >= 170)) | ((hue >= 95) & (hue <= 130) & (sat <= 130) & (val >= 150))
        return float(np.mean(orange | white))

    # ---------------------------------------------------------------- tracking
    def _starts(self, cands_now, index, t) -> list[tuple[np.ndarray, list[Detection], list[float]]]:
        """Possible new tracks, best first: a candidate now and one in each of
        two of the last three frames (one may be missing: a frame the ball was
        hidden in) moving consistently. Each: the positions the filter starts
        from (the last three frames, on the fitted motion), the points (the
        skipped frame bridged on the chord) and the candidates' colours."""
        found = []
        cands_now = [c for c in cands_now if not c.faint]
        frames = [(i, ti, [c for c in cs if not c.faint]) for i, ti, cs, _ in self._cands if i >= index - 3]
        for a in range(len(frames)):
            for b in range(a + 1, len(frames)):
                (ia, ta, ca), (ib, tb, cb) = frames[a], frames[b]
                for c2 in cands_now:
                    for c1 in cb:
                        step = (index - ib)
                        v = np.array([c2.u - c1.u, c2.v - c1.v]) / step
                        speed = float(np.hypot(*v))
                        if speed > self.max_speed or speed < 0.5:
                            continue
                        for c0 in ca:
                            # c0 on the line back from c1 at that speed, within the start tolerance
                            back = np.array([c1.u, c1.v]) - v * (ib - ia)
                            acc = float(np.hypot(c0.u - back[0], c0.v - back[1])) / max(1, (ib - ia) * step)
                            if acc > START_ACCEL + START_ACCEL_SPEED * speed:
                                continue
                            score = c0.colour + c1.colour + c2.colour - 0.05 * acc - 0.3 * (index - ia - 2)
                            weak = sum(c.colour < TRACK_COLOUR or c.weak for c in (c0, c1, c2))
                            if score >= 1.5 and weak <= 1 and not c2.weak:   # mostly ball-coloured
                                found.append((score, (ia, ta, c0), (ib, tb, c1), c2, v))
        found.sort(key=lambda f: -f[0])
        out, used = [], set()
        for _, (ia, ta, c0), (ib, tb, c1), c2, v in found:   # each candidate starts one track at most
            trip = (c0, c1, c2)
            if used & {id(c) for c in trip}:
                continue
            used |= {id(c) for c in trip}
            now = np.array([c2.u, c2.v])
            p3 = np.array([now - 2 * v, now - v, now])
            pts = [Detection(ia, ta, c0.u, c0.v, 0.5 + 0.3 * c0.colour, "detected")]
            for i in range(ia + 1, index):
                if i == ib:
                    pts.append(Detection(ib, tb, c1.u, c1.v, 0.5 + 0.3 * c1.colour, "detected"))
                else:                                # the skipped frame: on the chord
                    lo, hi = (c0, ia), ((c1, ib) if i < ib else (c2, index))
                    sfrac = (i - lo[1]) / (hi[1] - lo[1])
                    ti = ta + (i - ia) * (t - ta) / (index - ia)
                    pts.append(Detection(i, ti, lo[0].u + sfrac * (hi[0].u - lo[0].u),
                                         lo[0].v + sfrac * (hi[0].v - lo[0].v), 0.4, "bridged"))
            pts.append(Detection(index, t, c2.u, c2.v, 0.5 + 0.3 * c2.colour, "detected"))
            out.append((p3, pts, [c0.colour, c1.colour, c2.colour]))
        return out

    def _restarts(self, cands, index, t) -> list[tuple[_Track, _Track]]:
        """(old, new) pairs: a believed track that missed the ball in the last
        frames, restarted from its last detection c0 through a candidate c1 in
        one of the frames since and one now, c2 (either may have been taken by
        a track of less standing: the paddle the ball turned at, say). A hit
        or a bounce turns the ball at once, so c0 -> c1 is a corner: on with
        the track's velocity, then with the c1 -> c2 velocity; c1 must lie
        within KINK_PX (plus gravity's drift over the gap) of such a path; a
        weak c2 only in the frame after c1 and on a corner within KINK_PX (a
        washed-out streak after a smash crossing a table line). The
        new track keeps the old one's points up to c0 and its standing
        (believed at once: it continues a ball); the frames between are
        bridged on the corner's path and on the chord c1 -> c2."""
        out, used = [], set()
        for tr in self._tracks:
            last = next((d for d in reversed(tr.history) if d.kind == "detected"), None)
            if tr.hits < RESTART_HITS or tr.missed == 0 or last is None or last.index < index - KINK_BACK:
                continue
            c0 = np.array([last.u, last.v])
            best = None
            for ib, tb, _, cb in self._cands:
                if not last.index < ib < index:
                    continue
                gap = ib - last.index
                for c1 in cb:
                    for c2 in cands:
                        if (id(c1) in used or id(c2) in used or min(c1.colour, c2.colour) < TRACK_COLOUR
                                or c1.weak or (c2.weak and index - ib > 1)
                                or not (tr.outranks(c1.owner) and tr.outranks(c2.owner))):
                            continue
                        v = np.array([c2.u - c1.u, c2.v - c1.v]) / (index - ib)
                        speed = float(np.hypot(*v))
                        if speed > self.max_speed or speed < 0.5:
                            continue
                        if (c1.faint and not self._along(c1, v)) or (c2.faint and not self._along(c2, v)):
                            continue
                        # c1 - c0 = s * gap * v_in + (1 - s) * gap * v, the turn at s in 0..1
                        r = np.array([c1.u, c1.v]) - c0 - gap * v
                        dv = tr.vel - v
                        frac = float(np.clip(r @ dv / (gap * float(dv @ dv) + 1e-9), 0.0, 1.0))
                        miss = float(np.hypot(*(r - frac * gap * dv)))
                        # a weak c2 (a streak over a table line) only on a tight corner
                        size = KINK_PX if c2.weak else max(KINK_PX, KINK_SIZE * math.sqrt(c1.area))
                        if miss > size + 0.5 * gap * gap:
                            continue
                        score = c1.colour + c2.colour - 0.05 * miss
                        if best is None or score > best[0]:
                            best = (score, ib, tb, c1, c2, v, frac)
            if best is None:
                continue
            _, ib, tb, c1, c2, v, frac = best
            used |= {id(c1), id(c2)}
            now = np.array([c2.u, c2.v])
            new = _Track(_Kalman(np.array([now - 2 * v, now - v, now])))
            new.history = [dataclasses.replace(d) for d in tr.history if d.index <= last.index]
            new.hits, new.colour = tr.hits, tr.colour
            step = (t - last.t) / (index - last.index)
            for i in range(last.index + 1, index + 1):
                ti = last.t + (i - last.index) * step
                if i == ib or i == index:
                    c = c1 if i == ib else c2
                    new.hit(Detection(i, tb if i == ib else t, c.u, c.v, 0.5 + 0.3 * c.colour, "detected"),
                            c.colour)
                else:                   # placed on the chord by the next hit
                    new.push(Detection(i, ti, 0.0, 0.0, 0.4 * 0.7 ** (i - last.index - 1), "bridged"))
            # the frames between c0 and c1 on the corner's path, not the chord
            turn = frac * (ib - last.index)
            for d in new.history:
                if last.index < d.index < ib:
                    k = d.index - last.index
                    d.u, d.v = c0 + min(k, turn) * tr.vel + max(0.0, k - turn) * v
            new.vel = v
            new.taken = c2
            out.append((tr, new))
        return out

    def update(self, frame: np.ndarray, t: float, index: int) -> Detection | None:
        """Process one frame (BGR uint8, the tracker's size); the ball's
        detection in it (detected or bridged) or None."""
        frame = _check_frame(frame, self.width, self.height)
        if not math.isfinite(t):
            raise ValueError(f"frame time must be finite, got {t!r}")
        self.recovered, self.retracted = [], []
        small = frame if self.ds == 1 else cv2.resize(frame, (self.width // self.ds, self.height // self.ds),
                                                      interpolation=cv2.INTER_AREA)
        if not self._grey:
            self._grey.append(cv2.cvtColor(small, cv2.COLOR_BGR2GRAY))
            self._small.append(small)
            return None
        found = self._candidates(frame, small)
        if found is None:                           # a cut: start afresh from this frame
            self.reset()
            self._grey = [cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)]
            self._small = [small]
            return None
        cands, sgrey = found
        self._grey = (self._grey + [sgrey])[-LAGS[-1]:]
        self._small = (self._small + [small])[-LAGS[-1]:]
        # a believed track that lost the ball may find it turned (a hit, a bounce);
        # first, so that what it turned near (the paddle) cannot take it over
        free = list(cands)
        for old, new in self._restarts(cands, index, t):
            self._tracks[self._tracks.index(old)] = new
            if self._shown is old:
                self._shown = new
            free = [c for c in free if c is not new.taken]
            new.taken.owner = new
        # every live track takes the candidate nearest its prediction, best tracks first
        for tr in sorted(self._tracks, key=lambda tr: -tr.score):
            if tr.history and tr.history[-1].index == index:
                continue                             # restarted on this frame
            pred = tr.kf.predict()
            gate = GATE_PX + GATE_SPEED * tr.kf.speed + GATE_MISS * tr.missed
            best = None
            for c in free:
                dist = math.hypot(c.u - pred[0], c.v - pred[1])
                if c.colour < TRACK_COLOUR:          # weakly coloured: may start a track, never feeds one
                    continue
                if c.weak and (tr.hits < MIN_HITS or tr.weak_run >= MAX_WEAK_RUN or dist > WEAK_GATE * gate):
                    continue                         # (a line's edge sliding in a pan is found that way too)
                if c.faint and (tr.hits < MIN_HITS or not self._along(c, tr.kf.x[1])):
                    continue
                if dist <= gate and (best is None or dist - 4.0 * c.colour < best[0]):
                    best = (dist - 4.0 * c.colour, c, dist)
            if best is not None:
                _, c, dist = best
                free.remove(c)
                c.owner = tr
                tr.kf.update((c.u, c.v))
                tr.weak_run = tr.weak_run + 1 if c.weak else 0
                tr.hit(Detection(index, t, c.u, c.v, 0.5 + 0.3 * c.colour + 0.2 * max(0.0, 1 - dist / gate),
                                 "detected"), c.colour)
            else:
                tr.missed += 1
                if 0 <= pred[0] < self.width and 0 <= pred[1] < self.height:
                    tr.push(Detection(index, t, float(pred[0]), float(pred[1]), 0.4 * 0.7 ** (tr.missed - 1),
                                      "bridged"))
                else:
                    tr.missed = self.max_bridge + 1          # left the image
        self._tracks = [tr for tr in self._tracks if tr.missed <= self.max_bridge]
        # new tracks from the candidates no track took
        for p3, pts, colours in self._starts(free, index, t):
            tr = _Track(_Kalman(p3))
            colours = iter(colours)
            for d in pts:
                if d.kind == "detected":
                    tr.hit(d, next(colours))
                else:
                    tr.push(d)
            self._tracks.append(tr)
        self._tracks = sorted(self._tracks, key=lambda tr: -tr.score)[:MAX_TRACKS]
        self._cands = (self._cands + [(index, t, free, cands)])[-3:]
        return self._report(index)

    def _report(self, index) -> Detection | None:
        """The best track's detection in this frame, if it has one. Its
        bridged points come out (in ``recovered``) once it finds the ball
        again, interpolated across the gap; a track that never does reports
        no guesses. On a change of track, the new one's recent points replace
        what the previous one reported."""
        live = [tr for tr in self._tracks if tr.missed == 0 and tr.history[-1].index == index
                and tr.hits >= MIN_HITS]
        shown = self._shown if self._shown in self._tracks else None
        if shown is not None and shown not in live:
            # the shown track lost the ball for now: another takes over only if
            # it beats it unpenalised (prefer a miss to something else lined up)
            live = [tr for tr in live if tr.score > shown.standing]
        if not live:
            return None
        best = live[0]
        if best is not self._shown:
            if self._shown is not None:
                mine = {d.index for d in best.history}
                self.retracted = [d.index for d in self._shown.history
                                  if d.index >= best.history[0].index and d.index not in mine]
            self.recovered = best.history[:-1]
            self._shown = best
        else:
            self.recovered = [d for d in best.history[:-1] if d.index > self._shown_index]
        self._shown_index = index
        return best.history[-1]


class _Track:
    """One hypothesis: its filter, its recent points and how ball-like it is."""

    def __init__(self, kf: _Kalman):
        self.kf = kf
        self.history: list[Detection] = []      # the last HISTORY points (detected or bridged)
        self.hits = 0
        self.colour = 0.0                       # running mean of the candidates' colour
        self.missed = 0
        self.vel = kf.x[1].copy()               # px/frame at the last detection
        self.taken: _Candidate | None = None    # a restart's candidate of this frame
        self.weak_run = 0                       # weak candidates taken in a row

    def push(self, det: Detection) -> None:
        self.history = (self.history + [det])[-HISTORY:]

    def hit(self, det: Detection, colour: float) -> None:
        # the frames bridged since the last detection: on the chord to this one
        gap = []
        for d in reversed(self.history):
            if d.kind == "detected":
                for b in gap:
                    s = (b.index - d.index) / (det.index - d.index)
                    b.u, b.v = d.u + s * (det.u - d.u), d.v + s * (det.v - d.v)
                break
            gap.append(d)
        self.push(det)
        self.hits += 1
        self.missed = 0
        self.vel = self.kf.x[1].copy()
        self.colour += (colour - self.colour) / min(self.hits, 10)

    def outranks(self, other) -> bool:
        """A candidate ``other`` (a track or None) took may be taken back by this one."""
        return other is None or (other is not self and other.standing < self.standing)

    @property
    def standing(self) -> float:
        # a ball is ball coloured, flies (a player's highlight drifts) and is seen
        return min(self.hits, 10) * self.colour + 0.3 * min(self.kf.speed, 15.0)

    @property
    def score(self) -> float:
        return self.standing - 2.0 * self.missed


def track_ball(frames: Iterable, fps: float, width: int | None = None, height: int | None = None,
               **kwargs) -> BallTrack:
    """Run a BallTracker over frames (``video_io.Frame`` objects or images,
    then indexed from 0 at times index / fps). Frames recovered at a track's
    start are merged in frame order."""
    tracker = None
    rows: dict[int, Detection] = {}
    for i, item in enumerate(frames):
        image = getattr(item, "image", item)
        index = int(getattr(item, "index", i))
        t = float(getattr(item, "time", index / fps))
        if tracker is None:
            if not isinstance(image, np.ndarray) or image.ndim != 3:
                raise ValueError(f"frames must be (H, W, 3) uint8 BGR images, got "
                                 f"{getattr(image, 'shape', type(image).__name__)}")
            tracker = BallTracker(width or image.shape[1], height or image.shape[0], fps, **kwargs)
        det = tracker.update(image, t, index)
        for k in tracker.retracted:
            rows.pop(k, None)
        for d in tracker.recovered + ([det] if det is not None else []):
            rows[d.index] = d
    ds = [rows[k] for k in sorted(rows)]
    return BallTrack(np.array([d.index for d in ds], int), np.array([d.t for d in ds], float),
                     np.array([d.u for d in ds], float), np.array([d.v for d in ds], float),
                     np.array([d.conf for d in ds], float), np.array([d.kind for d in ds], dtype="<U8"))


def track_counts(track: BallTrack, truth_px: np.ndarray, vis: np.ndarray, tol: float = 5.0) -> tuple[int, int, int]:
    """(true positives, false positives, false negatives) of a track against
    per-frame truth (pixel centres, visibility "visible"/"occluded"/"dropped"/
    "outside"): a point within ``tol`` px of a visible ball is a true positive;
    a point within ``tol`` of an occluded or dropped ball counts neither way;
    any other point is a false positive; a visible ball without a true
    positive is a false negative."""
    tp, fp, hit = 0, 0, set()
    for f, u, v in zip(track.frame, track.u, track.v):
        d = np.hypot(u - truth_px[f, 0], v - truth_px[f, 1]) if np.isfinite(truth_px[f]).all() else np.inf
        if vis[f] == "visible" and d <= tol:
            tp += 1
            hit.add(int(f))
        elif not (vis[f] in ("occluded", "dropped") and d <= tol):
            fp += 1
    fn = sum(1 for f in np.flatnonzero(vis == "visible") if int(f) not in hit)
    return tp, fp, fn


def f1_of(tp: int, fp: int, fn: int) -> tuple[float, float, float]:
    """(F1, precision, recall) of detection counts."""
    p, r = tp / max(tp + fp, 1), tp / max(tp + fn, 1)
    return 2 * p * r / max(p + r, 1e-9), p, r


def track_csv(track: BallTrack) -> str:
    """The track as CSV text: frame,t,u,v,conf,kind (``ball3d.read_track`` reads t,u,v,conf)."""
    lines = ["frame,t,u,v,conf,kind"]
    for i in range(len(track)):
        lines.append(f"{track.frame[i]},{track.t[i]:.6f},{track.u[i]:.3f},{track.v[i]:.3f},"
                     f"{track.conf[i]:.3f},{track.kind[i]}")
    return "\n".join(lines) + "\n"


def write_track_csv(track: BallTrack, path) -> None:
    """Write the track CSV atomically (see ``track_csv``)."""
    from data_schemas.base import atomic_write_bytes
    if not np.isfinite(track.t).all() or (np.diff(track.t) <= 0).any():
        raise ValueError(f"{path}: track times must be finite and increase strictly")
    if not (np.isfinite(track.u).all() and np.isfinite(track.v).all()):
        raise ValueError(f"{path}: track has non-finite pixel positions")
    atomic_write_bytes(path, track_csv(track).encode())


def main(argv=None) -> int:
    import argparse
    import logging
    import sys
    import time
    from pathlib import Path

    from core.log import progress, setup_logging
    from pipeline.video_annotation.video_io import VideoError, open_video

    ap = argparse.ArgumentParser(
        prog="python -m pipeline.video_annotation.ball2d",
        description="Track the ball in a video (2D, px) and write the track CSV (frame,t,u,v,conf,kind) "
                    "that ball3d reads.")
    ap.add_argument("--video", type=Path, required=True, help="input video (one shot, or the whole clip)")
    ap.add_argument("--out", type=Path, required=True, help="output CSV")
    ap.add_argument("--max-bridge", type=int, default=5, help="missed frames a track bridges (default 5)")
    ap.add_argument("-v", "--verbose", action="count", default=0)
    args = ap.parse_args(argv)
    setup_logging(args.verbose)
    log = logging.getLogger("pipeline.video_annotation.ball2d")
    try:
        video = open_video(args.video)
        t0 = time.perf_counter()
        track = track_ball(progress(video, "ball", total=video.n_frames, unit="frame"), video.fps,
                           max_bridge=args.max_bridge)
    except VideoError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    rate = video.n_frames / max(time.perf_counter() - t0, 1e-9)
    write_track_csv(track, args.out)
    log.info("%d points (%d bridged) in %d frames, %.0f frames/s (decode + ball) -> %s", len(track),
             int((track.kind == "bridged").sum()), video.n_frames, rate, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
