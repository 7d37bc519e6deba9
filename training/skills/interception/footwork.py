"""Planted footwork: the pelvis turned towards a ball the arm would meet badly, feet on the floor.

The interception player does not step (a lifted foot tipped the PD humanoid over or
slid the stance foot in every stepping trial: docs/results/2026-12-24-players.md,
"Fourth session"). What its legs can do with both feet planted is turn the pelvis
about the vertical, hip yaw against the feet, and that moves the arm's reach: a
forehand contact across the body or straight in front becomes one to the right of
the turned pelvis, where the forehand reaches best; a forehand far out to the right
comes in front of a pelvis turned the other way.

``turn_target`` chooses the turn from the planned contact, measured in the feet's
own frame (the feet do not move, so the choice does not chase the turning pelvis);
``leg_offsets`` gives the leg joint targets that turn the pelvis by an angle over
the feet where the ready stance put them (an analytic leg inverse kinematics, foot
flat), as offsets from the ready legs, zero at no turn; they also carry the pelvis
forward over the feet (leaning in towards a short ball over the table).
"""
from __future__ import annotations

import functools

import mujoco
import numpy as np

from world import humanoid

SIDES = ("right", "left")
LEG_JOINTS = tuple(f"{side}_{joint}" for side in SIDES
                   for joint in ("hip_x", "hip_y", "hip_z", "knee", "ankle_x", "ankle_y", "ankle_z"))
LEG_INDEX = np.array([humanoid.JOINT_NAMES.index(name) for name in LEG_JOINTS])
# the straight leg is singular (a pelvis turned over fixed feet would need it longer):
# offsets are taken on a leg a little short of straight (knee 0.22 rad), which the PD
# stance absorbs; the fully straight leg's own offsets bend the knees 0.44 rad for a
# 2 cm drop (untried in the world)
STRAIGHT = 0.995


@functools.lru_cache(maxsize=1)
def _geometry() -> dict:
    """Hip offsets (pelvis frame), thigh and shin lengths and the ankles' rest
    positions, read from the humanoid at its default pose (nothing hard-coded here)."""
    model = humanoid.build_humanoid_model(fixed_root=True)
    data = mujoco.MjData(model)
    index = humanoid.HumanoidIndex.from_model(model)
    data.qpos[index.qpos_adr] = humanoid.DEFAULT_POSE
    mujoco.mj_kinematics(model, data)

    def body(name):
        return data.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)]

    pelvis = body("pelvis").copy()
    out = {}
    for side in SIDES:
        hip, knee, ankle = (body(f"{side}_{part}") - pelvis for part in ("thigh", "shin", "foot"))
        out[side] = {"hip": hip, "ankle": ankle, "thigh": float(np.linalg.norm(knee - hip)),
                     "shin": float(np.linalg.norm(ankle - knee))}
    return out


