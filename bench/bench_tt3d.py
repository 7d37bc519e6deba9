"""The 3D ball fit (pipeline.video_annotation.ball3d) on the TT3D monocular benchmark.

    python bench/bench_tt3d.py --root DIR [--views side oblique back] [--first N]
                               [--noise clean noisy] [--json OUT]
                               [--table-e E] [--table-friction MU] [--n-starts N] [--jobs 1|2]

DIR is the benchmark's ``data/evaluation`` folder (cogsys-tuebingen/tt3d; kept
outside this repository: it comes without a licence). For every view and noise
level, every track is reconstructed through the view's known camera
(``reconstruct_ball_3d``, no hit times given) and scored against its 3D truth:
the mean 3D error (m) over its samples. A track fails when the fit raises,
leaves a sample unreconstructed, or its mean error is >= FAIL_M; a failed
track scores its error if it has one (else infinity) in the medians. Printed
per view and noise level, over all tracks and over the first 30 (the
benchmark's own figure): the median of the per-track mean errors, the 90th
percentile, failures, the median per-point sigma (the fit's own one-sigma
estimate; in2s: the share of points within twice it), and the CPU seconds
per track (process time: the machine may be shared; with --jobs 2, the fit's
stretches shared with a forked child, ``ball3d.parallel``, whose CPU is not
in that figure: the same errors, for checking that path).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("TT_PROGRESS", "0")

import numpy as np  # noqa: E402

from pipeline.video_annotation import tt3d  # noqa: E402
from pipeline.video_annotation.ball3d import multistart  # noqa: E402
from pipeline.video_annotation.ball3d.reconstruct import reconstruct_ball_3d  # noqa: E402
from pipeline.video_annotation.ball3d.track import TrackError  # noqa: E402
from world.ball import BallParams  # noqa: E402

FAIL_M = 1.0
FIRST = 30          # the benchmark's figures are over its first 30 trajectories


def score_track(camera, track, params: BallParams, jobs: int = 1) -> dict:
    start = time.process_time()
    try:
        traj = reconstruct_ball_3d(camera, track.times, track.uv, params=params, jobs=jobs)
    except TrackError as exc:
        return {"name": track.name, "error_m": math.inf, "failed": True, "why": str(exc),
                "seconds": time.process_time() - start}
    seconds = time.process_time() - start
    err = np.linalg.norm(traj.pos - track.truth, axis=1)
    done = np.isfinite(err)
    mean = float(err[done].mean()) if done.any() else math.inf
    sigma = np.linalg.norm(traj.sigma[done], axis=1) if done.any() else np.array([math.nan])
    failed = (not done.all()) or mean >= FAIL_M
    return {"name": track.name, "error_m": mean, "failed": bool(failed), "n": int(len(err)),
            "unreconstructed": int((~done).sum()), "segments": len(traj.segments),
            "sigma_m": float(np.median(sigma)), "seconds": seconds,
            # share of points whose error is within 2 sigma (3D: the norm of the per-axis sigmas)
            "within_2sigma": float(np.mean(err[done] <= 2 * sigma)) if done.any() else math.nan}


def summary(rows: list[dict]) -> dict:
    err = np.array([r["error_m"] for r in rows])
    return {"tracks": len(rows), "median_cm": 100 * float(np.median(err)),
            "p90_cm": 100 * float(np.percentile(err, 90)), "failures": int(sum(r["failed"] for r in rows)),
            "sigma_cm": 100 * float(np.nanmedian([r.get("sigma_m", math.nan) for r in rows])),
            "within_2sigma": float(np.nanmedian([r.get("within_2sigma", math.nan) for r in rows])),
            "s_per_track": float(np.mean([r["seconds"] for r in rows])),
            "s_max": float(np.max([r["seconds"] for r in rows]))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", required=True, type=Path, help="the benchmark's data/evaluation folder")
    ap.add_argument("--views", nargs="+", default=list(tt3d.VIEWS), choices=tt3d.VIEWS)
    ap.add_argument("--noise", nargs="+", default=["clean", "noisy"], choices=["clean", "noisy"])
    ap.add_argument("--first", type=int, default=None, help="only the first N tracks per view")
    ap.add_argument("--table-e", type=float, default=None, help="table restitution (default the model's)")
    ap.add_argument("--table-friction", type=float, default=None, help="table friction (default the model's)")
    ap.add_argument("--n-starts", type=int, default=multistart.N_STARTS,
                    help="grid starts scouted per family (multistart.N_STARTS; default the module's)")
    ap.add_argument("--json", type=Path, help="write every track's score here")
    ap.add_argument("--jobs", type=int, default=1, choices=(1, 2), help="the fit's processes (reconstruct_ball_3d)")
    ap.add_argument("--verbose", action="store_true", help="the fit's warnings too")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.verbose else logging.ERROR, format="%(name)s: %(message)s")
    try:
        cases = {(v, n): (tt3d.read_camera(args.root / f"{v}.yaml"),
                          [tt3d.read_track(p) for p in tt3d.track_paths(args.root, v, n == "noisy")][:args.first])
                 for v in args.views for n in args.noise}
    except tt3d.TT3DError as exc:
        print(f"bench_tt3d: {exc}", file=sys.stderr)
        return 2
    multistart.N_STARTS = args.n_starts
    print(f"multistart: {args.n_starts} grid starts scouted per family")
    params = BallParams(table_restitution=args.table_e)
    if args.table_friction is not None:
        params = dataclasses.replace(params, table_friction=args.table_friction)
    out = {}
    print(f"{'view':8s} {'noise':6s} {'set':5s} {'tracks':>6s} {'median':>8s} {'p90':>8s} {'fail':>5s} "
          f"{'sigma':>7s} {'in2s':>5s} {'s/track':>8s} {'s max':>6s}")
    for (view, noise), (camera, tracks) in cases.items():
        rows = [score_track(camera, tr, params, args.jobs) for tr in tracks]
        out[f"{view}/{noise}"] = rows
        for label, subset in (("all", rows), (f"{FIRST}", rows[:FIRST])):
            s = summary(subset)
            print(f"{view:8s} {noise:6s} {label:5s} {s['tracks']:6d} {s['median_cm']:6.1f}cm {s['p90_cm']:6.1f}cm "
                  f"{s['failures']:5d} {s['sigma_cm']:5.1f}cm {s['within_2sigma']:5.2f} {s['s_per_track']:8.3f} "
                  f"{s['s_max']:6.2f}", flush=True)
    if args.json:
        tmp = args.json.with_suffix(".tmp")
        tmp.write_text(json.dumps({"schema_version": 1, "source": "bench/bench_tt3d.py", "root": str(args.root),
                                   "ball_params": params.as_dict(),
                                   "tracks": out}, indent=1, default=float))
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
