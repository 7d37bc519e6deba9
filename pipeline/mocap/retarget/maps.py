"""Source skeleton / marker set -> sim humanoid maps for retargeting.

A map says, for each sim body the retargeter tracks (``KEY_BODIES``), where its
keypoint (the body origin = the joint centre that moves it) comes from in the
source, and for ``ROT_BODIES`` where its orientation comes from.

Joint maps (BVH)::

    {"name": "vicon", "kind": "joints",
     "pos": {"pelvis": "Hips", "torso": "Spine", ...},      # sim body -> source joint
     "rot": {"pelvis": "Hips", "torso": "Spine1", ...}}     # sim body -> source joint

Joint names may carry a prefix (``"prefix": "mixamorig:"``) and each entry may be a
list of candidate names (the first one present in the clip is used).

Marker maps (C3D): each keypoint is a weighted mean of markers plus an offset in a
segment frame built from markers, in units of the pelvis width (ASIS distance), so
the offsets scale with the subject. See ``PLUG_IN_GAIT`` and ``marker_keypoints``.
A user map is a JSON file of the same shape as one of these dicts, or a built-in one
with changes: ``{"base": "plug_in_gait", "rename": {"LASI": "Sub1:L_ASIS", ...}}``
(``rename``: map name -> the clip's name, for markers or joints) or
``{"base": "vicon", "prefix": "Subject1:"}``; keys given replace the base's.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.mocap.retarget.rotations import unit

# Sim bodies whose origins are tracked as keypoints, and those given orientations.
KEY_BODIES = (
    "pelvis", "torso", "head",
    "right_upper_arm", "right_lower_arm", "right_hand",
    "left_upper_arm", "left_lower_arm", "left_hand",
    "right_thigh", "right_shin", "right_foot",
    "left_thigh", "left_shin", "left_foot",
)
ROT_BODIES = ("pelvis", "torso", "head", "right_hand", "left_hand", "right_foot", "left_foot")
# Positions of each body in the keypoint (N, 15, 3) and orientation (N, 7, 3, 3) arrays.
KEY_INDEX = {b: i for i, b in enumerate(KEY_BODIES)}
ROT_INDEX = {b: i for i, b in enumerate(ROT_BODIES)}


def _vicon_names(prefix: str = "") -> dict:
    pos = {"pelvis": "Hips", "torso": "Spine", "head": "Neck"}
    rot = {"pelvis": "Hips", "torso": ["Spine2", "Spine1"], "head": "Head"}
    for side, S in (("right", "Right"), ("left", "Left")):
        pos.update({f"{side}_upper_arm": f"{S}Arm", f"{side}_lower_arm": f"{S}ForeArm",
                    f"{side}_hand": f"{S}Hand", f"{side}_thigh": f"{S}UpLeg",
                    f"{side}_shin": f"{S}Leg", f"{side}_foot": f"{S}Foot"})
        rot.update({f"{side}_hand": f"{S}Hand", f"{side}_foot": f"{S}Foot"})
    return {"pos": pos, "rot": rot, "prefix": prefix}


# Vicon Blade / Shogun (and the synthetic fixtures) name joints like this.
VICON = {"name": "vicon", "kind": "joints", **_vicon_names()}
# Mixamo: the same names behind a "mixamorig:" prefix, with Spine, Spine1, Spine2.
MIXAMO = {"name": "mixamo", "kind": "joints", **_vicon_names("mixamorig:")}
# CMU conversions: cgspeed's BVH names (LowerBack/Spine/Spine1, LHipJoint...) and the
# original ASF names (lowerback, thorax, lhumerus...) as fallbacks.
CMU = {
    "name": "cmu", "kind": "joints", "prefix": "",
    "pos": {"pelvis": ["Hips", "root"], "torso": ["Spine", "upperback"], "head": ["Neck", "lowerneck"],
            "right_upper_arm": ["RightArm", "rhumerus"], "right_lower_arm": ["RightForeArm", "rradius"],
            "right_hand": ["RightHand", "rwrist"], "left_upper_arm": ["LeftArm", "lhumerus"],
            "left_lower_arm": ["LeftForeArm", "lradius"], "left_hand": ["LeftHand", "lwrist"],
            "right_thigh": ["RightUpLeg", "rfemur"], "right_shin": ["RightLeg", "rtibia"],
            "right_foot": ["RightFoot", "rfoot"], "left_thigh": ["LeftUpLeg", "lfemur"],
            "left_shin": ["LeftLeg", "ltibia"], "left_foot": ["LeftFoot", "lfoot"]},
    "rot": {"pelvis": ["Hips", "root"], "torso": ["Spine1", "thorax"], "head": ["Head", "head"],
            "right_hand": ["RightHand", "rwrist"], "left_hand": ["LeftHand", "lwrist"],
            "right_foot": ["RightFoot", "rfoot"], "left_foot": ["LeftFoot", "lfoot"]},
}

# Plug-in-Gait markers. Keypoint = sum(w * marker) + offset (pelvis-width units) in
# the named segment frame (see marker_frames). Offsets follow the Plug-in-Gait marker
# placement (e.g. the shoulder joint centre sits below the acromion marker, the knee
# and ankle joint centres medial of the epicondyle / malleolus markers; the hip joint
# centre from the pelvis, Harrington-like ratios of the ASIS distance).
PLUG_IN_GAIT = {
    "name": "plug_in_gait", "kind": "markers",
    "pos": {
        "pelvis": {"markers": {"LASI": 0.25, "RASI": 0.25, "LPSI": 0.25, "RPSI": 0.25},
                   "frame": "pelvis", "offset": [0.036, 0.0, -0.107]},
        "right_thigh": {"markers": {"LASI": 0.25, "RASI": 0.25, "LPSI": 0.25, "RPSI": 0.25},
                        "frame": "pelvis", "offset": [0.036, -0.357, -0.321]},
        "left_thigh": {"markers": {"LASI": 0.25, "RASI": 0.25, "LPSI": 0.25, "RPSI": 0.25},
                       "frame": "pelvis", "offset": [0.036, 0.357, -0.321]},
        "torso": {"markers": {"T10": 1.0}, "frame": "spine", "offset": [0.5, 0.0, -0.357]},
        "head": {"markers": {"C7": 0.5, "CLAV": 0.5}, "frame": "torso", "offset": [-0.018, 0.0, 0.125]},
        "right_upper_arm": {"markers": {"RSHO": 1.0}, "frame": "torso", "offset": [0.0, 0.0, -0.179]},
        "left_upper_arm": {"markers": {"LSHO": 1.0}, "frame": "torso", "offset": [0.0, 0.0, -0.179]},
        "right_lower_arm": {"markers": {"RELB": 1.0}, "frame": "right_upper_arm", "offset": [0.107, -0.107, 0.0]},
        "left_lower_arm": {"markers": {"LELB": 1.0}, "frame": "left_upper_arm", "offset": [0.107, 0.107, 0.0]},
        "right_hand": {"markers": {"RWRA": 0.5, "RWRB": 0.5}},
        "left_hand": {"markers": {"LWRA": 0.5, "LWRB": 0.5}},
        "right_shin": {"markers": {"RKNE": 1.0}, "frame": "right_knee", "offset": [0.0, 0.25, 0.0]},
        "left_shin": {"markers": {"LKNE": 1.0}, "frame": "left_knee", "offset": [0.0, -0.25, 0.0]},
        "right_foot": {"markers": {"RANK": 1.0}, "frame": "right_knee", "offset": [0.0, 0.179, 0.0]},
        "left_foot": {"markers": {"LANK": 1.0}, "frame": "left_knee", "offset": [0.0, -0.179, 0.0]},
    },
    # Orientation frames are built from markers so that they equal the sim body
    # frames at the sim's zero pose (x forward, y left, z up).
    "rot": {b: b for b in ROT_BODIES},
    # Paddle: centre = mean of the four rim markers, axes from tip/bottom and left/right rim.
    "paddle": {"centre": {"PAD_LEFT": 0.25, "PAD_RIGHT": 0.25, "PAD_TOP": 0.25, "PAD_BOT": 0.25},
               "tip": "PAD_TOP", "bottom": "PAD_BOT",
               "left": "PAD_LEFT", "right": "PAD_RIGHT"},
}

BUILTIN_MAPS = {m["name"]: m for m in (VICON, MIXAMO, CMU, PLUG_IN_GAIT)}

# Markers each orientation / helper frame needs (checked before use).
FRAME_MARKERS = {
    "pelvis": ("LASI", "RASI", "LPSI", "RPSI"),
    "torso": ("C7", "T10", "CLAV", "STRN"),
    "spine": ("LASI", "RASI", "LPSI", "RPSI", "C7", "T10", "CLAV", "STRN"),
    "head": ("LFHD", "RFHD", "LBHD", "RBHD"),
    "right_hand": ("RWRA", "RWRB", "RFIN"), "left_hand": ("LWRA", "LWRB", "LFIN"),
    "right_foot": ("RHEE", "RTOE"), "left_foot": ("LHEE", "LTOE"),
    "right_forearm": ("RELB", "RWRA", "RWRB"), "left_forearm": ("LELB", "LWRA", "LWRB"),
    "right_upper_arm": ("RSHO", "RELB", "RWRA", "RWRB"), "left_upper_arm": ("LSHO", "LELB", "LWRA", "LWRB"),
    "right_knee": ("LASI", "RASI", "LPSI", "RPSI", "RKNE", "RANK"),
    "left_knee": ("LASI", "RASI", "LPSI", "RPSI", "LKNE", "LANK"),
}


class MapError(ValueError):
    """A map that does not fit the clip (missing joint or marker) or is malformed."""


def load_map(path: str | Path) -> dict:
    """Read a user map (JSON), fill it in from its ``base`` map, and check its shape."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise MapError(f"{path}: cannot read map ({exc})") from None
    if isinstance(doc, dict) and "base" in doc:
        if doc["base"] not in BUILTIN_MAPS:
            raise MapError(f"{path}: unknown base map {doc['base']!r}; known: {', '.join(BUILTIN_MAPS)}")
        doc = {**json.loads(json.dumps(BUILTIN_MAPS[doc["base"]])), "name": path.stem, **doc}
    check_map(doc, str(path))
    return doc


