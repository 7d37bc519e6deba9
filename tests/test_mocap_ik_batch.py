"""The retarget IK's lockstep batch (pipeline/mocap/retarget/ik.py Solver.solve_batch,
se3_batch.py): the same SE(3) terms, QP, velocities and motions as the one-at-a-time
solver (itself checked against mink in test_mocap_retarget.py), on fixture strokes."""
from __future__ import annotations

import mink
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.mocap.retarget import ik
from pipeline.mocap.retarget.clip import retarget_clip, retarget_clips
from pipeline.mocap.retarget.config import RetargetConfig
from pipeline.mocap.retarget.rotations import quat_to_matrix, quat_wxyz
from pipeline.mocap.retarget.se3_batch import log_and_jlog, quat_mul
from pipeline.mocap.retarget.sim_humanoid import SimHumanoid
from pipeline.mocap.retarget.source import map_source
from pipeline.mocap.retarget.targets import build_targets
from tests.test_mocap_retarget import _segments, _synth, bvh_clip

SKILLS = ("forehand_drive", "backhand_push", "forehand_smash", "backhand_drive", "forehand_push")


@pytest.fixture(scope="module")
def sim():
    return SimHumanoid()


@pytest.fixture(scope="module")
def five(sim):
    """A clip of five strokes of different lengths (more than BATCH_MIN) and its targets."""
    skel, motion = _synth(SKILLS, seed=4)
    clip = bvh_clip(skel, motion)
    segs = _segments(motion, len(motion.time))
    return clip, segs, build_targets(map_source(clip, sim), sim, RetargetConfig()), (skel, motion)


def _random_poses(rng, n):
    """Unit quaternions at random, near the identity and near a half turn (both signs)."""
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, np.pi, n - 8), [0.0, 1e-7, 1e-5, 3e-3, np.pi - 1e-6, np.pi, 2.0, 0.5]])
    quat = Rotation.from_rotvec(axes * angles[:, None]).as_quat(scalar_first=True)
    quat[::3] *= -1.0
    return quat, rng.normal(0.0, 0.5, (n, 3))


def test_se3_log_and_jlog_are_minks(sim):
    """The batched log and jlog equal mink's SE3.log() and SE3.jlog() pose by pose, through
    the small-angle branches and at the half turn."""
    rng = np.random.default_rng(0)
    quat, trans = _random_poses(rng, 60)
    xi, lji, m_block = log_and_jlog(quat, trans)
    for k in range(len(quat)):
        pose = mink.SE3(wxyz_xyz=np.concatenate([quat[k], trans[k]]))
        jlog = np.block([[lji[k], -m_block[k]], [np.zeros((3, 3)), lji[k]]])
        assert np.allclose(xi[k], pose.log(), rtol=0, atol=1e-12), k
        assert np.allclose(jlog, pose.jlog(), rtol=0, atol=1e-9), k
    a, b = Rotation.random(20, random_state=1), Rotation.random(20, random_state=2)
    product = quat_mul(a.as_quat(scalar_first=True), b.as_quat(scalar_first=True))
    assert np.allclose(quat_to_matrix(product), (a * b).as_matrix(), atol=1e-12)


def _configurations(sim, solver, rng, n, lift=(-0.01, 0.0, 0.02)):
    datas = []
    for k in range(n):
        q = solver.q_default.copy()
        q[sim.index.qpos_adr] += rng.uniform(-0.5, 0.5, len(sim.index.qpos_adr))
        q[2] += lift[k % len(lift)]
        d = mujoco.MjData(sim.model)
        solver._set(d, q)
        datas.append(d)
    return datas


def _targets(solver, rng, datas):
    n_tasks = len(solver.frames.names)
    quat = quat_wxyz(Rotation.random(len(datas) * n_tasks, random_state=rng).as_matrix()).reshape(len(datas), n_tasks, 4)
    pos = rng.normal(0.0, 0.3, (len(datas), n_tasks, 3)) + np.array([d.qpos[:3] for d in datas])[:, None]
    return quat, pos, quat_to_matrix(quat)


def test_batch_residual_and_floor_rows_are_the_per_configuration_ones(sim):
    """FrameTasks.batch_residual over several configurations gives each one's stacked
    residual (mink's compiled SE(3) path, compute_qp_residual) and FloorLimit.batch_rows
    each one's floor rows (from mj_jacBody), at poses on, in and above the floor."""
    solver = ik.Solver(sim, RetargetConfig())
    rng = np.random.default_rng(1)
    datas = _configurations(sim, solver, rng, 4, lift=(-0.02, 0.0, 0.03, 0.5))
    quat, pos, rot = _targets(solver, rng, datas)
    state = ik.KinematicState(datas, solver.frames.root)
    W, e = solver.frames.batch_residual(state, quat, pos, rot)
    rows, heights, near = solver.limits[1].batch_rows(state)
    conf = mink.Configuration(sim.model)
    for b, d in enumerate(datas):
        conf.update(d.qpos.copy())
        solver.frames.set_targets(np.concatenate([quat[b], pos[b]], axis=1))
        W1, e1, _ = solver.frames.compute_qp_residual(conf)
        assert np.allclose(W[b], W1, rtol=0, atol=1e-9) and np.allclose(e[b], e1, rtol=0, atol=1e-9)
        G, h = solver.limits[1].rows(sim.model, conf.data)
        if G is None:
            assert not near[b].any()
        else:
            assert np.allclose(-rows[b][near[b]], G, atol=1e-12) and np.allclose(heights[b][near[b]], h, atol=1e-15)
    assert 0 < near.sum() < near.size and np.abs(e).max() > 1.0   # some corners near the floor, far targets


