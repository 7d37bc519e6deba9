"""Iterative strategy learning (docs/reference.md §4) and the PPO baseline, on the stroke model.

Iteration 0 is the CVAE cloned from the demonstrations. Iteration i = 1..N:
play ``points`` points against the opponent with the current strategy, keep
the good outcomes of our agent's strokes,
    competition   every stroke of a point our agent won
    cooperation   every stroke the opponent then returned
add them to the training set (aggregated over iterations, demonstrations
included) and continue training the CVAE on it.

PPO baseline (``train_ppo``): a policy with a categorical skill head and a Gaussian
landing head (learned log-std), a value net, and training/rl/ppo.py's clipped
objective and value loss. The episodes are rallies of strokes, not env steps, so
the loop over played points is here rather than in training.rl.ppo.PPO. Rewards
per agent stroke: competition +10 / -10 at the agent's last stroke of a point
won / lost (the paper's sparse reward); cooperation +1 per stroke the agent lands
(the stroke-level stand-in for "+1 per step, episode length 1000": the stroke
model has no time steps). Returns discounted per agent stroke (gamma 0.99).
Numbers come from the PRIOR-BASED stroke model (see stroke_model).
"""
from __future__ import annotations

import logging

import numpy as np
import torch
from torch import nn

from data_schemas.skills import SKILL_REGISTRY, SkillRegistry
from training.rl.ppo import ppo_losses
from world.referee import AGENT, OPP
from training.strategy import cvae, match, opponents
from training.strategy import stroke_model
from training.strategy.config import CVAESection, StrategyConfig

log = logging.getLogger("training.strategy.iterate")
MODES = ("competition", "cooperation")


def _next_stroke_succeeded(records: dict) -> np.ndarray:
    """Per record: the other player's next stroke in the same rally was a success."""
    rally, stroke = records["rally"], records["stroke"]
    ok = (records["player"] == OPP) & (records["outcome"] == stroke_model.SUCCESS)
    returned = set(zip(rally[ok].tolist(), stroke[ok].tolist()))
    return np.array([(r, s + 1) in returned for r, s in zip(rally.tolist(), stroke.tolist())], bool)


def keep_mask(records: dict, winner: np.ndarray, mode: str, keep: str = "point") -> np.ndarray:
    """Which stroke records (match.MatchResult.records) to keep for learning.
    ``keep`` (competition only): "point", every stroke of a point our agent won;
    "decisive", only our landed stroke that the opponent then failed to return."""
    rally, player = records["rally"], records["player"]
    mine = player == AGENT
    if mode == "competition":
        won = mine & (winner[rally] == AGENT)
        if keep == "point":
            return won
        if keep == "decisive":
            return won & (records["outcome"] == stroke_model.SUCCESS) & ~_next_stroke_succeeded(records)
        raise ValueError(f"keep must be 'point' or 'decisive', not {keep!r}")
    if mode == "cooperation":
        return mine & _next_stroke_succeeded(records)
    raise ValueError(f"mode must be one of {MODES}, not {mode!r}")


def iterate(model: stroke_model.StrokeModel, demo_o, demo_c, opponent, mode: str, cfg: StrategyConfig,
            seed: int = 0):
    """Run iterations 0..cfg.iterate.iterations. Returns (list of CVAE state dicts,
    per-iteration stats). The CVAE commands the stroke model's skills."""
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    c_cfg = cfg.cvae
    net = cvae.CVAE(c_cfg.hidden, c_cfg.z_dim, c_cfg.kl_weight, model.registry)
    net.set_normaliser(demo_o)
    cvae.train(net, demo_o, demo_c, c_cfg.steps_init, c_cfg.batch, c_cfg.lr, seed)
    states = [{k: v.clone() for k, v in net.state_dict().items()}]
    data_o, data_c = [demo_o], [demo_c]
    stats = []
    for it in range(1, cfg.iterate.iterations + 1):
        ours = cvae.CVAEPolicy(net)
        if cfg.iterate.explore > 0:
            ours = Exploring(ours, cfg.iterate.explore, model.registry)
        res = match.Match(model).play((ours, opponent), cfg.iterate.points, rng)
        keep = keep_mask(res.records, res.winner, mode, cfg.iterate.keep)
        data_o.append(res.records["o"][keep])
        data_c.append(res.records["c"][keep])
        won, decided = res.wins()
        stats.append({"iteration": it, "played_win_rate": won / max(decided, 1),
                      "played_rounds": float(res.rounds.mean()), "kept": int(keep.sum())})
        log.info("%s iteration %d: played win rate %.3f, rounds %.2f, kept %d strokes", mode, it,
                 stats[-1]["played_win_rate"], stats[-1]["played_rounds"], keep.sum())
        o, c = np.concatenate(data_o), np.concatenate(data_c)
        # each iteration's data outweigh the previous iteration's by ``recency`` (2: as much as all
        # the older together): the set improves
        w = np.concatenate([np.full(len(d), cfg.iterate.recency ** (i - it) / max(len(d), 1))
                            for i, d in enumerate(data_o)])
        cvae.train(net, o, c, c_cfg.steps_iter, c_cfg.batch, c_cfg.lr, seed + it, weights=w)
        states.append({k: v.clone() for k, v in net.state_dict().items()})
    return states, stats


class Exploring:
    """A strategy whose strokes are, with probability ``share``, random op's commands instead."""

    def __init__(self, policy, share: float, registry: SkillRegistry = SKILL_REGISTRY):
        self.policy, self.share = policy, share
        self.random = opponents.RandomOpponent(registry)

    def act(self, o, rng):
        c = self.policy.act(o, rng)
        swap = rng.random(len(o)) < self.share
        if swap.any():
            c[swap] = self.random.act(o[swap], rng)
        return c


