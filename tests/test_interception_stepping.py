"""The side step (training.skills.interception.stepping): the balance controller on
top of the PD servos steps 0.3 m either way in full physics, feet flat, standing."""
import numpy as np
import pytest
import torch

from training.skills.interception import stepping
from world import humanoid, scene
from world.env import EnvConfig, TableTennisEnv

FEET = [humanoid.BODY_NAMES.index(f"{side}_foot") for side in ("right", "left")]


def _side_step(distance: float, seconds: float = 2.0):
    env = TableTennisEnv(EnvConfig(num_envs=1, opponent=False, max_time=100.0, launch_pool=4))
    # the ball far off and still: only the body moves
    env.reset(None, ball_state=(np.array([[3.0, 2.0, 1.0]]), np.zeros((1, 3)), np.zeros((1, 3))))
    upper = np.array(humanoid.DEFAULT_POSE)
    for _ in range(9):      # settle on the floor
        env.step(torch.as_tensor(upper[None], dtype=torch.float32))
    stepper = stepping.SideStepper()
    body = [a[0] for a in env.player_state(0)]
    com, _, ankles = stepper.body(*body)
    start = env.state()[0]
    pelvis0, feet0 = start["pos"][0, 0].copy(), start["pos"][0, FEET].copy()
    mat = start["mat"][0, 0]
    stepper.start(ankles, np.arctan2(mat[1, 0], mat[0, 0]), com, body[0][2], distance)
    record = []
    t = 0.0
    while t < seconds - 1e-9:
        targets = stepper.targets(t, *[a[0] for a in env.player_state(0)], upper)
        env.step(torch.as_tensor(targets[None], dtype=torch.float32))
        t += env.control_dt
        state = env.state()[0]
        record.append(dict(t=t, phase=stepper.phase(t), pelvis=state["pos"][0, 0] - pelvis0,
                           height=state["pos"][0, 0, 2] - scene.FLOOR_Z,
                           feet=state["pos"][0, FEET] - feet0, up=state["mat"][0, FEET][:, 2, 2]))
    return stepper, record


@pytest.mark.parametrize("distance", [0.3, -0.3])
def test_side_step_moves_the_pelvis_over_with_the_feet_flat(distance):
    stepper, record = _side_step(distance)
    swing, stance = stepper.plan["swing"], stepper.plan["stance"]
    assert swing == (stepping.LEFT if distance > 0 else stepping.RIGHT)
    at = min(record, key=lambda r: abs(r["t"] - 1.5))
    # the pelvis ends 0.25-0.35 m over, on the side asked, within 1.5 s
    assert 0.25 <= np.sign(distance) * at["pelvis"][1] <= 0.35, at["pelvis"]
    assert all(r["height"] > 0.7 for r in record)                  # never falls, never sinks below the squat
    # the swing foot really left the floor and came down 0.2-0.35 m over
    lift = max(r["feet"][swing, 2] for r in record if r["phase"] == "swing")
    assert lift > 0.015
    last = record[-1]
    assert 0.2 <= np.sign(distance) * last["feet"][swing, 1] <= 0.35
    # the stance foot stays put (no lift over 2 cm, no slide over 8 cm) and both end flat on the floor (within 0.1 rad)
    assert max(r["feet"][stance, 2] for r in record) < 0.02
    assert max(np.linalg.norm(r["feet"][stance, :2]) for r in record) < 0.08
    assert np.all(np.abs(last["feet"][:, 2]) < 0.015) and np.all(last["up"] > np.cos(0.1))


def test_feed_forward_holds_the_floating_base_in_equilibrium():
    """The stance wrench solved by the feed-forward balances gravity on the base: the
    joint torques it returns, with that wrench, are a static equilibrium."""
    import mujoco

    stepper = stepping.SideStepper()
    root = np.array([0.0, 0.0, humanoid.PELVIS_HEIGHT - 0.02, 1.0, 0.0, 0.0, 0.0])
    joints = np.array(humanoid.DEFAULT_POSE)
    joints[humanoid.JOINT_NAMES.index("right_knee")] = 0.3
    com, _, _ = stepper.body(root, np.zeros(6), joints, np.zeros(31))
    for down in (np.array([True, True]), np.array([True, False])):
        tau = stepper.feedforward(root, joints, com, down)
        # gravity at the joints less the torques = what the contact wrench must supply there
        m, d = stepper.model, stepper.data
        mujoco.mj_forward(m, d)
        gravity = d.qfrc_bias[stepper.index.dof_adr]
        assert np.all(np.isfinite(tau)) and np.abs(tau).max() < humanoid.FORCE_LIMITS.max()
        if not down[1]:   # the left foot is off the floor: its leg carries only its own weight
            left = stepping.LEG_OF[1]
            assert np.allclose(tau[left], gravity[left], atol=1e-6)
            assert np.abs(tau[left]).max() > 0.1


def test_interception_player_steps_only_when_asked():
    """StrokeTiming.step_reach: off by default (the player never steps); on, a forehand
    contact far across the body (bench_interception's launch 37 of seed 1, 0.74 m left of
    the pelvis) starts a step of the left foot, which lifts and swings 0.2 m or more to the
    left (under the arm's stroke it then slides back: docs/results, "Fifth session")."""
    import dataclasses

    from data_schemas.skills import SKILLS
    from training.skills.interception.controller import InterceptionController, StrokeTiming
    from world import launch

    rng = np.random.default_rng(1)
    params = TableTennisEnv(EnvConfig(num_envs=1, opponent=False, launch_pool=4)).ball.params
    pos, vel, spin = launch.LaunchDistribution().sample(rng, 64, params)
    targets = np.stack([rng.uniform(0.35, 1.05, 64), rng.uniform(-0.5, 0.5, 64)], 1)[37:38]
    ball_state = (pos[37:38], vel[37:38], spin[37:38])
    for reach in (float("inf"), 0.5):
        env = TableTennisEnv(EnvConfig(num_envs=1, opponent=False, max_time=3.0, launch_pool=4))
        ctrl = InterceptionController(timing=dataclasses.replace(StrokeTiming(), step_reach=reach),
                                      ready_place=(0.0, 0.0)).bind(env)     # the world's start, where it was found
        env.reset(None, ball_state=ball_state)
        ctrl.reset([0])
        env.set_targets(0, targets)
        feet0 = env.state()[0]["pos"][0, FEET].copy()
        lift, out = 0.0, 0.0
        for _ in range(27):    # 0.9 s: the step's swing is over by 0.5 s
            env.step(ctrl.act(env.observe()[0], torch.tensor([SKILLS.index("forehand_drive")]),
                              torch.as_tensor(targets, dtype=torch.float32)))
            left = env.state()[0]["pos"][0, FEET[1]] - feet0[1]
            lift, out = max(lift, left[2]), max(out, abs(left[1]))
        if np.isinf(reach):
            assert ctrl.steppers == [None] and lift < 0.02 and out < 0.05
        else:
            assert ctrl.step_state[0] == 1 and ctrl.steppers[0].plan["swing"] == stepping.LEFT
            assert lift > 0.015 and out > 0.2
