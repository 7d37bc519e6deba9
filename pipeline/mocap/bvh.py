"""BVH reader: any exporter's skeleton and motion into the mocap_clip layout (m, z up).

What is accepted
    - any joint names (Vicon, CMU, Mixamo ``mixamorig:`` ...), several ROOTs, End Sites;
    - per-joint CHANNELS in any order and any subset, position channels on any joint;
    - any ``Frame Time`` (also ``.0083333`` without a leading zero); fps = 1 / frame time.

Conventions (the common reading of BVH, as in the Vicon and CMU exports)
    - rotation channels compose in the listed order as intrinsic rotations:
      "Zrotation Xrotation Yrotation" gives R = Rz(z) @ Rx(x) @ Ry(y), degrees;
    - a child point maps to the parent frame as p_parent = t + R @ p_child, where t is
      the OFFSET, except that position channels *replace* the matching OFFSET
      component (root positions are absolute; Vicon files that animate every joint's
      translation repeat the offset there, so adding would count it twice);
    - the source up axis (``up``: y, z, x or auto) is turned into z by a cyclic axis
      permutation (y up: table (x, y, z) = BVH (Z, X, Y)); "auto" picks the axis along
      which the rest pose runs from the feet to the head, y if those are not found.

Units: ``units`` m, cm, mm, in, cmu or auto. Auto takes the rest pose's height (feet
to head End Site, along the up axis) and picks the one unit that makes it a human
height (1.0 to 2.2 m). Those windows do not overlap across the candidate units, so
the pick is unique; no fit is an error (give the unit).

Reference frame: CMU conversions start with a reference (T-)pose frame that is not
part of the motion. ``reference_frame="auto"`` drops frame 0 only when it is a jump:
its largest joint move to frame 1 is over 5 cm and over 3x the largest
frame-to-frame move in the rest of the clip, smash swings included (no captured
motion teleports; in the CMU file the jump is 19x);
"keep" / "drop" force it. The clip records ``dropped_reference_frame``.

Output arrays: ``joint_positions`` (N, J, 3) m and ``joint_rotations`` (N, J, 4) wxyz,
the joint's world orientation relative to its rest-pose orientation, in the z-up
frame (identity in the BVH rest pose), sign-continuous over frames. Extra meta:
``joint_offsets`` (J x 3, m, z-up rest offsets), ``end_sites`` (parent, offset),
``source_unit_scale``, ``source_height_m``.
"""
from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from . import UNIT_SCALES, UP_TO_Z, Clip, MocapError, unit_scale
from .skeleton_maps import resolve_joints

log = logging.getLogger(__name__)

HUMAN_HEIGHT_M = (1.0, 2.2)  # plausible rest-pose height (feet to head end) of a person
_CHANNELS = {f"{a}{k}": (k, a) for a in "xyz" for k in ("position", "rotation")}


class _Joint:
    def __init__(self, name, parent):
        self.name, self.parent = name, parent
        self.offset = np.zeros(3)
        self.channels: list[tuple[str, str]] = []  # (kind, axis) in file order
        self.end_site: np.ndarray | None = None


