"""The side step alone (training.skills.interception.stepping), no ball: how far the
pelvis gets and when, and what the feet do (docs/results/2026-12-24-players.md).

    python bench/bench_side_step.py [--distance 0.3] [--seconds 2.0] [--upper ready|default] [--no-feedforward]

Full physics (TableTennisEnv, one world, 30 Hz control), the humanoid settled 0.3 s in
its default pose, then a step of ``--distance`` m to the left and one to the right,
the body off the legs held in the default pose or the interception player's ready
pose (the paddle held out in front). Printed per direction: the pelvis's sideways
travel at 0.6, 0.9, 1.2 and 1.5 s and at the end; the swing foot's highest lift and
where it ended; the stance foot's largest lift and slide; both feet's tilt at the end
(degrees from flat); the lowest pelvis height (a fall: under 0.5 m). Cost: ms per
stepper call beside the raw limit measured in the same run, one env step of the world.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from training.skills.interception import stepping  # noqa: E402
from world import humanoid, scene  # noqa: E402
from world.env import EnvConfig, TableTennisEnv  # noqa: E402

FEET = [humanoid.BODY_NAMES.index(f"{side}_foot") for side in ("right", "left")]


def side_step(distance: float, seconds: float, upper: np.ndarray, timing: stepping.StepTiming):
    env = TableTennisEnv(EnvConfig(num_envs=1, opponent=False, max_time=100.0, launch_pool=4))
    env.reset(None, ball_state=(np.array([[3.0, 2.0, 1.0]]), np.zeros((1, 3)), np.zeros((1, 3))))
    for _ in range(9):
        env.step(torch.as_tensor(upper[None], dtype=torch.float32))
    stepper = stepping.SideStepper(timing)
    body = [a[0] for a in env.player_state(0)]
    com, _, ankles = stepper.body(*body)
    start = env.state()[0]
    pelvis0, feet0 = start["pos"][0, 0].copy(), start["pos"][0, FEET].copy()
    mat = start["mat"][0, 0]
    stepper.start(ankles, float(np.arctan2(mat[1, 0], mat[0, 0])), com, body[0][2], distance)
    rows, step_s, call_s, t = [], 0.0, 0.0, 0.0
    while t < seconds - 1e-9:
        tick = time.perf_counter()
        targets = stepper.targets(t, *[a[0] for a in env.player_state(0)], upper)
        tock = time.perf_counter()
        env.step(torch.as_tensor(targets[None], dtype=torch.float32))
        call_s += tock - tick
        step_s += time.perf_counter() - tock
        t += env.control_dt
        state = env.state()[0]
        rows.append(dict(t=t, phase=stepper.phase(t), pelvis=state["pos"][0, 0] - pelvis0,
                         height=state["pos"][0, 0, 2] - scene.FLOOR_Z, feet=state["pos"][0, FEET] - feet0,
                         up=state["mat"][0, FEET][:, 2, 2]))
    return stepper, rows, 1e3 * call_s / len(rows), 1e3 * step_s / len(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--distance", type=float, default=0.3)
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--upper", choices=("default", "ready"), default="default",
                    help="the body off the legs: the default pose, or the interception player's ready pose")
    ap.add_argument("--no-feedforward", action="store_true",
                    help="the legs' PD targets without the feed-forward torques")
    args = ap.parse_args(argv)
    if args.upper == "ready":
        from training.skills.interception.controller import InterceptionController

        upper = InterceptionController().ready.copy()
    else:
        upper = np.array(humanoid.DEFAULT_POSE)
    timing = stepping.StepTiming(feedforward=not args.no_feedforward)
    print(f"side step {args.distance} m, {args.seconds} s, full physics, 30 Hz control, upper body {args.upper}; "
          f"shift {timing.shift} s, swing {timing.swing} s, transfer {timing.transfer} s, "
          f"feed-forward {'on' if timing.feedforward else 'off'}")
    for distance in (args.distance, -args.distance):
        stepper, rows, call_ms, step_ms = side_step(distance, args.seconds, upper, timing)
        swing, stance = stepper.plan["swing"], stepper.plan["stance"]
        sign = np.sign(distance)

        def at(when):
            return sign * min(rows, key=lambda r: abs(r["t"] - when))["pelvis"][1]

        last = rows[-1]
        tilt = np.degrees(np.arccos(np.clip(last["up"], -1.0, 1.0)))
        lift = max(r["feet"][swing, 2] for r in rows)
        times = [when for when in (0.6, 0.9, 1.2, 1.5) if when <= args.seconds + 1e-9]
        print(f"{'left' if distance > 0 else 'right'}: pelvis over "
              f"{' / '.join(f'{at(when):.3f}' for when in times)} m at {' / '.join(map(str, times))} s, "
              f"{sign * last['pelvis'][1]:.3f} m at {last['t']:.1f} s")
        print(f"  swing foot: lifted {100 * lift:.1f} cm, ended {sign * last['feet'][swing, 1]:.3f} m over; "
              f"stance foot: lift max {100 * max(r['feet'][stance, 2] for r in rows):.1f} cm, slide max "
              f"{100 * max(np.linalg.norm(r['feet'][stance, :2]) for r in rows):.1f} cm")
        lowest = min(r["height"] for r in rows)
        print(f"  feet tilt at the end (right, left) {tilt[0]:.1f}, {tilt[1]:.1f} deg; lowest pelvis "
              f"{lowest:.3f} m ({'fell' if lowest < 0.5 else 'standing'})")
        print(f"  cost: stepper {call_ms:.2f} ms per control step (raw limit: one env step of the world "
              f"{step_ms:.2f} ms)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
