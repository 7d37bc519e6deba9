"""The floor of the error against the capture (pipeline/mocap/retarget/capture_floor.py).

The per-frame solve of the measure itself: exact where the sim can sit on the capture,
never above its start pose, within the joint limits and above the floor, below the
shipped solve on a fixture clip; on the real CMU walk (skipped without the file) above
the issue's 5 cm, the figure of docs/results/2026-12-24-mocap-real.md.
"""
from __future__ import annotations

import os
from pathlib import Path

import mujoco
import numpy as np
import pytest

from pipeline.mocap.retarget.capture_floor import CaptureFloor, motion_qpos
from pipeline.mocap.retarget.maps import KEY_BODIES
from pipeline.mocap.retarget.motion import motion_arrays
from pipeline.mocap.retarget.sim_humanoid import SimHumanoid
from world import humanoid

ORDER = [humanoid.BODY_NAMES.index(b) for b in KEY_BODIES]


@pytest.fixture(scope="module")
def sim():
    return SimHumanoid()


def _pose(sim, rng, spread=0.25):
    """A standing pose: the default joints moved by up to ``spread`` rad, within the limits, the feet above the floor."""
    q = sim.model.qpos0.copy()
    adr = sim.index.qpos_adr
    lo, hi = humanoid.JOINT_RANGES[:, 0], humanoid.JOINT_RANGES[:, 1]
    q[adr] = np.clip(humanoid.DEFAULT_POSE + rng.uniform(-spread, spread, len(adr)), lo + 0.05, hi - 0.05)
    q[2] = 1.2
    q[3:7] = [np.cos(0.3), 0.0, 0.0, np.sin(0.3)]   # turned 0.6 rad about z
    return q


def _keypoints(sim, q):
    return sim.fk(q[None])[0][0, ORDER]


def test_a_pose_the_sim_can_take_is_found_exactly(sim):
    rng = np.random.default_rng(0)
    goal = _pose(sim, rng)
    start = goal.copy()
    start[sim.index.qpos_adr] += rng.uniform(-0.15, 0.15, len(sim.index.qpos_adr))
    start[:3] += [0.05, -0.04, 0.03]
    floor = CaptureFloor(sim, iterations=60)
    q, dist = floor.solve_frame(_keypoints(sim, goal), start)
    start_dist = np.linalg.norm(_keypoints(sim, start) - _keypoints(sim, goal), axis=-1)
    assert start_dist.mean() > 0.03
    assert dist.mean() < 2e-3, dist          # from several cm to within 2 mm
    assert np.allclose(dist, np.linalg.norm(_keypoints(sim, q) - _keypoints(sim, goal), axis=-1), atol=1e-9)


def test_never_above_its_start_and_bounded_by_the_rigid_hips(sim):
    """A capture with hips 20 cm wider than the sim's (rigid in its pelvis): the two hip
    joints are then at least 20 cm from their targets summed (triangle inequality), so the
    mean over the 15 bodies cannot go below 20/15 cm; the floor is above that and below the start."""
    goal = _keypoints(sim, _pose(sim, np.random.default_rng(1)))
    right, left = KEY_BODIES.index("right_thigh"), KEY_BODIES.index("left_thigh")
    across = (goal[left] - goal[right]) / np.linalg.norm(goal[left] - goal[right])
    goal[right] -= 0.1 * across
    goal[left] += 0.1 * across
    start = _pose(sim, np.random.default_rng(2))
    q, dist = CaptureFloor(sim).solve_frame(goal, start)
    start_dist = np.linalg.norm(_keypoints(sim, start) - goal, axis=-1).mean()
    assert 0.2 / 15 - 1e-6 <= dist.mean() < start_dist
    assert dist[right] + dist[left] >= 0.2 - 1e-6
    assert dist.mean() < 0.2 / 15 + 0.01     # and not far above it: the rest of the body still fits


def test_joint_limits_and_the_floor_hold(sim):
    """Targets 8 cm below the floor, arms bent past their limits: the floor pose stays within
    the joint ranges with no foot corner below z = 0."""
    goal = _keypoints(sim, _pose(sim, np.random.default_rng(3)))
    goal[:, 2] -= goal[:, 2].min() + 0.08
    floor = CaptureFloor(sim)
    q, dist = floor.solve_frame(goal, _pose(sim, np.random.default_rng(4)))
    joints = q[sim.index.qpos_adr]
    assert (joints >= humanoid.JOINT_RANGES[:, 0] - 1e-9).all() and (joints <= humanoid.JOINT_RANGES[:, 1] + 1e-9).all()
    data = mujoco.MjData(sim.model)
    data.qpos[:] = q
    mujoco.mj_kinematics(sim.model, data)
    pos, quat = data.xpos[sim.index.body_ids][None], data.xquat[sim.index.body_ids][None]
    assert sim.sole_heights(pos, quat)[0] >= -1e-9
    assert dist.mean() > 0.02     # the feet cannot follow the targets down


def test_motion_qpos_round_trip(sim):
    rng = np.random.default_rng(5)
    q = np.stack([_pose(sim, rng) for _ in range(3)])
    back = motion_qpos(sim, motion_arrays(sim, q, 120.0))
    assert np.allclose(back, q, atol=1e-12)


def test_floor_is_below_the_shipped_solve_on_a_fixture_clip(sim):
    from tests.test_mocap_retarget import _segments, _synth, bvh_clip
    from pipeline.mocap.retarget.clip import retarget_clip

    skel, motion = _synth(("forehand_drive",))
    segs = _segments(motion, len(motion.time))
    motions, tg, _ = retarget_clip(bvh_clip(skel, motion), segs, sim=sim)
    m = motions[0]
    local = np.arange(0, m.quality["n_frames"], 8)
    frames = m.segment["start_frame"] + local
    shipped = np.linalg.norm(m.source["body_pos"][local][:, ORDER] - tg.raw[frames], axis=-1)
    _, best = CaptureFloor(sim).solve(tg.raw[frames], motion_qpos(sim, m.source)[local])
    assert (best.mean(axis=1) <= shipped.mean(axis=1) + 1e-12).all()
    assert best.mean() < shipped.mean() - 0.002        # the shipped solve is not the floor


def test_real_cmu_walk_floor_is_above_5_cm():
    """The CMU walk's short trunk (docs/results, eighth session): even the per-frame optimum
    of the measure is above the issue's 5 cm; the shipped solve 0.5-0.8 cm above that."""
    path = Path(os.environ.get("TT_MOCAP_REAL", "/work/data/mocap_real")) / "pybvh_cmu_12_01_walk.bvh"
    if not path.is_file():
        pytest.skip(f"real capture not found at {path} (set TT_MOCAP_REAL)")
    from data_schemas import base
    from pipeline.mocap.ingest import read_capture
    from pipeline.mocap.retarget.cli import _whole_segment
    from pipeline.mocap.retarget.clip import retarget_clip

    sim = SimHumanoid()
    clip = read_capture(path)
    art = base.Artifact("mocap_clip", clip.meta, clip.arrays)
    motions, tg, _ = retarget_clip(art, [_whole_segment(art)], sim=sim)
    m = motions[0]
    local = np.arange(0, m.quality["n_frames"], 10)
    shipped = np.linalg.norm(m.source["body_pos"][local][:, ORDER] - tg.raw[local], axis=-1).mean()
    _, best = CaptureFloor(sim).solve(tg.raw[local], motion_qpos(sim, m.source)[local], chain=False)
    assert 5.3 < best.mean() * 100 < 6.3, best.mean()
    assert 0.3 < (shipped - best.mean()) * 100 < 1.0
