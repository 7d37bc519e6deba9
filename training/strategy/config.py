"""The schema of a strategy config (configs/strategy_*.yaml), read by core.config.

    seed, torch_threads
    stroke_model:  StrokeModelSection (prior-based, or physics rollouts of a train-skills folder)
    demos:         DemosSection (synthetic points, or a demonstrations file)
    cvae:          CVAESection (the strategy network and its cloning steps)
    iterate:       IterateSection (iterations 0..N per mode and opponent)
    ppo:           PPOSection (the PPO baseline on the stroke model)
    eval:          EvalSection (points per table cell)

A run's run.json keeps the config as core.config.to_dict writes it; from_mapping reads it back.
"""
from __future__ import annotations

import dataclasses

from core import config as core_config

KEEP_RULES = ("point", "decisive")
PLAYERS = ("ours", "interception")   # the physical players: trained skill controllers, or planned strokes


@dataclasses.dataclass(kw_only=True)
class StrokeModelSection:
    rollouts: int                 # prior-based rollouts the stroke model is fitted on
    source: str = "prior"         # "prior", or "physics": rollouts of the physical players
    players: str = "ours"         # physics: "ours" (the skill controllers of ``skills``) or "interception" (planned)
    skills: str | None = None     # a train-skills output folder (source physics, players ours)
    mode: str = "ours"            # training.skills.controllers.SkillController mode
    physics_rollouts: int = 256
    holdout: float = 0.25         # physics: share of the rollouts kept out of the fit to measure it
    num_envs: int = 16            # worlds of the physics rollouts
    rollouts_path: str | None = None   # physics: a saved rollout table (training.strategy.rollout_table) to fit on

    def __post_init__(self):
        if self.source not in ("prior", "physics"):
            raise ValueError(f"stroke_model: source {self.source!r} is not 'prior' or 'physics'")
        if self.players not in PLAYERS:
            raise ValueError(f"stroke_model: players {self.players!r} is not one of {', '.join(PLAYERS)}")
        if self.source == "physics" and self.players == "ours" and not self.skills:
            raise ValueError("stroke_model: source physics with players ours needs skills: <train-skills folder> "
                             "(or players: interception)")
        if not 0.0 <= self.holdout < 1.0:
            raise ValueError(f"stroke_model: holdout {self.holdout} is not in [0, 1)")


@dataclasses.dataclass(kw_only=True)
class DemosSection:
    points: int = 0               # synthetic demonstration points (opponents.RulePlayer)
    path: str | None = None       # or a demonstrations .json


@dataclasses.dataclass(kw_only=True)
class CVAESection:
    hidden: tuple[int, ...]
    z_dim: int
    kl_weight: float = 0.01
    steps_init: int               # cloning steps of iteration 0
    steps_iter: int               # steps of every later iteration
    batch: int
    lr: float


@dataclasses.dataclass(kw_only=True)
class IterateSection:
    iterations: int
    points: int                   # points played per iteration
    modes: tuple[str, ...] = ("competition", "cooperation")
    opponents: tuple[str, ...] = ("random", "video")
    # which of our strokes a competition iteration keeps: "point" (every stroke of a point we
    # won, the paper's rule) or "decisive" (only the stroke the opponent then failed to return)
    keep: str = "point"
    # how much each iteration's kept strokes outweigh the previous iteration's (in total):
    # 2 keeps a long memory (the demonstrations still count); large values train on the newest only
    recency: float = 2.0
    # share of our strokes during an iteration's play that are random commands (random op's):
    # filtered cloning can only keep what the strategy tried
    explore: float = 0.0

    def __post_init__(self):
        if self.keep not in KEEP_RULES:
            raise ValueError(f"iterate: keep {self.keep!r} is not one of {', '.join(KEEP_RULES)}")
        if not self.recency >= 1.0:
            raise ValueError(f"iterate: recency {self.recency} must be >= 1")
        if not 0.0 <= self.explore < 1.0:
            raise ValueError(f"iterate: explore {self.explore} is not in [0, 1)")


@dataclasses.dataclass(kw_only=True)
class PPOSection:
    hidden: tuple[int, ...]
    lr: float
    updates: int
    points: int                   # points played per update
    epochs: int
    minibatch: int


@dataclasses.dataclass(kw_only=True)
class EvalSection:
    points: int


@dataclasses.dataclass(kw_only=True)
class StrategyConfig:
    seed: int = 0
    torch_threads: int = 1
    stroke_model: StrokeModelSection
    demos: DemosSection = dataclasses.field(default_factory=DemosSection)
    cvae: CVAESection
    iterate: IterateSection
    ppo: PPOSection
    eval: EvalSection


def load(path, overrides: dict | None = None) -> StrategyConfig:
    """A strategy config file; ``overrides`` by dotted key path (core.config.apply_overrides)."""
    return core_config.load(path, StrategyConfig, overrides)


def from_mapping(mapping: dict, source: str = "<strategy config>") -> StrategyConfig:
    """A strategy config from its mapping (run.json's ``config``)."""
    return core_config.build(StrategyConfig, mapping, source)
