"""Per-stroke logs of full-physics points, with the stroke model's prediction beside each stroke (issue #21).

    log = stroke_log.build(result, model)        # result: a PhysicsMatch(track_balls=True).play(...)
    stroke_log.summary(log)                      # per player: landed in physics vs predicted, by source and skill
    stroke_log.save(path, log, meta) / load(path)

Why: the strategy is trained on the stroke model, so what it learns carries to physics
only as far as the model is right about the strokes the trained strategy chooses; the
model's fit is checked on the rollouts' choices (uniform skills and targets), not on
those. One row per stroke: who struck (``player``: 0 ours, 1 theirs), the point, the
stroke's index in it, the commanded skill and target (striker's own frame), the ball
at the contact (``pos``, ``vel``, ``spin``: as the rollout tables take it), the
outcome, the landing and its error to the target, the point's winner and server,
whether the stroke was still open at the time cap (``capped``: no outcome), and
``predicted``: the stroke model's success probability for that ball, skill and target
(NaN without a model, or where the ball at the contact is unknown), and ``predicted_sd``:
the standard deviation of that prediction's logit (stroke_model.StrokeModel.success_logit_sd:
large where the model's rollouts held few strokes like it; NaN for a model without the
weights' covariance).

The file is an .npz of plain arrays (read with allow_pickle=False) with a JSON meta
record (kind, version, the run and cell it came from).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from data_schemas.base import read_npz_with_meta, save_npz_with_meta
from data_schemas.skills import SKILL_REGISTRY, SkillRegistry
from training.strategy import match, stroke_model

KIND, VERSION = "stroke_log", 1
# column -> trailing shape
COLUMNS = {"point": (), "player": (), "stroke": (), "skill": (), "target": (2,), "pos": (3,), "vel": (3,),
           "spin": (3,), "outcome": (), "landing": (2,), "landing_error": (2,), "speed": (), "topspin": (),
           "capped": (), "winner": (), "server": (), "predicted": (), "predicted_sd": ()}


def build(result, model: stroke_model.StrokeModel | None = None, registry: SkillRegistry = SKILL_REGISTRY) -> dict:
    """The log of a tracked PhysicsMatch result (records with ``ball_in``, ``landing``,
    ``speed``, ``topspin``, ``capped``), rows in record order."""
    rec = result.records
    if "ball_in" not in rec:
        raise ValueError("stroke log: the match did not track balls (PhysicsMatch(track_balls=True))")
    k = len(registry)
    n = len(rec["outcome"])
    c = np.asarray(rec["c"], float).reshape(n, k + 2)
    ball_in = np.asarray(rec["ball_in"], float).reshape(n, 9)
    point = np.asarray(rec["rally"], int)
    outcome = np.asarray(rec["outcome"], int)
    ok = outcome == stroke_model.SUCCESS
    target = match.clip_target(c[:, k:])     # what the controller was given
    landing = np.where(ok[:, None], np.asarray(rec["landing"], float).reshape(n, 2), np.nan)
    log = {"point": point, "player": np.asarray(rec["player"], int), "stroke": np.asarray(rec["stroke"], int),
           "skill": np.argmax(c[:, :k], 1), "target": target, "pos": ball_in[:, :3], "vel": ball_in[:, 3:6],
           "spin": ball_in[:, 6:], "outcome": outcome, "landing": landing, "landing_error": landing - target,
           "speed": np.where(ok, np.asarray(rec["speed"], float), np.nan),
           "topspin": np.where(ok, np.asarray(rec["topspin"], float), np.nan),
           "capped": np.asarray(rec.get("capped", np.zeros(n, bool)), bool),
           "winner": np.asarray(result.winner, int)[point], "server": np.asarray(result.server, int)[point],
           "predicted": np.full(n, np.nan), "predicted_sd": np.full(n, np.nan)}
    if model is not None and n:
        known = np.all(np.isfinite(ball_in), 1)
        log["predicted"][known] = model.success_prob(ball_in[known, :3], ball_in[known, 3:6], ball_in[known, 6:],
                                                     log["skill"][known], target[known])
        if model.w_cov is not None:
            log["predicted_sd"][known] = model.success_logit_sd(ball_in[known, :3], ball_in[known, 3:6],
                                                                ball_in[known, 6:], log["skill"][known], target[known])
    return log


def _cell(m: np.ndarray, log: dict) -> dict:
    """Strokes, the share that landed in physics and the model's mean prediction, over mask m
    (strokes with an outcome and a prediction only)."""
    m = m & ~log["capped"] & np.isfinite(log["predicted"])
    if not m.any():
        return {"strokes": 0}
    landed = float(np.mean(log["outcome"][m] == stroke_model.SUCCESS))
    pred = float(np.mean(log["predicted"][m]))
    half = 1.96 * np.sqrt(landed * (1 - landed) / m.sum())
    return {"strokes": int(m.sum()), "landed": landed, "ci": [max(landed - half, 0.0), min(landed + half, 1.0)],
            "predicted": pred, "gap_points": 100.0 * (pred - landed)}


def summary(log: dict, registry: SkillRegistry = SKILL_REGISTRY) -> dict:
    """Per player (ours, theirs): strokes, landed in physics [95 % normal], the model's mean
    prediction and the gap (points), over all and by source (launched: the point's first
    stroke, rally: a return) and skill; and the points' outcome (won of decided by us)."""
    out = {}
    launched = log["stroke"] == 0
    for p, label in ((0, "ours"), (1, "theirs")):
        mine = log["player"] == p
        row = {"all": _cell(mine, log), "launched": _cell(mine & launched, log), "rally": _cell(mine & ~launched, log)}
        row["per_skill"] = {name: _cell(mine & (log["skill"] == k), log) for k, name in enumerate(registry.names)}
        out[label] = row
    # the winner of each point once (a point's rows all carry it)
    _, first = np.unique(log["point"], return_index=True)
    w = log["winner"][first]
    out["points"] = {"logged": int(len(first)), "won": int((w == 0).sum()), "decided": int((w >= 0).sum())}
    return out


def save(path, log: dict, meta: dict) -> Path:
    arrays = {k: np.asarray(log[k]) for k in COLUMNS}
    head = {"kind": KIND, "version": VERSION, "strokes": int(len(arrays["point"])), **meta}
    return save_npz_with_meta(path, arrays, head)


def load(path) -> tuple[dict, dict]:
    """(log, meta) of a saved stroke log; ValueError naming the file and the problem."""
    path = Path(path)
    arrays, meta = read_npz_with_meta(path, "stroke log")
    if not isinstance(meta, dict) or meta.get("kind") != KIND or meta.get("version") != VERSION:
        raise ValueError(f"{path}: not a {KIND} of version {VERSION}")
    n = len(arrays.get("point", ()))
    for key, tail in COLUMNS.items():
        a = arrays.get(key)
        if a is None or a.shape != (n, *tail) or a.dtype.kind not in "iufb":
            raise ValueError(f"{path}: column {key} missing or not {(n, *tail)} numbers")
    if meta.get("strokes") != n:
        raise ValueError(f"{path}: meta says {meta.get('strokes')} strokes, the columns hold {n}")
    return {k: arrays[k] for k in COLUMNS}, meta
