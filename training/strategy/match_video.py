"""A match video: a few points of our strategy against an opponent, full physics, MP4.

    python -m training.strategy.match_video --run STRATEGY_RUN [--players interception|ours]
        [--skills SKILLS_DIR] --out match.mp4 [--points 3] [--mode competition|cooperation]
        [--opponent random|video|self] [--seed 0] [--min-rounds R --tries T]

Both players are humanoids, on the planned strokes of
training.skills.interception (``--players interception``, the default: no
checkpoints needed) or on the trained skill controllers of SKILLS_DIR
(``--players ours``: a train-skills output folder,
training.skills.controllers.SkillController, mode "ours"); the agent (near end,
x < 0) plays our last iteration of ``--mode`` (competition, the default, or
cooperation) trained against ``--opponent``, the opponent that strategy (random op
or the video op) of STRATEGY_RUN (a training.strategy.train folder), or with
``--opponent self`` the agent's own strategy (two trained agents: the long
cooperative rallies; our strategy trained against the video op). Rendered
offscreen (world.rollout_video: EGL on CPU-only machines) at the control rate,
points one after another, with the score and each player's commanded skill
written on the frames.

``--min-rounds R`` (with ``--tries T``, 12 by default): the video shows the
first ``--points`` points of at least R rounds among T points played unrendered
one after another (each point is replayed from its random state to be
rendered: the world, the players and the strategies are deterministic given
it), topped up with the longest of the others when fewer reach R; the log says
the rounds of every try. This is how ``make match-video MATCH_MIN_ROUNDS=5``
shows a long rally (the points of two players that miss 40 % of launched balls
vary from 0 to 20 rounds).
"""
from __future__ import annotations

import argparse
import copy
import logging
import sys
from pathlib import Path

import numpy as np
import torch

from core.cli import run_main
from core.log import setup_logging
from data_schemas.skills import SKILLS
from world.env import EnvConfig
from world.referee import AGENT, OPP
from world.rollout_video import WorldCamera
from world.video_writer import VideoWriter
from training.strategy import config as strategy_config
from training.strategy import opponents, physics
from training.strategy.train import load_policy, read_run

log = logging.getLogger("training.strategy.match_video")