def _parse_hierarchy(path, tokens: list[str]) -> list[_Joint]:
    """Joints in file order (parents first) from the tokens between HIERARCHY and MOTION."""
    joints: list[_Joint] = []
    stack: list[int | None] = []  # open blocks: joint index, or None for an End Site
    pending: int | str | None = None  # the block the next "{" opens
    i = 0

    def need(n):
        if i + n >= len(tokens):
            raise MocapError(path, "truncated: the HIERARCHY ends in the middle of a joint")

    while i < len(tokens):
        tok = tokens[i]
        low = tok.lower()
        if low in ("root", "joint"):
            need(1)
            if low == "joint" and not stack:
                raise MocapError(path, f"JOINT {tokens[i + 1]} outside any ROOT")
            parent = next((s for s in reversed(stack) if s is not None), None) if low == "joint" else None
            joints.append(_Joint(tokens[i + 1], -1 if parent is None else parent))
            pending = len(joints) - 1
            i += 2
        elif low == "end":
            need(1)
            if not stack or stack[-1] is None:
                raise MocapError(path, "End Site outside a joint")
            pending = "end"
            i += 2  # "End Site"
        elif tok == "{":
            if pending is None:
                raise MocapError(path, "unexpected '{' in HIERARCHY")
            stack.append(None if pending == "end" else pending)
            pending = None
            i += 1
        elif tok == "}":
            if not stack:
                raise MocapError(path, "unbalanced '}' in HIERARCHY")
            stack.pop()
            i += 1
        elif low == "offset":
            need(3)
            if not stack:
                raise MocapError(path, "OFFSET outside a joint")
            try:
                off = np.array([float(t) for t in tokens[i + 1:i + 4]])
            except ValueError:
                raise MocapError(path, f"non-numeric OFFSET {' '.join(tokens[i + 1:i + 4])!r}") from None
            if not np.isfinite(off).all():
                raise MocapError(path, "NaN/inf in an OFFSET")
            if stack[-1] is None:
                joints[next(s for s in reversed(stack) if s is not None)].end_site = off
            else:
                joints[stack[-1]].offset = off
            i += 4
        elif low == "channels":
            need(1)
            if not stack or stack[-1] is None:
                raise MocapError(path, "CHANNELS outside a joint")
            try:
                n = int(tokens[i + 1])
            except ValueError:
                raise MocapError(path, f"bad CHANNELS count {tokens[i + 1]!r}") from None
            need(1 + n)
            names = tokens[i + 2:i + 2 + n]
            bad = [c for c in names if c.lower() not in _CHANNELS]
            if bad:
                raise MocapError(path, f"unknown channel {bad[0]!r} in joint {joints[stack[-1]].name}")
            joints[stack[-1]].channels = [_CHANNELS[c.lower()] for c in names]
            i += 2 + n
        else:
            raise MocapError(path, f"unexpected word {tok!r} in HIERARCHY")
    if stack:
        raise MocapError(path, "truncated: HIERARCHY has unclosed '{' before MOTION")
    if not joints:
        raise MocapError(path, "no ROOT joint in HIERARCHY")
    return joints


def _parse_motion_header(path, lines: list[str]) -> tuple[int, float, int]:
    """(declared frames, frame time, index of the first data line) after the MOTION line."""
    frames = frame_time = None
    k = 0
    while k < len(lines) and (frames is None or frame_time is None):
        line = lines[k].strip()
        k += 1
        if not line:
            continue
        low = line.lower()
        try:
            if low.startswith("frames:"):
                frames = int(line.split(":", 1)[1])
            elif low.startswith("frame time:"):
                frame_time = float(line.split(":", 1)[1])
            else:
                raise MocapError(path, f"expected 'Frames:' and 'Frame Time:' after MOTION, got {line[:40]!r}")
        except ValueError:
            raise MocapError(path, f"bad MOTION header line {line[:40]!r}") from None
    if frames is None or frame_time is None:
        raise MocapError(path, "truncated: MOTION section lacks 'Frames:' or 'Frame Time:'")
    if frames <= 0:
        raise MocapError(path, f"zero frames (Frames: {frames})")
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise MocapError(path, f"bad Frame Time {frame_time} (must be > 0 s)")
    return frames, frame_time, k


def _parse_motion(path, lines: list[str], n_frames: int, n_channels: int, names: list[str]) -> np.ndarray:
    rows = [ln for ln in lines if ln.strip()]
    counts = np.fromiter((len(r.split()) for r in rows), dtype=np.int64, count=len(rows))
    if len(rows) == 0:
        raise MocapError(path, f"zero frames of motion data (header says {n_frames})")
    bad = np.flatnonzero(counts != n_channels)
    if bad.size:
        k = int(bad[0])
        if k == len(rows) - 1 and counts[k] < n_channels and len(rows) <= n_frames:
            raise MocapError(path, f"truncated: last frame {k + 1} has {counts[k]} of {n_channels} values")
        raise MocapError(path, f"inconsistent channel count: frame {k + 1} has {counts[k]} values, "
                               f"the HIERARCHY declares {n_channels} channels")
    if len(rows) < n_frames:
        raise MocapError(path, f"truncated: {len(rows)} frames of motion data, header says {n_frames}")
    if len(rows) > n_frames:
        raise MocapError(path, f"{len(rows)} frames of motion data, header says {n_frames}")
    try:
        data = np.array(" ".join(rows).split(), dtype=np.float64).reshape(n_frames, n_channels)
    except ValueError:
        for k, row in enumerate(rows):  # slow path, only to name the bad value
            for c, tok in enumerate(row.split()):
                try:
                    float(tok)
                except ValueError:
                    raise MocapError(path, f"non-numeric value {tok[:20]!r} at frame {k + 1}, "
                                           f"channel {names[c]}") from None
        raise
    finite = np.isfinite(data)
    if not finite.all():
        k, c = (int(x[0]) for x in np.nonzero(~finite))
        raise MocapError(path, f"NaN/inf in motion data at frame {k + 1}, channel {names[c]}")
    return data


