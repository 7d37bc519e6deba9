"""The shipped solve's error against the capture beside its floor (capture_floor.CaptureFloor).

    python bench/retarget_capture_floor.py --segments DATA/segments [--clips a,b] [--every 1] [--solve capture]
                                           [--sweep 0.96,1.0,1.04 --sweep-clips a,b]

Reads the clips and segment lists `make segment` wrote (DATA/segments, its clips/) and
retargets each clip as `make retarget WHOLE=no-strokes` does (its strokes, or the whole
clip when it has none; the default settings, or ``--solve``'s). Printed per clip: the mean error against the
(leg-scaled) capture of the shipped solve (what the stage reports), the floor (each frame
solved for that measure itself, from the shipped pose and from the previous frame's floor
pose, the nearer kept: the root free, every joint within its limits, no foot below the
floor; ``--starts N``: N more starts per frame, the shipped pose perturbed, seeded by
``--seed``), the gap between them, the floor per body on the worst bodies, and the seconds the
floor took. ``--every N``: the floor on every Nth frame only (the shipped figure on the same
frames beside it). ``--sweep``: the same for uniform scales, as multiples of the legs', on
``--sweep-clips``: the capture scaled about the same anchor with its floor kept at the sim's
(the feet on the floor), the shipped solve run on it and the floor solved under it; the
smallest floor over the sweep is what any single scale can give.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pipeline.mocap.retarget import targets  # noqa: E402
from pipeline.mocap.retarget.capture_floor import CaptureFloor, motion_qpos  # noqa: E402
from pipeline.mocap.retarget.cli import _read_artifacts, _segments_for, _whole_segment  # noqa: E402
from pipeline.mocap.retarget.clip import retarget_clip  # noqa: E402
from pipeline.mocap.retarget.config import SOLVES, RetargetConfig, RetargetError  # noqa: E402
from pipeline.mocap.retarget.maps import KEY_BODIES  # noqa: E402
from pipeline.mocap.retarget.sim_humanoid import SimHumanoid  # noqa: E402
from world import humanoid  # noqa: E402

_HEAD = f"{'clip':<22} {'scale':>6} {'frames':>6} {'shipped':>7} {'floor':>6} {'gap':>5} {'s':>5}  floor per body (worst, cm)"


def _measure(floor: CaptureFloor, sim: SimHumanoid, motions, tg, every: int, starts: int = 0, seed: int = 0):
    """Shipped and floor distances (frames, 15) over every ``every``-th frame of the motions;
    ``starts``: that many more starts per frame (the shipped pose, every joint moved by up to
    0.5 rad, the root by -8..+2 cm in height, seeded), the nearest pose kept."""
    rng = np.random.default_rng(seed)
    adr = sim.index.qpos_adr
    shipped, best = [], []
    for m in motions:
        frames = np.arange(m.segment["start_frame"], m.segment["end_frame"] + 1)[::every]
        local = (frames - m.segment["start_frame"])
        q = motion_qpos(sim, m.source)[local]
        order = [humanoid.BODY_NAMES.index(b) for b in KEY_BODIES]
        shipped.append(np.linalg.norm(m.source["body_pos"][local][:, order] - tg.raw[frames], axis=-1))
        found = floor.solve(tg.raw[frames], q, chain=every == 1)[1]
        for i in range(len(frames) if starts else 0):
            for _ in range(starts):
                start = q[i].copy()
                start[adr] += rng.uniform(-0.5, 0.5, len(adr))
                start[2] += rng.uniform(-0.08, 0.02)
                dist = floor.solve_frame(tg.raw[frames[i]], start)[1]
                if dist.mean() < found[i].mean():
                    found[i] = dist
        best.append(found)
    return np.concatenate(shipped), np.concatenate(best)


def _row(name, label, shipped, best, seconds) -> str:
    per_body = best.mean(axis=0) * 100
    worst = np.argsort(per_body)[::-1][:4]
    bodies = ", ".join(f"{KEY_BODIES[i]} {per_body[i]:.1f}" for i in worst)
    return (f"{name[:22]:<22} {label:>6} {len(best):>6d} {shipped.mean() * 100:>7.2f} {best.mean() * 100:>6.2f} "
            f"{(shipped.mean() - best.mean()) * 100:>5.2f} {seconds:>5.0f}  {bodies}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--segments", type=Path, required=True, help="a `make segment` output folder")
    ap.add_argument("--clips", default="", help="only these clips (comma-separated; default all)")
    ap.add_argument("--every", type=int, default=1, help="the floor on every Nth frame")
    ap.add_argument("--iterations", type=int, default=40, help="floor solve steps per frame")
    ap.add_argument("--starts", type=int, default=0, help="more starts per frame: the shipped pose perturbed")
    ap.add_argument("--seed", type=int, default=0, help="seed of --starts' perturbations")
    ap.add_argument("--solve", choices=sorted(SOLVES), default="default", help="the shipped solve's weights")
    ap.add_argument("--sweep", default="", help="multiples of the leg scale to try on --sweep-clips")
    ap.add_argument("--sweep-clips", default="", help="clip names for --sweep (comma-separated)")
    args = ap.parse_args()
    sim = SimHumanoid()
    floor = CaptureFloor(sim, iterations=args.iterations)
    clips, errors = _read_artifacts(args.segments / "clips", "mocap_clip")
    segs, seg_errors = _read_artifacts(args.segments, "segments")
    for line in errors + seg_errors:
        print("skipped:", line)
    plans = []
    for clip in sorted(clips, key=lambda c: c.meta["clip"]):
        seg_art = _segments_for(clip, segs)
        strokes = seg_art.meta["segments"] if seg_art is not None else []
        plans.append((clip, strokes or [_whole_segment(clip)]))
    wanted = set(args.clips.split(",")) if args.clips else None
    print(_HEAD)
    t_all = time.perf_counter()
    total = {"shipped": [], "floor": []}
    for clip, seg_list in plans:
        if wanted is not None and clip.meta["clip"] not in wanted:
            continue
        try:
            motions, tg, _ = retarget_clip(clip, seg_list, RetargetConfig.for_solve(args.solve), sim=sim)
        except RetargetError as exc:
            print(f"{clip.meta['clip'][:22]:<22} refused: {str(exc)[:80]}")
            continue
        t0 = time.perf_counter()
        shipped, best = _measure(floor, sim, motions, tg, args.every, args.starts, args.seed)
        total["shipped"].append(shipped.mean())
        total["floor"].append(best.mean())
        print(_row(clip.meta["clip"], "legs", shipped, best, time.perf_counter() - t0), flush=True)
    if total["floor"]:
        print(f"mean over the clips: shipped {np.mean(total['shipped']) * 100:.2f} cm, "
              f"floor {np.mean(total['floor']) * 100:.2f} cm")
    if args.sweep:
        sweep_clips = set(args.sweep_clips.split(",")) if args.sweep_clips else None
        chosen = targets.body_scale
        try:
            for clip, seg_list in plans:
                if sweep_clips is not None and clip.meta["clip"] not in sweep_clips:
                    continue
                for k in (float(x) for x in args.sweep.split(",")):
                    targets.body_scale = lambda src, p, sim, how, s_leg, s_height, k=k: k * s_leg
                    motions, tg, _ = retarget_clip(clip, seg_list, RetargetConfig.for_solve(args.solve, body_scale="sweep"),
                                                   sim=sim)
                    t0 = time.perf_counter()
                    shipped, best = _measure(floor, sim, motions, tg, args.every, args.starts, args.seed)
                    print(_row(clip.meta["clip"], f"{k:.2f}x", shipped, best, time.perf_counter() - t0), flush=True)
        finally:
            targets.body_scale = chosen
    print(f"shipped / floor: mean distance (cm) of the mapped bodies from the scaled capture, the shipped "
          f"solve's and the per-frame optimum's; {time.perf_counter() - t_all:.0f} s")


if __name__ == "__main__":
    main()
