"""The two players in the main view: image blobs, floor position, root, paddle.

    finder = PlayerFinder()
    blobs = finder.blobs(image_bgr, camera)            # per frame (camera: optional)
    track = track_players(blobs_per_frame, cameras, times)   # -> PlayerTrack
    track.root_at(side, t)                             # pelvis (3,), NaN if unknown
    paddle_at(side, t, hits, track.root_at)            # paddle position estimate

The frame pass keeps only each frame's few candidate blobs (a handful of
numbers, no pixels); ``track_players`` places them with the cameras
afterwards. Memory: one frame at a time.

Blobs (``PlayerFinder.blobs``), at WORK_WIDTH pixels wide:
  1. foreground = colour far (Lab distance > FG_DIST) from the frame's
     background, the dominant colours (the peaks of a coarse Lab histogram
     holding at least PEAK_FRAC of the pixels): given the frame's camera, of
     the floor round the table (FLOOR_SAMPLE, less the top), else of the whole
     frame (floor, walls; a broadcast's near-black stands would then make a
     player in black background);
  2. minus the table top (saturated blue, the table detector's colour rule;
     given the camera, also the pixels of the projected top that have the
     top's own median colour: a grey or black table; a near player in front
     of it differs from it and stays) and the projection of the table's legs
     and net (a player standing by a leg would merge with it), then an
     opening (MORPH_PX) that removes thin things (the ball, text strokes);
  3. connected components of at least MIN_BLOB_FRAC of the image; per blob
     its box, area and feet pixel: the bottom row and the median column of the
     blob's lowest FEET_FRAC of rows (both feet; an extended arm does not
     shift it as the box centre would).
Tracking (``track_players``), per frame with its camera: the feet pixel's ray
meets the floor plane z = world.scene.FLOOR_Z; that floor point is moved
FOOT_DEPTH (m) away from the camera along the floor (the lowest pixel is the
sole's edge nearest the camera, in front of the point below the pelvis).
Where the feet are hidden (the blob's bottom at the image border or against
the table: the far player of an end-on view stands behind it) the top of the
blob is taken as the top of the head, HEAD_TOP above the floor point. A
blob is a player candidate when its floor point lies in a player's area
(behind or beside the end of the table: |x| in [HALF_L - 0.6, HALF_L + 4.0],
|y| < 3.5 m) and its box is as tall as a person standing there would look
(SIZE_RANGE of HEAD_TOP's image height; a scoreboard is not): the end it
stands at (sign of x) says which player (side -1:
x < 0, the agent of the mirrored demonstrations, or +1). Per side the largest
candidate, or with a previous position the nearest within MAX_STEP_M (or
PLAYER_SPEED times the time since it, over a gap); a
frame without one is a miss, filled by linear interpolation over gaps up to
MAX_GAP_S (longer gaps stay NaN). Root = floor point + PELVIS_HEIGHT
(world.humanoid: floor to pelvis of the standing humanoid).

Paddle (``paddle_at``): at a player's hit it is the ball's contact point (the
ball centre on the blade); between his hits it is interpolated: his root
plus his paddle's offset from the root, linear in time between the offsets
at the hits before and after (held outside them); with no hit of his, root +
READY_OFFSET (world.humanoid.READY_PADDLE_OFFSET, his own frame). The
hand is not measured in the image.
"""
from __future__ import annotations

import dataclasses
import logging

import cv2
import numpy as np

from pipeline.video_annotation.table_detect import MIN_SAT as TABLE_MIN_SAT
from pipeline.video_annotation.table_detect import TABLE_HUE
from world.humanoid import PELVIS_HEIGHT
from world.scene import FLOOR_Z, NET_HEIGHT, NET_OVERHANG, TABLE_LENGTH, TABLE_THICKNESS, TABLE_WIDTH
from world.launch import mirror
from world.humanoid import READY_PADDLE_OFFSET as READY_OFFSET

log = logging.getLogger("pipeline.video_annotation.players")