def load_maps(specs: list[str]) -> list[tuple[str, dict]]:
    """User maps for ``--map``: each ``FILE`` (every clip) or ``PATTERN=FILE`` (the clips whose
    name or source file matches the glob PATTERN); the first that matches a clip wins."""
    out = []
    for spec in specs:
        pattern, sep, file = spec.partition("=")
        if not sep:
            pattern, file = "*", spec
        if not pattern or not file:
            raise MapError(f"--map {spec!r}: expected FILE or PATTERN=FILE")
        out.append((pattern, load_map(file)))
    return out


def map_for(user_maps: list[tuple[str, dict]] | dict | None, clip_name: str, source_files: list[str]) -> dict | None:
    """The user map for one clip: the first whose pattern matches its name or a source file."""
    from fnmatch import fnmatch

    if not user_maps or isinstance(user_maps, dict):
        return user_maps or None
    for pattern, doc in user_maps:
        if fnmatch(clip_name, pattern) or any(fnmatch(Path(f).name, pattern) for f in source_files):
            return doc
    return None


def renamed(doc: dict, names: list[str]) -> list[str]:
    """The clip's names as the map calls them (its ``rename``: map name -> clip name, undone)."""
    back = {clip_name: map_name for map_name, clip_name in doc.get("rename", {}).items()}
    return [back.get(n, n) for n in names]


