"""Inverse kinematics of the paddle on the humanoid, in the pelvis frame.

The stroke is solved on a fixed-root copy of the humanoid, so a target given in
the world is first brought into the player's pelvis frame; the pelvis itself is
left to the PD servos and balance (the arm and trunk are what reach the ball).
Damped least squares over the trunk and right-arm hinges, with a pull towards a
nominal pose in the null space so the solution keeps the skill's posture.
"""
from __future__ import annotations

import mujoco
import numpy as np

from world import humanoid

# The chain that places the blade: trunk, shoulder, elbow, wrist.
CHAIN = ("abdomen_x", "abdomen_y", "abdomen_z", "right_shoulder_x", "right_shoulder_y", "right_shoulder_z",
         "right_elbow", "right_wrist_x", "right_wrist_y", "right_wrist_z")
CHAIN_INDEX = np.array([humanoid.JOINT_NAMES.index(name) for name in CHAIN])
NORMAL_WEIGHT = 0.25      # m per rad: a 0.1 rad face error costs as much as 2.5 cm
# trunk moves cost more than the arm: the pelvis must stay balanced over the feet
CHAIN_COST = np.array([3.0, 3.0, 1.5, 1.0, 1.0, 1.0, 1.0, 0.7, 0.7, 0.7])


def cross3(a, b) -> np.ndarray:
    """np.cross of two 3-vectors, the same products and differences (so the same
    floats) without its per-call overhead (the solvers call it per iteration)."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


class PaddleIK:
    """Solve the chain's angles that put the paddle site at a point with a face normal."""

    def __init__(self):
        self.model = humanoid.build_humanoid_model(fixed_root=True, floor=False)
        self.data = mujoco.MjData(self.model)
        self.index = humanoid.HumanoidIndex.from_model(self.model)
        self.site = self.index.paddle_site_id
        self.dofs = self.index.dof_adr[CHAIN_INDEX]
        self.lo = humanoid.JOINT_RANGES[CHAIN_INDEX, 0]
        self.hi = humanoid.JOINT_RANGES[CHAIN_INDEX, 1]
        self._jacp = np.zeros((3, self.model.nv))
        self._jacr = np.zeros((3, self.model.nv))

    def _forward(self, joints: np.ndarray):
        self.data.qpos[self.index.qpos_adr] = joints
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        # the welded pelvis stands at its build height: positions relative to it
        pelvis = self.data.xpos[self.index.root_body_id]
        return self.data.site_xpos[self.site] - pelvis, self.data.site_xmat[self.site].reshape(3, 3).copy()

    def paddle_pose(self, joints: np.ndarray):
        """Paddle site position and rotation (pelvis frame) at these 31 joint angles."""
        return self._forward(np.asarray(joints, float))

    def jacobian(self, joints: np.ndarray) -> np.ndarray:
        """(3, 10) d(site position)/d(chain angles), pelvis frame."""
        self._forward(np.asarray(joints, float))
        mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self.site)
        return self._jacp[:, self.dofs].copy()

    def solve(self, point, normal, start, nominal=None, iters: int = 12, damping: float = 0.03,
              pull: float = 0.05):
        """Angles (31,) with the chain solved so the paddle site reaches ``point``
        (pelvis frame) with its struck-face normal along ``normal`` (the site's
        +z for the forehand face; pass -normal for the backhand face).
        ``start``: (31,) the joints the solve starts from and keeps off the chain;
        ``nominal``: (31,) the posture the null space leans towards (default
        start). Returns (joints, position error m, normal error rad)."""
        q = np.array(start, float)
        nominal = q.copy() if nominal is None else np.asarray(nominal, float)
        point, normal = np.asarray(point, float), np.asarray(normal, float)
        length = np.linalg.norm(normal)
        if not (np.isfinite(length) and length > 1e-9) or not np.isfinite(point).all():
            raise ValueError(f"PaddleIK.solve: a finite point and a non-zero normal are needed, got {point}, {normal}")
        normal = normal / length
        scale = 1.0 / CHAIN_COST
        regular, identity = damping ** 2 * np.eye(6), np.eye(len(CHAIN))   # the same every iteration
        for _ in range(iters):
            pos, rot = self._forward(q)
            mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self.site)
            err_pos = point - pos
            err_rot = cross3(rot[:, 2], normal)      # rotates the face normal onto the target
            jac = np.concatenate([self._jacp[:, self.dofs], NORMAL_WEIGHT * self._jacr[:, self.dofs]]) * scale
            err = np.concatenate([err_pos, NORMAL_WEIGHT * err_rot])
            jjt = jac @ jac.T + regular
            step = jac.T @ np.linalg.solve(jjt, err)
            # null space: lean towards the nominal posture without moving the paddle
            null = identity - jac.T @ np.linalg.solve(jjt, jac)
            step = step + null @ (pull * (nominal[CHAIN_INDEX] - q[CHAIN_INDEX]) / scale)
            q[CHAIN_INDEX] = np.clip(q[CHAIN_INDEX] + scale * step, self.lo, self.hi)
        pos, rot = self._forward(q)
        angle = float(np.arccos(np.clip(rot[:, 2] @ normal, -1.0, 1.0)))
        return q, float(np.linalg.norm(point - pos)), angle
