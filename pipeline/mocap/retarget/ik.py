"""Per-frame differential IK with mink on the free-root humanoid.

Directly on the MuJoCo hinge chains (no Euler conversion anywhere): frame tasks (mink's
FrameTask, stacked into one task) for pelvis, hands, feet and the paddle site (position
+ orientation), torso and head (orientation), elbows and knees (position), a weak
posture task; joint limits (mink ConfigurationLimit's rows, then a clip) and a floor limit
(each foot-box corner at z >= 0, a linear inequality in the QP, plus a root lift for
what linearisation lets through); a cold start stopped once converged, then a warm start
from the previous frame, RetargetConfig.iterations per frame; a per-limb joint speed cap.
The QP is mink.solve_ik's, assembled by ``Solver.velocity`` (the joint limits as daqp's
simple bounds) and solved with daqp directly; or, for a batch of strokes solved in
lockstep (``Solver.solve_batch``, ``Solver.velocities``), assembled in numpy over the
whole batch and solved from an active-set guess checked by its optimality conditions,
daqp where the check fails.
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
from pipeline.mocap.retarget.se3_batch import conj, log_and_jlog, quat_mul, skew
from pipeline.mocap.retarget.sim_humanoid import FEET, SimHumanoid
from pipeline.mocap.retarget.targets import Targets
from world import humanoid

# Joint indices (JOINT_NAMES order) per limb / chain, for the per-limb speed limit.
_LIMBS = [np.array([i for i, n in enumerate(humanoid.JOINT_NAMES) if n.startswith(group)])
          for group in (("abdomen",), ("neck",), ("right_shoulder", "right_elbow", "right_wrist"),
                        ("left_shoulder", "left_elbow"), ("right_hip", "right_knee", "right_ankle"),
                        ("left_hip", "left_knee", "left_ankle"))]


BATCH_MIN = 4   # strokes from which solve_batch runs them in lockstep (fewer: one by one)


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


def dof_mask(model: mujoco.MjModel, body: int) -> np.ndarray:
    """(nv,) 1 for the dofs that move ``body`` (its own and its ancestors': mj_jac's chain), else 0."""
    mask = np.zeros(model.nv)
    while body > 0:
        mask[model.body_dofadr[body]:model.body_dofadr[body] + model.body_dofnum[body]] = 1.0
        body = model.body_parentid[body]
    return mask


class KinematicState:
    """What the IK reads of a batch of configurations (MjData after mj_kinematics and
    mj_comPos), stacked once per iteration: body positions (B, nbody, 3), quaternions,
    rotations (B, nbody, 3, 3), the sites' positions and rotations, the dofs' motion axes
    ``cdof_t`` (B, 6, nv: angular then linear rows, MuJoCo's cdof transposed) and the root
    subtree's centre of mass (B, 3).

    A point p on a body has the world Jacobian mj_jac gives: angular rows cdof_t[:3], linear
    rows cdof_t[3:] + cdof_t[:3] x (p - com), over the body's dofs; as a (3, 6) coefficient
    matrix on cdof_t that is [-[p - com]x, I], so every Jacobian row of the solve is one
    small matrix times cdof_t."""

    def __init__(self, datas: list, root: int):
        self.xpos = np.stack([d.xpos for d in datas])
        self.xquat = np.stack([d.xquat for d in datas])
        self.xmat = np.stack([d.xmat for d in datas]).reshape(len(datas), -1, 3, 3)
        self.site_xpos = np.stack([d.site_xpos for d in datas])
        self.site_xmat = np.stack([d.site_xmat for d in datas]).reshape(len(datas), -1, 3, 3)
        self.cdof_t = np.swapaxes(np.stack([d.cdof for d in datas]), 1, 2)
        self.com = np.stack([d.subtree_com[root] for d in datas])


class FloorLimit(mink.Limit):
    """Every bottom corner of each foot box stays at z >= 0 (linearised each iteration).
    A corner's Jacobian row comes from its foot's body Jacobian (v_corner = v_origin +
    omega x r): one mj_jacBody per foot near the floor instead of one mj_jac per corner;
    for a batch of configurations (``batch_rows``) each corner's point Jacobian from
    KinematicState's cdof_t."""

    def __init__(self, sim: SimHumanoid, band: float = 0.05):
        self.sim, self.band = sim, band
        self.bodies = [sim.body_id[b] for b in FEET]
        self.jac = np.zeros((len(self.bodies), 6, sim.model.nv))
        self.sole_t = sim.sole.T.copy()
        n = len(sim.sole)
        self.mask = np.repeat(np.array([dof_mask(sim.model, b) for b in self.bodies]), n, axis=0)   # (corners, nv)
        self.root = int(sim.model.body_rootid[self.bodies[0]])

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

    def batch_rows(self, state: KinematicState):
        """Each corner's z velocity row (B, corners, nv), its height (B, corners) and whether
        it is within ``band`` of the floor (B, corners; only those enter the QP, as
        -row v <= height)."""
        foot_pos, foot_rot = state.xpos[:, self.bodies], state.xmat[:, self.bodies]
        corners = (foot_pos[:, :, None] + np.swapaxes(foot_rot @ self.sole_t, -1, -2)).reshape(len(foot_pos), -1, 3)
        arm = corners - state.com[:, None]
        # z of (linear - arm x angular): coefficients (arm_y, -arm_x, 0, 0, 0, 1) on cdof_t
        coef = np.zeros(corners.shape[:2] + (6,))
        coef[..., 0], coef[..., 1], coef[..., 5] = arm[..., 1], -arm[..., 0], 1.0
        heights = corners[..., 2]
        return (coef @ state.cdof_t) * self.mask, heights, heights < self.band

    def compute_qp_inequalities(self, configuration, dt):
        G, h = self.rows(configuration.model, configuration.data)
        return mink.Constraint() if G is None else mink.Constraint(G=G, h=h)


class FrameTasks:
    """Every frame task of the solve as one mink task: for each tracked body (or the paddle
    site) the same error, Jacobian and weights as a mink.FrameTask with that position and
    orientation cost (mink's own native SE(3) routines), stacked in one residual and built
    in one pass. mink's per-task path spends most of an IK iteration in Python around
    those routines (frame look-ups, SE3 objects, one residual per task). For many
    configurations at once (strokes solved in lockstep) ``batch_residual`` forms the same
    residual in numpy over all of them (se3_batch's log and jlog, Jacobians from
    KinematicState's cdof_t). tests/test_mocap_retarget.py checks the first against mink's
    FrameTasks, tests/test_mocap_ik_batch.py the batch against the first."""

    def __init__(self, sim: SimHumanoid, cfg: RetargetConfig):
        position_cost = {b: cfg.position_cost.get(b, 0.0) + cfg.capture_position_cost.get(b, 0.0)
                         for b in set(cfg.position_cost) | set(cfg.capture_position_cost)}
        self.names = sorted(set(position_cost) | set(cfg.orientation_cost))   # a fixed order
        self.frames = []    # (is_site, id)
        rows = []
        for b in self.names:
            if b == "paddle":
                self.frames.append((True, int(sim.index.paddle_site_id)))
            else:
                self.frames.append((False, sim.body_id[b]))
            rows.append([position_cost.get(b, 0.0)] * 3 + [cfg.orientation_cost.get(b, 0.0)] * 3)
        cost = np.array(rows, float).ravel()
        self.keep = np.flatnonzero(cost > 0)       # rows of zero cost add nothing to the QP
        self.cost = cost[self.keep]
        self.targets = np.zeros((len(self.names), 7))
        self.targets[:, 0] = 1.0
        self._jac = np.zeros((len(self.names), 6, sim.model.nv))
        # for batch_residual: each frame as its body and, for the site, a fixed pose on it
        m = sim.model
        self.body = np.array([int(m.site_bodyid[i]) if site else i for site, i in self.frames])
        self.sites = [k for k, (site, _) in enumerate(self.frames) if site]
        self.site_ids = [self.frames[k][1] for k in self.sites]
        # q -> q (x) site_quat as a matrix on the right: the site's quaternion from its body's
        self.site_right = np.array([quat_mul(np.eye(4)[i], m.site_quat[sid]) for sid in self.site_ids
                                    for i in range(4)]).reshape(len(self.sites), 4, 4)
        self.mask = np.array([dof_mask(m, b) for b in self.body])[self.keep // 6]   # per QP row
        # RetargetConfig.reach_at_sim: (hand task, shoulder body, reach, paddle task or -1) per side
        self.reach = []
        if cfg.reach_at_sim > 0:
            for side in ("right", "left"):
                hand = f"{side}_hand"
                if hand not in self.names:
                    continue
                arm = np.linalg.norm(sim.offset[f"{side}_lower_arm"]) + np.linalg.norm(sim.offset[hand])
                paddle = self.names.index("paddle") if side == "right" and "paddle" in self.names else -1
                self.reach.append((self.names.index(hand), sim.body_id[f"{side}_upper_arm"],
                                   cfg.reach_at_sim * arm, paddle))
        roots = {int(m.body_rootid[b]) for b in self.body}
        if len(roots) != 1:
            raise ValueError("the tracked frames are on more than one kinematic tree")
        self.root = roots.pop()

    def within_reach(self, xpos: np.ndarray, target_pos: np.ndarray) -> np.ndarray:
        """Target positions (B, tasks, 3) with each hand's within ``reach`` of the sim's own
        shoulder in body positions ``xpos`` (B, nbody, 3), the paddle's moved with the right
        hand's (RetargetConfig.reach_at_sim). A hand target beyond the arm's reach of where
        the shoulder is asks for a straight arm and more, and the IK swings the elbow between
        two poses at the speed cap (targets._within_reach, for a shoulder target fixed ahead)."""
        if not self.reach:
            return target_pos
        out = target_pos.copy()
        for hand, shoulder, reach, paddle in self.reach:
            base = xpos[:, shoulder]
            d = out[:, hand] - base
            dist = np.linalg.norm(d, axis=-1, keepdims=True)
            moved = np.where(dist > reach, base + d * (reach / np.maximum(dist, 1e-12)), out[:, hand])
            if paddle >= 0:
                out[:, paddle] += moved - out[:, hand]
            out[:, hand] = moved
        return out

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

    def batch_residual(self, state: KinematicState, target_quat: np.ndarray, target_pos: np.ndarray,
                       target_rot: np.ndarray):
        """Weighted Jacobians (B, rows, nv) and errors (B, rows) of the stacked task in each
        configuration of ``state``, for targets (B, tasks, 4 / 3 / 3x3)."""
        batch = len(state.com)
        rot = state.xmat[:, self.body]
        pos = state.xpos[:, self.body]
        quat = state.xquat[:, self.body]
        if self.sites:   # the site's pose as MuJoCo has it, its quaternion from its body's
            pos[:, self.sites] = state.site_xpos[:, self.site_ids]
            rot[:, self.sites] = state.site_xmat[:, self.site_ids]
            quat[:, self.sites] = np.einsum("bki,kij->bkj", quat[:, self.sites], self.site_right)
        # the error log(T_target^-1 T_frame) and its jlog = [[L, -M], [0, L]]
        xi, lji, m_block = log_and_jlog(quat_mul(conj(target_quat), quat),
                                        np.einsum("bkji,bkj->bki", target_rot, pos - target_pos))
        # d(error)/dq = -jlog @ [R^T J_p; R^T J_r] with J_p = [-[p - com]x, I] cdof_t and
        # J_r = [I, 0] cdof_t: coefficients [[M R^T + L R^T [p - com]x, -L R^T], [-L R^T, 0]]
        rot_t = np.swapaxes(rot, -1, -2)
        lr = lji @ rot_t
        coef = np.zeros((batch, len(self.frames), 6, 6))
        coef[:, :, :3, :3] = m_block @ rot_t + lr @ skew(pos - state.com[:, None])
        coef[:, :, :3, 3:] = -lr
        coef[:, :, 3:, :3] = -lr
        coef = coef.reshape(batch, -1, 6)[:, self.keep] * self.cost[:, None]
        weighted_jacobian = (coef @ state.cdof_t) * self.mask
        weighted_error = self.cost * xi.reshape(batch, -1)[:, self.keep]
        return weighted_jacobian, weighted_error


class Solver:
    """Per-frame differential IK on one humanoid model, warm-started frame to frame: one
    range of frames at a time (``solve``), or a batch of ranges (strokes, each from its own
    cold start) in lockstep, each numpy step over the whole batch (``solve_batch``): the
    same motions as one by one, to rounding (tests/test_mocap_retarget.py)."""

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
        self._datas: list = []   # one MjData per stroke of a batch (solve_batch), reused
        # a cold start not converged in its budget goes on damped (the smoothing task, no pull)
        self._damped_restart = cfg.smooth_cost > 0 and cfg.first_tolerance > 0

    def _poses(self, tg: Targets, frames: range) -> np.ndarray:
        """Target poses (len(frames), tasks, 7) as mink's wxyz_xyz, in FrameTasks order, converted in one go."""
        quats, positions, _ = self._batch_poses(tg, frames)
        return np.concatenate([quats, positions], axis=-1)

    def velocity(self, smooth_target: np.ndarray | None = None, floor: bool = True) -> np.ndarray:
        """One Gauss-Newton step's joint velocity: the QP mink.solve_ik builds for the frame
        tasks, the posture task (and the smoothing one), the joint limits and the floor limit,
        assembled here and handed to daqp directly. The posture tasks add a constant diagonal;
        the joint limits are daqp's simple bounds, not 62 inequality rows; mink's per-call
        wrapping (limit checks, task lists, qpsolvers' problem) is skipped.
        tests/test_mocap_retarget.py checks the velocity equals mink.solve_ik's."""
        conf, nv = self.conf, self.sim.model.nv
        if self.frames.reach:   # hands within reach of the sim's shoulders where they are now
            saved = self.frames.targets[:, 4:].copy()
            self.frames.targets[:, 4:] = self.frames.within_reach(conf.data.xpos[None], saved[None])[0]
            W, e, _ = self.frames.compute_qp_residual(conf)
            self.frames.targets[:, 4:] = saved
        else:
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

    def _step(self, n_iter: int, smooth_target: np.ndarray | None = None, tol: float = 0.0,
              damp: bool = False) -> int:
        """Up to ``n_iter`` Gauss-Newton steps; stop early once a step moves no coordinate more
        than ``tol`` (rad or m): the cold start converges in far fewer steps than its budget.
        ``damp``: each step's smoothing target the pose it starts from (the smoothing task as a
        damping of the step, no pull). Returns the steps taken; ``converged`` says whether a
        step came under ``tol``."""
        self.converged = False
        for k in range(n_iter):
            v = self.velocity(self.conf.q.copy() if damp else smooth_target)
            self.conf.integrate_inplace(v, 1.0)
            if tol > 0 and np.abs(v).max() < tol:
                self.converged = True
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

    def _batch_poses(self, tg: Targets, frames) -> tuple:
        """Target quaternions (wxyz), positions and rotations (len(frames), tasks, 4 / 3 /
        3x3) in FrameTasks order, converted in one go."""
        sel = np.asarray(frames)
        positions, rotations = [], []
        for b in self.frames.names:
            if b == "paddle":
                pos, rot = tg.paddle_pos[sel], tg.paddle_rot[sel]
            else:
                pos = tg.pos[sel, KEY_INDEX[b]]
                rot = tg.rot[sel, ROT_INDEX[b]] if b in ROT_INDEX else np.broadcast_to(np.eye(3), (len(sel), 3, 3))
            positions.append(pos)
            rotations.append(rot)
        rotations = np.stack(rotations, axis=1)
        return quat_wxyz(rotations), np.stack(positions, axis=1), rotations

    def velocities(self, datas: list, target_quat, target_pos, target_rot,
                   smooth_target: np.ndarray | None = None, floor: bool = True,
                   bound_side: np.ndarray | None = None) -> np.ndarray:
        """One Gauss-Newton step's joint velocity (B, nv) at each configuration in ``datas``:
        the QP mink.solve_ik builds for the frame tasks, the posture task (and the smoothing
        one, towards ``smooth_target`` (B, nq)), the joint limits and the floor limit. The
        posture tasks add a constant diagonal; the joint limits are simple bounds.

        Solved as an active-set guess checked by the optimality conditions: the joints
        ``bound_side`` (B, nv: +1 at the upper limit, -1 at the lower, 0 free; the previous
        step's, updated in place) says are at a limit are held there and the rest solved in
        one batched linear solve; where every free joint is within its limits, every held
        one's gradient pushes against its limit and every floor row holds, that is the QP's
        solution (the KKT conditions of a convex QP); the others go to daqp with all the
        bounds and rows. tests/test_mocap_retarget.py checks the velocity equals
        mink.solve_ik's."""
        nv, batch = self.sim.model.nv, len(datas)
        state = KinematicState(datas, self.frames.root)
        target_pos = self.frames.within_reach(state.xpos, target_pos)
        W, e = self.frames.batch_residual(state, target_quat, target_pos, target_rot)
        H = np.swapaxes(W, 1, 2) @ W
        c = -np.einsum("br,brv->bv", e, W)
        q = np.stack([d.qpos for d in datas])
        pd, pq = self.posture_dof, self.posture_qadr
        c[:, pd] += self._posture_w * (q[:, pq] - self.q_default[pq])
        diag = H.reshape(batch, -1)[:, :: nv + 1]
        if smooth_target is None:
            diag += self._diag
        else:
            diag += self._diag_smooth
            c[:, pd] += self._smooth_w * (q[:, pq] - smooth_target[:, pq])
        hinge = self.limits[0]
        qh = q[:, hinge.qadr]
        upper, lower = np.full((batch, nv), 1e30), np.full((batch, nv), -1e30)
        upper[:, hinge.dofs] = hinge.gain * (hinge.upper - qh)
        lower[:, hinge.dofs] = hinge.gain * (hinge.lower - qh)
        side = np.zeros((batch, nv), np.int8) if bound_side is None else bound_side
        x, ok = self._guess(H, c, upper, lower, side)
        if floor:
            rows, heights, near = self.limits[1].batch_rows(state)
            ok &= ~(near & (-np.einsum("bcv,bv->bc", rows, x) > heights)).any(axis=1)
        for b in np.flatnonzero(~ok):
            x[b], held = self._daqp(H[b], c[b], upper[b], lower[b],
                                    (-rows[b][near[b]], heights[b][near[b]]) if floor else None)
            side[b] = held   # the limits it holds: the next step's guess
        return x

    @staticmethod
    def _guess(H, c, upper, lower, side):
        """The QP's minimiser with the joints ``side`` holds at their limits (+1 upper, -1
        lower) and the rest free, one batched linear solve, and whether it meets the bounds'
        optimality conditions (every free joint within its limits, every held one's gradient
        against its limit). (A second active-set step from a wrong guess, tried, cost more
        than the daqp calls it saved.)"""
        nv = c.shape[1]
        held = side != 0
        value = np.where(side > 0, upper, np.where(side < 0, lower, 0.0))
        free = ~held
        system = H * (free[:, :, None] & free[:, None, :])
        system.reshape(len(c), -1)[:, :: nv + 1] += held
        rhs = np.where(held, value, -c - (H @ value[..., None])[..., 0])
        x = np.linalg.solve(system, rhs[..., None])[..., 0]
        grad = (H @ x[..., None])[..., 0] + c
        ok = ~((free & ((x > upper) | (x < lower))) | ((side > 0) & (grad > 0)) | ((side < 0) & (grad < 0))).any(axis=1)
        return x, ok

    def _daqp(self, H, c, upper, lower, floor_rows):
        """The QP with its bounds and floor rows (daqp); without the floor rows if their
        linearisation is infeasible. Returns the velocity and which joints it holds at a
        limit (the bounds' multipliers' signs: +1 upper, -1 lower)."""
        nv = len(c)
        G, h = floor_rows if floor_rows is not None else (np.zeros((0, nv)), np.zeros(0))
        m = len(h)
        bupper, blower = np.concatenate([upper, h]), np.concatenate([lower, np.full(m, -1e30)])
        x, _, exitflag, info = daqp.solve(H.copy(), c.copy(), np.ascontiguousarray(G), bupper, blower,
                                          np.zeros(nv + m, dtype=np.intc))
        if exitflag > 0:
            return x, np.sign(info["lam"][:nv]).astype(np.int8)
        if floor_rows is not None:   # infeasible linearisation: retry with joint limits only
            return self._daqp(H, c, upper, lower, None)
        raise mink.NoSolutionFound("daqp")

    def _integrate(self, data, v: np.ndarray) -> None:
        m = self.sim.model
        mujoco.mj_integratePos(m, data.qpos, v, 1.0)
        mujoco.mj_kinematics(m, data)
        mujoco.mj_comPos(m, data)

    def _set(self, data, q: np.ndarray) -> None:
        data.qpos[:] = q
        mujoco.mj_kinematics(self.sim.model, data)
        mujoco.mj_comPos(self.sim.model, data)

    def _limit_speed_batch(self, prev: np.ndarray, q: np.ndarray, fps: float):
        """Scale each limb's step so no joint moves faster than max_joint_speed (rows: strokes).
        Returns the joint angles and which rows the cap slowed."""
        step = q - prev
        cap = self.cfg.max_joint_speed / fps
        peaks = np.abs(step[:, self._limb_joints]).max(axis=2, initial=0.0, where=self._limb_mask)
        over = peaks > cap
        for s, limb in zip(*np.nonzero(over)):
            step[s, _LIMBS[limb]] *= cap / peaks[s, limb]
        return prev + step, over.any(axis=1)

    def solve(self, tg: Targets, frames: range) -> np.ndarray:
        """qpos (len(frames), nq) for the given source frames, in order."""
        out = np.empty((len(frames), self.sim.model.nq))
        self.capped_frames = np.zeros(len(frames), bool)   # frames whose step the speed cap slowed
        self._track(tg, frames, out, self.capped_frames)
        return out

    def _track(self, tg: Targets, frames: range, out: np.ndarray, capped: np.ndarray, start: int = 0) -> None:
        """Solve ``frames`` from index ``start`` on into ``out`` (and ``capped``), one at a time
        on ``self.conf``: from a cold start, or (start > 0) on from ``out[start - 1]``."""
        sim, adr = self.sim, self.sim.index.qpos_adr
        lo, hi = humanoid.JOINT_RANGES[:, 0], humanoid.JOINT_RANGES[:, 1]
        poses = self._poses(tg, frames[start:])
        n_iter = max(self.cfg.iterations, int(np.ceil(self.cfg.iteration_rate_hz / tg.fps - 1e-9)))
        if start > 0:
            self.conf.update(out[start - 1])
        for j in range(start, len(frames)):
            k = frames[j]
            self.frames.set_targets(poses[j - start])
            if j == 0:   # cold start: the default pose under the pelvis target
                q = self.q_default.copy()
                q[:3] = tg.pos[k, KEY_INDEX["pelvis"]]
                q[3:7] = quat_wxyz(tg.rot[k, ROT_INDEX["pelvis"]])
                self.conf.update(q)
                cfg = self.cfg
                self.cold_start_steps = self._step(cfg.first_iterations, None, cfg.first_tolerance)
                if not self.converged and self._damped_restart:
                    # not converged (the capture's position tasks can leave Gauss-Newton cycling
                    # between two poses): as many steps again, damped by the smoothing task
                    self.cold_start_steps += self._step(cfg.first_iterations, None, cfg.first_tolerance, damp=True)
            else:
                self._step(n_iter, out[j - 1] if self.cfg.smooth_cost > 0 else None)
            q = self.conf.q.copy()
            if j > 0:
                q[adr] = self._limit_speed(out[j - 1][adr], q[adr], tg.fps)
                capped[j] = self.last_capped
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

    def solve_batch(self, tg: Targets | list[Targets], ranges: list[range]) -> list[np.ndarray]:
        """qpos (len(r), nq) for each range of source frames, each solved from a cold start at
        its first frame as ``solve`` does alone; ``tg``: the targets of all the ranges, or
        one per range (clips of one frame rate). Sets ``capped_frames`` (a bool array per
        range: frames whose step the speed cap slowed) and ``cold_start_steps`` (per range).

        The ranges go in lockstep while at least BATCH_MIN are left (numpy's per-call cost
        is paid back from a few strokes on); the rest go on one by one (``_track``)."""
        tgs = list(tg) if isinstance(tg, (list, tuple)) else [tg] * len(ranges)
        fps = {t.fps for t in tgs}
        if len(fps) > 1:
            raise ValueError(f"solve_batch: ranges of different frame rates {sorted(fps)}")
        n = len(ranges)
        if n < BATCH_MIN:
            out, capped, steps = [], [], []
            for t, r in zip(tgs, ranges):
                out.append(self.solve(t, r))
                capped.append(self.capped_frames)
                steps.append(self.cold_start_steps)
            self.capped_frames, self.cold_start_steps = capped, np.array(steps, int)
            return out
        sim, cfg, adr = self.sim, self.cfg, self.sim.index.qpos_adr
        fps = fps.pop()
        lo, hi = humanoid.JOINT_RANGES[:, 0], humanoid.JOINT_RANGES[:, 1]
        while len(self._datas) < n:
            self._datas.append(mujoco.MjData(sim.model))
        datas = self._datas[:n]
        lengths = np.array([len(r) for r in ranges])
        longest = int(lengths.max()) if n else 0
        out = [np.empty((len(r), sim.model.nq)) for r in ranges]
        self.capped_frames = [np.zeros(len(r), bool) for r in ranges]
        self.cold_start_steps = np.zeros(n, int)
        # target poses on every frame a range covers, each clip's converted once, stacked;
        # row[s, j]: the row of range s's frame j
        quats, positions, rotations, offset = [], [], [], 0
        row = np.zeros((n, longest), np.int32)
        for t in {id(t): t for t in tgs}.values():
            members = [k for k in range(n) if tgs[k] is t]
            frames = np.unique(np.concatenate([np.arange(ranges[k].start, ranges[k].stop) for k in members]))
            for part, store in zip(self._batch_poses(t, frames), (quats, positions, rotations)):
                store.append(part)
            for k in members:
                row[k, :lengths[k]] = offset + np.searchsorted(frames, np.arange(ranges[k].start, ranges[k].stop))
            offset += len(frames)
        t_quat, t_pos, t_rot = np.concatenate(quats), np.concatenate(positions), np.concatenate(rotations)
        n_iter = max(cfg.iterations, int(np.ceil(cfg.iteration_rate_hz / fps - 1e-9)))
        feet = self.limits[1].bodies
        prev = np.zeros((n, sim.model.nq))
        sides = np.zeros((n, sim.model.nv), np.int8)   # each range's joints at a limit (velocities)
        for j in range(longest):
            live = np.flatnonzero(lengths > j)
            if 0 < j and len(live) < BATCH_MIN:   # the last few: on one by one from here
                for s in live:
                    self._track(tgs[s], ranges[s], out[s], self.capped_frames[s], start=j)
                break
            live_datas = [datas[s] for s in live]
            at = row[live, j]
            targets = t_quat[at], t_pos[at], t_rot[at]
            if j == 0:   # cold start: the default pose under the pelvis target, until converged
                for s in live:
                    q = self.q_default.copy()
                    k = ranges[s][0]
                    q[:3] = tgs[s].pos[k, KEY_INDEX["pelvis"]]
                    q[3:7] = quat_wxyz(tgs[s].rot[k, ROT_INDEX["pelvis"]])
                    self._set(datas[s], q)
                running = np.arange(len(live))
                # as _track: those not converged within the budget get as many steps again, damped
                for step in range(cfg.first_iterations * (2 if self._damped_restart else 1)):
                    side = sides[live[running]]
                    here = (np.stack([live_datas[i].qpos for i in running]) if step >= cfg.first_iterations
                            else None)
                    v = self.velocities([live_datas[i] for i in running], *(t[running] for t in targets),
                                        here, bound_side=side)
                    sides[live[running]] = side
                    for i, vel in zip(running, v):
                        self._integrate(live_datas[i], vel)
                    self.cold_start_steps[live[running]] = step + 1
                    if cfg.first_tolerance > 0:
                        running = running[np.abs(v).max(axis=1) >= cfg.first_tolerance]
                        if not len(running):
                            break
            else:
                smooth = prev[live] if cfg.smooth_cost > 0 else None
                for _ in range(n_iter):
                    side = sides[live]
                    v = self.velocities(live_datas, *targets, smooth, bound_side=side)
                    sides[live] = side
                    for d, vel in zip(live_datas, v):
                        self._integrate(d, vel)
            solved = np.stack([d.qpos for d in live_datas])
            q = solved.copy()
            if j > 0:
                q[:, adr], capped = self._limit_speed_batch(prev[live][:, adr], q[:, adr], fps)
                for s, c in zip(live, capped):
                    self.capped_frames[s][j] = c
            q[:, adr] = np.clip(q[:, adr], lo, hi)
            # post-fix for what the linearised floor limit let through: lift the root
            for i in np.flatnonzero((q != solved).any(axis=1)):   # the cap or the clip moved it
                self._set(live_datas[i], q[i])
            xpos = np.stack([d.xpos[feet] for d in live_datas])
            xmat = np.stack([d.xmat[feet] for d in live_datas]).reshape(len(live), len(feet), 3, 3)
            low = (np.einsum("kj,bfij->bfki", sim.sole, xmat)[..., 2].min(axis=2) + xpos[..., 2]).min(axis=1)
            for i in np.flatnonzero(low < 0.0):
                q[i, 2] -= low[i]
                self._set(live_datas[i], q[i])
            prev[live] = q
            for i, s in enumerate(live):
                out[s][j] = q[i]
        return out
