"""The players' targets (issue #15), measured in full physics for the controllers of a train-skills folder.

    python bench/bench_players.py SKILLS_DIR [--cases eval_cases.json] [--mode et] [--launches 64]
        [--episodes 16] [--max-hits 30] [--num-envs 16] [--seed 0] [--no-aero] [--out players.json]
        [--motions motion_library.json]

Per skill the controller can be commanded (training.skills.controllers.SkillController,
``--mode``: "et" per-skill ball controls by default, or "ours", "ase", "case", or "interception",
the planned strokes of training.skills.interception, which need no checkpoints; they
play each skill's whole-body style from ``--motions`` or else from the motion library
SKILLS_DIR was trained on, when it names one: training.skills.interception.style):

strokes   one ball per episode, the skill commanded, a landing target uniform on the
          far half: ``--launches`` random launches (world.launch.LaunchDistribution,
          the training distribution, seeded) and, with --cases, as many ball-log
          evaluation cases. Per ball: a paddle hit (the agent's paddle touched the ball),
          a legal return (the referee: the agent's hit landed on the far half), the
          landing error (m, landing point to target, legal returns only) and a fall
          (pelvis below 0.5 m). An episode ends at the return's bounce, the referee's
          decision, a fall, a stopped world or after 3 s.
rallies   with --cases: training.skills.eval.run_rallies, the eval-skills harness,
          ``--episodes`` rallies on the cases with this one skill commanded: Avg Hits.

Printed: one table, every rate with its 95 % Wilson interval (Avg Hits: 95 % normal),
the issue's targets beside it (hits >= 90 %, returns >= 75 %, landing error median
<= 0.30 m, Avg Hits >= 10, falls per 100 strokes: the fewer the better) and how
it was measured. --out writes the same as JSON (schema_version, provenance).
Bad input (no folder, no controllers of the mode, unreadable cases) exits 2 with one line.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from data_schemas import base  # noqa: E402
from data_schemas.skills import SKILLS  # noqa: E402
from training.skills import eval as skills_eval  # noqa: E402
from training.skills.controllers import MODES  # noqa: E402
from training.strategy.eval import wilson  # noqa: E402
from world import ball, launch, scene  # noqa: E402
from world.referee import AGENT, BOUNCED, OPP  # noqa: E402

SCHEMA_VERSION = 1
TARGETS = {"paddle_hits": (">=", 0.90), "legal_returns": (">=", 0.75), "landing_error_median_m": ("<=", 0.30),
           "avg_hits": (">=", 10.0), "falls_per_100_strokes": ("<=", None)}


def single_balls(ctrl, skill: str, launches: "skills_eval.Launches", hc: "skills_eval.HarnessConfig", env,
                 rng: np.random.Generator) -> dict:
    """One ball per episode, ``skill`` commanded, every ball of ``launches``; the counts."""
    n_worlds, n = env.n, len(launches)
    ref = env.referee
    if hasattr(ctrl, "bind"):      # a planning controller reads the ball from the world
        ctrl.bind(env)
    hit, ret, fell = np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool)
    errors = np.full(n, np.nan)
    targets = np.stack([rng.uniform(*hc.target_x, n), rng.uniform(*hc.target_y, n)], -1)
    max_steps = int(math.ceil(hc.ball_time / env.control_dt)) + 2
    cmd = torch.full((n_worlds,), SKILLS.index(skill), dtype=torch.long)
    for start in range(0, n, n_worlds):
        ids = np.arange(start, min(n, start + n_worlds))   # balls of this chunk
        k = ids.size
        pad = np.resize(ids, n_worlds)                       # idle worlds replay a ball, ignored
        env.reset(None, ball_state=(launches.pos[pad], launches.vel[pad], launches.spin[pad]))
        serve = np.flatnonzero(launches.serve[pad])
        if serve.size:
            ref.start(serve, striker=OPP, serve=True)
        ctrl.reset(np.arange(n_worlds))
        target = torch.as_tensor(targets[pad], dtype=torch.float32)
        env.set_targets(0, targets[pad])
        obs = env.observe()[0]
        active = np.arange(n_worlds) < k
        for _ in range(max_steps):
            if not active.any():
                break
            res = env.step(ctrl.act(obs, cmd, target))
            ev = res.events
            h = active & (ev["paddle"].numpy() == AGENT)
            hit[ids[h[:k]]] = True
            height = env.state()[0]["pos"][:, 0, 2] - scene.FLOOR_Z
            down = active & (height < hc.fall_height)
            fell[ids[down[:k]]] = True
            ok = active & (ref.striker == AGENT) & (ref.phase == BOUNCED) & (ref.winner != OPP)
            land = ev["table_pos"].numpy()[:, :2]
            for i in np.flatnonzero(ok):
                ret[ids[i]] = True
                errors[ids[i]] = float(np.linalg.norm(land[i] - targets[pad][i]))
            active &= ~(ok | res.done.numpy() | down)
            obs = res.obs[0]
    return {"balls": int(n), "paddle_hits": int(hit.sum()), "legal_returns": int(ret.sum()),
            "falls": int(fell.sum()), "landing_errors_m": errors[ret].tolist()}


def rate(k: int, n: int) -> dict:
    lo, hi = wilson(k, n) if n else (None, None)
    return {"value": k / n if n else None, "ci": [lo, hi] if n else None, "count": k, "of": n}


def summarise(counts: dict) -> dict:
    n, errs = counts["balls"], np.asarray(counts["landing_errors_m"])
    falls = rate(counts["falls"], n)
    return {"balls": n, "paddle_hits": rate(counts["paddle_hits"], n),
            "legal_returns": rate(counts["legal_returns"], n),
            "landing_error_median_m": float(np.median(errs)) if errs.size else None,
            "falls_per_100_strokes": {"value": None if falls["value"] is None else 100 * falls["value"],
                                      "ci": None if falls["ci"] is None else [100 * c for c in falls["ci"]],
                                      "count": falls["count"], "of": n}}


def measure(skills_dir: Path, mode: str, cases: Path | None, launches_n: int, episodes: int, max_hits: int,
            num_envs: int, seed: int, aero: bool = True, motions: Path | None = None) -> dict:
    ctrl = skills_eval.default_loader(seed, motions)(skills_dir, mode)   # the loader eval-skills uses
    if ctrl.mode != mode:
        raise ValueError(f"{skills_dir}: no {mode!r} controllers (the loader fell back to {ctrl.mode!r})")
    hc = skills_eval.HarnessConfig(episodes=max(1, episodes), num_envs=num_envs, max_hits=max_hits, aero=aero)
    params = ball.BallParams(aero=aero)
    pos, vel, spin = launch.LaunchDistribution().sample(np.random.default_rng([seed, 2]), launches_n, params)
    sources = {"random": skills_eval.Launches("random launches", pos, vel, spin, hc.episodes)}
    if cases is not None:
        sources["cases"] = skills_eval.case_launches(cases, hc)
    env = skills_eval.make_env(dataclasses.replace(hc, episodes=max(hc.episodes, num_envs)), seed)
    rally_env = skills_eval.make_env(hc, seed)
    plan = skills_eval.Plan(hc, seed)
    out = {}
    for skill in ctrl.skills:
        row = {}
        for name, src in sources.items():
            counts = single_balls(ctrl, skill, src, hc, env, np.random.default_rng([seed, 3, SKILLS.index(skill)]))
            row[name] = {**summarise(counts), "counts": counts}
        if "cases" in sources:
            res = skills_eval.run_rallies(ctrl, [skill], sources["cases"], plan, hc, rally_env, desc=f"{skill} rallies")
            m = skills_eval.rally_metrics(res)
            row["rallies"] = {"episodes": m["episodes"], "avg_hits": m["avg_hits"], "end_reasons": m["end_reasons"]}
        out[skill] = row
    return {"mode": mode, "style": getattr(ctrl, "style_note", None), "skills": out, "harness": {"launches": launches_n, "cases": str(cases) if cases else None,
                                                     "episodes": hc.episodes, "max_hits": max_hits, "aero": aero,
                                                     "ball_time_s": hc.ball_time, "fall_height_m": hc.fall_height,
                                                     "target_x": list(hc.target_x), "target_y": list(hc.target_y)}}


def _cell(fig, pct: bool = True) -> str:
    if fig is None or fig.get("value") is None:
        return "-"
    scale = 100 if pct else 1
    lo, hi = fig["ci"]
    return f"{scale * fig['value']:.1f} [{scale * lo:.1f}, {scale * hi:.1f}]"


def table(result: dict) -> str:
    lines = ["| skill | source | balls | paddle hits % (>= 90) | legal returns % (>= 75) | landing error median m "
             "(<= 0.30) | falls / 100 strokes | Avg Hits on cases (>= 10) |", "|---|---|---|---|---|---|---|---|"]
    for skill, row in result["skills"].items():
        for src in ("random", "cases"):
            if src not in row:
                continue
            r = row[src]
            med = "-" if r["landing_error_median_m"] is None else f"{r['landing_error_median_m']:.3f}"
            avg = "-"
            if src == "cases" and "rallies" in row:
                a = row["rallies"]["avg_hits"]
                avg = f"{a['value']:.2f}" + (f" [{a['ci'][0]:.2f}, {a['ci'][1]:.2f}]" if a.get("ci") else "")
            lines.append(f"| {skill} | {src} | {r['balls']} | {_cell(r['paddle_hits'])} | "
                         f"{_cell(r['legal_returns'])} | "
                         f"{med} | {_cell(r['falls_per_100_strokes'], pct=False)} | {avg} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("skills_dir", type=Path, help="a train-skills output folder")
    ap.add_argument("--cases", type=Path, default=None, help="eval_cases.json (ball-log evaluation cases)")
    ap.add_argument("--mode", default="et", choices=[m for m in MODES if m != "imitation"] + ["interception"])
    ap.add_argument("--launches", type=int, default=64, help="random launches per skill (default 64)")
    ap.add_argument("--episodes", type=int, default=16, help="rally episodes per skill on the cases (default 16)")
    ap.add_argument("--max-hits", type=int, default=30, help="returns per rally cap (default 30)")
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-aero", action="store_true", help="the paper's ball (no drag, no Magnus)")
    ap.add_argument("--out", type=Path, default=None, help="write the figures as JSON here")
    ap.add_argument("--motions", type=Path, default=None,
                    help="interception: the motion library of the skills' styles (default: SKILLS_DIR's)")
    a = ap.parse_args(argv)
    for flag, v in (("--launches", a.launches), ("--episodes", a.episodes), ("--max-hits", a.max_hits),
                    ("--num-envs", a.num_envs)):
        if v < 1:
            ap.error(f"{flag} must be at least 1")
    torch.set_num_threads(1)
    if not a.skills_dir.is_dir():
        print(f"error: {a.skills_dir}: not a train-skills output folder", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        result = measure(a.skills_dir, a.mode, a.cases, a.launches, a.episodes, a.max_hits, a.num_envs, a.seed,
                         aero=not a.no_aero, motions=a.motions)
    except (FileNotFoundError, ValueError, skills_eval.EvalError) as e:   # base.SchemaError is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    how = (f"Full physics (TableTennisEnv, {'drag and Magnus' if not a.no_aero else 'no drag'}, 30 Hz control), "
           f"mode {a.mode!r}, seed {a.seed}: per skill {a.launches} random launches"
           + (f" and the {a.cases} cases, one ball each, then {a.episodes} rallies on the cases"
              if a.cases else " (no cases: no Avg Hits)")
           + f"; deterministic actions; 95 % Wilson intervals (Avg Hits: normal); {wall:.0f} s."
           + (f" Played {result['style']}." if result.get("style") else ""))
    print(f"# players: {a.skills_dir}\n\n{table(result)}\n\n{how}")
    if a.out:
        doc = {"schema_version": SCHEMA_VERSION, "kind": "bench_players", "targets": TARGETS, **result,
               "how": how, "wall_s": wall,
               "provenance": {"skills_dir": str(a.skills_dir.resolve()), "argv": sys.argv[1:] if argv is None else argv,
                              "checkpoints": skills_eval.checkpoint_files(a.skills_dir),
                              "python": platform.python_version(), "torch": torch.__version__,
                              "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}}
        a.out.parent.mkdir(parents=True, exist_ok=True)
        base.atomic_write_bytes(a.out, (json.dumps(doc, indent=1) + "\n").encode())
        print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
