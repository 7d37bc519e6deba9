"""The video stage on a real clip, scored against its hand labels.

    python bench/bench_video_labels.py --video /work/data/tt3d/videos/test_01.mp4 \
        --labels pipeline/video_annotation/labels/test_01.json [--annotate-out DIR] [--json OUT]

Runs annotate on the clip (into --annotate-out, else a temporary folder; an
existing annotate output for the clip there is scored as it is, without a
rerun, unless --rerun) and prints, with how each was measured:
- the raw limit: the clip's decode rate alone (frames/s, one pass of
  video_io), beside annotate's own rate (the clip's frames over annotate's
  wall time; both on this machine in this run), annotate's CPU seconds (its
  process, all threads, and the ball scan worker's with --jobs 2), the load
  average before and after;
- annotate by stage (StageClock): exclusive wall and CPU seconds and frames/s
  of decode, shots, table, ball 2D, 3D fit, events, players, strokes and
  writing (annotate's stage functions and the reader's frame generator
  wrapped; a stage's time less the stages it calls), and the resident memory
  sampled every 20 ms over the run (peak; at 0/25/50/75/100 % of it: flat
  when nothing grows with the clip);
- table: the share of the main-view frames with a camera (shot*_cameras.csv
  over the frames of the shots summary.json calls main), and the reprojection
  error at the labelled corners and net posts (video_labels.score_tables);
- ball: precision and recall at 5 px on the labelled frames from the
  detected (not bridged) points of shot*_track.csv (video_labels.score_ball);
- strokes with their hit frames and demonstrations with a landing point
  (summary.json, review.csv).
With --ball-only: the 2D ball tracker alone (ball2d.BallTracker over the
decoded clip, one tracker for the whole clip, as ``python -m
pipeline.video_annotation.ball2d`` runs it; with --cameras DIR, each frame's
camera from an annotate output gates it as annotate does, and its ``finish``
withdraws the points no 3D flight explains, as annotate's), its frames/s (wall
and CPU), its precision and recall, and the candidate recall (labelled visible
balls with a candidate within 5 px), instead of annotate.
With --table-only [--repeat N]: the table pass alone (``calibrate_shot`` over
the main shots as annotate runs it), its CPU seconds less the decoder's, the
least of N runs, how often each part of the search ran (full colour
clusterings, cheap updates, fresh calibrations), and its cameras scored.
A clip that is absent: one line, exit 0 (the clips are not in the repository).
"""
from __future__ import annotations

import argparse
import csv
import functools
import inspect
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.cli import InputError, run_main  # noqa: E402
from pipeline.video_annotation import video_labels  # noqa: E402
from pipeline.video_annotation.camera import read_cameras_csv  # noqa: E402
from pipeline.video_annotation.video_io import open_video  # noqa: E402


class StageClock:
    """Exclusive wall and CPU seconds per annotate stage (a stage's time less
    the time of the stages it calls: the decode inside a pass is the decode's),
    measured by wrapping annotate's stage functions and the video reader's
    frame generator; and the process's resident memory, sampled every
    RSS_EVERY_S s on a thread (``rss``: (seconds since start, bytes))."""

    RSS_EVERY_S = 0.02

    def __init__(self):
        self.wall, self.cpu, self.calls = {}, {}, {}
        self._stack = []            # [name, wall0, cpu0, child wall, child cpu]
        self.rss: list[tuple[float, int]] = []
        self._stop = None

    def enter(self, name):
        self._stack.append([name, time.perf_counter(), time.process_time(), 0.0, 0.0])

    def leave(self):
        name, w0, c0, cw, cc = self._stack.pop()
        w, c = time.perf_counter() - w0, time.process_time() - c0
        self.wall[name] = self.wall.get(name, 0.0) + w - cw
        self.cpu[name] = self.cpu.get(name, 0.0) + c - cc
        self.calls[name] = self.calls.get(name, 0) + 1
        if self._stack:
            self._stack[-1][3] += w
            self._stack[-1][4] += c

    def wrap(self, name, fn):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            self.enter(name)
            try:
                return fn(*args, **kwargs)
            finally:
                self.leave()
        return timed

    def wrap_frames(self, name, gen_fn):
        """A generator function whose every step (a frame's decode) is timed as ``name``."""
        clock = self

        def timed(*args, **kwargs):
            gen = gen_fn(*args, **kwargs)
            while True:
                clock.enter(name)
                try:
                    item = next(gen)
                except StopIteration:
                    return
                finally:
                    clock.leave()
                yield item
        return timed

    def start_rss(self):
        import threading
        page = os.sysconf("SC_PAGE_SIZE")
        t0 = time.perf_counter()
        self._stop = threading.Event()

        def sample():
            while not self._stop.is_set():
                with open("/proc/self/statm") as fh:
                    self.rss.append((time.perf_counter() - t0, int(fh.read().split()[1]) * page))
                self._stop.wait(self.RSS_EVERY_S)
        self._thread = threading.Thread(target=sample, daemon=True)
        self._thread.start()

    def stop_rss(self):
        if self._stop is not None:
            self._stop.set()
            self._thread.join()


