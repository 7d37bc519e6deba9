"""The floor of the error against the capture: per frame, the humanoid pose nearest the capture.

The quality report's "error against the capture" is the mean distance of the mapped bodies
(KEY_BODIES, equal weight) from the scaled capture. What no solve can go below, for this
humanoid's proportions and that scaled capture: each frame solved for the measure itself,
over the free root and every hinge within its limits, the feet not below the floor, the
frames independent of each other (no speed cap, no smoothing, no orientation or posture
task). The shipped solve's figure minus this floor is what a better solve could still gain;
the floor itself is what the proportions cost.

The measure is a sum of distances, not of squares: Gauss-Newton steps on the distances
reweighted by their inverse (iteratively reweighted least squares, which minimises the sum
of distances; the first steps unweighted), the joint limits as simple bounds and the foot
corners near the floor as linear rows of one small QP (daqp), a backtracking line search on
the measure and the best pose met kept, so a frame's floor is never above its start pose's.
"""
from __future__ import annotations

import daqp
import mujoco
import numpy as np

from pipeline.mocap.retarget.ik import FloorLimit, HingeLimits
from pipeline.mocap.retarget.maps import KEY_BODIES
from pipeline.mocap.retarget.sim_humanoid import SimHumanoid

LEAST_SQUARES_STEPS = 4    # unweighted steps first: far from the capture the inverse weights mislead
DISTANCE_FLOOR_M = 2e-3    # the reweighting's smallest distance (a body on its point keeps a finite weight)
DAMPING = 1e-5             # Levenberg-Marquardt damping of the QP (m^2 per rad^2)


class CaptureFloor:
    """Per-frame solve of the measure itself on one humanoid model (see the module docstring)."""

    def __init__(self, sim: SimHumanoid, iterations: int = 40, tolerance: float = 1e-5):
        self.sim, self.iterations, self.tolerance = sim, iterations, tolerance
        m = sim.model
        self.data = mujoco.MjData(m)
        self.bodies = np.array([sim.body_id[b] for b in KEY_BODIES])
        self.hinges = HingeLimits(m, gain=1.0)
        self.floor = FloorLimit(sim)
        self.jac = np.zeros((len(self.bodies), 3, m.nv))

    def _set(self, q: np.ndarray) -> None:
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.sim.model, self.data)
        mujoco.mj_comPos(self.sim.model, self.data)

    def _lift(self, q: np.ndarray) -> np.ndarray:
        """``q`` with its joints clipped to their limits and the root raised until no foot corner
        is below the floor (what the linearised rows let through), kinematics set at it."""
        q = q.copy()
        q[self.hinges.qadr] = np.clip(q[self.hinges.qadr], self.hinges.lower, self.hinges.upper)
        self._set(q)
        feet = self.floor.bodies
        corners = self.data.xpos[feet][:, None] + np.einsum(
            "fij,kj->fki", self.data.xmat[feet].reshape(-1, 3, 3), self.sim.sole)
        low = float(corners[..., 2].min())
        if low < 0.0:
            q[2] -= low
            self._set(q)
        return q

    def _distances(self, target: np.ndarray) -> np.ndarray:
        return np.linalg.norm(self.data.xpos[self.bodies] - target, axis=-1)

    def solve_frame(self, target: np.ndarray, q0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pose (nq,) from ``q0`` nearest the keypoints ``target`` (15, 3) in mean distance,
        and each body's distance (15,) there."""
        m, d = self.sim.model, self.data
        q = self._lift(q0)
        dist = self._distances(target)
        best_q, best_dist = q.copy(), dist
        lo, hi, dofs, qadr = self.hinges.lower, self.hinges.upper, self.hinges.dofs, self.hinges.qadr
        for it in range(self.iterations):
            for k, b in enumerate(self.bodies):
                mujoco.mj_jacBody(m, d, self.jac[k], None, b)
            weight = 1.0 if it < LEAST_SQUARES_STEPS else 1.0 / np.maximum(dist, DISTANCE_FLOOR_M)
            residual = d.xpos[self.bodies] - target
            weighted = self.jac * np.sqrt(np.broadcast_to(weight, len(self.bodies)))[:, None, None]
            J = weighted.reshape(-1, m.nv)
            H = J.T @ J
            H.flat[:: m.nv + 1] += DAMPING
            c = J.T @ (residual * np.sqrt(np.broadcast_to(weight, len(self.bodies)))[:, None]).ravel()
            G, h = self.floor.rows(m, d)
            rows = 0 if G is None else len(h)
            upper, lower = np.full(m.nv + rows, 1e30), np.full(m.nv + rows, -1e30)
            upper[dofs], lower[dofs] = hi - q[qadr], lo - q[qadr]
            if rows:
                upper[m.nv:] = h
            v, _, flag, _ = daqp.solve(H, c, np.ascontiguousarray(G if rows else np.zeros((0, m.nv))),
                                       upper, lower, np.zeros(m.nv + rows, dtype=np.intc))
            if flag <= 0:    # an infeasible linearisation of the floor rows: bounds only
                v, _, flag, _ = daqp.solve(H, c, np.zeros((0, m.nv)), upper[:m.nv], lower[:m.nv],
                                           np.zeros(m.nv, dtype=np.intc))
                if flag <= 0:
                    break
            start, start_q, moved = dist.mean(), q, False
            for fraction in (1.0, 0.5, 0.25, 0.125):   # backtracking on the measure itself
                trial = start_q.copy()
                mujoco.mj_integratePos(m, trial, v, fraction)
                trial = self._lift(trial)
                trial_dist = self._distances(target)
                if trial_dist.mean() < start:
                    q, dist, moved = trial, trial_dist, True
                    break
            if not moved:
                self._set(q)
                if it < LEAST_SQUARES_STEPS:   # no least-squares progress: go on reweighted
                    continue
                break
            if dist.mean() < best_dist.mean():
                best_q, best_dist = q.copy(), dist
            if np.abs(v).max() < self.tolerance:
                break
        return best_q, best_dist

    def solve(self, targets: np.ndarray, q_init: np.ndarray, chain: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Every frame of ``targets`` (N, 15, 3) from its pose in ``q_init`` (N, nq) (the shipped
        solve's) and, with ``chain``, also from the previous frame's floor pose; the nearer kept.
        Returns the poses (N, nq) and the distances (N, 15)."""
        out, dists = np.empty_like(q_init), np.empty(targets.shape[:2])
        for k in range(len(targets)):
            q, dist = self.solve_frame(targets[k], q_init[k])
            if chain and k > 0:
                q2, dist2 = self.solve_frame(targets[k], out[k - 1])
                if dist2.mean() < dist.mean():
                    q, dist = q2, dist2
            out[k], dists[k] = q, dist
        return out, dists


def motion_qpos(sim: SimHumanoid, arrays: dict) -> np.ndarray:
    """qpos (N, nq) of a retargeted motion's arrays (motion.motion_arrays)."""
    q = np.tile(sim.model.qpos0, (len(arrays["root_pos"]), 1))
    q[:, :3], q[:, 3:7] = arrays["root_pos"], arrays["root_quat"]
    q[:, sim.index.qpos_adr] = arrays["dof_pos"]
    return q