@pytest.mark.parametrize("smooth", [0.0, 0.05])
def test_batched_velocities_are_mink_solve_ik(sim, smooth):
    """Solver.velocities (the active-set guess checked by the optimality conditions, daqp
    where it fails) gives mink.solve_ik's velocity in every configuration, whether the
    guess of the joints at their limits is right, wrong or empty."""
    cfg = RetargetConfig(smooth_cost=smooth)
    solver = ik.Solver(sim, cfg)
    rng = np.random.default_rng(2)
    datas = _configurations(sim, solver, rng, 6)
    quat, pos, rot = _targets(solver, rng, datas)
    previous = np.array([d.qpos for d in datas])
    previous[:, sim.index.qpos_adr] += 0.1
    smooth_target = previous if smooth else None
    conf = mink.Configuration(sim.model)
    reference = []
    for b, d in enumerate(datas):
        conf.update(d.qpos.copy())
        solver.frames.set_targets(np.concatenate([quat[b], pos[b]], axis=1))
        tasks = list(solver.task_list)
        if smooth:
            solver.smooth.set_target(previous[b])
            tasks.append(solver.smooth)
        reference.append(mink.solve_ik(conf, tasks, 1.0, "daqp", damping=cfg.damping, limits=solver.limits))
    reference = np.array(reference)
    side = np.zeros((len(datas), sim.model.nv), np.int8)
    first = solver.velocities(datas, quat, pos, rot, smooth_target, bound_side=side)
    assert np.allclose(first, reference, rtol=0, atol=1e-7), np.abs(first - reference).max()
    assert (side != 0).any()                  # some joints at a limit: the guess for next time
    again = solver.velocities(datas, quat, pos, rot, smooth_target, bound_side=side)   # the right guess
    wrong = np.where(side == 0, 1, 0).astype(np.int8)
    wrong[:, :6] = 0                          # the free root has no limits
    worse = solver.velocities(datas, quat, pos, rot, smooth_target, bound_side=wrong)
    for v in (again, worse):
        assert np.allclose(v, reference, rtol=0, atol=1e-7), np.abs(v - reference).max()
    assert np.abs(reference).max() > 0.05


@pytest.mark.parametrize("cfg", [RetargetConfig(), RetargetConfig(smooth_cost=0.05)], ids=["default", "smooth"])
def test_lockstep_batch_is_the_one_by_one_solve(sim, five, cfg):
    """Five strokes of different lengths in one lockstep batch (the last few going on one by
    one once fewer than BATCH_MIN are left) are the motions each gives solved alone, to
    1e-7 rad, with the same capped frames and cold-start steps."""
    clip, segs, tg, _ = five
    lead = int(round(cfg.lead_in_s * tg.fps))
    ranges = [range(max(0, s["start_frame"] - lead), s["end_frame"] + 1) for s in segs]
    assert len(ranges) > ik.BATCH_MIN and len({len(r) for r in ranges}) == len(ranges)
    solver = ik.Solver(sim, cfg)
    batch = solver.solve_batch(tg, ranges)
    capped, steps = solver.capped_frames, solver.cold_start_steps
    for k, r in enumerate(ranges):
        alone = solver.solve(tg, r)
        assert np.abs(batch[k] - alone).max() < 1e-7, (k, np.abs(batch[k] - alone).max())
        assert np.array_equal(capped[k], solver.capped_frames) and steps[k] == solver.cold_start_steps
    assert np.abs(np.diff(batch[0][:, 7:], axis=0)).max() > 0.01   # the strokes move


def test_clips_retargeted_together_are_retargeted_apart(sim, five):
    """retarget_clips (every stroke of two clips in one batch) gives each clip's motions and
    quality as retarget_clip alone; clips of two frame rates go in two batches."""
    clip, segs, _, (skel, motion) = five
    other_skel, other_motion = _synth(SKILLS[:3], seed=5)
    other = bvh_clip(other_skel, other_motion, name="other")
    other_segs = _segments(other_motion, len(other_motion.time))
    together = retarget_clips([(clip, segs), (other, other_segs)], sim=sim)
    for (c, s), (motions, _, _) in zip([(clip, segs), (other, other_segs)], together):
        alone, _, _ = retarget_clip(c, s, sim=sim)
        assert [m.name for m in motions] == [m.name for m in alone]
        for m, a in zip(motions, alone):
            assert np.abs(m.source["dof_pos"] - a.source["dof_pos"]).max() < 1e-7
            assert m.quality["mean_capture_error_cm"] == pytest.approx(a.quality["mean_capture_error_cm"], abs=1e-5)
    slow = bvh_clip(other_skel, other_motion, name="slow")
    slow.meta["fps"] = 60.0
    mixed = retarget_clips([(clip, segs), (slow, other_segs[:1])], sim=sim)
    assert len(mixed[0][0]) == len(segs) and len(mixed[1][0]) == 1
    solver = ik.Solver(sim, RetargetConfig())
    with pytest.raises(ValueError, match="different frame rates"):
        tgs = [build_targets(map_source(c, sim), sim, RetargetConfig()) for c in (clip, slow)]
        solver.solve_batch(tgs, [range(0, 5), range(0, 5)])
