"""A retargeted stroke and its arrays: velocities, FK body poses, resampling to another rate."""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from pipeline.mocap.retarget.rotations import quat_to_matrix
from pipeline.mocap.retarget.sim_humanoid import SimHumanoid
from world import humanoid


@dataclass
class Motion:
    """One retargeted stroke: its segment, arrays at the source and training rates, quality."""

    name: str
    segment: dict
    source: dict      # arrays at the source fps
    train: dict       # arrays at the training rate
    quality: dict


def _velocities(sim: SimHumanoid, qpos: np.ndarray, fps: float):
    """Root linear / angular (world) and joint velocities by central differences."""
    m, n = sim.model, len(qpos)
    if n == 1:
        return np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, humanoid.NUM_JOINTS))
    qvel = np.empty((n, m.nv))
    prev = np.maximum(np.arange(n) - 1, 0)
    for k in range(n):
        a, b = prev[k], min(k + 1, n - 1)
        mujoco.mj_differentiatePos(m, qvel[k], (b - a) / fps, qpos[a], qpos[b])
    # the free joint's angular part is in the body frame of qpos[a]: rotate to world
    qvel[:, 3:6] = np.einsum("nij,nj->ni", quat_to_matrix(qpos[prev, 3:7]), qvel[:, 3:6])
    return qvel[:, :3], qvel[:, 3:6], qvel[:, sim.index.dof_adr]


def motion_arrays(sim: SimHumanoid, qpos: np.ndarray, fps: float, velocities=None) -> dict:
    lin, ang, dof_vel = velocities if velocities is not None else _velocities(sim, qpos, fps)
    bp, bq, pp, pq = sim.fk(qpos)
    quat = qpos[:, 3:7] / np.linalg.norm(qpos[:, 3:7], axis=-1, keepdims=True)
    return {"root_pos": qpos[:, :3].copy(), "root_quat": quat, "dof_pos": qpos[:, sim.index.qpos_adr].copy(),
            "dof_vel": dof_vel, "root_lin_vel": lin, "root_ang_vel": ang,
            "body_pos": bp, "body_quat": bq, "paddle_pos": pp, "paddle_quat": pq}


def resample(sim: SimHumanoid, qpos: np.ndarray, fps_in: float, fps_out: float, source: dict | None = None) -> dict:
    """Motion arrays at fps_out from a solved motion at fps_in (``source``: its arrays at
    fps_in from motion_arrays, whose velocities are then not computed again).

    Root position, joint angles and every velocity are interpolated linearly, the root
    quaternion by slerp; body poses come from FK of the resampled state."""
    n = len(qpos)
    duration = (n - 1) / fps_in
    t_out = np.arange(int(np.floor(duration * fps_out + 1e-9)) + 1) / fps_out
    t_in = np.arange(n) / fps_in
    if source is None:
        lin, ang, dof_vel = _velocities(sim, qpos, fps_in)
    else:
        lin, ang, dof_vel = source["root_lin_vel"], source["root_ang_vel"], source["dof_vel"]

    def lerp(x):
        return np.stack([np.interp(t_out, t_in, c) for c in x.reshape(n, -1).T], -1).reshape(len(t_out), *x.shape[1:])

    q = lerp(qpos)
    if n > 1:
        q[:, 3:7] = Slerp(t_in, Rotation.from_quat(qpos[:, 3:7], scalar_first=True))(t_out).as_quat(scalar_first=True)
    return motion_arrays(sim, q, fps_out, (lerp(lin), lerp(ang), lerp(dof_vel)))
