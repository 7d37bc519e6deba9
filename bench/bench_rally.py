"""Agent against agent, cooperative: how long two interception players keep a rally going (issue #15).

    python bench/bench_rally.py [--points 16] [--num-envs 16] [--skill backhand_drive]
        [--target 0.8 0.0] [--max-time 15] [--seed 0] [--out rally.json]

Full physics (training.strategy.physics.PhysicsMatch: both humanoids on
training.skills.interception's planned strokes, 30 Hz control, the world's aero
ball). Each point starts with a ball of the world's launch distribution struck by
the server (servers alternate); then every stroke of either player is commanded
``--skill`` aimed at ``--target``
in the striker's own frame (x towards the other end from the net, m; the far
half's middle by default), as two players practising together would.

Printed: mean rounds per point (legal returns after the launch, the paper's
"rounds") with a 95 % normal interval and its distribution, the share of points
still going at ``--max-time`` (so the mean is a lower bound), falls per 100
strokes (pelvis below 0.5 m) while the point is open, and beside them the falls after it
was decided (a world whose point is over goes on until the batch's last point ends, its
players reacting to the loose ball), and the cost: wall seconds per simulated second,
beside the raw limit measured in the same run (the same worlds stepped with both
players holding still).
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from core.cli import InputError, run_main  # noqa: E402
from data_schemas.base import atomic_write_bytes  # noqa: E402
from data_schemas.skills import SKILLS  # noqa: E402
from training.strategy import physics  # noqa: E402
from world import humanoid, scene  # noqa: E402
from world.env import EnvConfig  # noqa: E402
from world.referee import AGENT, OPP, REASONS  # noqa: E402

FALLEN_PELVIS = 0.5 + scene.FLOOR_Z   # table frame: pelvis below 0.5 m over the floor


class FixedStrategy:
    """A strategy (training.strategy's act(o, rng) -> c) that always commands one
    skill at one landing point (own frame)."""

    def __init__(self, skill: str, target):
        self.skill, self.target = SKILLS.index(skill), np.asarray(target, float)

    def act(self, o, rng):
        c = np.zeros((len(o), len(SKILLS) + 2))
        c[:, self.skill] = 1.0
        c[:, len(SKILLS):] = self.target
        return c


class FallCounter:
    """Falls (a pelvis going below FALLEN_PELVIS) per world and player, counted apart while
    the world's point is open and after it was decided (the world idles on until every point
    of its batch is over, its players reacting to the loose ball)."""

    def __init__(self, n: int):
        self.fallen = np.zeros((n, 2), bool)
        self.decided = np.zeros(n, bool)    # at the step before
        self.in_play = self.after = 0

    def update(self, pelvis_z: np.ndarray, decided: np.ndarray) -> None:
        """``pelvis_z`` (n, 2) table frame after this step; ``decided`` (n,) the points over now."""
        down = pelvis_z < FALLEN_PELVIS
        new = down & ~self.fallen
        self.in_play += int(new[~self.decided].sum())
        self.after += int(new[self.decided].sum())
        self.fallen = down
        self.decided = np.asarray(decided, bool).copy()


def measure(points: int, num_envs: int, skill: str, target, max_time: float, seed: int) -> dict:
    controllers = physics.make_players("interception")
    game = physics.PhysicsMatch(controllers, EnvConfig(num_envs=num_envs, nthread=2, seed=seed), max_time=max_time)
    env = game.env
    strategies = [FixedStrategy(skill, target), FixedStrategy(skill, target)]
    falls = FallCounter(num_envs)
    steps = [0]

    def on_step(world):
        falls.update(np.stack([s["pos"][:, 0, 2] for s in world.state()], 1), world.referee.done)
        steps[0] += 1

    start = time.perf_counter()
    result = game.play(strategies, points, np.random.default_rng(seed), on_step=on_step)
    wall = time.perf_counter() - start
    simulated = steps[0] * env.control_dt
    # raw limit: the same worlds stepped with both players holding the ready pose
    still = torch.as_tensor(np.tile(humanoid.DEFAULT_POSE, (env.n, 1)), dtype=torch.float32)
    raw_steps = 30
    t = time.perf_counter()
    for _ in range(raw_steps):
        env.step(still, still)
    raw = (time.perf_counter() - t) / (raw_steps * env.control_dt)
    rounds = result.returns.astype(float)
    strokes = int(rounds.sum() + points)          # every return, and the stroke that ended each point
    undecided = result.winner < 0
    mean = float(rounds.mean())
    half = 1.96 * float(rounds.std(ddof=1)) / np.sqrt(points) if points > 1 else float("nan")
    reasons = [REASONS[r] for r in env.referee.reason[:min(points, env.n)]]
    return {
        "schema_version": 1,
        "points": points, "skill": skill, "target": list(map(float, target)), "max_time_s": max_time,
        "seed": seed, "rounds": rounds.astype(int).tolist(), "mean_rounds": mean,
        "mean_rounds_ci95": [mean - half, mean + half], "undecided_share": float(undecided.mean()),
        "falls": falls.in_play, "strokes": strokes, "falls_per_100_strokes": 100.0 * falls.in_play / strokes,
        "falls_after_the_point": falls.after,
        "wall_s": wall, "wall_per_sim_s": wall / max(simulated, 1e-9),
        "raw_wall_per_sim_s": raw, "last_batch_end_reasons": reasons,
        "provenance": {"command": " ".join(sys.argv), "python": platform.python_version()},
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--points", type=int, default=16)
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--skill", default="backhand_drive", choices=SKILLS)
    ap.add_argument("--target", type=float, nargs=2, default=(0.8, 0.0), metavar=("X", "Y"))
    ap.add_argument("--max-time", type=float, default=15.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    if args.points < 1 or args.num_envs < 1 or args.max_time <= 0:
        raise InputError("--points, --num-envs and --max-time must be positive")
    r = measure(args.points, args.num_envs, args.skill, args.target, args.max_time, args.seed)
    lo, hi = r["mean_rounds_ci95"]
    print(f"cooperative rally, two interception players, {args.skill} at ({args.target[0]}, {args.target[1]}), "
          f"{args.points} points, seed {args.seed}, full physics 30 Hz")
    print(f"mean rounds per point {r['mean_rounds']:.2f} [{lo:.2f}, {hi:.2f}] (target >= 10; paper 10.9); "
          f"rounds {r['rounds']}")
    print(f"points still going at {args.max_time:.0f} s: {100 * r['undecided_share']:.0f} % (the mean is a lower bound)")
    print(f"falls {r['falls']} in {r['strokes']} strokes: {r['falls_per_100_strokes']:.1f} per 100 (target <= 1), "
          f"while the point is open; {r['falls_after_the_point']} more after it was decided (the world idles on, its "
          "players reacting to the loose ball, until every point of the batch is over)")
    print(f"cost: {r['wall_per_sim_s']:.1f} wall s per simulated s over {args.num_envs} worlds "
          f"(raw limit, both players still: {r['raw_wall_per_sim_s']:.2f})")
    if args.out:
        atomic_write_bytes(args.out, json.dumps(r, indent=1).encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
