"""Is the stroke model right about the strokes a trained strategy chooses? Physics stroke logs against the model (issue #21).

    python bench/bench_stroke_log.py LOG.npz [LOG2.npz ...] [--table ROLLOUTS.npz] [--run RUN --checkpoint KEY]
        [--model-points 3000] [--seed 0]

LOG: stroke logs of full-physics cells (bench/bench_strategy_physics.py --strokes
writes FILE_ROW_log.npz; training.strategy.stroke_log), pooled. Every logged stroke
carries the run's stroke model's success probability for its ball at the contact,
skill and target (and its logit's standard deviation, where the model kept the weights'
covariance); this prints, per player (ours, theirs) and by source (launched:
the point's first stroke; rally: a return) and skill, the share of strokes, the share
that landed in physics with a 95 % normal interval, the mean prediction and the gap in
points; the calibration of the prediction on these strokes; and by the target's margin
to the nearest edge. ``--table``: the rollout table the model was fitted on: how many
of its rows share each row's skill and source (the fit's support where the strategy
plays). ``--run RUN --checkpoint KEY``: the same strategy against random op on the
run's stroke model (training.strategy.match.Match, ``--model-points`` points, seeded):
its win rate and the players' landed shares there beside the physics ones, so that
the physics-vs-model gap in win rate can be split into the players' strokes, and the
landed strokes' speed, topspin and landing error beside the model's for the same balls
and skills (what the model makes of the ball the other player then meets). Figures
are counts and means of the logs: no timing is measured.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from core.cli import InputError, run_main  # noqa: E402
from training.strategy import rollout_table, stroke_log, stroke_model  # noqa: E402
from training.strategy.eval import wilson  # noqa: E402

NAMES = stroke_model.SKILL_REGISTRY.names
MARGINS = ((-1.0, 0.1), (0.1, 0.2), (0.2, 1.0))     # m from the target to its nearest edge or the net


def pooled(paths) -> dict:
    logs = []
    offset = 0
    for p in paths:
        log, _ = stroke_log.load(p)       # a bad file's ValueError: run_main's one line
        log = dict(log)
        log["point"] = log["point"] + offset    # points of different files stay apart
        offset = int(log["point"].max()) + 1 if len(log["point"]) else offset
        logs.append(log)
    return {k: np.concatenate([lg[k] for lg in logs]) for k in stroke_log.COLUMNS}


def line(label, m, log, support=None):
    n = int(m.sum())
    if n == 0:
        return None
    y = (log["outcome"][m] == stroke_model.SUCCESS).astype(float)
    s, p = y.mean(), log["predicted"][m].mean()
    half = 1.96 * np.sqrt(s * (1 - s) / n)
    sd = log["predicted_sd"][m]
    sd = f"{np.mean(sd):.2f}" if np.isfinite(sd).all() else "-"
    sup = "" if support is None else f" | {support}"
    return (f"| {label} | {n} | {s:.3f} [{max(s - half, 0):.3f}, {min(s + half, 1):.3f}] | {p:.3f} | "
            f"{100 * (p - s):+.1f} | {sd}{sup} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="+", type=Path)
    ap.add_argument("--table", type=Path, help="the rollout table the run's stroke model was fitted on")
    ap.add_argument("--run", type=Path, help="a training.strategy.train folder (with --checkpoint)")
    ap.add_argument("--checkpoint", help="the strategy of the logs, a key of the run's checkpoints")
    ap.add_argument("--model-points", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if (args.run is None) != (args.checkpoint is None):
        raise InputError("--run and --checkpoint go together")
    if args.model_points < 1:
        raise InputError("--model-points must be positive")
    log = pooled(args.logs)
    table = rollout_table.load(args.table)[0] if args.table is not None else None
    use = ~log["capped"] & np.isfinite(log["predicted"])
    launched = log["stroke"] == 0
    _, first = np.unique(log["point"], return_index=True)
    w = log["winner"][first]
    won, decided = int((w == 0).sum()), int((w >= 0).sum())
    lo, hi = wilson(won, decided)
    print(f"# {len(args.logs)} stroke log(s), {len(first)} points, {int(use.sum())} strokes with an outcome and a "
          f"prediction; physics: we won {won}/{decided} = {won / max(decided, 1):.3f} [{lo:.3f}, {hi:.3f}]")
    head = "| strokes | n | landed in physics [95 %] | predicted | gap (points) | logit sd"
    for p, who in ((0, "ours"), (1, "theirs")):
        mine = use & (log["player"] == p)
        print(f"\n{who}:")
        print(head + (" | table rows, same skill and source |" if table is not None else " |"))
        print("|---|---|---|---|---|---|" + ("---|" if table is not None else ""))
        for src, sm, tsrc in (("all", mine, None), ("launched", mine & launched, rollout_table.LAUNCHED),
                              ("rally", mine & ~launched, rollout_table.RALLY)):
            out = line(src, sm, log)
            if out:
                print(out)
            if src == "all":
                continue
            for k, name in enumerate(NAMES):
                m = sm & (log["skill"] == k)
                sup = None if table is None else int(((table["skill"] == k) & (table["source"] == tsrc)).sum())
                out = line(f"{src}, {name} ({m.sum() / max(mine.sum(), 1):.0%} of {who})", m, log, sup)
                if out:
                    print(out)
        margin = stroke_model.target_margin(log["target"])
        for a, b in MARGINS:
            out = line(f"target margin {a if a > 0 else '<'} {'-' if a > 0 else ''} {b} m", mine & (margin >= a)
                       & (margin < b), log)
            if out:
                print(out)
        bins = np.digitize(log["predicted"], [0.2, 0.4, 0.6, 0.8])
        print(f"  calibration on {who} strokes, predicted bin: strokes, landed in physics, predicted")
        for bi, label in enumerate(("< 0.2", "0.2-0.4", "0.4-0.6", "0.6-0.8", ">= 0.8")):
            m = mine & (bins == bi)
            if m.any():
                print(f"    {label}: {m.sum()}, {np.mean(log['outcome'][m] == stroke_model.SUCCESS):.3f}, "
                      f"{log['predicted'][m].mean():.3f}")
    if args.run is not None:
        model_world(args, log, use, launched)
    return 0


def model_world(args, log, use, launched) -> None:
    """The logged strategy against random op on the run's stroke model, beside the physics logs."""
    import torch

    from training.strategy import config as strategy_config
    from training.strategy import match, opponents
    from training.strategy.train import load_policy, read_run

    try:
        info = read_run(args.run)
        cfg = strategy_config.from_mapping(info["config"], str(args.run / "run.json"))
        if args.checkpoint not in info["checkpoints"]:
            raise ValueError(f"{args.run}: no checkpoint {args.checkpoint}")
        model = stroke_model.StrokeModel.load(args.run / info["stroke_model"])
        policy = load_policy(args.run / info["checkpoints"][args.checkpoint], cfg)
    except (OSError, ValueError) as exc:
        raise InputError(str(exc).splitlines()[0]) from None
    torch.manual_seed(args.seed)
    res = match.Match(model).play((policy, opponents.RandomOpponent()), args.model_points,
                                  np.random.default_rng(args.seed))
    won, decided = res.wins()
    lo, hi = wilson(won, decided)
    rec = res.records
    k = len(NAMES)
    skill = np.argmax(rec["c"][:, :k], 1)
    ok = rec["outcome"] == stroke_model.SUCCESS
    first = rec["stroke"] == 0
    print(f"\n{args.checkpoint} against random op on the run's stroke model, {args.model_points} points "
          f"(seed {args.seed}): won {won}/{decided} = {won / max(decided, 1):.3f} [{lo:.3f}, {hi:.3f}], "
          f"rounds {res.rounds.mean():.2f}")
    print("| player, strokes | model world: share, landed | physics: share, landed |")
    print("|---|---|---|")
    for p, who in ((0, "ours"), (1, "theirs")):
        mm, pm = rec["player"] == p, use & (log["player"] == p)
        for label, a, b in (("all", mm, pm), ("launched", mm & first, pm & launched),
                            ("rally", mm & ~first, pm & ~launched)):
            if a.any() and b.any():
                print(f"| {who}, {label} | {a.sum() / mm.sum():.2f}, {ok[a].mean():.3f} | "
                      f"{b.sum() / pm.sum():.2f}, {np.mean(log['outcome'][b] == stroke_model.SUCCESS):.3f} |")
        for j, name in enumerate(NAMES):
            a, b = mm & (skill == j), pm & (log["skill"] == j)
            if a.any() or b.any():
                la = f"{ok[a].mean():.3f}" if a.any() else "-"
                lb = f"{np.mean(log['outcome'][b] == stroke_model.SUCCESS):.3f}" if b.any() else "-"
                print(f"| {who}, {name} | {a.sum() / mm.sum():.2f}, {la} | {b.sum() / max(pm.sum(), 1):.2f}, {lb} |")
    # what a landed stroke does to the ball: the other player's next ball
    ok_log = use & (log["outcome"] == stroke_model.SUCCESS)
    s_in = np.linalg.norm(log["vel"], axis=1) / 10
    print("\nlanded strokes in physics against the model's shot for the same ball and skill (means): "
          "speed m/s, topspin rad/s, landing error RMS x / y m")
    print("| player, skill | landed | speed physics / model | topspin physics / model | landing RMS physics / model |")
    print("|---|---|---|---|---|")
    for p, who in ((0, "ours"), (1, "theirs")):
        for j, name in enumerate(NAMES):
            m = ok_log & (log["player"] == p) & (log["skill"] == j)
            if not m.any():
                continue
            spd = model.speed_coef[j, 0] + model.speed_coef[j, 1] * s_in[m]
            var = model.var_coef[j, :, 0] + model.var_coef[j, :, 1] * s_in[m, None]
            rms = np.sqrt(np.nanmean(log["landing_error"][m] ** 2, 0))
            mrms = np.sqrt(np.mean(np.maximum(var, 1e-6), 0))
            print(f"| {who}, {name} | {m.sum()} | {np.mean(log['speed'][m]):.2f} / {spd.mean():.2f} | "
                  f"{np.mean(log['topspin'][m]):.0f} / {model.spin_mean[j]:.0f} | "
                  f"{rms[0]:.2f}, {rms[1]:.2f} / {mrms[0]:.2f}, {mrms[1]:.2f} |")


if __name__ == "__main__":
    raise SystemExit(run_main(main))