HALF_L, HALF_W = TABLE_LENGTH / 2, TABLE_WIDTH / 2
WORK_WIDTH = 320          # px: blobs are found on a frame this wide
FG_DIST = 22.0            # Lab units: foreground colour distance from the background peaks
PEAK_FRAC = 0.08          # a background colour covers at least this share of the frame
MORPH_PX = 3              # px (work scale): opening kernel
MIN_BLOB_FRAC = 0.002     # of the work image: smallest player blob
FEET_FRAC = 0.08          # lowest share of a blob's rows that holds the feet
FOOT_DEPTH = 0.10         # m: sole edge nearest the camera -> point below the pelvis
HEAD_TOP = 1.65           # m above the floor: the humanoid's 1.70 m stature, knees bent in the ready stance
SIZE_RANGE = (0.5, 1.4)   # blob height / the image height of a person standing there
HIDDEN_MIN = 0.4          # ... with the feet hidden: at least the upper body
MAX_STEP_M = 0.6          # m: a player moves less than this between tracked frames ...
PLAYER_SPEED = 3.0        # m/s: ... or than this speed over a gap (footwork peaks near 3 m/s)
MAX_GAP_S = 0.5           # s: longest gap filled by interpolation
AREA_X = (HALF_L - 0.6, HALF_L + 4.0)   # |x| of a player's floor point, m
AREA_Y = 3.5
FLOOR_SAMPLE = (HALF_L + 4.0, AREA_Y)   # m: the floor whose colours are the background, given a camera
FLOOR_MIN_FRAC = 0.05                   # ... when it covers at least this share of the frame


def _table_boxes():
    """(lo, hi) corners of the table's parts (table frame, m, with a 2 cm margin):
    the top slab, then the four legs (world.scene) and the net with its posts."""
    m = 0.02
    boxes = [((-HALF_L - m, -HALF_W - m, -TABLE_THICKNESS - m), (HALF_L + m, HALF_W + m, m))]
    for sx in (1, -1):
        for sy in (1, -1):
            x, y = sx * (HALF_L - 0.15), sy * (HALF_W - 0.1)
            boxes.append(((x - 0.025 - m, y - 0.025 - m, FLOOR_Z), (x + 0.025 + m, y + 0.025 + m, 0.0)))
    post = HALF_W + NET_OVERHANG + 0.01
    boxes.append(((-0.01 - m, -post - m, 0.0), (0.01 + m, post + m, NET_HEIGHT + m)))
    return boxes


def _corners(box):
    lo, hi = box
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


TABLE_BOXES = _table_boxes()


@dataclasses.dataclass
class Blob:
    box: tuple[float, float, float, float]   # x0, y0, x1, y1, full-image px
    area: float                              # px^2, full image
    feet: tuple[float, float]                # u, v, full-image px
    head: tuple[float, float]                # top of the blob (median column of its top row)
    feet_hidden: bool                        # the blob's bottom is cut (image border, the table)


def _far_from_background(lab8: np.ndarray, sample: np.ndarray | None = None) -> np.ndarray:
    """Pixels (flat, bool) of an 8-bit Lab image farther than FG_DIST from
    every background colour: the mean of the pixels of each peak of the
    16-level Lab histogram holding PEAK_FRAC of them (the largest bin where
    none does); with ``sample`` (flat bool) the peaks are those of the
    sampled pixels only (the floor round the table: dark stands above it
    would make a player in black background). The same bits as the Euclidean norm per peak and the minimum
    over peaks (``np.linalg.norm`` sums the three squares left to right, as
    the channel rows here do; a square root is monotone, so the minimum of
    the squares is taken first and one root drawn), in about a third of the
    time: the channels as three contiguous rows, not a reduction over a
    length-3 axis per peak."""
    flat = lab8.reshape(-1, 3)
    lab = flat.astype(np.float32)
    # the 16-level bins: an integer Lab value floored by 16 is its top four bits
    top = (flat >> 4).astype(np.int32)
    code = (top[:, 0] << 8) | (top[:, 1] << 4) | top[:, 2]
    pool = code if sample is None else code[sample]
    counts = np.bincount(pool, minlength=4096)
    peaks = np.flatnonzero(counts >= PEAK_FRAC * len(pool))
    if len(peaks) == 0:
        peaks = np.array([int(np.argmax(counts))])
    rows = np.ascontiguousarray(lab.T)          # L, a, b: three contiguous rows
    nearest = None
    for p in peaks:       # the background colour of a peak: the mean of its pixels
        centre = lab[code == p].mean(0)     # over the whole frame: the same colour bin
        d = rows[0] - centre[0]
        sq = d * d
        d = rows[1] - centre[1]
        sq += d * d
        d = rows[2] - centre[2]
        sq += d * d
        nearest = sq if nearest is None else np.minimum(nearest, sq, out=nearest)
    return np.sqrt(nearest) > FG_DIST


