"""Per-frame differential IK with mink on the free-root humanoid.

Directly on the MuJoCo hinge chains (no Euler conversion anywhere): frame tasks (mink's
FrameTask, stacked into one task) for pelvis, hands, feet and the paddle site (position
+ orientation), torso and head (orientation), elbows and knees (position), a weak
posture task; joint limits (mink ConfigurationLimit's rows, then a clip) and a floor limit
(each foot-box corner at z >= 0, a linear inequality in the QP, plus a root lift for
what linearisation lets through); a cold start stopped once converged, then a warm start
from the previous frame, RetargetConfig.iterations per frame; a per-limb joint speed cap.
The QP is mink.solve_ik's, assembled by ``Solver.velocity`` (the joint limits as daqp's
simple bounds) and solved with daqp directly.
"""
from __future__ import annotations

import daqp
import mink
import mujoco
import numpy as np

try:   # mink's compiled SE(3) routines, as mink's own FrameTask uses them when built
    from mink.lie import _lie_ops_c as _native
except ImportError:  # pragma: no cover - a mink without them: its Python SE3, the same maths
    _native = None

from pipeline.mocap.retarget.config import RetargetConfig
from pipeline.mocap.retarget.maps import KEY_INDEX, ROT_INDEX
from pipeline.mocap.retarget.rotations import quat_wxyz
from pipeline.mocap.retarget.sim_humanoid import FEET, SimHumanoid
from pipeline.mocap.retarget.targets import Targets
from world import humanoid

# Joint indices (JOINT_NAMES order) per limb / chain, for the per-limb speed limit.
_LIMBS = [np.array([i for i, n in enumerate(humanoid.JOINT_NAMES) if n.startswith(group)])
          for group in (("abdomen",), ("neck",), ("right_shoulder", "right_elbow", "right_wrist"),
                        ("left_shoulder", "left_elbow"), ("right_hip", "right_knee", "right_ankle"),
                        ("left_hip", "left_knee", "left_ankle"))]


class HingeLimits(mink.Limit):
    """mink.ConfigurationLimit's rows for a model whose limited joints are hinges or slides
    (the humanoid: a free root and hinges): G is constant, h a subtraction, with no
    per-iteration differentiation over the whole configuration."""

    def __init__(self, model: mujoco.MjModel, gain: float = 0.95):
        dofs, qadr, lower, upper = [], [], [], []
        for jnt in range(model.njnt):
            kind = int(model.jnt_type[jnt])
            if kind == int(mujoco.mjtJoint.mjJNT_FREE) or not model.jnt_limited[jnt]:
                continue
            if kind not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
                raise ValueError(f"joint {jnt}: a limited ball joint, use mink.ConfigurationLimit")
            dofs.append(model.jnt_dofadr[jnt])
            qadr.append(model.jnt_qposadr[jnt])
            lower.append(model.jnt_range[jnt, 0])
            upper.append(model.jnt_range[jnt, 1])
        self.qadr, self.dofs = np.array(qadr), np.array(dofs)
        self.lower, self.upper, self.gain = np.array(lower), np.array(upper), gain
        rows = np.eye(model.nv)[np.array(dofs)]
        self.G = np.vstack([rows, -rows])

    def compute_qp_inequalities(self, configuration, dt):
        q = configuration.q[self.qadr]
        return mink.Constraint(G=self.G, h=np.concatenate([self.gain * (self.upper - q), self.gain * (q - self.lower)]))