def load_cvae(state: dict, c_cfg: CVAESection, registry: SkillRegistry = SKILL_REGISTRY) -> cvae.CVAEPolicy:
    net = cvae.CVAE(c_cfg.hidden, c_cfg.z_dim, c_cfg.kl_weight, registry)
    net.load_state_dict(state)
    return cvae.CVAEPolicy(net)


# ----------------------------------------------------------------------------- PPO baseline
class PPOPolicy(nn.Module):
    def __init__(self, hidden=(256, 256), registry: SkillRegistry = SKILL_REGISTRY):
        super().__init__()
        self.registry = registry
        self.n_skills, self.c_dim = len(registry), registry.command_dim()
        self.pi = cvae.mlp(cvae.O_DIM, hidden, self.c_dim)
        self.v = cvae.mlp(cvae.O_DIM, hidden, 1)
        self.log_std = nn.Parameter(torch.full((2,), np.log(0.3)))
        self.register_buffer("o_mean", torch.zeros(cvae.O_DIM))
        self.register_buffer("o_scale", torch.ones(cvae.O_DIM))
        self.register_buffer("centre", torch.tensor([0.68, 0.0]))   # landing head starts mid-half

    def dists(self, o):
        out = self.pi((o - self.o_mean) / self.o_scale)
        skill = torch.distributions.Categorical(logits=out[:, :self.n_skills])
        land = torch.distributions.Normal(out[:, self.n_skills:] + self.centre, self.log_std.exp())
        return skill, land

    def value(self, o):
        return self.v((o - self.o_mean) / self.o_scale)[:, 0]

    def log_prob(self, o, c):
        skill, land = self.dists(o)
        return skill.log_prob(c[:, :self.n_skills].argmax(-1)) + land.log_prob(c[:, self.n_skills:]).sum(-1)

    @torch.no_grad()
    def act(self, o, rng):
        ot = torch.as_tensor(o, dtype=torch.float32)
        skill, land = self.dists(ot)
        p = skill.probs.double().numpy()
        k = (rng.random(len(o))[:, None] > np.cumsum(p, 1)[:, :-1]).sum(1)
        xy = land.mean.double().numpy() + land.stddev.double().numpy() * rng.standard_normal((len(o), 2))
        c = np.zeros((len(o), self.c_dim))
        c[np.arange(len(o)), k] = 1.0
        c[:, self.n_skills:] = xy        # raw: the match clips the target, the log-prob stays exact
        return c


def stroke_returns(records, winner, mode, gamma=0.99):
    """Discounted return of every agent stroke record (see module docstring)."""
    mine = np.flatnonzero(records["player"] == AGENT)
    rally, stroke = records["rally"][mine], records["stroke"][mine]
    order = np.lexsort((stroke, rally))
    mine, rally = mine[order], rally[order]
    G = np.zeros(len(mine))
    ok = records["outcome"][mine] == stroke_model.SUCCESS
    for j in range(len(mine) - 1, -1, -1):
        last = j == len(mine) - 1 or rally[j + 1] != rally[j]
        if mode == "competition":
            G[j] = (10.0 if winner[rally[j]] == AGENT else -10.0) if last else gamma * G[j + 1]
        else:
            G[j] = float(ok[j]) + (0.0 if last else gamma * G[j + 1])
    return mine, G


def train_ppo(model: stroke_model.StrokeModel, opponent, mode: str, cfg: StrategyConfig, seed: int = 0):
    """The PPO baseline; returns (policy, per-update stats)."""
    p_cfg = cfg.ppo
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    pol = PPOPolicy(p_cfg.hidden, model.registry)
    opt = torch.optim.Adam(pol.parameters(), lr=p_cfg.lr)
    stats = []
    for up in range(p_cfg.updates):
        res = match.Match(model).play((pol, opponent), p_cfg.points, rng)
        if up == 0:
            o_all = res.records["o"]
            pol.o_mean.copy_(torch.as_tensor(o_all.mean(0), dtype=torch.float32))
            pol.o_scale.copy_(torch.as_tensor(o_all.std(0) + 1e-2, dtype=torch.float32))
        idx, G = stroke_returns(res.records, res.winner, mode)
        o = torch.as_tensor(res.records["o"][idx], dtype=torch.float32)
        c = torch.as_tensor(res.records["c"][idx], dtype=torch.float32)
        G = torch.as_tensor(G, dtype=torch.float32)
        with torch.no_grad():
            old = pol.log_prob(o, c)
            adv = G - pol.value(o)
            adv = (adv - adv.mean()) / (adv.std() + 1e-6)
        for _ in range(p_cfg.epochs):
            perm = torch.randperm(len(o))
            for b in range(0, len(o), p_cfg.minibatch):
                i = perm[b:b + p_cfg.minibatch]
                pl, vl = ppo_losses(pol.log_prob(o[i], c[i]), old[i], adv[i], pol.value(o[i]), G[i], clip=0.2)
                opt.zero_grad()
                (pl + 0.5 * vl / max(G.abs().max().item(), 1.0)).backward()
                opt.step()
        won, decided = res.wins()
        stats.append({"update": up, "played_win_rate": won / max(decided, 1),
                      "played_rounds": float(res.rounds.mean())})
    log.info("PPO %s: last played win rate %.3f, rounds %.2f", mode, stats[-1]["played_win_rate"],
             stats[-1]["played_rounds"])
    return pol, stats