STAGES = ("decode", "shots", "table", "ball 2D", "3D fit", "events", "players", "strokes", "writing",
          "other")


def timed_annotate(video_path: Path, out: Path, n_frames: int, fps_decode: float, jobs: int = 1) -> tuple[float, float, dict]:
    """annotate.run on one clip with its stages timed (StageClock); prints the
    stage table and the memory over the run; (wall s, CPU s, figures)."""
    from pipeline.video_annotation import annotate, demonstrations, video_io
    from pipeline.video_annotation.ball2d.tracker import BallTracker
    from pipeline.video_annotation.players import PlayerFinder
    from pipeline.video_annotation.shots import ShotSplitter
    from pipeline.video_annotation.table_detect import ShotCalibrator
    clock = StageClock()
    # annotate's first pass splits the shots and calibrates them frame by frame (split_and_calibrate)
    patches = [(ShotSplitter, "push", "shots"), (ShotSplitter, "finish", "shots"),
               (ShotCalibrator, "add", "table"), (ShotCalibrator, "finish", "table"),
               (annotate, "calibrate_shot", "table"),
               (BallTracker, "update", "ball 2D"), (annotate, "reconstruct_ball_3d", "3D fit"),
               (annotate, "hits_2d", "events"), (annotate, "find_events", "events"),
               (annotate, "_players_pass", "players"), (PlayerFinder, "blobs", "players"),
               (annotate, "_strokes", "strokes"), (annotate, "atomic_write_bytes", "writing"),
               (annotate, "write_review_sheets", "writing"), (demonstrations, "save", "writing"),
               (annotate, "run", "other")]
    saved = [(owner, name, getattr(owner, name)) for owner, name, _ in patches]
    saved.append((video_io.VideoReader, "_frames", video_io.VideoReader._frames))
    for owner, name, stage in patches:
        setattr(owner, name, clock.wrap(stage, getattr(owner, name)))
    video_io.VideoReader._frames = clock.wrap_frames("decode", video_io.VideoReader._frames)
    import resource
    load0 = os.getloadavg()
    clock.start_rss()
    children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    start, cpu0 = time.perf_counter(), time.process_time()
    try:
        if "jobs" in inspect.signature(annotate.run).parameters:
            annotate.run([video_path], out, jobs=jobs)
        else:                                        # an older annotate (one process): timed the same way
            jobs = 1
            annotate.run([video_path], out)
    finally:
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu0
        children1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        worker_cpu = (children1.ru_utime + children1.ru_stime) - (children0.ru_utime + children0.ru_stime)
        clock.stop_rss()
        for owner, name, fn in saved:
            setattr(owner, name, fn)
    load1 = os.getloadavg()
    print(f"annotate (jobs {jobs}): {wall:.1f} s wall, {cpu:.1f} s CPU here + {worker_cpu:.1f} s in the ball scan "
          f"worker -> {n_frames / wall:.2f} frames/s wall, {n_frames / (cpu + worker_cpu):.2f} per CPU second "
          f"(target 25 wall; {n_frames / wall / fps_decode:.3f} of the decode rate); load average before / after "
          f"{load0[0]:.2f} / {load1[0]:.2f} on {os.cpu_count()} cores")
    print("annotate by stage (exclusive: a stage less the stages it calls; frames/s: the clip's frames over the "
          "stage's time, beside the decode alone above):")
    for stage in STAGES:
        if stage in clock.wall:
            w, c = clock.wall[stage], clock.cpu[stage]
            print(f"  {stage:8s} {w:6.2f} s wall {c:6.2f} s CPU  {n_frames / max(w, 1e-9):8.1f} frames/s wall  "
                  f"({clock.calls[stage]} calls)")
    rss = np.array([r for _, r in clock.rss], float) / 2 ** 20
    quarter = [float(rss[min(len(rss) - 1, int(q * len(rss)))]) for q in (0.0, 0.25, 0.5, 0.75)] + [float(rss[-1])]
    print(f"memory (resident, sampled every {1000 * clock.RSS_EVERY_S:.0f} ms over annotate, {len(rss)} samples): "
          f"peak {rss.max():.0f} MiB; at 0 / 25 / 50 / 75 / 100 % of the run "
          + " / ".join(f"{q:.0f}" for q in quarter) + " MiB")
    figures = {"jobs": jobs, "wall_s": wall, "cpu_s": cpu, "worker_cpu_s": worker_cpu, "load_before": load0[0], "load_after": load1[0],
               "stages": {k: {"wall_s": clock.wall[k], "cpu_s": clock.cpu[k], "calls": clock.calls[k]}
                          for k in clock.wall},
               "rss_peak_mib": float(rss.max()), "rss_quarters_mib": quarter}
    return wall, cpu, figures