def _rest_points(joints: list[_Joint]) -> np.ndarray:
    """Rest-pose joint positions (J, 3) and all joint + End Site points (file units and axes)."""
    pos = np.zeros((len(joints), 3))
    pts = []
    for j, jt in enumerate(joints):
        pos[j] = jt.offset + (pos[jt.parent] if jt.parent >= 0 else 0.0)
        pts.append(pos[j])
        if jt.end_site is not None:
            pts.append(pos[j] + jt.end_site)
    return pos, np.array(pts)


def _detect_up(path, joints, rest_pos) -> str:
    """The axis from the feet to the head in the rest pose; y (the BVH habit) if unknown."""
    found = resolve_joints([j.name for j in joints])
    feet = [found[k] for k in ("l_foot", "r_foot", "l_toe", "r_toe") if k in found]
    if "head" not in found or not feet:
        log.warning("%s: no head/feet joints found, assuming the BVH default Y up", path)
        return "y"
    head = rest_pos[found["head"]]
    if joints[found["head"]].end_site is not None:
        head = head + joints[found["head"]].end_site
    d = head - rest_pos[feet].mean(axis=0)
    axis = int(np.argmax(np.abs(d)))
    if d[axis] < 0:
        raise MocapError(path, f"the skeleton stands along -{'xyz'[axis]} (head below the feet); "
                               "negative up axes are not supported")
    return "xyz"[axis]


def _detect_units(path, height_raw: float) -> str:
    fits = [u for u, s in UNIT_SCALES.items() if HUMAN_HEIGHT_M[0] <= height_raw * s <= HUMAN_HEIGHT_M[1]]
    if len(fits) != 1:
        raise MocapError(path, f"unknown units: the rest skeleton is {height_raw:.4g} file units tall, "
                               f"a human height ({HUMAN_HEIGHT_M[0]}-{HUMAN_HEIGHT_M[1]} m) in "
                               f"{'none' if not fits else ' and '.join(fits)} of {', '.join(UNIT_SCALES)}; "
                               "give the unit (--units)")
    return fits[0]


def _reference_jump(pos: np.ndarray) -> bool:
    """Is frame 0 a reference pose: a jump to frame 1 no captured motion makes?"""
    if len(pos) < 3:
        return False
    step0 = np.linalg.norm(pos[1] - pos[0], axis=-1).max()
    rest = np.linalg.norm(np.diff(pos[1:], axis=0), axis=-1).max()
    return bool(step0 > 0.05 and step0 > 3.0 * rest)