class PlayerFinder:
    """Candidate player blobs of one frame (see the module docstring)."""

    def __init__(self, work_width: int = WORK_WIDTH):
        self.work_width = work_width
        self._kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (MORPH_PX, MORPH_PX))

    def mask(self, image: np.ndarray, camera=None) -> tuple[np.ndarray, float]:
        """Foreground mask at work scale and the scale (work px per image px);
        with the frame's camera the table's top, legs and net are masked out."""
        if not (isinstance(image, np.ndarray) and image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8):
            raise ValueError(f"expected an (H, W, 3) uint8 BGR image, got {getattr(image, 'shape', None)} "
                             f"{getattr(image, 'dtype', type(image).__name__)}")
        s = self.work_width / image.shape[1]
        small = cv2.resize(image, (self.work_width, max(1, round(image.shape[0] * s))), interpolation=cv2.INTER_AREA)
        lab8 = cv2.cvtColor(small, cv2.COLOR_BGR2LAB)
        floor, top = (None, None) if camera is None else self._floor_and_top(camera, s, small.shape[:2])
        sample = None if floor is None else (floor & ~top).reshape(-1)
        fg = _far_from_background(lab8, sample).reshape(small.shape[:2])
        hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
        table = (hsv[..., 0] >= TABLE_HUE[0]) & (hsv[..., 0] <= TABLE_HUE[1]) & (hsv[..., 1] >= TABLE_MIN_SAT)
        self._top = table.astype(np.uint8)     # the blue top: what hides a far player's feet
        if top is not None and top.any():
            # a table of any colour: inside its projected top, the pixels of the top's own
            # colour (its median); a player in front of it differs from it and stays
            inside = lab8[top].astype(np.float32)
            colour = np.median(inside, axis=0)
            table[top] |= np.linalg.norm(inside - colour, axis=1) <= FG_DIST
        excl = table.astype(np.uint8)
        if camera is not None:      # legs and net only: a near player may stand in front of the top
            for box in TABLE_BOXES[1:]:
                uv = camera.project(_corners(box)) * s
                if np.isfinite(uv).all():
                    cv2.fillConvexPoly(excl, cv2.convexHull(np.round(uv).astype(np.int32)), 1)
        fg = cv2.morphologyEx((fg & (excl == 0)).astype(np.uint8), cv2.MORPH_OPEN, self._kernel)
        return fg, s

    @staticmethod
    def _floor_and_top(camera, scale, shape):
        """Work-scale masks (bool) of the floor round the table (the players'
        area, FLOOR_SAMPLE) and of the table's top, from the camera; (None,
        None) where a corner falls behind the camera or the floor is a sliver."""
        hx, hy = FLOOR_SAMPLE
        quads = (np.array([[-hx, -hy, FLOOR_Z], [hx, -hy, FLOOR_Z], [hx, hy, FLOOR_Z], [-hx, hy, FLOOR_Z]]),
                 np.array([[-HALF_L, -HALF_W, 0.0], [HALF_L, -HALF_W, 0.0], [HALF_L, HALF_W, 0.0], [-HALF_L, HALF_W, 0.0]]))
        masks = []
        for quad in quads:
            if np.any((quad - camera.centre) @ camera.R[2] <= 0.1):     # behind (or at) the camera
                return None, None
            uv = camera.project(quad) * scale
            if not np.isfinite(uv).all():
                return None, None
            m = np.zeros(shape, np.uint8)
            cv2.fillConvexPoly(m, np.round(uv).astype(np.int32), 1)
            masks.append(m.astype(bool))
        floor, top = masks
        if (floor & ~top).sum() < FLOOR_MIN_FRAC * floor.size:
            return None, None
        return floor, top

    def blobs(self, image: np.ndarray, camera=None) -> list[Blob]:
        fg, s = self.mask(image, camera)
        top_mask = cv2.dilate(self._top, self._kernel, iterations=2)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=8)
        min_area = MIN_BLOB_FRAC * fg.size
        H = fg.shape[0]
        out = []
        for k in range(1, n):
            x, y, w, h, area = stats[k]
            if area < min_area:
                continue
            rows = max(1, int(round(FEET_FRAC * h)))
            ys, xs = np.nonzero(labels[y + h - rows:y + h, x:x + w] == k)
            u = x + float(np.median(xs)) + 0.5
            v = y + h                               # the bottom edge of the lowest row
            top = np.flatnonzero(labels[y, x:x + w] == k)
            head = (x + float(np.median(top)) + 0.5, float(y))
            # feet cut by the image border or by the table in front of them
            hidden = y + h >= H - 1 or bool(top_mask[min(y + h, H - 1), x:x + w][xs.min():xs.max() + 1].any())
            out.append(Blob((x / s, y / s, (x + w) / s, (y + h) / s), float(area) / s ** 2,
                            ((u - 0.5) / s, (v - 0.5) / s), ((head[0] - 0.5) / s, (head[1] - 0.5) / s), hidden))
        return out


