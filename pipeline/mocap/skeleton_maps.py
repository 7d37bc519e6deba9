"""Joint-name and marker-name maps: find the hips, hands, feet ... in any capture.

Canonical joint names (the vocabulary every mocap stage uses)::

    hips, spine, chest, neck, head,
    l_shoulder, l_upper_arm, l_forearm, l_hand,   r_... (same),
    l_thigh, l_shin, l_foot, l_toe,               r_... (same)

``shoulder`` is the clavicle joint, ``upper_arm`` the shoulder ball joint (the
segment from shoulder to elbow), ``forearm`` the elbow, ``hand`` the wrist;
``thigh`` is the hip joint, ``shin`` the knee, ``foot`` the ankle.

Built-in conventions: Vicon Blade/Shogun, CMU (BVH conversion), Mixamo (any
``prefix:`` such as ``mixamorig:``). ``resolve_joints`` matches case-insensitively
after stripping a namespace prefix (``mixamorig:``, ``Subject1:``, ``rig|``), trying
the given map first and then the candidates of every built-in map, so mixed or
slightly renamed skeletons still resolve. A user map ({canonical: source name})
always wins.
"""
from __future__ import annotations

import re
from collections.abc import Iterable, Mapping

CANONICAL_JOINTS = (
    "hips", "spine", "chest", "neck", "head",
    "l_shoulder", "l_upper_arm", "l_forearm", "l_hand",
    "r_shoulder", "r_upper_arm", "r_forearm", "r_hand",
    "l_thigh", "l_shin", "l_foot", "l_toe",
    "r_thigh", "r_shin", "r_foot", "r_toe",
)


def _sided(left: str, right: str, table: Mapping[str, str]) -> dict[str, str]:
    """Expand {'shoulder': 'Shoulder', ...} into l_/r_ entries with the side words."""
    out = {}
    for part, name in table.items():
        out[f"l_{part}"] = left + name
        out[f"r_{part}"] = right + name
    return out


_LIMBS = {"shoulder": "Shoulder", "upper_arm": "Arm", "forearm": "ForeArm", "hand": "Hand",
          "thigh": "UpLeg", "shin": "Leg", "foot": "Foot", "toe": "ToeBase"}

# canonical -> source joint name, one map per convention.
VICON = {"hips": "Hips", "spine": "Spine", "chest": "Spine1", "neck": "Neck", "head": "Head",
         **_sided("Left", "Right", _LIMBS)}
# CMU BVH conversions: Hips > LowerBack > Spine > Spine1 > Neck > Neck1 > Head.
CMU = {**VICON, "spine": "Spine", "chest": "Spine1", "neck": "Neck1"}
# Mixamo: Hips > Spine > Spine1 > Spine2 > Neck > Head; names carry "mixamorig:".
MIXAMO = {**VICON, "chest": "Spine2"}
BUILTIN_MAPS = {"vicon": VICON, "cmu": CMU, "mixamo": MIXAMO}

# Extra spellings seen in other exports (tried after the built-in maps).
_ALIASES = {
    "hips": ["Pelvis", "Root", "Hip"],
    "spine": ["LowerBack", "Spine1", "Abdomen"],
    "chest": ["Spine1", "Spine", "Chest", "UpperChest", "Thorax"],
    "neck": ["Neck", "Neck1"],
    "head": ["Head"],
    **{f"{s}_{part}": [f"{side}{alt}" for side in sides for alt in alts]
       for s, sides in (("l", ("Left", "L", "L_", "Left_")), ("r", ("Right", "R", "R_", "Right_")))
       for part, alts in {"shoulder": ["Shoulder", "Collar", "Clavicle"],
                          "upper_arm": ["Arm", "UpperArm", "Humerus"],
                          "forearm": ["ForeArm", "LowerArm", "Elbow", "Radius"],
                          "hand": ["Hand", "Wrist"],
                          "thigh": ["UpLeg", "Thigh", "UpperLeg", "Hip", "Femur"],
                          "shin": ["Leg", "Shin", "LowerLeg", "Knee", "Tibia"],
                          "foot": ["Foot", "Ankle"],
                          "toe": ["ToeBase", "Toe", "Toes"]}.items()},
}


