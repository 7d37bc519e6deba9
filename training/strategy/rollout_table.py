"""Physics stroke rollouts on disk: the expensive half of a physics stroke model, kept for reuse.

    save(path, table, meta)   -> writes an .npz (atomic): the ROLLOUT_COLUMNS arrays and a JSON meta
    load(path)                -> (table, meta), checked; ValueError naming the file and the problem
    python -m training.strategy.rollout_table --out ALL.npz A.npz B.npz ...   (the rows of A, B, ... in order)

A physics stroke model needs hundreds of rollouts of the players (about a second of
wall time each on 2 cores); training.strategy.train writes them beside the model
(``rollouts.npz``) and ``--rollouts FILE`` fits on a saved table instead of rolling
out again. The file holds plain arrays only (read with allow_pickle=False) and a
meta record: kind, version, the players and skills that made it, the seed, the
stroke count and the skill names in index order.

Version 2 adds two columns, for rally balls (training.strategy.rally_rollouts):
``source`` (LAUNCHED: the incoming ball came from the launch distribution; RALLY: it
was the other player's return) and ``next_returned`` (1 / 0: the other player did /
did not return this stroke's ball; -1: unknown or not a success). A version-1 table
(launched balls only) still loads, as launched balls with next_returned -1; save
always writes version 2.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from data_schemas.base import read_npz_with_meta, save_npz_with_meta, sha256_file
from data_schemas.skills import SKILL_REGISTRY, SkillRegistry
from training.strategy import stroke_model

KIND, VERSION = "stroke_rollouts", 2
READABLE = (1, 2)
LAUNCHED, RALLY = 0, 1      # source: where a stroke's incoming ball came from
# column -> trailing shape; pos/vel/spin/landing/speed/topspin may hold NaN (misses, failures)
SHAPES = {"pos": (3,), "vel": (3,), "spin": (3,), "skill": (), "target": (2,), "outcome": (),
          "landing": (2,), "speed": (), "topspin": ()}
SHAPES_V2 = {"source": (), "next_returned": ()}
COLUMNS = (*stroke_model.ROLLOUT_COLUMNS, *SHAPES_V2)


def with_v2_columns(table: dict) -> dict:
    """``table`` with the version-2 columns: those of a launched-only table filled in
    (source LAUNCHED, next_returned -1) where absent."""
    n = len(table["skill"])
    out = dict(table)
    out.setdefault("source", np.full(n, LAUNCHED))
    out.setdefault("next_returned", np.full(n, -1))
    return out


def concatenate(tables) -> dict:
    """One table of the rows of ``tables`` (each with or without the version-2 columns), in order."""
    tables = [with_v2_columns(t) for t in tables]
    return {k: np.concatenate([np.asarray(t[k]) for t in tables]) for k in COLUMNS}


def save(path, table: dict, meta: dict) -> Path:
    table = with_v2_columns(table)
    arrays = {k: np.asarray(table[k]) for k in COLUMNS}
    head = {"kind": KIND, "version": VERSION, "strokes": int(len(arrays["skill"])), **meta}
    return save_npz_with_meta(path, arrays, head)


def load(path, registry: SkillRegistry = SKILL_REGISTRY) -> tuple[dict, dict]:
    path = Path(path)
    arrays, meta = read_npz_with_meta(path, "rollout table")
    if not isinstance(meta, dict) or meta.get("kind") != KIND or meta.get("version") not in READABLE:
        raise ValueError(f"{path}: not a {KIND} table of version {' or '.join(map(str, READABLE))}")
    version = meta["version"]
    if meta.get("skills") != list(registry.names):
        raise ValueError(f"{path}: its skills {meta.get('skills')} are not this code's {list(registry.names)}")
    shapes = {**SHAPES, **(SHAPES_V2 if version >= 2 else {})}
    missing = [k for k in shapes if k not in arrays]
    if missing:
        raise ValueError(f"{path}: missing column(s) {', '.join(missing)}")
    n = len(arrays["skill"])
    for key, tail in shapes.items():
        a = arrays[key]
        if a.shape != (n, *tail) or a.dtype.kind not in "iuf":
            raise ValueError(f"{path}: column {key} has shape {a.shape} ({a.dtype}), expected {(n, *tail)} numbers")
    if n == 0:
        raise ValueError(f"{path}: the table has no strokes")
    skill, outcome = arrays["skill"], arrays["outcome"]
    if not (np.all(np.isfinite(arrays["target"])) and np.all((skill >= 0) & (skill < len(registry)))
            and np.all(np.isin(outcome, range(len(stroke_model.OUTCOMES))))):
        raise ValueError(f"{path}: a target is not finite, or a skill or outcome index is out of range")
    if meta.get("strokes") != n:
        raise ValueError(f"{path}: meta says {meta.get('strokes')} strokes, the columns hold {n}")
    arrays["skill"], arrays["outcome"] = skill.astype(int), outcome.astype(int)
    if version >= 2:
        source, nxt = arrays["source"], arrays["next_returned"]
        if not (np.all(np.isin(source, (LAUNCHED, RALLY))) and np.all(np.isin(nxt, (-1, 0, 1)))):
            raise ValueError(f"{path}: a source is not {LAUNCHED} (launched) or {RALLY} (rally), or a next_returned "
                             f"not -1, 0 or 1")
        if np.any((nxt >= 0) & (arrays["outcome"] != stroke_model.SUCCESS)):
            raise ValueError(f"{path}: next_returned is given for a stroke that did not land")
        arrays["source"], arrays["next_returned"] = source.astype(int), nxt.astype(int)
    arrays = {k: v for k, v in with_v2_columns(arrays).items() if k in COLUMNS}
    return arrays, meta


def merge_files(paths, out) -> dict:
    """Write ``out``: the rows of the tables at ``paths``, in order, all of the same players; its
    meta records each input's path, sha256, stroke count, producer and seed. Returns that meta."""
    loaded = [load(p) for p in paths]
    players = {m.get("players") for _, m in loaded}
    if len(players) != 1:
        raise ValueError(f"rollout tables of different players ({', '.join(sorted(map(str, players)))}): "
                         f"one stroke model is of one set of players")
    table = concatenate([t for t, _ in loaded])
    meta = {"players": players.pop(), "skills_folder": loaded[0][1].get("skills_folder"),
            "skills": loaded[0][1]["skills"], "seed": None, "produced_by": "training.strategy.rollout_table (merge)",
            "merged_from": [{"path": str(p), "sha256": sha256_file(p), "strokes": int(m["strokes"]),
                             "produced_by": m.get("produced_by"), "seed": m.get("seed"), "row": m.get("row"),
                             "strokes_of": m.get("strokes_of")} for p, (_, m) in zip(paths, loaded)]}
    save(out, table, meta)
    return {"strokes": int(len(table["skill"])), **meta}


def main(argv=None) -> int:
    import argparse

    from core.cli import InputError

    ap = argparse.ArgumentParser(prog="python -m training.strategy.rollout_table",
                                 description="Merge rollout tables of the same players into one (rows in order).")
    ap.add_argument("--out", required=True, type=Path, help="the merged table (.npz)")
    ap.add_argument("tables", nargs="+", type=Path)
    args = ap.parse_args(argv)
    if args.out.suffix != ".npz":
        raise InputError(f"--out {args.out}: must end in .npz")
    if args.out.resolve() in {p.resolve() for p in args.tables}:
        raise InputError(f"--out {args.out}: is one of the inputs")
    try:
        meta = merge_files(args.tables, args.out)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    print(f"wrote {args.out}: {meta['strokes']} strokes from {len(args.tables)} tables")
    return 0


if __name__ == "__main__":
    from core.cli import run_main

    raise SystemExit(run_main(main))
