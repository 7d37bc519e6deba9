"""The take-back before the forward swing: no faster than StrokeTiming.takeback_speed on
average, stopping short of the backswing point when the plan leaves too little time (it
jumped there, and the arm's catch-up met the ball at 2-3 times the planned blade speed);
bench_players' blade-speed figures."""
import dataclasses

import numpy as np
import pytest
import torch

from data_schemas.skills import SKILLS
from training.skills import eval as skills_eval
from training.skills.interception.controller import InterceptionController, StrokeTiming
from world import launch
from world.referee import AGENT, BOUNCED

ACROSS = 5      # launch 5 of bench_players' seed-0 draw: a forehand push met far left, planned late


def _late_plan(ctrl, plan_time: float):
    """World 0 of ``ctrl`` with a plan made now: the paddle at the ready point, the contact far
    across the body (the take-back runs about a metre), ``plan_time`` s away."""
    ctrl._ensure(1)
    root_pos, root_mat = np.array([-2.5, 0.0, 0.17]), np.eye(3)      # far from the table: no lift
    ctrl.point[0] = root_pos + np.array([0.45, 0.65, 0.05])
    ctrl.velocity[0] = np.array([1.2, -0.4, 0.2])
    ctrl.normal[0] = ctrl.velocity[0] / np.linalg.norm(ctrl.velocity[0])
    ctrl.face[0] = 1.0
    ctrl.clock[0], ctrl.plan_time[0], ctrl.have_plan[0] = 0.0, plan_time, True
    ctrl.start_point[0] = ctrl.ready_point
    ctrl.windup[0] = np.clip(plan_time, 0.15, ctrl.timing.windup)
    ctrl._fit_takeback(0, root_pos, root_mat)
    return root_pos, root_mat


def _path_speed(ctrl, root_pos, root_mat, until: float) -> float:
    """The path's highest speed (m/s) from now to ``until`` s, sampled at 2 ms."""
    times = np.arange(0.0, until, 0.002)
    points = np.array([ctrl._goal(0, root_pos, root_mat, t)[0] for t in times])
    return float(np.max(np.linalg.norm(np.diff(points, axis=0), axis=1) / 0.002))


@pytest.mark.parametrize("plan_time", [0.58, 0.75, 1.4])
def test_the_take_back_is_no_faster_than_its_speed(plan_time):
    ctrl = InterceptionController(timing=dataclasses.replace(StrokeTiming(), takeback_speed=1.5))
    root_pos, root_mat = _late_plan(ctrl, plan_time)
    swing_start = plan_time - ctrl._swing(0)[0]
    # the smooth step's peak is 1.5 times its mean
    assert _path_speed(ctrl, root_pos, root_mat, swing_start) <= 1.5 * 1.5 * 1.02
    back = ctrl._backswing(0, root_pos, root_mat)[3]
    full = np.linalg.norm(back - ctrl.start_point[0]) / max(ctrl.back_share[0], 1e-9)
    if plan_time < 1.0:      # too late for the whole take-back: it stops short, at that speed
        assert ctrl.back_share[0] < 1.0
        assert np.linalg.norm(back - ctrl.start_point[0]) == pytest.approx(1.5 * ctrl.takeback[0], rel=1e-6)
    else:                    # time enough: the whole way, longer than the nominal 0.2 s
        assert ctrl.back_share[0] == 1.0 and ctrl.takeback[0] == pytest.approx(full / 1.5, rel=1e-6)
    # without the limit the same plan jumps back: the path is many times faster
    free = InterceptionController(timing=dataclasses.replace(StrokeTiming(), takeback_speed=float("inf")))
    root_pos, root_mat = _late_plan(free, plan_time)
    assert _path_speed(free, root_pos, root_mat, swing_start) > 3 * 1.5


def _blade_at_contact(timing: StrokeTiming):
    """Launch ACROSS of bench_players' seed-0 draw, its forehand-push target, full physics:
    (the paddle's speed along the planned face normal over the control step of the hit,
    the planned blade speed), or None without a hit."""
    hc = skills_eval.HarnessConfig(episodes=1, num_envs=1, nthread=1)
    env = skills_eval.make_env(hc)
    pos, vel, spin = launch.LaunchDistribution().sample(np.random.default_rng([0, 2]), 48, env.ball.params)
    rng = np.random.default_rng([0, 3, SKILLS.index("forehand_push")])      # the bench's targets
    aims = np.stack([rng.uniform(*hc.target_x, 48), rng.uniform(*hc.target_y, 48)], -1)[ACROSS:ACROSS + 1]
    ctrl = InterceptionController(timing=timing).bind(env)
    env.reset(None, ball_state=(pos[ACROSS:ACROSS + 1], vel[ACROSS:ACROSS + 1], spin[ACROSS:ACROSS + 1]))
    ctrl.reset([0])
    env.set_targets(0, aims)
    command, target = torch.tensor([SKILLS.index("forehand_push")]), torch.as_tensor(aims, dtype=torch.float32)
    for _ in range(60):
        before, normal, planned = env.state()[0]["paddle"][0].copy(), ctrl.normal[0].copy(), ctrl.velocity[0].copy()
        result = env.step(ctrl.act(env.observe()[0], command, target))
        if result.events["paddle"].numpy()[0] == AGENT:
            moved = (env.state()[0]["paddle"][0] - before) / env.control_dt
            return float(moved @ normal), float(planned @ normal)
        if result.done.numpy()[0] or env.referee.phase[0] == BOUNCED and env.referee.striker[0] == AGENT:
            break
    return None


def test_a_late_ball_across_the_body_is_met_at_the_planned_blade_speed():
    # found with the upright player (the leaning in of the eleventh session meets this ball
    # further out, on another swing)
    upright = StrokeTiming(reach_in_from=float("inf"))
    now = _blade_at_contact(upright)
    assert now is not None
    assert now[0] == pytest.approx(now[1], rel=0.3)
    old = _blade_at_contact(dataclasses.replace(upright, takeback_speed=float("inf")))
    assert old is not None and old[0] > 2.0 * old[1]
