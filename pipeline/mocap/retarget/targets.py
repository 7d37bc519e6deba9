"""Scaled targets: the source keypoints rebuilt with the sim's proportions.

The root path is scaled about the clip's mean root position (so the stroke keeps its
place at the table) and the source floor by one uniform scale (the leg-length ratio by
default; RetargetConfig.body_scale picks a whole-body least-squares one instead, or "chains":
the root path, pelvis and legs by the legs, then each segment of the trunk, neck and arms to
the sim's length); every limb is then
rebuilt from the source bone directions with the sim's own bone lengths, and the parts
that are rigid in the sim (hips, shoulders, neck) hang off the target pelvis and chest
orientations. Elbows, hands, knees (and the ankles across the floor) are then pulled to
the scaled capture (RetargetConfig's *_capture_blend), the hands no further
than the sim arm reaches; the IK finds the reachable compromise. A flat source foot maps
to a flat sim foot on the floor (z = 0). The pelvis keypoint is the sim pelvis origin's
place above the source hip joints, not the exporter's root joint.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.mocap.retarget.config import RetargetConfig, RetargetError
from pipeline.mocap.retarget.maps import KEY_INDEX, ROT_INDEX
from pipeline.mocap.retarget.rotations import unit
from pipeline.mocap.retarget.sim_humanoid import FEET, SimHumanoid
from pipeline.mocap.retarget.source import Source
from world import humanoid

# Each tracked body's parent in the chain the targets are rebuilt along, and whether the
# sim holds it rigidly in that parent (fixed offset) or through a limb (bone direction).
CHAIN = {
    "torso": ("pelvis", "rigid"), "head": ("torso", "rigid"),
    "right_upper_arm": ("torso", "rigid"), "left_upper_arm": ("torso", "rigid"),
    "right_thigh": ("pelvis", "rigid"), "left_thigh": ("pelvis", "rigid"),
    "right_lower_arm": ("right_upper_arm", "bone"), "right_hand": ("right_lower_arm", "bone"),
    "left_lower_arm": ("left_upper_arm", "bone"), "left_hand": ("left_lower_arm", "bone"),
    "right_shin": ("right_thigh", "bone"), "right_foot": ("right_shin", "bone"),
    "left_shin": ("left_thigh", "bone"), "left_foot": ("left_shin", "bone"),
}


ARM_BODIES = ("right_lower_arm", "right_hand", "left_lower_arm", "left_hand")
LEG_BODIES = ("right_shin", "left_shin")


@dataclass
class Targets:
    """The IK targets of every source frame in the sim's proportions, the source's foot contacts and the scaling."""

    pos: np.ndarray            # (N, 15, 3) sim keypoint targets (body origins)
    rot: np.ndarray            # (N, 7, 3, 3)
    paddle_pos: np.ndarray     # (N, 3)
    paddle_rot: np.ndarray     # (N, 3, 3)
    raw: np.ndarray            # (N, 15, 3) source keypoints uniformly scaled (RetargetConfig.body_scale)
    contact: np.ndarray        # (N, 2) bool, source feet in floor contact (right, left)
    scale: dict
    fps: float
    raw_leg: np.ndarray | None = None   # (N, 15, 3) the capture scaled by the legs, where ``raw`` is not


def _leg_length(p: np.ndarray) -> float:
    lengths = []
    for s in ("right", "left"):
        a, b, c = (p[:, KEY_INDEX[f"{s}_{k}"]] for k in ("thigh", "shin", "foot"))
        lengths.append(np.linalg.norm(b - a, axis=-1) + np.linalg.norm(c - b, axis=-1))
    return float(np.median(np.concatenate(lengths)))


def _trunk_length(p: np.ndarray) -> float:
    """Mid-hip to neck base, median over frames (pose-independent, unlike standing height)."""
    mid = 0.5 * (p[:, KEY_INDEX["right_thigh"]] + p[:, KEY_INDEX["left_thigh"]])
    return float(np.median(np.linalg.norm(p[:, KEY_INDEX["head"]] - mid, axis=-1)))


def pelvis_from_hips(p: np.ndarray, pelvis_rot: np.ndarray, sim: SimHumanoid, scale: float) -> np.ndarray:
    """The sim pelvis origin's place on the source: the source hip joints' midpoint plus the
    sim's own offset from that midpoint (turned with the source pelvis, scaled to the
    source). Exporters put the root joint where they like (the CMU conversion's above and
    behind the hips, pybvh's at them); the hip joints are the anatomical points, and the
    sim's thighs hang rigidly off its pelvis."""
    mid_src = 0.5 * (p[:, KEY_INDEX["right_thigh"]] + p[:, KEY_INDEX["left_thigh"]])
    mid_sim = 0.5 * (sim.offset["right_thigh"] + sim.offset["left_thigh"])   # in the pelvis frame
    return mid_src + pelvis_rot @ (-mid_sim / scale)


# Segments compared in ``proportions``: (name, from, to) keypoints, both sides averaged
# where a side is named "{s}".
_SEGMENTS = (("trunk", ("right_thigh", "left_thigh"), ("right_upper_arm", "left_upper_arm")),
             ("hip_width", ("right_thigh",), ("left_thigh",)),
             ("shoulder_width", ("right_upper_arm",), ("left_upper_arm",)),
             ("thigh", "{s}_thigh", "{s}_shin"), ("shin", "{s}_shin", "{s}_foot"),
             ("upper_arm", "{s}_upper_arm", "{s}_lower_arm"), ("forearm", "{s}_lower_arm", "{s}_hand"))


def _segment_lengths(p: np.ndarray) -> dict:
    """Median length of each compared segment over the frames (N, 15, 3 keypoints)."""
    def point(names):
        return np.mean([p[:, KEY_INDEX[b]] for b in names], axis=0)

    out = {}
    for name, a, b in _SEGMENTS:
        if isinstance(a, str):
            lengths = [np.linalg.norm(p[:, KEY_INDEX[b.format(s=side)]] - p[:, KEY_INDEX[a.format(s=side)]], axis=-1)
                       for side in ("right", "left")]
            out[name] = float(np.median(np.concatenate(lengths)))
        else:
            out[name] = float(np.median(np.linalg.norm(point(b) - point(a), axis=-1)))
    return out


def proportions(p: np.ndarray, sim: SimHumanoid, scale: float) -> dict:
    """Each segment of the capture scaled like the root path (``scale``), as a fraction of the sim's.
    Far from 1 (a trunk shorter than the sim's, say) no pose of the sim can sit on the
    capture: the error against the capture has that floor."""
    rest = sim.rest_keypoints[None]
    src, ref = _segment_lengths(p), _segment_lengths(rest)
    return {k: round(scale * src[k] / ref[k], 3) for k in ref}


def _within_reach(T: np.ndarray, sim: SimHumanoid, root: str, mid: str, end: str, margin: float) -> None:
    """Pull a limb's end target (in place) within ``margin`` times the sim limb's length of
    its root target. A capture whose hand is further from the shoulder than the sim's arm
    reaches (a capture with lower shoulders than the sim's) otherwise asks for a straight
    arm and more, and at one Gauss-Newton step a frame the IK swings the elbow
    back and forth between two poses every frame, at the speed cap. The elbow target is
    left at the capture: the IK's compromise there keeps the shoulders closest to it."""
    r, e = KEY_INDEX[root], KEY_INDEX[end]
    reach = margin * (np.linalg.norm(sim.offset[mid]) + np.linalg.norm(sim.offset[end]))
    d = T[:, e] - T[:, r]
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    T[:, e] = np.where(dist > reach, T[:, r] + d * (reach / np.maximum(dist, 1e-12)), T[:, e])


# Segments of the least-squares body scale: each compared segment, both sides where the
# segment has two (they count twice), plus the neck (shoulders' midpoint to the head keypoint).
_SCALE_WEIGHTS = {"trunk": 1.0, "hip_width": 1.0, "shoulder_width": 1.0, "thigh": 2.0, "shin": 2.0,
                  "upper_arm": 2.0, "forearm": 2.0, "neck": 1.0}


def _scale_segments(p: np.ndarray) -> dict:
    out = _segment_lengths(p)
    shoulders = 0.5 * (p[:, KEY_INDEX["right_upper_arm"]] + p[:, KEY_INDEX["left_upper_arm"]])
    out["neck"] = float(np.median(np.linalg.norm(p[:, KEY_INDEX["head"]] - shoulders, axis=-1)))
    return out


def segments_scale(p: np.ndarray, sim: SimHumanoid) -> float:
    """One scale for the whole body: the least-squares fit of the capture's segment lengths
    (median over the frames, so any pose) to the sim's, s = sum w l_sim l_src / sum w l_src^2."""
    src, ref = _scale_segments(p), _scale_segments(sim.rest_keypoints[None])
    num = sum(w * src[k] * ref[k] for k, w in _SCALE_WEIGHTS.items())
    den = sum(w * src[k] ** 2 for k, w in _SCALE_WEIGHTS.items())
    return float(num / den)


def rest_scale(rest: np.ndarray, sim: SimHumanoid) -> float:
    """One scale for the whole body: the least-squares similarity (rotation, translation and
    scale; Umeyama) of the capture's rest-pose keypoints onto the sim's T-pose keypoints,
    every mapped body but the pelvis (the exporters' root joints sit where they like)."""
    keep = [i for b, i in KEY_INDEX.items() if b != "pelvis"]
    x, y = rest[keep] - rest[keep].mean(axis=0), sim.rest_keypoints[keep] - sim.rest_keypoints[keep].mean(axis=0)
    u, sv, vt = np.linalg.svd(y.T @ x)
    sign = np.ones(3)
    sign[-1] = np.sign(np.linalg.det(u @ vt)) or 1.0
    return float((sv * sign).sum() / (x ** 2).sum())


# The segments of the per-chain scale (RetargetConfig.body_scale = "chains"), root outward:
# (name, from point, to point). Points are keypoints or the midpoints "hips" (of the two
# thigh keypoints) and "shoulders" (of the two upper arms): anatomical points the capture
# and the sim share, whatever spine and collar joints an exporter puts between them. A
# point is rebuilt once its "from" point is (the order below); the midpoints of rebuilt
# points are rebuilt midpoints.
CHAIN_SEGMENTS = (
    ("right_hip", "pelvis", "right_thigh"), ("left_hip", "pelvis", "left_thigh"),          # the pelvis
    ("right_thigh", "right_thigh", "right_shin"), ("right_shin", "right_shin", "right_foot"),  # each leg
    ("left_thigh", "left_thigh", "left_shin"), ("left_shin", "left_shin", "left_foot"),
    ("spine", "hips", "torso"), ("trunk", "hips", "shoulders"),                               # the trunk
    ("neck", "shoulders", "head"),                                                          # neck / head
    ("right_shoulder", "shoulders", "right_upper_arm"), ("left_shoulder", "shoulders", "left_upper_arm"),
    ("right_upper_arm", "right_upper_arm", "right_lower_arm"), ("right_forearm", "right_lower_arm", "right_hand"),
    ("left_upper_arm", "left_upper_arm", "left_lower_arm"), ("left_forearm", "left_lower_arm", "left_hand"),
)
_MIDPOINTS = {"hips": ("right_thigh", "left_thigh"), "shoulders": ("right_upper_arm", "left_upper_arm")}


def _point(p: np.ndarray, name: str) -> np.ndarray:
    """A keypoint or one of the midpoints, from (..., 15, 3) keypoints."""
    if name in _MIDPOINTS:
        a, b = _MIDPOINTS[name]
        return 0.5 * (p[..., KEY_INDEX[a], :] + p[..., KEY_INDEX[b], :])
    return p[..., KEY_INDEX[name], :]


def chain_lengths(p: np.ndarray) -> dict:
    """Each CHAIN_SEGMENTS segment's length, median over the frames of (N, 15, 3) keypoints."""
    return {name: float(np.median(np.linalg.norm(_point(p, b) - _point(p, a), axis=-1)))
            for name, a, b in CHAIN_SEGMENTS}


def chain_scaled(p: np.ndarray, root: np.ndarray, ratio: dict) -> np.ndarray:
    """The capture scaled per segment: the root (pelvis keypoint) put at ``root`` (N, 3), then
    each segment's far point at its near point's new place plus the capture's own vector
    times that segment's ``ratio`` (sim length / capture length). The chains stay connected
    (every point hangs off a rebuilt one) and each segment's direction is the capture's."""
    placed = {"pelvis": root}
    for name, a, b in CHAIN_SEGMENTS:   # root outward: every near point is placed already
        if a not in placed:             # a midpoint of two placed keypoints ("hips")
            placed[a] = 0.5 * (placed[_MIDPOINTS[a][0]] + placed[_MIDPOINTS[a][1]])
        placed[b] = placed[a] + ratio[name] * (_point(p, b) - _point(p, a))
    return np.stack([placed[body] for body in KEY_INDEX], axis=1)


# The root's chain: the pelvis (to each hip joint) and both legs keep the root path's scale,
# the legs' own ratio (sim leg length / the capture's), as one chain. Each leg segment at its
# own ratio slides a planted foot: the foot's place then depends on the thigh's and the
# shin's angles, which turn through a stance (foot skating 0.061 -> 0.100 cm/frame on the
# real CMU walk, docs/results/2026-12-24-mocap-real.md, seventh pass).
ROOT_CHAIN = ("right_hip", "left_hip", "right_thigh", "right_shin", "left_thigh", "left_shin")


def chain_ratios(src: Source, p: np.ndarray, sim: SimHumanoid, root_scale: float) -> dict:
    """Each segment's scale: ``root_scale`` on the root's chain (ROOT_CHAIN), elsewhere the
    segment's sim length over the capture's, the capture's from its rest pose (BVH; all
    rotations zero) where it has one, else the median over the frames (markers)."""
    sim_len = chain_lengths(sim.rest_keypoints[None])
    src_len = chain_lengths(src.rest[None] if src.rest is not None else p)
    bad = [k for k, v in src_len.items() if k not in ROOT_CHAIN and not v > 1e-6]
    if bad:
        raise ValueError(f"capture segments of no length: {', '.join(bad)} (points mapped onto one joint)")
    return {k: root_scale if k in ROOT_CHAIN else sim_len[k] / src_len[k] for k in sim_len}


def body_scale(src: Source, p: np.ndarray, sim: SimHumanoid, how: str, s_leg: float, s_height: float) -> float:
    """The one uniform scale of the capture, for the targets and the measure alike (see
    RetargetConfig.body_scale); "chains" scales each segment on its own about a root path
    scaled by the legs (``chain_scaled``), so its uniform scale is the legs'."""
    if how in ("legs", "chains"):
        return s_leg
    if how == "height":
        return s_height
    if how == "segments" or (how == "rest" and src.rest is None):
        return segments_scale(p, sim)
    if how == "rest":
        return rest_scale(src.rest, sim)
    raise ValueError(f"unknown body scale {how!r} (legs, chains, height, segments, rest)")


def _scaled_capture(src: Source, sim: SimHumanoid, cfg: RetargetConfig, scale: float):
    """The capture's keypoints (pelvis from the hips), its flat-foot ankle levels, floor and
    anchor for one uniform ``scale``, and the capture scaled with it (N, 15, 3)."""
    p = src.pos
    if cfg.pelvis_from_hips:
        p = p.copy()
        p[:, KEY_INDEX["pelvis"]] = pelvis_from_hips(p, src.rot[:, ROT_INDEX["pelvis"]], sim, scale)
    # Source floor: a flat foot's ankle (its lowest level in the clip) sits at the sim's ankle
    # height scaled back to the source, so captures need not have their floor at z = 0.
    flat = np.array([np.percentile(p[:, KEY_INDEX[b], 2], 5) for b in FEET])
    floor = float(flat.mean() - sim.ankle_height / scale)
    anchor = np.array([*p[:, KEY_INDEX["pelvis"], :2].mean(axis=0), floor])
    return p, flat, floor, anchor, scale * (p - anchor) + anchor * [1, 1, 0]


def build_targets(src: Source, sim: SimHumanoid, cfg: RetargetConfig) -> Targets:
    n = len(src.pos)
    s_leg = sim.leg_length / _leg_length(src.pos)
    p_leg, *_, raw_leg = _scaled_capture(src, sim, cfg, s_leg)
    # Height = leg + trunk (ankle to neck base), the part of the stature joint centres span.
    s_height = (sim.leg_length + sim.trunk_length) / (_leg_length(p_leg) + _trunk_length(p_leg))
    # The one uniform scale of the capture, for the targets and the error against the capture alike
    s = body_scale(src, p_leg, sim, cfg.body_scale, s_leg, s_height)
    p, flat, floor, anchor, scaled = _scaled_capture(src, sim, cfg, s)
    ratios = None
    if cfg.body_scale == "chains":   # trunk, neck and arms segment by segment to the sim's lengths
        try:
            ratios = chain_ratios(src, p, sim, s)
        except ValueError as exc:
            raise RetargetError(f"clip {src.clip!r}: {exc}") from None
        scaled = chain_scaled(p, scaled[:, KEY_INDEX["pelvis"]], ratios)

    T = np.zeros_like(p)
    R = src.rot
    T[:, KEY_INDEX["pelvis"]] = s * (p[:, KEY_INDEX["pelvis"]] - anchor) + anchor * [1, 1, 0]
    for body, (parent, how) in CHAIN.items():   # parents come first in CHAIN's order
        i, k = KEY_INDEX[body], KEY_INDEX[parent]
        if how == "rigid":
            T[:, i] = T[:, k] + R[:, ROT_INDEX[parent]] @ sim.offset[body]
        else:
            T[:, i] = T[:, k] + np.linalg.norm(sim.offset[body]) * unit(p[:, i] - p[:, k])

    # Arms: the sim's proportions are not the subject's, so bone directions alone put the
    # elbows and hands where the subject's are not; pull them part way to the scaled
    # capture (the shoulders stay rigid on the torso; the IK finds the reachable compromise).
    if cfg.arm_capture_blend > 0:
        for body in ARM_BODIES:
            i = KEY_INDEX[body]
            T[:, i] += cfg.arm_capture_blend * (scaled[:, i] - T[:, i])
    if cfg.knee_capture_blend > 0:
        for body in LEG_BODIES:
            i = KEY_INDEX[body]
            T[:, i] += cfg.knee_capture_blend * (scaled[:, i] - T[:, i])

    for body in cfg.capture_position_cost:   # tracked at the scaled capture itself
        T[:, KEY_INDEX[body]] = scaled[:, KEY_INDEX[body]]

    if cfg.reach_margin > 0:
        for side in ("right", "left"):
            _within_reach(T, sim, f"{side}_upper_arm", f"{side}_lower_arm", f"{side}_hand", cfg.reach_margin)

    if cfg.foot_capture_blend > 0:   # across the floor only: the height is mapped below
        for body in FEET:
            i = KEY_INDEX[body]
            T[:, i, :2] += cfg.foot_capture_blend * (scaled[:, i, :2] - T[:, i, :2])

    # Feet: a flat source foot is a flat sim foot on the floor; contact = low and slow.
    contact = np.zeros((n, 2), bool)
    for f, b in enumerate(FEET):
        z = p[:, KEY_INDEX[b], 2]
        T[:, KEY_INDEX[b], 2] = sim.ankle_height + s * (z - flat[f])
        speed = np.linalg.norm(np.gradient(p[:, KEY_INDEX[b], :2], 1.0 / src.fps, axis=0), axis=-1)
        contact[:, f] = (z - flat[f] < cfg.contact_height) & (speed < cfg.contact_speed)

    hand = KEY_INDEX["right_hand"]
    R_hand = R[:, ROT_INDEX["right_hand"]]
    if src.paddle is None:   # BVH: the hand carries the sim paddle at the sim grip
        paddle_pos = T[:, hand] + R_hand @ sim.paddle_pos
        paddle_rot = R_hand @ sim.paddle_rot
    else:                    # markers: the source grip, scaled like the arm
        arm = np.linalg.norm(sim.offset["right_lower_arm"]) + np.linalg.norm(sim.offset["right_hand"])
        shoulder, elbow = p[:, KEY_INDEX["right_upper_arm"]], p[:, KEY_INDEX["right_lower_arm"]]
        src_arm = np.linalg.norm(p[:, hand] - elbow, axis=-1) + np.linalg.norm(elbow - shoulder, axis=-1)
        s_arm = arm / float(np.median(src_arm))
        paddle_pos = T[:, hand] + s_arm * (src.paddle[0] - p[:, hand])
        paddle_rot = src.paddle[1]
    # The capture as the sim should follow it ("error against the capture"): the same
    # uniform scale (the one chosen, whatever it is) and anchor as the root path, so the pelvis sits on its target and every
    # difference in proportions (a short trunk, long arms) shows as error, not as scale.
    raw = scaled
    scale = {"leg": s_leg, "height": s_height, "body": s, "body_scale": cfg.body_scale,
             "proportions": proportions(p, sim, s),
             "anchor_xy": anchor[:2].tolist(), "source_floor_z": floor, "subject_height_m": humanoid.HEIGHT / s_height}
    if ratios is not None:   # each segment's scale as a multiple of the legs' (1: the legs' own)
        scale["chain_ratios"] = {k: round(v / s_leg, 4) for k, v in ratios.items()}
    # the same motion against the leg-scaled capture too, when another scale was chosen (a check)
    return Targets(T, R.copy(), paddle_pos, paddle_rot, raw, contact, scale, src.fps,
                   raw_leg if (s != s_leg or ratios is not None) else None)
