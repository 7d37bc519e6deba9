"""Retarget quality: per-motion errors against the targets, per-clip summary, the table."""
from __future__ import annotations

import numpy as np

from pipeline.mocap.retarget.config import RetargetConfig
from pipeline.mocap.retarget.maps import KEY_BODIES
from pipeline.mocap.retarget.motion import Motion
from pipeline.mocap.retarget.sim_humanoid import FEET, SimHumanoid
from pipeline.mocap.retarget.source import Source
from pipeline.mocap.retarget.targets import Targets
from world import humanoid


# Thresholds of the quality flags (a flag says "look at this motion", not "bad")
FLAG_CAPTURE_ERROR_CM = 5.0        # mean distance of the mapped bodies from the capture
FLAG_PENETRATION_CM = 1.0          # a foot corner this far below the floor
FLAG_SKATING_CM_PER_FRAME = 0.3    # mean slide of a foot the capture has planted
FLAG_FLOAT_CM = 3.0                # a planted source foot this high above the sim floor
FLAG_PROPORTION = 0.2              # a capture segment (scaled) this far from the sim's, as a fraction


def quality(sim: SimHumanoid, arrays: dict, tg: Targets, frames: range, fps: float,
            cfg: RetargetConfig | None = None) -> dict:
    """Error against the capture (cm: each mapped body from the scaled source joint or marker
    centre, per body; scaled as RetargetConfig.body_scale says, and against the leg-scaled
    capture too), against the IK targets, foot skating, floor penetration,
    limit violations, joint accelerations and whether they reach the speed cap's bound."""
    cfg = cfg or RetargetConfig()
    sel = np.asarray(frames)
    order = [humanoid.BODY_NAMES.index(b) for b in KEY_BODIES]
    err = np.linalg.norm(arrays["body_pos"][:, order] - tg.pos[sel], axis=-1)
    raw = np.linalg.norm(arrays["body_pos"][:, order] - tg.raw[sel], axis=-1)
    paddle = np.linalg.norm(arrays["paddle_pos"] - tg.paddle_pos[sel], axis=-1)
    # against the leg-scaled capture too, where another body scale was chosen (for comparison)
    legs = raw if tg.raw_leg is None else np.linalg.norm(arrays["body_pos"][:, order] - tg.raw_leg[sel], axis=-1)
    skate = []
    for f, b in enumerate(FEET):
        c = tg.contact[sel, f]
        both = c[1:] & c[:-1]
        step = np.linalg.norm(np.diff(arrays["body_pos"][:, humanoid.BODY_NAMES.index(b), :2], axis=0), axis=-1)
        skate.append(step[both])
    skate = np.concatenate(skate)
    feet_low = sim.sole_heights(arrays["body_pos"], arrays["body_quat"], per_foot=True)
    low = feet_low.min(axis=1)
    planted = feet_low[tg.contact[sel]]   # sole heights of the feet the source has on the floor
    q = arrays["dof_pos"]
    excess = np.maximum(humanoid.JOINT_RANGES[:, 0] - q, 0) + np.maximum(q - humanoid.JOINT_RANGES[:, 1], 0)
    acc = np.abs(np.diff(q, 2, axis=0)) * fps * fps if len(q) > 2 else np.zeros((1, 1))
    # the speed cap allows a step of max_joint_speed / fps per frame, so two capped steps the
    # opposite way give an acceleration of 2 * max_joint_speed * fps: reaching it = a jump
    acc_bound = 2.0 * cfg.max_joint_speed * fps
    return {
        "n_frames": int(len(sel)),
        "mean_capture_error_cm": float(raw.mean() * 100), "max_capture_error_cm": float(raw.max() * 100),
        "capture_error_cm_by_body": {b: round(float(v * 100), 3) for b, v in zip(KEY_BODIES, raw.mean(axis=0))},
        "mean_capture_error_legs_cm": float(legs.mean() * 100),
        "acc_bound": acc_bound,
        "acc_at_bound_frames": int((acc >= 0.98 * acc_bound).any(axis=1).sum()) if len(q) > 2 else 0,
        "mean_keypoint_error_cm": float(err.mean() * 100), "max_keypoint_error_cm": float(err.max() * 100),
        "mean_raw_keypoint_error_cm": float(raw.mean() * 100), "max_raw_keypoint_error_cm": float(raw.max() * 100),
        "mean_paddle_error_cm": float(paddle.mean() * 100), "max_paddle_error_cm": float(paddle.max() * 100),
        "foot_skating_cm_per_frame": float(skate.mean() * 100) if skate.size else 0.0,
        "max_foot_skating_cm_per_frame": float(skate.max() * 100) if skate.size else 0.0,
        "contact_frames": int(tg.contact[sel].sum()),
        "max_floor_penetration_cm": float(max(0.0, -low.min()) * 100),
        "max_contact_float_cm": float(planted.max() * 100) if planted.size else 0.0,
        "joint_limit_violations": int((excess > 1e-6).sum()),
        "max_joint_limit_excess_rad": float(excess.max()),
        "max_joint_acc": float(acc.max()),
        "p99_joint_acc": float(np.percentile(acc, 99)),
    }


