"""Plans made in a worker process (live play), and the planner's batched speed factors."""
from pathlib import Path

import numpy as np
import pytest
import torch

from data_schemas.skills import SKILL_REGISTRY, SKILLS
from training.skills.interception import planner
from world import ball, launch, scene


def test_batched_speed_factors_pick_the_fastest_that_lands():
    """_solve_stroke tries the speed factors in two batches, then the aim deeper; each ball
    must get the first factor that, tried alone, lands and clears the net, else the smallest
    shift deeper (planner.DEEPER) with its first such factor, else the slowest factor."""
    params = ball.BallParams()
    rng = np.random.default_rng(3)
    n = 24
    # contacts low behind the net and far back: the fast shots go long or into the net
    bp = np.c_[rng.uniform(-2.2, -1.4, n), rng.uniform(-0.6, 0.6, n), rng.uniform(0.02, 0.35, n)]
    bv = np.c_[rng.uniform(-6, -2, n), rng.normal(0, 0.5, n), rng.uniform(-2, 1, n)]
    bw = rng.normal(0, 60, (n, 3))
    target = np.c_[rng.uniform(0.05, 1.2, n), rng.uniform(-0.6, 0.6, n), np.full(n, ball.RADIUS)]
    skills = [SKILLS[i % len(SKILLS)] for i in range(n)]
    normal, paddle_vel, v_out, landing = planner._solve_stroke(bp, bv, bw, target, skills, params)
    priors = [SKILL_REGISTRY.get(s).prior for s in skills]
    nominal, topspin = np.array([p.speed for p in priors]), np.array([p.topspin for p in priors])

    def tries(aim):
        out = []
        for factor in planner.SPEED_FACTORS:
            nrm, pv, v_model, flight = planner._aimed_strokes(bp, bv, bw, aim, topspin, nominal * factor, params)
            clears = flight.cross.happened & (flight.cross.pos[:, 2] > scene.NET_HEIGHT + planner.net_margin(skills))
            out.append(((flight.kind == "landing") & clears, v_model))
        return out

    at_target = tries(target)
    deeper = []
    for shift in planner.DEEPER:
        aim = target.copy()
        aim[:, 0] = np.minimum(aim[:, 0] + shift, np.maximum(planner.DEEPEST_X, aim[:, 0]))
        deeper += tries(aim)
    kinds, expected = [], []
    for i in range(n):
        k = next((k for k, (good, _) in enumerate(at_target) if good[i]), None)
        if k is not None:
            kinds.append("target" if k == 0 else "slowed")
            expected.append(at_target[k][1][i])
            continue
        k = next((k for k, (good, _) in enumerate(deeper) if good[i]), None)
        kinds.append("deeper" if k is not None else "slowest")
        expected.append(deeper[k][1][i] if k is not None else at_target[-1][1][i])
    assert {"target", "slowed", "deeper"} <= set(kinds)    # the draw exercises every stage
    np.testing.assert_allclose(v_out, np.stack(expected), atol=1e-12)


@pytest.fixture(scope="module")
def controller():
    from training.skills.interception.background import BackgroundPlanningController
    ctrl = BackgroundPlanningController(replan_every=12)
    yield ctrl
    ctrl.close()


def _wait_for_plans(ctrl):
    for future, _, _ in list(ctrl.pending.values()):
        future.result(timeout=60)


def test_background_plans_meet_the_ball(controller):
    """Stepped while its plans are made in the worker (waited for here, so they come one
    step late), the player still meets most balls: the contact time is counted from the
    step that asked for the plan."""
    from world.env import EnvConfig, TableTennisEnv
    from world.referee import AGENT

    n = 4
    env = TableTennisEnv(EnvConfig(num_envs=n, opponent=False, launch_pool=4, max_time=3.0))
    pos, vel, spin = launch.LaunchDistribution().sample(np.random.default_rng(2), n, env.ball.params)
    controller.bind(env)
    env.reset(None, ball_state=(pos, vel, spin))
    controller.reset(np.arange(n))
    skill = torch.tensor([0, 3, 1, 4])
    target = torch.tensor([[0.7, 0.0], [0.7, 0.2], [0.5, -0.2], [0.9, 0.1]])
    hit = np.zeros(n, bool)
    for _ in range(45):
        action = controller.act(env.observe()[0], skill, target)
        _wait_for_plans(controller)
        hit |= env.step(action).events["paddle"].numpy() == AGENT
    assert hit.sum() >= 3
    assert (env.state()[0]["pos"][:, 0, 2] - scene.FLOOR_Z > 0.5).all()


def test_a_plan_for_the_previous_ball_is_dropped(controller):
    from world.env import EnvConfig, TableTennisEnv

    env = TableTennisEnv(EnvConfig(num_envs=1, opponent=False, launch_pool=4, max_time=3.0))
    pos, vel, spin = launch.LaunchDistribution().sample(np.random.default_rng(4), 1, env.ball.params)
    controller.bind(env)
    env.reset(None, ball_state=(pos, vel, spin))
    controller.reset([0])
    controller.act(env.observe()[0], torch.tensor([0]), torch.tensor([[0.7, 0.0]]))
    assert 0 in controller.pending           # asked for, not planned yet
    _wait_for_plans(controller)
    controller.reset([0])                    # a new ball before the plan was taken
    env.reset(None, ball_state=(pos, vel, spin))
    controller.act(env.observe()[0], torch.tensor([0]), torch.tensor([[0.7, 0.0]]))
    assert not controller.have_plan[0]       # the old ball's plan was not used
    _wait_for_plans(controller)
    controller.act(env.observe()[0], torch.tensor([0]), torch.tensor([[0.7, 0.0]]))
    assert controller.have_plan[0]           # the new ball's was


def test_the_worker_leaves_with_its_parent(tmp_path):
    """A process killed without closing the controller leaves no planning worker behind."""
    import os
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "parent.py"
    script.write_text(
        "import os, sys, time\n"
        "from training.skills.interception.background import BackgroundPlanningController\n"
        "if __name__ == '__main__':\n"
        "    ctrl = BackgroundPlanningController()\n"
        "    print(*ctrl.pool._processes, flush=True)\n"
        "    time.sleep(60)\n")
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    worker = int(parent.stdout.readline().split()[0])
    os.kill(worker, 0)                        # alive while its parent is
    parent.send_signal(signal.SIGKILL)
    parent.wait(timeout=10)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.kill(worker, 0)
        except ProcessLookupError:
            break
        time.sleep(0.2)
    else:
        os.kill(worker, signal.SIGKILL)
        raise AssertionError("the planning worker outlived its parent")
