"""One clip retargeted: source, targets, IK from a lead-in before each segment, quality."""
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
    cfg = cfg or RetargetConfig()
    sim = sim or SimHumanoid()
    src = map_source(clip, sim, user_map, cfg, static)
    tg = build_targets(src, sim, cfg)
    solver = Solver(sim, cfg)
    out = []
    lead = int(round(cfg.lead_in_s * src.fps))
    for seg in segs:
        frames = range(seg["start_frame"], seg["end_frame"] + 1)
        first = max(0, seg["start_frame"] - lead)
        qpos = solver.solve(tg, range(first, frames.stop))[frames.start - first:]
        arrays = motion_arrays(sim, qpos, src.fps)
        q = quality(sim, arrays, tg, frames, src.fps, cfg)
        q["speed_capped_frames"] = int(solver.capped_frames[frames.start - first:].sum())
        q["flags"] = quality_flags(q, cfg)
        train = resample(sim, qpos, src.fps, cfg.train_fps)
        q["max_joint_acc_train"] = float(np.abs(np.diff(train["dof_pos"], 2, axis=0)).max() * cfg.train_fps ** 2
                                         if len(train["dof_pos"]) > 2 else 0.0)
        # a file name: the clip name comes from data (``../../x``), so only its safe form
        name = safe_name(f"{stem or src.clip}_{clip.meta['source_format']}_{seg['index']:03d}_{seg['skill']}")
        out.append(Motion(name, seg, arrays, train, q))
    return out, tg, src
