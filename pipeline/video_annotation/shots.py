"""Shot splitting of a broadcast video and main-view classification, in one streaming pass.

    shots = detect_shots(open_video("match.mp4"), fps)     # frames: Frame objects or BGR arrays
    for s in shots:  s.start, s.end (inclusive), s.kind ("main" | "other"), s.score, s.reason

    python -m pipeline.video_annotation.shots VIDEO [--json OUT]

Cuts. Each frame is shrunk to ``SMALL`` px and described by a normalised HSV
colour histogram (``BINS``); the distance between consecutive frames is the
total variation 0.5 * sum |h_t - h_(t-1)| (0 = same colours, 1 = disjoint). A
cut between frames t-1 and t is declared when that distance exceeds an
adaptive threshold: at least ``MIN_CUT`` and ``RATIO`` times the mean and the
mean plus ``K_STD`` standard deviations of the distances of the last second
within the shot (camera motion and players moving make those small but not
zero; a cut changes most of the histogram at once), provided the next
``MIN_SHOT`` - 1 frames differ from the old picture as much: a flash (a frame
or two, then the old picture again) is not a cut. So a shot lasts at least
``MIN_SHOT`` frames, except at the very end, where the look-ahead is shorter.

Main view. A shot is the main (broadcast) view when the table is in view: a
compact, whole, table-coloured (blue or green, ``TABLE_HUES``) region, or one
of any colour (``table_detect.contrast_region``) when there is none. It is
measured on every ``SAMPLE_EVERY``-th frame of the shot (and its first). The
region is the largest table-coloured blob with the sizeable blobs next to it
(a player or the net in front splits the top; a blue scoreboard far off is
left out); measured are its area fraction, its solidity (area / convex hull
area), whether the hull touches the frame's edges (a close-up cuts the table
off) and its width.
Each gives a factor in [0, 1]; their product is the frame's score, the shot's
score is the median over its sampled frames, and ``kind`` is "main" when it
is at least 0.5. ``reason`` says what decided it.

Memory is O(1) in the video length: one previous histogram, the look-ahead,
a bounded window of distances and a bounded set of per-shot samples (thinned
by half when full). ``ShotError`` (ValueError) for no frames, a bad fps or a
frame of the wrong size or type (named by its index).
"""
from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import logging
import math
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np

from core.cli import run_main

log = logging.getLogger("pipeline.video_annotation.shots")

SMALL = (160, 90)             # width, height of the analysed frame
BINS = (12, 4, 4)             # H, S, V histogram bins
MIN_CUT = 0.12                # total variation a cut must exceed at least
RATIO = 5.0                   # ... and this many times the recent mean
K_STD = 6.0                   # ... and the recent mean plus this many standard deviations
MIN_SHOT = 3                  # frames a new picture must last to be a shot (look-ahead)
SAMPLE_EVERY = 5              # frames between table measurements within a shot
MAX_SAMPLES = 32              # per shot, before thinning
# OpenCV hue (0-180): blue and green table tops, saturated, not dark
TABLE_HUES = ((90, 130), (40, 89))
TABLE_MIN_S, TABLE_MIN_V = 80, 40
MAIN_SCORE = 0.5


class ShotError(ValueError):
    """Input that cannot be split into shots."""


@dataclasses.dataclass(frozen=True)
class Shot:
    start: int        # first frame
    end: int          # last frame (inclusive)
    kind: str         # "main" | "other"
    score: float      # main-view evidence in [0, 1] (median over sampled frames)
    reason: str

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _histogram(hsv: np.ndarray) -> np.ndarray:
    h = cv2.calcHist([hsv], [0, 1, 2], None, list(BINS), [0, 180, 0, 256, 0, 256]).ravel()
    return h / max(h.sum(), 1.0)


def table_mask(hsv: np.ndarray) -> np.ndarray:
    """Table-coloured pixels of a small HSV frame (bool)."""
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    hue = np.zeros(h.shape, bool)
    for lo, hi in TABLE_HUES:
        hue |= (h >= lo) & (h <= hi)
    return hue & (s >= TABLE_MIN_S) & (v >= TABLE_MIN_V)


def _table_components(stats, w, h, gap=0.08):
    """Labels of the table: the largest table-coloured component and the sizeable
    ones next to it (a player or the net in front splits the top); far-off
    blobs (a blue scoreboard) are left out."""
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = [1 + int(np.argmax(areas))]
    x0, y0 = stats[keep[0], 0], stats[keep[0], 1]
    x1, y1 = x0 + stats[keep[0], 2], y0 + stats[keep[0], 3]
    gx, gy = gap * w, gap * h
    for i in np.argsort(-areas) + 1:
        if i in keep or areas[i - 1] < 0.05 * areas.max():
            continue
        bx0, by0, bw, bh = stats[i, :4]
        if bx0 <= x1 + gx and bx0 + bw >= x0 - gx and by0 <= y1 + gy and by0 + bh >= y0 - gy:
            keep.append(int(i))
            x0, y0, x1, y1 = min(x0, bx0), min(y0, by0), max(x1, bx0 + bw), max(y1, by0 + bh)
    return keep


