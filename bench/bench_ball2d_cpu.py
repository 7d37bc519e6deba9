"""The 2D ball stage's CPU on a real clip, this tree against another checkout, paired.

    python bench/bench_ball2d_cpu.py --video /work/data/tt3d/videos/test_01.mp4 \
        --cameras ANNOTATE_OUT [--baseline OTHER_TREE] [--repeat 3]

Decodes the clip once into memory (the raw limit printed beside: that decode's
frames/s), then runs ``ball2d.BallTracker`` over the frames as annotate's
ball pass does (each frame gated by its camera from ANNOTATE_OUT's
shot*_cameras.csv; one tracker over the whole clip, as annotate's for a clip
of one shot: test_01 and test_02 are), --repeat times, this tree and the --baseline tree's tracker
alternately in the same process (the machine is shared: of each tree's runs
the least CPU is reported, the others only add). CPU: the process's
(time.process_time) round the tracking alone, per frame; the two trees'
detections (every frame's detected and bridged points, the recovered and
retracted ones) must be the same, and it says so. A clip that is absent: one
line, exit 0 (the clips are not in the repository).
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core.cli import InputError, run_main  # noqa: E402

PROJECT = ("pipeline", "core", "world", "data_schemas", "training")


def _load(tree: Path):
    """(BallTracker, read_cameras_csv, open_video) of the project at ``tree``,
    imported on their own (the modules of the trees kept apart)."""
    saved = {k: m for k, m in sys.modules.items() if k.split(".")[0] in PROJECT}
    for k in saved:
        del sys.modules[k]
    sys.path.insert(0, str(tree))
    try:
        tracker = importlib.import_module("pipeline.video_annotation.ball2d.tracker")
        camera = importlib.import_module("pipeline.video_annotation.camera")
        video_io = importlib.import_module("pipeline.video_annotation.video_io")
        if not Path(tracker.__file__).resolve().is_relative_to(tree.resolve()):
            raise InputError(f"{tree}: its tracker did not load from it ({tracker.__file__})")
        return tracker.BallTracker, camera.read_cameras_csv, video_io.open_video
    finally:
        sys.path.remove(str(tree))
        for k in [k for k in sys.modules if k.split(".")[0] in PROJECT]:
            del sys.modules[k]
        sys.modules.update(saved)


def _shots(cameras_dir: Path, stem: str):
    """The shot*_cameras.csv files of the clip's annotate output."""
    folder = cameras_dir / stem
    paths = sorted(folder.glob("shot*_cameras.csv"))
    if not paths:
        raise InputError(f"{folder}: no shot*_cameras.csv (an annotate output of {stem})")
    return paths


def _track(tracker_cls, read_cameras, paths, frames, width, height, fps):
    """CPU s of tracking ``frames`` (one tracker; each frame gated by its camera), and what it reported."""
    cameras = {}
    for path in paths:
        cameras.update(read_cameras(path, width, height))
    out = []
    tracker = tracker_cls(width, height, fps)
    cpu0 = time.process_time()
    for image, t, index in frames:
        det = tracker.update(image, t, index, camera=cameras.get(index))
        out.append((index, None if det is None else (det.kind, det.u, det.v),
                    [(d.index, d.kind, d.u, d.v) for d in tracker.recovered], list(tracker.retracted)))
    return time.process_time() - cpu0, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--video", type=Path, required=True)
    ap.add_argument("--cameras", type=Path, required=True, help="an annotate output folder of the clip")
    ap.add_argument("--baseline", type=Path, default=None, help="another checkout of the project to compare with")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    if args.repeat < 1:
        raise InputError(f"--repeat must be at least 1, got {args.repeat}")
    if not args.video.is_file():
        print(f"{args.video}: absent (the real clips are not in the repository); nothing measured")
        return 0
    if args.baseline is not None and not (args.baseline / "pipeline" / "video_annotation").is_dir():
        raise InputError(f"{args.baseline}: not a checkout of this project (no pipeline/video_annotation)")
    trees = [("this tree", ROOT)] + ([("baseline", args.baseline)] if args.baseline else [])
    loaded = {name: _load(tree) for name, tree in trees}
    paths = _shots(args.cameras, args.video.stem)
    video = loaded["this tree"][2](args.video)
    start, cpu0 = time.perf_counter(), time.process_time()
    frames = [(f.image, f.time, f.index) for f in video]      # decoded and converted once, kept in memory
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu0
    n = len(frames)
    print(f"clip {args.video.name}: {video.width}x{video.height}, {n} frames; raw limit: decode alone "
          f"{n / wall:.1f} frames/s wall, {cpu / n * 1e3:.1f} ms CPU a frame (video_io, pictures to BGR)")
    with open("/proc/loadavg") as fh:
        print(f"load average before: {' '.join(fh.read().split()[:3])} (on {_cores()} cores)")
    cpus = {name: [] for name, _ in trees}
    reports = {}
    for _ in range(args.repeat):
        for name, _tree in trees:                             # alternately: the load drifts alike for both
            tracker_cls, read_cameras, _ = loaded[name]
            spent, out = _track(tracker_cls, read_cameras, paths, frames, video.width, video.height, video.fps)
            cpus[name].append(spent)
            reports.setdefault(name, out)
            if out != reports[name]:
                raise InputError(f"{name}: two runs over the same frames reported differently")
    with open("/proc/loadavg") as fh:
        print(f"load average after: {' '.join(fh.read().split()[:3])}")
    print(f"2D ball tracker (BallTracker.update over the decoded frames, cameras of {args.cameras}), "
          f"CPU s per run (process time), least of {args.repeat}:")
    for name, tree in trees:
        least = min(cpus[name])
        print(f"  {name:9s} {least:6.2f} s  {least / n * 1e3:5.1f} ms a frame  (runs: "
              f"{', '.join(f'{c:.2f}' for c in cpus[name])}; {tree})")
    if args.baseline:
        same = reports["this tree"] == reports["baseline"]
        ratio = min(cpus["this tree"]) / min(cpus["baseline"])
        print(f"this tree / baseline: {ratio:.3f} of the CPU; detections "
              f"{'the same in every frame' if same else 'DIFFERENT'}")
        return 0 if same else 1
    return 0


def _cores() -> int:
    import os
    return len(os.sched_getaffinity(0))


if __name__ == "__main__":
    sys.exit(run_main(main))
