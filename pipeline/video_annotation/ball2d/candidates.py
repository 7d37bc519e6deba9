"""Ball candidates in broadcast frames (2D, pixels): where the ball may be in each frame.

(The names in capitals not defined here are the tracker's, in ``tracker``.)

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
  way, not its highlight) or the way a white ball's cover does
  (``_white_change``: a white ball blurred over a red floor is a pink
  streak, over white boards a pale one, in no colour class); the score
  0..1 is the fraction that do, under MIN_COLOUR the blob is dropped;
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

Pan: a broadcast camera that pans or tilts over a textured scene (board
lettering, floor logos) moves every still thing across the image, and the
double difference then finds them all (70-120 candidates a frame in a real
720p pan, about 10 when the camera is still). A frame whose motion mask has
over BUSY_BLOBS blobs (per 640 x 360 px; the untextured synthetic fixture
clips stay under it, so their figures are those of the plain difference) is
compared with its past frames shifted onto it: the image motion per tile
(phase correlation of ALIGN_GRID tiles at ALIGN_WIDTH px wide; even tiles
of a size OpenCV's DFT takes as it is, else it is biased by half a pixel),
an affine map through the tiles' shifts (RANSAC: tiles on a player are
outliers; a camera tilted down that pans swings the image, so one
translation does not do). A pixel then counts as moving where it became
brighter than the brightest of the shifted past's 3 x 3 neighbourhood (the
map is good to a few tenths of a pixel, tens of grey levels on a letter's
edge) and than the past as it is (the scoreboard and logos stay put on the
screen), and a candidate's bright patch must be at least MIN_MOVED covered
by that motion (a ball moves further than its size in a frame; a sliver
along a still thing's edge, left by the changing motion blur, does not).
The tracker reads the motion (``flow_at``) to tell still things from the
ball.
"""
from __future__ import annotations

import dataclasses
import math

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
FAINT_ELONG = 2.0         # ... this many times longer than wide (when one counts: the tracker)
MIN_COLOUR = 0.25         # candidates less ball-coloured than this are dropped
TRACK_COLOUR = 0.45       # and a live track takes only candidates at least this ball-coloured
CUT_FRACTION = 0.08       # changed pixels of a shot cut
ALIGN_WIDTH = 320         # px: the image motion between frames is measured this wide ...
ALIGN_GRID = (6, 4)       # ... in this many tiles (across, down) ...
ALIGN_MIN_RESPONSE = 0.2  # ... each trusted when its phase correlation peak is at least this sharp ...
ALIGN_MIN_PX = 0.2        # ... and used when it moves a corner at least this (reduced-size px; a still camera jitters 0.1-0.4)
BUSY_BLOBS = 150          # motion blobs (per 640 x 360 px) over which a frame is compared shifted (a pan) ...
MIN_MOVED = 0.5           # ... and a candidate's bright patch must be this much covered by the motion mask


@dataclasses.dataclass
class Candidate:
    """A place in one frame the ball may be: centre (px), blob area, how ball-coloured, how found."""

    u: float
    v: float
    area: int
    colour: float             # 0..1 ball-colour score
    weak: bool = False        # found on its moved pixels only: may feed a believed track, never start one
    faint: bool = False       # a pale streak found by its white change only: see BallTracker._along
    axis: tuple = (1.0, 0.0)  # a faint one's patch: major axis (unit) and elongation
    elong: float = 1.0
    moved: float = 1.0        # share of its bright patch that the motion mask covers
    width: float = 0.0        # px: its bright patch's width across its major axis (``patch_width``)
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
    level = _median(border)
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


def _median(x: np.ndarray) -> float:
    """``np.median`` of a 1-D float32 array, the same value, without its overhead
    (it runs for every candidate window)."""
    n = len(x)
    k = n // 2
    if n % 2:
        return float(np.partition(x, k)[k])
    part = np.partition(x, (k - 1, k))
    return float((part[k - 1] + part[k]) / np.float32(2))


