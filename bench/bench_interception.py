"""Why the interception player misses, and what its pieces cost (docs/results/2026-12-24-players.md).

    python bench/bench_interception.py [--launches 32] [--skill forehand_drive] [--seed 1] [--plans 20]

Full physics (TableTennisEnv, 30 Hz control), one random launch per world, the
skill commanded, landing targets uniform on the far half. Printed:

reach      per ball, when the plan freezes (0.15 s before the contact), the paddle IK's
           residual at the planned contact from the controller's contact posture (the
           reach map's stored posture polished); "reachable" = under 3 cm. Paddle hits among reachable and unreachable balls.
tracking   the paddle's distance to the planned contact at the control step closest
           to the contact time (balls whose plan held to the contact).
cost       ms per plan for one ball (training.skills.interception.planner.plan), beside
           the raw limit measured in the same run: one world.ball.BallSim step for one
           ball (the planner's flights are made of such steps), and ms per controller
           step for one world.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from data_schemas.skills import SKILLS  # noqa: E402
from training.skills.interception import planner  # noqa: E402
from training.skills.interception.controller import InterceptionController  # noqa: E402
from world import ball, launch, scene  # noqa: E402
from world.env import EnvConfig, TableTennisEnv  # noqa: E402
from world.referee import AGENT, BOUNCED, OPP  # noqa: E402

REACHED = 0.03   # m of IK residual


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--launches", type=int, default=32)
    ap.add_argument("--skill", default="forehand_drive", choices=SKILLS)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--plans", type=int, default=20, help="single-ball plans timed")
    args = ap.parse_args(argv)
    n = args.launches
    env = TableTennisEnv(EnvConfig(num_envs=n, opponent=False, max_time=3.0, launch_pool=4))
    rng = np.random.default_rng(args.seed)
    pos, vel, spin = launch.LaunchDistribution().sample(rng, n, env.ball.params)
    targets = np.stack([rng.uniform(0.35, 1.05, n), rng.uniform(-0.5, 0.5, n)], 1)
    ctrl = InterceptionController().bind(env)
    env.reset(None, ball_state=(pos, vel, spin))
    ctrl.reset(np.arange(n))
    env.set_targets(0, targets)
    command, target = torch.full((n,), SKILLS.index(args.skill)), torch.as_tensor(targets, dtype=torch.float32)
    hit, returned = np.zeros(n, bool), np.zeros(n, bool)
    residual, tracking = np.full(n, np.nan), np.full(n, np.nan)
    steps, step_s = int(np.ceil(3.0 / env.control_dt)), 0.0
    for _ in range(steps):
        state = env.state()[0]
        for i in np.flatnonzero(ctrl.have_plan & np.isnan(residual) & (ctrl.plan_time - ctrl.clock < 0.15)):
            rot = state["mat"][i, 0]
            contact = rot.T @ (ctrl.point[i] - state["pos"][i, 0])
            posture = ctrl.contact_posture(i, state["pos"][i, 0], rot)
            residual[i] = np.linalg.norm(ctrl.ik.paddle_pose(posture)[0] - contact)
        t = time.perf_counter()
        action = ctrl.act(env.observe()[0], command, target)
        step_s += time.perf_counter() - t
        result = env.step(action)
        # after the step the world is at clock + dt; the closest step to the contact
        at = ctrl.have_plan & np.isnan(tracking) & (np.abs(ctrl.clock + env.control_dt - ctrl.plan_time)
                                                    <= env.control_dt / 2)
        tracking[at] = np.linalg.norm(env.state()[0]["paddle"][at] - ctrl.point[at], axis=1)
        hit |= result.events["paddle"].numpy() == AGENT
        ref = env.referee
        returned |= (ref.striker == AGENT) & (ref.phase == BOUNCED) & (ref.winner != OPP)
    reach = residual < REACHED
    print(f"{args.skill}, {n} random launches (seed {args.seed}), full physics, 30 Hz control")
    print(f"paddle hits {hit.sum()}/{n}, legal returns {returned.sum()}/{n}")
    print(f"reachable at the frozen plan (IK residual < {100 * REACHED:.0f} cm): {reach.sum()}/{n}; "
          f"hits among them {hit[reach].sum()}/{reach.sum()}, among the others {hit[~reach].sum()}/{(~reach).sum()}")
    measured = ~np.isnan(tracking)
    print(f"paddle to planned contact at the contact step: median {100 * np.median(tracking[measured]):.1f} cm "
          f"over {measured.sum()} balls ({100 * np.median(tracking[measured & reach]):.1f} cm on reachable ones)")
    # cost: one-ball plans beside one BallSim step of one ball
    params = ball.BallParams()
    root, mat = np.array([[-scene.PLAYER_DISTANCE, 0.0, 0.17]]), np.eye(3)[None]
    plan_ms = []
    for i in range(min(args.plans, n)):
        t = time.perf_counter()
        planner.plan(pos[i:i + 1], vel[i:i + 1], spin[i:i + 1], root, mat, [args.skill], targets[i:i + 1], params)
        plan_ms.append(1e3 * (time.perf_counter() - t))
    sim = ball.BallSim(1, params)
    sim.set(pos[:1], vel[:1], spin[:1])
    t = time.perf_counter()
    for _ in range(200):
        sim.step(scene.TIMESTEP)
    raw_ms = 1e3 * (time.perf_counter() - t) / 200
    print(f"plan, one ball: median {np.median(plan_ms):.0f} ms, max {max(plan_ms):.0f} ms "
          f"(raw limit: one BallSim step of one ball {raw_ms:.2f} ms, so a plan is ~{np.median(plan_ms) / raw_ms:.0f} steps)")
    print(f"controller step, {n} worlds: {1e3 * step_s / steps:.0f} ms ({1e3 * step_s / steps / n:.1f} ms per world; "
          f"the control step is {1e3 * env.control_dt:.1f} ms)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