def check_map(doc: dict, where: str = "map") -> None:
    if not isinstance(doc, dict) or doc.get("kind") not in ("joints", "markers"):
        raise MapError(f"{where}: kind must be 'joints' or 'markers'")
    if not isinstance(doc.get("rename", {}), dict):
        raise MapError(f"{where}: 'rename' must be an object (map name -> clip name)")
    for key, needed in (("pos", KEY_BODIES), ("rot", ROT_BODIES)):
        table = doc.get(key)
        if not isinstance(table, dict):
            raise MapError(f"{where}: '{key}' must be an object (sim body -> source)")
        missing = [b for b in needed if b not in table]
        if missing:
            raise MapError(f"{where}: '{key}' has no entry for sim bod{'y' if len(missing) == 1 else 'ies'} "
                           f"{', '.join(missing)}")
        unknown = sorted(set(table) - set(needed))
        if unknown:
            raise MapError(f"{where}: '{key}' names unknown sim bodies {unknown}; known: {', '.join(needed)}")


def resolve_joint(doc: dict, body: str, kind: str, names: list[str]) -> int:
    """Index in ``names`` of the source joint that feeds ``body`` ('pos' or 'rot')."""
    entry = doc[kind][body]
    candidates = [entry] if isinstance(entry, str) else list(entry)
    prefix = doc.get("prefix", "")
    for cand in candidates:
        for name in (prefix + cand, cand):
            if name in names:
                return names.index(name)
    raise MapError(f"map {doc.get('name', '?')!r}: {kind} of sim body {body!r} needs source joint "
                   f"{' or '.join(repr(prefix + c) for c in candidates)}, which the clip does not have")


