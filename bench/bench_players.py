"""The players' targets (issue #15), measured in full physics for the controllers of a train-skills folder.

    python bench/bench_players.py SKILLS_DIR [--cases eval_cases.json] [--mode et] [--launches 64]
        [--episodes 16] [--max-hits 30] [--num-envs 16] [--seed 0] [--no-aero] [--out players.json]
        [--motions motion_library.json] [--skill S ...]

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

misses    per skill and source, the balls not hit, each in one kind (miss_kinds): a fall; a
          short ball (with nobody playing it bounces a second time on the agent's half, so
          it is playable only over the table: a legal ball, beyond a player who does not
          move forward); and, for a planning controller (interception), by its plan read
          0.15 s before the contact: no contact planned, out of the arm's reach (paddle IK
          residual over 3 cm) left or right of the pelvis, or in reach and the swing
          missed; the hit balls not returned, by the referee's reason; and how many of
          the launches are faults of the launch itself (first bounce not on the agent's half).
blade     for a planning controller, per hit the paddle's speed along the planned face normal
          over the control step of the hit (the site's mean velocity) over the planned blade
          speed: median, 10-90 %, the share within 20 % of the plan, the hits over 1.4 and
          under 0.6 times it (a fast blade sends the ball long, a slow one into the net).

Printed: one table, every rate with its 95 % Wilson interval (Avg Hits: 95 % normal),
the issue's targets beside it (hits >= 90 %, returns >= 75 %, landing error median
<= 0.30 m, Avg Hits >= 10, falls per 100 strokes: the fewer the better), the misses
and how it was measured. ``--skill`` measures only the skills named (development runs). --out writes the same as JSON (schema_version, provenance).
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
from world import ball, ballistics, launch, scene  # noqa: E402
from world.referee import AGENT, BOUNCED, OPP, REASONS  # noqa: E402

SCHEMA_VERSION = 1
TARGETS = {"paddle_hits": (">=", 0.90), "legal_returns": (">=", 0.75), "landing_error_median_m": ("<=", 0.30),
           "avg_hits": (">=", 10.0), "falls_per_100_strokes": ("<=", None)}


REACHED = 0.03          # m of paddle IK residual at the frozen plan that counts as within the arm's reach
FREEZE_LOOK = 0.15      # s before the planned contact the plan is read (as bench_interception)
MISS_KINDS = ("fell", "bounces twice on the table", "no contact planned", "out of reach, left of the pelvis",
              "out of reach, right of the pelvis", "in reach, the swing missed", "missed (no plan to read)")


def ball_alone(launches: "skills_eval.Launches", params: ball.BallParams, horizon: float = 2.0) -> dict:
    """Each launch flown by the world's ball model with nobody playing: whether it is a fault
    of the launch itself (its first bounce not on the agent's half), whether it bounces a
    second time on the table (on the agent's half: a short ball, playable only over the
    table)."""
    dt = scene.TIMESTEP
    _, _, events = ballistics.trajectory(launches.pos, launches.vel, launches.spin, params, dt=dt,
                                            steps=int(round(horizon / dt)))
    n = len(launches)
    fault, twice = np.zeros(n, bool), np.zeros(n, bool)
    for i, found in enumerate(events):
        bounces = [half for (_, kind, _, half) in found if kind == "bounce"]
        if launches.serve[i] and bounces[:1] == [1]:   # a serve bounces on the server's half first
            bounces = bounces[1:]
        fault[i] = not bounces or bounces[0] != -1
        twice[i] = len(bounces) > 1 and bounces[0] == -1 and bounces[1] == -1
    return {"fault": fault, "bounces_twice": twice}


def miss_kinds(hit, fell, alone, planned, frozen, residual) -> dict:
    """{kind: mask} over the balls not hit, each in one kind (the first that applies, in
    MISS_KINDS' order): a fall; a short ball (bounces twice on the table with nobody
    playing); for a planning controller, by its plan frozen FREEZE_LOOK s before the
    contact: no contact ever planned, the contact out of the arm's reach (IK residual over
    REACHED) left or right of the pelvis, or in reach and the swing missed it; a controller
    without plans: missed."""
    todo = ~hit
    out = {}
    for kind in MISS_KINDS:
        if kind == "fell":
            mask = fell
        elif kind == "bounces twice on the table":
            mask = alone["bounces_twice"]
        elif planned is None:
            mask = np.ones_like(todo) if kind == "missed (no plan to read)" else np.zeros_like(todo)
        elif kind == "no contact planned":
            mask = ~planned | np.isnan(residual)
        elif kind == "out of reach, left of the pelvis":
            mask = (residual >= REACHED) & (frozen[:, 1] > 0)
        elif kind == "out of reach, right of the pelvis":
            mask = (residual >= REACHED) & (frozen[:, 1] <= 0)
        elif kind == "in reach, the swing missed":
            mask = residual < REACHED
        else:
            mask = np.zeros_like(todo)
        out[kind] = todo & mask
        todo = todo & ~mask
    return out


def single_balls(ctrl, skill: str, launches: "skills_eval.Launches", hc: "skills_eval.HarnessConfig", env,
                 rng: np.random.Generator, targets: np.ndarray | None = None) -> dict:
    """One ball per episode, ``skill`` commanded, every ball of ``launches``; the counts,
    and why the balls not hit were missed (miss_kinds) and how the hit ones not returned
    ended (the referee's reason). Landing targets uniform on the far half from ``rng``,
    unless given ((n, 2), table frame)."""
    n_worlds, n = env.n, len(launches)
    ref = env.referee
    if hasattr(ctrl, "bind"):      # a planning controller reads the ball from the world
        ctrl.bind(env)
    planning = all(hasattr(ctrl, name) for name in ("have_plan", "plan_time", "clock", "point", "contact_posture"))
    hit, ret, fell = np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool)
    errors = np.full(n, np.nan)
    reason = np.full(n, -1)                    # the referee's reason when the point was lost (REASONS)
    planned = np.zeros(n, bool)                # a contact was planned at some time
    frozen, residual = np.full((n, 3), np.nan), np.full(n, np.nan)   # the plan read FREEZE_LOOK s before it
    # the blade's speed along the planned face normal over the control step of the first hit,
    # and the planned one (planning controllers)
    blade, blade_plan = np.full(n, np.nan), np.full(n, np.nan)
    if targets is None:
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
            if planning:
                state = env.state()[0]
                live = active & ctrl.have_plan
                planned[ids[live[:k]]] = True
                for w in np.flatnonzero(live & (ctrl.plan_time - ctrl.clock < FREEZE_LOOK)):
                    if np.isnan(residual[ids[w]]):
                        rot, root = state["mat"][w, 0], state["pos"][w, 0]
                        frozen[ids[w]] = contact = rot.T @ (ctrl.point[w] - root)
                        posture = ctrl.contact_posture(w, root, rot)
                        residual[ids[w]] = np.linalg.norm(ctrl.ik.paddle_pose(posture)[0] - contact)
            if planning:
                normal, planned_v = ctrl.normal.copy(), ctrl.velocity.copy()
                before = env.state()[0]["paddle"].copy()
            res = env.step(ctrl.act(obs, cmd, target))
            ev = res.events
            h = active & (ev["paddle"].numpy() == AGENT)
            if planning:
                first = h & ~hit[pad]
                moved = (env.state()[0]["paddle"] - before) / env.control_dt
                blade[ids[first[:k]]] = np.einsum("ij,ij->i", moved, normal)[:k][first[:k]]
                blade_plan[ids[first[:k]]] = np.einsum("ij,ij->i", planned_v, normal)[:k][first[:k]]
            hit[ids[h[:k]]] = True
            height = env.state()[0]["pos"][:, 0, 2] - scene.FLOOR_Z
            down = active & (height < hc.fall_height)
            fell[ids[down[:k]]] = True
            ok = active & (ref.striker == AGENT) & (ref.phase == BOUNCED) & (ref.winner != OPP)
            land = ev["table_pos"].numpy()[:, :2]
            for i in np.flatnonzero(ok):
                ret[ids[i]] = True
                errors[ids[i]] = float(np.linalg.norm(land[i] - targets[pad][i]))
            lost = active & (ref.winner == OPP)
            reason[ids[lost[:k]]] = ref.reason[:k][lost[:k]]
            active &= ~(ok | res.done.numpy() | down)
            obs = res.obs[0]
    alone = ball_alone(launches, env.ball.params)
    kinds = miss_kinds(hit, fell, alone, planned if planning else None, frozen, residual)
    unreturned = hit & ~ret
    endings = {}
    for i in np.flatnonzero(unreturned):
        why = "fell" if fell[i] else (REASONS[reason[i]] if reason[i] > 0 else "no decision in time")
        endings[why] = endings.get(why, 0) + 1
    return {"balls": int(n), "paddle_hits": int(hit.sum()), "legal_returns": int(ret.sum()),
            "falls": int(fell.sum()), "landing_errors_m": errors[ret].tolist(),
            "misses": {kind: int(mask.sum()) for kind, mask in kinds.items()},
            # the frozen plan's contacts of the missed balls, pelvis frame (x forward, y left, z up)
            "miss_contacts_m": {kind: np.round(frozen[mask], 2).tolist() for kind, mask in kinds.items()
                                if "reach" in kind and mask.any()},
            "hit_not_returned": dict(sorted(endings.items())),
            "blade_speed_ratio": _ratio_summary(blade / blade_plan) if planning else None,
            "launch_faults": int(alone["fault"].sum()), "bounce_twice_alone": int(alone["bounces_twice"].sum()),
            "without_short_balls": {"balls": int((~alone["bounces_twice"]).sum()),
                                    "paddle_hits": int((hit & ~alone["bounces_twice"]).sum()),
                                    "legal_returns": int((ret & ~alone["bounces_twice"]).sum())},
            "per_ball": {"hit": hit.tolist(), "returned": ret.tolist(), "fell": fell.tolist(),
                         "short": alone["bounces_twice"].tolist(),
                         "reach_residual_m": [None if np.isnan(r) else round(float(r), 3) for r in residual],
                         "miss": [next((kind for kind, mask in kinds.items() if mask[i]), "") for i in range(n)]}}


BLADE_BAND = 0.2     # the share of hits whose blade speed is within 20 % of the plan


def _ratio_summary(ratio: np.ndarray) -> dict | None:
    """The hits' blade speed at contact over the planned one (along the planned face normal;
    the paddle site's mean velocity over the control step of the hit): median, 10-90 %,
    the share within BLADE_BAND of the plan, and over 1.4 times it."""
    ratio = ratio[np.isfinite(ratio)]
    if ratio.size == 0:
        return None
    return {"hits": int(ratio.size), "median": float(np.median(ratio)),
            "p10_p90": [float(v) for v in np.percentile(ratio, [10, 90])],
            "within_band": float(np.mean(np.abs(ratio - 1) <= BLADE_BAND)), "over_1_4": int((ratio > 1.4).sum()),
            "under_0_6": int((ratio < 0.6).sum())}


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
            num_envs: int, seed: int, aero: bool = True, motions: Path | None = None, skills=None) -> dict:
    """``skills``: the skills measured (default every one the controller can be commanded)."""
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
    unknown = sorted(set(skills or ()) - set(ctrl.skills))
    if unknown:
        raise ValueError(f"{skills_dir}: the {mode!r} controller cannot be commanded {', '.join(unknown)}")
    for skill in ctrl.skills:
        if skills and skill not in skills:
            continue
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


def misses_text(result: dict) -> str:
    """Per skill and source: the balls not hit by kind (with the contacts' sideways offsets,
    pelvis frame, m) and the hit balls not returned by the referee's reason."""
    lines = []
    for skill, row in result["skills"].items():
        for src in ("random", "cases"):
            if src not in row:
                continue
            c = row[src]["counts"]
            missed = c["balls"] - c["paddle_hits"]
            contacts = c["miss_contacts_m"]
            kinds = "; ".join(f"{kind} {k}" + (f" (y {[xyz[1] for xyz in contacts[kind]]})" if kind in contacts else "")
                              for kind, k in c["misses"].items() if k)
            ends = ", ".join(f"{why} {k}" for why, k in c["hit_not_returned"].items())
            lines.append(f"{skill} {src}: missed {missed}/{c['balls']}" + (f": {kinds}" if kinds else "")
                         + f" | hit, not returned {c['paddle_hits'] - c['legal_returns']}" + (f": {ends}" if ends else "")
                         + f" | launches: {c['launch_faults']} faults, {c['bounce_twice_alone']} bounce twice "
                           "on the table with nobody playing"
                         + (f" | without those: hits {w['paddle_hits']}/{w['balls']}, returns {w['legal_returns']}/"
                            f"{w['balls']}" if (w := c.get("without_short_balls")) else "")
                         + (f" | blade speed at contact / plan: median {b['median']:.2f}, 10-90 % "
                            f"{b['p10_p90'][0]:.2f}-{b['p10_p90'][1]:.2f}, within 20 % {100 * b['within_band']:.0f} %, "
                            f"over 1.4x {b['over_1_4']}, under 0.6x {b['under_0_6']}" if (b := c.get("blade_speed_ratio")) else ""))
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
    ap.add_argument("--skill", action="append", default=None, choices=SKILLS,
                    help="measure only this skill (repeatable; default: every skill of the controller)")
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
                         aero=not a.no_aero, motions=a.motions, skills=a.skill)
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
    print(f"# players: {a.skills_dir}\n\n{table(result)}\n\n{misses_text(result)}\n\n{how}")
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
