"""Opponents (docs/reference.md §4): random op and video op, plus synthetic demonstrations.

random op   uniform skill (of its skill registry), landing point uniform on the opponent's half
            (x in [0, 1.37], y in [-0.7625, 0.7625], own frame).
video op    the CVAE strategy cloned from strategy demonstrations
            (data_schemas.demonstrations: o (n, 18), c (n, 7)).
Until the annotate stage (issue 6) writes real demonstrations,
``synthetic_demonstrations`` makes a stand-in set from a simple rule-based
player (below), recorded in matches through the stroke model; the report
says so.
"""
from __future__ import annotations

import numpy as np

from data_schemas import demonstrations
from data_schemas.skills import SKILL_REGISTRY, SkillRegistry
from world import ball
from training.strategy import cvae, match
from training.strategy import stroke_model


def random_landing(rng, n: int) -> np.ndarray:
    """(n, 2) landing points uniform on the opponent's half (own frame), as random op draws them."""
    x = rng.uniform(0, ball.HALF_L, n)
    y = rng.uniform(-ball.HALF_W, ball.HALF_W, n)
    return np.stack([x, y], 1)


class RandomOpponent:
    def __init__(self, registry: SkillRegistry = SKILL_REGISTRY):
        self.registry = registry

    def act(self, o, rng):
        n, k = len(o), len(self.registry)
        c = np.zeros((n, k + 2))
        c[np.arange(n), rng.integers(0, k, n)] = 1.0
        c[:, k:] = random_landing(rng, n)
        return c


class RulePlayer:
    """The synthetic demonstrator (ours): forehand on the forehand side (y < 0
    of the contact point), backhand otherwise; a smash on a high ball (contact
    z > 0.40), a push on a low one (z < 0.22), a drive in between; the landing
    point a deep-ish spot (x ~ U(0.6, 1.1)) away from the opponent's root
    (y ~ -0.35 sign(opponent y) + N(0, 0.15^2)); a stroke in ``noise`` of the
    cases is random, as annotated human play is not a clean rule. The skill
    is the registry's skill_for(side, style): a side without a smash drives."""

    STYLES = ("drive", "push", "smash")     # the rule's kinds, by index

    def __init__(self, noise=0.2, registry: SkillRegistry = SKILL_REGISTRY):
        self.noise, self.registry = noise, registry
        # (side: 0 forehand / 1 backhand, kind) -> skill index
        self.table = np.array([[registry.index_of(registry.skill_for(side, style)) for style in self.STYLES]
                               for side in ("forehand", "backhand")])

    def act(self, o, rng):
        n, k = len(o), len(self.registry)
        y, z, opp_y = o[:, 13], o[:, 14], o[:, 7]
        back = y > 0
        kind = np.where(z > 0.40, 2, np.where(z < 0.22, 1, 0))     # index into STYLES
        skill = self.table[back.astype(int), kind]
        c = np.zeros((n, k + 2))
        c[np.arange(n), skill] = 1.0
        c[:, k] = rng.uniform(0.6, 1.1, n)
        c[:, k + 1] = -0.35 * np.sign(opp_y + 1e-9) + 0.15 * rng.normal(size=n)
        rand = rng.random(n) < self.noise
        c[rand] = RandomOpponent(self.registry).act(o[rand], rng)
        c[:, k:] = match.clip_target(c[:, k:])
        return c


def synthetic_demonstrations(model: stroke_model.StrokeModel, n_points: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """(o, c) of every stroke of both RulePlayers in n_points points (a stand-in
    for the video demonstrations)."""
    players = (RulePlayer(registry=model.registry), RulePlayer(registry=model.registry))
    res = match.Match(model).play(players, n_points, rng)
    return res.records["o"], res.records["c"]


def load_demonstrations(path) -> tuple[np.ndarray, np.ndarray]:
    a = demonstrations.load(path).arrays
    return a["o"], a["c"]


def video_opponent(o, c, hidden, z_dim, steps, seed=0, lr=1e-3, batch=256,
                   registry: SkillRegistry = SKILL_REGISTRY) -> cvae.CVAEPolicy:
    """The video op: a fresh CVAE cloned from demonstrations (o, c), c over ``registry``'s skills."""
    import torch
    torch.manual_seed(seed)
    model = cvae.CVAE(hidden, z_dim, registry=registry)
    model.set_normaliser(o)
    cvae.train(model, o, c, steps, batch=batch, lr=lr, seed=seed)
    return cvae.CVAEPolicy(model)