def decode_rate(video) -> tuple[int, float]:
    start = time.perf_counter()
    n = sum(1 for _ in video)
    return n, n / max(time.perf_counter() - start, 1e-9)


def read_outputs(out: Path, video_path: Path, width: int, height: int) -> dict:
    """An annotate output folder's results for one video: main-view frames,
    cameras, detected ball points, strokes (InputError when it has none)."""
    summary_path = out / "summary.json"
    try:
        summary = json.loads(summary_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"{summary_path}: cannot read an annotate summary ({exc})") from None
    entry = next((v for v in summary.get("videos", []) if Path(v.get("video", "")).name == video_path.name), None)
    if entry is None:
        raise InputError(f"{summary_path}: no result for {video_path.name}")
    folder = out / (entry.get("folder") or video_path.stem)
    main_frames = sum(s["end"] - s["start"] + 1 for s in entry["shots"] if s.get("kind") == "main")
    cameras, detections = {}, {}
    for path in sorted(folder.glob("shot*_cameras.csv")):
        cameras.update(read_cameras_csv(path, width, height))
    for path in sorted(folder.glob("shot*_track.csv")):
        with open(path, newline="") as fh:
            for row in csv.DictReader(fh):
                if row.get("kind", "detected") == "detected":
                    detections[int(row["frame"])] = (float(row["u"]), float(row["v"]))
    strokes = []
    review = out / "review.csv"
    if review.is_file():
        with open(review, newline="") as fh:
            strokes = [r for r in csv.DictReader(fh) if Path(r.get("video", "")).name == video_path.name]
    return {"entry": entry, "main_frames": main_frames, "cameras": cameras, "detections": detections,
            "strokes": strokes}


def candidate_recall(labels, candidates: dict, tol: float = video_labels.BALL_TOL_PX) -> tuple[int, int]:
    """(labelled visible balls with a candidate within ``tol`` px, labelled visible balls)."""
    visible = {f: uv for f, uv in labels.ball.items() if uv is not None}
    hit = sum(any(math.hypot(u - uv[0], v - uv[1]) <= tol for u, v in candidates.get(f, ())) for f, uv in visible.items())
    return hit, len(visible)


