"""The players' aim on random op's commands (issues #21, #15), in full physics.

    python bench/bench_aim.py [--launches 48] [--num-envs 16] [--seed 0] [--skill S ...] [--out aim.json]

Why: random op (training.strategy.opponents.RandomOpponent) commands a uniform skill and a
landing point uniform on the whole far half, edges and the strip just past the net
included, while bench_players draws its targets from the ball-control harness's inner
box (x 0.3-1.2 m, |y| <= 0.6 m); a cooperative rally against random op lasts only as long
as the strokes it commands land. This bench plays the interception players
(training.skills.interception) on ``--launches`` random launches per skill
(world.launch.LaunchDistribution, seeded as bench_players draws them), each ball with a
target drawn as random op draws it (and clipped as the matches clip it,
training.strategy.match.clip_target), one ball per episode (bench_players.single_balls).

Printed, per skill and per target region (x past the net 0-0.3 m; else within 0.1 m of a
side or the end line; else inside): the balls hit, the share of the hit balls that landed
on the far half (legal returns over paddle hits) with its 95 % Wilson interval, and the
median landing error (m, to the commanded point, landed balls). Deterministic: the same
seed and arguments give the same figures. --out writes them as JSON (schema_version,
provenance).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
import torch  # noqa: E402

import bench_players  # noqa: E402
from data_schemas import base  # noqa: E402
from data_schemas.skills import SKILLS  # noqa: E402
from training.skills import eval as skills_eval  # noqa: E402
from training.skills.interception.controller import InterceptionController  # noqa: E402
from training.strategy import match, opponents  # noqa: E402
from training.strategy.eval import wilson  # noqa: E402
from world import ball, launch  # noqa: E402

SCHEMA_VERSION = 1
NEAR_NET = 0.3       # m past the net: the "short" region
EDGE = 0.1           # m from a side line or the end line: the "edge" region
REGIONS = ("near net", "edge", "inside")


def random_op_targets(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 2) landing points as random op draws them (own frame = the agent's table frame here)."""
    return match.clip_target(opponents.random_landing(rng, n))


def region(targets: np.ndarray) -> np.ndarray:
    """(n,) index into REGIONS."""
    x, y = targets[:, 0], targets[:, 1]
    edge = (ball.HALF_L - x < EDGE) | (ball.HALF_W - np.abs(y) < EDGE)
    return np.where(x < NEAR_NET, 0, np.where(edge, 1, 2))


def measure(launches_n: int, num_envs: int, seed: int, skills=None) -> dict:
    hc = skills_eval.HarnessConfig(episodes=num_envs, num_envs=num_envs)
    params = ball.BallParams()
    pos, vel, spin = launch.LaunchDistribution().sample(np.random.default_rng([seed, 2]), launches_n, params)
    src = skills_eval.Launches("random launches", pos, vel, spin, hc.episodes)
    env = skills_eval.make_env(hc, seed)
    ctrl = InterceptionController()     # as the strategy's matches play it (physics.make_players)
    rows = {}
    for skill in skills or SKILLS:
        targets = random_op_targets(np.random.default_rng([seed, 5, SKILLS.index(skill)]), launches_n)
        counts = bench_players.single_balls(ctrl, skill, src, hc, env, np.random.default_rng([seed, 3]), targets)
        per = counts["per_ball"]
        hit, ret = np.array(per["hit"], bool), np.array(per["returned"], bool)
        err = np.full(launches_n, np.nan)
        err[ret] = counts["landing_errors_m"]
        rows[skill] = {"target": targets.tolist(), "hit": hit.tolist(), "returned": ret.tolist(),
                       "landing_error_m": [None if np.isnan(e) else e for e in err]}
    return {"launches": launches_n, "seed": seed, "skills": rows}


def cell(hit, ret, err) -> dict:
    k, n = int((ret & hit).sum()), int(hit.sum())
    lo, hi = wilson(k, n) if n else (None, None)
    e = err[ret & hit]
    return {"hit": n, "landed": k, "landed_of_hit": k / n if n else None, "ci": [lo, hi] if n else None,
            "median_error_m": float(np.median(e)) if e.size else None}


def summarise(result: dict) -> dict:
    out, pooled = {}, {name: ([], [], []) for name in REGIONS + ("all",)}
    for skill, r in result["skills"].items():
        t = np.array(r["target"])
        hit, ret = np.array(r["hit"], bool), np.array(r["returned"], bool)
        err = np.array([np.nan if e is None else e for e in r["landing_error_m"]])
        reg = region(t)
        out[skill] = {"all": cell(hit, ret, err)}
        for i, name in enumerate(REGIONS):
            out[skill][name] = cell(hit[reg == i], ret[reg == i], err[reg == i])
        for name, m in [(n, reg == i) for i, n in enumerate(REGIONS)] + [("all", np.ones(len(t), bool))]:
            for acc, v in zip(pooled[name], (hit[m], ret[m], err[m])):
                acc.append(v)
    out["all skills"] = {name: cell(*(np.concatenate(v) for v in acc)) for name, acc in pooled.items()}
    return out


def _fmt(c: dict) -> str:
    if not c["hit"]:
        return "-"
    med = "-" if c["median_error_m"] is None else f"{c['median_error_m']:.2f}"
    return f"{c['landed']}/{c['hit']} = {c['landed_of_hit']:.2f} [{c['ci'][0]:.2f}, {c['ci'][1]:.2f}] ({med} m)"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--launches", type=int, default=48, help="random launches per skill (default 48)")
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--skill", action="append", default=None, choices=SKILLS, help="only this skill (repeatable)")
    ap.add_argument("--out", type=Path, default=None, help="write the figures as JSON here")
    a = ap.parse_args(argv)
    if a.launches < 1 or a.num_envs < 1:
        print("error: --launches and --num-envs must be at least 1", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    result = measure(a.launches, a.num_envs, a.seed, a.skill)
    summary = summarise(result)
    wall = time.perf_counter() - t0
    lines = ["| skill | all | near net (x < 0.3) | edge (< 0.1 m) | inside |", "|---|---|---|---|---|"]
    for skill, s in summary.items():
        lines.append(f"| {skill} | " + " | ".join(_fmt(s[name]) for name in ("all",) + REGIONS) + " |")
    how = (f"Full physics, interception players, seed {a.seed}: per skill {a.launches} random launches, targets as "
           "random op draws them; landed of hit balls, 95 % Wilson, (median landing error to the target); "
           f"{wall:.0f} s wall.")
    print("\n".join(lines) + "\n\n" + how)
    if a.out:
        doc = {"schema_version": SCHEMA_VERSION, "kind": "bench_aim", **result, "summary": summary, "how": how,
               "wall_s": wall, "provenance": {"argv": sys.argv[1:] if argv is None else argv,
                                              "python": platform.python_version(), "torch": torch.__version__,
                                              "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}}
        base.atomic_write_bytes(a.out, (json.dumps(doc, indent=1) + "\n").encode())
        print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