# sim body -> canonical joint (pipeline.mocap.skeleton_maps) for positions and orientations
_CANON_POS = {"pelvis": "hips", "torso": "spine", "head": "neck",
              **{f"{side}_{body}": f"{s}_{canon}" for side, s in (("right", "r"), ("left", "l"))
                 for body, canon in (("upper_arm", "upper_arm"), ("lower_arm", "forearm"), ("hand", "hand"),
                                     ("thigh", "thigh"), ("shin", "shin"), ("foot", "foot"))}}
_CANON_ROT = {"pelvis": "hips", "torso": "chest", "head": "head", "right_hand": "r_hand", "left_hand": "l_hand",
              "right_foot": "r_foot", "left_foot": "l_foot"}


def auto_joint_map(names: list[str], parents: list[int], rest: np.ndarray) -> dict:
    """A joint map for any humanoid skeleton: canonical joints by name aliases (Vicon, CMU,
    Mixamo, HumanIK, SMPL, Xsens, OptiTrack, Kinect ...), the gaps from the topology
    (``skeleton_maps.auto_joints``). Its ``name`` says how it was found; ``joints`` lists
    sim body -> source joint for the artifact and the report."""
    from pipeline.mocap.skeleton_maps import auto_joints

    found, how = auto_joints(names, parents, rest)
    rest = np.asarray(rest, float)
    if "neck" in found and "chest" in found and "head" in found \
            and np.linalg.norm(rest[found["neck"]] - rest[found["chest"]]) < 1e-4:
        found = {**found, "neck": found["head"]}   # a neck joint sitting on the chest: its bone is elsewhere
    missing = sorted({c for c in [*_CANON_POS.values(), *_CANON_ROT.values()] if c not in found})
    if missing:
        raise MapError(f"no joint map fits: neither the names nor the skeleton's shape give "
                       f"{', '.join(missing)} (joints: {', '.join(names[:12])}{' ...' if len(names) > 12 else ''})")
    pos = {b: names[found[c]] for b, c in _CANON_POS.items()}
    rot = {b: names[found[c]] for b, c in _CANON_ROT.items()}
    return {"name": f"auto ({how})", "kind": "joints", "prefix": "", "pos": pos, "rot": rot}


def pick_map(names: list[str], source_format: str, parents: list[int] | None = None,
             rest: np.ndarray | None = None) -> dict:
    """The built-in map that fits a clip's joint (bvh) or marker (c3d) names, else (bvh,
    given the skeleton) an automatic one from name aliases and the topology."""
    if source_format == "c3d":
        return PLUG_IN_GAIT
    errors = []
    for doc in (VICON, MIXAMO, CMU):
        try:
            for kind, bodies in (("pos", KEY_BODIES), ("rot", ROT_BODIES)):
                for b in bodies:
                    resolve_joint(doc, b, kind, names)
            return doc
        except MapError as exc:
            errors.append(str(exc))
    if parents is not None and rest is not None:
        return auto_joint_map(names, parents, rest)
    raise MapError("no built-in joint map (vicon, mixamo, cmu) fits the clip's joints; "
                   f"give --map. First problem: {errors[0]}")


# ----------------------------------------------------------------------------- markers

def _frame_xz(x, z):
    """Orthonormal frame (..., 3, 3), columns x, y, z, with z kept exact, x orthogonalised."""
    z = unit(z)
    x = unit(x - np.sum(x * z, -1, keepdims=True) * z)
    return np.stack([x, np.cross(z, x), z], axis=-1)


def _frame_xy(x, y):
    """Orthonormal frame with x kept exact, y orthogonalised."""
    x = unit(x)
    y = unit(y - np.sum(y * x, -1, keepdims=True) * x)
    return np.stack([x, y, np.cross(x, y)], axis=-1)


def _halfway(A, B):
    """Rotation halfway (geodesic) between rotation matrices A and B, (..., 3, 3)."""
    shape = A.shape
    qa = Rotation.from_matrix(A.reshape(-1, 3, 3)).as_quat()
    qb = Rotation.from_matrix(B.reshape(-1, 3, 3)).as_quat()
    qb *= np.where(np.sum(qa * qb, -1, keepdims=True) < 0, -1.0, 1.0)
    return Rotation.from_quat(qa + qb).as_matrix().reshape(shape)


