"""eval-skills: the skill metrics of docs/reference.md §5.1 (the paper's Table 1) for the baselines and ours.

    python -m training.skills.eval --skills <train-skills out> [--cases eval_cases.json]
        [--episodes N] [--max-hits H] [--num-envs N] [--rows ASE,CASE,ET,Ours] [--out DIR] [--seed N]

Rows, each a training.skills.controllers.SkillController mode run in the same harness:
ASE = "ase" (one ball control on the universal imitation policy, no skill command),
ET = "et" (the commanded skill's ball control and imitation policy, direct switching),
Ours = "ours" (ball controls + mixer), CASE = "case" (as ASE, one ball control on one
imitation policy, that policy conditioned on the skill one-hot and given the commanded
skill's; train-skills' ``case`` section), and optionally Imitation = "imitation" (pi^i
with a fixed random latent; not in the paper's table). A row whose checkpoints are
missing is reported as missing (never faked; "ours" without a trained mixer is
reported missing rather than as the ET fallback).

The harness (one agent, no opponent humanoid, TableTennisEnv at 30 Hz): an episode
is a rally of incoming balls. Episode e's k-th ball is launch (e + k * episodes)
of the source (a stride co-prime with the source's size where the balls wrap round it,
so that a rally goes through every case rather than meeting one again), with a commanded skill and a landing target (uniform on the far
half, ``target_x`` x ``target_y``) drawn once per (e, k), so every row meets the
same balls, commands and targets. After each successful return (the agent's hit
lands on the far half, world.referee) the next ball is launched at once,
the humanoid going on from where it is; the episode ends at the first failure
(the referee gives the point to the opponent, a fall, a stopped world, a ball
still in play after ``ball_time``) or after ``max_hits`` returns. Sources: random
launches (world.launch.LaunchDistribution, the training distribution)
and the ball-log evaluation cases (EvalCaseLauncher, harder; docs/reference.md §5.1's cases;
a case with shot_index 0 is a serve, refereed as one: own-half bounce first).

A stroke is the agent's motion during one ball (at most ``stroke_steps``
transitions from its launch); strokes shorter than ``min_stroke_steps`` are
dropped. Motion metrics use the held-out discriminators <skills>/held_out/
d_test_<skill>.json on the strokes of both sources (training.skills.metrics
defines every metric); Avg Hits / Avg Error are per source (the table's are the
cases'; the random launches' are extra columns).

Writes to --out (default <data>/reports/skills): eval_report.json (data_schemas
eval_report, kind "skills", produced_by "physics", the paper's numbers as the
reference), metrics.json (every figure with its counts, intervals, per-skill
values and failure reasons), report.md (Table 1 shape, ours beside the paper's)
and skills.png. Bad inputs (no folder, no policy checkpoints, unreadable D_test or
cases, no row evaluable) exit 2 with one line naming the file; nothing is written.

API: evaluate(skills_dir, out, cases, HarnessConfig, seed, rows, loader) -> metrics;
the pieces: make_env(hc), random_launches(hc, seed) / case_launches(path, hc) ->
Launches, Plan(hc, seed), run_rallies(ctrl, skills, launches, plan, hc, env) ->
RallyResult (hits per episode, landing errors, end reasons, strokes),
motion_metrics(strokes, judges, hc), rally_metrics(result). ``loader(folder, mode)``
returns a controller with SkillController's skills / reset / act (tests pass stand-ins).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch

from core import log as core_log
from core import paths
from core.cli import run_main
from data_schemas import base, eval_cases, eval_report
from data_schemas.skills import SKILLS
from training.skills import discriminators
from world import scene
from training.skills import metrics as skill_metrics
from training.skills.motions import frame_features
from world import ball, launch
from world import obs as sim_obs
from world.env import EnvConfig, TableTennisEnv
from world.referee import AGENT, BOUNCED, NONE, OPP, REASONS
from training.strategy.eval import wilson

log = logging.getLogger("training.skills.eval")

# (row name, SkillController mode or None = not built)
ROWS = {"ASE": "ase", "CASE": "case", "ET": "et", "Ours": "ours", "Imitation": "imitation",
        "Interception": "interception"}
DEFAULT_ROWS = ("ASE", "CASE", "ET", "Ours", "Interception")
COLUMNS = (*eval_report.SKILL_COLUMNS, "avg_hits_random", "avg_error_random_m")
# Diversity features: body positions relative to the root, local heading frame (m).
DIVERSITY_SLICE = sim_obs.S_LAYOUT["body_pos"]


@dataclasses.dataclass(frozen=True)
class HarnessConfig:
    episodes: int = 32              # rally episodes per row and source
    num_envs: int = 16              # worlds stepped together
    max_hits: int = 30              # returns per episode cap (the paper's Avg Hits reach 10.9)
    ball_time: float = 3.0          # s a ball may stay in play
    stroke_steps: int = 45          # 1.5 s at 30 Hz
    min_stroke_steps: int = 4
    resample: int = 16              # frames per stroke for the diversity score
    target_x: tuple = (0.35, 1.05)  # landing targets on the far half (m, table frame)
    target_y: tuple = (-0.5, 0.5)
    fall_height: float = 0.5        # m, pelvis above the floor (as imitation's early termination)
    physics_steps: int = 4
    aero: bool = True
    nthread: int = 0


class EvalError(Exception):
    """A problem with the inputs, reported as one line."""


# ----------------------------------------------------------------------------- inputs
def load_judges(skills_dir: Path) -> dict:
    """{skill: HeldOutDiscriminator} for every held_out/d_test_<skill>.json present."""
    out = {}
    for s in SKILLS:
        path = skills_dir / "held_out" / f"d_test_{s}.json"
        if path.is_file():
            out[s] = discriminators.load(path)
    return out


def checkpoint_files(skills_dir: Path) -> list[str]:
    """The checkpoint_meta JSONs the controllers and judges read (the report's sources)."""
    pats = ("held_out/d_test_*.json", "imitation/*/final.json", "ball_control/*/final.json", "mixer/final.json")
    return [str(p) for pat in pats for p in sorted(skills_dir.glob(pat))]


class Launches:
    """Incoming balls of one source, indexed (episode, ball): entry (e + k * stride) % n.
    The stride is E (every (episode, ball) its own entry) while the ``balls`` of each of
    the E episodes fit in the source; when they wrap round it (8 cases for 16 episodes),
    the least stride >= E co-prime with n, since with a stride that shares a factor with n
    an episode meets the same few cases again (E a multiple of n: one case, every ball).
    ``serve`` marks balls that first bounce on the striker's own half (a serve)."""

    def __init__(self, name: str, pos, vel, spin, episodes: int, serve=None, balls: int | None = None):
        self.name, self.pos, self.vel, self.spin, self.E = name, pos, vel, spin, episodes
        if len(pos) == 0:
            raise EvalError(f"{name}: no incoming balls")
        self.serve = np.zeros(len(pos), bool) if serve is None else np.asarray(serve, bool)
        n = len(pos)
        self.stride = episodes
        if balls is not None and episodes * balls > n:
            while math.gcd(self.stride, n) != 1:
                self.stride += 1

    def __len__(self):
        return len(self.pos)

    def index(self, e: np.ndarray, k: np.ndarray) -> np.ndarray:
        return (np.asarray(e) + np.asarray(k) * self.stride) % len(self.pos)

    def states(self, e: np.ndarray, k: np.ndarray):
        i = self.index(e, k)
        return self.pos[i], self.vel[i], self.spin[i]


def random_launches(hc: HarnessConfig, seed: int) -> Launches:
    n = min(hc.episodes * (hc.max_hits + 1), 1024)   # every (episode, ball) its own launch, up to 1024
    pos, vel, spin = launch.LaunchDistribution().sample(np.random.default_rng(seed), n, ball.BallParams(aero=hc.aero))
    return Launches("random launches", pos, vel, spin, hc.episodes, balls=hc.max_hits + 1)


def case_launches(path: Path, hc: HarnessConfig) -> Launches:
    if not Path(path).is_file():
        raise EvalError(f"{path}: evaluation cases not found (run `make ball-cases`, or pass --cases)")
    try:
        a = eval_cases.load(path).arrays
    except base.SchemaError as e:
        raise EvalError(str(e)) from None
    if len(a["ball_pos"]) == 0:
        raise EvalError(f"{path}: the artifact holds no evaluation cases")
    cases = launch.EvalCaseLauncher(a["ball_pos"], a["ball_vel"], a["ball_spin"], a["side"])
    # The first shot of a rally is a serve: it bounces on the server's half first.
    return Launches(f"eval cases {path}", cases.pos, cases.vel, cases.spin, hc.episodes,
                    serve=a["shot_index"] == 0, balls=hc.max_hits + 1)


# ----------------------------------------------------------------------------- rallies
@dataclasses.dataclass
class Stroke:
    skill: int           # commanded, SKILLS index
    pairs: np.ndarray    # (T, 272) transitions
    frames: np.ndarray   # (T + 1, 136) frame features


@dataclasses.dataclass
class RallyResult:
    hits: np.ndarray                 # (E,) successful returns per episode
    errors: list                     # landing distance to target per successful return (m)
    reasons: Counter                 # why episodes ended
    strokes: list                    # [Stroke]
    balls: int
    steps: int
    wall_s: float


class Plan:
    """Per (episode, ball): commanded skill (uniform over ``skills``) and target,
    drawn once from the seed, so every row meets the same ones."""

    def __init__(self, hc: HarnessConfig, seed: int):
        rng = np.random.default_rng([seed, 1])
        shape = (hc.episodes, hc.max_hits + 1)
        self.u = rng.random(shape)
        self.target = np.stack([rng.uniform(*hc.target_x, shape), rng.uniform(*hc.target_y, shape)], -1)

    def skill(self, skills, e, k) -> np.ndarray:
        idx = np.asarray([SKILLS.index(s) for s in skills])
        return idx[(self.u[e, k] * len(idx)).astype(int)]


def make_env(hc: HarnessConfig, seed: int = 0) -> TableTennisEnv:
    """The harness world: the agent alone (no opponent humanoid), one per parallel episode.
    Every ball comes from a Launches source, so the seed only fixes the unused launch pool."""
    return TableTennisEnv(EnvConfig(num_envs=min(hc.num_envs, hc.episodes), opponent=False, ball=ball.BallParams(aero=hc.aero),
                                    physics_steps=hc.physics_steps, nthread=hc.nthread, seed=seed,
                                    max_time=hc.ball_time, launch_pool=4))


def run_rallies(ctrl, skills, launches: Launches, plan: Plan, hc: HarnessConfig, env: TableTennisEnv,
                desc: str = "rallies") -> RallyResult:
    """Play hc.episodes rally episodes with ``ctrl`` commanding ``skills`` (names) in
    ``env`` (make_env; reusable: every world is reset before its episode)."""
    E = hc.episodes
    N = env.n
    if N > E or env.cfg.max_time != hc.ball_time:
        raise ValueError(f"env: {N} worlds for {E} episodes, max_time {env.cfg.max_time} (use make_env)")
    ref = env.referee
    if hasattr(ctrl, "bind"):      # a planning controller reads the ball from the world
        ctrl.bind(env)
    ep, k = np.full(N, -1), np.zeros(N, int)           # episode per world (-1 idle), ball within it
    cmd, target = np.zeros(N, int), np.zeros((N, 2))
    frames = [[] for _ in range(N)]                     # per world: the current stroke's frame features
    hits = np.zeros(E, int)
    errors, reasons, strokes = [], Counter(), []
    balls = steps = 0
    next_ep, finished = 0, 0

    def features():
        st = env.state()[0]
        return frame_features(st["pos"], st["mat"]), st["pos"][:, 0, 2] - scene.FLOOR_Z

    def begin_ball(ids, feat):
        nonlocal balls
        cmd[ids] = plan.skill(skills, ep[ids], k[ids])
        target[ids] = plan.target[ep[ids], k[ids]]
        for i in ids:
            frames[i] = [feat[i]]
        balls += len(ids)

    def end_ball(i):
        if len(frames[i]) - 1 >= hc.min_stroke_steps:   # transitions = consecutive frame pairs
            f = np.stack(frames[i])
            strokes.append(Stroke(int(cmd[i]), np.concatenate([f[:-1], f[1:]], -1), f))

    def serve(ids):   # env.reset / referee.start assume a ball already past its own-side bounce
        s = ids[launches.serve[launches.index(ep[ids], k[ids])]]
        if s.size:
            ref.start(s, striker=OPP, serve=True)

    def start_episodes(ids):
        nonlocal next_ep
        ids = np.asarray(ids, int)[:max(0, E - next_ep)]
        if ids.size:
            ep[ids] = np.arange(next_ep, next_ep + ids.size)
            k[ids] = 0
            next_ep += ids.size
            env.reset(ids, ball_state=launches.states(ep[ids], k[ids]))
            serve(ids)
            ctrl.reset(ids)
        return ids

    start_episodes(np.arange(N))
    feat, _ = features()
    begin_ball(np.arange(N)[ep >= 0], feat)
    obs = env.observe()[0]
    t0 = time.perf_counter()
    max_steps = E * (hc.max_hits + 1) * (int(math.ceil(hc.ball_time / env.control_dt)) + 2)
    for _ in core_log.progress(iter(int, 1), desc=desc, unit="step"):   # until every episode has ended
        if finished == E or steps >= max_steps:
            break
        env.set_targets(0, target)
        act = ctrl.act(obs, torch.as_tensor(cmd, dtype=torch.long), torch.as_tensor(target, dtype=torch.float32))
        res = env.step(act)
        steps += 1
        new_feat, height = features()
        live = ep >= 0
        for i in np.flatnonzero(live):
            if len(frames[i]) - 1 < hc.stroke_steps:
                frames[i].append(new_feat[i])
        feat = new_feat
        success = live & (ref.striker == AGENT) & (ref.phase == BOUNCED) & (ref.winner != OPP)
        fell = height < hc.fall_height
        lost = live & ~success & (res.done.numpy() | fell)
        land = res.events["table_pos"].numpy()[:, :2]
        next_ball, ended = [], []
        for i in np.flatnonzero(success):
            end_ball(i)
            hits[ep[i]] += 1
            errors.append(float(np.linalg.norm(land[i] - target[i])))
            if hits[ep[i]] >= hc.max_hits:
                reasons["cap"] += 1
                ended.append(i)
            else:
                next_ball.append(i)
        for i in np.flatnonzero(lost):
            end_ball(i)
            if ref.winner[i] == OPP:
                why = REASONS[ref.reason[i]]
            elif fell[i]:
                why = "fall"
            elif env.stalled[i]:
                why = "stopped"
            elif ref.winner[i] == NONE:
                why = "timeout"
            else:   # the point went to the agent without a return: a bad incoming ball
                why = f"opponent fault ({REASONS[ref.reason[i]]})"
            reasons[why] += 1
            ended.append(i)
        if next_ball:
            ids = np.asarray(next_ball)
            k[ids] += 1
            pos, vel, spin = launches.states(ep[ids], k[ids])
            env.ball.set(pos, vel, spin, ids)    # a new ball; the humanoid goes on
            ref.start(ids)
            serve(ids)
        finished += len(ended)
        restarted = np.asarray([], int)
        if ended:
            ids = np.asarray(ended)
            ep[ids] = -1
            restarted = start_episodes(ids)
        fresh = np.concatenate([np.asarray(next_ball, int), restarted])
        if fresh.size:
            feat, _ = features()
            begin_ball(fresh, feat)
        obs = env.observe()[0] if (next_ball or ended) else res.obs[0]
    if finished < E:
        raise RuntimeError(f"{desc}: {E - finished} episodes still open after {max_steps} steps")
    return RallyResult(hits, errors, reasons, strokes, balls, steps, time.perf_counter() - t0)


# ----------------------------------------------------------------------------- metrics
def motion_metrics(strokes: list, judges: dict, hc: HarnessConfig) -> dict:
    """Discriminator score, skill accuracy, diversity (training.skills.metrics) of strokes."""
    names = list(judges)
    use = [s for s in strokes if SKILLS[s.skill] in judges]
    out = {"strokes": len(use), "judges": names}
    if not use:
        return out
    with torch.no_grad():
        scores = np.stack([skill_metrics.stroke_scores(torch.stack([judges[n](torch.as_tensor(s.pairs, dtype=torch.float32))
                                                         for n in names]).numpy()) for s in use])
    cols = np.asarray([names.index(SKILLS[s.skill]) for s in use])
    own = scores[np.arange(len(use)), cols]
    m, lo, hi = skill_metrics.mean_ci(own)
    out["discriminator_score"] = {"value": skill_metrics.discriminator_score(scores, cols), "ci": [lo, hi] if lo is not None
                                  else None, "per_skill": {n: float(own[cols == j].mean()) for j, n in
                                                           enumerate(names) if (cols == j).any()}}
    if len(names) >= 2:
        correct = int((scores.argmax(1) == cols).sum())
        best = Counter(names[j] for j in scores.argmax(1))
        out["skill_accuracy"] = {"value": skill_metrics.skill_accuracy(scores, cols), "ci": list(wilson(correct, len(use))),
                                 "correct": correct, "best_scoring": dict(best)}
    div, per = skill_metrics.diversity_by_command([s.frames[:, DIVERSITY_SLICE] for s in use], [s.skill for s in use],
                                       hc.resample)
    if div is not None:
        out["diversity_score"] = {"value": div, "per_skill": {SKILLS[j]: v for j, v in per.items()}}
    return out


def rally_metrics(res: RallyResult) -> dict:
    hits = skill_metrics.mean_ci(res.hits)
    err = skill_metrics.mean_ci(res.errors)
    return {"episodes": len(res.hits), "balls": res.balls, "returns": int(res.hits.sum()),
            "avg_hits": {"value": hits[0], "ci": [hits[1], hits[2]] if hits[1] is not None else None},
            "avg_error_m": ({"value": err[0], "ci": [err[1], err[2]] if err[1] is not None else None}
                            if err else None),
            "hits_per_episode": res.hits.tolist(), "end_reasons": dict(res.reasons),
            "steps": res.steps, "wall_s": res.wall_s}


def _table_row(name: str, m: dict | None) -> dict:
    """An eval_report row from a row's metrics (None values where not measured)."""
    row = {"name": name, "values": {c: None for c in COLUMNS}, "ci": {}}
    if m is None:
        return row

    def put(col, fig):
        if fig:
            row["values"][col] = fig["value"]
            if fig.get("ci") is not None:
                row["ci"][col] = fig["ci"]

    for col in ("discriminator_score", "skill_accuracy", "diversity_score"):
        put(col, m["motion"].get(col))
    for src, suffix in (("cases", ""), ("random", "_random")):
        r = m["rallies"].get(src)
        if r:
            put(f"avg_hits{suffix}", r["avg_hits"])
            put(f"avg_error{suffix}_m", r["avg_error_m"])
    return row


# ----------------------------------------------------------------------------- driver
def default_loader(seed: int, motions: Path | None = None):
    """``motions``: the library the interception player takes its styles from (default:
    the one the skills folder was trained on, when it is found)."""
    def load(folder, mode):
        if mode == "interception":   # planned strokes: no weights to load
            from training.skills.interception import style as interception_style
            from training.skills.interception.controller import InterceptionController, StrokeTiming
            timing = StrokeTiming()
            style, note = interception_style.for_player(folder, motions, timing.windup, timing.follow)
            ctrl = InterceptionController(timing=timing, style=style)
            ctrl.style_note = note    # said in its report row
            return ctrl
        from training.skills.controllers import SkillController
        return SkillController.load(folder, mode=mode, device="cpu", seed=seed)
    return load


def evaluate(skills_dir: Path, out: Path, cases: Path | None = None, hc: HarnessConfig = HarnessConfig(),
             seed: int = 0, rows=DEFAULT_ROWS, loader=None) -> dict:
    """Every row in the harness; writes the report files; returns the metrics dict."""
    skills_dir = Path(skills_dir)
    if not skills_dir.is_dir():
        raise EvalError(f"{skills_dir}: no such folder (run `make train-skills` first, or pass --skills)")
    ckpts = checkpoint_files(skills_dir)
    if not any("/imitation/" in c or "/ball_control/" in c or "/mixer/" in c for c in ckpts):
        raise EvalError(f"{skills_dir}: no policy checkpoints (imitation/*/final.json, ball_control/*/final.json, "
                        f"mixer/final.json); run `make train-skills` first")
    unknown = [r for r in rows if r not in ROWS]
    if unknown:
        raise EvalError(f"unknown rows {unknown} (known: {', '.join(ROWS)})")
    try:
        judges = load_judges(skills_dir)
    except (base.SchemaError, FileNotFoundError) as e:
        raise EvalError(str(e)) from None
    if not judges:
        log.warning("%s/held_out: no held-out discriminators; motion metrics are not measured", skills_dir)
    sources = {"random": random_launches(hc, seed)}
    if cases is not None:
        sources["cases"] = case_launches(Path(cases), hc)
    plan = Plan(hc, seed)
    env = make_env(hc, seed)
    loader = loader or default_loader(seed)
    results, missing, played = {}, {}, {}
    for name in rows:
        mode = ROWS[name]
        if mode is None:
            missing[name] = "not built in this project"
            continue
        try:
            ctrl = loader(skills_dir, mode)
        except (FileNotFoundError, ValueError) as e:   # base.SchemaError is a ValueError
            missing[name] = f"checkpoints missing or unreadable: {e}"
            log.warning("%s: %s", name, missing[name])
            continue
        if getattr(ctrl, "mode", mode) != mode:
            missing[name] = f"no {mode!r} checkpoints (the controller fell back to {ctrl.mode!r})"
            log.warning("%s: %s", name, missing[name])
            continue
        skills = [s for s in ctrl.skills if s in judges] or list(ctrl.skills)
        rallies, strokes = {}, []
        for src, launches in sources.items():
            res = run_rallies(ctrl, skills, launches, plan, hc, env, desc=f"{name} {src}")
            rallies[src] = rally_metrics(res)
            strokes += res.strokes
            log.info("%s on %s: avg hits %.2f over %d episodes, %d returns, ends %s", name, src,
                     rallies[src]["avg_hits"]["value"], hc.episodes, rallies[src]["returns"], dict(res.reasons))
        motion = motion_metrics(strokes, judges, hc)
        results[name] = {"mode": mode, "commanded_skills": skills, "motion": motion, "rallies": rallies}
        if getattr(ctrl, "style_note", None):
            results[name]["style"] = ctrl.style_note
            played[name] = ctrl.style_note
    if not results:
        raise EvalError(f"{skills_dir}: no row could be evaluated: " +
                        "; ".join(f"{k}: {v}" for k, v in missing.items()))
    table = [_table_row(name, results.get(name)) for name in rows]
    notes = _notes(hc, seed, sources, judges, missing, played)
    src_list = ckpts + ([str(Path(cases).resolve())] if cases is not None else [])
    metrics = {"columns": list(COLUMNS), "rows": results, "missing": missing, "harness": dataclasses.asdict(hc),
               "seed": seed, "sources": src_list, "notes": notes}
    report = {"kind": "skills", "produced_by": "physics", "sources": src_list, "columns": list(COLUMNS),
              "rows": [{k: v for k, v in r.items() if k != "ci" or v} for r in table],
              "reference": eval_report.paper_reference("skills"), "notes": notes}
    base.validate(eval_report.SCHEMA, json.loads(json.dumps(report)), {}, out / "eval_report.json")  # before any write
    out.mkdir(parents=True, exist_ok=True)
    base.atomic_write_bytes(out / "metrics.json", (json.dumps(metrics, indent=1) + "\n").encode())
    base.atomic_write_bytes(out / "report.md", markdown(table, missing, notes).encode())
    plot(table, out / "skills.png")
    eval_report.save(out / "eval_report.json", report, inputs=ckpts + ([str(cases)] if cases is not None else []))
    return metrics


def _notes(hc, seed, sources, judges, missing, played=None) -> str:
    parts = [f"Physics rollouts (TableTennisEnv, {'drag and Magnus' if hc.aero else 'no drag'}, 30 Hz control), "
             f"{hc.episodes} rally episodes per row and source, at most {hc.max_hits} consecutive returns each, "
             f"seed {seed}. Sources: " + ", ".join(f"{k} = {v.name} ({len(v)} balls)"
                                                   for k, v in sources.items()) + ".",
             "avg_hits / avg_error_m: on the evaluation cases (docs/reference.md §5.1); *_random: on random launches."
             if "cases" in sources else "No evaluation cases given: avg_hits / avg_error_m are not measured; "
             "*_random columns are on random launches.",
             f"Held-out discriminators: {', '.join(judges) or 'none (motion metrics not measured)'}. "
             "Discriminator score = mean over strokes of mean -log(1 - D_test[commanded]) (capped at 9.21); "
             "skill accuracy = share of strokes whose best D_test is the commanded one (95 % Wilson); diversity = "
             "mean pairwise per-frame distance (m) of body positions in the local frame, strokes resampled to "
             f"{hc.resample} frames, per command then averaged. Intervals: 95 % normal unless stated."]
    for name, why in missing.items():
        parts.append(f"{name}: missing, {why}.")
    for name, how in (played or {}).items():
        parts.append(f"{name}: played {how}.")
    return " ".join(parts)


def _num(v: float) -> str:
    return f"{v:.2g}" if 0 < abs(v) < 0.005 else f"{v:.3f}"   # tiny scores keep their size


def _fmt(row, col):
    v = row["values"].get(col)
    if v is None:
        return "-"
    ci = row["ci"].get(col)
    return f"{_num(v)} [{_num(ci[0])}, {_num(ci[1])}]" if ci else _num(v)


def markdown(rows, missing, notes) -> str:
    ref = {r["name"]: r["values"] for r in eval_report.paper_reference("skills")}
    lines = ["| row | " + " | ".join(f"{c} (ours) | paper" for c in COLUMNS) + " |",
             "|---|" + "---|---|" * len(COLUMNS)]
    for r in rows:
        paper = ref.get(r["name"], {})
        if r["name"] in missing:
            cells = [f"missing | {paper.get(c) if paper.get(c) is not None else '-'}" for c in COLUMNS]
        else:
            cells = [f"{_fmt(r, c)} | {paper.get(c) if paper.get(c) is not None else '-'}" for c in COLUMNS]
        lines.append(f"| {r['name']} | " + " | ".join(cells) + " |")
    return "\n".join(["# Skills: Table 1 (physics rollouts)", "", *lines, "", notes, ""])


def plot(rows, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ref = {r["name"]: r["values"] for r in eval_report.paper_reference("skills")}
    cols = eval_report.SKILL_COLUMNS
    fig, axes = plt.subplots(1, len(cols), figsize=(3.2 * len(cols), 3.4))
    names = [r["name"] for r in rows]
    x = np.arange(len(names))
    for ax, col in zip(axes, cols):
        ours = [r["values"].get(col) for r in rows]
        paper = [ref.get(n, {}).get(col) for n in names]
        ax.bar(x - 0.2, [v if v is not None else 0 for v in ours], 0.4, label="ours", color="tab:blue")
        ax.bar(x + 0.2, [v if v is not None else 0 for v in paper], 0.4, label="paper", color="tab:gray", alpha=0.6)
        for xi, v in zip(x, ours):
            if v is None:
                ax.text(xi - 0.2, 0, "n/a", ha="center", va="bottom", fontsize=7, rotation=90)
        ax.set_xticks(x)
        ax.set_xticklabels(names, fontsize=8)
        ax.set_title(col + (" (ours in m)" if col == "diversity_score" else ""), fontsize=9)
    axes[0].legend(fontsize=7)
    fig.suptitle("skills (docs/reference.md §5.1): ours (physics rollouts) beside the paper")
    fig.tight_layout()
    base.atomic_write_with(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.skills.eval", description=__doc__.splitlines()[0])
    ap.add_argument("--skills", type=Path, default=None,
                    help="a train-skills output folder (default: <data>/checkpoints/skills)")
    ap.add_argument("--cases", type=Path, default=None,
                    help="eval_cases.json (default: <data>/eval_cases/eval_cases.json when it exists)")
    ap.add_argument("--no-cases", action="store_true", help="random launches only")
    ap.add_argument("--episodes", type=int, default=HarnessConfig.episodes, help="rally episodes per row and source")
    ap.add_argument("--max-hits", type=int, default=HarnessConfig.max_hits, help="returns per episode cap")
    ap.add_argument("--num-envs", type=int, default=HarnessConfig.num_envs)
    ap.add_argument("--rows", default=",".join(DEFAULT_ROWS), help=f"comma list of {', '.join(ROWS)}")
    ap.add_argument("--no-aero", action="store_true", help="the paper's ball (no drag, no Magnus)")
    ap.add_argument("--out", type=Path, default=None, help="default: <data>/reports/skills")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-v", "--verbose", action="count", default=0)
    ap.add_argument("-q", "--quiet", action="store_true")
    a = ap.parse_args(argv)
    core_log.setup_logging(-1 if a.quiet else a.verbose)
    for flag, v in (("--episodes", a.episodes), ("--max-hits", a.max_hits), ("--num-envs", a.num_envs)):
        if v < 1:
            ap.error(f"{flag} must be at least 1")
    skills = a.skills or paths.stage_dir("checkpoints") / "skills"
    cases = a.cases
    if cases is None and not a.no_cases:
        default = paths.stage_dir("eval_cases") / "eval_cases.json"
        cases = default if default.is_file() else None
        if cases is None:
            log.warning("no evaluation cases at %s: random launches only", default)
    out = a.out or paths.stage_dir("reports") / "skills"
    hc = HarnessConfig(episodes=a.episodes, max_hits=a.max_hits, num_envs=a.num_envs, aero=not a.no_aero)
    torch.set_num_threads(1)
    try:
        evaluate(skills, out, cases, hc, a.seed, tuple(r.strip() for r in a.rows.split(",") if r.strip()))
    except EvalError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print((out / "report.md").read_text())
    log.info("wrote %s", out)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