def strip_namespace(name: str) -> str:
    """'mixamorig:LeftHand' -> 'LeftHand', 'rig|Hips' -> 'Hips', padding removed."""
    return re.split(r"[:|]", name.strip())[-1].strip()


def _key(name: str) -> str:
    return strip_namespace(name).lower()


def resolve_joints(names: Iterable[str], user_map: Mapping[str, str] | None = None) -> dict[str, int]:
    """{canonical name: index into ``names``} for every canonical joint that is found."""
    names = list(names)
    exact = {n: i for i, n in enumerate(names)}
    loose: dict[str, int] = {}
    for i, n in enumerate(names):
        loose.setdefault(_key(n), i)
    found: dict[str, int] = {}
    for canon in CANONICAL_JOINTS:
        candidates = []
        if user_map and canon in user_map:
            candidates.append(user_map[canon])
        candidates += [m[canon] for m in BUILTIN_MAPS.values()] + _ALIASES.get(canon, [])
        for cand in candidates:
            if cand in exact:
                found[canon] = exact[cand]
                break
            if _key(cand) in loose:
                found[canon] = loose[_key(cand)]
                break
    return found


# ----------------------------------------------------------------------------- markers

# Plug-in-Gait full-body marker groups (Vicon naming).
PLUG_IN_GAIT = {
    "head": ["LFHD", "RFHD", "LBHD", "RBHD"],
    "torso": ["C7", "T10", "CLAV", "STRN", "RBAK"],
    "pelvis": ["LASI", "RASI", "LPSI", "RPSI"],
    "l_arm": ["LSHO", "LUPA", "LELB", "LFRM", "LWRA", "LWRB", "LFIN"],
    "r_arm": ["RSHO", "RUPA", "RELB", "RFRM", "RWRA", "RWRB", "RFIN"],
    "l_leg": ["LTHI", "LKNE", "LTIB", "LANK", "LHEE", "LTOE"],
    "r_leg": ["RTHI", "RKNE", "RTIB", "RANK", "RHEE", "RTOE"],
}
# Markers that stand in for canonical points (their centroid is used).
MARKER_POINTS = {
    "hips": ["LASI", "RASI", "LPSI", "RPSI"],
    "l_thigh": ["LASI", "LPSI"], "r_thigh": ["RASI", "RPSI"],    # left/right side of the pelvis
    "pelvis_front": ["LASI", "RASI"], "pelvis_back": ["LPSI", "RPSI"],
    "head": ["LFHD", "RFHD", "LBHD", "RBHD"],
    "l_upper_arm": ["LSHO"], "r_upper_arm": ["RSHO"],
    "l_hand": ["LWRA", "LWRB"], "r_hand": ["RWRA", "RWRB"],
    "l_foot": ["LANK", "LHEE", "LTOE"], "r_foot": ["RANK", "RHEE", "RTOE"],
}
# Paddle (bat, racket) markers: any label with one of these words.
PADDLE_WORDS = ("PAD", "PADDLE", "BAT", "RACKET", "RACQUET", "BLADE")


def resolve_markers(labels: Iterable[str]) -> dict[str, list[int]]:
    """{canonical point: marker indices} for the MARKER_POINTS found, plus "paddle".

    A point is returned only when all of its markers are present.
    """
    labels = list(labels)
    index: dict[str, int] = {}
    for i, lab in enumerate(labels):
        index.setdefault(strip_namespace(lab).upper(), i)
    found = {}
    for point, markers in MARKER_POINTS.items():
        if all(m in index for m in markers):
            found[point] = [index[m] for m in markers]
    paddle = [i for i, lab in enumerate(labels)
              if any(re.match(rf"^{w}(_|$|\d|[A-Z])", strip_namespace(lab).upper()) for w in PADDLE_WORDS)]
    if paddle:
        found["paddle"] = paddle
    return found