def marker_frames(m: dict, hips: dict | None = None) -> dict:
    """Segment frames (N, 3, 3) from marker trajectories ``m`` (name -> (N, 3)).

    Body frames (pelvis, torso, head, hands, feet) equal the sim body frames at the
    sim's zero pose (x forward, y left, z up). Helper frames: forearm (x along the
    forearm towards the wrist, y the thumb side, so z is the elbow's flexion axis),
    upper arm (z along the upper arm towards the elbow, y the elbow flexion axis: the
    elbow marker rides on the upper arm, so its offset to the joint centre is fixed
    there), knee (y the knee flexion axis, pointing left for both legs: the normal of
    the hip-knee-ankle plane; ``hips`` gives the hip joint centres, else a rough guess)."""
    up = np.array([0.0, 0.0, 1.0])
    f = {}
    if all(k in m for k in FRAME_MARKERS["pelvis"]):
        left = 0.5 * (m["LASI"] + m["LPSI"]) - 0.5 * (m["RASI"] + m["RPSI"])
        fwd = 0.5 * (m["LASI"] + m["RASI"]) - 0.5 * (m["LPSI"] + m["RPSI"])
        f["pelvis"] = _frame_xy(fwd, left)
        R = f["pelvis"]
        for side, sgn in (("right", -1.0), ("left", 1.0)):
            S = "R" if side == "right" else "L"
            if f"{S}KNE" in m and f"{S}ANK" in m:
                hip = hips[side] if hips else 0.5 * (m["LASI"] + m["RASI"]) + sgn * 0.35 * (m["LASI"] - m["RASI"])
                axis = np.cross(m[f"{S}KNE"] - hip, m[f"{S}ANK"] - m[f"{S}KNE"])
                # a straight leg has no flexion axis: lean on the pelvis' left axis
                scale = np.linalg.norm(m[f"{S}KNE"] - hip, axis=-1, keepdims=True) ** 2
                axis = unit(axis + 0.05 * scale * R[..., 1])
                f[f"{side}_knee"] = _frame_xy(np.cross(axis, up), axis)
    if all(k in m for k in FRAME_MARKERS["torso"]):
        fwd = 0.5 * (m["CLAV"] + m["STRN"]) - 0.5 * (m["C7"] + m["T10"])
        upv = 0.5 * (m["C7"] + m["CLAV"]) - 0.5 * (m["T10"] + m["STRN"])
        f["torso"] = _frame_xz(fwd, upv)
        if "pelvis" in f:   # the lumbar segment (T10 rides on it): halfway between pelvis and chest
            f["spine"] = _halfway(f["pelvis"], f["torso"])
    if all(k in m for k in FRAME_MARKERS["head"]):
        fwd = 0.5 * (m["LFHD"] + m["RFHD"]) - 0.5 * (m["LBHD"] + m["RBHD"])
        left = 0.5 * (m["LFHD"] + m["LBHD"]) - 0.5 * (m["RFHD"] + m["RBHD"])
        f["head"] = _frame_xy(fwd, left)
    for S, side in (("R", "right"), ("L", "left")):
        if all(k in m for k in FRAME_MARKERS[f"{side}_hand"]):
            wrist = 0.5 * (m[f"{S}WRA"] + m[f"{S}WRB"])
            f[f"{side}_hand"] = _frame_xz(m[f"{S}WRA"] - m[f"{S}WRB"], wrist - m[f"{S}FIN"])
        if all(k in m for k in FRAME_MARKERS[f"{side}_forearm"]):
            wrist = 0.5 * (m[f"{S}WRA"] + m[f"{S}WRB"])
            f[f"{side}_forearm"] = _frame_xy(wrist - m[f"{S}ELB"], m[f"{S}WRA"] - m[f"{S}WRB"])
            if f"{S}SHO" in m:
                along = unit(m[f"{S}ELB"] - m[f"{S}SHO"])
                hinge = f[f"{side}_forearm"][..., 2]
                hinge = unit(hinge - np.sum(hinge * along, -1, keepdims=True) * along)
                f[f"{side}_upper_arm"] = np.stack([np.cross(hinge, along), hinge, along], axis=-1)
        if all(k in m for k in FRAME_MARKERS[f"{side}_foot"]):
            fwd = m[f"{S}TOE"] - m[f"{S}HEE"]
            f[f"{side}_foot"] = _frame_xy(fwd, np.cross(up, fwd))
    return f


