"""How well the stroke model predicts the physics it was fitted on: k-fold held-out success (issue #21).

    python bench/bench_stroke_fit.py RUN/rollouts.npz [--folds 4] [--seed 0] [--feeder-points 0] [--against OLD.npz]

A rollout table of the physical players (training.strategy.rollout_table, written
by training.strategy.train beside a physics stroke model) is split into k folds,
each drawn per skill; the stroke model (training.strategy.stroke_model) is fitted
on k - 1 folds and predicts the success probability of every stroke of the held-out
one, so that every stroke is predicted once by a model that never saw it.

Printed per skill and over all: the simulated success rate with a 95 % normal
interval, the mean predicted probability, and the gap in points (the issue's
target: within 5); the held-out log-loss beside the constant-rate one (what the
features buy); and calibration by predicted-probability bin. A table with rally balls
(training.strategy.rally_rollouts, version 2) adds the rows of launched and of rally
balls, how a model fitted on the launched balls alone predicts the rally balls, and
how often the other player returned a stroke that landed, per skill and by the
target's side; ``--feeder-points N`` plays the collection's players (rally_rollouts.Feeder)
on the stroke model fitted on the table and prints their rounds and next-returned shares
beside the physics rows': does the stroke model reproduce the physics rallies? ``--against
OLD.npz`` also predicts every row of this table by a model fitted on another table (e.g. of
earlier players: none of this table's rows is in its fit) and prints its gap per skill and
log-loss beside the held-out ones: what a refit on these players buys. The fit itself costs
milliseconds: no raw limit applies (the rollouts are the expensive part, measured
by training.strategy.train's log).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from core.cli import InputError, run_main  # noqa: E402
from training.strategy import rollout_table, stroke_model  # noqa: E402


def held_out_predictions(table: dict, folds: int, seed: int) -> np.ndarray:
    skill = np.asarray(table["skill"])
    rng = np.random.default_rng(seed)
    fold = np.zeros(len(skill), int)
    for k in np.unique(skill):
        rows = rng.permutation(np.flatnonzero(skill == k))
        fold[rows] = np.arange(len(rows)) % folds
    prior = stroke_model.StrokeModel.fit(stroke_model.prior_rollouts(1500, np.random.default_rng(seed)))
    pred = np.zeros(len(skill))
    for f in range(folds):
        fit = {c: np.asarray(v)[fold != f] for c, v in table.items()}
        held = {c: np.asarray(v)[fold == f] for c, v in table.items()}
        model = stroke_model.StrokeModel.fit(fit, source="physics", fallback=prior)
        pred[fold == f] = model.success_prob(held["pos"], held["vel"], held["spin"], held["skill"], held["target"])
    return pred


def feeder_match(table: dict, meta: dict, points: int, seed: int) -> None:
    """The collection's players (rally_rollouts.Feeder, the table's explore share) on the
    stroke model fitted on the whole table (training.strategy.match.Match): rounds per
    point and the next-returned shares per skill, beside the physics rows'."""
    from training.strategy import match, rally_rollouts

    prior = stroke_model.StrokeModel.fit(stroke_model.prior_rollouts(1500, np.random.default_rng(seed)))
    model = stroke_model.StrokeModel.fit(table, source="physics", fallback=prior)
    explore = float(meta.get("explore", 0.5))
    feeder = rally_rollouts.Feeder(explore)
    res = match.Match(model).play((feeder, feeder), points, np.random.default_rng(seed))
    rec = res.records
    ok = rec["outcome"] == stroke_model.SUCCESS
    order = np.lexsort((rec["stroke"], rec["rally"]))
    rally, outcome = rec["rally"][order], rec["outcome"][order]
    nxt_same = np.r_[rally[1:] == rally[:-1], False]
    nxt_ok = np.r_[outcome[1:] == stroke_model.SUCCESS, False]
    landed = outcome == stroke_model.SUCCESS
    skill = np.argmax(rec["c"][order][:, :len(stroke_model.SKILL_REGISTRY)], 1)
    launched = table["source"] == rollout_table.LAUNCHED
    collected = int(meta.get("collected_strokes", len(table["skill"])))
    mine = np.zeros(len(launched), bool)
    mine[len(launched) - collected:] = True          # the rows this collection played (merged rows come first)
    phys_rounds = (table["outcome"][mine] == stroke_model.SUCCESS).sum() / max((launched & mine).sum(), 1)
    print(f"the collection's players (Feeder, explore {explore:g}) on the stroke model fitted on this table, "
          f"{points} points: rounds per point {res.rounds.mean():.2f} (physics, this collection's "
          f"{int((launched & mine).sum())} points: {phys_rounds:.2f}); strokes that landed {ok.mean():.3f} "
          f"(physics {np.mean(table['outcome'][mine] == stroke_model.SUCCESS):.3f})")
    print("  next returned after a landed stroke, stroke model vs physics (strokes):")
    nxt = table["next_returned"]
    for k, name in enumerate(stroke_model.SKILL_REGISTRY.names):
        m = landed & nxt_same & (skill == k)
        pm = (nxt >= 0) & (table["skill"] == k) & mine
        if m.any() and pm.any():
            print(f"  {name}: {nxt_ok[m].mean():.3f} ({m.sum()}) vs {nxt[pm].mean():.3f} ({pm.sum()})")


