"""The retarget target: the free-root sim humanoid, its geometry and forward kinematics."""
from __future__ import annotations

import mujoco
import numpy as np

from pipeline.mocap.retarget.rotations import quat_to_matrix
from world import humanoid

FEET = ("right_foot", "left_foot")


class SimHumanoid:
    """The free-root sim humanoid (no floor geom: the floor is a constraint) and its geometry."""

    def __init__(self):
        self.model = humanoid.build_humanoid_model(floor=False)
        self.index = humanoid.HumanoidIndex.from_model(self.model)
        m = self.model
        self.body_id = {b: int(self.index.body_ids[i]) for i, b in enumerate(humanoid.BODY_NAMES)}
        self.offset = {b: m.body_pos[self.body_id[b]].copy() for b in humanoid.BODY_NAMES}  # in the parent
        site = self.index.paddle_site_id
        self.paddle_pos = m.site_pos[site].copy()          # in the right hand frame
        self.paddle_rot = quat_to_matrix(m.site_quat[site].copy())
        foot = self.index.foot_geom_ids[0]
        centre, half = m.geom_pos[foot], m.geom_size[foot]
        # bottom corners of the foot box (both feet have the same box), foot frame
        self.sole = np.array([centre + [sx * half[0], sy * half[1], -half[2]] for sx in (-1, 1) for sy in (-1, 1)])
        data = mujoco.MjData(m)
        mujoco.mj_kinematics(m, data)
        self.ankle_height = float(data.xpos[self.body_id["right_foot"]][2])   # flat foot on the floor
        self.leg_length = float(np.linalg.norm(self.offset["right_shin"]) + np.linalg.norm(self.offset["right_foot"]))
        # mid-hip to neck base (the hips sit right below the pelvis origin)
        self.trunk_length = float(self.offset["torso"][2] + self.offset["head"][2] - self.offset["right_thigh"][2])
        # Body rotations in a T-pose (arms out, palms down) facing +x: the rest pose of BVH skeletons.
        q = m.qpos0.copy()
        q[self.index.qpos_adr[humanoid.JOINT_NAMES.index("right_shoulder_x")]] = -np.pi / 2
        q[self.index.qpos_adr[humanoid.JOINT_NAMES.index("left_shoulder_x")]] = np.pi / 2
        data.qpos[:] = q
        mujoco.mj_kinematics(m, data)
        self.tpose_rot = {b: data.xmat[self.body_id[b]].reshape(3, 3).copy() for b in humanoid.BODY_NAMES}
        from pipeline.mocap.retarget.maps import KEY_BODIES   # (maps does not import this module)
        # body origins in that T-pose, KEY_BODIES order: the sim's segment lengths
        self.rest_keypoints = np.array([data.xpos[self.body_id[b]].copy() for b in KEY_BODIES])

    def fk(self, qpos: np.ndarray):
        """Body positions (N, 15, 3), quaternions (N, 15, 4), paddle pose (N, 3), (N, 4)."""
        m, d = self.model, mujoco.MjData(self.model)
        n = len(qpos)
        # whole arrays copied per frame (cheaper than picking rows each frame), picked once after
        xpos, xquat = np.empty((n, m.nbody, 3)), np.empty((n, m.nbody, 4))
        site_pos, site_mat = np.empty((n, m.nsite, 3)), np.empty((n, m.nsite, 9))
        for k in range(n):
            d.qpos[:] = qpos[k]
            mujoco.mj_kinematics(m, d)
            xpos[k], xquat[k], site_pos[k], site_mat[k] = d.xpos, d.xquat, d.site_xpos, d.site_xmat
        ids, site = self.index.body_ids, self.index.paddle_site_id
        pq = np.empty((n, 4))
        for k in range(n):
            mujoco.mju_mat2Quat(pq[k], site_mat[k, site])
        return xpos[:, ids], xquat[:, ids], site_pos[:, site], pq

    def sole_heights(self, body_pos, body_quat, per_foot: bool = False) -> np.ndarray:
        """Lowest foot-box corner height per frame (N,), or (N, 2) right, left, m."""
        lows = []
        for b in FEET:
            i = humanoid.BODY_NAMES.index(b)
            R = quat_to_matrix(body_quat[:, i])
            corners = body_pos[:, i, None, :] + np.einsum("nij,kj->nki", R, self.sole)
            lows.append(corners[..., 2].min(axis=1))
        lows = np.stack(lows, axis=1)
        return lows if per_foot else lows.min(axis=1)
