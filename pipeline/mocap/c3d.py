"""C3D reader (via ezc3d): markers in m, z up, occlusions as NaN, short gaps filled, events.

- Rate from POINT:RATE, units from POINT:UNITS (mm, cm, m, in; anything else is an
  error unless ``units`` is given), labels with their padding stripped (an empty
  label becomes ``M<index>``, a repeated one gets ``#2``, ``#3`` ...).
- Occluded samples: ezc3d gives NaN for invalid points; a negative residual also
  marks one. Both become NaN.
- Gap filling: every run of NaN frames of a marker is a gap, recorded in
  ``meta.gaps`` (start_frame, end_frame inclusive, filled). A gap is filled only when
  it lasts at most ``MAX_GAP_S`` = 0.1 s (12 frames at 120 Hz; the length is in
  seconds so it means the same at any rate) and has valid samples on both sides
  (gaps touching the first or last frame stay NaN: that would be extrapolation).
  The fill is a cubic spline through up to 4 valid samples on each side: over 0.1 s
  a marker path is smooth, and unlike linear interpolation the cubic keeps the
  velocity continuous at the gap ends, so the segmenter's speed signal has no steps.
  Longer gaps stay NaN; downstream decides (retargeting can drop the marker).
- Analog channels are allowed and ignored.
- EVENT group (LABELS, CONTEXTS, DESCRIPTIONS, TIMES as minutes/seconds rows) into
  ``meta.events``; times are made relative to the clip's first frame (Vicon counts
  them from the start of the capture, header first_frame says where the file starts).
- ``up``: the lab up axis (z for Vicon; y or auto, which takes the axis from the feet
  markers to the head markers), turned into z by the same cyclic permutation as BVH.
"""
from __future__ import annotations

import logging
import os
import struct
from pathlib import Path

import ezc3d
import numpy as np
from scipy.interpolate import CubicSpline

from . import UP_TO_Z, Clip, MocapError, unit_scale
from .skeleton_maps import resolve_markers

log = logging.getLogger(__name__)

MAX_GAP_S = 0.1     # longest gap that is filled, seconds
SUPPORT = 4         # valid samples used on each side of a filled gap


def _raw_header(path: Path, data: bytes) -> dict:
    """Header words ezc3d hides (it shrinks the frame range of a truncated file)."""
    if len(data) < 512:
        raise MocapError(path, f"truncated: {len(data)} bytes, shorter than the 512-byte C3D header")
    if data[1] != 0x50:
        raise MocapError(path, f"not a C3D file (byte 2 is 0x{data[1]:02x}, expected 0x50)")
    param_block = data[0]
    proc_at = (param_block - 1) * 512 + 3
    if param_block < 2 or proc_at >= len(data):
        raise MocapError(path, "truncated: no parameter section")
    endian = ">" if data[proc_at] == 86 else "<"  # 84 Intel, 85 DEC (little), 86 MIPS (big)
    n_points, n_analog, first, last = struct.unpack(endian + "HHHH", data[2:10])
    return {"first": first, "last": last, "n_points": n_points}


def _param(params, group: str, name: str, default=None):
    try:
        return params[group][name]["value"]
    except (KeyError, TypeError):
        return default


def _scalar(params, group: str, name: str, default: float) -> float:
    """First value of a numeric parameter, ``default`` when it is missing or empty."""
    value = np.asarray(_param(params, group, name, [default]), dtype=float).reshape(-1)
    return float(value[0]) if value.size else default


def _strings(params, group: str, name: str) -> list[str]:
    value = _param(params, group, name)
    return [] if value is None else [str(v) for v in np.asarray(value, dtype=object).reshape(-1)]


def _labels(params, n_markers: int) -> list[str]:
    labels = []
    for key in ("LABELS", "LABELS2", "LABELS3", "LABELS4"):
        labels += _strings(params, "POINT", key)
    labels = [str(lab).strip() for lab in labels[:n_markers]]
    labels += [""] * (n_markers - len(labels))
    out, seen = [], {}
    for i, lab in enumerate(labels):
        lab = lab or f"M{i:03d}"
        seen[lab] = seen.get(lab, 0) + 1
        out.append(lab if seen[lab] == 1 else f"{lab}#{seen[lab]}")
    return out


def _events(path, params, first_frame: int, rate: float, duration: float) -> list[dict]:
    times = _param(params, "EVENT", "TIMES")
    if times is None:
        return []
    times = np.asarray(times, dtype=float)
    if times.ndim == 2 and times.shape[0] == 2:
        t = 60.0 * times[0] + times[1]   # row 0 minutes, row 1 seconds
    else:
        t = times.reshape(-1)
    n = int(_scalar(params, "EVENT", "USED", len(t)))
    labels = _strings(params, "EVENT", "LABELS")
    contexts = _strings(params, "EVENT", "CONTEXTS")
    descriptions = _strings(params, "EVENT", "DESCRIPTIONS")
    events = []
    for k in range(min(n, len(t))):
        time = float(t[k]) - first_frame / rate
        if not (np.isfinite(time) and -0.5 / rate <= time <= duration + 0.5 / rate):
            log.warning("%s: event %d at %.3f s is outside the clip, skipped", path, k, time)
            continue
        events.append({"label": str(labels[k]).strip() if k < len(labels) else "",
                       "context": str(contexts[k]).strip() if k < len(contexts) else "",
                       "description": str(descriptions[k]).strip() if k < len(descriptions) else "",
                       "time": round(max(time, 0.0), 6)})
    return sorted(events, key=lambda e: e["time"])


