"""Short balls (slow backspin balls that bounce twice on the player's half): the planner's
window ends at the ball's next bounce once it has bounced, the paddle's path stays over the
table top, the player waits at its ready place (world.env's start offsets), and a short
ball of bench_players' seed-0 draw is met over the table."""
import numpy as np
import pytest
import torch

from data_schemas.skills import SKILLS
from training.skills import eval as skills_eval
from training.skills.interception import controller as interception_controller
from training.skills.interception import planner
from training.skills.interception.controller import READY_PLACE, InterceptionController
from world import ballistics, launch, scene
from world.env import EnvConfig, TableTennisEnv
from world.referee import AGENT, OPP

SHORT = 19      # launch 19 of bench_players' seed-0 draw: bounces twice on the agent's half


def _draw(params):
    return launch.LaunchDistribution().sample(np.random.default_rng([0, 2]), 48, params)


def test_after_the_first_bounce_the_window_ends_at_the_next_bounce():
    env_params = skills_eval.make_env(skills_eval.HarnessConfig(episodes=1, num_envs=1, nthread=1)).ball.params
    pos, vel, spin = (a[SHORT:SHORT + 1] for a in _draw(env_params))
    dt = scene.TIMESTEP
    _, _, events = ballistics.trajectory(pos, vel, spin, env_params, dt=dt, steps=240)
    bounces = [t for (t, kind, _, half) in events[0] if kind == "bounce" and half == -1]
    assert len(bounces) >= 2, "launch 19 is a short ball"
    # the ball 0.1 s after its first bounce
    later = ballistics.fly(pos, vel, spin, env_params, dt=dt, steps=int(round((bounces[0] + 0.1) / dt)), until=())
    to_second = bounces[1] - bounces[0] - 0.1
    root = np.array([[-scene.PLAYER_DISTANCE + READY_PLACE[0], READY_PLACE[1], 0.17]])
    args = (later.pos, later.vel, later.spin, root, np.eye(3)[None], ["forehand_drive"], np.array([[0.8, 0.0]]),
            env_params)
    seen = planner.plan(*args, side=-1, bounced=np.array([True]))
    assert seen.valid[0] and 0 < seen.time[0] < to_second
    # without knowing of the first bounce the second one opened the window: a contact after it
    blind = planner.plan(*args, side=-1)
    assert not blind.valid[0] or blind.time[0] > to_second


def test_the_paddle_path_is_lifted_over_the_table_top_only_over_the_table():
    ctrl = InterceptionController()
    root_pos, root_mat = np.array([-1.85, 0.0, 0.17]), np.eye(3)
    end_line = -scene.TABLE_LENGTH / 2
    def lifted(x, z, contact_z=0.2):
        goal = ctrl._above_table(np.array([x, 0.0, z]) - root_pos, root_pos, root_mat, contact_z)
        return (root_pos + goal)[2]
    assert lifted(end_line + 0.3, -0.05) == pytest.approx(interception_controller.TABLE_CLEARANCE)
    assert lifted(end_line + 0.3, 0.15) == pytest.approx(0.15)            # above the floor: as it was
    assert lifted(end_line + 0.3, -0.05, contact_z=0.04) == pytest.approx(0.04)   # never above the contact
    assert lifted(end_line - interception_controller.TABLE_APPROACH - 0.01, -0.05) == pytest.approx(-0.05)
    assert 0 < lifted(end_line - 0.05, -0.05) < interception_controller.TABLE_CLEARANCE   # the ramp
    # beside the table (beyond its side line) nothing is lifted
    goal = ctrl._above_table(np.array([end_line + 0.3, 1.0, -0.05]) - root_pos, root_pos, root_mat, 0.2)
    assert (root_pos + goal)[2] == pytest.approx(-0.05)


def test_start_offsets_move_each_player_towards_the_table_and_to_its_left():
    env = TableTennisEnv(EnvConfig(num_envs=2, nthread=1, launch_pool=4))
    start = env.player_state(AGENT)[0][:, :3].copy(), env.player_state(OPP)[0][:, :3].copy()
    env.set_start_offset(AGENT, 0.15, 0.1)
    env.set_start_offset(OPP, 0.2, 0.05)
    env.reset([1])
    agent, opp = env.player_state(AGENT)[0][:, :3], env.player_state(OPP)[0][:, :3]
    np.testing.assert_allclose(agent[1] - start[0][1], [0.15, 0.1, 0.0], atol=1e-9)
    np.testing.assert_allclose(opp[1] - start[1][1], [-0.2, -0.05, 0.0], atol=1e-9)   # it faces -x
    np.testing.assert_allclose(agent[0], start[0][0])      # world 0 was not reset
    ctrl = InterceptionController(player=OPP, ready_place=(0.0, 0.0)).bind(env)
    env.reset()
    np.testing.assert_allclose(env.player_state(OPP)[0][:, :3], start[1], atol=1e-9)
    assert ctrl.ready_place == (0.0, 0.0)


def _play(ball, **kwargs):
    """One ball, full physics, a forehand drive to (0.8, 0): (hit while the point was open,
    the agent won or the point was still open at the hit)."""
    hc = skills_eval.HarnessConfig(episodes=1, num_envs=1, nthread=1)
    env = skills_eval.make_env(hc)
    ctrl = InterceptionController(**kwargs).bind(env)
    env.reset(None, ball_state=ball)
    ctrl.reset([0])
    command, target = torch.tensor([SKILLS.index("forehand_drive")]), torch.tensor([[0.8, 0.0]])
    for _ in range(45):      # 1.5 s: the second bounce comes at about 1.15 s
        result = env.step(ctrl.act(env.observe()[0], command, target))
        if result.events["paddle"].numpy()[0] == AGENT and env.referee.winner[0] != OPP:
            return True
        if result.done.numpy()[0]:
            break
    return False


def test_a_short_ball_is_met_over_the_table(monkeypatch):
    hc = skills_eval.HarnessConfig(episodes=1, num_envs=1, nthread=1)
    pos, vel, spin = _draw(skills_eval.make_env(hc).ball.params)
    ball = (pos[SHORT:SHORT + 1], vel[SHORT:SHORT + 1], spin[SHORT:SHORT + 1])
    assert _play(ball)
    # the same swing without the lift runs the paddle into the table's edge
    monkeypatch.setattr(InterceptionController, "_above_table", lambda self, goal, *rest: goal)
    assert not _play(ball)