def _label(rgb: np.ndarray, lines: list[str]) -> np.ndarray:
    import cv2

    img = np.ascontiguousarray(rgb)
    for k, text in enumerate(lines):
        y = 22 + 20 * k
        cv2.putText(img, text, (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(img, text, (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def server_of(k: int) -> int:
    return AGENT if k % 2 == 0 else OPP


def pick_points(rounds: list[int], points: int, min_rounds: int) -> list[int]:
    """Indices (in play order) of the points to show: the first ``points`` of at
    least ``min_rounds`` rounds, topped up with the longest of the others (the
    earlier first among equals)."""
    good = [k for k, r in enumerate(rounds) if r >= min_rounds][:points]
    rest = sorted((k for k in range(len(rounds)) if k not in good), key=lambda k: (-rounds[k], k))
    return sorted(good + rest[:max(points - len(good), 0)])


def search_points(game, strategies, rng, points: int, min_rounds: int, tries: int) -> list[tuple[int, dict]]:
    """Play up to ``tries`` points unrendered (servers alternating) until
    ``points`` of them reach ``min_rounds``; returns the chosen points as
    (server, random state before the point), in play order."""
    states, rounds = [], []
    for k in range(tries):
        states.append(copy.deepcopy(rng.bit_generator.state))
        res = game.play(strategies, 1, rng, first_server=server_of(k))
        rounds.append(int(res.returns[0]))
        if sum(r >= min_rounds for r in rounds) >= points:
            break
    chosen = pick_points(rounds, points, min_rounds)
    log.info("searched %d points for %d of at least %d rounds: rounds %s; showing %s", len(rounds), points,
             min_rounds, rounds, [rounds[k] for k in chosen])
    return [(server_of(k), states[k]) for k in chosen]


def render_match(controllers, strategies, out: Path, points: int = 3, seed: int = 0, width: int = 640,
                 height: int = 360, max_time: float = 10.0, min_rounds: int = 0, tries: int = 12) -> tuple[Path, list]:
    """Play ``points`` points one by one in one world and write them to ``out``
    (with ``min_rounds`` > 0: the points search_points picks among ``tries``).
    Returns (path written, [(winner, rounds)] per point)."""
    game = physics.PhysicsMatch(controllers, EnvConfig(num_envs=1, nthread=1, launch_pool=8), max_time=max_time)
    env = game.env
    rng = np.random.default_rng(seed)
    if min_rounds > 0:
        plan = search_points(game, strategies, rng, points, min_rounds, max(tries, points))
    else:
        plan = [(server_of(k), None) for k in range(points)]
    view = WorldCamera(env, 0, width, height)
    score = [0, 0]
    results = []
    fps = int(round(1.0 / env.control_dt))
    try:
        with VideoWriter(out, fps, (width, height), colour_order="rgb") as video:
            for k, (server, state) in enumerate(plan):
                if state is not None:
                    rng.bit_generator.state = state
                def on_step(e, k=k):
                    names = [SKILLS[int(game.skill[0, p])] for p in (AGENT, OPP)]
                    video.write(_label(view.capture(), [
                        f"point {k + 1}/{len(plan)}  agent {score[0]} : {score[1]} opponent   rounds {int(game.returns[0])}",
                        f"agent: {names[0]}   opponent: {names[1]}"]))

                res = game.play(strategies, 1, rng, first_server=server, on_step=on_step)
                w = int(res.winner[0])
                if w >= 0:
                    score[w] += 1
                results.append((w, int(res.returns[0])))
                log.info("point %d: winner %s, rounds %d", k + 1, {0: "agent", 1: "opponent"}.get(w, "none"),
                         res.returns[0])
    finally:
        view.close()
    return video.path, results


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.strategy.match_video", description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, type=Path, help="a training.strategy.train output folder")
    ap.add_argument("--players", choices=("interception", "ours"), default="interception",
                    help="the humanoids' controllers: planned strokes, or the trained ones of --skills")
    ap.add_argument("--skills", type=Path, help="a train-skills output folder (for --players ours)")
    ap.add_argument("--out", required=True, type=Path, help="the MP4 to write")
    ap.add_argument("--points", type=int, default=3)
    ap.add_argument("--mode", choices=("competition", "cooperation"), default="competition",
                    help="which of our strategies the agent plays (competition: win points; cooperation: keep the rally)")
    ap.add_argument("--opponent", choices=("random", "video", "self"), default="random",
                    help="random op, the video op, or self: our strategy on both sides (trained against the video op)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--min-rounds", type=int, default=0,
                    help="show points of at least this many rounds, searched among --tries points (0: the first points)")
    ap.add_argument("--tries", type=int, default=12, help="points played unrendered to find them (with --min-rounds)")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=360)
    args = ap.parse_args(argv)
    setup_logging()
    if args.points < 1 or args.min_rounds < 0 or args.tries < 1:
        print("error: --points and --tries must be positive, --min-rounds not negative", file=sys.stderr)
        return 2
    if not (args.run / "run.json").is_file():
        print(f"error: {args.run}/run.json not found (run python -m training.strategy.train first)", file=sys.stderr)
        return 2
    try:
        ctl = physics.make_players(args.players, args.skills)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {args.skills}: {exc}" if args.skills else f"error: {exc}", file=sys.stderr)
        return 2
    info = read_run(args.run)
    cfg, ck = strategy_config.from_mapping(info["config"], str(args.run / "run.json")), {k: args.run / v for k, v in info["checkpoints"].items()}
    n_it = cfg.iterate.iterations
    trained_against = "video" if args.opponent == "self" else args.opponent
    key = f"{args.mode}_vs_{trained_against}_iter{n_it}"
    if key not in ck:
        print(f"error: {args.run}: no checkpoint {key} (train {args.mode} against {trained_against} op)",
              file=sys.stderr)
        return 2
    ours = load_policy(ck[key], cfg)
    if args.opponent == "random":
        opp = opponents.RandomOpponent()
    elif args.opponent == "video":
        opp = load_policy(ck["video_op"], cfg)
    else:
        opp = load_policy(ck[key], cfg)     # a second copy: each side samples its own latent
    torch.set_num_threads(1)
    path, results = render_match(ctl, (ours, opp), args.out, args.points, args.seed, args.width, args.height,
                                 min_rounds=args.min_rounds, tries=args.tries)
    log.info("wrote %s (%d points: %s)", path, len(results), results)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
