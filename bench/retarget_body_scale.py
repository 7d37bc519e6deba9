"""The error against the capture under each body scale (RetargetConfig.body_scale).

    python bench/retarget_body_scale.py --segments DATA/segments [--scales legs,chains,height,segments,rest]
                                        [--sweep 0.96,1.0,1.04 --clips a,b]

Reads the clips and segment lists `make segment` wrote (DATA/segments, its clips/), and
retargets each clip as `make retarget WHOLE=no-strokes` does (its strokes, or the whole
clip when it has none), once per scale. Printed per clip and scale: the uniform scale as a
multiple of the legs' one ("chains": 1, its root path is the legs', each segment has its
own), the mean error against the capture scaled by that same scale (what the stage
reports), against the leg-scaled capture (the default's measure, for
comparison), frames the speed cap slowed, frames at the acceleration bound, foot skating
(cm per frame in contact), the highest planted source foot above the sim floor and the
deepest foot corner below it. ``--sweep``: the same for fixed multiples of the leg scale
on ``--clips`` (an oracle: the best any uniform scale can do there).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pipeline.mocap.retarget import targets  # noqa: E402
from pipeline.mocap.retarget.cli import _read_artifacts, _segments_for, _whole_segment  # noqa: E402
from pipeline.mocap.retarget.clip import retarget_clip  # noqa: E402
from pipeline.mocap.retarget.config import RetargetConfig, RetargetError  # noqa: E402
from pipeline.mocap.retarget.quality import clip_report  # noqa: E402
from pipeline.mocap.retarget.sim_humanoid import SimHumanoid  # noqa: E402

_HEAD = f"{'clip':<22} {'scale':<10} {'x legs':>6} {'capture':>7} {'vs legs':>7} {'capped':>6} {'acc':>5} " \
        f"{'skate':>6} {'float':>5} {'pen':>5}"


def _row(name: str, label: str, motions, tg, src) -> str:
    r = clip_report(motions, tg, src, 1.0)
    frames = sum(m.quality["n_frames"] for m in motions)
    legs = sum(m.quality["mean_capture_error_legs_cm"] * m.quality["n_frames"] for m in motions) / frames
    floats = max(m.quality["max_contact_float_cm"] for m in motions)
    return (f"{name[:22]:<22} {label:<10} {tg.scale['body'] / tg.scale['leg']:>6.3f} {r['mean_capture_error_cm']:>7.2f} "
            f"{legs:>7.2f} {r['speed_capped_frames']:>6d} {r['acc_at_bound_frames']:>5d} "
            f"{r['foot_skating_cm_per_frame']:>6.3f} {floats:>5.1f} {r['max_floor_penetration_cm']:>5.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--segments", type=Path, required=True, help="a `make segment` output folder")
    ap.add_argument("--scales", default="legs,chains,height,segments,rest")
    ap.add_argument("--sweep", default="", help="multiples of the leg scale to try on --clips")
    ap.add_argument("--clips", default="", help="clip names for --sweep (comma-separated)")
    args = ap.parse_args()
    sim = SimHumanoid()
    clips, errors = _read_artifacts(args.segments / "clips", "mocap_clip")
    segs, seg_errors = _read_artifacts(args.segments, "segments")
    for line in errors + seg_errors:
        print("skipped:", line)
    t0 = time.perf_counter()
    print(_HEAD)
    plans = []
    for clip in sorted(clips, key=lambda c: c.meta["clip"]):
        seg_art = _segments_for(clip, segs)
        strokes = seg_art.meta["segments"] if seg_art is not None else []
        plans.append((clip, strokes or [_whole_segment(clip)]))
    for clip, seg_list in plans:
        for how in args.scales.split(","):
            try:
                motions, tg, src = retarget_clip(clip, seg_list, RetargetConfig(body_scale=how), sim=sim)
            except RetargetError as exc:
                print(f"{clip.meta['clip'][:22]:<22} {how:<10} refused: {str(exc)[:80]}")
                break
            print(_row(clip.meta["clip"], how, motions, tg, src), flush=True)
    if args.sweep:
        wanted = set(args.clips.split(",")) if args.clips else None
        chosen = targets.body_scale
        try:
            for clip, seg_list in plans:
                if wanted is not None and clip.meta["clip"] not in wanted:
                    continue
                for k in (float(x) for x in args.sweep.split(",")):
                    targets.body_scale = lambda src, p, sim, how, s_leg, s_height, k=k: k * s_leg
                    motions, tg, src = retarget_clip(clip, seg_list, RetargetConfig(body_scale="sweep"), sim=sim)
                    print(_row(clip.meta["clip"], f"{k:.2f}xlegs", motions, tg, src), flush=True)
        finally:
            targets.body_scale = chosen
    print(f"capture: the mean distance (cm) of the mapped bodies from the capture scaled by that row's scale; "
          f"vs legs: from the leg-scaled capture; {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