def floor_point(camera, uv, height: float = 0.0, depth: float = FOOT_DEPTH) -> np.ndarray | None:
    """Where the ray of pixel uv meets the plane ``height`` above the floor,
    moved ``depth`` away from the camera along the floor, as the floor point
    below it; None if the ray does not come down to that plane."""
    pts = cv2.undistortPoints(np.asarray(uv, np.float64).reshape(1, 1, 2), camera.K,
                              camera.dist if len(camera.dist) else None).reshape(2)
    d = camera.R.T @ np.array([pts[0], pts[1], 1.0])
    c = camera.centre
    z = FLOOR_Z + height
    if d[2] >= -1e-9 or c[2] <= z:
        return None
    p = c + (z - c[2]) / d[2] * d
    p[2] = FLOOR_Z
    away = np.array([d[0], d[1], 0.0])
    n = np.linalg.norm(away)
    return p + depth * away / n if n > 1e-9 else p


def blob_floor_point(camera, blob: Blob) -> np.ndarray | None:
    """The floor point below the player: from his feet, or where they are
    hidden from the top of his head (HEAD_TOP above the floor)."""
    if blob.feet_hidden:
        return floor_point(camera, blob.head, HEAD_TOP, 0.0)
    return floor_point(camera, blob.feet)


@dataclasses.dataclass
class PlayerTrack:
    """Per frame (T = len(frames)): roots (T, 2, 3) pelvis positions, boxes
    (T, 2, 4) px, measured (T, 2) bool (False: interpolated or NaN); player
    axis: index 0 the x < 0 end (side -1), index 1 the x > 0 end."""
    frames: np.ndarray
    times: np.ndarray
    roots: np.ndarray
    boxes: np.ndarray
    measured: np.ndarray

    def root_at(self, side: int, t: float) -> np.ndarray:
        """Pelvis (3,) of the player at end ``side`` at time t (nearest frame;
        NaN outside the track or unknown)."""
        if len(self.times) == 0 or t < self.times[0] - 0.1 or t > self.times[-1] + 0.1:
            return np.full(3, np.nan)
        i = int(np.argmin(np.abs(self.times - t)))
        return self.roots[i, 0 if side < 0 else 1].copy()


