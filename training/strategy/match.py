"""Matches between two strategies, played through the stroke model, N points at once.

A point: the server's serve is a ball from world.launch.LaunchDistribution
(a legal serve landing on the receiver's half; serve faults are not modelled),
flown with the ball model to the receiver's contact point. Then, per stroke, the
receiver's strategy sees o in R^18 and commands c = (skill one-hot, landing
point); the stroke model samples the outcome. The rules, a documented
equivalent of world.referee on the stroke model's outcomes: a miss, a
net ball or an out loses the point for the striker; a success lands on the
receiver's half (the model's landing point) and the receiver must return it.
A success is then flown with the ball model (solve_shot: the landing point,
speed and topspin the model sampled) to the next receiver's contact point:
after the bounce, at the apex or behind the end line. A sampled success that
the ball model cannot fly onto the table (one shooting step) becomes a net or
out ball (a fast shot to a short landing point, mostly).

Players are kinematic (ours, no humanoid): each player's root moves in a
straight line at V_MAX towards where it must stand to hit (the contact point
minus PADDLE_OFFSET: a right-hander facing +x has its blade in front and to
its right, -y) during the ball's flight; if it ends more than REACH short, the
stroke is a miss. Between its strokes a player recovers towards HOME at the
same speed. Its paddle is the contact point when it strikes and root +
PADDLE_OFFSET otherwise. Everything a strategy sees is in its own frame
(world.obs mirror convention: the player at x < 0).

"Rounds" of a point = valid returns after the serve (world.referee's
``returns``). Players: index 0 (AGENT) and 1 (OPP); swap sides by swapping the
strategies. Numbers come from the PRIOR-BASED stroke model unless the model
was fitted to physics rollouts (StrokeModel.source).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from world import ball
from world.launch import mirror
from world.humanoid import READY_PADDLE_OFFSET
from world.obs import strategy_obs
from world.referee import AGENT, OPP
from training.strategy import stroke_model

V_MAX = 2.0                                   # m/s, kinematic footwork (ours)
REACH = 0.3                                   # m the arm makes up for the feet (ours)
PADDLE_OFFSET = READY_PADDLE_OFFSET          # blade relative to the root, own frame
HOME = np.array([-2.0, 0.0, stroke_model.PELVIS_Z])      # the ready position, own frame


def _approach(start, goal, dist):
    """Move points start -> goal by at most dist (N,); returns (new point, shortfall)."""
    d = goal - start
    n = np.linalg.norm(d, axis=1)
    step = np.minimum(n, dist)
    new = start + d * (step / np.maximum(n, 1e-9))[:, None]
    return new, n - step


def clip_target(xy):
    """A landing point clipped onto the far half (x > 0) of the table."""
    return np.stack([np.clip(xy[:, 0], stroke_model.LAND_MARGIN, ball.HALF_L - stroke_model.LAND_MARGIN),
                     np.clip(xy[:, 1], -ball.HALF_W + stroke_model.LAND_MARGIN, ball.HALF_W - stroke_model.LAND_MARGIN)], 1)


@dataclasses.dataclass
class MatchResult:
    winner: np.ndarray     # (N,) AGENT / OPP, -1 undecided (max_strokes reached)
    returns: np.ndarray    # (N,) valid returns after the serve (rounds)
    server: np.ndarray     # (N,)
    records: dict          # per stroke: rally, player, stroke (index in rally), o, c, outcome

    def wins(self, player=AGENT):
        decided = self.winner >= 0
        return int((self.winner[decided] == player).sum()), int(decided.sum())

    @property
    def rounds(self):
        return self.returns.astype(float)


class Match:
    def __init__(self, model: stroke_model.StrokeModel, max_strokes: int = 80):
        self.model, self.max_strokes = model, max_strokes

    def play(self, strategies, n: int, rng: np.random.Generator, first_server: int = AGENT) -> MatchResult:
        """Play n points between strategies[0] (AGENT) and strategies[1] (OPP),
        each a callable-like object with ``act(o (M, 18), rng) -> c (M, K + 2)``,
        K the stroke model's skill count. Servers alternate, starting with ``first_server``."""
        nskill = len(self.model.registry)
        server = (first_server + np.arange(n)) % 2
        recv = 1 - server
        pos, vel, spin, T = stroke_model.incoming_contacts(rng, n)
        roots = np.tile(HOME, (n, 2, 1))
        winner = np.full(n, -1)
        returns = np.zeros(n, int)
        alive = np.ones(n, bool)
        rec = {k: [] for k in ("rally", "player", "stroke", "o", "c", "outcome")}
        for stroke in range(self.max_strokes):
            idx = np.flatnonzero(alive)
            if idx.size == 0:
                break
            r = recv[idx]
            p, v, w, t = pos[idx], vel[idx], spin[idx], T[idx]
            me, other = roots[idx, r], roots[idx, 1 - r]
            stand = p - PADDLE_OFFSET
            stand[:, 2] = stroke_model.PELVIS_Z
            me, short = _approach(me, stand, V_MAX * t)
            other, _ = _approach(other, np.broadcast_to(HOME, other.shape), V_MAX * t)
            roots[idx, r], roots[idx, 1 - r] = me, other
            o = strategy_obs(me, p, mirror(other), mirror(other + PADDLE_OFFSET), p, v)
            c = np.zeros((idx.size, nskill + 2))
            for player in (AGENT, OPP):
                m = r == player
                if m.any():
                    c[m] = strategies[player].act(o[m], rng)
            skill = np.argmax(c[:, :nskill], 1)
            target = clip_target(c[:, nskill:])
            outcome, land, speed, topspin = self.model.sample(p, v, w, skill, target, rng)
            outcome[short > REACH] = stroke_model.MISS
            ok = outcome == stroke_model.SUCCESS
            if ok.any():
                v0, w0, f = stroke_model.solve_shot(p[ok], land[ok], speed[ok], topspin[ok], iters=1)
                flown = f["landed"]
                sub = np.flatnonzero(ok)
                # the ball model could not fly the sampled shot onto the table (a fast
                # ball to a short landing, say): the net or the table decides, as in the prior
                outcome[sub[~flown]] = np.where(f["net"][~flown], stroke_model.NET, stroke_model.OUT)
                g = idx[sub[flown]]
                pos[g], vel[g], spin[g] = mirror(f["pos"][flown]), mirror(f["vel"][flown]), mirror(f["spin"][flown])
                T[g] = f["time"][flown]
                ok = outcome == stroke_model.SUCCESS
            for k, val in (("rally", idx), ("player", r), ("stroke", np.full(idx.size, stroke)), ("o", o),
                           ("c", c), ("outcome", outcome)):
                rec[k].append(val)
            lost = idx[~ok]
            winner[lost] = 1 - recv[lost]
            alive[lost] = False
            won = idx[ok]
            returns[won] += 1
            recv[won] = 1 - recv[won]
        records = {k: np.concatenate(v) if v else np.zeros((0,)) for k, v in rec.items()}
        return MatchResult(winner, returns, server, records)