def _patch(win, bright):
    """The bright patch (bool mask) holding the window's peak, None if it reaches
    the border or is smaller than MIN_PATCH px (a speck: a paddle's marking, noise).
    The 8-connected component of the peak by a flood fill from it (a connected-
    components labelling of every tiny window cost more than the rest of the test)."""
    peak = int(np.argmax(win))
    y, x = divmod(peak, win.shape[1])
    if not bright[y, x]:                        # the peak outside the bright pixels: the labelling's background
        patch = bright == 0
    else:
        filled = bright.copy()
        area, _, _, (rx, ry, rw, rh) = cv2.floodFill(filled, None, (x, y), 2, 0, 0, 8)
        if area < MIN_PATCH:
            return None
        if MAX_EDGE_FRACTION <= 0.0 and (rx == 0 or ry == 0 or rx + rw == win.shape[1] or ry + rh == win.shape[0]):
            return None                         # on the border at all (the bounding box says so at once)
        patch = filled == 2
        if MAX_EDGE_FRACTION <= 0.0:
            return patch
    edge = np.concatenate([patch[0], patch[-1], patch[1:-1, 0], patch[1:-1, -1]])
    if edge.mean() > MAX_EDGE_FRACTION or np.count_nonzero(patch) < MIN_PATCH:
        return None
    return patch


