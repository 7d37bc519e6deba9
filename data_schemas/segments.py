"""Skill segments of one mocap clip: which frames hold which stroke.

Written by the segment stage (from a mocap_clip), read by retargeting. No arrays.

Times are seconds from the clip's first frame (frame k is at t = k / fps), frames are
0-based indices into the clip, both ends inclusive.

meta
    clip            clip name (the mocap_clip's ``clip``)
    clip_sha256     SHA-256 of the mocap_clip JSON the segments were cut from, and/or
    source          the file they were cut from (at least one of the two is required)
    fps             the clip's frame rate, Hz
    n_frames        the clip's number of frames
    segments        list, sorted by start and non-overlapping (one may start where the
                    previous ends), each:
        index           position in this list (0, 1, ...)
        skill           one of skills.SKILLS; skill_index its index there (0..4)
        start, end      stroke start and end, s, start < end, inside the clip
        contact         (optional, may be null) paddle-ball contact time, s, in [start, end]
        start_frame, end_frame   frame indices of start and end; each within one frame
                                 of time * fps, 0 <= start_frame <= end_frame < n_frames
        label_source    "auto" (classifier), "manual" (a person), "c3d_event" (the
                        capture file's EVENT group)
        confidence      label confidence in [0, 1] (1 for manual labels)
"""
from __future__ import annotations

from . import base
from .skills import SKILLS, skill_mismatch


def _check(meta: dict, arrays: dict):
    if "clip_sha256" not in meta and "source" not in meta:
        yield "meta.clip_sha256", "give clip_sha256 or source (which clip the segments were cut from)"
    fps, n_frames = meta["fps"], meta["n_frames"]
    last_time = (n_frames - 1) / fps
    previous_end = None
    for i, seg in enumerate(meta["segments"]):
        where = f"meta.segments.{i}"
        if seg["index"] != i:
            yield f"{where}.index", f"is {seg['index']}, expected its position {i}"
        problem = skill_mismatch(seg["skill"], seg["skill_index"])
        if problem:
            yield f"{where}.skill_index", problem
        start, end = seg["start"], seg["end"]
        if not start < end:
            yield f"{where}.end", f"end {end} s must be after start {start} s"
        if end > last_time + 1.0 / fps:
            yield f"{where}.end", f"{end} s is past the clip end ({last_time:.3f} s)"
        for key in ("start", "end"):
            frame = seg[f"{key}_frame"]
            if abs(frame - seg[key] * fps) > 1.0 + 1e-6:
                yield f"{where}.{key}_frame", (f"frame {frame} is more than one frame from "
                                               f"{key} = {seg[key]} s at {fps} fps (frame {seg[key] * fps:.2f})")
            if frame >= n_frames:
                yield f"{where}.{key}_frame", f"frame {frame} is outside the clip (n_frames = {n_frames})"
        if seg["start_frame"] > seg["end_frame"]:
            yield f"{where}.end_frame", "end_frame must not be before start_frame"
        contact = seg.get("contact")
        if contact is not None and not start <= contact <= end:
            yield f"{where}.contact", f"{contact} s is outside the segment [{start}, {end}] s"
        if previous_end is not None and start < previous_end:
            yield f"{where}.start", (f"segment starts at {start} s, before the previous one ends "
                                     f"({previous_end} s): segments must be sorted and non-overlapping")
        previous_end = end


SCHEMA = base.register(base.Schema(
    name="segments",
    version=1,
    description="skill segments (stroke spans labelled with one of the 5 skills) of one mocap clip",
    meta={
        "type": "object",
        "required": ["clip", "fps", "n_frames", "segments"],
        "properties": {
            "clip": {"type": "string", "minLength": 1},
            "clip_sha256": {"type": "string", "pattern": "^[0-9a-f]{64}$"},
            "source": {"type": "string", "minLength": 1},
            "fps": {"type": "number", "exclusiveMinimum": 0},
            "n_frames": {"type": "integer", "minimum": 1},
            "segments": {"type": "array", "items": {
                "type": "object",
                "required": ["index", "skill", "skill_index", "start", "end", "start_frame", "end_frame",
                             "label_source", "confidence"],
                "properties": {
                    "index": {"type": "integer", "minimum": 0},
                    "skill": {"enum": list(SKILLS)},
                    "skill_index": {"type": "integer", "minimum": 0, "maximum": len(SKILLS) - 1},
                    "start": {"type": "number", "minimum": 0},
                    "end": {"type": "number", "minimum": 0},
                    "contact": {"type": ["number", "null"], "minimum": 0},
                    "start_frame": {"type": "integer", "minimum": 0},
                    "end_frame": {"type": "integer", "minimum": 0},
                    "label_source": {"enum": ["auto", "manual", "c3d_event"]},
                    "confidence": {"type": "number", "minimum": 0, "maximum": 1},
                },
            }},
        },
    },
    check=_check,
))


def save(path, meta, inputs=()):
    return base.save(SCHEMA, path, meta, None, inputs)


def load(path) -> base.Artifact:
    return base.load(path, SCHEMA)
