"""Hand labels of a real clip, and the video stage scored against them.

A labels file (JSON, ``labels/<clip stem>.json``, schema ``video_labels`` v1)::

    {"schema": "video_labels", "schema_version": 1,
     "clip": {"name", "width", "height", "fps", "frames", "sha256"},   # the file it was made on
     "view": "side" | "end",
     "tables": [{"frame": F, "points": {"corner_xneg_yneg": [u, v], ...}}],   # camera.TABLE_KEYPOINTS names
     "ball": [{"frame": F, "visible": true, "uv": [u, v]} | {"frame": F, "visible": false}]}

Frames are the video's decode index from 0; pixels OpenCV's (centres at
integers). ``load_labels`` checks all of it and raises ``InputError`` with one
line naming the file and the problem; ``check_clip`` that a video is the
labelled one (size, rate, frame count, sha256).

Scores (``score_tables``, ``score_ball``):
- table: the share of the clip's main-view frames with a camera, and at each
  labelled keypoint the pixel distance to the keypoint projected through that
  frame's camera. The table is symmetric under a half turn about z, so a
  camera may name the other end's corners: per frame the better of the two
  namings is taken (documented so that the figure does not hide it: the
  count of frames scored turned is returned).
- ball: on the labelled frames only, a detection within ``tol`` px of a
  visible label is a true positive; a detection farther off is a false
  positive and the label a miss; no detection on a visible label a miss; any
  detection on a "not visible" frame a false positive.

``python -m pipeline.video_annotation.video_labels --video CLIP --labels JSON --out DIR``
draws every label on an enlarged crop (a label sheet for a reviewer; DIR
outside the repository).
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from core.cli import InputError, run_main
from pipeline.video_annotation.camera import TABLE_KEYPOINTS, Camera

SCHEMA = "video_labels"
SCHEMA_VERSION = 1
BALL_TOL_PX = 5.0
# a half turn about z: each keypoint's name on the other end of the table
_TURNED = {k: k.replace("xneg", "X").replace("xpos", "xneg").replace("X", "xpos")
           .replace("yneg", "Y").replace("ypos", "yneg").replace("Y", "ypos") for k in TABLE_KEYPOINTS}


@dataclasses.dataclass(frozen=True)
class Labels:
    path: Path
    clip: dict
    view: str
    tables: dict[int, dict[str, tuple[float, float]]]      # frame -> keypoint -> (u, v)
    ball: dict[int, tuple[float, float] | None]            # frame -> (u, v), None: not visible


def _point(path, where, value):
    if not (isinstance(value, list) and len(value) == 2
            and all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in value)):
        raise InputError(f"{path}: {where}: a point must be [u, v] (two finite numbers), got {value!r}")
    return float(value[0]), float(value[1])


def _frame(path, where, value, n_frames):
    if not (isinstance(value, int) and not isinstance(value, bool) and 0 <= value < n_frames):
        raise InputError(f"{path}: {where}: frame must be a whole number in 0..{n_frames - 1}, got {value!r}")
    return value


def load_labels(path) -> Labels:
    """A labels file, checked (see the module doc)."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not JSON ({exc.msg}, line {exc.lineno})") from None
    if not isinstance(d, dict) or d.get("schema") != SCHEMA:
        raise InputError(f"{path}: not a {SCHEMA} file (schema {d.get('schema') if isinstance(d, dict) else None!r})")
    if d.get("schema_version") != SCHEMA_VERSION:
        raise InputError(f"{path}: schema_version {d.get('schema_version')!r}, this reader knows {SCHEMA_VERSION}")
    clip = d.get("clip")
    if not isinstance(clip, dict):
        raise InputError(f"{path}: no clip object")
    for key, kind in (("name", str), ("width", int), ("height", int), ("fps", (int, float)), ("frames", int),
                      ("sha256", str)):
        if not isinstance(clip.get(key), kind) or isinstance(clip.get(key), bool):
            raise InputError(f"{path}: clip.{key} missing or not a {getattr(kind, '__name__', 'number')}")
    if clip["width"] <= 0 or clip["height"] <= 0 or clip["frames"] <= 0 or not clip["fps"] > 0:
        raise InputError(f"{path}: clip width, height, fps and frames must be positive")
    if len(clip["sha256"]) != 64 or any(c not in "0123456789abcdef" for c in clip["sha256"]):
        raise InputError(f"{path}: clip.sha256 must be 64 lower-case hex digits")
    if d.get("view") not in ("side", "end"):
        raise InputError(f"{path}: view must be 'side' or 'end', got {d.get('view')!r}")
    n = clip["frames"]
    tables: dict[int, dict] = {}
    for i, t in enumerate(d.get("tables") or []):
        if not isinstance(t, dict) or not isinstance(t.get("points"), dict):
            raise InputError(f"{path}: tables[{i}]: needs frame and points")
        f = _frame(path, f"tables[{i}]", t.get("frame"), n)
        if f in tables:
            raise InputError(f"{path}: tables[{i}]: frame {f} labelled twice")
        pts = {}
        for name, p in t["points"].items():
            if name not in TABLE_KEYPOINTS:
                raise InputError(f"{path}: tables[{i}]: unknown keypoint {name!r}")
            pts[name] = _point(path, f"tables[{i}].{name}", p)
        tables[f] = pts
    ball: dict[int, tuple | None] = {}
    for i, b in enumerate(d.get("ball") or []):
        if not isinstance(b, dict) or not isinstance(b.get("visible"), bool):
            raise InputError(f"{path}: ball[{i}]: needs frame and visible (true or false)")
        f = _frame(path, f"ball[{i}]", b.get("frame"), n)
        if f in ball:
            raise InputError(f"{path}: ball[{i}]: frame {f} labelled twice")
        ball[f] = _point(path, f"ball[{i}].uv", b.get("uv")) if b["visible"] else None
    if not tables and not ball:
        raise InputError(f"{path}: no table or ball labels")
    return Labels(path, clip, d["view"], tables, ball)


