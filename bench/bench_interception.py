"""Why the interception player misses, and what its pieces cost (docs/results/2026-12-24-players.md).

    python bench/bench_interception.py [--launches 32] [--skill forehand_drive] [--seed 1] [--plans 20] [--no-footwork]
        [--step-reach M]

Full physics (TableTennisEnv, 30 Hz control), one random launch per world, the
skill commanded, landing targets uniform on the far half. Printed:

reach      per ball, when the plan freezes (0.15 s before the contact), the paddle IK's
           residual at the planned contact from the controller's contact posture (the
           reach map's stored posture polished); "reachable" = under 3 cm. Paddle hits among reachable and unreachable balls.
tracking   the paddle's distance to the planned contact at the control step closest
           to the contact time (balls whose plan held to the contact).
hits       a paddle touch while the point is open (the referee has not decided it): a ball
           that bounced twice on the agent's half and is swung at afterwards is no hit
           (printed beside, as touched late); legal returns as the referee rules them.
misses     each ball not hit, by its contact at the frozen plan: none planned (no contact
           in front of the body after the bounce), out of reach to the left or right
           of the pelvis (residual over 3 cm), or in reach (the swing missed it); with the
           time from the first plan to the contact.
steps      with --step-reach: the worlds that side-stepped (StrokeTiming.step_reach,
           training.skills.interception.stepping), their hits and falls.
feet       falls (pelvis under 0.5 m), each world's highest foot lift (foot body above
           its start) and farthest foot slide over the 3 s: the footwork must keep the
           feet on the floor.
cost       ms per plan for one ball (training.skills.interception.planner.plan), beside
           the raw limit measured in the same run: one world.ball.BallSim step for one
           ball (the planner's flights are made of such steps), and ms per controller
           step for one world.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from data_schemas.skills import SKILLS  # noqa: E402
from training.skills.interception import planner  # noqa: E402
from training.skills.interception.controller import InterceptionController, StrokeTiming  # noqa: E402
from world import ball, humanoid, launch, scene  # noqa: E402
from world.env import EnvConfig, TableTennisEnv  # noqa: E402
from world.referee import AGENT, BOUNCED, OPP  # noqa: E402

REACHED = 0.03   # m of IK residual


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--launches", type=int, default=32)
    ap.add_argument("--skill", default="forehand_drive", choices=SKILLS)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--plans", type=int, default=20, help="single-ball plans timed")
    ap.add_argument("--no-footwork", action="store_true", help="the pelvis does not turn (StrokeTiming.turn_limit 0)")
    ap.add_argument("--step-reach", type=float, default=float("inf"),
                    help="side-step for forehand contacts further than this left of the pelvis, m (default: never)")
    args = ap.parse_args(argv)
    n = args.launches
    env = TableTennisEnv(EnvConfig(num_envs=n, opponent=False, max_time=3.0, launch_pool=4))
    rng = np.random.default_rng(args.seed)
    pos, vel, spin = launch.LaunchDistribution().sample(rng, n, env.ball.params)
    targets = np.stack([rng.uniform(0.35, 1.05, n), rng.uniform(-0.5, 0.5, n)], 1)
    timing = dataclasses.replace(StrokeTiming(), turn_limit=0.0) if args.no_footwork else StrokeTiming()
    timing = dataclasses.replace(timing, step_reach=args.step_reach)
    ctrl = InterceptionController(timing=timing).bind(env)
    env.reset(None, ball_state=(pos, vel, spin))
    ctrl.reset(np.arange(n))
    env.set_targets(0, targets)
    command, target = torch.full((n,), SKILLS.index(args.skill)), torch.as_tensor(targets, dtype=torch.float32)
    hit, returned = np.zeros(n, bool), np.zeros(n, bool)
    late = np.zeros(n, bool)     # touched only after the point was decided (not a hit)
    residual, tracking = np.full(n, np.nan), np.full(n, np.nan)
    frozen = np.full((n, 3), np.nan)             # the contact at the frozen plan, pelvis frame
    first_lead = np.full(n, np.nan)              # s from the first plan to its contact
    feet = [humanoid.BODY_NAMES.index(f"{side}_foot") for side in ("right", "left")]
    feet_start = env.state()[0]["pos"][:, feet].copy()
    lift, slide, lowest = np.zeros(n), np.zeros(n), np.full(n, np.inf)
    stepped = np.zeros(n, bool)
    steps, step_s = int(np.ceil(3.0 / env.control_dt)), 0.0
    for _ in range(steps):
        state = env.state()[0]
        new = ctrl.have_plan & np.isnan(first_lead)
        first_lead[new] = (ctrl.plan_time - ctrl.clock)[new]
        for i in np.flatnonzero(ctrl.have_plan & np.isnan(residual) & (ctrl.plan_time - ctrl.clock < 0.15)):
            rot = state["mat"][i, 0]
            contact = rot.T @ (ctrl.point[i] - state["pos"][i, 0])
            frozen[i] = contact
            posture = ctrl.contact_posture(i, state["pos"][i, 0], rot)
            residual[i] = np.linalg.norm(ctrl.ik.paddle_pose(posture)[0] - contact)
        t = time.perf_counter()
        open_point = ~env.referee.done
        action = ctrl.act(env.observe()[0], command, target)
        step_s += time.perf_counter() - t
        result = env.step(action)
        # after the step the world is at clock + dt; the closest step to the contact
        at = ctrl.have_plan & np.isnan(tracking) & (np.abs(ctrl.clock + env.control_dt - ctrl.plan_time)
                                                    <= env.control_dt / 2)
        after = env.state()[0]
        tracking[at] = np.linalg.norm(after["paddle"][at] - ctrl.point[at], axis=1)
        lift = np.maximum(lift, (after["pos"][:, feet, 2] - feet_start[:, :, 2]).max(1))
        slide = np.maximum(slide, np.linalg.norm(after["pos"][:, feet, :2] - feet_start[:, :, :2], axis=2).max(1))
        lowest = np.minimum(lowest, after["pos"][:, 0, 2] - scene.FLOOR_Z)
        stepped |= ctrl.step_state > 0
        touched = result.events["paddle"].numpy() == AGENT
        hit |= touched & open_point
        late |= touched & ~open_point & ~hit
        ref = env.referee
        returned |= (ref.striker == AGENT) & (ref.phase == BOUNCED) & (ref.winner != OPP)
    reach = residual < REACHED
    print(f"{args.skill}, {n} random launches (seed {args.seed}), full physics, 30 Hz control, "
          f"footwork {'off' if args.no_footwork else 'on'}, side steps "
          f"{'beyond ' + str(args.step_reach) + ' m' if np.isfinite(args.step_reach) else 'off'}")
    print(f"paddle hits {hit.sum()}/{n}, legal returns {returned.sum()}/{n} (hits while the point is open; "
          f"{late.sum()} more balls touched only after the point was decided, most of them after a second "
          "bounce on the table)")
    print(f"reachable at the frozen plan (IK residual < {100 * REACHED:.0f} cm): {reach.sum()}/{n}; "
          f"hits among them {hit[reach].sum()}/{reach.sum()}, among the others {hit[~reach].sum()}/{(~reach).sum()}")
    measured = ~np.isnan(tracking)
    print(f"paddle to planned contact at the contact step: median {100 * np.median(tracking[measured]):.1f} cm "
          f"over {measured.sum()} balls ({100 * np.median(tracking[measured & reach]):.1f} cm on reachable ones)")
    missed = ~hit
    planned = ~np.isnan(frozen[:, 0])
    kinds = {"no contact planned": missed & ~planned,
             "out of reach, left of the pelvis": missed & planned & ~reach & (frozen[:, 1] > 0),
             "out of reach, right of the pelvis": missed & planned & ~reach & (frozen[:, 1] <= 0),
             "in reach, the swing missed": missed & planned & reach}
    print(f"misses {missed.sum()}: " + "; ".join(
        f"{name} {mask.sum()}" + (f" (y {np.round(frozen[mask, 1], 2).tolist()} m)" if "reach," in name and mask.any() else "")
        for name, mask in kinds.items()))
    lead = first_lead[missed & ~np.isnan(first_lead)]
    if lead.size:
        print(f"  time from the first plan to the contact, missed balls: median {np.median(lead):.2f} s "
              f"(all balls {np.nanmedian(first_lead):.2f} s)")
    if np.isfinite(args.step_reach):
        print(f"steps (contacts beyond {args.step_reach} m left): {stepped.sum()}/{n} worlds stepped; hits among them "
              f"{hit[stepped].sum()}, returns {returned[stepped].sum()}, falls {(lowest[stepped] < 0.5).sum()}")
    print(f"feet: falls {(lowest < 0.5).sum()}/{n}; highest foot lift per world median {100 * np.median(lift):.1f} cm, "
          f"over 3 cm in {(lift > 0.03).sum()}/{n}, max {100 * lift.max():.1f} cm; farthest foot slide median "
          f"{100 * np.median(slide):.1f} cm, max {100 * slide.max():.1f} cm (fallen worlds included)")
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
