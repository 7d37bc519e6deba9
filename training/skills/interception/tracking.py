"""Model-predictive tracking: PD targets that put the paddle where the path wants it
and keep the body over its feet.

PD servos lag a moving target by more than the blade's radius at stroke speeds,
and a swinging arm and trunk tip a PD humanoid over, so targets from kinematics
alone miss and fall. Here the player's own body is simulated a short horizon
ahead (a copy of the humanoid on a floor, same timestep, actuators and contacts
as the world's) from its current state; the targets are corrected by one damped
Gauss-Newton step, from finite-difference sensitivities of the prediction to
each variable: the arm chain's targets for the paddle (position, face, and near
the contact its velocity), and the ankles and hips, moved in pairs, for the
centre of mass, held over the middle of the feet and still.
"""
from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from training.skills.interception.paddle_ik import CHAIN_INDEX, NORMAL_WEIGHT, cross3
from world import humanoid, scene

VELOCITY_WEIGHT = 0.01   # s: a 1 m/s blade speed error costs as much as 1 cm of position
COM_WEIGHT = 1.0         # the centre of mass off the feet's middle, m for m with the paddle
COM_VELOCITY_WEIGHT = 0.15   # s
# the balance variables: joints moved together, both legs alike
BALANCE_GROUPS = tuple(np.array([humanoid.JOINT_NAMES.index(name) for name in group]) for group in (
    ("right_ankle_y", "left_ankle_y"), ("right_ankle_x", "left_ankle_x"),
    ("right_hip_y", "left_hip_y"), ("right_hip_x", "left_hip_x")))


_FLOOR_SHIFT = np.array([0.0, 0.0, scene.FLOOR_Z])   # this model's floor is at z = 0


@dataclasses.dataclass
class Prediction:
    paddle: np.ndarray        # (3,) table frame
    face: np.ndarray          # (3,) the site's +z
    paddle_velocity: np.ndarray
    com: np.ndarray           # (3,) table frame
    com_velocity: np.ndarray
    support: np.ndarray       # (2,) the feet's middle, xy