def _euler_xyz(matrix: np.ndarray) -> tuple:
    """Intrinsic x-y-z angles of a rotation (the humanoid's 3-DoF joint convention)."""
    y = np.arcsin(np.clip(matrix[0, 2], -1.0, 1.0))
    x = np.arctan2(-matrix[1, 2], matrix[2, 2])
    z = np.arctan2(-matrix[0, 1], matrix[0, 0])
    return x, y, z


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def leg_angles(side: str, ankle: np.ndarray, yaw: float = 0.0) -> np.ndarray:
    """(7,) hip x/y/z, knee, ankle x/y/z that put this leg's ankle at ``ankle``
    (pelvis frame) with the foot flat and turned by ``yaw`` about the vertical
    relative to the pelvis. The knee sets the leg's length (at most STRAIGHT of the
    straight leg's), the hip's yaw turns the leg and foot, its roll and pitch aim the
    leg at the ankle, and the ankle undoes the rest so the sole stays level."""
    geometry = _geometry()[side]
    thigh, shin = geometry["thigh"], geometry["shin"]
    target = np.asarray(ankle, float) - geometry["hip"]
    length = min(float(np.linalg.norm(target)), STRAIGHT * (thigh + shin))
    target = target * (length / max(float(np.linalg.norm(target)), 1e-9))
    cos_knee = (thigh ** 2 + shin ** 2 - length ** 2) / (2 * thigh * shin)
    knee = np.pi - np.arccos(np.clip(cos_knee, -1.0, 1.0))
    # the ankle in the thigh's frame, turned by the hip's yaw (applied first)
    leg = _rot("z", yaw) @ np.array([-shin * np.sin(knee), 0.0, -thigh - shin * np.cos(knee)])
    # roll: Rx(-roll) @ target must have the leg's y; of the two roots, the one nearest
    # the plain roll (the leg with no yaw)
    span = np.hypot(target[1], target[2])
    phase = np.arctan2(target[2], target[1])
    spread = np.arccos(np.clip(leg[1] / max(span, 1e-9), -1.0, 1.0))
    plain = np.arctan2(target[1], -target[2])
    roots = np.array([phase + spread, phase - spread])
    roll = roots[np.argmin(np.abs(np.angle(np.exp(1j * (roots - plain)))))]
    rolled = _rot("x", -roll) @ target
    pitch = np.arctan2(rolled[0], rolled[2]) - np.arctan2(leg[0], leg[2])
    pitch = float(np.angle(np.exp(1j * pitch)))
    hip = _rot("x", roll) @ _rot("y", pitch) @ _rot("z", yaw)
    # the foot level and turned by yaw: what the ankle must add
    ankle_x, ankle_y, ankle_z = _euler_xyz((hip @ _rot("y", knee)).T @ _rot("z", yaw))
    return np.array([roll, pitch, yaw, knee, ankle_x, ankle_y, ankle_z])


@functools.lru_cache(maxsize=1)
def _rest() -> np.ndarray:
    geometry = _geometry()
    return np.concatenate([leg_angles(side, geometry[side]["ankle"]) for side in SIDES])


def leg_offsets(turn: float, drop: float = 0.0, forward: float = 0.0) -> np.ndarray:
    """(14,) offsets of the LEG_JOINTS targets from the ready legs that turn the
    pelvis by ``turn`` rad (positive: to the left, about +z) over feet that stay
    where the ready stance put them, and lower it by ``drop`` m: the difference
    between the turned and the unturned leg a little short of straight (STRAIGHT),
    and carry it ``forward`` m along its own heading (the feet stay behind: leaning in).
    On the ready pose's straight legs the feet turn to within 0.01 rad and land
    within 3 cm of the turned stance. Zero at (0, 0, 0)."""
    if turn == 0.0 and drop == 0.0 and forward == 0.0:
        return np.zeros(len(LEG_JOINTS))
    geometry = _geometry()
    undo = _rot("z", -turn)
    legs = []
    for side in SIDES:
        ankle = undo @ (geometry[side]["ankle"] + np.array([0.0, 0.0, drop])) - np.array([forward, 0.0, 0.0])
        legs.append(leg_angles(side, ankle, yaw=-turn))
    return np.concatenate(legs) - _rest()


def turn_target(contact_bearing: float, preferred_bearing: float, deadband: float, limit: float) -> float:
    """The pelvis turn (rad) for a contact at ``contact_bearing`` (rad, in the feet's
    frame, from the pelvis; 0 ahead, positive to the left) when the skill meets the
    ball best at ``preferred_bearing`` in the pelvis frame: the turn that brings the
    contact to that bearing, less a dead band (no turn for a contact near it), at
    most ``limit`` either way."""
    error = np.arctan2(np.sin(contact_bearing - preferred_bearing), np.cos(contact_bearing - preferred_bearing))
    return float(np.clip(np.sign(error) * max(abs(error) - deadband, 0.0), -limit, limit))