def other_table_predictions(table: dict, other: dict, seed: int) -> np.ndarray:
    """Every row of ``table`` predicted by the stroke model fitted on the whole of ``other``
    (the same prior fallback as held_out_predictions)."""
    prior = stroke_model.StrokeModel.fit(stroke_model.prior_rollouts(1500, np.random.default_rng(seed)))
    model = stroke_model.StrokeModel.fit(other, source="physics", fallback=prior)
    return model.success_prob(table["pos"], table["vel"], table["spin"], table["skill"], table["target"])


def log_loss(y, p):
    p = np.clip(p, 1e-9, 1 - 1e-9)
    return float(-np.mean(y * np.log(p) + (1 - y) * np.log(1 - p)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rollouts", type=Path, help="a rollouts.npz (training.strategy.train's, physics source)")
    ap.add_argument("--folds", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--feeder-points", type=int, default=0,
                    help="with rally balls: also play this many points of the collection's players on the fitted "
                         "stroke model and print their rounds and next-returned shares beside the physics'")
    ap.add_argument("--against", type=Path,
                    help="another rollout table (e.g. of earlier players): also predict this table's rows by a "
                         "model fitted on it and print its gaps beside the held-out ones")
    args = ap.parse_args(argv)
    if args.folds < 2:
        raise InputError(f"--folds {args.folds}: needs at least 2")
    # a bad table raises ValueError naming the file: run_main prints it as one line
    table, meta = rollout_table.load(args.rollouts)
    other = None
    if args.against is not None:
        other, other_meta = rollout_table.load(args.against)
    pred = held_out_predictions(table, args.folds, args.seed)
    y = (table["outcome"] == stroke_model.SUCCESS).astype(float)
    print(f"# {args.rollouts}: {len(y)} strokes of players {meta.get('players')} (seed {meta.get('seed')}); "
          f"{args.folds}-fold, folds drawn per skill (seed {args.seed}); stroke model version {stroke_model.VERSION}")
    print("| skill | strokes | simulated success [95 %] | predicted (held out) | gap (points) |")
    print("|---|---|---|---|---|")
    names = stroke_model.SKILL_REGISTRY.names

    def row(mask, name):
        s, p = y[mask].mean(), pred[mask].mean()
        half = 1.96 * np.sqrt(s * (1 - s) / mask.sum())
        print(f"| {name} | {mask.sum()} | {s:.3f} [{s - half:.3f}, {s + half:.3f}] | {p:.3f} | {100 * (p - s):+.1f} |")

    for k, name in enumerate(names):
        if (table["skill"] == k).any():
            row(table["skill"] == k, name)
    row(np.ones(len(y), bool), "all")
    rally = table["source"] == rollout_table.RALLY
    if rally.any() and (~rally).any():
        row(~rally, "launched balls")
        row(rally, "rally balls")
        for k, name in enumerate(names):
            if (rally & (table["skill"] == k)).any():
                row(rally & (table["skill"] == k), f"rally balls, {name}")
        launched_only = stroke_model.StrokeModel.fit(
            {c: np.asarray(v)[~rally] for c, v in table.items()}, source="physics",
            fallback=stroke_model.StrokeModel.fit(stroke_model.prior_rollouts(1500, np.random.default_rng(args.seed))))
        p_lo = launched_only.success_prob(table["pos"][rally], table["vel"][rally], table["spin"][rally],
                                          table["skill"][rally], table["target"][rally])
        print(f"rally balls predicted by a model fitted on the launched balls only: {p_lo.mean():.3f} "
              f"(simulated {y[rally].mean():.3f}, gap {100 * (p_lo.mean() - y[rally].mean()):+.1f} points; "
              f"log-loss {log_loss(y[rally], p_lo):.4f} vs held out {log_loss(y[rally], pred[rally]):.4f})")
    nxt = table["next_returned"]
    known = nxt >= 0
    if known.any():
        print("whether the other player returned a stroke that landed (strokes, returned share [95 %]):")

        def share(mask, label):
            if mask.sum():
                r = nxt[mask].mean()
                half = 1.96 * np.sqrt(r * (1 - r) / mask.sum())
                print(f"  {label}: {mask.sum()}, {r:.3f} [{max(r - half, 0):.3f}, {min(r + half, 1):.3f}]")

        for k, name in enumerate(names):
            share(known & (table["skill"] == k), name)
        ty = np.abs(table["target"][:, 1])
        for lo, hi in ((0, 0.25), (0.25, 0.5), (0.5, 0.8)):
            share(known & (ty >= lo) & (ty < hi), f"target |y| in [{lo}, {hi})")
        share(known, "all")
    if args.feeder_points:
        feeder_match(table, meta, args.feeder_points, args.seed)
    print(f"held-out log-loss {log_loss(y, pred):.4f} (a constant rate: {log_loss(y, np.full(len(y), y.mean())):.4f})")
    if other is not None:
        p_old = other_table_predictions(table, other, args.seed)
        print(f"this table's rows predicted by the model fitted on {args.against} ({len(other['skill'])} strokes, "
              f"players {other_meta.get('players')}, seed {other_meta.get('seed')}): log-loss {log_loss(y, p_old):.4f}")
        print("| rows | strokes | simulated | held out (this table) | gap | fitted on the other table | gap |")
        print("|---|---|---|---|---|---|---|")
        masks = [(table["skill"] == k, name) for k, name in enumerate(names)] + [(np.ones(len(y), bool), "all")]
        if rally.any() and (~rally).any():
            masks += [(~rally, "launched balls"), (rally, "rally balls")]
        for mask, name in masks:
            if mask.any():
                s = y[mask].mean()
                print(f"| {name} | {mask.sum()} | {s:.3f} | {pred[mask].mean():.3f} | {100 * (pred[mask].mean() - s):+.1f} "
                      f"| {p_old[mask].mean():.3f} | {100 * (p_old[mask].mean() - s):+.1f} |")
    bins = np.digitize(pred, [0.2, 0.4, 0.6, 0.8])
    print("calibration, predicted bin: strokes, simulated, predicted")
    for b, label in enumerate(("< 0.2", "0.2-0.4", "0.4-0.6", "0.6-0.8", ">= 0.8")):
        m = bins == b
        if m.any():
            print(f"  {label}: {m.sum()}, {y[m].mean():.3f}, {pred[m].mean():.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