def fill_gaps(points: np.ndarray, labels: list[str], fps: float) -> list[dict]:
    """Fill short interior NaN runs of points (N, M, 3) in place; returns every gap."""
    max_len = int(np.floor(MAX_GAP_S * fps + 1e-9))
    n = points.shape[0]
    gaps = []
    missing = np.isnan(points).any(axis=2)
    for m in np.flatnonzero(missing.any(axis=0)):
        miss = missing[:, m]
        edges = np.diff(np.concatenate([[0], miss.astype(np.int8), [0]]))
        valid = np.flatnonzero(~miss)
        for s, e in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1):
            fill = (e - s + 1) <= max_len and s > 0 and e < n - 1
            if fill:
                before = valid[valid < s][-SUPPORT:]
                after = valid[valid > e][:SUPPORT]
                support = np.concatenate([before, after])
                if len(support) >= 4:
                    spline = CubicSpline(support, points[support, m], axis=0)
                    points[s:e + 1, m] = spline(np.arange(s, e + 1))
                else:   # too few neighbours for a cubic: straight line between them
                    for c in range(3):
                        points[s:e + 1, m, c] = np.interp(np.arange(s, e + 1), support, points[support, m, c])
            gaps.append({"marker": labels[m], "start_frame": int(s), "end_frame": int(e), "filled": bool(fill)})
    return sorted(gaps, key=lambda g: (g["start_frame"], g["marker"]))


def _detect_up(labels: list[str], pts: np.ndarray) -> str:
    found = resolve_markers(labels)
    if "head" not in found or not ("l_foot" in found or "r_foot" in found):
        return "z"
    feet = found.get("l_foot", []) + found.get("r_foot", [])
    d = np.nanmean(pts[:, found["head"]], axis=(0, 1)) - np.nanmean(pts[:, feet], axis=(0, 1))
    axis = int(np.nanargmax(np.abs(d)))
    return "xyz"[axis] if d[axis] > 0 else "z"


def read_c3d(path, units: str = "auto", up: str = "z") -> Clip:
    """Read a C3D file into a Clip (see the module docstring); MocapError on bad input."""
    path = Path(path)
    try:
        size = os.path.getsize(path)
        if size == 0:
            raise MocapError(path, "empty file")
        with open(path, "rb") as fh:
            head = fh.read(1 << 16)
    except OSError as exc:
        raise MocapError(path, f"cannot read ({exc.strerror or exc})") from None
    raw = _raw_header(path, head)
    try:
        c = ezc3d.c3d(str(path))
    except Exception as exc:  # ezc3d raises OSError/RuntimeError with its own text
        raise MocapError(path, f"cannot read C3D ({str(exc).splitlines()[0][:120]})") from None
    params = c["parameters"]
    rate = _scalar(params, "POINT", "RATE", 0.0)
    if not (np.isfinite(rate) and rate > 0):
        raise MocapError(path, f"bad POINT:RATE {rate}")
    pts = c["data"]["points"]
    n_frames = pts.shape[2]
    declared = raw["last"] - raw["first"] + 1
    if n_frames == 0 or declared <= 0 or raw["n_points"] == 0:
        raise MocapError(path, "zero frames" if raw["n_points"] else "zero markers")
    # A truncated file: ezc3d quietly reads fewer frames than the header declares,
    # or pads the last one; compare the bytes the declared frames need.
    data_start = int(_scalar(params, "POINT", "DATA_START", 0))
    word = 4 if _scalar(params, "POINT", "SCALE", -1.0) < 0 else 2
    analog_used = int(_scalar(params, "ANALOG", "USED", 0))
    analog_rate = _scalar(params, "ANALOG", "RATE", 0.0)
    per_frame = 4 * raw["n_points"] * word + analog_used * int(round(analog_rate / rate)) * word
    if raw["last"] < 65535 and data_start > 0 and size < (data_start - 1) * 512 + declared * per_frame:
        raise MocapError(path, f"truncated: {size} bytes, the {declared} frames in the header need "
                               f"{(data_start - 1) * 512 + declared * per_frame}")

    file_units = _param(params, "POINT", "UNITS")
    if units == "auto":
        if not file_units or not str(file_units[0]).strip():
            raise MocapError(path, "unknown units: POINT:UNITS is missing; give the unit (--units)")
        try:
            units, scale = unit_scale(path, str(file_units[0]))
        except MocapError:
            raise MocapError(path, f"unknown units {str(file_units[0]).strip()!r} in POINT:UNITS; "
                                   "give the unit (--units)") from None
    else:
        units, scale = unit_scale(path, units)

    labels = _labels(params, pts.shape[1])
    xyz = np.transpose(pts[:3], (2, 1, 0)).astype(np.float64) * scale  # (N, M, 3)
    residuals = c["data"]["meta_points"]["residuals"]
    if residuals.size:
        xyz[np.transpose(residuals[0]) < 0] = np.nan
    xyz[~np.isfinite(xyz).all(axis=2)] = np.nan
    if np.isnan(xyz).all():
        raise MocapError(path, f"all {len(labels)} markers are occluded (NaN) in every frame")
    up = _detect_up(labels, xyz) if up == "auto" else up
    if up not in UP_TO_Z:
        raise MocapError(path, f"unknown up axis {up!r} (x, y, z or auto)")
    xyz = xyz @ UP_TO_Z[up].T
    gaps = fill_gaps(xyz, labels, rate)

    meta = {"clip": path.stem, "source_format": "c3d", "fps": rate, "n_frames": int(n_frames),
            "up_axis": "z", "source_up_axis": up, "source_units": units, "source_unit_scale": scale,
            "marker_names": labels, "gaps": gaps, "max_filled_gap_s": MAX_GAP_S,
            "events": _events(path, params, max(raw["first"] - 1, 0), rate, (n_frames - 1) / rate)}
    return Clip(meta, {"marker_positions": xyz.astype(np.float32)}, str(path))
