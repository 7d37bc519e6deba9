"""Find the ITTF table's named keypoints in broadcast frames and calibrate a shot.

``detect_table(image_bgr, prev=None, camera=None, view=None) -> TableDetection``
finds, in one BGR uint8 frame, the pixels of the keypoints of
``camera.TABLE_KEYPOINTS`` it can see: the four corners always, the net post
tops and the net top ends above the side lines where the net is measurable.
``TableNotFound`` (a ValueError) says why not: no table-coloured region, the
region too small, touching the image border, or edges not found. A bad image
(not (H, W, 3) uint8) or camera (NaN, not a Camera) is a ValueError saying so.
With ``prev`` the search starts from the last frame's table (its box, grown
by a quarter, and its edges: a player covering a corner then does not move
it), and the whole frame is searched if that fails.

Method.
1. Table colour: blue pixels (OpenCV hue 95-135, saturated); the largest
   region, plus big pieces beside it (the net or a player can cut the top in
   two), then only pixels near the region's median colour (so the darker side
   face under the near edge is not top). Too small: under MIN_AREA_FRAC of
   the image.
1b. No blue table (or the blue region touches the frame's edge: a blue
   floor): a table of any colour, ``contrast_region`` (colour clusters; a
   filled quadrilateral piece, not touching the edge, contrasting with the
   ring round it); the painted edge lines are then the pixels near the top
   brighter than both the top and the floor (white or pink lines).
2. Quadrilateral: the convex hull of the region (it bridges occluding
   players), reduced to 4 vertices (1b: the largest quadrilateral on the
   hull's vertices, so a player over an end does not move a corner).
3. Edges: along each side, profiles across the edge of "table or white line"
   (so white edge lines, when painted, count as table: the table's edge is
   the line's outer edge); per profile the subpixel 0.5 crossing; a robust
   line fit (profiles through an occluder are outliers) and again from the
   refined lines. Corners are the intersections of adjacent lines.
4. Labels: the pair of opposite sides nearest horizontal in the image are the
   near and far edges; if the table is much wider than deep in the image
   (ratio > SIDE_RATIO) the camera looks along the long edge ("side" view,
   camera on the y < 0 side), else it looks along the table ("end" view,
   camera behind the agent's end, x < 0). A camera on the other side gives
   the table frame turned by 180 degrees about z (the table is symmetric).
5. Net: on the table-plane homography of the corners, the post bases are
   (0, +-(w/2 + overhang), 0). Up is the image's up, or the vertical of
   ``camera`` where one is given (detect twice, the second time with the
   first calibration: ``calibrate_shot`` does). End view: the net band is not
   table; its top edge (where the table shows again above the base line,
   column by column) as a robust line; each post top is on that line at the
   centre of the dark run (a post is darker than both the floor outside and
   the net inside) next to where the vertical through the post base meets
   it; if a post is not seen and a camera is given, the net top end above the
   side line (the vertical through the side line's middle cut with the top
   line) stands in. Side view: the net is seen edge-on; the far post top is
   where the post stops standing out from its flanks above its base (half
   the contrast just under its top). The near post is not measured.
2b. With a ``prev`` detection, step 2 is its quadrilateral instead, and each
   edge first keeps only the profiles within 3 px of the previous edge.

``TableDetection.score`` (0..1) is the fraction of edge profiles that agree
with the fitted lines; ``reason`` lists what was not measured.

``calibrate_shot(frames, fps, every=5) -> ShotCalibration`` calibrates a
shot's camera per frame: ``camera.calibrate_from_table`` on the first frame
whose detection calibrates (rms <= MAX_RMS_PX; the detection is redone with
that camera's vertical and calibrated again), then every ``every`` frames
``camera.track_camera`` (pan, tilt, zoom about the fixed camera centre) warm-
started from the camera the last two key cameras extrapolate to
(``_extrapolate``: a pan at the same rate), on the table found by the cheap
update (step 1b without the clustering: ``tracked_region`` gives each pixel
to the nearest of the last full search's colour clusters near the
extrapolated table, and the edges start from it; the full search where it
finds no table, or where its table's camera does not fit; where that does not fit: the pose refitted at
the last focal length with the centre free, else the key frame calibrated
afresh; a tracked key frame that misses MAX_RMS_PX leaves its worst keypoint
out where the rest then fit within LEFT_OUT_RMS_PX), the frames between
interpolated (focal linearly, rotation by slerp); the last frame is a key
frame too (else the frames after the last key frame hold its camera). Every
camera is upright (``Camera.upright``; ``calibrate_from_table`` gives no other
and a tracked one that is not is refused). At the shot's end the key cameras
are refitted together about one shared camera centre (``_share_centre``: a
first calibration of an end view fixes the centre's distance, so the focal
length, loosely, and tracking keeps that centre) and the frames between
re-interpolated.
Streaming: frames (``video_io.Frame`` or plain images, indexed from 0) are
read once; the key frames' detections are kept (small) for the refit. ShotCalibration: cameras per
frame index, reprojection_rms_px per calibrated (key) frame, failures as
(frame index, reason).
"""
from __future__ import annotations

import dataclasses
import itertools
import logging
import math
from collections.abc import Iterable

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation, Slerp

from pipeline.video_annotation.camera import (F_GRID, TABLE_KEYPOINTS, CalibrationError, Camera,
                                              calibrate_from_table, track_camera)
from world.scene import NET_HEIGHT, NET_OVERHANG, TABLE_LENGTH, TABLE_WIDTH

log = logging.getLogger("pipeline.video_annotation.table_detect")

HALF_L, HALF_W = TABLE_LENGTH / 2, TABLE_WIDTH / 2
POST_Y = HALF_W + NET_OVERHANG
TABLE_HUE = (95, 135)        # OpenCV hue (0-180) of a blue table top
MIN_SAT = 90                 # 0-255: the table is a saturated colour
MIN_AREA_FRAC = 0.01         # of the image: a smaller table is not calibratable
SIDE_RATIO = 2.2             # image width / depth of the table above which the view is "side"
PROFILE_HALF = 12.0          # px at 1280 wide (more in bigger images): edge profiles run this far
                             # either side of the current line (a white edge line fits inside)
SEG_WIDTH = 320             # px: the colour clustering of a table of any colour runs this wide
SEG_CLUSTERS = 8            # colour clusters (k-means in Lab)
MIN_SOLIDITY = 0.65         # a table piece's area over its convex hull's (players and the net cut it)
MIN_ASPECT = 0.12           # a table piece's image height over its width (and back) at least
MIN_QUAD_FILL = 0.85        # the largest quadrilateral in its hull covers this much of it
MIN_CONTRAST = 12.0         # Lab units between the top and the ring round it
LINE_CONTRAST = 25.0        # Lab lightness: an edge line is this much brighter than the top and the floor
COLOUR_TOL = 14.0           # Lab units: pixels this near the top's median colour are top (at least)
TAPE_CONTRAST = 60.0        # Lab lightness: the net's white tape over the dark top behind it
MAX_ZOOM_STEP = 1.3         # focal length ratio a fresh calibration may be off the last key frame's
MAX_CAMERA_M = 60.0         # a broadcast camera is within this of the table
MAX_RMS_PX = 3.0             # a calibration worse than this is a failure
LEFT_OUT_RMS_PX = 1.5        # a key frame's fit with its worst keypoint left out must be this good
SHARED_RMS_SLACK_PX = 0.1    # the shared centre's median key-frame rms may exceed the stream's by this
MIN_SHARED_KEYS = 3          # key frames a shot needs before they refit its camera centre together

