"""Planted footwork: the leg inverse kinematics, the turn it plans, and a ball across the
body that the player meets only with it, feet on the floor."""
import dataclasses

import mujoco
import numpy as np
import pytest
import torch

from data_schemas.skills import SKILLS
from training.skills.interception import footwork
from training.skills.interception.controller import InterceptionController, StrokeTiming
from world import humanoid, launch, scene


@pytest.fixture(scope="module")
def legs_model():
    model = humanoid.build_humanoid_model(fixed_root=True)
    return model, mujoco.MjData(model), humanoid.HumanoidIndex.from_model(model)


def _feet(legs_model, leg_targets):
    """Each ankle's position and rotation in the pelvis frame for these leg angles."""
    model, data, index = legs_model
    pose = np.array(humanoid.DEFAULT_POSE)
    pose[footwork.LEG_INDEX] += leg_targets
    data.qpos[index.qpos_adr] = pose
    mujoco.mj_kinematics(model, data)
    pelvis = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "pelvis")
    out = {}
    for side in footwork.SIDES:
        foot = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{side}_foot")
        out[side] = (data.xpos[foot] - data.xpos[pelvis], data.xmat[foot].reshape(3, 3).copy())
    return out


def test_leg_angles_put_the_ankle_there_with_the_foot_level(legs_model):
    rest = footwork._geometry()
    for side, shift, yaw in (("right", (0.05, -0.1, 0.06), 0.3), ("left", (-0.05, 0.12, 0.04), -0.4),
                             ("left", (0.1, 0.0, 0.1), 0.0)):
        goal = rest[side]["ankle"] + np.array(shift)
        angles = footwork.leg_angles(side, goal, yaw)
        offsets = np.zeros(len(footwork.LEG_JOINTS))
        first = footwork.SIDES.index(side) * 7
        offsets[first:first + 7] = angles
        position, rotation = _feet(legs_model, offsets)[side]
        assert np.linalg.norm(position - goal) < 1e-6
        assert rotation[2, 2] > np.cos(np.radians(0.1))                    # the sole level
        assert np.arctan2(rotation[1, 0], rotation[0, 0]) == pytest.approx(yaw, abs=1e-6)


def test_leg_offsets_turn_the_pelvis_over_feet_that_stay_put(legs_model):
    assert not footwork.leg_offsets(0.0).any()
    rest = _feet(legs_model, np.zeros(len(footwork.LEG_JOINTS)))
    for turn in (0.3, -0.3):
        turned = _feet(legs_model, footwork.leg_offsets(turn, drop=0.02))
        undo = np.array([[np.cos(turn), np.sin(turn), 0.0], [-np.sin(turn), np.cos(turn), 0.0], [0.0, 0.0, 1.0]])
        for side in footwork.SIDES:
            # the pelvis turned by `turn` and 2 cm lower: in its frame the feet turned back
            # (within the 3 cm of the offsets taken on a leg short of straight)
            expected = undo @ (rest[side][0] + np.array([0.0, 0.0, 0.02]))
            assert np.linalg.norm(turned[side][0] - expected) < 0.03
            foot_yaw = np.arctan2(turned[side][1][1, 0], turned[side][1][0, 0])
            assert foot_yaw == pytest.approx(-turn, abs=0.01) and turned[side][1][2, 2] > 0.999


def test_turn_target_dead_band_limit_and_sign():
    # a contact straight ahead for a skill that likes it 48 degrees to the right: turn left
    preferred = np.arctan2(-0.5, 0.45)
    assert footwork.turn_target(0.0, preferred, 0.35, 0.3) == pytest.approx(0.3)
    assert footwork.turn_target(preferred + 0.2, preferred, 0.35, 0.3) == 0.0          # inside the dead band
    assert footwork.turn_target(preferred - 0.5, preferred, 0.35, 0.3) == pytest.approx(-0.15)
    # bearings that wrap round (behind-left against ahead-right) take the short way
    assert footwork.turn_target(3.0, -3.0, 0.1, 1.0) == pytest.approx(-(2 * np.pi - 6.0 - 0.1))


