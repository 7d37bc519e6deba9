"""Mocap stage: ingest BVH / C3D captures into mocap_clip artifacts, cut them into strokes.

Public API::

    from pipeline.mocap import MocapError, read_bvh, read_c3d
    clip = read_bvh("take.bvh", units="auto", up="auto")   # -> Clip (meta + arrays)
    clip = read_c3d("take.c3d")
    from pipeline.mocap.ingest import ingest_file, read_capture
    path = ingest_file("take.bvh", out_dir)                # writes a mocap_clip artifact

    from pipeline.mocap.segment import detect_strokes, segment_clip
    from pipeline.mocap.skeleton_maps import resolve_joints, resolve_markers

Command lines: ``python -m pipeline.mocap.ingest`` and ``python -m pipeline.mocap.segment``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Metres per file unit. "cmu" is the CMU/ASF length unit (1/0.45 inch, about 0.0564 m).
UNIT_SCALES = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254, "cmu": 0.0254 / 0.45}
UNIT_ALIASES = {"meter": "m", "meters": "m", "metre": "m", "metres": "m", "centimeter": "cm",
                "centimeters": "cm", "millimeter": "mm", "millimeters": "mm", "inch": "in",
                "inches": "in"}

# Source up axis -> the rotation taking source coordinates to the z-up frame. Each is
# a cyclic permutation of the axes (a proper rotation, so orientations stay
# right-handed): y up gives (x, y, z) = (Z, X, Y), the usual BVH (Y up, facing +Z)
# to table-frame (z up, facing +x) mapping.
UP_TO_Z = {
    "z": np.eye(3),
    "y": np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    "x": np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]),
}


class MocapError(Exception):
    """A capture file that cannot be ingested: names the file and the problem in one line."""

    def __init__(self, path, problem: str):
        self.path, self.problem = str(path), problem
        super().__init__(f"{path}: {problem}")


@dataclass
class Clip:
    """One capture read into the mocap_clip layout (meta and arrays as the schema has them)."""

    meta: dict
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    source: str = ""


def unit_scale(path, units: str) -> tuple[str, float]:
    """Normalised unit name and metres per unit, or MocapError for an unknown unit."""
    key = UNIT_ALIASES.get(units.strip().lower(), units.strip().lower())
    if key not in UNIT_SCALES:
        raise MocapError(path, f"unknown units {units!r} (known: {', '.join(UNIT_SCALES)})")
    return key, UNIT_SCALES[key]


from .bvh import read_bvh  # noqa: E402  (after the shared names above, which they import)
from .c3d import read_c3d  # noqa: E402
# (ingest and segment are not imported here: they run as ``python -m`` modules)