def quality_flags(q: dict, cfg: RetargetConfig | None = None) -> list[str]:
    """Short words for what a reader should look at in one motion."""
    flags = []
    if q["mean_capture_error_cm"] > FLAG_CAPTURE_ERROR_CM:
        flags.append(f"capture_error>{FLAG_CAPTURE_ERROR_CM:g}cm")
    if q.get("speed_capped_frames", 0) > 0:
        flags.append("speed_cap")
    if q["acc_at_bound_frames"] > 0:
        flags.append("acc_at_cap")
    if q["max_floor_penetration_cm"] > FLAG_PENETRATION_CM:
        flags.append("floor_penetration")
    if q["foot_skating_cm_per_frame"] > FLAG_SKATING_CM_PER_FRAME:
        flags.append("foot_skating")
    if q["max_contact_float_cm"] > FLAG_FLOAT_CM:
        flags.append("foot_float")
    if q["joint_limit_violations"] > 0:
        flags.append("joint_limits")
    return flags


def clip_report(motions: list[Motion], tg: Targets, src: Source, seconds: float) -> dict:
    qs = [m.quality for m in motions]
    frames = sum(q["n_frames"] for q in qs)

    def mean(k):
        return float(sum(q[k] * q["n_frames"] for q in qs) / max(frames, 1))

    def worst(k):
        return float(max((q[k] for q in qs), default=0.0))

    skate_frames = sum(q["contact_frames"] for q in qs)
    by_body = {b: float(sum(q["capture_error_cm_by_body"][b] * q["n_frames"] for q in qs) / max(frames, 1))
               for b in KEY_BODIES}
    flags = {f for q in qs for f in q.get("flags", [])}
    off = {k: v for k, v in tg.scale.get("proportions", {}).items() if abs(v - 1.0) > FLAG_PROPORTION}
    if off:   # the capture's build is not the sim's: part of the capture error is that
        flags.add("proportions(" + ",".join(f"{k}={v:.2f}" for k, v in sorted(off.items())) + ")")
    flags = sorted(flags)
    return {"map": src.map_name, "joints": src.joints, "fps": src.fps, "segments": len(motions), "frames": frames,
            "frames_per_s": frames / seconds if seconds > 0 else 0.0, "scale": tg.scale,
            # which scaled capture "capture error" is measured against (RetargetConfig.body_scale);
            # the _legs_ figure is the same motion against the leg-scaled capture, whatever was chosen
            "body_scale": tg.scale["body_scale"],
            "solve": qs[0].get("solve", "default") if qs else "default",   # RetargetConfig.solve
            "mean_capture_error_cm": mean("mean_capture_error_cm"),
            "max_capture_error_cm": worst("max_capture_error_cm"),
            "mean_capture_error_legs_cm": mean("mean_capture_error_legs_cm"),
            "capture_error_cm_by_body": by_body, "flags": flags,
            "speed_capped_frames": int(sum(q.get("speed_capped_frames", 0) for q in qs)),
            "acc_at_bound_frames": int(sum(q["acc_at_bound_frames"] for q in qs)),
            "gaps": src.gaps or {},
            "mean_keypoint_error_cm": mean("mean_keypoint_error_cm"),
            "max_keypoint_error_cm": worst("max_keypoint_error_cm"),
            "mean_raw_keypoint_error_cm": mean("mean_raw_keypoint_error_cm"),
            "mean_paddle_error_cm": mean("mean_paddle_error_cm"), "max_paddle_error_cm": worst("max_paddle_error_cm"),
            "foot_skating_cm_per_frame": (sum(q["foot_skating_cm_per_frame"] * q["contact_frames"] for q in qs)
                                          / skate_frames) if skate_frames else 0.0,
            "max_floor_penetration_cm": worst("max_floor_penetration_cm"),
            "joint_limit_violations": int(sum(q["joint_limit_violations"] for q in qs)),
            "max_joint_acc": worst("max_joint_acc"), "filled_frames": src.filled_frames,
            "motions": {m.name: m.quality for m in motions}}


_COLUMNS = (("clip", "{:<16}", None), ("segs", "{:>4}", "segments"), ("frames", "{:>7}", "frames"),
            ("capture", "{:>7.2f}", "mean_capture_error_cm"), ("cap max", "{:>7.2f}", "max_capture_error_cm"),
            ("vs legs", "{:>7.2f}", "mean_capture_error_legs_cm"),
            ("target", "{:>7.2f}", "mean_keypoint_error_cm"), ("paddle", "{:>6.2f}", "mean_paddle_error_cm"),
            ("skate", "{:>6.3f}", "foot_skating_cm_per_frame"), ("pen cm", "{:>6.3f}", "max_floor_penetration_cm"),
            ("lim", "{:>4}", "joint_limit_violations"), ("max acc", "{:>8.0f}", "max_joint_acc"),
            ("fr/s", "{:>6.0f}", "frames_per_s"))


def format_report(report: dict) -> str:
    """A plain table: 'capture' is the mean distance (cm) of the mapped bodies from the scaled
    capture (scaled as RetargetConfig.body_scale says, named after the map), 'vs legs' from the
    capture scaled uniformly by the legs (the same figure under the default scale), 'target'
    from the IK targets (the capture rebuilt in the sim's proportions);
    skating in cm per frame in contact; then the map and the flags."""
    head = " ".join(f"{c:>{len(f.format(0)) if k else 16}}" if k else f"{c:<16}" for c, f, k in _COLUMNS)
    lines = [head + "  map / flags"]
    for name, r in report.items():
        row = " ".join(f.format(name[:16]) if k is None else f.format(r[k]) for c, f, k in _COLUMNS)
        scale = f" (scale {r['body_scale']})" if r.get("body_scale", "legs") != "legs" else ""
        scale += f" (solve {r['solve']})" if r.get("solve", "default") != "default" else ""
        lines.append(f"{row}  {r['map']}{scale}" + (f" [{', '.join(r['flags'])}]" if r["flags"] else ""))
    return "\n".join(lines)
