"""Short balls met over the table: the planner's contact over the table keeps the blade above
the top; leaning in (StrokeTiming.reach_in_from, off by default) the legs carry the pelvis
forward over planted feet, the planner prices the reach from the carried pelvis, and short
balls of bench_players' seed-0 draw are returned that the upright player missed."""
import mujoco
import numpy as np
import pytest
import torch

from data_schemas.skills import SKILLS
from training.skills import eval as skills_eval
from training.skills.interception import footwork, planner
from training.skills.interception.controller import READY_PLACE, InterceptionController, StrokeTiming
from world import humanoid, launch, scene
from world.ball import RADIUS
from world.referee import AGENT, OPP

UPRIGHT = StrokeTiming()       # the default: no leaning in
LEAN = StrokeTiming(reach_in_from=0.6)


def _draw():
    params = skills_eval.make_env(skills_eval.HarnessConfig(episodes=1, num_envs=1, nthread=1)).ball.params
    return params, launch.LaunchDistribution().sample(np.random.default_rng([0, 2]), 48, params)


def test_leg_offsets_carry_the_pelvis_forward_over_feet_that_stay_put():
    model = humanoid.build_humanoid_model(fixed_root=True)
    data, index = mujoco.MjData(model), humanoid.HumanoidIndex.from_model(model)

    def ankles(offsets):
        pose = np.array(humanoid.DEFAULT_POSE)
        pose[footwork.LEG_INDEX] += offsets
        data.qpos[index.qpos_adr] = pose
        mujoco.mj_kinematics(model, data)
        pelvis = data.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "pelvis")]
        return [(data.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{side}_foot")] - pelvis,
                 data.xmat[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{side}_foot")].reshape(3, 3)[2, 2])
                for side in footwork.SIDES]

    rest = ankles(np.zeros(len(footwork.LEG_JOINTS)))
    carried = ankles(footwork.leg_offsets(0.0, drop=0.04, forward=0.12))
    for (before, _), (after, level) in zip(rest, carried):
        # in the pelvis frame the feet stay 0.12 m behind and 4 cm higher: the pelvis went
        # forward and down over them (within the offsets' 3 cm on a leg short of straight)
        assert np.linalg.norm(after - (before + np.array([-0.12, 0.0, 0.04]))) < 0.03
        assert after[0] - before[0] < -0.1
        assert level > 0.999                                        # soles level
    assert not footwork.leg_offsets(0.0, 0.0, 0.0).any()


def test_a_contact_over_the_table_keeps_the_ball_above_the_blade_edge(monkeypatch):
    params, (pos, vel, spin) = _draw()
    root = np.array([[-scene.PLAYER_DISTANCE + READY_PLACE[0], READY_PLACE[1], 0.17]])
    plans, floor_now = {}, planner.OVER_TABLE_MIN_Z
    for floor in (floor_now, RADIUS):
        monkeypatch.setattr(planner, "OVER_TABLE_MIN_Z", floor)
        plans[floor] = planner.plan(pos[37:38], vel[37:38], spin[37:38], root, np.eye(3)[None], ["forehand_drive"],
                                    np.array([[0.8, 0.0]]), params, side=-1)
    new, old = plans[floor_now], plans[RADIUS]
    assert new.valid[0] and old.valid[0]
    over = -new.ball_pos[0, 0] < scene.TABLE_LENGTH / 2
    assert over and new.ball_pos[0, 2] > floor_now
    # launch 37 is a short ball: the old floor met it lower, nearer its second bounce
    assert old.ball_pos[0, 2] < floor_now and old.time[0] > new.time[0]


def test_the_reach_is_priced_from_the_carried_pelvis():
    params, (pos, vel, spin) = _draw()
    root = np.array([[-scene.PLAYER_DISTANCE + READY_PLACE[0], READY_PLACE[1], 0.17]])
    timing = LEAN
    # launch 5 comes wide on the left: upright, the arm meets it best late and close in
    args = (pos[5:6], vel[5:6], spin[5:6], root, np.eye(3)[None], ["forehand_drive"], np.array([[0.8, 0.0]]), params)
    upright = planner.plan(*args, side=-1)
    leaning = planner.plan(*args, side=-1, reach_in=(timing.reach_in_from, timing.reach_in_carry,
                                                     timing.reach_in_max_carry))
    assert upright.valid[0] and leaning.valid[0]
    ahead = lambda p: p.point[0, 0] - root[0, 0]
    # leaning in, the contact may lie further out, earlier, the carried pelvis's arm reaching it
    assert ahead(upright) < timing.reach_in_from < ahead(leaning) and leaning.time[0] < upright.time[0]
    assert InterceptionController(timing=LEAN)._reach_in_plan() == (timing.reach_in_from, timing.reach_in_carry,
                                                                    timing.reach_in_max_carry)
    assert InterceptionController(timing=UPRIGHT)._reach_in_plan() is None


def _play(launch_index, **kwargs):
    """One ball of the seed-0 draw, full physics, a forehand drive to (0.8, 0): (returned,
    how far the pelvis went forward at most, m, the pelvis's height at the end over the floor, m)."""
    _, (pos, vel, spin) = _draw()
    hc = skills_eval.HarnessConfig(episodes=1, num_envs=1, nthread=1)
    env = skills_eval.make_env(hc)
    ctrl = InterceptionController(**kwargs).bind(env)
    env.reset(None, ball_state=(pos[launch_index:launch_index + 1], vel[launch_index:launch_index + 1],
                                spin[launch_index:launch_index + 1]))
    ctrl.reset([0])
    command, target = torch.tensor([SKILLS.index("forehand_drive")]), torch.tensor([[0.8, 0.0]])
    start = float(env.player_state(AGENT)[0][0, 0])
    forward = 0.0
    for _ in range(90):      # 3 s
        result = env.step(ctrl.act(env.observe()[0], command, target))
        forward = max(forward, float(env.player_state(AGENT)[0][0, 0]) - start)
        if result.done.numpy()[0]:
            break
    return env.referee.winner[0] == AGENT, forward, float(env.player_state(AGENT)[0][0, 2] - scene.FLOOR_Z)


def test_a_short_ball_is_returned_leaning_in_and_missed_upright():
    returned, forward, height = _play(3, timing=LEAN)
    assert returned and forward > 0.1 and height > 0.8        # stepped in and still standing
    returned, forward, _ = _play(3, timing=UPRIGHT)
    assert not returned and forward < 0.05


def test_a_short_ball_is_returned_with_the_floor_over_the_table_and_missed_without(monkeypatch):
    assert _play(37, timing=UPRIGHT)[0]
    monkeypatch.setattr(planner, "OVER_TABLE_MIN_Z", RADIUS)
    assert not _play(37, timing=UPRIGHT)[0]