class PaddleTracker:
    """Correct PD targets by predicting the player's body ahead."""

    def __init__(self, horizon_steps: int = 8, probe: float = 0.05, damping: float = 0.02, balance: bool = True,
                 balance_damping: float = 0.1, max_step: float = 0.5, balance_horizon_steps: int = 24):
        self.model = humanoid.build_humanoid_model(fixed_root=False, floor=True, timestep=scene.TIMESTEP)
        self.data = mujoco.MjData(self.model)
        self.index = humanoid.HumanoidIndex.from_model(self.model)
        self.horizon_steps = horizon_steps
        self.probe = probe
        self.damping = damping
        self.balance = balance
        self.balance_damping = balance_damping
        self.balance_horizon_steps = balance_horizon_steps
        self.max_step = max_step
        self.site = self.index.paddle_site_id
        root = self.index.root_qpos_adr
        self._pos_slice = slice(root, root + 7)
        self._vel_slice = slice(self.index.root_dof_adr, self.index.root_dof_adr + 6)

    def _predict(self, root_qpos, root_qvel, joints, joint_vel, targets, horizon: int | None = None) -> Prediction:
        d, m = self.data, self.model
        d.qpos[self._pos_slice] = root_qpos
        d.qpos[self._pos_slice.start + 2] -= scene.FLOOR_Z     # this model's floor is at z = 0
        d.qvel[self._vel_slice] = root_qvel
        d.qpos[self.index.qpos_adr] = joints
        d.qvel[self.index.dof_adr] = joint_vel
        d.ctrl[self.index.actuator_ids] = np.clip(targets, humanoid.JOINT_RANGES[:, 0], humanoid.JOINT_RANGES[:, 1])
        d.time = 0.0
        mujoco.mj_step(m, d, nstep=horizon or self.horizon_steps)
        # the last step's forward pass computed the positions of the state it started
        # from (one step before the end): what kinematics there would give, bit for bit
        paddle0 = d.site_xpos[self.site].copy()
        com0 = d.subtree_com[self.index.root_body_id].copy()
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        paddle = d.site_xpos[self.site].copy()
        com = d.subtree_com[self.index.root_body_id].copy()
        h = m.opt.timestep
        shift = _FLOOR_SHIFT
        feet = d.geom_xpos[self.index.foot_geom_ids, :2]
        # two feet: np.mean's own sum and division, without its per-call overhead
        support = (feet[0] + feet[1]) / 2 if len(feet) == 2 else feet.mean(0)
        return Prediction(paddle + shift, d.site_xmat[self.site].reshape(3, 3)[:, 2].copy(), (paddle - paddle0) / h,
                          com + shift, (com - com0) / h, support)

    def correct(self, root_qpos, root_qvel, joints, joint_vel, targets, goal=None, normal=None,
                goal_velocity=None, lean=(0.0, 0.0), balance: bool | None = None):
        """Targets (31,) corrected so that, after the horizon, the predicted paddle is
        at ``goal`` (table frame) with its +z along ``normal`` (and moving at
        ``goal_velocity`` when given); then (with balance) the legs' targets so
        that, a longer horizon ahead, the centre of mass is over the feet's middle
        and still (``lean``: an offset (x, y) of that point, m, to reach further
        out). Without a goal only the balance is corrected.
        Returns (targets, the predicted paddle error before the step, m; NaN without a goal)."""
        targets = np.asarray(targets, float).copy()
        state = (root_qpos, root_qvel, joints, joint_vel)
        before = float("nan")
        if goal is not None:
            def residual(p: Prediction):
                parts = [goal - p.paddle, NORMAL_WEIGHT * np.cross(p.face, normal)]
                if goal_velocity is not None:
                    parts.append(VELOCITY_WEIGHT * (goal_velocity - p.paddle_velocity))
                return np.concatenate(parts)

            targets, base = self._step(state, targets, [np.array([j]) for j in CHAIN_INDEX], residual,
                                       self.horizon_steps, self.damping, face_rows=True)
            before = float(np.linalg.norm(goal - base.paddle))
        if self.balance if balance is None else balance:
            def balance_residual(p: Prediction):
                return np.concatenate([COM_WEIGHT * (p.support + lean - p.com[:2]),
                                       -COM_VELOCITY_WEIGHT * p.com_velocity[:2]])

            targets, _ = self._step(state, targets, list(BALANCE_GROUPS), balance_residual,
                                    self.balance_horizon_steps, self.balance_damping)
        return targets, before

    def _step(self, state, targets, variables, residual, horizon, damping, face_rows=False):
        """One damped Gauss-Newton step of ``residual`` (target minus prediction) over
        ``variables`` (groups of joints moved together). Returns (targets, base prediction)."""
        base = self._predict(*state, targets, horizon)
        err = residual(base)
        jac = np.empty((len(err), len(variables)))
        for k, joints_moved in enumerate(variables):
            probe = targets.copy()
            probe[joints_moved] += self.probe
            moved = self._predict(*state, probe, horizon)
            column = -(residual(moved) - err) / self.probe
            if face_rows:   # the face rows turn z towards the normal: cross(z, dz) for a small rotation
                column[3:6] = NORMAL_WEIGHT * cross3(base.face, moved.face - base.face) / self.probe
            jac[:, k] = column
        step = np.linalg.solve(jac.T @ jac + damping ** 2 * np.eye(len(variables)), jac.T @ err)
        step = np.clip(step, -self.max_step, self.max_step)
        for k, joints_moved in enumerate(variables):
            targets[joints_moved] += step[k]
        return np.clip(targets, humanoid.JOINT_RANGES[:, 0], humanoid.JOINT_RANGES[:, 1]), base