# Corner labels by (near/far, left/right) in the image, per view (see module doc).
_CORNERS = {
    "side": {("near", "left"): "corner_xneg_yneg", ("near", "right"): "corner_xpos_yneg",
             ("far", "left"): "corner_xneg_ypos", ("far", "right"): "corner_xpos_ypos"},
    "end": {("near", "left"): "corner_xneg_ypos", ("near", "right"): "corner_xneg_yneg",
            ("far", "left"): "corner_xpos_ypos", ("far", "right"): "corner_xpos_yneg"},
}


# The corners in order round the table (a quadrilateral's vertex cycle).
_CYCLE = ("corner_xneg_yneg", "corner_xpos_yneg", "corner_xpos_ypos", "corner_xneg_ypos")


class TableNotFound(ValueError):
    """No table found in a frame; the message says why."""


class _EdgesNotFound(TableNotFound):
    """The table's region was found but not its edge lines from the quad given
    (the last key frame's, tracked): ``detect_table`` does not search the same
    box from the same quad again (on both real clips that search failed too
    every time) but the whole frame."""


@dataclasses.dataclass
class TableDetection:
    points: dict[str, tuple[float, float]]     # keypoint label -> (u, v) px
    score: float                               # 0..1 edge support
    reason: str                                # what was not measured ("" if all)
    view: str = "side"                         # "side" or "end"
    lines: np.ndarray | None = None            # (4, 3) edge lines a u + b v + c = 0, in order round the table
    colour: "TableColour | None" = None        # the top's colour model (tables found by contrast_region)
    tracked: bool = False                      # found by the cheap update (tracked_region), not a full search


@dataclasses.dataclass
class TableColour:
    """What a full colour search learnt of a table of any colour, for the cheap
    update between full searches (``tracked_region``): the k-means centres
    (Lab, as cv2 gives them at the 1/scale copy), the table's cluster, the
    top's median Lab colour and the distance to it that counts as top, and
    the surround's median Lab colour."""
    centres: np.ndarray
    cluster: int
    lab_median: np.ndarray
    tolerance: float
    surround: np.ndarray


