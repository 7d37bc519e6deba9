"""The "capture" solve (RetargetConfig.for_solve, `--solve capture`): the capture's own trunk,
shoulder and hip points as position tasks, the hands within reach of the sim's shoulders
at each IK step, a damped restart of a cold start that has not converged; the batch and
the one-at-a-time solver alike; on the two short-trunked real walks (skipped without the
files) the figures of docs/results/2026-12-24-mocap-real.md, eighth session.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from pipeline.mocap.retarget import ik
from pipeline.mocap.retarget.cli import main as retarget_main
from pipeline.mocap.retarget.clip import retarget_clip
from pipeline.mocap.retarget.config import SOLVES, RetargetConfig
from pipeline.mocap.retarget.maps import KEY_INDEX
from pipeline.mocap.retarget.sim_humanoid import SimHumanoid
from pipeline.mocap.retarget.source import map_source
from pipeline.mocap.retarget.targets import build_targets
from tests.test_mocap_ik_batch import SKILLS, _configurations, _targets
from tests.test_mocap_retarget import _save_take, _segments, _synth, bvh_clip

CAPTURED = ("torso", "head", "right_upper_arm", "left_upper_arm", "right_thigh", "left_thigh")


@pytest.fixture(scope="module")
def sim():
    return SimHumanoid()


@pytest.fixture(scope="module")
def take():
    skel, motion = _synth(("forehand_drive", "backhand_push"), seed=3)
    return bvh_clip(skel, motion), _segments(motion, len(motion.time))


def test_presets():
    assert RetargetConfig.for_solve() == RetargetConfig()
    cfg = RetargetConfig.for_solve("capture", smooth_cost=0.3, train_fps=25.0)
    assert cfg.solve == "capture" and cfg.smooth_cost == 0.3 and cfg.train_fps == 25.0
    assert set(cfg.capture_position_cost) == set(CAPTURED) and cfg.reach_at_sim == 0.98 and cfg.reach_margin == 0.0
    assert cfg.orientation_cost["torso"] == 0.2 and cfg.orientation_cost["right_hand"] == 1.0   # the rest kept
    assert RetargetConfig().orientation_cost["torso"] == 2.0          # the default's table is not touched
    with pytest.raises(ValueError, match="unknown solve 'fast'"):
        RetargetConfig.for_solve("fast")
    assert set(SOLVES) == {"default", "capture"}


def test_targets_at_the_capture(sim, take):
    """The captured bodies' targets are the scaled capture's points; the pelvis and feet are
    the default's; the hands are not pulled in towards the rigid shoulder target."""
    clip, _ = take
    src = map_source(clip, sim)
    default = build_targets(src, sim, RetargetConfig())
    capture = build_targets(src, sim, RetargetConfig.for_solve("capture"))
    for body in CAPTURED:
        i = KEY_INDEX[body]
        assert np.array_equal(capture.pos[:, i], capture.raw[:, i])
    apart = [np.abs(default.pos[:, KEY_INDEX[b]] - default.raw[:, KEY_INDEX[b]]).max() for b in CAPTURED]
    assert max(apart) > 0.01       # the default's (rigid offsets) are elsewhere
    for body in ("pelvis", "right_foot", "left_foot", "right_lower_arm"):
        assert np.allclose(capture.pos[:, KEY_INDEX[body]], default.pos[:, KEY_INDEX[body]], rtol=0, atol=1e-12)
    assert np.allclose(capture.pos[:, KEY_INDEX["right_hand"]], capture.raw[:, KEY_INDEX["right_hand"]], rtol=0, atol=1e-12)
    frames = ik.Solver(sim, RetargetConfig.for_solve("capture")).frames
    full = np.zeros(len(frames.names) * 6)
    full[frames.keep] = frames.cost
    for body in CAPTURED:   # a position task of cost 4 each (none of them has one by default)
        k = frames.names.index(body)
        assert np.allclose(full[6 * k:6 * k + 3], 4.0), body


