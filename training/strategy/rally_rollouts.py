"""Physics rollouts of rally balls: strokes whose incoming ball is the other player's return (issue #21).

    python -m training.strategy.rally_rollouts --out R.npz [--points 64] [--seed 0] [--explore 0.5]
        [--explore-skills SKILL ...] [--max-time 8] [--num-envs 16] [--merge EARLIER.npz ...]

Why: a stroke model fitted on launched balls only (training.strategy.physics.stroke_rollouts)
has never seen the slower, flatter balls the players send each other, so it cannot tell
the strategy which (skill, target) give the other player a ball it returns well.

How: cooperative points between two interception players (training.skills.interception)
in full physics (training.strategy.physics.PhysicsMatch, both humanoids, the world's
referee); each point starts with a launched ball and goes on as long as the players
return. Every stroke is commanded by ``Feeder``: in ``explore`` of the strokes a random
(skill, target) (random op), otherwise a drive on the contact's side to the far half's
middle, as two players practising together would (those rally, so that the random
commands meet many rally balls). ``--explore-skills``: the random strokes draw their skill
from those only (targets as random op's), to measure the skills a trained strategy moves
to where the table has few of their rally balls. Every stroke is a row of a rollout table
(training.strategy.rollout_table, version 2): the incoming ball at the contact, the
commanded skill and target, the outcome, landing, speed, topspin (as stroke_rollouts
records them), ``source`` (launched: a point's first stroke; rally: a return) and
``next_returned`` (whether the other player then returned this stroke's ball; -1 where
the stroke failed or the point hit the time cap first). ``--merge`` puts the rows of
earlier tables (e.g. launched-ball rollouts) of the same players first; the meta records
their paths, checksums and row counts. Seeded: the same seed and arguments give the same table.
"""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np
import torch

from core.cli import InputError, run_main
from core.log import setup_logging
from data_schemas import base
from data_schemas.skills import SKILL_REGISTRY, SkillRegistry
from world.env import EnvConfig
from world.obs import O_LAYOUT
from training.strategy import match, opponents, physics, rollout_table, stroke_model

log = logging.getLogger("training.strategy.rally_rollouts")
TARGET_X = (0.5, 1.0)       # the feeder's drive: depth range on the far half (m past the net)
TARGET_Y_SD = 0.2           # and its side spread about the middle (m)


class Feeder:
    """The collection's player: a random (skill, target) in ``explore`` of the strokes
    (the skill uniform over ``explore_skills``, default all), else a forehand drive for
    a contact on the forehand side (y < 0, own frame), a backhand drive otherwise, to
    x ~ U(TARGET_X), y ~ N(0, TARGET_Y_SD^2)."""

    def __init__(self, explore: float = 0.5, registry: SkillRegistry = SKILL_REGISTRY, explore_skills=None):
        if not 0.0 <= explore <= 1.0:
            raise ValueError(f"explore {explore}: not in [0, 1]")
        self.explore, self.registry = explore, registry
        self.explore_skills = None
        if explore_skills:
            unknown = [s for s in explore_skills if s not in registry.names]
            if unknown:
                raise ValueError(f"explore skills {unknown}: not skills (known: {', '.join(registry.names)})")
            self.explore_skills = np.array([registry.index_of(s) for s in explore_skills])
        self.drives = [registry.index_of(registry.skill_for(side, "drive")) for side in ("forehand", "backhand")]

    def act(self, o, rng):
        n, k = len(o), len(self.registry)
        y = np.asarray(o)[:, O_LAYOUT["ball_pos"]][:, 1]
        c = np.zeros((n, k + 2))
        c[np.arange(n), np.where(y > 0, self.drives[1], self.drives[0])] = 1.0
        c[:, k] = rng.uniform(*TARGET_X, n)
        c[:, k + 1] = TARGET_Y_SD * rng.normal(size=n)
        rand = rng.random(n) < self.explore
        c[rand] = opponents.RandomOpponent(self.registry).act(o[rand], rng)
        if self.explore_skills is not None and rand.any():   # their skill from the few named
            c[rand, :k] = 0.0
            c[np.flatnonzero(rand), self.explore_skills[rng.integers(0, len(self.explore_skills), rand.sum())]] = 1.0
        c[:, k:] = match.clip_target(c[:, k:])
        return c