def _any_colour_evidence(hsv: np.ndarray) -> tuple[float, str] | None:
    """(score, why) of a table of any colour (grey, black: ``table_detect``'s
    colour-free region, which never touches the frame's edge), scored as the
    blue region is; None when there is none."""
    from pipeline.video_annotation.table_detect import TableNotFound, contrast_region
    h, w = hsv.shape[:2]
    try:
        top = contrast_region(cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR), h * w)[0]
    except TableNotFound:
        return None
    pts = cv2.findNonZero(top)
    hull = cv2.convexHull(pts)
    area = float(top.sum()) / (w * h)
    solidity = min(area * w * h / max(float(cv2.contourArea(hull)), 1.0), 1.0)
    bw = cv2.boundingRect(hull)[2]
    score = min(area / 0.03, 1.0) * float(np.clip((solidity - 0.45) / 0.3, 0.0, 1.0)) * min(bw / (0.2 * w), 1.0)
    facts = (f"a table of another colour {100 * area:.1f}% of the frame, solidity {solidity:.2f}, "
             f"width {100 * bw / w:.0f}%")
    return score, (f"table in view: {facts}" if score >= MAIN_SCORE else f"table region too small: {facts}")


def table_evidence(hsv: np.ndarray) -> tuple[float, str]:
    """(score in [0, 1], why) that a small HSV frame shows the whole table."""
    mask = table_mask(hsv).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((2, 2), np.uint8))
    h, w = mask.shape
    area = float(mask.mean())
    if area < 0.002:
        other = _any_colour_evidence(hsv)
        if other is not None and other[0] > 0:
            return other
        return 0.0, f"no table colour in view ({100 * area:.1f}% of the frame)"
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    big = _table_components(stats, w, h)
    area = float(stats[big, cv2.CC_STAT_AREA].sum()) / (w * h)
    pts = np.column_stack(np.nonzero(np.isin(labels, big)))[:, ::-1].astype(np.int32)
    hull = cv2.convexHull(pts)
    hull_area = max(float(cv2.contourArea(hull)), 1.0)
    solidity = min(area * w * h / hull_area, 1.0)
    x, y, bw, bh = cv2.boundingRect(hull)
    edges = int(x <= 0) + int(y <= 0) + int(x + bw >= w) + int(y + bh >= h)
    s_area = min(area / 0.03, 1.0)
    s_solid = float(np.clip((solidity - 0.45) / 0.3, 0.0, 1.0))
    s_edge = (1.0, 0.4, 0.0, 0.0, 0.0)[edges]
    s_width = min(bw / (0.2 * w), 1.0)
    score = s_area * s_solid * s_edge * s_width
    facts = (f"table colour {100 * area:.1f}% of the frame, solidity {solidity:.2f}, "
             f"touches {edges} frame edge(s), width {100 * bw / w:.0f}%")
    if score >= MAIN_SCORE:
        return score, f"table in view: {facts}"
    other = _any_colour_evidence(hsv)
    if other is not None and other[0] > score:
        return other
    weakest = min((s_area, "too little table colour"), (s_solid, "table region not compact"),
                  (s_edge, "table region cut off by the frame edge"), (s_width, "table region too narrow"))
    return score, f"{weakest[1]}: {facts}"


class _ShotAccumulator:
    """The table scores sampled in one shot, bounded (thinned by half when full)."""

    def __init__(self, start: int):
        self.start = start
        self.samples: list[tuple[float, str]] = []
        self.stride = SAMPLE_EVERY

    def want(self, index: int) -> bool:
        return (index - self.start) % self.stride == 0

    def add(self, score: float, why: str) -> None:
        self.samples.append((score, why))
        if len(self.samples) >= MAX_SAMPLES:
            self.samples = self.samples[::2]
            self.stride *= 2

    def finish(self, end: int) -> Shot:
        scores = np.array([s for s, _ in self.samples])
        med = float(np.median(scores))
        # the reason of the sample closest to the median
        why = self.samples[int(np.argmin(np.abs(scores - med)))][1]
        kind = "main" if med >= MAIN_SCORE else "other"
        return Shot(self.start, end, kind, round(med, 4), f"{len(scores)} sampled frame(s), median score "
                    f"{med:.2f}; {why}")


def _check(index, frame, shape):
    image = getattr(frame, "image", frame)
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        got = f"{image.shape} {image.dtype}" if isinstance(image, np.ndarray) else type(image).__name__
        raise ShotError(f"frame {index}: expected an (H, W, 3) uint8 BGR image, got {got}")
    if shape is not None and image.shape != shape:
        raise ShotError(f"frame {index}: size {image.shape[1]}x{image.shape[0]} differs from the first "
                        f"frame's {shape[1]}x{shape[0]}")
    return image