def test_hands_within_reach_of_the_sims_shoulders(sim):
    solver = ik.Solver(sim, RetargetConfig.for_solve("capture"))
    frames = solver.frames
    names = frames.names
    right, left, paddle = names.index("right_hand"), names.index("left_hand"), names.index("paddle")
    reach = {side: 0.98 * (np.linalg.norm(sim.offset[f"{side}_lower_arm"]) + np.linalg.norm(sim.offset[f"{side}_hand"]))
             for side in ("right", "left")}
    xpos = np.zeros((2, sim.model.nbody, 3))
    xpos[:, sim.body_id["right_upper_arm"]] = [0.0, -0.2, 1.4]
    xpos[:, sim.body_id["left_upper_arm"]] = [0.0, 0.2, 1.4]
    target = np.zeros((2, len(names), 3))
    target[:, right] = [[1.0, -0.2, 1.4], [0.1, -0.2, 1.4]]      # far beyond the arm / within it
    target[:, paddle] = target[:, right] + [0.05, 0.0, 0.1]
    target[:, left] = [0.0, 0.2 + 0.5 * reach["left"], 1.4]
    out = frames.within_reach(xpos, target)
    assert np.allclose(out[0, right], [reach["right"], -0.2, 1.4])          # on the same line, at the reach
    assert np.allclose(out[0, paddle] - out[0, right], [0.05, 0.0, 0.1])    # the paddle moved with the hand
    assert np.array_equal(out[1], target[1]) and np.array_equal(out[:, left], target[:, left])
    assert np.array_equal(ik.Solver(sim, RetargetConfig()).frames.within_reach(xpos, target), target)   # off


def test_batched_velocities_are_the_single_steps(sim):
    """Solver.velocities (batch) and Solver.velocity (one configuration) give the same step
    under the capture solve, hands clamped to where each configuration's shoulders are, and
    the single step leaves the task targets as they were set."""
    cfg = RetargetConfig.for_solve("capture")
    solver = ik.Solver(sim, cfg)
    rng = np.random.default_rng(7)
    datas = _configurations(sim, solver, rng, 5)
    quat, pos, rot = _targets(solver, rng, datas)
    pos[:, solver.frames.names.index("right_hand")] += [1.5, 0.0, 0.0]     # out of reach
    previous = np.array([d.qpos for d in datas])
    previous[:, sim.index.qpos_adr] += 0.05
    batch = solver.velocities(datas, quat, pos, rot, previous)
    for b, d in enumerate(datas):
        solver.conf.update(d.qpos.copy())
        poses = np.concatenate([quat[b], pos[b]], axis=1)
        solver.frames.set_targets(poses)
        single = solver.velocity(previous[b])
        assert np.allclose(single, batch[b], rtol=0, atol=1e-7), np.abs(single - batch[b]).max()
        assert np.array_equal(solver.frames.targets, poses)
    assert np.abs(batch).max() > 0.05


@pytest.mark.parametrize("first_iterations", [40, 3])
def test_lockstep_batch_is_the_one_by_one_solve(sim, first_iterations):
    """Five strokes in one lockstep batch give the motions each gives alone under the capture
    solve, with a cold start that converges in its budget (40) and one that does not (3:
    then as many steps again, damped)."""
    skel, motion = _synth(SKILLS, seed=4)
    clip = bvh_clip(skel, motion)
    segs = _segments(motion, len(motion.time))
    cfg = RetargetConfig.for_solve("capture", first_iterations=first_iterations)
    tg = build_targets(map_source(clip, sim), sim, cfg)
    lead = int(round(cfg.lead_in_s * tg.fps))
    ranges = [range(max(0, s["start_frame"] - lead), s["end_frame"] + 1) for s in segs]
    solver = ik.Solver(sim, cfg)
    batch = solver.solve_batch(tg, ranges)
    capped, steps = solver.capped_frames, solver.cold_start_steps.copy()
    for k, r in enumerate(ranges):
        alone = solver.solve(tg, r)
        assert np.abs(batch[k] - alone).max() < 1e-7, (k, np.abs(batch[k] - alone).max())
        assert np.array_equal(capped[k], solver.capped_frames) and steps[k] == solver.cold_start_steps
    if first_iterations == 3:
        assert (steps > 3).all() and (steps <= 6).all()       # went on damped
        undamped = ik.Solver(sim, RetargetConfig.for_solve("capture", first_iterations=3, smooth_cost=0.0))
        undamped.solve(tg, ranges[0])
        assert undamped.cold_start_steps == 3                 # without a smoothing task: no restart
    else:
        assert (steps < 40).all()


