"""Benchmark of the mocap ingest and segment stages: frames per second and peak memory.

    python bench/bench_mocap.py [--minutes 10] [--rounds 3] [--keep DIR]

Inputs, generated first with pipeline.fixtures (not timed):

* sample: the built-in sample set (3 clips x 10 strokes, 120 Hz, BVH + C3D with
  occlusion gaps), as ``make fixtures`` writes it;
* long: a synthetic capture of about ``--minutes`` minutes (default 10) at 120 Hz,
  BVH + C3D, 2 mm marker noise and gaps, written as four clips of a quarter of the
  length each: a C3D parameter dimension is one byte, so one file holds at most 255
  events (85 strokes of start/contact/end) and the fixture writer's larger files
  do not read back; the header's frame count also stops at 65535 (9.1 min at 120 Hz).

How it is measured. Every (stage, input, format) is run in a fresh Python process
(so one measurement's memory does not hide in another's), ``--rounds`` times; the
best round's wall time is kept (a shared machine only ever slows a round down).

* ingest: ``read_capture`` + ``mocap_clip.save`` of each file (parse, FK or gap
  filling, quaternions, npz compression and hashing included);
* segment: ``mocap_clip.load`` + ``segment_clip`` + the segments artifact save
  (signals, detection, classification, labels from C3D events); no plots.

frames/s = frames processed / wall time of the stage. Peak memory: the process's
peak resident set (VmHWM, so ezc3d's C++ buffers count too) minus its resident
set right before the stage (interpreter and imports, printed once). No tracemalloc:
it slows the BVH text parsing (millions of small strings) several times over.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _status_mb(key: str) -> float:
    """VmRSS (now) or VmHWM (peak) of this process from /proc/self/status, MB.

    VmHWM, not ru_maxrss: ru_maxrss survives exec, so a child would report the
    parent's peak (the fixture generator's).
    """
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _one(stage: str, files: list[str], out: str) -> dict:
    """Run one stage on some files in this process; returns frames, seconds, memory."""
    from data_schemas import mocap_clip, segments
    from pipeline.mocap.ingest import artifact_path, read_capture
    from pipeline.mocap.segment import segment_clip, segments_meta

    before = _status_mb("VmRSS")
    frames = 0
    t0 = time.perf_counter()
    for f in files:
        if stage == "ingest":
            clip = read_capture(f)
            mocap_clip.save(artifact_path(out, f), clip.meta, clip.arrays, inputs=[f])
            frames += clip.meta["n_frames"]
        else:
            art = mocap_clip.load(f)
            strokes = segment_clip(art.meta, art.arrays)
            segments.save(Path(out) / Path(f).name, segments_meta(art.meta, strokes, Path(f)), inputs=[f])
            frames += art.meta["n_frames"]
    seconds = time.perf_counter() - t0
    peak = _status_mb("VmHWM")
    return {"frames": frames, "seconds": seconds, "rss_peak_over_base_mb": max(0.0, peak - before),
            "base_rss_mb": before}


def _measure(stage: str, files: list[Path], out: Path, rounds: int) -> dict:
    best = None
    for _ in range(rounds):
        cmd = [sys.executable, __file__, "--one", stage, "--out", str(out), *map(str, files)]
        res = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=ROOT).stdout)
        if best is None or res["seconds"] < best["seconds"]:
            best = res
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the long capture (default 10)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--keep", default=None, help="generate into this folder and keep it")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=None, help=argparse.SUPPRESS)
    ap.add_argument("files", nargs="*", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        print(json.dumps(_one(args.one, args.files, args.out)))
        return 0

    from pipeline.fixtures.mocap import generate_mocap_fixtures

    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_mocap_"))
    sample, long_ = work / "sample", work / "long"
    t0 = time.perf_counter()
    if not (sample / "mocap_manifest.json").is_file():
        generate_mocap_fixtures(sample, seed=0)
    # a stroke cycle (footwork, settle, stroke) is about 3.25 s of capture
    n_strokes = max(20, int(round(args.minutes * 60 / 3.2)))
    if not (long_ / "long_manifest.json").is_file():
        generate_mocap_fixtures(long_, seed=1, n_clips=4, strokes_per_clip=n_strokes // 4, noise_mm=2.0,
                                prefix="long")
    duration = sum(json.loads((long_ / f"long_{i:02d}.truth.json").read_text())["duration"] for i in range(4))
    print(f"inputs generated in {time.perf_counter() - t0:.0f} s: sample (3 clips x 10 strokes), "
          f"long (4 clips, {n_strokes // 4 * 4} strokes, {duration / 60:.1f} min at 120 Hz) under {work}")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}; best of {args.rounds} rounds, fresh process each\n")
    print(f"{'stage':<8}{'input':<8}{'format':<7}{'frames':>9}{'seconds':>9}{'frames/s':>11}"
          f"{'peak RSS MB':>13}")
    results = []
    for name, folder in (("sample", sample), ("long", long_)):
        for fmt in ("bvh", "c3d"):
            files = sorted(folder.glob(f"*.{fmt}"))
            clips = work / "clips" / name
            seg_out = work / "segments" / name
            clips.mkdir(parents=True, exist_ok=True)
            seg_out.mkdir(parents=True, exist_ok=True)
            ing = _measure("ingest", files, clips, args.rounds)
            seg = _measure("segment", sorted(clips.glob(f"*.{fmt}.json")), seg_out, args.rounds)
            for stage, r in (("ingest", ing), ("segment", seg)):
                results.append({"stage": stage, "input": name, "format": fmt, **r})
                print(f"{stage:<8}{name:<8}{fmt:<7}{r['frames']:>9}{r['seconds']:>9.2f}"
                      f"{r['frames'] / r['seconds']:>11.0f}{r['rss_peak_over_base_mb']:>13.0f}")
    base = min(r["base_rss_mb"] for r in results)
    print(f"\npeak RSS MB = the stage's process peak minus its resident set before the stage "
          f"(about {base:.0f} MB of interpreter and imports)")
    rates = {fmt: sum(130000 / (r["frames"] / r["seconds"]) for r in results
                      if r["input"] == "long" and r["format"] == fmt) for fmt in ("bvh", "c3d")}
    print("the paper's 18 minutes at 120 Hz are about 130k frames; at the long capture's rates "
          f"ingest + segment of that takes about {rates['bvh']:.0f} s (BVH) or {rates['c3d']:.0f} s (C3D)")
    (work / "bench_mocap.json").write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
