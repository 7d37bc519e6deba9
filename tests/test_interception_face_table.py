"""Between strokes the pelvis turns over the feet back towards the table once the feet have
slid round by more than StrokeTiming.face_table (in the ball-log cases' rallies a backhand
drive's slid about 0.1 rad a stroke, up to 1.2 rad), at most StrokeTiming.turn_limit; feet
that stand square, as after a reset, get no turn."""
import dataclasses

import mujoco
import numpy as np
import pytest
import torch

from training.skills import eval as skills_eval
from training.skills.interception.controller import FOOT_BODIES, InterceptionController, StrokeTiming
from world import humanoid
from world.referee import AGENT, OPP


def _feet_state(n_worlds: int, yaws) -> dict:
    """A state whose feet point along ``yaws`` (rad about +z)."""
    mat = np.tile(np.eye(3), (n_worlds, humanoid.NUM_BODIES, 1, 1))
    for w, yaw in enumerate(yaws):
        c, s = np.cos(yaw), np.sin(yaw)
        for b in FOOT_BODIES:
            mat[w, b] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    return {"mat": mat}


def test_the_rest_turn_faces_the_table_within_the_limit():
    yaws = [0.05, -0.25, 0.15, -0.15, 0.6, -1.1]
    agent = InterceptionController(timing=dataclasses.replace(StrokeTiming(), face_table=0.1))
    agent._ensure(len(yaws))
    rest = agent._rest_turn(_feet_state(len(yaws), yaws))
    # square within the dead band: none; beyond it the turn undoes the slide, up to turn_limit
    np.testing.assert_allclose(rest, [0.0, 0.25, -0.15, 0.15, -0.3, 0.3], atol=1e-9)
    # the default's dead band: 0.3 rad
    default = InterceptionController()
    default._ensure(len(yaws))
    np.testing.assert_allclose(default._rest_turn(_feet_state(len(yaws), yaws)), [0.0, 0.0, 0.0, 0.0, -0.3, 0.3],
                               atol=1e-9)
    # the opponent faces -x: its square feet point at pi
    opp = InterceptionController(player=OPP)
    opp._ensure(3)
    rest = opp._rest_turn(_feet_state(3, [np.pi - 0.05, np.pi + 0.45, -np.pi + 0.6]))
    np.testing.assert_allclose(rest, [0.0, -0.3, -0.3], atol=1e-9)
    never = InterceptionController(timing=dataclasses.replace(StrokeTiming(), face_table=float("inf")))
    never._ensure(2)
    np.testing.assert_allclose(never._rest_turn(_feet_state(2, [0.25, -0.6])), 0.0)


def _pelvis_yaw_after_standing(ctrl, slid: float, seconds: float = 1.5) -> tuple:
    """One world: the player at its ready place with the whole body turned by ``slid`` rad
    (the feet slid round), no ball coming; (pelvis yaw, feet yaw, pelvis height) after
    ``seconds`` of the controller."""
    hc = skills_eval.HarnessConfig(episodes=1, num_envs=1)
    env = skills_eval.make_env(hc, 0)
    ctrl.bind(env)
    # a ball that stays on the far half, moving away: nothing to play
    env.reset(None, ball_state=(np.array([[1.0, 0.0, 0.3]]), np.array([[0.5, 0.0, 0.0]]), np.zeros((1, 3))))
    ctrl.reset([0])
    root_qpos, _, _, _ = env.player_state(AGENT)
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, np.array([0.0, 0.0, 1.0]), slid)
    env.set_player_state([0], AGENT, root_qpos[:, :3], quat[None], np.zeros((1, 3)), np.zeros((1, 3)),
                         ctrl.ready[None], np.zeros((1, humanoid.NUM_JOINTS)))
    obs = env.observe()[0]
    for _ in range(int(round(seconds / env.control_dt))):
        obs = env.step(ctrl.act(obs, torch.tensor([3]), torch.tensor([[0.7, 0.0]]))).obs[0]
    st = env.state()[0]
    yaw = lambda m: float(np.arctan2(m[1, 0], m[0, 0]))
    feet = st["mat"][0][FOOT_BODIES][:, :2, 0].sum(0)
    return yaw(st["mat"][0, 0]), float(np.arctan2(feet[1], feet[0])), float(st["pos"][0, 0, 2])


@pytest.mark.parametrize("slid", [0.45, -0.45])
def test_a_player_whose_feet_slid_round_turns_back_to_the_table(slid):
    yaw, feet, height = _pelvis_yaw_after_standing(InterceptionController(), slid)
    assert abs(feet - slid) < 0.05          # planted: the feet stay where they slid to
    assert abs(yaw - (slid - np.sign(slid) * 0.3)) < 0.08     # the pelvis turned back the limit's 0.3 rad
    assert height > 0.0                     # standing (the pelvis above the table top's height)
    # the old player (never) stays turned with its feet
    old = InterceptionController(timing=dataclasses.replace(StrokeTiming(), face_table=float("inf")))
    yaw, _, _ = _pelvis_yaw_after_standing(old, slid)
    assert abs(yaw - slid) < 0.08