def _body_markers(doc: dict) -> dict[str, set]:
    """Per sim body, the markers its keypoint and orientation are built from."""
    out: dict[str, set] = {}
    for body, entry in doc["pos"].items():
        out.setdefault(body, set()).update(entry["markers"])
        if "frame" in entry:
            out[body] |= set(FRAME_MARKERS[entry["frame"]])
    for body, frame in doc["rot"].items():
        out.setdefault(body, set()).update(FRAME_MARKERS[frame])
    return out


def markers_used(doc: dict, paddle: bool = True) -> set:
    """Every marker a marker map reads (the paddle's too when ``paddle``)."""
    need = set().union(*_body_markers(doc).values())
    pad = doc.get("paddle")
    if paddle and pad:
        need |= {*pad["centre"], pad["tip"], pad["bottom"], pad["left"], pad["right"]}
    return need


def bodies_without_markers(doc: dict, present: set) -> list[str]:
    """The sim bodies (KEY_BODIES order) the map cannot place with the markers ``present``."""
    per_body = _body_markers(doc)
    return [b for b in KEY_BODIES if not per_body.get(b, set()) <= present]


# Other names of Plug-in-Gait landmarks (Helen Hayes, CAST-style and lab sets); a clip's
# name is used for the Plug-in-Gait one when that is absent.
MARKER_ALIASES = {
    "CLAV": ("IJ", "JUG", "SJN", "CLAV_SC"), "STRN": ("PX", "XIPH", "XYPH", "STER", "SXS"),
    "C7": ("CV7", "VC7"), "T10": ("TV10", "T8", "TH10"),
    **{f"{S}{name}": tuple(f"{S}{alt}" for alt in alts) for S in ("L", "R") for name, alts in {
        "ASI": ("ASIS",), "PSI": ("PSIS",), "SHO": ("ACR", "ACRO", "SHOULDER"), "ELB": ("LEL", "ELBL", "EPL"),
        "KNE": ("LFE", "KNEL", "FLE"), "ANK": ("LMAL", "LMA", "ANKL", "FAL"), "HEE": ("HEEL", "FCC"),
        "TOE": ("MT2", "TOE2", "FM2"), "WRI": ("WRIST", "WRS", "USP")}.items()},
}
# Landmarks named by anatomy with the side after or before the word (Kinetics Toolkit's
# ``LateralEpicondyleR``, ``RightAcromion``): added to the aliases above.
_SIDE_WORDS = {"ELB": ("LATERALEPICONDYLE", "LATEPICONDYLE"), "KNE": ("LATERALFEMORALEPICONDYLE", "LATERALKNEE"),
               "ANK": ("LATERALMALLEOLUS",), "WRA": ("RADIALSTYLOID",), "WRB": ("ULNARSTYLOID",),
               "SHO": ("ACROMION",), "ASI": ("ASIS",), "PSI": ("PSIS",)}
for _S, _word_side in (("L", "LEFT"), ("R", "RIGHT")):
    for _name, _words in _SIDE_WORDS.items():
        MARKER_ALIASES[f"{_S}{_name}"] = MARKER_ALIASES.get(f"{_S}{_name}", ()) + tuple(
            form for w in _words for form in (f"{w}{_S}", f"{w}_{_S}", f"{_word_side}{w}", f"{_word_side}_{w}"))
SACRUM = ("SACR", "VSAC", "SACRUM", "S2", "MPSI")
WRIST_WIDTH = 0.055      # m between the radial and ulnar styloid markers (adult)
HAND_LENGTH = 0.08       # m from the wrist centre to the finger marker (PiG FIN)


