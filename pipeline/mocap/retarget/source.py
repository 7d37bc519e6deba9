"""Source keypoints: a mocap clip (BVH joints or C3D markers) mapped onto the sim bodies.

A map (``maps``) gives, for 15 sim bodies, the source point of the body origin (the
joint centre that moves it) and, for pelvis, torso, head, hands and feet, an
orientation. BVH orientations are the source joints' world rotations times a rest
calibration (the sim posed like the source's rest pose, a T-pose, facing found from the
hips); marker orientations are frames built from markers, the paddle hand's from the
PAD_* markers. Markers are gap-bridged and low-passed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, filtfilt

from data_schemas import base
from pipeline.mocap.retarget import clusters, maps
from pipeline.mocap.retarget.config import RetargetConfig, RetargetError
from pipeline.mocap.retarget.maps import KEY_BODIES, ROT_BODIES, ROT_INDEX, MapError
from pipeline.mocap.retarget.rotations import min_rotation, quat_to_matrix, unit
from pipeline.mocap.retarget.sim_humanoid import SimHumanoid


@dataclass
class Source:
    """Mapped source motion, source units already SI, z up."""

    clip: str
    fps: float
    pos: np.ndarray            # (N, 15, 3) keypoints, KEY_BODIES order
    rot: np.ndarray            # (N, 7, 3, 3) sim-body orientations, ROT_BODIES order
    paddle: tuple | None       # C3D only: (centre (N, 3), frame (N, 3, 3)) in site axes
    map_name: str
    filled_frames: int = 0     # frames with some keypoint interpolated over a marker gap
    joints: dict | None = None  # bvh: {"pos"|"rot": {sim body: source joint}} as mapped
    gaps: dict | None = None    # c3d: {marker: frames missing} for the markers the map uses
    rest: np.ndarray | None = None  # bvh: (15, 3) keypoints in the skeleton's rest pose (all rotations zero)


def _rest_positions(meta: dict, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """Rest-pose (all rotations zero) joint positions, root at the origin, from the clip."""
    parents = meta["parents"]
    if "joint_offsets" in meta and len(meta["joint_offsets"]) == len(parents):
        offsets = np.asarray(meta["joint_offsets"], float)
    else:   # offset in the parent frame is constant: R_parent^T (p_child - p_parent)
        offsets = np.zeros((len(parents), 3))
        for j, p in enumerate(parents):
            if p >= 0:
                rel = pos[:, j] - pos[:, p]
                offsets[j] = np.median(np.einsum("nji,nj->ni", quat_to_matrix(quat[:, p]), rel), axis=0)
    rest = np.zeros_like(offsets)
    for j, p in enumerate(parents):
        rest[j] = 0.0 if p < 0 else rest[p] + offsets[j]
    return rest


def _neck_with_a_bone(parents: list[int], rest: np.ndarray, neck: int, head: int) -> int:
    """The sim head's origin is the neck's base above the shoulders. A neck joint that sits
    on the chest (CMU's conversion: 'Neck' at 'Spine1', no bone of its own) is not that
    point: take the next joint up the chain towards the head joint."""
    if neck == head or np.linalg.norm(rest[neck] - rest[parents[neck]]) > 1e-4 or parents[neck] < 0:
        return neck
    chain, j = [], head
    while j >= 0 and j != neck:
        chain.append(j)
        j = parents[j]
    return chain[-1] if j == neck and chain else neck


def _rest_trunk(rest: np.ndarray, jp: dict) -> np.ndarray:
    """Unit direction from the hip joints' midpoint to the shoulders' in the rest pose. The
    sim's shoulders stand straight above its hips at its zero pose; a source's need not
    (the CMU conversion's lean back, its hips in front of its spine), and a chest
    calibrated as upright there leans the sim that much forward whenever the subject
    stands straight."""
    hips = 0.5 * (rest[jp["left_thigh"]] + rest[jp["right_thigh"]])
    shoulders = 0.5 * (rest[jp["left_upper_arm"]] + rest[jp["right_upper_arm"]])
    return unit(shoulders - hips)


def source_from_bvh(clip: base.Artifact, doc: dict, sim: SimHumanoid) -> Source:
    meta, arr = clip.meta, clip.arrays
    names = maps.renamed(doc, list(meta["joint_names"]))
    pos = arr["joint_positions"].astype(np.float64)
    quat = arr["joint_rotations"].astype(np.float64)
    if not (np.isfinite(pos).all() and np.isfinite(quat).all()):
        raise RetargetError(f"clip {meta['clip']!r}: non-finite joint positions or rotations")
    jp = {b: maps.resolve_joint(doc, b, "pos", names) for b in KEY_BODIES}
    jr = {b: maps.resolve_joint(doc, b, "rot", names) for b in ROT_BODIES}
    rest = _rest_positions(meta, pos, quat)
    jp["head"] = _neck_with_a_bone(meta["parents"], rest, jp["head"], jr["head"])
    # Facing of the rest pose from the hip joints (left hip - right hip = the left axis).
    left = rest[jp["left_thigh"]] - rest[jp["right_thigh"]]
    left[2] = 0.0
    if np.linalg.norm(left) < 1e-6:
        raise RetargetError(f"clip {meta['clip']!r}: rest pose hips coincide, cannot find the facing")
    left = left / np.linalg.norm(left)
    facing = np.stack([np.cross(left, [0, 0, 1.0]), left, [0, 0, 1.0]], axis=-1)
    calib = {}
    for b in ROT_BODIES:
        R = facing @ sim.tpose_rot[b]
        if b.endswith("_hand"):   # rest arm not straight out (A-pose): turn the T-pose arm onto it
            side = b.split("_")[0]
            arm = unit(rest[jp[f"{side}_hand"]] - rest[jp[f"{side}_upper_arm"]])
            out = facing @ np.array([0.0, -1.0 if side == "right" else 1.0, 0.0])
            R = min_rotation(out, arm) @ R
        elif b == "torso":   # rest trunk not upright on the hips: the sim's chest leans with it
            R = min_rotation(np.array([0.0, 0.0, 1.0]), _rest_trunk(rest, jp)) @ R
        calib[b] = R
    rot = np.stack([quat_to_matrix(quat[:, jr[b]]) @ calib[b] for b in ROT_BODIES], axis=1)
    joints = {"pos": {b: meta["joint_names"][jp[b]] for b in KEY_BODIES},
              "rot": {b: meta["joint_names"][jr[b]] for b in ROT_BODIES}}
    return Source(meta["clip"], float(meta["fps"]), pos[:, [jp[b] for b in KEY_BODIES]], rot, None, doc["name"],
                  joints=joints, rest=rest[[jp[b] for b in KEY_BODIES]])


def _fill_nan(x: np.ndarray) -> np.ndarray:
    """Linear interpolation over NaN runs along axis 0 (edges held); columns independent."""
    x = x.copy()
    flat = x.reshape(len(x), -1)
    t = np.arange(len(x))
    for c in range(flat.shape[1]):
        ok = np.isfinite(flat[:, c])
        if ok.any() and not ok.all():
            flat[:, c] = np.interp(t, t[ok], flat[ok, c])
    return x


def source_from_c3d(clip: base.Artifact, doc: dict, sim: SimHumanoid, cutoff_hz: float = 0.0,
                    static: base.Artifact | None = None) -> Source:
    """``static``: a static calibration trial (a mocap_clip of the same marker set) for the
    CAST clusters' landmarks (clusters.rebuild_landmarks)."""
    meta = clip.meta
    pts = clip.arrays["marker_positions"].astype(np.float64)
    names = maps.renamed(doc, list(meta["marker_names"]))
    finite = np.isfinite(pts).all(axis=-1)
    if not finite.any():
        raise RetargetError(f"clip {meta['clip']!r}: every marker sample is NaN")
    empty = [n for n, ok in zip(names, finite.any(axis=0)) if not ok]
    m = {n: pts[:, i] for i, n in enumerate(names) if n not in empty}
    # CAST clusters first, on the raw samples: a landmark seen only in a static stretch is
    # then placed by its segment's cluster, not held or interpolated over the trial.
    static_m = None
    if static is not None:
        spts = static.arrays["marker_positions"].astype(np.float64)
        static_m = {n: spts[:, i] for i, n in enumerate(maps.renamed(doc, list(static.meta["marker_names"])))}
    m, cluster_notes, found = clusters.rebuild_landmarks(m, static_m)
    if static is not None and any("static" in note for note in cluster_notes):
        cluster_notes.append(f"static trial {static.meta['clip']}")
    finite = np.stack([np.isfinite(m[key]).all(axis=-1) if (key := n.split(":")[-1].upper()) in m else finite[:, i]
                       for i, n in enumerate(names)], axis=1)
    try:
        filled_m, notes = maps.complete_markers(_fill_markers(m, float(meta["fps"]), cutoff_hz))
        pos_d, rot_d, paddle = maps.marker_keypoints(doc, filled_m)
    except MapError as exc:
        extra = f" (all-NaN markers: {', '.join(empty)})" if empty else ""
        for key, members in found.items():   # the clusters that would have carried a missing landmark
            side, segment = key.split(" ")
            lost = [f"{side}{lm}" for lm in clusters.LANDMARKS[segment] if f"{side}{lm}" in str(exc)]
            if lost:
                extra += (f"; the {key.replace('_', ' ')} cluster ({'/'.join(members)}) places "
                          f"{', '.join(lost)} only once seen with it")
        raise RetargetError(f"clip {meta['clip']!r}: {exc}{extra}") from None
    notes = cluster_notes + notes
    # gaps of the markers the map reads only: unlabelled or unused markers are not this clip's gaps
    used_names = maps.markers_used(doc)
    for note in notes:   # a rebuilt marker's gaps are those of the markers it came from
        used_names |= {tok for tok in note.replace("=", " ").replace("/", " ").split() if tok.isupper()}
    used = [i for i, n in enumerate(names) if n.split(":")[-1].upper() in used_names]
    filled = int((~finite[:, used]).any(axis=1).sum()) if used else 0
    gaps = {names[i]: int((~finite[:, i]).sum()) for i in used if not finite[:, i].all()}
    pos = np.stack([pos_d[b] for b in KEY_BODIES], axis=1)
    rot = np.stack([rot_d[b] for b in ROT_BODIES], axis=1)
    if paddle is not None:
        # The wrist markers ride on the forearm, so they miss the hand's own twist; the
        # paddle is rigid in the hand: take the hand orientation from it (sim grip).
        rot[:, ROT_INDEX["right_hand"]] = paddle[1] @ sim.paddle_rot.T
    name = doc["name"] + (f" ({'; '.join(notes)})" if notes else "")
    return Source(meta["clip"], float(meta["fps"]), pos, rot, paddle, name, filled, gaps=gaps)


def _fill_markers(m: dict, fps: float, cutoff_hz: float) -> dict:
    """Bridge the gaps the ingest left open (linearly, so every frame has targets), then
    low-pass: marker noise would otherwise reach the joints amplified (acceleration ~ noise * fps^2)."""
    out = {k: _fill_nan(v) for k, v in m.items()}
    n = len(next(iter(out.values())))
    if cutoff_hz > 0 and cutoff_hz < 0.5 * fps and n > 30:
        b, a = butter(4, cutoff_hz / (0.5 * fps))
        out = {k: filtfilt(b, a, v, axis=0) for k, v in out.items()}
    return out


def map_source(clip: base.Artifact, sim: SimHumanoid, user_map: dict | None = None,
               cfg: RetargetConfig | None = None, static: base.Artifact | None = None) -> Source:
    meta = clip.meta
    fmt = meta["source_format"]
    names = meta["joint_names"] if fmt == "bvh" else meta["marker_names"]
    try:
        if fmt == "bvh" and not user_map:
            rest = _rest_positions(meta, clip.arrays["joint_positions"].astype(np.float64),
                                   clip.arrays["joint_rotations"].astype(np.float64))
            doc = maps.pick_map(list(names), fmt, list(meta["parents"]), rest)
        else:
            doc = user_map or maps.pick_map(list(names), fmt)
        want = "joints" if fmt == "bvh" else "markers"
        if doc["kind"] != want:
            raise RetargetError(f"clip {meta['clip']!r}: a {fmt} clip needs a '{want}' map, "
                                f"map {doc.get('name', '?')!r} is '{doc['kind']}'")
        if fmt == "bvh":
            return source_from_bvh(clip, doc, sim)
        return source_from_c3d(clip, doc, sim, (cfg or RetargetConfig()).marker_cutoff_hz, static)
    except MapError as exc:
        raise RetargetError(f"clip {meta['clip']!r}: {exc}") from None
