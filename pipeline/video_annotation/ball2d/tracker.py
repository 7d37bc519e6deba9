"""Ball tracking in broadcast frames (2D, pixels): candidates linked into tracks.

Streaming API::

    tracker = BallTracker(width, height, fps, table_mask=None)
    for frame in video:                                   # video_io.Frame or images
        det = tracker.update(frame.image, frame.time, frame.index)   # Detection or None
        tracker.recovered                                 # earlier frames' points this update settled
        tracker.retracted                                 # earlier frames whose points it withdrew
        tracker.candidates                                # this frame's candidates (after the camera gate)
    tracker.finish()                                      # frames whose points no 3D flight explains (drop them)

``track_ball(frames, fps) -> track.BallTrack`` runs it over an iterable of frames.
Memory is O(1) in the clip length (two past frames at reduced size, the last three
frames' candidates, at most MAX_TRACKS hypotheses of HISTORY points each) but for
the reported points and their frames' cameras, kept for ``finish``.
Candidates come from ``candidates.CandidateDetector`` (its module doc says how).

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
table line) only right after c1 and on a corner within KINK_PX. Of the
corners that fit, the best by colour, less the corner's miss and TURN_SPEED
per unit of |ln(speed out / speed in)| (a far blob can fit a corner as well
as the ball at several times its speed). The
restart keeps the track's points
and standing, so the turned ball is reported from the second frame after
the hit. Reporting: the best track (score: hits times colour, plus speed:
a ball flies, a player's highlight drifts; less per miss) with MIN_HITS
detections reports its detection; on a change of track its recent points
replace the previous one's. While the reported track is alive but missing
the ball, another takes over only if it beats that track's score without
the miss penalty: a miss is reported rather than something else that
lines up (downstream bridges misses). Still things: a track that moved of
itself (its steps between detections less the camera's image motion there,
``CandidateDetector.flow_at``) under STILL_DIAG_S image diagonals per
second on average over its last steps (at least STILL_STEPS) is a shoe, a
logo or lettering a pan slides by: it is never reported and ranks after
the moving tracks. A gap a track bridges is reported
when it finds the ball again
(``recovered``), the points on the chord between the two detections; a
gap frame with a candidate within GAP_PX of its chord point (one the
tracks could not take: weakly coloured, weak, or another's of less
standing) comes out as that candidate, detected (``_fill_gaps``); a
track that never does reports no guesses. A new track is run back along
its start's parabola over BACK_FRAMES frames: a free candidate within GAP_PX
of it there is the ball, detected (``_extend_back``: the ball over a red
floor, weakly coloured, or one frame before its track could start). Confidence: detected points
0.5..1 from the candidate's colour score and its distance to the
prediction; bridged points 0.4 * 0.7^k at the k-th missed frame.

With the frame's camera (``update(..., camera=)``, an upright one; annotate
calibrates first): ``gate.CameraGate`` drops candidates whose ray misses the
play volume or that are wider than the ball there, and judges each track at
each detection on its last detections (``gate.CameraGate.ballistic``). Only
a track it calls a flight is reported (tracks it calls one now rank before
the others); one called a flight FLEW_RUN times in a row goes on being
reported through up to BALLISTIC_POINTS detections it is not (a bounce or a
hit bends the image path for a few frames), and what it reported is not
replaced when another track takes over (that one's points after its last
detection only). A track's speed counts half as much in its standing then
(GATED_SPEED_STANDING): the flight test, not the image speed, tells the ball
from a player's part, and a fast young false track otherwise outranked the
ball's own young track and took its candidates.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable

import numpy as np

from pipeline.video_annotation.ball2d.candidates import TRACK_COLOUR, Candidate, CandidateDetector, ScanRecord
from pipeline.video_annotation.ball2d.flights import unexplained
from pipeline.video_annotation.ball2d.gate import BALLISTIC_POINTS, LONG_POINTS, CameraGate
from pipeline.video_annotation.ball2d.track import BallTrack
from pipeline.video_annotation.camera import Camera

FAINT_SPEED = 0.012       # ... of a ball faster than this share of the image diagonal per frame at 50 frames/s ...
FAINT_ANGLE = 20.0        # ... moving along it (degrees)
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
TURN_SPEED = 0.2          # a restart's score loses this per unit of |ln(speed out / speed in)| (a hit rarely changes it 5x) ...
KINK_BACK = 4             # frames: a restart's corner point lies at most this far back
STILL_DIAG_S = 0.05       # image diagonals per second: a track slower than this in the scene is a still thing ...
STILL_STEPS = 3           # ... once it has this many steps between detections
SPEED_STANDING = 0.3      # a track's standing gains this per px/frame of speed (up to 15): a ball flies ...
GATED_SPEED_STANDING = 0.15   # ... this with a camera, whose flight test tells the ball from a player's part
FLEW_RUN = 3              # verdicts in a row the camera gate must call a track ballistic before it counts as a flight
GAP_PX = 4.0              # px: a bridged point becomes the candidate of its frame within this of the chord ...
GAP_SPEED = 0.1           # ... plus this per px/frame of the chord's speed (the ball seen, weak or weakly coloured)
BACK_FRAMES = 2           # frames before a new track's first point its start's parabola is run back over (_extend_back)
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
        self.detector = CandidateDetector(width, height, table_mask, max_area)
        self.max_bridge = int(max_bridge)
        diag = math.hypot(width, height)
        # fastest image motion: a 30 m/s smash seen across the frame
        self.max_speed = float(max_speed if max_speed is not None else 0.1 * diag * 50 / fps)
        self.faint_speed = FAINT_SPEED * diag * 50 / fps
        self.still_speed = STILL_DIAG_S * diag / fps      # px/frame
        self.gated_frames = 0                       # frames whose camera gated the candidates (upright cameras)
        self.reset()
        # the points as the caller holds them (retracted and recovered applied) and the frames'
        # upright cameras, for finish's 3D check: a few hundred small objects a shot, kept across cuts
        self._record: dict[int, Detection] = {}
        self._cameras: dict[int, Camera] = {}

    def reset(self) -> None:
        self.detector.reset()
        # the last three frames' candidates: (index, t, those no track took, all)
        self._cands: list[tuple[int, float, list[Candidate], list[Candidate]]] = []
        self._past: dict[int, list[Candidate]] = {}   # the last max_bridge frames' candidates (gap fill)
        self._tracks: list[_Track] = []
        self._shown: _Track | None = None          # the track reported last
        self._shown_index = -1                      # and the frame it last reported
        self.recovered: list[Detection] = []
        self.retracted: list[int] = []
        self.candidates: list[Candidate] = []
        self._gate: CameraGate | None = None        # this frame's camera gate (update's camera)
        self._speed_standing = SPEED_STANDING       # the tracks' standing per px/frame (see update)

    def _candidates(self, frame, small, record: ScanRecord | None = None) -> list[Candidate] | None:
        """This frame's candidates (``candidates.CandidateDetector``; its scan
        adopted from ``record`` when given), faint ones included near the
        tracks that may take them; None at a shot cut."""
        scan = self.detector.scan(frame, small) if record is None else self.detector.adopt(record, small)
        if scan is None:
            return None
        out = list(scan.candidates)
        if self._gate is not None:                  # the frame's camera: where a ball can be, how big
            admitted = self._gate.admits_all([(c.u, c.v) for c in out], [c.width for c in out])
            out = [c for c, ok in zip(out, admitted) if ok]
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
            out += [f for f in self.detector.faint(frame, small, scan.moving, near)
                    if all(math.hypot(f.u - c.u, f.v - c.v) > GATE_PX for c in out)]     # not one found already
        self.detector.remember(scan)
        return out

    def _along(self, c: Candidate, vel) -> bool:
        """A faint candidate may be the ball moving at ``vel`` (px/frame): a
        fast ball (FAINT_SPEED of the image diagonal per frame at 50 frames/s)
        whose streak lies along its motion (within FAINT_ANGLE degrees)."""
        speed = float(np.hypot(*vel))
        if speed < self.faint_speed:
            return False
        return abs(float(np.dot(c.axis, vel))) / speed >= math.cos(math.radians(FAINT_ANGLE))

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
        def xy(cs):
            return np.array([(c.u, c.v) for c in cs], float).reshape(-1, 2)

        now_xy = xy(cands_now)
        for a in range(len(frames)):
            for b in range(a + 1, len(frames)):
                (ia, ta, ca), (ib, tb, cb) = frames[a], frames[b]
                if not (len(ca) and len(cb) and len(cands_now)):
                    continue
                # every triple at once (the candidates of three frames: tens each in a real pan)
                step = index - ib
                v = (now_xy[:, None] - xy(cb)[None]) / step                  # (now, b, 2) px/frame
                speed = np.hypot(v[..., 0], v[..., 1])
                # c0 on the line back from c1 at that speed, within the start tolerance
                back = xy(cb)[None] - v * (ib - ia)
                acc = np.hypot(*(xy(ca)[None, None] - back[:, :, None]).transpose(3, 0, 1, 2)) / max(1, (ib - ia) * step)
                ok = (acc <= (START_ACCEL + START_ACCEL_SPEED * speed)[..., None]) & \
                    ((speed <= self.max_speed) & (speed >= 0.5))[..., None]
                for k2, k1, k0 in zip(*np.nonzero(ok)):                     # in the loops' order
                    c2, c1, c0 = cands_now[k2], cb[k1], ca[k0]
                    score = c0.colour + c1.colour + c2.colour - 0.05 * float(acc[k2, k1, k0]) - 0.3 * (index - ia - 2)
                    weak = sum(c.colour < TRACK_COLOUR or c.weak for c in (c0, c1, c2))
                    if score >= 1.5 and weak <= 1 and not c2.weak:   # mostly ball-coloured
                        found.append((score, (ia, ta, c0), (ib, tb, c1), c2, v[k2, k1].copy()))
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
                        score = (c1.colour + c2.colour - 0.05 * miss
                                 - TURN_SPEED * abs(math.log(speed / max(float(np.hypot(*tr.vel)), 0.5))))
                        if best is None or score > best[0]:
                            best = (score, ib, tb, c1, c2, v, frac)
            if best is None:
                continue
            _, ib, tb, c1, c2, v, frac = best
            used |= {id(c1), id(c2)}
            now = np.array([c2.u, c2.v])
            new = _Track(_Kalman(np.array([now - 2 * v, now - v, now])), self._speed_standing)
            new.history = [dataclasses.replace(d) for d in tr.history if d.index <= last.index]
            new.hits, new.colour = tr.hits, tr.colour
            new.steps, new.flow_since = list(tr.steps), tr.flow_since.copy()
            new.points, new.flew = list(tr.points), tr.flew
            new.ballistic_run, new.unballistic_run = tr.ballistic_run, tr.unballistic_run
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

    def update(self, frame: np.ndarray, t: float, index: int, camera: Camera | None = None,
               scan: ScanRecord | None = None) -> Detection | None:
        """Process one frame (BGR uint8, the tracker's size); the ball's
        detection in it (detected or bridged) or None. ``camera``: the frame's
        calibrated camera, if known (``gate.CameraGate``: candidates gated by
        the play volume and the ball's size, tracks judged ballistic; a camera
        that is not upright is not used). ``scan``: this frame's candidate scan
        as another detector over the same frames made it (``scan_worker``, a
        process beside this one), used instead of scanning here: the same
        result, the scan's time spent there (ignored on a tracker's first
        frame, which only starts the detector)."""
        frame = _check_frame(frame, self.width, self.height)
        if not math.isfinite(t):
            raise ValueError(f"frame time must be finite, got {t!r}")
        if camera is not None and not isinstance(camera, Camera):
            raise ValueError(f"camera must be a Camera or None, got {type(camera).__name__}")
        self._gate = CameraGate(camera, self.fps) if camera is not None else None
        if self._gate is not None and not self._gate.upright:
            self._gate = None                         # a rolled-over camera is a bad calibration: not used
        self.gated_frames += self._gate is not None
        # with a camera a fast young false track must not outrank the ball's own and take its candidates
        self._speed_standing = GATED_SPEED_STANDING if self._gate is not None else SPEED_STANDING
        for tr in self._tracks:
            tr.speed_standing = self._speed_standing
        self.recovered, self.retracted, self.candidates = [], [], []
        small = self.detector.reduce(frame)
        if not self.detector.started:
            self.detector.start(small)
            return None
        cands = self._candidates(frame, small, scan)
        if cands is None:                           # a cut: start afresh from this frame
            self.reset()
            self.detector.start(small)
            return None
        self.candidates = list(cands)               # this frame's (after the camera gate): for benches
        # the camera's motion since the last frame at each track (a pan moves still things)
        for tr in self._tracks:
            last = tr.history[-1]
            du, dv = self.detector.flow_at(last.u, last.v)
            tr.flow_since += (du, dv)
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
        # still things last: a pan's lettering must not take the ball's candidate
        for tr in sorted(self._tracks, key=self._rank):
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
            tr = _Track(_Kalman(p3), self._speed_standing)
            colours = iter(colours)
            for d in pts:
                if d.kind == "detected":
                    tr.hit(d, next(colours))
                else:
                    tr.push(d)
            self._extend_back(tr)
            self._tracks.append(tr)
        if self._gate is not None:                  # judged on each new detection
            for tr in self._tracks:
                if tr.history[-1].index == index and tr.history[-1].kind == "detected":
                    speed = float(np.mean(tr.steps[-STILL_STEPS:])) if len(tr.steps) >= STILL_STEPS else None
                    tr.ballistic = self._gate.ballistic(tr.points, speed)
                    tr.ballistic_run = tr.ballistic_run + 1 if tr.ballistic else 0
                    tr.flew = tr.flew or tr.ballistic_run >= FLEW_RUN
                    tr.unballistic_run = tr.unballistic_run + 1 if tr.ballistic is False else 0
        self._tracks = sorted(self._tracks, key=self._rank)[:MAX_TRACKS]
        self._cands = (self._cands + [(index, t, free, cands)])[-3:]
        self._fill_gaps(index)
        self._past[index] = cands
        self._past = {i: cs for i, cs in self._past.items() if i > index - self.max_bridge - 1}
        det = self._report(index)
        # what the caller holds now (for finish): its withdrawals, then the points settled
        for k in self.retracted:
            self._record.pop(k, None)
        for d in self.recovered + ([det] if det is not None else []):
            self._record[d.index] = d
        if self._gate is not None:
            self._cameras[index] = self._gate.camera
        return det

    def finish(self) -> list[int]:
        """At the end of the frames: the frames whose points to withdraw,
        because no 3D flight through their frames' cameras explains them
        (``flights.unexplained``: a player's shoe or shirt logo the image test
        took for a flight), with the bridged points next to them. Only points
        whose frame had an upright camera are judged; without one nothing is
        withdrawn. The caller drops these frames' points, as for ``retracted``."""
        detected = [(k, d.u, d.v, self._cameras[k]) for k, d in sorted(self._record.items())
                    if d.kind == "detected" and k in self._cameras]
        drop = set(unexplained(detected, self.fps))
        if drop:
            kinds = sorted(self._record.items())
            for i, (k, d) in enumerate(kinds):
                if d.kind != "detected":       # a bridged point between a dropped detection and the next
                    before = next((j for j, e in reversed(kinds[:i]) if e.kind == "detected"), None)
                    after = next((j for j, e in kinds[i + 1:] if e.kind == "detected"), None)
                    if before in drop or after in drop:
                        drop.add(k)
        for k in drop:
            self._record.pop(k, None)
        return sorted(drop)

    def _fill_gaps(self, index) -> None:
        """A track that found the ball again after missing it: each frame of
        the gap that has a candidate within GAP_PX (+ GAP_SPEED per px/frame) of
        the bridged point (on the chord between the two detections, or a
        restart's corner path), not taken by a track of more standing, gets
        that candidate as a detection instead of the bridged point. Both ends of the
        gap are known, so the chord is a tight prediction: the candidates a
        track may not take (weakly coloured: a ball over a red floor; weak: a
        streak over a line) or that lay outside its gate at a hit are the ball
        there, seen."""
        for tr in self._tracks:
            if tr.missed or tr.history[-1].index != index or tr.history[-1].kind != "detected":
                continue
            seen = [k for k, d in enumerate(tr.history) if d.kind == "detected"]
            for k0, k1 in zip(seen, seen[1:]):          # the gaps between two detections
                d0, d1 = tr.history[k0], tr.history[k1]
                if k1 - k0 < 2 or d1.index - d0.index < 2:
                    continue
                step = math.hypot(d1.u - d0.u, d1.v - d0.v) / (d1.index - d0.index)
                radius = GAP_PX + GAP_SPEED * step
                for b in tr.history[k0 + 1:k1]:
                    near = [(math.hypot(c.u - b.u, c.v - b.v), c) for c in self._past.get(b.index, [])
                            if tr.outranks(c.owner)]
                    near = [(dist, c) for dist, c in near if dist <= radius]
                    if not near:
                        continue
                    dist, c = min(near, key=lambda x: x[0])
                    c.owner = tr
                    b.u, b.v, b.kind = c.u, c.v, "detected"
                    b.conf = 0.5 + 0.3 * c.colour + 0.2 * max(0.0, 1 - dist / radius)

    def _extend_back(self, tr) -> None:
        """A new track's motion run back from its first point: each of the
        BACK_FRAMES frames before it (while each has one) whose candidate lies
        within GAP_PX (+ GAP_SPEED per px/frame) of the start's parabola run
        back, taken by no other track, is the ball there, seen (weakly coloured
        or not: a start needs two ball-coloured points of three, so the ball
        over a red floor, or just before a track could start, is missed there).
        The points go before the track's first, in its history (reported with
        it once it is believed), not into its filter or standing."""
        seen = [d for d in tr.history if d.kind == "detected"]
        if len(seen) < 3 or seen[2].index - seen[0].index != 2:
            return                                          # a start across a missing frame: no parabola to run back
        p = np.array([[d.u, d.v] for d in seen[:3]])
        vel, acc = p[1] - p[0] - 0.5 * (p[2] - 2 * p[1] + p[0]), p[2] - 2 * p[1] + p[0]
        radius = GAP_PX + GAP_SPEED * float(np.hypot(*(p[1] - p[0])))
        first = seen[0]
        for k in range(1, BACK_FRAMES + 1):
            pred = p[0] - k * vel + 0.5 * k * k * acc
            near = [(math.hypot(c.u - pred[0], c.v - pred[1]), c) for c in self._past.get(first.index - k, [])
                    if c.owner is None]
            near = [(dist, c) for dist, c in near if dist <= radius]
            if not near:
                return
            dist, c = min(near, key=lambda x: x[0])
            c.owner = tr
            t = first.t - k / self.fps
            tr.history = ([Detection(first.index - k, t, c.u, c.v, 0.5 + 0.3 * c.colour
                                     + 0.2 * max(0.0, 1 - dist / radius), "detected")] + tr.history)[-HISTORY:]

    def _rank(self, tr) -> tuple[bool, bool, bool, float]:
        """Sort key of the tracks, best first: moving ones before still things,
        then those the camera does not call unballistic, then those it calls a
        flight now (before one going on through a bounce), then by score."""
        return tr.still(self.still_speed), tr.ballistic is False and not tr.flying, tr.ballistic is False, -tr.score

    def _report(self, index) -> Detection | None:
        """The best track's detection in this frame, if it has one. Its
        bridged points come out (in ``recovered``) once it finds the ball
        again, interpolated across the gap; a track that never does reports
        no guesses. On a change of track, the new one's recent points replace
        what the previous one reported, unless the camera gate ever called that
        one ballistic (then the new one's points after its last detection only)."""
        live = [tr for tr in self._tracks if tr.missed == 0 and tr.history[-1].index == index
                and tr.hits >= MIN_HITS and not tr.still(self.still_speed)
                and (tr.flying if self._gate is not None else True)]
        shown = self._shown if self._shown in self._tracks and (self._shown.ballistic is not False
                                                                 or self._shown.flying) else None
        if shown is not None and shown not in live:
            # the shown track lost the ball for now: another takes over only if
            # it beats it unpenalised (prefer a miss to something else lined up)
            live = [tr for tr in live if tr.score > shown.standing]
        if not live:
            return None
        best = live[0]
        if best is not self._shown:
            if self._shown is not None and self._shown.flew:
                # the camera called what it showed a flight: that stands, the new
                # track's points come after its last detection only
                last = max(d.index for d in self._shown.history if d.kind == "detected")
                self.recovered = [d for d in best.history[:-1] if d.index > last]
            else:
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

    def __init__(self, kf: _Kalman, speed_standing: float = SPEED_STANDING):
        self.kf = kf
        self.speed_standing = speed_standing    # standing per px/frame of speed (SPEED_STANDING, GATED_SPEED_STANDING)
        self.history: list[Detection] = []      # the last HISTORY points (detected or bridged)
        self.hits = 0
        self.colour = 0.0                       # running mean of the candidates' colour
        self.missed = 0
        self.vel = kf.x[1].copy()               # px/frame at the last detection
        self.taken: Candidate | None = None    # a restart's candidate of this frame
        self.weak_run = 0                       # weak candidates taken in a row
        self.flow_since = np.zeros(2)           # px: the camera's image motion at the track since its last detection
        self.steps: list[float] = []            # px/frame moved in the scene between detections (the last HISTORY)
        self.ballistic: bool | None = None      # the camera gate's verdict on its last points (None: not judged)
        self.points: list[tuple[int, float, float]] = []   # its last LONG_POINTS detections (frame, u, v)
        self.flew = False                       # judged ballistic FLEW_RUN times in a row: what it reported stands
        self.ballistic_run = 0                  # verdicts for it in a row
        self.unballistic_run = 0                # verdicts against it in a row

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
        last = next((d for d in reversed(self.history) if d.kind == "detected"), None)
        if last is not None and det.index > last.index:
            # what it moved of itself: in the image, less the camera's motion there
            step = np.array([det.u - last.u, det.v - last.v]) - self.flow_since
            self.steps = (self.steps + [float(np.hypot(*step)) / (det.index - last.index)])[-HISTORY:]
        self.flow_since = np.zeros(2)
        self.push(det)
        self.points = (self.points + [(det.index, det.u, det.v)])[-LONG_POINTS:]
        self.hits += 1
        self.missed = 0
        self.vel = self.kf.x[1].copy()
        self.colour += (colour - self.colour) / min(self.hits, 10)

    @property
    def flying(self) -> bool:
        """The camera gate calls it a flight now, or it flew and has been called
        otherwise for under BALLISTIC_POINTS detections (a bounce or a hit
        close to the camera: perspective and the kink bend the image path
        for a few frames; the track goes on through them)."""
        return self.ballistic is True or (self.flew and self.unballistic_run < BALLISTIC_POINTS)

    def still(self, speed: float) -> bool:
        """A still thing of the scene (a shoe, a logo, lettering a pan slides
        across the image): it moved of itself under ``speed`` px/frame on
        average over its last steps."""
        return len(self.steps) >= STILL_STEPS and float(np.mean(self.steps)) < speed

    def outranks(self, other) -> bool:
        """A candidate ``other`` (a track or None) took may be taken back by this one."""
        return other is None or (other is not self and other.standing < self.standing)

    @property
    def standing(self) -> float:
        # a ball is ball coloured, flies (a player's highlight drifts) and is seen
        return min(self.hits, 10) * self.colour + self.speed_standing * min(self.kf.speed, 15.0)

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
    for k in tracker.finish() if tracker is not None else []:
        rows.pop(k, None)
    ds = [rows[k] for k in sorted(rows)]
    return BallTrack(np.array([d.index for d in ds], int), np.array([d.t for d in ds], float),
                     np.array([d.u for d in ds], float), np.array([d.v for d in ds], float),
                     np.array([d.conf for d in ds], float), np.array([d.kind for d in ds], dtype="<U8"))