def ball_only(args, labels, video, fps_decode) -> int:
    from pipeline.video_annotation.ball2d.tracker import BallTracker
    tracker = BallTracker(video.width, video.height, video.fps)
    cameras = {}
    if args.cameras:
        folder = args.cameras / args.video.stem
        for path in sorted(folder.glob("shot*_cameras.csv")):
            cameras.update(read_cameras_csv(path, video.width, video.height))
        if not cameras:
            raise InputError(f"{folder}: no shot*_cameras.csv (an annotate output of {args.video.name})")
    detections, candidates, n = {}, {}, 0
    start, cpu0 = time.perf_counter(), time.process_time()
    for frame in video:
        det = tracker.update(frame.image, frame.time, frame.index, camera=cameras.get(frame.index))
        if frame.index in labels.ball:
            candidates[frame.index] = [(c.u, c.v) for c in tracker.candidates]
        for k in tracker.retracted:
            detections.pop(k, None)
        for d in tracker.recovered + ([det] if det is not None else []):
            if d.kind == "detected":
                detections[d.index] = (d.u, d.v)
            else:
                detections.pop(d.index, None)
        n += 1
    for k in tracker.finish():          # as annotate: points no 3D flight explains
        detections.pop(k, None)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu0
    ball = video_labels.score_ball(labels, detections)
    hit, visible = candidate_recall(labels, candidates)
    print(f"2D ball tracker alone (decode + track{', cameras of ' + str(args.cameras) if args.cameras else ''}): "
          f"{wall:.1f} s wall, {cpu:.1f} s CPU -> {n / wall:.1f} frames/s "
          f"wall, {n / cpu:.1f} per CPU second (decode alone above); {tracker.gated_frames} frames gated by a camera")
    print(f"candidates: a candidate within {video_labels.BALL_TOL_PX:g} px of {hit} of the {visible} visible labels "
          f"(candidate recall {hit / max(visible, 1):.3f}); {np.mean([len(c) for c in candidates.values()]):.1f} "
          f"candidates per labelled frame")
    print(f"ball: {ball['visible_labels']} visible and {ball['not_visible_labels']} not-visible labels, "
          f"{len(detections)} detected points: precision {ball['precision']:.3f}, recall {ball['recall']:.3f} at "
          f"{ball['tol_px']:g} px (tp {ball['tp']}, fp {ball['fp']}, fn {ball['fn']}; targets 0.9 / 0.8)")
    if args.json:
        from data_schemas.base import atomic_write_bytes
        figures = {"clip": args.video.name, "decode_fps": fps_decode, "ball_fps_wall": n / wall,
                   "ball_fps_cpu": n / cpu, "ball": ball, "candidate_recall": hit / max(visible, 1),
                   "gated_frames": tracker.gated_frames}
        atomic_write_bytes(args.json, (json.dumps(figures, indent=1) + "\n").encode())
    return 0