def test_nearer_the_capture_than_the_default_and_starts_forgotten(sim, take):
    """On a fixture take the capture solve is nearer the capture than the default, stays
    within the joint limits without capped frames, and a stroke solved from a cold start
    25 frames later than its lead-in is the same motion by the end of that lead-in."""
    clip, segs = take
    cfg = RetargetConfig.for_solve("capture")
    default, _, _ = retarget_clip(clip, segs, sim=sim)
    capture, _, _ = retarget_clip(clip, segs, cfg, sim=sim)
    for d, c in zip(default, capture):
        assert c.quality["mean_capture_error_cm"] < d.quality["mean_capture_error_cm"] - 0.1
        assert c.quality["speed_capped_frames"] == 0 and c.quality["joint_limit_violations"] == 0
        assert c.quality["solve"] == "capture" and d.quality["solve"] == "default"
    late = dict(segs[1], start_frame=segs[1]["start_frame"] + 25)
    lead = int(round(cfg.lead_in_s * 120))
    moved, _, _ = retarget_clip(clip, [late], cfg, sim=sim)
    diff = np.abs(moved[0].source["dof_pos"] - capture[1].source["dof_pos"][25:]).max(axis=1)
    assert diff[lead:].max() < 1e-2, diff[:: 5]


def test_cli_records_the_solve(take, tmp_path, capsys):
    clip, segs = take
    _save_take(tmp_path, clip, segs[:1], "take.bvh")
    out = tmp_path / "motions"
    rc = retarget_main(["--clips", str(tmp_path / "clips"), "--segments", str(tmp_path / "segments"),
                        "--out", str(out), "--solve", "capture", "--no-sheet"])
    printed = capsys.readouterr()
    assert rc == 0, printed.err
    assert "(solve capture)" in printed.out
    report = json.loads((out / "quality" / "retarget_quality.json").read_text())
    assert report["clips"]["take"]["solve"] == "capture"
    with pytest.raises(SystemExit):
        retarget_main(["--clips", str(tmp_path / "clips"), "--out", str(out), "--solve", "fast"])
    assert "invalid choice: 'fast'" in capsys.readouterr().err


@pytest.mark.parametrize("name, below, capped", [("xia_neutral_01_000", 5.0, 0), ("pybvh_cmu_12_01_walk", 6.5, 0)])
def test_real_short_trunks(name, below, capped):
    """The two short-trunked walks: Xia neutral within 5 cm of the leg-scaled capture (the
    default: 5.80), the CMU walk nearer than the default's 6.54 but above its floor; no
    capped frame, no foot below the floor."""
    path = Path(os.environ.get("TT_MOCAP_REAL", "/work/data/mocap_real")) / f"{name}.bvh"
    if not path.is_file():
        pytest.skip(f"real capture not found at {path} (set TT_MOCAP_REAL)")
    from data_schemas import base
    from pipeline.mocap.ingest import read_capture
    from pipeline.mocap.retarget.cli import _whole_segment

    clip = read_capture(path)
    art = base.Artifact("mocap_clip", clip.meta, clip.arrays)
    motions, _, _ = retarget_clip(art, [_whole_segment(art)], RetargetConfig.for_solve("capture"), sim=SimHumanoid())
    q = motions[0].quality
    assert q["mean_capture_error_cm"] < below and q["mean_capture_error_cm"] > 4.5, q["mean_capture_error_cm"]
    assert q["speed_capped_frames"] == capped and q["acc_at_bound_frames"] == 0
    assert q["max_floor_penetration_cm"] < 0.01 and q["foot_skating_cm_per_frame"] < 0.1