def _stroke(env, ball, aim, timing):
    """One forehand drive at this ball, full physics: (hit, highest foot lift m, lowest pelvis m,
    the largest turn commanded)."""
    from world.referee import AGENT

    # the world's start: the case was found there (the ready place 0.15 m in reaches it planted)
    ctrl = InterceptionController(timing=timing, ready_place=(0.0, 0.0)).bind(env)
    env.reset(None, ball_state=ball)
    ctrl.reset([0])
    feet = [humanoid.BODY_NAMES.index(f"{side}_foot") for side in footwork.SIDES]
    start = env.state()[0]["pos"][0, feet, 2].copy()
    hit, lift, lowest, turn = False, 0.0, np.inf, 0.0
    skill, target = torch.tensor([SKILLS.index("forehand_drive")]), torch.as_tensor(aim, dtype=torch.float32)
    for _ in range(36):      # 1.2 s: the stroke and most of the recovery
        result = env.step(ctrl.act(env.observe()[0], skill, target))
        hit |= bool(result.events["paddle"].numpy()[0] == AGENT)
        state = env.state()[0]
        lift = max(lift, float((state["pos"][0, feet, 2] - start).max()))
        lowest = min(lowest, float(state["pos"][0, 0, 2] - scene.FLOOR_Z))
        turn = max(turn, float(abs(ctrl.turn[0])))
    return hit, lift, lowest, turn


def test_footwork_meets_a_ball_across_the_body_that_the_planted_player_missed(monkeypatch):
    """Launch 50 of bench_interception's seed-1 draw comes 0.6 m left of the pelvis, across
    the body of a forehand: without the turn the paddle misses it; turned, the player
    meets it, both feet on the floor (under 3 cm) and standing. Planned with the 0.15 m net
    margin this case was found with (with the forehand drive's 0.35 m the planted player
    meets it too: its plan, and stroke, differ)."""
    from training.skills.interception import planner
    from world.env import EnvConfig, TableTennisEnv

    monkeypatch.setattr(planner, "NET_MARGIN", {})

    env = TableTennisEnv(EnvConfig(num_envs=1, opponent=False, launch_pool=4, max_time=3.0))
    rng = np.random.default_rng(1)     # the bench's draw: 64 launches, then their landing targets
    pos, vel, spin = launch.LaunchDistribution().sample(rng, 64, env.ball.params)
    aims = np.stack([rng.uniform(0.35, 1.05, 64), rng.uniform(-0.5, 0.5, 64)], 1)
    ball, aim = (pos[50:51], vel[50:51], spin[50:51]), aims[50:51]
    # and the unlimited take-back it was found with (with the take-back at its speed, the
    # planted player meets it too: docs/results, "Ninth session")
    found = dataclasses.replace(StrokeTiming(), takeback_speed=float("inf"))
    planted = _stroke(env, ball, aim, dataclasses.replace(found, turn_limit=0.0))
    turned = _stroke(env, ball, aim, found)
    assert not planted[0] and planted[3] == 0.0
    assert turned[0] and turned[3] == pytest.approx(StrokeTiming().turn_limit)
    # the turn lifts no foot off the floor (the planted player's swing lifts one 5 cm here)
    assert turned[1] < 0.03 and turned[2] > 0.8 and planted[2] > 0.8


def test_backhand_pushes_turn_towards_a_far_left_contact_and_drives_do_not():
    """StrokeTiming.turn_backhand: the styles of backhand whose contact off the skill's
    bearing turns the pelvis (pushes by default); a drive's stays planted, as a forehand's
    contact inside the dead band does."""
    ctrl = InterceptionController()
    ctrl._ensure(3)
    state = {"mat": np.tile(np.eye(3), (3, humanoid.NUM_BODIES, 1, 1))}
    ctrl.point[:] = [[0.45, 0.8, 0.0], [0.45, 0.8, 0.0], [0.45, -0.5, 0.0]]    # far left; a forehand's own side
    ctrl.face[:] = [-1, -1, 1]
    skill = np.array([SKILLS.index("backhand_push"), SKILLS.index("backhand_drive"), SKILLS.index("forehand_drive")])
    ctrl._plan_turn(np.arange(3), state, np.zeros((3, 3)), skill)
    limit = StrokeTiming().turn_limit
    assert ctrl.turn_target.tolist() == pytest.approx([limit, 0.0, 0.0])
    ctrl.timing = dataclasses.replace(StrokeTiming(), turn_backhand=())
    ctrl._plan_turn(np.arange(3), state, np.zeros((3, 3)), skill)
    assert ctrl.turn_target.tolist() == [0.0, 0.0, 0.0]
