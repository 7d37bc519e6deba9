"""A strategy run's competition or cooperation cells in full physics, one cell at a time (issue #21).

    python bench/bench_strategy_physics.py RUN [--points 32] [--seed 123] [--rows iteration_0 iteration_N PPO Ours_vs_PPO]
    python bench/bench_strategy_physics.py RUN --mode cooperation [--rows iteration_0 iteration_N self_0 self_N]
        [--max-time 15] [--strokes FILE.npz]

Both humanoids on the interception players (training.skills.interception), 16
worlds (training.strategy.physics.PhysicsMatch, 15 s per point at most, servers
alternating): iteration 0, the last iteration and PPO, each trained in
competition against random op, play random op; "Ours_vs_PPO" plays the last
iteration against PPO. Each cell prints as it finishes (a JSON line): wins of the
decided points with a 95 % Wilson interval, rounds, the share of our strokes that
landed, and its wall seconds (a cell lasts as long as its longest point). The same
matches as ``python -m training.strategy.eval --players interception
--physics-cells competition_vs_random``, with the landed share added and no table
written.

``--mode cooperation``: iteration 0 and the last, trained in cooperation
against random op, play random op ("iteration_0", "iteration_N"); "self_0" and
"self_N" are agent against agent, that iteration of our cooperation strategy
trained against the video op on both sides (each side samples its own latent).
Each cell prints the mean rounds per point (valid returns after the serve)
with a 95 % normal interval, their distribution, the share of points still
going at ``--max-time`` (the mean is then a lower bound), the share of our
strokes that landed and of the agent's first strokes (the launched ball) that
did.

``--strokes FILE.npz`` (either mode) also writes each cell's strokes (both players') as a
rollout table per player (FILE_ROW_ours.npz, FILE_ROW_theirs.npz: the incoming ball, the
command, the outcome, whether the other player returned it; rows a stroke model can be
refitted on) and a per-stroke log (FILE_ROW_log.npz, training.strategy.stroke_log: who
struck, skill, target, contact, outcome, landing error, the point's winner, and the run's
stroke model's success probability for that stroke), and adds to the cell's JSON line
``strokes``: per player, the share of its strokes that landed in physics beside the
model's mean prediction for the same balls, skills and targets (all, launched, rally,
per skill): where the model is wrong about the strokes the strategy chooses.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from core.cli import InputError, run_main  # noqa: E402
from world.env import EnvConfig  # noqa: E402
from training.strategy import config as strategy_config  # noqa: E402
from training.strategy import opponents, physics, rally_rollouts, rollout_table, stroke_log, stroke_model  # noqa: E402
from training.strategy.eval import mean_ci, wilson  # noqa: E402
from training.strategy.train import load_policy, read_run  # noqa: E402

ROWS = ("iteration_0", "iteration_N", "PPO", "Ours_vs_PPO")
COOPERATION_ROWS = ("iteration_0", "iteration_N", "self_0", "self_N")


def cooperation_keys(rows, n_it: int) -> dict:
    """Row -> (our checkpoint key, the opponent's key or None for random op)."""
    out = {}
    for row in rows:
        it = n_it if row.endswith("_N") else 0
        if row.startswith("self"):
            key = f"cooperation_vs_video_iter{it}"
            out[row] = (key, key)
        else:
            out[row] = (f"cooperation_vs_random_iter{it}", None)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a training.strategy.train output folder")
    ap.add_argument("--points", type=int, default=32)
    ap.add_argument("--seed", type=int, default=123)
    ap.add_argument("--mode", choices=("competition", "cooperation"), default="competition")
    ap.add_argument("--rows", nargs="+", choices=sorted(set(ROWS) | set(COOPERATION_ROWS)),
                    help="iteration_N is the run's last iteration; default: every row of --mode")
    ap.add_argument("--max-time", type=float, default=15.0, help="s per point before it is called undecided")
    ap.add_argument("--strokes", type=Path, help="also write every stroke of every cell (a rollout table per "
                                                 "player, training.strategy.rollout_table, and a stroke log, "
                                                 "training.strategy.stroke_log; FILE with the row's name before .npz)")
    args = ap.parse_args(argv)
    if args.strokes is not None and args.strokes.suffix != ".npz":
        raise InputError(f"--strokes {args.strokes}: a file name ending in .npz")
    allowed = ROWS if args.mode == "competition" else COOPERATION_ROWS
    args.rows = args.rows or list(allowed)
    if set(args.rows) - set(allowed):
        raise InputError(f"--rows {' '.join(sorted(set(args.rows) - set(allowed)))}: not a row of --mode {args.mode} "
                         f"({', '.join(allowed)})")
    if args.points < 1 or args.max_time <= 0:
        raise InputError("--points and --max-time must be positive")
    try:
        info = read_run(args.run)
        cfg = strategy_config.from_mapping(info["config"], str(args.run / "run.json"))
    except ValueError as exc:
        raise InputError(str(exc)) from None
    ck = {k: args.run / v for k, v in info["checkpoints"].items()}
    n_it = cfg.iterate.iterations
    args.model = None
    if args.strokes is not None:   # the run's own stroke model predicts every logged stroke
        try:
            args.model = stroke_model.StrokeModel.load(args.run / info["stroke_model"])
        except (OSError, ValueError, KeyError) as exc:
            raise InputError(f"{args.run / info['stroke_model']}: {str(exc).splitlines()[0][:160]}") from None
    if args.mode == "cooperation":
        return cooperation(args, cfg, ck, n_it)
    keys = {"iteration_0": "competition_vs_random_iter0", "iteration_N": f"competition_vs_random_iter{n_it}",
            "PPO": "competition_vs_random_ppo", "Ours_vs_PPO": f"competition_vs_random_iter{n_it}"}
    missing = sorted({keys[r] for r in args.rows} - set(ck) | ({"competition_vs_random_ppo"} - set(ck)
                                                               if "Ours_vs_PPO" in args.rows else set()))
    if missing:
        raise InputError(f"{args.run}: no checkpoint {', '.join(missing)} (train competition against random op)")
    torch.set_num_threads(1)
    game = physics.PhysicsMatch(physics.make_players("interception"), EnvConfig(num_envs=16, nthread=1, seed=args.seed),
                                max_time=args.max_time, track_balls=args.strokes is not None)
    rng = np.random.default_rng(args.seed)
    print(f"# {args.run}: {args.points} points per cell, seed {args.seed}, interception players, 16 worlds, "
          f"{args.max_time:g} s per point at most")
    for row in args.rows:
        t = time.time()
        theirs = (load_policy(ck["competition_vs_random_ppo"], cfg) if row == "Ours_vs_PPO"
                  else opponents.RandomOpponent())
        res = game.play((load_policy(ck[keys[row]], cfg), theirs), args.points, rng)
        won, decided = res.wins()
        mine = res.records["player"] == 0
        name = row.replace("N", str(n_it)) if row == "iteration_N" else row
        line = {"row": name, "won": won, "decided": decided, "win_rate": won / max(decided, 1),
                "ci": wilson(won, decided), "rounds_mean": float(res.rounds.mean()),
                "our_strokes_landed": float(np.mean(res.records["outcome"][mine] == stroke_model.SUCCESS)),
                "wall_s": round(time.time() - t, 1)}
        if args.strokes is not None:
            line["strokes"] = write_strokes(args, res, name, keys[row],
                                            "PPO" if row == "Ours_vs_PPO" else "random op")
        print(json.dumps(line), flush=True)
    return 0


def write_strokes(args, res, name: str, ours_key: str, opponent: str) -> dict:
    """A cell's strokes: a rollout table per player and the stroke log (module docstring);
    returns the log's summary (training.strategy.stroke_log.summary)."""
    meta = {"players": "interception", "skills_folder": None, "seed": args.seed,
            "skills": list(stroke_model.SKILL_REGISTRY.names), "produced_by": "bench/bench_strategy_physics.py",
            "run": str(args.run), "mode": args.mode, "row": name, "checkpoint": ours_key, "opponent": opponent,
            "points": args.points, "max_time": args.max_time}
    table, player = rally_rollouts.table_from_records(res.records, with_player=True)
    for side, label in ((0, "ours"), (1, "theirs")):   # the agent's strokes, the other player's
        rollout_table.save(args.strokes.with_name(f"{args.strokes.stem}_{name}_{label}.npz"),
                           {k: v[player == side] for k, v in table.items()}, {**meta, "strokes_of": label})
    log = stroke_log.build(res, args.model)
    stroke_log.save(args.strokes.with_name(f"{args.strokes.stem}_{name}_log.npz"), log,
                    {**meta, "stroke_model": str(args.run / "stroke_model.json")})
    return stroke_log.summary(log)


def cooperation(args, cfg, ck: dict, n_it: int) -> int:
    keys = cooperation_keys(args.rows, n_it)
    missing = sorted({k for pair in keys.values() for k in pair if k is not None} - set(ck))
    if missing:
        raise InputError(f"{args.run}: no checkpoint {', '.join(missing)} (train cooperation against that op)")
    torch.set_num_threads(1)
    game = physics.PhysicsMatch(physics.make_players("interception"), EnvConfig(num_envs=16, nthread=1, seed=args.seed),
                                max_time=args.max_time, track_balls=args.strokes is not None)
    rng = np.random.default_rng(args.seed)
    print(f"# {args.run}: cooperation, {args.points} points per cell, seed {args.seed}, interception players, "
          f"16 worlds, {args.max_time:g} s per point at most")
    for row in args.rows:
        t = time.time()
        ours_key, theirs_key = keys[row]
        theirs = opponents.RandomOpponent() if theirs_key is None else load_policy(ck[theirs_key], cfg)
        res = game.play((load_policy(ck[ours_key], cfg), theirs), args.points, rng)
        m, lo, hi = mean_ci(res.rounds)
        rec = res.records
        mine = rec["player"] == 0
        first = mine & (rec["stroke"] == 0)
        name = row.replace("N", str(n_it)) if row.endswith("_N") else row
        line = {"row": name, "checkpoint": ours_key, "opponent": theirs_key or "random op",
                "points": args.points, "rounds_mean": m, "ci": [lo, hi],
                "rounds": res.returns.astype(int).tolist(),
                "undecided_share": float(np.mean(res.winner < 0)),
                "our_strokes_landed": float(np.mean(rec["outcome"][mine] == stroke_model.SUCCESS)),
                "our_first_strokes_landed": float(np.mean(rec["outcome"][first] == stroke_model.SUCCESS))
                if first.any() else None,
                "wall_s": round(time.time() - t, 1)}
        if args.strokes is not None:
            line["strokes"] = write_strokes(args, res, name, ours_key, theirs_key or "random op")
        print(json.dumps(line), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