class FloorLimit(mink.Limit):
    """Every bottom corner of each foot box stays at z >= 0 (linearised each iteration).
    A corner's Jacobian row comes from its foot's body Jacobian (v_corner = v_origin +
    omega x r): one mj_jacBody per foot near the floor instead of one mj_jac per corner."""

    def __init__(self, sim: SimHumanoid, band: float = 0.05):
        self.sim, self.band = sim, band
        self.bodies = [sim.body_id[b] for b in FEET]
        self.jac = np.zeros((len(self.bodies), 6, sim.model.nv))
        self.sole_t = sim.sole.T.copy()

    def rows(self, model: mujoco.MjModel, data: mujoco.MjData, foot_jacobians: np.ndarray | None = None):
        """(G, h) of the corners within ``band`` of the floor, or (None, None).
        ``foot_jacobians``: the feet's body Jacobians (feet, 6, nv: linear, angular rows) at
        this configuration when the caller has them (the frame tasks do)."""
        xpos, xmat = data.xpos[self.bodies], data.xmat[self.bodies].reshape(-1, 3, 3)
        corners = xpos[:, None] + np.matmul(xmat, self.sole_t).transpose(0, 2, 1)   # (feet, 4, 3)
        near = corners[..., 2] < self.band        # only corners near the floor enter the QP
        if not near.any():
            return None, None
        jac = foot_jacobians
        if jac is None:
            jac = self.jac
            for f, b in enumerate(self.bodies):
                mujoco.mj_jacBody(model, data, jac[f, :3], jac[f, 3:], b)
        r = corners - xpos[:, None]
        # z row of (J_p - [r]x J_r) per corner: J_p[2] + r_y J_r[0] - r_x J_r[1]
        rows = jac[:, None, 2] + r[..., 1:2] * jac[:, None, 3] - r[..., 0:1] * jac[:, None, 4]
        return -rows[near], corners[near][:, 2]

    def compute_qp_inequalities(self, configuration, dt):
        G, h = self.rows(configuration.model, configuration.data)
        return mink.Constraint() if G is None else mink.Constraint(G=G, h=h)


class FrameTasks:
    """Every frame task of the solve as one mink task: for each tracked body (or the paddle
    site) the same error, Jacobian and weights as a mink.FrameTask with that position and
    orientation cost (mink's own native SE(3) routines), stacked in one residual and built
    in one pass. mink's per-task path spends most of an IK iteration in Python around
    those routines (frame look-ups, SE3 objects, one residual per task);
    tests/test_mocap_retarget.py checks the QP matches mink's FrameTasks'."""

    def __init__(self, sim: SimHumanoid, cfg: RetargetConfig):
        self.names = sorted(set(cfg.position_cost) | set(cfg.orientation_cost))   # a fixed order
        self.frames = []    # (is_site, id)
        rows = []
        for b in self.names:
            if b == "paddle":
                self.frames.append((True, int(sim.index.paddle_site_id)))
            else:
                self.frames.append((False, sim.body_id[b]))
            rows.append([cfg.position_cost.get(b, 0.0)] * 3 + [cfg.orientation_cost.get(b, 0.0)] * 3)
        cost = np.array(rows, float).ravel()
        self.keep = np.flatnonzero(cost > 0)       # rows of zero cost add nothing to the QP
        self.cost = cost[self.keep]
        self.targets = np.zeros((len(self.names), 7))
        self.targets[:, 0] = 1.0
        self._jac = np.zeros((len(self.names), 6, sim.model.nv))

    def set_targets(self, poses: np.ndarray) -> None:
        """Target poses (len(names), 7) as wxyz_xyz, in ``names`` order."""
        self.targets[:] = poses

    def compute_qp_residual(self, configuration):
        m, d = configuration.model, configuration.data
        n = len(self.frames)
        err, jlog, rot = np.empty((n, 6)), np.empty((n, 6, 6)), np.empty((n, 3, 3))
        jac = self._jac
        for k, (is_site, fid) in enumerate(self.frames):
            if is_site:
                xmat, xpos = d.site_xmat[fid], d.site_xpos[fid]
                mujoco.mj_jacSite(m, d, jac[k, :3], jac[k, 3:], fid)
            else:
                xmat, xpos = d.xmat[fid], d.xpos[fid]
                mujoco.mj_jacBody(m, d, jac[k, :3], jac[k, 3:], fid)
            rot[k] = xmat.reshape(3, 3)
            target = self.targets[k]
            if _native is not None:
                frame = _native.xmat_xpos_to_wxyz_xyz(xmat, xpos)
                err[k] = _native.se3_rminus(target, frame)
                jlog[k] = _native.se3_jlog(_native.se3_inverse_multiply(target, frame))
            else:
                frame = mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(rot[k]), xpos)
                goal = mink.SE3(wxyz_xyz=target)
                err[k] = goal.minus(frame)
                jlog[k] = (goal.inverse() @ frame).jlog()
        # body Jacobians (mink: the adjoint of the frame's inverse rotation, i.e. R^T on the
        # linear and the angular rows), then d(error)/dq = -jlog @ body Jacobian, all at once
        body = np.matmul(np.repeat(rot.transpose(0, 2, 1), 2, axis=0), jac.reshape(n * 2, 3, -1)).reshape(n, 6, -1)
        full = -np.matmul(jlog, body)
        weighted_error = self.cost * -err.ravel()[self.keep]
        weighted_jacobian = self.cost[:, None] * full.reshape(-1, m.nv)[self.keep]
        return weighted_jacobian, weighted_error, 0.0


