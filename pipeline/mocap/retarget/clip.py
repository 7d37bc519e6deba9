"""Clips retargeted: source, targets, IK from a lead-in before each segment, quality."""
from __future__ import annotations

import numpy as np

from core.safe_paths import safe_name
from data_schemas import base
from pipeline.mocap.retarget.config import RetargetConfig
from pipeline.mocap.retarget.ik import Solver
from pipeline.mocap.retarget.motion import Motion, motion_arrays, resample
from pipeline.mocap.retarget.quality import quality, quality_flags
from pipeline.mocap.retarget.sim_humanoid import SimHumanoid
from pipeline.mocap.retarget.source import Source, map_source
from pipeline.mocap.retarget.targets import Targets, build_targets


def retarget_clip(clip: base.Artifact, segs: list[dict], cfg: RetargetConfig | None = None,
                  user_map: dict | None = None, sim: SimHumanoid | None = None,
                  stem: str | None = None, static: base.Artifact | None = None) -> tuple[list[Motion], Targets, Source]:
    """Retarget every segment of one clip; returns the motions, the targets and the source.
    ``static``: a C3D clip's static calibration trial (CAST clusters, see clusters.py)."""
    return retarget_clips([(clip, segs)], cfg, user_map, sim, stems=[stem], statics=[static])[0]


def retarget_clips(jobs: list[tuple[base.Artifact, list[dict]]], cfg: RetargetConfig | None = None,
                   user_map: dict | list | None = None, sim: SimHumanoid | None = None,
                   stems: list | None = None, statics: list | None = None,
                   problems: tuple = ()) -> list:
    """Retarget every segment of several clips ((clip, segments) pairs), the segments of all
    the clips of one frame rate solved in one lockstep batch (Solver.solve_batch: each from
    its own cold start and lead-in, so the same motions as clip by clip); per clip the
    motions, the targets and the source, in ``jobs`` order. ``user_map``: one for all the
    clips or a list, one per clip. A clip whose mapping raises one of ``problems`` gets the
    message in its place and the others go on."""
    cfg = cfg or RetargetConfig()
    sim = sim or SimHumanoid()
    stems = stems or [None] * len(jobs)
    statics = statics or [None] * len(jobs)
    maps_per_clip = user_map if isinstance(user_map, list) else [user_map] * len(jobs)
    prepared, failed = [], {}
    for j, ((clip, segs), static, clip_map) in enumerate(zip(jobs, statics, maps_per_clip)):
        try:
            src = map_source(clip, sim, clip_map, cfg, static)
            prepared.append((src, build_targets(src, sim, cfg)))
        except problems as exc:
            failed[j] = str(exc)
            prepared.append(None)
    # every segment from its lead-in: (job, segment, first solved frame)
    items = []
    for j, ((clip, segs), ready) in enumerate(zip(jobs, prepared)):
        if ready is not None:
            lead = int(round(cfg.lead_in_s * ready[0].fps))
            items += [(j, seg, max(0, seg["start_frame"] - lead)) for seg in segs]
    solver = Solver(sim, cfg)
    solved = {}
    for fps in sorted({prepared[j][0].fps for j, _, _ in items}):
        group = [item for item in items if prepared[item[0]][0].fps == fps]
        qpos = solver.solve_batch([prepared[j][1] for j, _, _ in group],
                                  [range(first, seg["end_frame"] + 1) for _, seg, first in group])
        for item, q, capped in zip(group, qpos, solver.capped_frames):
            solved[id(item)] = (q, capped)
    results = [failed[j] if ready is None else ([], ready[1], ready[0]) for j, ready in enumerate(prepared)]
    for item in items:
        j, seg, first = item
        (clip, _), (src, tg), stem = jobs[j], prepared[j], stems[j]
        qpos, capped = solved[id(item)]
        frames = range(seg["start_frame"], seg["end_frame"] + 1)
        qpos = qpos[frames.start - first:]
        arrays = motion_arrays(sim, qpos, src.fps)
        q = quality(sim, arrays, tg, frames, src.fps, cfg)
        q["speed_capped_frames"] = int(capped[frames.start - first:].sum())
        q["flags"] = quality_flags(q, cfg)
        q["solve"] = cfg.solve
        train = resample(sim, qpos, src.fps, cfg.train_fps, arrays)
        q["max_joint_acc_train"] = float(np.abs(np.diff(train["dof_pos"], 2, axis=0)).max() * cfg.train_fps ** 2
                                         if len(train["dof_pos"]) > 2 else 0.0)
        # a file name: the clip name comes from data (``../../x``), so only its safe form
        name = safe_name(f"{stem or src.clip}_{clip.meta['source_format']}_{seg['index']:03d}_{seg['skill']}")
        results[j][0].append(Motion(name, seg, arrays, train, q))
    return results
