"""CPU seconds of the full-physics players: per stroke and per control step, beside the world's own stepping.

    python bench/bench_players_cpu.py [--points 16] [--seed 5] [--max-time 15] [--against TREE] [--repeats 1]
        [--out FILE.json]

Plays ``--points`` points in one batch of worlds (training.strategy.physics.PhysicsMatch,
interception players on both sides, random op's strategy on both: training.strategy.opponents
.RandomOpponent, seeded), in a fresh process per measurement (one thread for torch), and
reports from the process's CPU clock (time.process_time):

  total      the whole match (the worlds' setup excluded)
  players    inside the two controllers' ``act`` (the interception planner, the tracker's
             predictions, the paddle IK, ...)
  world      inside ``env.step`` (MuJoCo stepping both humanoids, the ball, the referee)
  mujoco     of which the MuJoCo stepping alone (the world's batch ``rollout``, both
             humanoids' physics steps): the raw limit, what a player that cost nothing would leave
  predict    of the players' time, the tracker's own MuJoCo steps (``mujoco.mj_step``: the
             interception tracker simulates its body ahead, training.skills.interception
             .tracking): what the players cost at least while they predict the same steps

divided by the strokes played (the decisions, both players) and by the control steps (of
the whole batch of worlds). Each run's match records (winners, rounds, every stroke's
command and outcome) are hashed (sha256): two code versions that play the same match give
the same digest.

``--against TREE`` runs the same measurement on the code in TREE (e.g. a
``git archive`` of an older commit; this file need not be in it), alternating the two
(ours first, then TREE, ``--repeats`` pairs), and prints the pair's CPU ratios and whether
the digests agree. Bad input exits 2 with one line.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
SCHEMA_VERSION = 1


def measure(points: int, seed: int, max_time: float) -> dict:
    """One measurement in this process (the project's modules already importable)."""
    import numpy as np
    import torch

    from training.strategy import opponents, physics
    from world.env import EnvConfig

    torch.set_num_threads(1)
    import mujoco

    clock = {"players": 0.0, "world": 0.0, "mujoco": 0.0, "predict": 0.0}
    calls = {"act": 0, "step": 0}

    def timed(fn, key, count=None):
        def wrapper(*a, **k):
            t = time.process_time()
            try:
                return fn(*a, **k)
            finally:
                clock[key] += time.process_time() - t
                if count:
                    calls[count] += 1
        return wrapper

    # the tracker calls mujoco.mj_step (the world steps through its batch rollout)
    mujoco.mj_step = timed(mujoco.mj_step, "predict")
    players = physics.make_players("interception")
    game = physics.PhysicsMatch(players, EnvConfig(num_envs=points), max_time=max_time)

    class Timed:
        """The world's MuJoCo batch with its rollout (the physics steps) timed."""
        def __init__(self, batch):
            self._batch, self.rollout = batch, timed(batch.rollout, "mujoco")

        def __getattr__(self, name):
            return getattr(self._batch, name)

    game.env.batch = Timed(game.env.batch)
    for c in players:
        c.act = timed(c.act, "players", "act")
    game.env.step = timed(game.env.step, "world", "step")
    strategies = [opponents.RandomOpponent(), opponents.RandomOpponent()]
    t0 = time.process_time()
    wall0 = time.perf_counter()
    result = game.play(strategies, points, np.random.default_rng(seed))
    total = time.process_time() - t0
    wall = time.perf_counter() - wall0
    h = hashlib.sha256()
    for arr in (result.winner, result.returns, result.server):
        h.update(np.ascontiguousarray(arr).tobytes())
    for key in sorted(result.records):
        h.update(key.encode())
        h.update(np.ascontiguousarray(result.records[key]).tobytes())
    strokes = int(len(result.records["outcome"]))
    steps = calls["step"]
    out = {"points": points, "seed": seed, "strokes": strokes, "control_steps": steps,
           "cpu_s": {"total": round(total, 2), "players": round(clock["players"], 2),
                     "world": round(clock["world"], 2), "mujoco": round(clock["mujoco"], 3),
                     "predict": round(clock["predict"], 2)},
           "wall_s": round(wall, 1), "digest": h.hexdigest()}
    for key in ("total", "players", "mujoco", "predict"):
        out[f"{key}_per_stroke_s"] = round(clock.get(key, total) / max(strokes, 1), 4) if key != "total" \
            else round(total / max(strokes, 1), 4)
        out[f"{key}_per_step_ms"] = round(1e3 * (clock.get(key, total) if key != "total" else total)
                                          / max(steps, 1), 3)
    out["mujoco_timed"] = clock["mujoco"] > 0
    return out


def run_worker(tree: Path, points: int, seed: int, max_time: float) -> dict:
    """One measurement in a fresh process on the code in ``tree``."""
    env = dict(os.environ, PYTHONPATH=str(tree), TT_PROGRESS="0")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", str(tree), "--points", str(points),
           "--seed", str(seed), "--max-time", str(max_time)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=str(tree))
    if done.returncode != 0:
        tail = (done.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"the measurement on {tree} failed: {tail}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--points", type=int, default=16, help="points, one batch of that many worlds (default 16)")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--max-time", type=float, default=15.0, help="s per point at most (default 15)")
    ap.add_argument("--against", type=Path, default=None, help="another code tree to measure, paired")
    ap.add_argument("--repeats", type=int, default=1, help="measurement pairs (default 1)")
    ap.add_argument("--out", type=Path, default=None, help="write the figures as JSON here")
    ap.add_argument("--worker", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.points < 1 or args.repeats < 1 or not args.max_time > 0:
        print("error: --points and --repeats must be >= 1 and --max-time > 0", file=sys.stderr)
        return 2
    if args.worker is not None:
        sys.path.insert(0, str(args.worker.resolve()))
        print(json.dumps(measure(args.points, args.seed, args.max_time)))
        return 0
    if args.against is not None and not (args.against / "world" / "ball.py").is_file():
        print(f"error: {args.against}: not a code tree of this project (no world/ball.py)", file=sys.stderr)
        return 2
    runs = []
    for r in range(args.repeats):
        for name, tree in (("this", HERE),) + ((("against", args.against.resolve()),) if args.against else ()):
            try:
                fig = run_worker(tree, args.points, args.seed, args.max_time)
            except RuntimeError as exc:
                print(f"error: {exc}", file=sys.stderr)
                return 1
            fig["code"], fig["repeat"] = name, r
            runs.append(fig)
            print(json.dumps(fig), flush=True)
    summary = {}
    for name in ("this", "against"):
        mine = [f for f in runs if f["code"] == name]
        if mine:
            summary[name] = {k: round(sum(f["cpu_s"][k] for f in mine) / len(mine), 2)
                             for k in ("total", "players", "world", "mujoco", "predict")}
    if args.against is not None:
        pairs = [(a, b) for a, b in zip(runs[0::2], runs[1::2])]
        summary["total_ratio_against_over_this"] = [round(b["cpu_s"]["total"] / a["cpu_s"]["total"], 2)
                                                    for a, b in pairs]
        summary["players_ratio_against_over_this"] = [round(b["cpu_s"]["players"] / a["cpu_s"]["players"], 2)
                                                      for a, b in pairs]
        summary["same_match"] = all(a["digest"] == b["digest"] for a, b in pairs)
    summary["how"] = ("process CPU (time.process_time) of one match of --points points in a fresh process per "
                      "measurement, torch 1 thread; players = the controllers' act, world = env.step, mujoco = "
                      "the batch rollout inside it; predict = mujoco.mj_step (the tracker's predictions); per stroke = over the strokes (decisions) of both players")
    print(json.dumps(summary))
    if args.out:
        from data_schemas.base import atomic_write_bytes
        doc = {"schema": "bench_players_cpu", "schema_version": SCHEMA_VERSION, "runs": runs, "summary": summary,
               "args": {k: str(v) for k, v in vars(args).items() if k != "worker"},
               "provenance": {"python": platform.python_version(), "machine": platform.machine(),
                              "load_at_end": os.getloadavg()[0]}}
        atomic_write_bytes(args.out, (json.dumps(doc, indent=1) + "\n").encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