def track_players(blobs: dict, cameras: dict, times: dict) -> PlayerTrack:
    """Roots of both players per frame from each frame's blobs and camera
    (dicts keyed by frame index; frames without a camera are misses)."""
    frames = np.array(sorted(blobs), int)
    T = len(frames)
    t = np.array([times[f] for f in frames], float)
    roots = np.full((T, 2, 3), np.nan)
    boxes = np.full((T, 2, 4), np.nan)
    measured = np.zeros((T, 2), bool)
    last = [None, None]
    for i, f in enumerate(frames):
        cam = cameras.get(int(f))
        if cam is None:
            continue
        cands = [[], []]
        for b in blobs[f]:
            p = blob_floor_point(cam, b)
            if p is None or not (AREA_X[0] <= abs(p[0]) <= AREA_X[1]) or abs(p[1]) > AREA_Y:
                continue
            if not _person_sized(cam, b, p):
                continue
            cands[0 if p[0] < 0 else 1].append((b, p))
        for k in range(2):
            if not cands[k]:
                continue
            if last[k] is not None and t[i] - last[k][1] <= MAX_GAP_S:
                # the nearest to where he was; a jump further is a miss
                reach = max(MAX_STEP_M, PLAYER_SPEED * (t[i] - last[k][1]))
                near = [c for c in cands[k] if np.linalg.norm(c[1][:2] - last[k][0][:2]) <= reach]
                if not near:
                    continue
                b, p = min(near, key=lambda c: np.linalg.norm(c[1][:2] - last[k][0][:2]))
            else:            # (re)acquire: the biggest blob at that end, feet seen first
                b, p = max(cands[k], key=lambda c: (not c[0].feet_hidden, c[0].area))
            roots[i, k] = (p[0], p[1], FLOOR_Z + PELVIS_HEIGHT)
            boxes[i, k] = b.box
            measured[i, k] = True
            last[k] = (p, t[i])
    _fill_gaps(t, roots, measured)
    return PlayerTrack(frames, t, roots, boxes, measured)


def _person_sized(camera, blob: Blob, p) -> bool:
    """Is the blob as tall as a person standing at floor point p would look
    (SIZE_RANGE of the stature's image height; hidden feet: down to HIDDEN_MIN)?"""
    uv = camera.project(np.stack([p, p + (0.0, 0.0, HEAD_TOP)]))
    if not np.isfinite(uv).all():
        return False
    expect = float(np.linalg.norm(uv[1] - uv[0]))
    height = blob.box[3] - blob.box[1]
    lo = HIDDEN_MIN if blob.feet_hidden else SIZE_RANGE[0]
    return lo * expect <= height <= SIZE_RANGE[1] * expect


def _fill_gaps(t, roots, measured):
    for k in range(2):
        ok = np.flatnonzero(measured[:, k])
        for a, b in zip(ok[:-1], ok[1:]):
            if b - a > 1 and t[b] - t[a] <= MAX_GAP_S:
                s = (t[a + 1:b] - t[a]) / (t[b] - t[a])
                roots[a + 1:b, k] = roots[a, k] + s[:, None] * (roots[b, k] - roots[a, k])


def paddle_at(side: int, t: float, hits, root_at) -> tuple[np.ndarray, str]:
    """Paddle position (3,) of the player at end ``side`` at t and how it was
    obtained ("contact", "interpolated", "ready offset"); see the module doc.
    hits: events.Hit-like objects (t, side, position)."""
    own = sorted((h for h in hits if h.side == side), key=lambda h: h.t)
    root = np.asarray(root_at(side, t), float)
    for h in own:
        if abs(h.t - t) < 1e-6:
            return np.asarray(h.position, float).copy(), "contact"
    offsets = []
    for h in own:
        r = np.asarray(root_at(side, h.t), float)
        if np.isfinite(r).all():
            offsets.append((h.t, np.asarray(h.position, float) - r))
    if not offsets:
        return root + (READY_OFFSET if side < 0 else mirror(READY_OFFSET)), "ready offset"
    ts = np.array([o[0] for o in offsets])
    off = np.array([o[1] for o in offsets])
    return root + np.array([np.interp(t, ts, off[:, d]) for d in range(3)]), "interpolated"