def read_bvh(path, units: str = "auto", up: str = "auto", reference_frame: str = "auto") -> Clip:
    """Read a BVH file into a Clip (see the module docstring); MocapError on bad input."""
    path = Path(path)
    try:
        if os.path.getsize(path) == 0:
            raise MocapError(path, "empty file")
        # undecodable bytes (Latin-1 joint names) are replaced; a binary file still
        # fails the HIERARCHY check below
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise MocapError(path, f"cannot read ({exc.strerror or exc})") from None
    head = text.lstrip("\ufeff").lstrip()
    if not head.upper().startswith("HIERARCHY"):
        raise MocapError(path, f"not a BVH file (starts with {head[:20]!r}, expected HIERARCHY)")
    lines = text.splitlines()
    motion_at = next((k for k, ln in enumerate(lines) if ln.strip().upper() == "MOTION"), None)
    if motion_at is None:
        raise MocapError(path, "truncated: no MOTION section")
    tokens = " ".join(lines[:motion_at]).replace("{", " { ").replace("}", " } ").split()[1:]
    joints = _parse_hierarchy(path, tokens)
    names = [j.name for j in joints]
    if len(set(names)) != len(names):
        raise MocapError(path, "duplicate joint names in HIERARCHY")
    channel_names = [f"{j.name}.{a.upper()}{k}" for j in joints for k, a in j.channels]
    n_declared, frame_time, first = _parse_motion_header(path, lines[motion_at + 1:])
    data = _parse_motion(path, lines[motion_at + 1 + first:], n_declared, len(channel_names), channel_names)

    rest_pos, rest_pts = _rest_points(joints)
    up = _detect_up(path, joints, rest_pos) if up == "auto" else up
    if up not in UP_TO_Z:
        raise MocapError(path, f"unknown up axis {up!r} (x, y, z or auto)")
    axis = "xyz".index(up)
    height_raw = float(np.ptp(rest_pts[:, axis]))
    units = _detect_units(path, height_raw) if units == "auto" else units
    units, scale = unit_scale(path, units)

    pos, rot = _forward_kinematics(joints, data)
    A = UP_TO_Z[up]
    pos = np.einsum("ij,nkj->nki", A, pos) * scale
    dropped = False
    if reference_frame == "drop" or (reference_frame == "auto" and _reference_jump(pos)):
        if len(pos) < 2:
            raise MocapError(path, "zero frames after dropping the reference frame")
        pos, rot, dropped = pos[1:], rot[1:], True
    # R' = A R A^T (the rest pose maps to identity in the z-up frame too): for a
    # quaternion that is the same angle about the axis turned by A.
    n, J = rot.shape[:2]
    quat = np.concatenate([rot[..., :1], rot[..., 1:] @ A.T], axis=-1)
    quat = _continuous_sign(quat / np.linalg.norm(quat, axis=-1, keepdims=True))

    meta = {
        "clip": path.stem, "source_format": "bvh", "fps": _clean_fps(1.0 / frame_time), "n_frames": n,
        "up_axis": "z", "source_up_axis": up, "source_units": units, "source_unit_scale": scale,
        "source_height_m": height_raw * scale,
        "joint_names": names, "parents": [j.parent for j in joints],
        "joint_offsets": (np.array([j.offset for j in joints]) @ A.T * scale).round(6).tolist(),
        "end_sites": [{"parent": j.name, "offset": (A @ j.end_site * scale).round(6).tolist()}
                      for j in joints if j.end_site is not None],
        "dropped_reference_frame": dropped, "events": [],
    }
    return Clip(meta, {"joint_positions": pos.astype(np.float32),
                       "joint_rotations": quat.astype(np.float32)}, str(path))


def _clean_fps(fps: float) -> float:
    """1 / 0.0083333 = 120.0005: snap to the nearest integer or 1/1000 when within 0.01%."""
    for r in (round(fps), round(fps, 3)):
        if abs(fps - r) <= 1e-4 * fps:
            return float(r)
    return fps


def _qmul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) wxyz quaternions: the rotation p after q."""
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack([pw * qw - px * qx - py * qy - pz * qz, pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx, pw * qz + px * qy - py * qx + pz * qw], axis=-1)


def _qrotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors (..., 3) by unit quaternions (..., 4) wxyz."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def _forward_kinematics(joints: list[_Joint], data: np.ndarray):
    """World positions (N, J, 3) and rotations (N, J, 4) wxyz, in file units and axes.

    Plain numpy quaternions: several times faster than composing scipy Rotations
    joint by joint, and BVH ingest is the stage's slowest step.
    """
    n = data.shape[0]
    pos = np.zeros((n, len(joints), 3))
    rot = np.zeros((n, len(joints), 4))
    col = 0
    for j, jt in enumerate(joints):
        t = np.broadcast_to(jt.offset, (n, 3)).copy()
        local = np.zeros((n, 4))
        local[:, 0] = 1.0
        for kind, a in jt.channels:
            if kind == "position":
                t[:, "xyz".index(a)] = data[:, col]
            else:  # intrinsic: each listed rotation applies in the frame of the previous
                half = np.radians(data[:, col]) / 2.0
                axis_q = np.zeros((n, 4))
                axis_q[:, 0], axis_q[:, 1 + "xyz".index(a)] = np.cos(half), np.sin(half)
                local = _qmul(local, axis_q)
            col += 1
        if jt.parent < 0:
            pos[:, j], rot[:, j] = t, local
        else:
            pos[:, j] = pos[:, jt.parent] + _qrotate(rot[:, jt.parent], t)
            rot[:, j] = _qmul(rot[:, jt.parent], local)
    return pos, rot


def _continuous_sign(q: np.ndarray) -> np.ndarray:
    """Flip quaternions (N, J, 4) so consecutive frames lie in the same hemisphere."""
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
    q = q.copy()
    q[1:] *= flips[..., None]
    return q