def table_from_records(records: dict, registry: SkillRegistry = SKILL_REGISTRY, with_player: bool = False):
    """A version-2 rollout table (rollout_table.COLUMNS) of a tracked PhysicsMatch's
    records (PhysicsMatch(track_balls=True)): one row per stroke, less those still open
    at the time cap (no outcome; the stroke before one has next_returned -1) and those
    whose ball at the contact is unknown (NaN: no features). With
    ``with_player``: (table, the striker of each row)."""
    k = len(registry)
    c = np.asarray(records["c"], float).reshape(-1, k + 2)
    ball_in = np.asarray(records["ball_in"], float).reshape(-1, 9)
    outcome = np.asarray(records["outcome"], int)
    rally, stroke = np.asarray(records["rally"], int), np.asarray(records["stroke"], int)
    # the next stroke of the same point, if any (records are in decision order within a point)
    nxt = np.full(len(outcome), -1)
    for r in np.unique(rally):
        rows = np.flatnonzero(rally == r)
        rows = rows[np.argsort(stroke[rows], kind="stable")]
        nxt[rows[:-1]] = rows[1:]
    capped = np.asarray(records.get("capped", np.zeros(len(outcome), bool)), bool)
    ok = outcome == stroke_model.SUCCESS
    known = ok & (nxt >= 0) & ~capped[np.maximum(nxt, 0)]
    next_returned = np.where(known, (outcome[np.maximum(nxt, 0)] == stroke_model.SUCCESS).astype(int), -1)
    nan = np.where(ok, 1.0, np.nan)
    table = {"pos": ball_in[:, :3], "vel": ball_in[:, 3:6], "spin": ball_in[:, 6:],
             "skill": np.argmax(c[:, :k], 1), "target": match.clip_target(c[:, k:]), "outcome": outcome,
             "landing": np.asarray(records["landing"], float).reshape(-1, 2) * nan[:, None],
             "speed": np.asarray(records["speed"], float) * nan,
             "topspin": np.asarray(records["topspin"], float) * nan,
             "source": np.where(stroke > 0, rollout_table.RALLY, rollout_table.LAUNCHED),
             "next_returned": next_returned}
    # a stroke still open at the time cap has no outcome, one whose ball was never measured no
    # features (about 1 in 700 strokes of a competition bench): neither is a row
    keep = ~capped & np.all(np.isfinite(ball_in), 1)
    table = {k: np.asarray(v)[keep] for k, v in table.items()}
    return (table, np.asarray(records["player"], int)[keep]) if with_player else table


def collect(controllers, points: int, rng: np.random.Generator, env_cfg: EnvConfig, explore: float = 0.5,
            max_time: float = 8.0, registry: SkillRegistry = SKILL_REGISTRY, explore_skills=None) -> dict:
    """The rollout table of ``points`` cooperative points between two Feeders on
    ``controllers`` (agent, opponent); servers alternate."""
    game = physics.PhysicsMatch(controllers, env_cfg, max_time=max_time, registry=registry, track_balls=True)
    feeder = Feeder(explore, registry, explore_skills)
    res = game.play((feeder, feeder), points, rng)
    table = table_from_records(res.records, registry)
    rally = table["source"] == rollout_table.RALLY
    ok = table["outcome"] == stroke_model.SUCCESS
    log.info("rally rollouts: %d points, %d strokes (%d rally balls), success %.3f (launched %.3f, rally %.3f)",
             points, len(ok), rally.sum(), ok.mean(), ok[~rally].mean() if (~rally).any() else np.nan,
             ok[rally].mean() if rally.any() else np.nan)
    return table


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.strategy.rally_rollouts", description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path, help="the rollout table (.npz) to write")
    ap.add_argument("--points", type=int, default=64, help="cooperative points (each one launched ball and its rally)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--explore", type=float, default=0.5, help="share of strokes commanded at random (random op)")
    ap.add_argument("--explore-skills", nargs="+", default=None, choices=list(SKILL_REGISTRY.names),
                    help="the random strokes' skills are drawn from these only (default: all five)")
    ap.add_argument("--max-time", type=float, default=8.0, help="s per point at most")
    ap.add_argument("--num-envs", type=int, default=16, help="worlds played at once")
    ap.add_argument("--merge", type=Path, nargs="+", default=[],
                    help="earlier rollout tables of the same players whose rows come first, in this order")
    ap.add_argument("-q", "--quiet", action="store_true")
    args = ap.parse_args(argv)
    setup_logging(-1 if args.quiet else 0)
    if args.points < 1 or args.num_envs < 1 or args.max_time <= 0:
        raise InputError("--points, --num-envs and --max-time must be positive")
    if not 0.0 <= args.explore <= 1.0:
        raise InputError(f"--explore {args.explore}: not in [0, 1]")
    if args.out.suffix != ".npz":
        raise InputError(f"--out {args.out}: must end in .npz")
    merged = []
    for path in args.merge:
        try:
            merged.append(rollout_table.load(path))
        except ValueError as exc:
            raise InputError(str(exc)) from None
        if merged[-1][1].get("players") != "interception":
            raise InputError(f"{path}: rollouts of players {merged[-1][1].get('players')!r}, not 'interception'")
    torch.set_num_threads(1)
    rng = np.random.default_rng(args.seed)
    env_seed = int(rng.integers(1 << 30))
    env = EnvConfig(num_envs=args.num_envs, nthread=1, seed=env_seed)
    table = collect(physics.make_players("interception"), args.points, rng, env, args.explore, args.max_time,
                    explore_skills=args.explore_skills)
    meta = {"players": "interception", "skills_folder": None, "seed": args.seed, "env_seed": env_seed,
            "skills": list(SKILL_REGISTRY.names), "produced_by": "training.strategy.rally_rollouts",
            "points": args.points, "explore": args.explore, "max_time": args.max_time, "num_envs": args.num_envs,
            "player_code": physics.players_label("interception")}
    if args.explore_skills:
        meta["explore_skills"] = list(args.explore_skills)
    if merged:
        table = rollout_table.concatenate([t for t, _ in merged] + [table])
        meta["merged_from"] = [{"path": str(path), "sha256": base.sha256_file(path), "strokes": int(m["strokes"]),
                                "version": m["version"], "produced_by": m.get("produced_by"), "seed": m.get("seed")}
                               for path, (_, m) in zip(args.merge, merged)]
        meta["collected_strokes"] = int(len(table["skill"]) - sum(m["strokes"] for _, m in merged))
    rollout_table.save(args.out, table, meta)
    rally = table["source"] == rollout_table.RALLY
    print(f"wrote {args.out}: {len(rally)} strokes ({int(rally.sum())} rally balls, {int((~rally).sum())} launched)")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