def table_only(args, labels, video, fps_decode) -> int:
    """The table pass alone (``table_detect.calibrate_shot`` over each main
    shot, as annotate's pass 2 runs it), ``--repeat`` times: its CPU seconds
    less the decoder's (the time in the reader's frame generator; the
    pictures' conversion to BGR at key frames counts as the table's, as in
    annotate's stages), the least of the repeats (the machine is shared:
    the others only add), with how often each part of the search ran, and
    the cameras scored against the labels."""
    from pipeline.video_annotation import table_detect
    from pipeline.video_annotation.annotate import CALIBRATE_EVERY
    from pipeline.video_annotation.shots import detect_shots
    main_shots = [s for s in detect_shots(video, video.fps) if s.kind == "main"]
    counts: dict[str, int] = {}
    parts = {"_detect": "detections", "_contrast_search": "colour clusterings (k-means)",
             "contrast_region": "colour clusterings (k-means)", "tracked_region": "cheap updates",
             "calibrate_from_table": "fresh calibrations", "track_camera": "camera trackings"}
    for name, what in parts.items():          # counted (functions of the code under test; older code lacks some)
        if hasattr(table_detect, name):
            def counted(*a, _f=getattr(table_detect, name), _what=what, **k):
                counts[_what] = counts.get(_what, 0) + 1
                return _f(*a, **k)
            setattr(table_detect, name, counted)
    best, n = None, sum(s.end - s.start + 1 for s in main_shots)
    for _ in range(args.repeat):
        counts.clear()
        decode = [0.0]

        def timed(it):
            while True:
                c0 = time.process_time()
                f = next(it, None)
                decode[0] += time.process_time() - c0
                if f is None:
                    return
                yield f
        frames = timed(iter(video))
        cameras, keys, failures = {}, 0, 0
        start, cpu0 = time.perf_counter(), time.process_time()
        def shot_frames(shot):                 # the shot's frames from the one decode, in order
            for f in frames:
                if f.index >= shot.start:
                    yield f
                if f.index >= shot.end:
                    return
        for shot in main_shots:
            cal = table_detect.calibrate_shot(shot_frames(shot), video.fps, every=CALIBRATE_EVERY)
            cameras.update(cal.cameras)
            keys, failures = keys + len(cal.reprojection_rms_px), failures + len(cal.failures)
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu0 - decode[0]
        best = (cpu, wall, decode[0]) if best is None or cpu < best[0] else best
    tables = video_labels.score_tables(labels, cameras, n)
    print(f"table pass alone ({len(main_shots)} main shot(s), {n} frames, key frames every {CALIBRATE_EVERY}; least of "
          f"{args.repeat} runs): {best[0]:.2f} CPU s less the decoder's {best[2]:.2f} -> {1000 * best[0] / n:.1f} ms "
          f"per frame ({n / best[0]:.1f} frames per CPU second; decode alone above); {best[1]:.1f} s wall")
    print("table pass: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())) +
          f"; {keys} key frames calibrated, {failures} not")
    print(f"table: cameras in {tables['frames_with_camera']} of {n} main-view frames; reprojection at "
          f"{tables['points']} labelled keypoints: median {tables['median_px']:.2f} px, max {tables['max_px']:.2f} px, "
          f"{100 * tables['within_2px']:.0f} % within 2 px")
    if args.json:
        from data_schemas.base import atomic_write_bytes
        figures = {"clip": args.video.name, "decode_fps": fps_decode, "table_cpu_s": best[0], "table_wall_s": best[1],
                   "frames": n, "repeat": args.repeat, "counts": counts, "key_frames": keys, "failures": failures,
                   "tables": tables}
        atomic_write_bytes(args.json, (json.dumps(figures, indent=1) + "\n").encode())
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--video", type=Path, required=True)
    ap.add_argument("--labels", type=Path, required=True)
    ap.add_argument("--annotate-out", type=Path, default=None,
                    help="annotate's output folder (kept); an existing output for the clip is scored without a rerun")
    ap.add_argument("--rerun", action="store_true", help="run annotate even if --annotate-out holds its output")
    ap.add_argument("--ball-only", action="store_true", help="the 2D ball tracker alone, not annotate")
    ap.add_argument("--cameras", type=Path, default=None,
                    help="with --ball-only: an annotate output folder whose shot*_cameras.csv gate the tracker "
                         "(as annotate does)")
    ap.add_argument("--table-only", action="store_true",
                    help="the table pass alone (calibrate_shot over the main shots), its CPU less the decoder's")
    ap.add_argument("--repeat", type=int, default=3, help="with --table-only: runs, the least CPU reported")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here too")
    ap.add_argument("--jobs", type=int, default=1, choices=(1, 2),
                    help="annotate's processes (its --jobs; 2 scans the ball candidates in a worker process)")
    args = ap.parse_args(argv)
    if not args.video.is_file():
        print(f"skip: {args.video} is not here (the real clips stay outside the repository)")
        return 0
    labels = video_labels.load_labels(args.labels)
    video = open_video(args.video)
    video_labels.check_clip(labels, video)
    n_decoded, fps_decode = decode_rate(video)
    print(f"clip {args.video.name}: {video.width}x{video.height}, {video.fps:g} fps, {n_decoded} frames "
          f"(sha256 matches {args.labels.name})")
    print(f"raw limit: decode alone {fps_decode:.1f} frames/s (video_io, one pass, wall clock)")

    if args.ball_only:
        return ball_only(args, labels, video, fps_decode)
    if args.table_only:
        if args.repeat < 1:
            raise InputError(f"--repeat must be at least 1, got {args.repeat}")
        return table_only(args, labels, video, fps_decode)
    tmp = None
    out = args.annotate_out
    if out is None:
        tmp = tempfile.TemporaryDirectory(prefix="bench_video_labels_")
        out = Path(tmp.name)
    have = (out / "summary.json").is_file() and not args.rerun
    annotate_fps, timing = None, None
    if have:
        try:
            read_outputs(out, args.video, video.width, video.height)
        except InputError:
            have = False
    if not have:
        wall, cpu, timing = timed_annotate(args.video, out, n_decoded, fps_decode, args.jobs)
        annotate_fps = n_decoded / wall
    else:
        print(f"annotate: scored the existing output in {out} (no rerun, no timing)")
    res = read_outputs(out, args.video, video.width, video.height)
    tables = video_labels.score_tables(labels, res["cameras"], res["main_frames"])
    ball = video_labels.score_ball(labels, res["detections"])
    strokes = res["strokes"]
    with_land = [s for s in strokes if s.get("label_source") and s.get("skill")]
    entry = res["entry"]
    print(f"table: cameras in {tables['frames_with_camera']} of {tables['main_frames']} main-view frames "
          f"({100 * tables['calibrated_share']:.1f} %; target >= 95 %)")
    if tables["points"]:
        print(f"table: reprojection at {tables['points']} labelled keypoints on "
              f"{tables['labelled_frames'] - tables['labelled_frames_without_camera']} of {tables['labelled_frames']} "
              f"labelled frames: median {tables['median_px']:.2f} px, max {tables['max_px']:.2f} px, "
              f"{100 * tables['within_2px']:.0f} % within 2 px (target <= 2 px); "
              f"{tables['frames_scored_turned']} frame(s) scored with the table turned")
        print("table: median px by keypoint: " + ", ".join(f"{k} {v:.2f}" for k, v in
                                                         tables["median_px_by_keypoint"].items()))
    else:
        print(f"table: no labelled frame has a camera ({tables['labelled_frames']} labelled)")
    print(f"ball: {ball['visible_labels']} visible and {ball['not_visible_labels']} not-visible labels, "
          f"{len(res['detections'])} detected points in the clip: precision {ball['precision']:.3f}, "
          f"recall {ball['recall']:.3f} at {ball['tol_px']:g} px (tp {ball['tp']}, fp {ball['fp']}, "
          f"fn {ball['fn']}; targets 0.9 / 0.8)")
    print(f"strokes: {entry['strokes']} found, hit frames {[int(s['frame']) for s in strokes]}; "
          f"demonstrations with a landing point: {entry['demonstrations']} "
          f"(target: at least half the strokes); status {entry['status']} {entry.get('message') or ''}".rstrip())
    figures = {"clip": args.video.name, "decode_fps": fps_decode, "annotate_fps": annotate_fps, "timing": timing,
               "tables": tables, "ball": ball, "strokes": int(entry["strokes"]),
               "hit_frames": [int(s["frame"]) for s in strokes], "demonstrations": int(entry["demonstrations"]),
               "strokes_with_label": len(with_land)}
    if args.json:
        from data_schemas.base import atomic_write_bytes
        atomic_write_bytes(args.json, (json.dumps(figures, indent=1) + "\n").encode())
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