class ShotSplitter:
    """``detect_shots`` one frame at a time, for a pass that does more with each
    frame than split it (annotate's first pass also calibrates the tables of
    the shots that look like the main view, so the clip is decoded once for
    both). ``push(frame)`` takes the next frame and returns what it settled
    (the look-ahead holds MIN_SHOT - 1 frames back): ``("end", Shot)`` when a
    cut ends the shot so far, ``("frame", index, frame)`` for a frame now known
    to belong to the current shot, in order; ``finish()`` settles the rest and
    returns the same for them, the last shot's ``("end", Shot)`` last. The
    shots are ``detect_shots``'s (it is this loop); ``current`` is the open
    shot's accumulator (its ``samples``: the table scores so far)."""

    def __init__(self, fps: float):
        if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not math.isfinite(fps) or fps <= 0:
            raise ShotError(f"fps must be a positive number, got {fps!r}")
        self.window = collections.deque(maxlen=max(int(round(fps)), 5))
        self.pending = collections.deque()   # (index, hist, small hsv, frame): the look-ahead of MIN_SHOT frames
        self.prev = None                     # the histogram the next frame is compared with
        self.current: _ShotAccumulator | None = None
        self.shape = None
        self.index = -1
        self.shots: list[Shot] = []

    def _settle(self, out: list) -> None:
        """Decide on the oldest pending frame: a cut before it, a flash, or more of the shot."""
        index, hist, hsv, frame = self.pending.popleft()
        prev, acc, window = self.prev, self.current, self.window
        flash = False
        if prev is None:
            self.current = acc = _ShotAccumulator(0)
        else:
            d = _distance(prev, hist)
            recent = np.array(window) if window else np.zeros(1)
            thresh = max(MIN_CUT, RATIO * recent.mean(), recent.mean() + K_STD * recent.std())
            if d > thresh:
                # a cut only if the new picture lasts: the look-ahead frames differ from the old one too
                if all(_distance(prev, h) > thresh for _, h, _, _ in self.pending):
                    log.debug("cut before frame %d (distance %.3f > %.3f)", index, d, thresh)
                    shot = acc.finish(index - 1)
                    self.shots.append(shot)
                    out.append(("end", shot))
                    self.current = acc = _ShotAccumulator(index)
                    window.clear()
                else:          # a flash: neither a cut nor a reference for the next frame
                    flash = True
            else:
                window.append(d)
        if acc.want(index):
            acc.add(*table_evidence(hsv))
        if not flash:
            self.prev = hist
        out.append(("frame", index, frame))

    def push(self, frame) -> list:
        self.index += 1
        image = _check(self.index, frame, self.shape)
        self.shape = image.shape
        hsv = cv2.cvtColor(cv2.resize(image, SMALL, interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2HSV)
        self.pending.append((self.index, _histogram(hsv), hsv, frame))
        out: list = []
        if len(self.pending) > MIN_SHOT - 1:
            self._settle(out)
        return out

    def finish(self) -> list:
        if self.index < 0:
            raise ShotError("no frames: nothing to split into shots")
        out: list = []
        while self.pending:
            self._settle(out)
        shot = self.current.finish(self.index)
        self.shots.append(shot)
        out.append(("end", shot))
        return out


def _distance(a, b) -> float:
    return 0.5 * float(np.abs(a - b).sum())


def detect_shots(frames: Iterable, fps: float) -> list[Shot]:
    """Split a frame stream into shots and classify each (see the module doc).

    frames: Frame objects (``video_io``) or (H, W, 3) uint8 BGR arrays, in order.
    fps: frames per second (sets the one-second window of the threshold)."""
    splitter = ShotSplitter(fps)
    for frame in frames:
        splitter.push(frame)
    splitter.finish()
    return splitter.shots


def main(argv=None) -> int:
    from core.log import progress, setup_logging
    from data_schemas.base import atomic_write_bytes

    from .video_io import VideoError, open_video

    ap = argparse.ArgumentParser(prog="python -m pipeline.video_annotation.shots",
                                 description="Split a broadcast video into shots; mark the main-view ones.")
    ap.add_argument("video", type=Path, help="video file (anything PyAV/FFmpeg reads)")
    ap.add_argument("--json", type=Path, help="write the shots as JSON here (default: print a table)")
    ap.add_argument("-q", "--quiet", action="store_true", help="warnings only")
    args = ap.parse_args(argv)
    setup_logging(-1 if args.quiet else 0)
    try:
        video = open_video(args.video)
        shots = detect_shots(progress(video, desc="shots", total=video.n_frames or None, unit="frame",
                                      enabled=not args.quiet), video.fps)
    except (VideoError, ShotError) as exc:
        log.error("%s", exc)
        return 2
    if args.json:
        text = json.dumps({"video": str(args.video), "fps": video.fps,
                           "shots": [s.to_dict() for s in shots]}, indent=1) + "\n"
        atomic_write_bytes(args.json, text.encode())
        log.info("wrote %s (%d shots)", args.json, len(shots))
    else:
        for s in shots:
            print(f"{s.start:6d} {s.end:6d}  {s.kind:5s}  {s.score:.2f}  {s.reason}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