def sha256_of(path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def check_clip(labels: Labels, video) -> None:
    """InputError unless ``video`` (a video_io reader) is the labelled file."""
    got = {"width": video.width, "height": video.height, "fps": video.fps, "frames": video.n_frames}
    for key, value in got.items():
        want = labels.clip[key]
        if value is not None and not math.isclose(float(value), float(want), rel_tol=1e-3):
            raise InputError(f"{video.path}: {key} {value} but {labels.path} was made on {want}")
    digest = sha256_of(video.path)
    if digest != labels.clip["sha256"]:
        raise InputError(f"{video.path}: sha256 {digest[:12]}... is not the labelled clip's "
                         f"({labels.clip['sha256'][:12]}...)")


def score_tables(labels: Labels, cameras: Mapping[int, Camera], main_frames: int) -> dict:
    """Calibrated share and per-keypoint reprojection errors (see the module doc)."""
    errors, missing, turned, names = [], 0, 0, {}
    for f, pts in sorted(labels.tables.items()):
        cam = cameras.get(f)
        if cam is None:
            missing += 1
            continue
        uv = np.array(list(pts.values()))
        by_name = np.array([cam.project(np.array(TABLE_KEYPOINTS[k], float)) for k in pts])
        by_turn = np.array([cam.project(np.array(TABLE_KEYPOINTS[_TURNED[k]], float)) for k in pts])
        e0, e1 = np.linalg.norm(by_name - uv, axis=1), np.linalg.norm(by_turn - uv, axis=1)
        e = e0 if np.median(e0) <= np.median(e1) else e1
        turned += bool(np.median(e1) < np.median(e0))
        errors.extend(e.tolist())
        for k, v in zip(pts, e):
            names.setdefault(k, []).append(float(v))
    err = np.array(errors)
    return {
        "main_frames": int(main_frames),
        "frames_with_camera": int(len(cameras)),
        "calibrated_share": float(len(cameras) / main_frames) if main_frames else 0.0,
        "labelled_frames": len(labels.tables),
        "labelled_frames_without_camera": missing,
        "frames_scored_turned": turned,
        "points": int(err.size),
        "median_px": float(np.median(err)) if err.size else None,
        "max_px": float(err.max()) if err.size else None,
        "within_2px": float((err <= 2.0).mean()) if err.size else None,
        "median_px_by_keypoint": {k: float(np.median(v)) for k, v in sorted(names.items())},
    }


def score_ball(labels: Labels, detections: Mapping[int, tuple[float, float]], tol: float = BALL_TOL_PX) -> dict:
    """Precision and recall at ``tol`` px on the labelled frames (see the module doc)."""
    tp = fp = fn = 0
    for f, label in labels.ball.items():
        det = detections.get(f)
        if label is None:
            fp += det is not None
        elif det is None:
            fn += 1
        elif math.hypot(det[0] - label[0], det[1] - label[1]) <= tol:
            tp += 1
        else:
            fp += 1
            fn += 1
    return {"tol_px": tol, "visible_labels": sum(v is not None for v in labels.ball.values()),
            "not_visible_labels": sum(v is None for v in labels.ball.values()),
            "tp": tp, "fp": fp, "fn": fn,
            "precision": tp / (tp + fp) if tp + fp else 0.0, "recall": tp / (tp + fn) if tp + fn else 0.0}


# --------------------------------------------------------------------------
def _crop(image, u, v, radius, scale):
    import cv2
    h, w = image.shape[:2]
    cx, cy = int(round(u)), int(round(v))
    pad = np.zeros((2 * radius + 1, 2 * radius + 1, 3), np.uint8)
    x0, y0 = cx - radius, cy - radius
    xs0, ys0, xs1, ys1 = max(0, x0), max(0, y0), min(w, x0 + 2 * radius + 1), min(h, y0 + 2 * radius + 1)
    if xs1 > xs0 and ys1 > ys0:
        pad[ys0 - y0:ys1 - y0, xs0 - x0:xs1 - x0] = image[ys0:ys1, xs0:xs1]
    big = cv2.resize(pad, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    return big, ((u - x0 + 0.5) * scale, (v - y0 + 0.5) * scale)


def label_sheets(labels: Labels, video, out: Path, columns: int = 10) -> list[Path]:
    """PNG sheets: each labelled point on an enlarged crop (tables 8x, ball 4x
    with the 5 px scoring circle)."""
    import cv2
    wanted = set(labels.tables) | {f for f, b in labels.ball.items() if b is not None}
    tiles: list[np.ndarray] = []
    for frame in video:
        if frame.index not in wanted:
            continue
        for name, (u, v) in labels.tables.get(frame.index, {}).items():
            big, (px, py) = _crop(frame.image, u, v, 9, 8)
            for a, b in (((px - 24, py), (px - 4, py)), ((px + 4, py), (px + 24, py)),
                         ((px, py - 24), (px, py - 4)), ((px, py + 4), (px, py + 24))):
                cv2.line(big, tuple(map(int, a)), tuple(map(int, b)), (0, 255, 0), 1)
            cv2.putText(big, f"{frame.index} {name[-9:]}", (2, 12), cv2.FONT_HERSHEY_PLAIN, 0.8, (0, 255, 255), 1)
            tiles.append(cv2.resize(big, (152, 152)))
        uv = labels.ball.get(frame.index)
        if uv is not None:
            big, (px, py) = _crop(frame.image, uv[0], uv[1], 18, 4)
            cv2.circle(big, (int(px), int(py)), int(BALL_TOL_PX * 4), (0, 255, 0), 1)
            cv2.putText(big, f"{frame.index} ball", (2, 12), cv2.FONT_HERSHEY_PLAIN, 0.8, (0, 255, 255), 1)
            tiles.append(big[:152, :152] if big.shape[0] >= 152 else cv2.resize(big, (152, 152)))
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    per_sheet = columns * 8
    for s in range(0, len(tiles), per_sheet):
        chunk = tiles[s:s + per_sheet]
        chunk += [np.zeros_like(chunk[0])] * (-len(chunk) % columns)
        sheet = np.vstack([np.hstack(chunk[k:k + columns]) for k in range(0, len(chunk), columns)])
        path = out / f"labels_{Path(labels.clip['name']).stem}_{s // per_sheet}.png"
        tmp = path.with_suffix(".tmp.png")
        cv2.imwrite(str(tmp), sheet)
        tmp.replace(path)
        paths.append(path)
    return paths


def main(argv=None) -> int:
    from pipeline.video_annotation.video_io import open_video
    ap = argparse.ArgumentParser(description="Draw a clip's hand labels on enlarged crops (label sheets).")
    ap.add_argument("--video", type=Path, required=True)
    ap.add_argument("--labels", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    labels = load_labels(args.labels)
    video = open_video(args.video)
    check_clip(labels, video)
    for p in label_sheets(labels, video, args.out):
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