def _full_size(reduced: np.ndarray, window: tuple[slice, slice], ds: int) -> np.ndarray:
    """A full-size window (row and column slices, steps of 1) of a mask kept at
    1 / ds of the size: ``reduced[row // ds, column // ds]`` at each of its pixels,
    by repeating the reduced pixels ds times each way (not a gather per pixel)."""
    (y0, y1), (x0, x1) = (window[0].start, window[0].stop), (window[1].start, window[1].stop)
    part = reduced[y0 // ds:(y1 - 1) // ds + 1, x0 // ds:(x1 - 1) // ds + 1]
    if ds > 1:
        part = part.repeat(ds, 0).repeat(ds, 1)[y0 % ds:y0 % ds + y1 - y0, x0 % ds:x0 % ds + x1 - x0]
    if part.shape != (y1 - y0, x1 - x0):
        raise ValueError(f"window {window} is not inside the mask's full size ({reduced.shape} x {ds})")
    return part


def _colour_classes(small: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(loose, strict): uint8 masks (0 / 255) of the pixels of ``small`` (BGR)
    in the ball's colour classes, loose ones (a blob's pixels worth a look) and
    ``_colour``'s own, at ``mask``'s pixels (the moving ones: the scan reads the
    classes nowhere else) and 0 elsewhere. The colours are converted at those
    pixels only (a few per cent of the frame; OpenCV's conversion of a pixel
    does not depend on its neighbours)."""
    at = np.flatnonzero(mask.reshape(-1))
    loose, strict = np.zeros(mask.shape, np.uint8), np.zeros(mask.shape, np.uint8)
    if len(at):
        hsv = cv2.cvtColor(np.ascontiguousarray(small.reshape(-1, 3)[at]).reshape(-1, 1, 3), cv2.COLOR_BGR2HSV)
        found = cv2.inRange(hsv, (4, 120, 110), (24, 255, 255))          # loose: refined in the scan
        found |= cv2.inRange(hsv, (0, 0, 150), (180, 80, 255))
        found |= cv2.inRange(hsv, (95, 0, 140), (130, 140, 255))
        loose.reshape(-1)[at] = found.reshape(-1)
        found = cv2.inRange(hsv, (4, 145, 120), (24, 255, 255))          # _colour's classes, reduced size
        found |= cv2.inRange(hsv, (0, 0, 170), (180, 50, 255))
        found |= cv2.inRange(hsv, (95, 0, 150), (130, 130, 255))
        strict.reshape(-1)[at] = found.reshape(-1)
    return loose, strict


def _change_colour(now: np.ndarray, before: np.ndarray) -> np.ndarray:
    """uint8 mask of pixels whose change from ``before`` to ``now`` (BGR) is
    the change an orange ball brings (the ball's colour minus the
    background's, scaled by how much of the pixel it covers): red up, green
    not much down, blue down. A blurred orange streak keeps that even where
    its own colour is washed out; a player getting brighter (shading, skin,
    wood) raises blue too. (A white ball's change looks like a player's
    brightening over the blue table, so white is judged by its colour only.)"""
    # red up by over DIFF_THRESH first (the saturating rise says so at once): few pixels
    # pass, and the exact test runs on those only (a full-frame int16 pass cost more)
    out = np.zeros(now.shape[:2], np.uint8)
    if not out.size:
        return out
    cand = np.flatnonzero(cv2.subtract(now, before)[..., 2].reshape(-1) > DIFF_THRESH)
    if len(cand):
        d = now.reshape(-1, 3)[cand].astype(np.int16) - before.reshape(-1, 3)[cand].astype(np.int16)
        db, dg, dr = d[:, 0], d[:, 1], d[:, 2]
        out.reshape(-1)[cand[(20 * db < -3 * dr) & (5 * dg > -dr)]] = 255
    return out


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


def _dilated_components(white: np.ndarray, y0: int, x0: int, y1: int, x1: int):
    """``cv2.connectedComponentsWithStats`` (8-connected) of ``white``'s box
    [y0:y1, x0:x1] dilated by a 3 x 3 square, as (n, labels, stats, top, left):
    the stats in ``white``'s pixels, the labels of the box from (top, left).
    Labelled only over the pixels that are set, grown by the dilation's pixel
    (speed: the faint search's box is most of the frame, its set pixels a
    few hundred): the box shrunk to them, its corner kept on the same parity as
    the whole box's (the labelling scans 2 x 2 blocks: the same blocks, so the
    same components in the same order, and the same stats). None where no pixel is set."""
    sub = white[y0:y1, x0:x1]
    bx, by, bw, bh = cv2.boundingRect(sub)
    if bw == 0 or bh == 0:
        return None
    ty0, tx0 = max(0, by - 1), max(0, bx - 1)
    ty0, tx0 = ty0 - ty0 % 2, tx0 - tx0 % 2           # the whole box's block grid
    ty1, tx1 = min(y1 - y0, by + bh + 1), min(x1 - x0, bx + bw + 1)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(
        cv2.dilate(sub[ty0:ty1, tx0:tx1], np.ones((3, 3), np.uint8)), connectivity=8)
    stats[:, 0] += x0 + tx0
    stats[:, 1] += y0 + ty0
    return n, lab, stats, y0 + ty0, x0 + tx0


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


def patch_width(mask: np.ndarray) -> float:
    """A patch's width (px) across its major axis: four times the root of its
    second moment that way (a disc's diameter; 1.15 times a bar's width)."""
    m = cv2.moments(mask.astype(np.uint8), binaryImage=True)
    if m["m00"] < 1:
        return 0.0
    a, b, c = m["mu20"] / m["m00"], m["mu11"] / m["m00"], m["mu02"] / m["m00"]
    minor = (a + c) / 2 - math.hypot((a - c) / 2, b)
    return 4.0 * math.sqrt(max(minor, 1.0 / 12.0))


def _corner_motion(m: np.ndarray, shape) -> float:
    """The most an affine image motion moves a corner of an image of ``shape`` (px)."""
    h, w = shape[:2]
    corners = np.float32([[0, 0], [w, 0], [0, h], [w, h]])
    moved = corners @ m[:, :2].T + m[:, 2] - corners
    return float(np.hypot(*moved.T).max())


def _dft_size(n: int) -> int:
    """The largest even size <= n that OpenCV's DFT takes as it is: its phase
    correlation is biased by up to half a pixel on tiles it must pad."""
    while n > 16 and (n % 2 or cv2.getOptimalDFTSize(n) != n):
        n -= 1
    return n


@dataclasses.dataclass
class Scan:
    """One frame's candidates found by motion and colour, and the masks the faint search reuses."""

    candidates: list[Candidate]
    moving: np.ndarray        # uint8 motion mask at 1 / ds of the size
    small: np.ndarray         # the frame at 1 / ds of the size (BGR)
    grey: np.ndarray          # and in grey


@dataclasses.dataclass
class ScanRecord:
    """What ``CandidateDetector.scan`` found in one frame, without the frames
    (small enough to pass between processes, ``scan_worker``): a shot cut,
    or the candidates, the motion mask, the image motions that shift the past
    frames onto this one and whether the frame was compared shifted."""

    cut: bool
    candidates: list[Candidate] = dataclasses.field(default_factory=list)
    moving: np.ndarray | None = None          # uint8 motion mask at 1 / ds of the size (0 / 255)
    shifts: tuple = (None, None)              # the oldest and newest past frames' image motion (2 x 3) or None
    motion: np.ndarray | None = None          # the image motion since the frame before (flow_at), or None
    panning: bool = False

    @classmethod
    def of(cls, detector: CandidateDetector, scan: Scan | None) -> ScanRecord:
        """The record of ``detector``'s last ``scan`` (None: a cut)."""
        if scan is None:
            return cls(True)
        return cls(False, list(scan.candidates), scan.moving, detector._shifts, detector._motion, detector._panning)


class CandidateDetector:
    """Per-frame ball candidates (see the module doc). Keeps the last LAGS[-1]
    frames at reduced size (the motion and colour-change masks compare with them)."""

    def __init__(self, width: int, height: int, table_mask: np.ndarray | None = None, max_area: int | None = None):
        self.width, self.height = int(width), int(height)
        self.table_mask = table_mask
        self.ds = 2 if width >= 960 else 1          # motion at half size from about 720p up
        self.busy_blobs = BUSY_BLOBS                # per 640 x 360 px: a frame over it is compared shifted
        # the largest blob: a blurred ball streak at 1080p is a few hundred px
        self.max_area = int(max_area if max_area is not None else 0.003 * width * height)
        self.reset()

    def reset(self) -> None:
        """Forget the past frames (a shot cut)."""
        self._grey: list[np.ndarray] = []           # the last LAGS[-1] grey frames (reduced size)
        self._small: list[np.ndarray] = []          # and in colour
        self._aligned: tuple[np.ndarray, np.ndarray] | None = None   # the past colour frames shifted onto the last scanned
        self._shifts: tuple = (None, None)          # and the image motions that shift them (None: as they are)
        self._motion: np.ndarray | None = None     # the last scan's image motion from the frame before (2 x 3, reduced px)
        self._panning = False                       # and whether the frame was compared shifted
        self._window = None

    def _shift(self, now: np.ndarray, past: np.ndarray) -> np.ndarray | None:
        """The image motion (a 2 x 3 affine matrix, reduced-size px) that carries
        ``past`` onto ``now`` (grey, reduced size), or None where there is
        none to trust or it is under ALIGN_MIN_PX everywhere. A camera tilted
        down that pans swings the image (the top moves unlike the bottom), so
        the motion is measured per tile (phase correlation, ALIGN_GRID tiles
        over the frame at ALIGN_WIDTH px wide) and an affine map fitted
        through the tiles' shifts (RANSAC: tiles on a player are outliers)."""
        h, w = now.shape[:2]
        scale = min(1.0, ALIGN_WIDTH / w)
        a = cv2.resize(past, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA).astype(np.float32)
        b = cv2.resize(now, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA).astype(np.float32)
        nx, ny = ALIGN_GRID
        th, tw = _dft_size(b.shape[0] // ny), _dft_size(b.shape[1] // nx)
        if th < 16 or tw < 16:
            return None
        if self._window is None or self._window.shape != (th, tw):
            self._window = cv2.createHanningWindow((tw, th), cv2.CV_32F)
        src, dst = [], []
        for j in range(ny):
            for i in range(nx):
                sl = (slice(j * th, (j + 1) * th), slice(i * tw, (i + 1) * tw))
                if b[sl].std() < 2.0:               # a flat tile (a dark floor) says nothing
                    continue
                (dx, dy), response = cv2.phaseCorrelate(a[sl], b[sl], self._window)
                if response >= ALIGN_MIN_RESPONSE and math.hypot(dx, dy) < 0.25 * tw:
                    c = ((i + 0.5) * tw, (j + 0.5) * th)
                    src.append(c)
                    dst.append((c[0] + dx, c[1] + dy))
        if len(src) < 6:
            return None
        m, inliers = cv2.estimateAffine2D(np.float32(src), np.float32(dst), method=cv2.RANSAC,
                                          ransacReprojThreshold=0.5)
        if m is None or inliers.sum() < 6:
            return None
        m[:, 2] /= scale                              # back to reduced-size px
        if _corner_motion(m, now.shape) < ALIGN_MIN_PX:
            return None
        return m

    @staticmethod
    def _moved(img: np.ndarray, m: np.ndarray | None) -> np.ndarray:
        if m is None:
            return img
        return cv2.warpAffine(img, m.astype(np.float32), (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_REPLICATE)

    def flow_at(self, u: float, v: float) -> tuple[float, float]:
        """How far a still thing of the scene at (u, v) (full-size px, in the
        last scanned frame) moved in the image since the frame before (a pan,
        tilt or zoom); (0, 0) when the camera did not move."""
        if self._motion is None:
            return 0.0, 0.0
        a, b = self._motion[:, :2].astype(float), self._motion[:, 2].astype(float)
        now = np.array([u, v]) / self.ds
        before = np.linalg.solve(a, now - b)
        d = (now - before) * self.ds
        return float(d[0]), float(d[1])

    @property
    def started(self) -> bool:
        """Whether a past frame is there to compare with."""
        return bool(self._grey)

    def reduce(self, frame: np.ndarray) -> np.ndarray:
        """The frame at 1 / ds of the size, where the masks are computed."""
        if self.ds == 1:
            return frame
        return cv2.resize(frame, (self.width // self.ds, self.height // self.ds), interpolation=cv2.INTER_AREA)

    def start(self, small: np.ndarray) -> None:
        """Make ``small`` (a reduced frame) the only past frame."""
        self._motion = None
        self._grey = [cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)]
        self._small = [small]

    def remember(self, scan: Scan) -> None:
        """Keep a scanned frame as a past frame for the next ones."""
        self._grey = (self._grey + [scan.grey])[-LAGS[-1]:]
        self._small = (self._small + [scan.small])[-LAGS[-1]:]

    def aligned(self) -> tuple[np.ndarray, np.ndarray]:
        """The past colour frames (oldest, newest) shifted onto the last scanned
        one: made here when the scan came from a record (``adopt``), and only
        when asked for (the faint search needs them in some frames)."""
        if self._aligned is None:
            two, one = self._shifts
            self._aligned = (self._moved(self._small[0], two), self._moved(self._small[-1], one))
        return self._aligned

    def adopt(self, record: ScanRecord, small: np.ndarray) -> Scan | None:
        """This frame's scan as another detector over the same frames made it
        (``ScanRecord``, see ``scan_worker``): its candidates and motion
        mask, and this detector's state as ``scan`` would leave it, so the
        faint search and the next frames (scanned here or adopted) go on
        alike. None at a shot cut, as ``scan``."""
        if record.cut:
            return None
        self._motion, self._panning = record.motion, record.panning
        self._shifts, self._aligned = record.shifts, None
        return Scan(list(record.candidates), record.moving, small, cv2.cvtColor(small, cv2.COLOR_BGR2GRAY))

    def scan(self, frame: np.ndarray, small: np.ndarray) -> Scan | None:
        """The candidates found by motion and colour in this frame (full size, and
        ``small``: reduced); None at a shot cut. The motion and colour masks are computed at 1 / self.ds of
        the size (speed), the centre and the colour score at full size."""
        # one frame back only on the first frame after a cut (its ball is then seen a frame sooner)
        i1, i2 = (-min(lag, len(self._grey)) for lag in LAGS)
        sgrey = cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)
        if np.count_nonzero(cv2.absdiff(sgrey[::2, ::2], self._grey[i1][::2, ::2]) > 40) > \
                CUT_FRACTION * sgrey[::2, ::2].size:
            return None
        # saturating subtraction: only what became brighter than both frames before counts
        moving = cv2.min(cv2.subtract(sgrey, self._grey[i1]), cv2.subtract(sgrey, self._grey[i2]))
        self._motion, self._panning, self._shifts = None, False, (None, None)
        two, one = self._small[0], self._small[-1]
        busy = cv2.connectedComponents((moving > DIFF_THRESH).astype(np.uint8))[0] - 1
        textured = busy >= self.busy_blobs * sgrey.size / (640 * 360)
        if textured:
            # a textured scene in a pan: the past frames shifted onto this one (the
            # oldest's motion measured on its own), and what became brighter both in
            # the scene and on the screen (the scoreboard and logos stay put)
            d1 = self._shift(sgrey, self._grey[i1])
            d2 = d1 if i2 == i1 else self._shift(sgrey, self._grey[i2])
            if d1 is not None:
                self._motion, self._panning = d1, True
                # the motion is good to a few tenths of a pixel, tens of grey levels on a
                # letter's edge: brighter than the brightest of the shifted past's 3 x 3
                # neighbourhood (the ball moves further than that in a frame)
                near = np.ones((3, 3), np.uint8)
                g1 = cv2.dilate(self._moved(self._grey[i1], d1), near)
                g2 = cv2.dilate(self._moved(self._grey[i2], d2), near)
                moving = cv2.min(moving, cv2.min(cv2.subtract(sgrey, g1), cv2.subtract(sgrey, g2)))
                shift_of = {len(self._grey) + i1: d1, len(self._grey) + i2: d2}   # past frame's index -> motion
                self._shifts = (shift_of[0], shift_of[len(self._small) - 1])
                two, one = self._moved(two, self._shifts[0]), self._moved(one, self._shifts[1])
        self._aligned = (two, one)
        _, mask = cv2.threshold(moving, DIFF_THRESH, 255, cv2.THRESH_BINARY)
        coloured, strict = _colour_classes(small, mask)
        # what changed the way a passing ball changes a pixel: the orange way, or, in a
        # textured (real) scene, the white way (a white ball blurred over a red floor or
        # white boards is a pink or pale streak, in no colour class of its own)
        changed = _change_colour(small, self._aligned[0])
        if textured:
            changed |= _white_change(small, self._aligned[0])
        moving = mask
        mask = cv2.dilate(mask & (coloured | changed), np.ones((3, 3), np.uint8))
        n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        ds = self.ds
        area = stats[1:, cv2.CC_STAT_AREA] * ds * ds
        side = np.maximum(stats[1:, cv2.CC_STAT_WIDTH], stats[1:, cv2.CC_STAT_HEIGHT]) * ds
        keep = np.flatnonzero((area >= MIN_AREA) & (area <= self.max_area) & (side <= 4 * math.sqrt(self.max_area))) + 1
        out = []
        for k in keep:
            # ball coloured itself, or what changed there changed the way a
            # passing ball changes a pixel (a blurred streak keeps little colour)
            sx, sy, sw, sh = stats[k, :4]
            mov = moving[sy:sy + sh, sx:sx + sw] > 0
            n_mov = np.count_nonzero(mov)
            if not n_mov:
                continue
            chg = np.count_nonzero(changed[sy:sy + sh, sx:sx + sw][mov]) / n_mov     # shares (np.mean's value)
            if max(chg, np.count_nonzero(strict[sy:sy + sh, sx:sx + sw][mov]) / n_mov) < 0.5 * MIN_COLOUR:
                continue                                 # cheap test first: most player blobs stop here
            x, y, w, h, a = stats[k] * ds
            found = self._centre(frame, x, y, w, h, moving)
            if found is None:
                continue
            u, v, sl, bright, weak = found
            # the change test on the object itself: a player's part moving over
            # the floor changes pixels the orange way too, its highlight does not
            ys, xs = np.nonzero(bright)
            at = ((ys + sl[0].start) // ds, (xs + sl[1].start) // ds)
            chg = np.count_nonzero(changed[at]) / len(ys)
            colour = max(self._colour(frame[sl], bright), chg)
            if colour < MIN_COLOUR:
                continue
            if self.table_mask is not None and not self.table_mask[min(int(round(v)), self.height - 1),
                                                                   min(int(round(u)), self.width - 1)]:
                continue
            share = np.count_nonzero(moving[at]) / len(ys)
            if self._panning and share < MIN_MOVED:
                continue                         # a sliver of a still thing's edge, left by the pan
            out.append(Candidate(u, v, int(a), colour, weak, moved=share, width=patch_width(bright)))
        return Scan(out, moving, small, sgrey)

    def faint(self, frame, small, moving, near) -> list[Candidate]:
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
        two, one = self.aligned()
        now, two, one = small[box], two[box], one[box]
        # an orange streak over the floor raises red but hardly the grey level (under the motion
        # mask): the orange change since both earlier frames marks it
        white[box] = (_white_change(now, two) & moving[box]) | (_change_colour(now, two) & _change_colour(now, one))
        # labelled in the box grown by the dilation's pixel only (speed): ``white`` is empty outside the box
        gy0, gx0, gy1, gx1 = max(0, y0 - 1), max(0, x0 - 1), min(hs, y1 + 1), min(ws, x1 + 1)
        found = _dilated_components(white, gy0, gx0, gy1, gx1)
        if found is None:
            return []
        n, lab, stats, gy0, gx0 = found
        out = []
        for k in range(1, n):
            x, y, w, h, a = stats[k] * ds
            if not (MIN_AREA <= a <= self.max_area) or max(w, h) < FAINT_LENGTH:
                continue
            if not any(math.hypot(x + w / 2 - u, y + h / 2 - v) <= r for u, v, r in near):
                continue
            sx, sy, sw, sh = stats[k, :4]                # cheap first: the blob itself must be a streak
            if _streak_axis(lab[sy - gy0:sy - gy0 + sh, sx - gx0:sx - gx0 + sw] == k)[1] < FAINT_ELONG:
                continue
            found = self._centre(frame, x, y, w, h, moving)
            if found is None or found[4]:
                continue
            u, v, sl, bright, _ = found
            ys, xs = np.nonzero(bright)
            colour = np.count_nonzero(white[(ys + sl[0].start) // ds, (xs + sl[1].start) // ds]) / len(ys)
            axis, elong = _streak_axis(bright)
            if colour >= TRACK_COLOUR and elong >= FAINT_ELONG:
                out.append(Candidate(u, v, int(a), colour, False, True, tuple(axis), elong,
                                     width=patch_width(bright)))
        return out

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
            return cv2.dilate(_full_size(moving, sl, ds), np.ones((3, 3), np.uint8)) > 0

        found = _object(win, moved)
        if found is None:
            return None
        wgt, bright, weak = found
        tot = wgt.sum()
        xs = np.broadcast_to(np.arange(x0, x1), wgt.shape)       # np.mgrid's, without building it
        ys = np.broadcast_to(np.arange(y0, y1)[:, None], wgt.shape)
        return float((wgt * xs).sum() / tot), float((wgt * ys).sum() / tot), sl, bright, weak

    @staticmethod
    def _colour(patch, blob) -> float:
        """0..1: how ball-coloured the blob's brightest pixels are."""
        px = patch[blob]
        if len(px) > 4:
            px = px[np.argsort(px.sum(1))[-max(2, len(px) // 3):]]
        # compared as uint8 (the same tests as on floats: the bounds are whole numbers), and
        # the classes as cv2.inRange's boxes (it runs for most candidate windows)
        hsv = cv2.cvtColor(px.reshape(-1, 1, 3), cv2.COLOR_BGR2HSV)
        # orange stays saturated even half blurred into the table; skin and
        # wood of the same hue are much less saturated
        ball = cv2.inRange(hsv, (4, 145, 120), (24, 255, 255))
        # white, or white blurred into a blue table (bluish, brighter than the table)
        ball |= cv2.inRange(hsv, (0, 0, 170), (255, 50, 255))
        ball |= cv2.inRange(hsv, (95, 0, 150), (130, 130, 255))
        return np.count_nonzero(ball) / len(px)       # np.mean's value