def check_image(image) -> np.ndarray:
    """The image as (H, W, 3) uint8 BGR, or a ValueError that says what is wrong."""
    if not isinstance(image, np.ndarray):
        raise ValueError(f"image must be a numpy array (H, W, 3) uint8 BGR, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ValueError(f"image must be uint8 BGR, got dtype {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 16 or image.shape[1] < 16:
        raise ValueError(f"image must have shape (H, W, 3) with H, W >= 16, got {image.shape}")
    return image


# --------------------------------------------------------------------------
# Table region and edges.
def _table_region(hsv, image_area):
    """Binary mask (uint8 0/1) of the table top and its median HSV colour."""
    seed = cv2.inRange(hsv, (TABLE_HUE[0], MIN_SAT, 40), (TABLE_HUE[1], 255, 255))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(seed, connectivity=8)
    if n <= 1:
        raise TableNotFound("no table-coloured (blue) region in the image")
    areas = stats[1:, cv2.CC_STAT_AREA]
    big = int(np.argmax(areas)) + 1
    if areas[big - 1] < MIN_AREA_FRAC * image_area:
        raise TableNotFound(f"the table-coloured region is too small ({areas[big - 1]} px, "
                            f"need {MIN_AREA_FRAC:.0%} of the image)")
    # pieces of the top cut off by the net or a player: big and near the main one
    x, y, bw, bh = stats[big, :4]
    keep = [big]
    for k in range(1, n):
        if k == big or areas[k - 1] < 0.05 * areas[big - 1]:
            continue
        kx, ky, kw, kh = stats[k, :4]
        if kx < x + bw + bw // 3 and kx + kw > x - bw // 3 and ky < y + bh + bh // 2 and ky + kh > y - bh // 2:
            keep.append(k)
    region = (lab == big) if len(keep) == 1 else np.isin(lab, keep)
    step = max(1, int(math.sqrt(areas[big - 1] / 20000)))          # ~20k samples are plenty for a median
    med = np.median(hsv[::step, ::step][region[::step, ::step]], axis=0)
    # near the median colour only: the side face under the near edge is darker
    lo = (max(0, med[0] - 12), 0.5 * med[1], 0.72 * med[2])
    hi = (min(180, med[0] + 12), 255, 255)
    top = cv2.inRange(hsv, lo, hi) > 0
    top &= cv2.dilate(region.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    return top.astype(np.uint8), med


def _members(cc, labels, n):
    """uint8 0/1 mask of the components ``labels`` of the label image cc (labels
    0..n-1): ``np.isin(cc, labels)``'s, by one equality or a lookup table
    (np.isin sorts and searches: 3-10 times slower, and the colour search
    runs it for every piece it grows)."""
    if len(labels) == 1:
        return (cc == labels[0]).view(np.uint8)
    lut = np.zeros(n, np.uint8)
    lut[list(labels)] = 1
    return lut[cc]


def _hull_of(cc, labels, n):
    """Convex hull and pixel area of the components ``labels`` of the label image cc (labels 0..n-1)."""
    region = _members(cc, labels, n)
    hull = cv2.convexHull(np.vstack(cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)[0]))
    return hull, float(region.sum())


def _contrast_search(bgr, image_area):
    """The table top of any colour (grey, black, green, ...): a region of one
    colour that contrasts with its surround. Colours are clustered (k-means in
    Lab on a ~320 px wide copy); per cluster the pieces that do not touch the
    image border (the floor and the boards do), the big ones near each other
    merged (the net and the centre line cut the top in pieces); a candidate is
    filled (its area over its convex hull's, at least MIN_SOLIDITY),
    quadrilateral, and differs from the ring round it by at least
    MIN_CONTRAST (Lab units). The biggest filled one wins (area times
    solidity). Mask (uint8 0/1) at full size and its median HSV colour, as
    ``_table_region``, and the surround's median Lab colour."""
    h, w = bgr.shape[:2]
    scale = max(1, int(round(w / SEG_WIDTH)))
    small = cv2.resize(bgr, (w // scale, h // scale), interpolation=cv2.INTER_AREA)
    lab = cv2.cvtColor(small, cv2.COLOR_BGR2Lab)
    hs, ws = lab.shape[:2]
    cv2.setRNGSeed(0)                   # k-means++ seeding: the same frame gives the same clusters
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 1.0)
    _, labels, centres = cv2.kmeans(lab.reshape(-1, 3).astype(np.float32), SEG_CLUSTERS, None, crit, 1,
                                    cv2.KMEANS_PP_CENTERS)
    labels = labels.reshape(hs, ws)
    ker = np.ones((3, 3), np.uint8)
    min_piece = 0.001 * hs * ws
    best, best_score, why = None, 0.0, "no region of one colour that contrasts with its surround"
    for k in range(SEG_CLUSTERS):
        m = cv2.morphologyEx((labels == k).astype(np.uint8), cv2.MORPH_OPEN, ker)
        n, cc, st, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        pieces = [j for j in range(1, n) if st[j, 4] >= min_piece and st[j, 0] > 0 and st[j, 1] > 0
                  and st[j, 0] + st[j, 2] < ws and st[j, 1] + st[j, 3] < hs]
        pieces.sort(key=lambda j: -st[j, 4])
        used = set()
        for j in pieces:
            if j in used:
                continue
            x, y, bw, bh = st[j, :4]
            group = [j]
            hull, area = _hull_of(cc, group, n)
            # the pieces near it, biggest first, each kept only while the whole stays filled
            for q in pieces:
                if q in used or q == j or st[q, 4] < 0.05 * st[j, 4]:
                    continue
                qx, qy, qw, qh = st[q, :4]
                if qx < x + bw + bw // 3 and qx + qw > x - bw // 3 and qy < y + bh + bh // 2 and qy + qh > y - bh // 2:
                    h2, a2 = _hull_of(cc, group + [q], n)
                    if a2 / max(cv2.contourArea(h2), 1.0) >= MIN_SOLIDITY:
                        group, hull, area = group + [q], h2, a2
            used.update(group)
            region = _members(cc, group, n)
            if area * scale * scale < MIN_AREA_FRAC * image_area:
                continue
            hull_area = max(cv2.contourArea(hull), 1.0)
            solidity = area / hull_area
            if solidity < MIN_SOLIDITY:
                continue
            # a table is a quadrilateral seen from above its plane: not a thin strip (a board)
            _, _, bw, bh = cv2.boundingRect(hull)
            if bh < MIN_ASPECT * bw or bw < MIN_ASPECT * bh:
                continue
            if cv2.contourArea(_inscribed_quad(hull).astype(np.float32)) < MIN_QUAD_FILL * hull_area:
                continue
            filled = np.zeros_like(region)
            cv2.fillConvexPoly(filled, hull, 1)
            size = math.sqrt(float(filled.sum()))
            r = max(2, int(0.08 * size))
            ring = (cv2.dilate(filled, np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0) & (filled == 0)
            if ring.sum() < 10:
                continue
            inner = np.median(lab[region > 0].astype(np.float32), axis=0)
            outer = np.median(lab[ring].astype(np.float32), axis=0)
            contrast = float(np.linalg.norm(inner - outer))
            log.debug("candidate %s: area %d solidity %.2f contrast %.0f", cv2.boundingRect(hull), area, solidity,
                      contrast)
            if contrast < MIN_CONTRAST:
                why = f"the best region of one colour contrasts too little with its surround ({contrast:.0f})"
                continue
            score = area * solidity
            if score > best_score:
                best, best_score, surround, best_k = region, score, outer, k
    if best is None:
        raise TableNotFound(why)
    return _top_of(bgr, best, scale, surround, centres, best_k)


def _top_of(bgr, best, scale, surround, centres, cluster):
    """The full-size top mask (uint8 0/1), its median HSV colour, the surround's
    median Lab colour and the TableColour model from the region ``best`` found
    at 1/scale size (pixels of the k-means cluster ``cluster`` of ``centres``)."""
    h, w = bgr.shape[:2]
    region = cv2.resize(best, (w, h), interpolation=cv2.INTER_NEAREST) > 0
    step = max(1, int(math.sqrt(region.sum() / 20000)))
    # the colour work in the region's box only (grown by the dilation's reach), on
    # the same step grid as the whole image (speed: the same values as over it all)
    grow = scale + 1
    ys, xs = np.nonzero(region.any(1))[0], np.nonzero(region.any(0))[0]
    by0, bx0 = max(0, ys[0] - grow) // step * step, max(0, xs[0] - grow) // step * step
    by1, bx1 = min(h, ys[-1] + grow + 1), min(w, xs[-1] + grow + 1)
    box = (slice(by0, by1), slice(bx0, bx1))
    region_box = region[box]
    lab = cv2.cvtColor(bgr[box], cv2.COLOR_BGR2Lab).astype(np.float32)
    med = np.median(lab[::step, ::step][region_box[::step, ::step]], axis=0)
    # near the median colour only (the side face under the near edge is darker)
    dist = np.linalg.norm(lab - med, axis=-1)
    spread = np.median(dist[::step, ::step][region_box[::step, ::step]])
    top_box = dist < max(COLOUR_TOL, 4.0 * spread)
    top_box &= cv2.dilate(region_box.astype(np.uint8), np.ones((2 * scale + 3, 2 * scale + 3), np.uint8)) > 0
    hsv = cv2.cvtColor(bgr[box], cv2.COLOR_BGR2HSV)
    top = np.zeros((h, w), np.uint8)
    top[box] = top_box
    model = TableColour(np.asarray(centres, np.float32), int(cluster), med, max(COLOUR_TOL, 4.0 * spread),
                        np.asarray(surround, float))
    return top, np.median(hsv[::step, ::step][top_box[::step, ::step]], axis=0), surround, model


def contrast_region(bgr, image_area):
    """The table top of any colour (see ``_contrast_search``): its mask (uint8
    0/1) at full size, its median HSV colour and the surround's median Lab colour."""
    return _contrast_search(bgr, image_area)[:3]


def tracked_region(bgr, quad, model: "TableColour", margin):
    """The table top near a tracked quadrilateral ``quad`` (crop pixels) without
    the colour clustering: each pixel of the 1/scale copy given to the nearest
    of the last full search's k-means centres (``model``), the table's cluster
    kept within ``margin`` px of the quad, then the same full-size colour step
    as ``contrast_region``. A few ms against k-means' tens; the caller falls
    back to the full search where this finds no table or its edges do not fit.
    Same returns as ``_contrast_search``."""
    h, w = bgr.shape[:2]
    scale = max(1, int(round(w / SEG_WIDTH)))
    small = cv2.resize(bgr, (w // scale, h // scale), interpolation=cv2.INTER_AREA)
    lab = cv2.cvtColor(small, cv2.COLOR_BGR2Lab).astype(np.float32)
    hs, ws = lab.shape[:2]
    # nearer the table's centre c than any other c_j: 2 x.(c_j - c) < |c_j|^2 - |c|^2,
    # one linear map for all j (cv2.transform) instead of the distances to every centre
    c = model.centres[model.cluster].astype(np.float64)
    others = np.delete(model.centres.astype(np.float64), model.cluster, axis=0)
    gap = cv2.transform(lab, (2.0 * (others - c)).astype(np.float32))
    bound = (others ** 2).sum(1) - c @ c
    region = (gap < bound.astype(np.float32)).all(-1).astype(np.uint8)
    region = cv2.morphologyEx(region, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    near = np.zeros((hs, ws), np.uint8)
    cv2.fillConvexPoly(near, np.round(quad / scale).astype(np.int32), 1)
    reach = 2 * int(math.ceil(margin / scale)) + 1
    region &= cv2.dilate(near, np.ones((reach, reach), np.uint8))
    if region.sum() * scale * scale < MIN_AREA_FRAC * h * w:
        raise TableNotFound(f"the tracked table's colour covers too little ({int(region.sum()) * scale * scale} px)")
    return _top_of(bgr, region, scale, model.surround, model.centres, model.cluster)


def _inscribed_quad(hull) -> np.ndarray:
    """The largest quadrilateral (4, 2) with its vertices among those of the
    convex hull (simplified to at most ~16): a player over one end cuts the
    hull's corner, and the four extreme vertices still span the table."""
    peri = cv2.arcLength(hull, True)
    poly = hull.reshape(-1, 2).astype(float)
    for frac in (0.004, 0.008, 0.016, 0.03):
        if len(poly) <= 16:
            break
        poly = cv2.approxPolyDP(hull, frac * peri, True).reshape(-1, 2).astype(float)
    n = len(poly)
    if n < 4:
        raise TableNotFound(f"the table region is not a quadrilateral ({n} sides)")
    idx = np.array([c for c in itertools.combinations(range(n), 4)])
    q = poly[idx]                                        # (C, 4, 2), in hull order: a convex quad
    x, y = q[..., 0], q[..., 1]
    area = 0.5 * np.abs((x * np.roll(y, -1, 1) - np.roll(x, -1, 1) * y).sum(1))
    return q[int(np.argmax(area))]


def _quad_from_mask(mask, inscribed=False) -> np.ndarray:
    """(4, 2) vertices of the region's convex hull reduced to a quadrilateral
    (``inscribed``: the largest one on the hull's vertices, _inscribed_quad)."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    hull = cv2.convexHull(np.vstack(contours))
    peri = cv2.arcLength(hull, True)
    if inscribed:
        return _inscribed_quad(hull)
    for frac in (0.01, 0.02, 0.03, 0.05, 0.08, 0.12):
        approx = cv2.approxPolyDP(hull, frac * peri, True)
        if len(approx) <= 4:
            break
    if len(approx) != 4:
        raise TableNotFound(f"the table region is not a quadrilateral ({len(approx)} sides)")
    return approx.reshape(4, 2).astype(float)


def _fit_line(pts, keep_px=1.0, prior=None, prior_px=3.0):
    """Robust total-least-squares line (a, b, c), a^2 + b^2 = 1, and the inlier
    mask; with a ``prior`` line, only points within prior_px of it start."""
    ok = np.ones(len(pts), bool)
    if prior is not None:
        near = np.abs(pts @ prior[:2] + prior[2]) <= prior_px
        if near.sum() >= 6:
            ok = near
    for _ in range(4):
        if ok.sum() < 4:
            return None, ok
        c0 = pts[ok].mean(0)
        _, vecs = np.linalg.eigh(np.cov((pts[ok] - c0).T))
        nrm = vecs[:, 0]                               # least spread: the normal
        line = np.array([nrm[0], nrm[1], -nrm @ c0])
        r = np.abs(pts @ line[:2] + line[2])
        mad = np.median(r[ok])
        ok = r <= max(keep_px, 3.0 * mad)
    return line, ok


def _edge_points(T, a, b, outward, n_samples, half):
    """Subpixel edge points along the side a -> b: where the tableness T falls
    through 0.5 going outward (profiles that do not start inside and end
    outside, e.g. through an occluder, are left out)."""
    s = np.linspace(0.06, 0.94, n_samples)
    base = a[None] + s[:, None] * (b - a)[None]
    d = np.arange(-half, half + 0.25, 0.5)
    xy = base[:, None, :] + d[None, :, None] * outward[None, None, :]
    prof = cv2.remap(T, xy[..., 0].astype(np.float32), xy[..., 1].astype(np.float32),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    inside = prof >= 0.5
    # the last fall below 0.5: a white edge line (or a gap before it) is table
    last = prof.shape[1] - 1 - np.argmax(inside[:, ::-1], axis=1)
    ok = inside[:, 0] & ~inside[:, -1]
    rows = np.flatnonzero(ok)
    k = last[ok] + 1
    p0, p1 = prof[rows, k - 1], prof[rows, k]
    off = d[k - 1] + (p0 - 0.5) / (p0 - p1) * (d[k] - d[k - 1])
    return base[rows] + off[:, None] * outward[None]


def _intersect(l1, l2):
    p = np.cross(l1, l2)
    if abs(p[2]) < 1e-12:
        return np.array([np.nan, np.nan])
    return p[:2] / p[2]


def _refine_quad(T, quad, tracked=False, half=PROFILE_HALF):
    """Edge lines (4, 3), corners (4, 2) (corner i between lines i-1 and i) and
    support. ``tracked``: the quad is the last frame's table, so the edges
    start near its sides (an occluder's boundary further away is ignored)."""
    centre = quad.mean(0)
    lines, support = [], []
    for i in range(4):
        a, b = quad[i], quad[(i + 1) % 4]
        for _ in range(2):                    # from the quad, then from the fitted line
            tang = (b - a) / np.linalg.norm(b - a)
            outward = np.array([tang[1], -tang[0]])
            if outward @ ((a + b) / 2 - centre) < 0:
                outward = -outward
            n = int(np.clip(np.linalg.norm(b - a) / 3, 12, 160))
            pts = _edge_points(T, a, b, outward, n, half)
            prior = None
            if tracked or _ > 0:
                prior = np.array([outward[0], outward[1], -outward @ a])
            line, ok = _fit_line(pts, prior=prior) if len(pts) >= 6 else (None, None)
            if line is None:
                raise TableNotFound(f"the table's edge lines were not found (side {i}: "
                                    f"{len(pts)} of {n} edge profiles)")
            # the fitted line's points nearest a and b: the next pass runs along it
            a = a - (line[:2] @ a + line[2]) * line[:2]
            b = b - (line[:2] @ b + line[2]) * line[:2]
        lines.append(line)
        support.append(ok.sum() / n)
    lines = np.array(lines)
    corners = np.array([_intersect(lines[i - 1], lines[i]) for i in range(4)])
    return lines, corners, float(np.mean(support))


def _label_corners(corners, view):
    """label -> corner pixel, and the view ("side"/"end")."""
    # opposite side pairs (0, 2) and (1, 3); side i runs corner i -> corner i+1
    def horiz(i):
        d = corners[(i + 1) % 4] - corners[i]
        return abs(d[0]) / (np.linalg.norm(d) + 1e-9)
    pair = (0, 2) if horiz(0) + horiz(2) >= horiz(1) + horiz(3) else (1, 3)
    sides = [(corners[i], corners[(i + 1) % 4]) for i in pair]
    mid_v = [(p[1] + q[1]) / 2 for p, q in sides]
    near, far = (sides[0], sides[1]) if mid_v[0] > mid_v[1] else (sides[1], sides[0])
    if view is None:
        width = max(abs(near[0][0] - near[1][0]), abs(far[0][0] - far[1][0]))
        depth = abs(np.mean([near[0][1], near[1][1]]) - np.mean([far[0][1], far[1][1]]))
        view = "side" if width > SIDE_RATIO * max(depth, 1.0) else "end"
    names = _CORNERS[view]
    out = {}
    for tag, (p, q) in (("near", near), ("far", far)):
        left, right = (p, q) if p[0] < q[0] else (q, p)
        out[names[(tag, "left")]] = left
        out[names[(tag, "right")]] = right
    return out, view


# --------------------------------------------------------------------------
# Net.
def _up(camera: Camera | None, X):
    """Unit image direction of the world vertical at table point X."""
    if camera is not None:
        # the direction only: the camera may be a few frames old
        d = camera.project(np.asarray(X) + (0, 0, NET_HEIGHT)) - camera.project(np.asarray(X, float))
        if np.isfinite(d).all() and np.linalg.norm(d) > 1e-6:
            return d / np.linalg.norm(d)
    return np.array([0.0, -1.0])


def _sample(img, pts):
    """Bilinear samples of a float image (H, W[, C]) at points (N, 2)."""
    return cv2.remap(img, pts[:, 0].astype(np.float32)[None], pts[:, 1].astype(np.float32)[None],
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[0]


def _falls(p, d, start=0):
    """Subpixel offset where the profile p (over offsets d) first drops below
    0.5 after ``start``, or None (never above, or never below)."""
    if p[start] < 0.5:
        return None
    below = np.flatnonzero(p[start:] < 0.5)
    if not len(below):
        return None
    k = start + int(below[0])
    t = (p[k - 1] - 0.5) / (p[k - 1] - p[k])
    return d[k - 1] + t * (d[k] - d[k - 1])


def _post_along(grey, p0, tang, up, line, max_width, reach=12.0, depth=3.0):
    """The post top near p0 on the net's top line: the centre of the dark run
    (a post is darker than what is beside it) sampled ``depth`` px under the line
    of ``grey`` (the crop's grey levels, float32)."""
    t = np.arange(-reach, reach + 0.25, 0.5)
    pts = p0[None] + t[:, None] * tang[None] - depth * up[None]
    g = _sample(grey, pts)
    # darker than what is on either side (background outside, the net inside)
    dark = g < min(np.median(g[:6]), np.median(g[-6:])) - 25.0
    if not dark.any():
        return None
    runs = np.split(np.flatnonzero(dark), np.flatnonzero(np.diff(np.flatnonzero(dark)) > 1) + 1)
    run = min(runs, key=lambda r: abs(t[r].mean()))                   # the run nearest the prediction
    if len(run) * 0.5 > max_width:                                     # wider than a post
        return None
    q = p0 + t[run].mean() * tang
    return q - (line[:2] @ q + line[2]) * line[:2]                     # back onto the top line


def _tape_tops(image, mids, camera, d, lightness=None):
    """Points of the net's top edge in the end view from its white tape:
    along the net's base line, upwards, the first run brighter than half way
    from the profile's median to its brightest (at least TAPE_CONTRAST
    lighter), its upper edge (the half-way crossing). ``lightness``: the
    image's Lab lightness (float32) where the caller has it already."""
    if lightness is None:
        lightness = cv2.cvtColor(image, cv2.COLOR_BGR2Lab)[..., 0].astype(np.float32)
    tops = []
    for s in np.linspace(0.1, 0.9, 40):
        b = mids[-1] + s * (mids[1] - mids[-1])
        up = _up(camera, (0.0, (2 * s - 1) * HALF_W, 0.0))
        prof = _sample(lightness, b[None] + d[:, None] * up[None])
        base, peak = float(np.median(prof)), float(prof.max())
        if peak - base < TAPE_CONTRAST:
            continue
        level = 0.5 * (base + peak)
        bright = np.flatnonzero(prof >= level)
        k = int(bright[0])
        while k + 1 < len(prof) and prof[k + 1] >= level:
            k += 1
        if k + 1 >= len(prof) or k == 0:
            continue
        t = (prof[k] - level) / max(prof[k] - prof[k + 1], 1e-6)
        tops.append(b + (d[k] + t * (d[k + 1] - d[k])) * up)
    return tops


def _net_points(image, T, Hm, view, camera, shape, lightness=None):
    """Net keypoints: label -> (u, v), and a note on what was not measured.
    T: the table top's mask (float32 0/1, no white lines); ``lightness``: the
    image's Lab lightness where the caller has it (``_tape_tops``)."""
    h, w = shape

    def H(x, y):
        p = Hm @ np.array([x, y, 1.0])
        return p[:2] / p[2]

    bases = {s: H(0.0, s * POST_Y) for s in (-1, 1)}
    mids = {s: H(0.0, s * HALF_W) for s in (-1, 1)}
    # the net's height in px is at most about its height at the scale of the table's width
    scale = max(np.linalg.norm(mids[1] - mids[-1]) / TABLE_WIDTH,       # px/m across the image
                np.linalg.norm(H(HALF_L, 0.0) - H(-HALF_L, 0.0)) / TABLE_LENGTH)
    hmax = max(6.0, 2.0 * NET_HEIGHT * scale)
    names = {-1: "yneg", 1: "ypos"}
    out = {}
    d = np.arange(0.5, hmax, 0.5)

    def inside(p):
        return np.isfinite(p).all() and 1 <= p[0] < w - 2 and 1 <= p[1] < h - 2

    if view == "end":
        # the net band (not table) above its base line, up to where the table shows again
        tops = []
        for s in np.linspace(0.1, 0.9, 40):
            b = mids[-1] + s * (mids[1] - mids[-1])
            up = _up(camera, (0.0, (2 * s - 1) * HALF_W, 0.0))
            off = _falls(1.0 - _sample(T, b[None] + d[:, None] * up[None]), d, 1)
            if off is not None:
                tops.append(b + off * up)
        if len(tops) < 10:
            # the net's mesh like the top (a dark table): its white top tape
            # instead, the upper edge of the first bright run above the base
            tops = _tape_tops(image, mids, camera, d, lightness)
        if len(tops) < 10:
            return out, "net top edge not found"
        line, ok = _fit_line(np.array(tops), keep_px=1.0)
        if line is None or ok.mean() < 0.5:
            return out, "net top edge not straight"
        tang = np.array([line[1], -line[0]])
        grey = None                             # the crop's grey levels, once for both posts
        for s in (-1, 1):
            for base, y, label in ((bases[s], POST_Y, f"net_post_top_{names[s]}"),
                                   (mids[s], HALF_W, f"net_top_{names[s]}")):
                up = _up(camera, (0.0, s * y, 0.0))
                # the vertical through the base, cut with the top line
                p = _intersect(line, np.cross([*base, 1.0], [*(base + up), 1.0]))
                if inside(p) and 0 < (p - base) @ up < hmax:
                    out[label] = p
            # the post itself: the dark run along the top line, just under it
            label = f"net_post_top_{names[s]}"
            if label in out:
                if grey is None:
                    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
                post = _post_along(grey, out[label], tang, up, line, max(4.0, 0.06 * scale),
                                   reach=max(12.0, 0.12 * scale))
                if post is not None:
                    out[label] = post
                    out.pop(f"net_top_{names[s]}", None)    # measured only through the vertical
                else:
                    out.pop(label)
            if camera is None:                  # the image's up is too rough a vertical for these
                out.pop(f"net_top_{names[s]}", None)
        return out, "" if len(out) == 2 else "net posts not found" + ("" if camera else " (no camera yet)")
    # side view, net seen edge-on: the far post (and net) stand out from the
    # background beside them, above the far post's base
    b = bases[1]
    up = _up(camera, (0.0, POST_Y, 0.0))
    side = np.array([-up[1], up[0]])
    img = image.astype(np.float32)
    dd = np.arange(-2.0, hmax, 0.5)
    line_pts = b[None] + dd[:, None] * up[None]
    flank = 0.5 * (_sample(img, line_pts + 6 * side) + _sample(img, line_pts - 6 * side))
    # the strongest difference across the post's width (a thin post may be a
    # dark outline round a light net edge; sampling one column could miss it)
    contrast = np.max([np.linalg.norm(_sample(img, line_pts + o * side) - flank, axis=-1)
                       for o in (-2, -1, 0, 1, 2)], axis=0)
    # the post's run starts at its base (within 3 px: the base pixel mixes with
    # the table) and ends where the contrast is gone for good (its top part may
    # be fainter than the rest)
    first = [i for i in range(len(dd)) if 0 <= dd[i] <= 3 and contrast[i] > 12.0]
    off = None
    if first:
        i0 = first[0]
        run = contrast[i0:][contrast[i0:] > 12.0]
        lo = max(20.0, 0.3 * float(np.median(run)))
        above = np.flatnonzero(contrast[i0:] > lo)
        last = i0 + int(above[-1]) if len(above) else len(dd) - 1     # none above the floor of the run: no top
        if last < len(dd) - 1:
            # the top: half the contrast just under it
            half = 0.5 * float(np.max(contrast[max(i0, last - 3):last + 1]))
            k = last + 1
            while k > i0 + 1 and contrast[k - 1] < half:
                k -= 1
            p0, p1 = contrast[k - 1], contrast[k]
            off = dd[k - 1] + (p0 - half) / max(p0 - p1, 1e-6) * (dd[k] - dd[k - 1])
    if off is None or off < 0.3 * hmax / 2:
        return out, "far net post not found"
    top = b + off * up
    if not inside(top):
        return out, "far net post out of view"
    out["net_post_top_ypos"] = top
    return out, "near net post not measured (side view)"


# --------------------------------------------------------------------------
def detect_table(image_bgr, prev: TableDetection | None = None, camera: Camera | None = None,
                 view: str | None = None, cheap: bool = True) -> TableDetection:
    """Table keypoints in one frame (see the module doc). ``prev`` (the last
    detection) fixes the view; ``camera`` (a rough calibration of this frame)
    gives the true vertical for the net; ``view`` forces "side" or "end".
    ``cheap`` (with a ``prev`` that has a colour model): the table of any
    colour found by the cheap update near prev's quadrilateral
    (``tracked_region``, no colour clustering; the result's ``tracked`` is
    True), the full search where that fails (of the whole frame where the
    update found the top but not its edges from prev's quad, from which the
    box's full search would start too); False: the full search only."""
    image = check_image(image_bgr)
    if camera is not None:
        if not isinstance(camera, Camera):
            raise ValueError(f"camera must be a camera.Camera, got {type(camera).__name__}")
        parts = (camera.fx, camera.fy, camera.cx, camera.cy, *camera.R.ravel(), *camera.t, *camera.dist)
        if not np.isfinite(parts).all() or camera.fx <= 0:
            raise ValueError("camera has non-finite values or a focal length <= 0 (fx, fy, cx, cy, R, t, dist)")
    if view is None and prev is not None:
        view = prev.view
    if view not in (None, "side", "end"):
        raise ValueError(f"view must be 'side' or 'end', got {view!r}")
    h, w = image.shape[:2]
    if prev is not None and prev.points:
        # search near the last table only (speed); the whole frame if it left that box
        pts = np.array(list(prev.points.values()))
        lo, hi = pts.min(0), pts.max(0)
        pad = 0.25 * (hi - lo) + 16
        x0, y0 = (int(max(0, v)) for v in lo - pad)
        x1, y1 = int(min(w, hi[0] + pad[0])), int(min(h, hi[1] + pad[1]))
        corners = [prev.points.get(k) for k in _CYCLE]
        quad = np.array(corners, float) if all(c is not None for c in corners) else None
        if x1 - x0 >= 32 and y1 - y0 >= 32:
            same_quad_failed = False
            if cheap and quad is not None and prev.colour is not None:
                try:
                    return _detect(image, (x0, y0, x1, y1), camera, view, quad, colour=prev.colour)
                except _EdgesNotFound:
                    # the box's full search would profile the same quad's edges on the top's
                    # mask by fresh clusters (or the same blue mask, where the top is blue
                    # now): they failed alike at every such key frame of both real clips
                    # (16 of 16), each a k-means of the box spent; the whole frame is next
                    same_quad_failed = True
                except TableNotFound:
                    pass
            if not same_quad_failed:
                try:
                    return _detect(image, (x0, y0, x1, y1), camera, view, quad)
                except TableNotFound:
                    pass
    return _detect(image, (0, 0, w, h), camera, view)


class _LastImageMemo:
    """Results per search box for the last image only (a few boxes: memory stays flat),
    failures (TableNotFound) kept too. The image is kept as a copy and compared by
    content, not the caller's array by identity: a reader that decodes into one buffer
    would otherwise get the last frame's table (the copy and the compare cost ~1 ms,
    a search ~100)."""

    def __init__(self):
        self.clear()

    def clear(self):
        self.image, self.results = None, {}

    def get(self, image, box, compute):
        if self.image is None or self.image.shape != image.shape or not np.array_equal(self.image, image):
            self.image, self.results = image.copy(), {}
        found = self.results.get(box)
        if found is None:
            try:
                found = compute()
            except TableNotFound as exc:
                found = exc
            self.results[box] = found
        if isinstance(found, TableNotFound):
            raise type(found)(str(found))
        return found


_REGION_MEMO = _LastImageMemo()     # _contrast_region_of's colour searches


def _contrast_region_of(image, box):
    """``contrast_region`` of ``image``'s crop ``box``, computed once per image
    and box: a key frame that tracking does not fit is searched again (near
    the last table, then the whole frame), and a first calibration detects
    twice (its second pass along the first camera's vertical), the same frame
    each time; k-means is most of the search. The last image's only (a few
    boxes), so memory stays flat."""
    x0, y0, x1, y1 = box
    top, med, floor, model = _REGION_MEMO.get(
        image, box, lambda: _contrast_search(image[y0:y1, x0:x1], image.shape[0] * image.shape[1]))
    return top.copy(), med, floor, model


_SURFACE_MEMO = _LastImageMemo()    # _detect's searches from the top's own mask


def _detect(image, box, camera, view, prev_quad=None, colour=None) -> TableDetection:
    """One detection in ``box``; ``colour`` (with ``prev_quad``): a table of any
    colour by the cheap update (``tracked_region``) instead of the full search.
    The top, its edges and corners do not depend on ``camera`` (only the net's
    points do, and the corners' labels on ``view``): a search from the top's
    own mask (no ``prev_quad``) is made once per image and box
    (``_SURFACE_MEMO``; a key frame that tracking does not fit searches the
    whole frame up to four times, with as many cameras: the tracked one, the
    last key frame's, none and a first calibration's; a first calibration
    twice), the last image's only, so memory stays flat."""
    x0, y0, x1, y1 = box
    if prev_quad is None and colour is None:
        found = _SURFACE_MEMO.get(image, box, lambda: _surface(image, box))
    else:
        found = _surface(image, box, prev_quad, colour)
    crop, top, lightness, lines, score, corners, model = found
    lines = lines.copy()                                # (the memo's stay as they are)
    ch, cw = crop.shape[:2]
    points, view = _label_corners(corners, view)
    src = np.array([TABLE_KEYPOINTS[k][:2] for k in points], np.float32)
    Hm = cv2.getPerspectiveTransform(src, np.array(list(points.values()), np.float32))
    net, note = _net_points(crop, top.astype(np.float32), Hm, view, camera, (ch, cw), lightness)
    points.update(net)
    lines[:, 2] -= lines[:, :2] @ np.array([x0, y0], float)    # back to full-image pixels
    return TableDetection({k: (float(p[0] + x0), float(p[1] + y0)) for k, p in points.items()},
                          score, note, view, lines, model, colour is not None and model is not None)


def _surface(image, box, prev_quad=None, colour=None):
    """``_detect``'s part that needs no camera nor view: (crop, top mask, the
    crop's Lab lightness (None for a blue top), edge lines and support, the
    corners (crop pixels), the colour model)."""
    x0, y0, x1, y1 = box
    h, w = image.shape[:2]
    crop = image[y0:y1, x0:x1]
    off = np.array([x0, y0], float)
    hsv = cv2.cvtColor(crop, cv2.COLOR_BGR2HSV)
    ch, cw = crop.shape[:2]

    def framed(quad):
        if (quad <= 1).any() or (quad[:, 0] >= cw - 2).any() or (quad[:, 1] >= ch - 2).any():
            what = "image border (corners out of view)" if (cw, ch) == (w, h) else "search box"
            raise TableNotFound(f"the table touches the {what}")
        return quad

    half = PROFILE_HALF * max(1.0, w / 1280)
    model = None
    try:
        top, med = _table_region(hsv, h * w)
        quad = framed(_quad_from_mask(top) if prev_quad is None else prev_quad - off)
        blue = True
    except TableNotFound as not_blue:
        # not a blue table (or a blue floor): one of any colour that contrasts with its surround
        try:
            if colour is not None and prev_quad is not None:
                # the edges' profiles reach `half` either side of the last quad: no further
                top, med, floor, model = tracked_region(crop, prev_quad - off, colour, half + 4.0)
            else:
                top, med, floor, model = _contrast_region_of(image, box)
            quad = framed(_quad_from_mask(top, inscribed=True) if prev_quad is None else prev_quad - off)
        except TableNotFound as other:
            raise TableNotFound(f"{not_blue}; {other}") from None
        blue = False
    white = (hsv[..., 1] < 60) & (hsv[..., 2] > max(150, med[2]))
    reach = 2 * int(half * 0.7) + 1                  # white within this of the top counts as an edge line
    near_top = cv2.dilate(top, np.ones((reach, reach), np.uint8)) > 0     # once: the band and the edge mask use it
    if not blue:
        # painted edge lines of any colour (white, pink): brighter than both the
        # top and the floor; the threshold half way to the lines' own lightness
        # (the brightest in the band round the top), so a blurred line's outer
        # edge is where it half covers a pixel
        lightness = cv2.cvtColor(crop, cv2.COLOR_BGR2Lab)[..., 0].astype(np.float32)
        top_l = float(np.median(lightness[top > 0][::max(1, int(top.sum() // 20000))]))
        base = max(top_l, float(floor[0]))
        band = near_top & (top == 0)
        line_l = float(np.percentile(lightness[band], 99)) if band.any() else 255.0
        if line_l > base + 2 * LINE_CONTRAST:
            white |= band & (lightness > 0.5 * (base + line_l))
        else:
            white |= band & (lightness > base + LINE_CONTRAST)
    T = (top.astype(bool) | (white & near_top)).astype(np.float32)
    try:
        lines, corners, score = _refine_quad(T, quad, tracked=prev_quad is not None, half=half)
    except TableNotFound as exc:
        if prev_quad is None:
            raise
        raise _EdgesNotFound(str(exc)) from None
    if not np.isfinite(corners).all() or (corners < -0.5).any() or (corners[:, 0] > cw - 0.5).any() \
            or (corners[:, 1] > ch - 0.5).any():
        raise TableNotFound("the table's corners fall outside the image")
    return crop, top, None if blue else lightness, lines, score, corners, model


# --------------------------------------------------------------------------
# A shot.
@dataclasses.dataclass
class ShotCalibration:
    cameras: dict[int, Camera]                 # frame index -> camera (interpolated between key frames)
    reprojection_rms_px: dict[int, float]      # key frame index -> rms of its keypoints
    failures: list[tuple[int, str]]            # (frame index, reason)
    detections: dict[int, TableDetection] = dataclasses.field(default_factory=dict)   # key frames


def _frame_parts(item, i):
    image = getattr(item, "image", item)
    return int(getattr(item, "index", i)), image


def _calibrate_first(image):
    """Detection and calibration of a shot's first frame (two passes: the second
    measures the net along the first camera's vertical)."""
    det = detect_table(image)
    cal = calibrate_from_table(det.points, image_size=(image.shape[1], image.shape[0]))
    det = detect_table(image, camera=cal.camera, view=det.view)
    cal = calibrate_from_table(det.points, image_size=(image.shape[1], image.shape[0]))
    return det, cal


def _interpolate(c0: Camera, c1: Camera, s: float) -> Camera:
    rot = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([c0.R, c1.R])))([s]).as_matrix()[0]
    centre = (1 - s) * c0.centre + s * c1.centre
    f = (1 - s) * c0.fx + s * c1.fx
    return Camera(c0.width, c0.height, f, f * c0.fy / c0.fx, c0.cx, c0.cy, rot, -rot @ centre, c0.dist)


def _track_leaving_one_out(cam: Camera, points: dict):
    """``track_camera`` on a key frame's keypoints; where that misses MAX_RMS_PX
    and 5 or more were found, the best of the fits leaving one out if it is
    within LEFT_OUT_RMS_PX (a player over a corner moves the corner the hull
    finds: one bad point of five or six, which the camera known from the last
    key frame shows up; the rest must then fit well)."""
    cal = track_camera(cam, points)
    if cal.rms_px <= MAX_RMS_PX or len(points) < 5:
        return cal
    best = None
    for drop in points:
        try:
            trial = track_camera(cam, {k: p for k, p in points.items() if k != drop})
        except CalibrationError:
            continue
        if best is None or trial.rms_px < best.rms_px:
            best = trial
    return best if best is not None and best.rms_px <= LEFT_OUT_RMS_PX else cal


def _share_centre(out: ShotCalibration) -> None:
    """The shot's key cameras refitted about one camera centre (a broadcast camera
    turns on its head): the centre and each key frame's focal length and
    rotation by least squares on all key frames' keypoints at once (soft L1 at
    2 px, so a mis-detected corner weighs little). A first calibration from
    five or six points of an end view fixes the centre's distance, and so the
    focal length, loosely; tracking then keeps that centre, and the key frames
    together fix it better. Kept where the key frames' median rms is within
    SHARED_RMS_SLACK_PX of the streamed cameras'; a key frame it does not fit
    within MAX_RMS_PX is tracked about the shared centre leaving its worst
    keypoint out, else keeps its own camera; the frames between key frames
    re-interpolated."""
    keys = sorted(out.detections)
    if len(keys) < MIN_SHARED_KEYS:
        return
    cams = [out.cameras[k] for k in keys]
    points = [out.detections[k].points for k in keys]
    X = [np.array([TABLE_KEYPOINTS[name] for name in pts], float) for pts in points]
    uv = [np.array(list(pts.values()), float) for pts in points]
    sizes = [len(x) for x in X]

    def cameras_of(q):
        centre = q[:3]
        for i, cam in enumerate(cams):
            f, rvec = q[3 + 4 * i], q[4 + 4 * i:7 + 4 * i]
            R = cv2.Rodrigues(rvec.reshape(3, 1))[0]
            yield Camera(cam.width, cam.height, f, f * cam.fy / cam.fx, cam.cx, cam.cy, R, -R @ centre, cam.dist)

    def residuals(q):
        r = np.concatenate([(cam.project(x) - p).ravel() for cam, x, p in zip(cameras_of(q), X, uv)])
        return np.where(np.isfinite(r), r, 1e4)

    q0 = np.concatenate([np.median([c.centre for c in cams], axis=0)] + [np.r_[c.fx, c.rvec] for c in cams])
    sparsity = np.zeros((2 * sum(sizes), len(q0)), bool)
    row = 0
    for i, n in enumerate(sizes):
        sparsity[row:row + 2 * n, :3] = True
        sparsity[row:row + 2 * n, 3 + 4 * i:7 + 4 * i] = True
        row += 2 * n
    sol = least_squares(residuals, q0, jac_sparsity=sparsity, loss="soft_l1", f_scale=2.0, x_scale="jac",
                        max_nfev=100)
    shared = list(cameras_of(sol.x))
    rms = [float(np.sqrt(np.mean(np.sum((cam.project(x) - p) ** 2, 1)))) for cam, x, p in zip(shared, X, uv)]
    before = [out.reprojection_rms_px[k] for k in keys]
    log.debug("shared centre %s -> %s m, median key-frame rms %.2f -> %.2f px", np.round(q0[:3], 2),
              np.round(sol.x[:3], 2), np.median(before), np.median(rms))
    if not np.median(rms) <= np.median(before) + SHARED_RMS_SLACK_PX:
        return
    for k, cam, e in zip(keys, shared, rms):
        # a key frame the shared centre does not fit within MAX_RMS_PX is tracked
        # about it leaving its worst keypoint out, else keeps its own camera
        try:
            if not e <= MAX_RMS_PX:
                cal = _track_leaving_one_out(cam, out.detections[k].points)
                cam, e = cal.camera, cal.rms_px
                if not e <= MAX_RMS_PX:
                    continue
            _check_plausible(cam)
        except CalibrationError:
            continue
        out.cameras[k], out.reprojection_rms_px[k] = cam, e
    shared = [out.cameras[k] for k in keys]
    for j in sorted(out.cameras):
        if j in out.detections:
            continue
        i = int(np.searchsorted(keys, j))
        if i == len(keys):
            out.cameras[j] = shared[-1]
        elif i > 0:
            j0, j1 = keys[i - 1], keys[i]
            out.cameras[j] = _interpolate(shared[i - 1], shared[i], (j - j0) / (j1 - j0))


def _check_plausible(cam: Camera) -> None:
    """A broadcast camera: upright (``Camera.upright``: a tracked camera is
    checked as a fresh one is), a focal length in the calibration's search
    range and its centre above the table top, within MAX_CAMERA_M of the
    table (four points of a region that is not the table can calibrate a
    camera kilometres away with a tiny reprojection error)."""
    c = cam.centre
    if not cam.upright:
        raise CalibrationError("the camera is rolled over (the image's down is the world's up)")
    if not (F_GRID[0] <= cam.fx <= F_GRID[-1]):
        raise CalibrationError(f"focal length {cam.fx:.3g} px outside {F_GRID[0]:.0f}-{F_GRID[-1]:.0f} px")
    if not (np.linalg.norm(c) <= MAX_CAMERA_M and c[2] > 0.0):
        raise CalibrationError(f"camera at {np.round(c, 1).tolist()} m: not above the table top within "
                               f"{MAX_CAMERA_M:.0f} m of the table")


def _extrapolate(c0: Camera, c1: Camera, s: float) -> Camera:
    """The camera s times c0 -> c1's step on from c1 (rotation about c1's
    centre at the same angular rate, focal length at the same rate): where a
    panning camera will be at the next key frame."""
    step = Rotation.from_matrix(c1.R @ c0.R.T).as_rotvec()
    R = Rotation.from_rotvec(s * step).as_matrix() @ c1.R
    f = c1.fx * (c1.fx / c0.fx) ** s
    return Camera(c1.width, c1.height, f, f * c1.fy / c1.fx, c1.cx, c1.cy, R, -R @ c1.centre, c1.dist)


def _predicted(state, idx):
    """The last key frame's detection and camera moved to key frame ``idx`` by
    the last two key cameras' motion (``_extrapolate``), so the edge search
    starts where the table will be in a pan; the last ones as they are where
    there is no earlier key camera or the prediction leaves the image."""
    det, cam = state["det"], state["cam"]
    if state.get("prev") is None:
        return det, cam
    i0, c0 = state["prev"]
    pred = _extrapolate(c0, cam, (idx - state["idx"]) / (state["idx"] - i0))
    names = list(det.points)
    uv = pred.project(np.array([TABLE_KEYPOINTS[k] for k in names], float))
    if not (np.isfinite(uv).all() and (uv >= 0).all() and (uv[:, 0] < cam.width).all()
            and (uv[:, 1] < cam.height).all()):
        return det, cam
    moved = dataclasses.replace(det, points={k: (float(u), float(v)) for k, (u, v) in zip(names, uv)}, lines=None)
    return moved, pred


def _tracked_key(image, state, cheap, idx):
    """A key frame's table near where the last one will be (``detect_table``
    with prev, ``_predicted``) and the predicted camera tracked onto it;
    CalibrationError where it does not fit."""
    prev, cam = _predicted(state, idx)
    det = detect_table(check_image(image), prev=prev, camera=cam, cheap=cheap)
    try:
        cal = _track_leaving_one_out(cam, det.points)
        if not (cal.rms_px <= MAX_RMS_PX):
            raise CalibrationError(f"reprojection rms {cal.rms_px:.2f} px > {MAX_RMS_PX} px")
        _check_plausible(cal.camera)
    except CalibrationError as exc:
        exc.cheap_table = det.tracked          # only then may the full search find another table
        raise
    return det, cal


class ShotCalibrator:
    """``calibrate_shot`` one frame at a time: ``add(frame)`` per frame of the
    shot, in order, then ``finish()`` -> ShotCalibration (the same cameras:
    ``calibrate_shot`` is this loop). For a pass that does more with each
    frame (annotate's first pass splits the shots and calibrates a shot's
    tables in one decode). Holds the shot's cameras and one frame (the latest,
    in case it is the shot's last)."""

    def __init__(self, fps: float, every: int = 5):
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        if not isinstance(every, int) or every < 1:
            raise ValueError(f"every must be a positive whole number of frames, got {every!r}")
        self.every = every
        self.out = ShotCalibration({}, {}, [])
        self.state = {"idx": None, "cam": None, "det": None, "prev": None}   # prev: the key frame before (index, camera)
        self.pending: list[int] = []            # frames since the last key frame
        self.last = None                        # the latest of them (index, image): the shot's end
        self.count = 0

    def _key_frame(self, idx, image) -> bool:
        """Calibrate key frame idx (tracked from the last, else afresh); on success its
        camera, the cameras of the frames since the last key frame interpolated."""
        out, state, pending = self.out, self.state, self.pending
        try:
            if state["cam"] is None:
                det, cal = _calibrate_first(check_image(image))
            else:
                try:
                    try:
                        det, cal = _tracked_key(image, state, True, idx)
                    except CalibrationError as exc:
                        # the cheap update's table did not fit: the full search near the last
                        # table (where detect_table fell back to it already, or found none
                        # with either, it would find the same again)
                        if not getattr(exc, "cheap_table", False):
                            raise
                        det, cal = _tracked_key(image, state, False, idx)
                except (TableNotFound, CalibrationError) as tracked:
                    # the tracked camera does not fit (a first calibration from
                    # the four corners alone leaves the focal length loose, so
                    # its centre is off): the pose refitted at the last focal
                    # length with the centre free, else calibrated afresh
                    try:
                        det = detect_table(check_image(image), camera=state["cam"], view=state["det"].view)
                        cal = track_camera(state["cam"], det.points, fixed_centre=False, fit_focal=False)
                        if not (cal.rms_px <= MAX_RMS_PX):
                            det, cal = _calibrate_first(check_image(image))
                            # a zoom between key frames is slow: a fresh focal length far
                            # from the last is the loose four-corner fit, not the camera
                            ratio = cal.camera.fx / state["cam"].fx
                            if not (1 / MAX_ZOOM_STEP <= ratio <= MAX_ZOOM_STEP):
                                raise CalibrationError(f"a fresh calibration's focal length {cal.camera.fx:.0f} px "
                                                       f"is {ratio:.2f} times the last")
                    except (TableNotFound, CalibrationError):
                        raise tracked from None
            if not (cal.rms_px <= MAX_RMS_PX):
                raise CalibrationError(f"reprojection rms {cal.rms_px:.2f} px > {MAX_RMS_PX} px")
            _check_plausible(cal.camera)
        except (TableNotFound, CalibrationError) as exc:
            log.debug("frame %d: no calibration: %s", idx, exc)
            out.failures.append((idx, str(exc)))
            return False
        if state["cam"] is not None:
            span = idx - state["idx"]
            for j in pending:
                out.cameras[j] = _interpolate(state["cam"], cal.camera, (j - state["idx"]) / span)
        pending.clear()
        state.update(prev=None if state["cam"] is None else (state["idx"], state["cam"]), idx=idx, cam=cal.camera,
                     det=det)
        out.cameras[idx] = cal.camera
        out.reprojection_rms_px[idx] = cal.rms_px
        out.detections[idx] = det
        return True

    def add(self, item) -> None:
        """The shot's next frame (a ``video_io.Frame`` or an image, indexed by
        its place in the shot when it carries no index)."""
        i = self.count
        self.count += 1
        state = self.state
        idx = int(getattr(item, "index", i))
        if state["cam"] is None or (idx - state["idx"]) % self.every == 0:
            if self._key_frame(*_frame_parts(item, i)):
                self.last = None
                return
            if state["cam"] is None:
                return
        self.pending.append(idx)
        self.last = (idx, item)      # its image read only if it is the shot's last frame (a video_io Frame converts then)

    def finish(self) -> ShotCalibration:
        out, state, pending, last = self.out, self.state, self.pending, self.last
        # the shot's last frame is a key frame too (no holding over the end of a pan),
        # else the frames after the last key frame hold its camera
        if last is not None and pending and pending[-1] == last[0]:
            pending.pop()
            if not self._key_frame(last[0], getattr(last[1], "image", last[1])):
                pending.append(last[0])
        self.last = None
        for j in pending:
            out.cameras[j] = state["cam"]
        _share_centre(out)
        return out


def calibrate_shot(frames: Iterable, fps: float, every: int = 5) -> ShotCalibration:
    """Per-frame cameras of one shot (see the module doc)."""
    calibrator = ShotCalibrator(fps, every)
    for item in frames:
        calibrator.add(item)
    return calibrator.finish()