class Solver:
    """Per-frame differential IK on one humanoid model, warm-started frame to frame."""

    def __init__(self, sim: SimHumanoid, cfg: RetargetConfig):
        self.sim, self.cfg = sim, cfg
        m = sim.model
        self.conf = mink.Configuration(m)
        self.frames = FrameTasks(sim, cfg)
        self.posture = mink.PostureTask(m, cost=cfg.posture_cost)
        q0 = m.qpos0.copy()
        q0[sim.index.qpos_adr] = humanoid.DEFAULT_POSE
        self.posture.set_target(q0)
        self.q_default = q0
        self.smooth = mink.PostureTask(m, cost=cfg.smooth_cost)
        self.limits = [HingeLimits(m), FloorLimit(sim)]
        self.task_list = [self.frames, self.posture]   # the same QP through mink (tests)
        # the posture tasks act on every dof but the free root's (mink.PostureTask)
        hinges = [j for j in range(m.njnt) if int(m.jnt_type[j]) != int(mujoco.mjtJoint.mjJNT_FREE)]
        self.posture_dof = np.array([m.jnt_dofadr[j] for j in hinges])
        self.posture_qadr = np.array([m.jnt_qposadr[j] for j in hinges])
        self._no_rows = np.zeros((0, m.nv))
        # the feet's rows in the frame tasks, whose Jacobians the floor limit reuses
        self._foot_rows = (np.array([self.frames.names.index(f) for f in FEET])
                           if all(f in self.frames.names for f in FEET) else None)
        # the speed cap's limbs as one padded index table: a max per limb in one call
        width = max(len(idx) for idx in _LIMBS)
        self._limb_joints = np.array([np.pad(idx, (0, width - len(idx)), mode="edge") for idx in _LIMBS])
        self._limb_mask = np.array([np.arange(width) < len(idx) for idx in _LIMBS])
        # the posture tasks' weights (cost squared) on the QP diagonal, with the damping
        self._posture_w, self._smooth_w = cfg.posture_cost ** 2, cfg.smooth_cost ** 2
        self._diag = np.full(m.nv, cfg.damping)
        self._diag[self.posture_dof] += self._posture_w
        self._diag_smooth = self._diag.copy()
        self._diag_smooth[self.posture_dof] += self._smooth_w

    def _poses(self, tg: Targets, frames: range) -> np.ndarray:
        """Target poses (len(frames), tasks, 7) as mink's wxyz_xyz, in FrameTasks order, converted in one go."""
        sel = np.asarray(frames)
        poses = {}
        for b in self.frames.names:
            if b == "paddle":
                pos, rot = tg.paddle_pos[sel], tg.paddle_rot[sel]
            else:
                pos = tg.pos[sel, KEY_INDEX[b]]
                rot = tg.rot[sel, ROT_INDEX[b]] if b in ROT_INDEX else np.broadcast_to(np.eye(3), (len(sel), 3, 3))
            poses[b] = np.concatenate([quat_wxyz(rot), pos], axis=-1)
        return np.stack([poses[b] for b in self.frames.names], axis=1)

    def velocity(self, smooth_target: np.ndarray | None = None, floor: bool = True) -> np.ndarray:
        """One Gauss-Newton step's joint velocity: the QP mink.solve_ik builds for the frame
        tasks, the posture task (and the smoothing one), the joint limits and the floor limit,
        assembled here and handed to daqp directly. The posture tasks add a constant diagonal;
        the joint limits are daqp's simple bounds, not 62 inequality rows; mink's per-call
        wrapping (limit checks, task lists, qpsolvers' problem) is skipped.
        tests/test_mocap_retarget.py checks the velocity equals mink.solve_ik's."""
        conf, nv = self.conf, self.sim.model.nv
        W, e, _ = self.frames.compute_qp_residual(conf)
        H = W.T @ W
        c = -(e @ W)
        q = conf.q
        pd, pq = self.posture_dof, self.posture_qadr
        c[pd] += self._posture_w * (q[pq] - self.q_default[pq])
        if smooth_target is None:
            H.flat[:: nv + 1] += self._diag
        else:
            H.flat[:: nv + 1] += self._diag_smooth
            c[pd] += self._smooth_w * (q[pq] - smooth_target[pq])
        hinge = self.limits[0]
        qh = q[hinge.qadr]
        feet = None if self._foot_rows is None else self.frames._jac[self._foot_rows]
        G, h = self.limits[1].rows(self.sim.model, conf.data, feet) if floor else (None, None)
        m = 0 if G is None else len(h)
        bupper, blower = np.empty(nv + m), np.full(nv + m, -1e30)
        bupper[:nv] = 1e30
        bupper[hinge.dofs] = hinge.gain * (hinge.upper - qh)
        blower[hinge.dofs] = hinge.gain * (hinge.lower - qh)
        if m:
            bupper[nv:] = h
        else:
            G = self._no_rows
        x, _, exitflag, _ = daqp.solve(H, c, G, bupper, blower, np.zeros(nv + m, dtype=np.intc))
        if exitflag > 0:
            return x
        if floor:   # infeasible linearisation: retry with joint limits only
            return self.velocity(smooth_target, floor=False)
        raise mink.NoSolutionFound("daqp")

    def _step(self, n_iter: int, smooth_target: np.ndarray | None = None, tol: float = 0.0) -> int:
        """Up to ``n_iter`` Gauss-Newton steps; stop early once a step moves no coordinate more
        than ``tol`` (rad or m): the cold start converges in far fewer steps than its budget.
        Returns the steps taken."""
        for k in range(n_iter):
            v = self.velocity(smooth_target)
            self.conf.integrate_inplace(v, 1.0)
            if tol > 0 and np.abs(v).max() < tol:
                return k + 1
        return n_iter

    def _limit_speed(self, prev: np.ndarray, q: np.ndarray, fps: float) -> np.ndarray:
        """Scale each limb's step so no joint moves faster than max_joint_speed."""
        step = q - prev
        cap = self.cfg.max_joint_speed / fps
        peaks = np.abs(step[self._limb_joints]).max(axis=1, initial=0.0, where=self._limb_mask)
        over = peaks > cap
        self.last_capped = bool(over.any())
        if self.last_capped:
            for idx, peak in zip(np.array(_LIMBS, dtype=object)[over], peaks[over]):
                step[idx] *= cap / peak
        return prev + step

    def solve(self, tg: Targets, frames: range) -> np.ndarray:
        """qpos (len(frames), nq) for the given source frames, in order."""
        sim, adr = self.sim, self.sim.index.qpos_adr
        lo, hi = humanoid.JOINT_RANGES[:, 0], humanoid.JOINT_RANGES[:, 1]
        out = np.empty((len(frames), sim.model.nq))
        self.capped_frames = np.zeros(len(frames), bool)   # frames whose step the speed cap slowed
        poses = self._poses(tg, frames)
        n_iter = max(self.cfg.iterations, int(np.ceil(self.cfg.iteration_rate_hz / tg.fps - 1e-9)))
        for j, k in enumerate(frames):
            self.frames.set_targets(poses[j])
            if j == 0:   # cold start: the default pose under the pelvis target
                q = self.q_default.copy()
                q[:3] = tg.pos[k, KEY_INDEX["pelvis"]]
                q[3:7] = quat_wxyz(tg.rot[k, ROT_INDEX["pelvis"]])
                self.conf.update(q)
                self.cold_start_steps = self._step(self.cfg.first_iterations, None, self.cfg.first_tolerance)
            else:
                self._step(n_iter, out[j - 1] if self.cfg.smooth_cost > 0 else None)
            q = self.conf.q.copy()
            if j > 0:
                q[adr] = self._limit_speed(out[j - 1][adr], q[adr], tg.fps)
                self.capped_frames[j] = self.last_capped
            q[adr] = np.clip(q[adr], lo, hi)
            # post-fix for what the linearised floor limit let through: lift the root
            if not np.array_equal(q, self.conf.q):   # the cap or the clip moved it
                self.conf.update(q)
            d = self.conf.data
            feet = self.limits[1].bodies
            low = float(np.einsum("kj,fij->fki", sim.sole, d.xmat[feet].reshape(-1, 3, 3))[..., 2].min(axis=1)
                        .__add__(d.xpos[feet, 2]).min())
            if low < 0.0:
                q[2] -= low
                self.conf.update(q)
            out[j] = q
        return out
