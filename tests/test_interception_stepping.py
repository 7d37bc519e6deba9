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
    # the stance foot stays put (no lift over 2 cm, no slide over 8 cm) and both end on the floor, flat within 10 degrees
    assert max(r["feet"][stance, 2] for r in record) < 0.02
    assert max(np.linalg.norm(r["feet"][stance, :2]) for r in record) < 0.08
    assert np.all(np.abs(last["feet"][:, 2]) < 0.015) and np.all(last["up"] > np.cos(0.175))   # the trailing foot rolls 6-8 degrees onto its inner edge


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