def complete_markers(m: dict) -> tuple[dict, list[str]]:
    """The Plug-in-Gait markers a set lacks, rebuilt from what it has, and notes on what was
    rebuilt. Aliases first (IJ for CLAV, PX for STRN, LASIS ...); then: a sacrum marker
    (Helen Hayes) for both PSIS; T10 behind the sternum like C7 behind the clavicle; a single
    wrist marker (WRI) split across the wrist's width along the elbow's flexion axis with a
    finger marker along the forearm; missing head markers leave the head orientation to
    ``head_frame_from_torso``. Nothing is invented for a body with no markers at all."""
    m = {k.split(":")[-1].upper(): v for k, v in m.items()}
    notes = []
    for name, alts in MARKER_ALIASES.items():
        if name not in m:
            alt = next((a for a in alts if a in m), None)
            if alt:
                m[name] = m[alt]
                notes.append(f"{name}={alt}")
    sacrum = next((a for a in SACRUM if a in m), None)
    if sacrum and not ("LPSI" in m and "RPSI" in m):
        m["LPSI"] = m["RPSI"] = m[sacrum]
        notes.append(f"LPSI=RPSI={sacrum}")
    if "T10" not in m and all(k in m for k in ("C7", "CLAV", "STRN")):
        m["T10"] = m["STRN"] + (m["C7"] - m["CLAV"])
        notes.append("T10 from C7-CLAV behind STRN")
    for S in ("L", "R"):
        if f"{S}WRA" in m and f"{S}WRB" in m:
            continue
        wrist = m.get(f"{S}WRI")
        if wrist is None or f"{S}ELB" not in m or f"{S}SHO" not in m:
            continue
        fore = unit(wrist - m[f"{S}ELB"])
        upper = m[f"{S}ELB"] - m[f"{S}SHO"]
        axis = np.cross(upper, fore)          # the elbow's flexion axis: the thumb side, roughly
        axis = unit(axis - np.sum(axis * fore, -1, keepdims=True) * fore + 1e-6 * np.array([0.0, 0.0, 1.0]))
        m[f"{S}WRA"] = wrist + 0.5 * WRIST_WIDTH * axis
        m[f"{S}WRB"] = wrist - 0.5 * WRIST_WIDTH * axis
        m.setdefault(f"{S}FIN", wrist + HAND_LENGTH * fore)
        notes.append(f"{S}WRA/{S}WRB/{S}FIN from {S}WRI (hand twist not measured)")
    return m, notes


def marker_keypoints(doc: dict, m: dict) -> tuple[dict, dict, tuple | None]:
    """Keypoints (body -> (N, 3)), orientations (body -> (N, 3, 3)) and the paddle
    (centre (N, 3), frame (N, 3, 3) with the sim paddle site's axes) from markers."""
    if not all(k in m for k in FRAME_MARKERS["head"]) and doc["rot"].get("head") == "head":
        doc = {**doc, "rot": {**doc["rot"], "head": "torso"}}   # no head markers: the head looks where the chest does
    need = markers_used(doc, paddle=False)
    missing = sorted(need - set(m))
    if missing:
        bodies = bodies_without_markers(doc, set(m))
        raise MapError(f"map {doc.get('name', '?')!r}: no markers for sim bod{'y' if len(bodies) == 1 else 'ies'} "
                       f"{', '.join(bodies)} (missing {', '.join(missing)})")
    width = np.linalg.norm(m["LASI"] - m["RASI"], axis=-1)
    pw = float(np.median(width[np.isfinite(width)])) if np.isfinite(width).any() else np.nan

    def keypoint(entry, frames):
        p = sum(w * m[name] for name, w in entry["markers"].items())
        if "frame" in entry:
            p = p + frames[entry["frame"]] @ (pw * np.asarray(entry["offset"], float))
        return p

    # The hip joint centres first: the knee frames lean on them.
    frames = marker_frames(m)
    hips = {side: keypoint(doc["pos"][f"{side}_thigh"], frames) for side in ("right", "left")}
    frames = marker_frames(m, hips)
    pos = {body: keypoint(entry, frames) for body, entry in doc["pos"].items()}
    rot = {body: frames[frame] for body, frame in doc["rot"].items()}
    paddle = None
    pad = doc.get("paddle")
    if pad and all(k in m for k in [*pad["centre"], pad["tip"], pad["bottom"], pad["left"], pad["right"]]):
        centre = sum(w * m[name] for name, w in pad["centre"].items())
        across = m[pad["left"]] - m[pad["right"]]
        along = m[pad["tip"]] - m[pad["bottom"]]
        y = unit(along)   # the blade axis is exact; the rim markers need not be symmetric
        x = unit(across - np.sum(across * y, -1, keepdims=True) * y)
        paddle = (centre, np.stack([x, y, np.cross(x, y)], axis=-1))   # sim paddle site axes
    return pos, rot, paddle
