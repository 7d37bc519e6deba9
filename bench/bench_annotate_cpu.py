"""annotate's CPU per frame by stage on a real clip, this tree against another checkout, paired.

    python bench/bench_annotate_cpu.py --video /work/data/tt3d/videos/test_01.mp4 \
        --baseline OTHER_TREE [--repeat 3] [--jobs 1|2] [--baseline-jobs 1|2] [--keep DIR]

Runs the whole annotate (``annotate.run`` on the one clip) --repeat times per
tree, the two trees alternately (baseline first, then this tree first, and so
on: the load of this shared machine drifts alike for both), each run in a
fresh process with only that tree on its path. In each run, before annotate,
the raw limit: one plain decode of the clip (``video_io``, no conversion to
BGR), its CPU per frame. Then annotate with its stages timed by wrapping
their functions (CPU: ``time.process_time``, the process's threads; a stage's
time less the stages it calls, so the decode inside a pass is the decode's):
decode (the reader's frame generator; also how many decodes of the clip
annotate started), shots, table, ball 2D, 3D fit, events, players, other
(the rest of ``annotate.run``: writing, strokes, the loops); with a ball scan
worker (--jobs 2) also its CPU (the worker is waited for: its rusage), the
CPU of the 3D fit's forked child (``ball3d.parallel``: its rusage, apart
from the worker's; it runs beside annotate's own share of the fit) and the
wall time annotate's tracker spent waiting on its records. Of each tree's
runs the least per stage and the least total are reported (the others only
add), in ms of CPU per frame, beside the decode alone; the critical path, the
longer of the two processes' CPU, bounds the wall time of an idle machine
with a core for each. Then, per run, the whole command as a person runs it
(``python -m pipeline.video_annotation.annotate --video V --out D --jobs J``,
Python's start-up included): its wall time and frames/s, and its CPU (its
rusage: annotate and the worker it waited for). Wall times and the peak
resident memory (``ru_maxrss``) are context on a shared machine. Then the two
trees' outputs are compared file by file: the JSON files less the fields
that name the run (the output folder, the code version), every other file
(the CSVs, the review sheets, the npz) byte for byte. Exit 1 when they differ.
A clip that is absent: one line, exit 0 (the clips are not in the repository).
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

STAGES = ("decode", "shots", "table", "ball 2D", "3D fit", "events", "players", "other")
# (module, attribute path, stage): the functions timed; a name one tree lacks is skipped
PATCHES = (("pipeline.video_annotation.annotate", "detect_shots", "shots"),
           ("pipeline.video_annotation.shots", "ShotSplitter.push", "shots"),
           ("pipeline.video_annotation.shots", "ShotSplitter.finish", "shots"),
           ("pipeline.video_annotation.annotate", "calibrate_shot", "table"),
           ("pipeline.video_annotation.table_detect", "ShotCalibrator.add", "table"),
           ("pipeline.video_annotation.table_detect", "ShotCalibrator.finish", "table"),
           ("pipeline.video_annotation.ball2d.tracker", "BallTracker.update", "ball 2D"),
           ("pipeline.video_annotation.annotate", "reconstruct_ball_3d", "3D fit"),
           ("pipeline.video_annotation.annotate", "hits_2d", "events"),
           ("pipeline.video_annotation.annotate", "find_events", "events"),
           ("pipeline.video_annotation.annotate", "_players_pass", "players"),
           ("pipeline.video_annotation.players", "PlayerFinder.blobs", "players"),
           ("pipeline.video_annotation.annotate", "run", "other"))
RUN_FIELDS = {"artifact", "code_version"}      # JSON fields that name the run, not its results


class _Clock:
    """Exclusive CPU seconds per stage (a stage less the stages it calls)."""

    def __init__(self):
        self.cpu = dict.fromkeys(STAGES, 0.0)
        self.stack: list[list] = []         # [stage, cpu at entry, children's cpu]
        self.decodes = 0

    def enter(self, stage):
        self.stack.append([stage, time.process_time(), 0.0])

    def leave(self):
        stage, c0, children = self.stack.pop()
        spent = time.process_time() - c0
        self.cpu[stage] += spent - children
        if self.stack:
            self.stack[-1][2] += spent

    def wrap(self, stage, fn):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            self.enter(stage)
            try:
                return fn(*args, **kwargs)
            finally:
                self.leave()
        return timed

    def wrap_frames(self, gen_fn):
        clock = self

        def timed(*args, **kwargs):
            gen = gen_fn(*args, **kwargs)
            count = 0
            while True:
                clock.enter("decode")
                try:
                    item = next(gen)
                except StopIteration:
                    return
                finally:
                    clock.leave()
                count += 1
                if count == 2:               # a pass over the clip (opening a video decodes one frame)
                    clock.decodes += 1
                yield item
        return timed


def child(video: Path, out: Path, jobs: int) -> dict:
    """One timed annotate run of the tree on sys.path (a fresh process)."""
    import importlib
    sys.path.insert(0, os.environ["BENCH_TREE"])
    video_io = importlib.import_module("pipeline.video_annotation.video_io")
    annotate = importlib.import_module("pipeline.video_annotation.annotate")
    if not Path(annotate.__file__).resolve().is_relative_to(Path(os.environ["BENCH_TREE"]).resolve()):
        raise SystemExit(f"annotate did not load from {os.environ['BENCH_TREE']} ({annotate.__file__})")
    reader = video_io.open_video(video)
    cpu0 = time.process_time()
    n = sum(1 for _ in reader)                       # the raw limit: decode alone, no conversion
    decode_alone = time.process_time() - cpu0
    clock = _Clock()
    for module_name, attr, stage in PATCHES:
        owner = importlib.import_module(module_name)
        *path, name = attr.split(".")
        for part in path:
            owner = getattr(owner, part, None)
        if owner is not None and hasattr(owner, name):
            setattr(owner, name, clock.wrap(stage, getattr(owner, name)))
    video_io.VideoReader._frames = clock.wrap_frames(video_io.VideoReader._frames)
    waited = [0.0]
    try:
        scan_worker = importlib.import_module("pipeline.video_annotation.ball2d.scan_worker")
        get = scan_worker.ScanFeed.get

        def timed_get(self, *args, **kwargs):        # the tracker's wait on the worker (wall)
            w0 = time.perf_counter()
            try:
                return get(self, *args, **kwargs)
            finally:
                waited[0] += time.perf_counter() - w0
        scan_worker.ScanFeed.get = timed_get
    except (ImportError, AttributeError):
        pass
    fit_child = [0.0]
    try:     # the 3D fit's forked child (--jobs 2): its CPU, apart from the worker's
        reconstruct = importlib.import_module("pipeline.video_annotation.ball3d.reconstruct")
        parallel = importlib.import_module("pipeline.video_annotation.ball3d.parallel")
        solve_stretches = reconstruct.solve_stretches

        def timed_solve(*args, **kwargs):
            try:
                return solve_stretches(*args, **kwargs)
            finally:
                fit_child[0] += parallel.LAST.child_cpu_s
        reconstruct.solve_stretches = timed_solve
    except (ImportError, AttributeError):
        pass
    children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    import inspect
    kwargs = {"jobs": jobs} if "jobs" in inspect.signature(annotate.run).parameters else {}
    annotate.run([video], out, **kwargs)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    children1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return {"frames": n, "decode_alone_s": decode_alone, "cpu_s": cpu, "wall_s": wall,
            "worker_cpu_s": (children1.ru_utime + children1.ru_stime) - (children0.ru_utime + children0.ru_stime)
            - fit_child[0], "fit_child_cpu_s": fit_child[0],
            "waited_s": waited[0], "stages": clock.cpu, "decodes": clock.decodes,
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def whole_command(tree: Path, video: Path, out: Path, jobs: int) -> dict:
    """The annotate command as a person runs it, Python's start-up included:
    wall seconds and CPU seconds (its rusage, the worker it waited for too)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(PYTHONPATH=str(tree), TT_PROGRESS="0")
    cmd = [sys.executable, "-m", "pipeline.video_annotation.annotate", "--video", str(video), "--out", str(out), "-q"]
    help_text = subprocess.run(cmd[:3] + ["--help"], env=env, cwd=tree, capture_output=True, text=True).stdout
    if "--jobs" in help_text:
        cmd += ["--jobs", str(jobs)]
    wall0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, cwd=tree, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - wall0
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    if not (out / "summary.json").is_file():     # a non-zero status with a summary: no demonstration, still a run
        raise RuntimeError(f"annotate exited {proc.returncode}: {err.strip().splitlines()[-1:]}")
    return {"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime, "peak_rss_mib": usage.ru_maxrss / 1024}


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in RUN_FIELDS}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def compare_outputs(a: Path, b: Path) -> list[str]:
    """The files of two annotate outputs that differ (JSON less RUN_FIELDS)."""
    names = sorted({p.relative_to(a) for p in a.rglob("*") if p.is_file()}
                   | {p.relative_to(b) for p in b.rglob("*") if p.is_file()})
    differ = []
    for name in names:
        pa, pb = a / name, b / name
        if not (pa.is_file() and pb.is_file()):
            differ.append(f"{name} (in one only)")
        elif name.suffix == ".json":
            if _strip(json.loads(pa.read_text())) != _strip(json.loads(pb.read_text())):
                differ.append(str(name))
        elif pa.read_bytes() != pb.read_bytes():
            differ.append(str(name))
    return differ


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--video", type=Path, required=True)
    ap.add_argument("--baseline", type=Path, required=True, help="another checkout of the project to compare with")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=2, choices=(1, 2), help="this tree's annotate --jobs")
    ap.add_argument("--baseline-jobs", type=int, default=1, choices=(1, 2), help="the baseline's annotate --jobs")
    ap.add_argument("--keep", type=Path, default=None, help="keep the annotate outputs here (default: a temporary folder)")
    ap.add_argument("--child", type=Path, default=None, help=argparse.SUPPRESS)    # one run: its output folder
    args = ap.parse_args(argv)
    if args.child is not None:
        print(json.dumps(child(args.video, args.child, args.jobs)))
        return 0
    if args.repeat < 1:
        print(f"error: --repeat must be at least 1, got {args.repeat}", file=sys.stderr)
        return 2
    if not args.video.is_file():
        print(f"{args.video}: absent (the real clips are not in the repository); nothing measured")
        return 0
    if not (args.baseline / "pipeline" / "video_annotation" / "annotate.py").is_file():
        print(f"error: {args.baseline}: not a checkout of this project (no pipeline/video_annotation/annotate.py)",
              file=sys.stderr)
        return 2
    trees = {"baseline": args.baseline.resolve(), "this tree": ROOT}
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_annotate_cpu_"))
    work.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()
    jobs = {"baseline": args.baseline_jobs, "this tree": args.jobs}
    runs = {name: [] for name in trees}
    commands = {name: [] for name in trees}
    for r in range(args.repeat):
        order = list(trees) if r % 2 == 0 else list(trees)[::-1]       # alternately first
        for name in order:
            out = work / f"{name.replace(' ', '_')}_{r}"
            env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
            env.update(PYTHONPATH=str(trees[name]), BENCH_TREE=str(trees[name]), TT_PROGRESS="0")
            cmd = [sys.executable, str(Path(__file__).resolve()), "--video", str(args.video), "--baseline",
                   str(args.baseline), "--jobs", str(jobs[name]), "--child", str(out)]
            done = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=trees[name])
            if done.returncode != 0:
                print(f"error: the {name}'s run failed: {done.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
                return 2
            runs[name].append((json.loads(done.stdout.strip().splitlines()[-1]), out))
        for name in order:
            out = work / f"{name.replace(' ', '_')}_{r}_command"
            try:
                commands[name].append(whole_command(trees[name], args.video, out, jobs[name]))
            except RuntimeError as exc:
                print(f"error: the {name}'s command failed: {exc}", file=sys.stderr)
                return 2
            runs[name].append((None, out))              # its outputs are compared too
    load1 = os.getloadavg()
    n = runs["this tree"][0][0]["frames"]
    print(f"clip {args.video.name}: {n} frames; annotate --jobs {jobs['this tree']} (this tree), "
          f"--jobs {jobs['baseline']} (baseline), {args.repeat} runs per tree, "
          f"alternately, each a fresh process; load average before / after {load0[0]:.2f} / {load1[0]:.2f} "
          f"on {len(os.sched_getaffinity(0))} cores")
    print("ms of CPU per frame (process time, all threads), least of the runs; a stage less the stages it calls:")
    print(f"  {'':22s} {'baseline':>9s} {'this tree':>9s}  ratio")

    def row(label, key):
        least = {name: min(key(f) for f, _ in runs[name] if f is not None) * 1e3 / n for name in trees}
        ratio = least["this tree"] / least["baseline"] if least["baseline"] > 0 else float("nan")
        print(f"  {label:22s} {least['baseline']:9.2f} {least['this tree']:9.2f}  {ratio:5.3f}")
        return least

    row("raw limit: decode alone", lambda f: f["decode_alone_s"])
    for stage in STAGES:
        row(stage, lambda f, stage=stage: f["stages"][stage])
    total = row("annotate process", lambda f: f["cpu_s"])
    row("ball scan worker", lambda f: f["worker_cpu_s"])
    row("3D fit's forked child", lambda f: f.get("fit_child_cpu_s", 0.0))
    row("all processes", lambda f: f["cpu_s"] + f["worker_cpu_s"] + f.get("fit_child_cpu_s", 0.0))
    path = row("critical path", lambda f: max(f["cpu_s"], f["worker_cpu_s"]))
    for name in trees:
        figs = [f for f, _ in runs[name] if f is not None]
        print(f"  {name}: decodes of the clip in annotate {figs[0]['decodes']}; CPU per run, annotate + worker "
              "+ 3D fit child " + ", ".join(f"{f['cpu_s']:.2f} + {f['worker_cpu_s']:.2f} + "
                                            f"{f.get('fit_child_cpu_s', 0.0):.2f}" for f in figs)
              + " s; wall (context only) "
              + ", ".join(f"{f['wall_s']:.1f}" for f in figs) + " s, of which waiting on the worker "
              + ", ".join(f"{f['waited_s']:.1f}" for f in figs) + " s; peak resident memory "
              + ", ".join(f"{f['peak_rss_mib']:.0f}" for f in figs) + " MiB")
    print(f"  this tree / baseline: annotate process {total['this tree'] / total['baseline']:.3f} of the CPU, "
          f"critical path {path['this tree'] / path['baseline']:.3f}")
    print("the whole command (python -m pipeline.video_annotation.annotate, start-up included), per run:")
    for name in trees:
        c = commands[name]
        print(f"  {name:10s} wall " + ", ".join(f"{x['wall_s']:.2f}" for x in c) + " s = frames/s "
              + ", ".join(f"{n / x['wall_s']:.1f}" for x in c) + "; CPU (annotate + worker) "
              + ", ".join(f"{x['cpu_s']:.2f}" for x in c) + " s; peak resident memory "
              + ", ".join(f"{x['peak_rss_mib']:.0f}" for x in c) + " MiB")
    differ = compare_outputs(runs["baseline"][0][1], runs["this tree"][0][1])
    for name in trees:                      # each tree's runs agree with each other too
        for _, out in runs[name][1:]:
            differ += [f"{name} run {out.name}: {d}" for d in compare_outputs(runs[name][0][1], out)]
    print("outputs: " + ("the same (the JSON files less "
                         + ", ".join(sorted(RUN_FIELDS)) + "; every other file byte for byte: CSVs, review sheets, npz)"
                         if not differ else "DIFFERENT: " + "; ".join(differ)))
    if args.keep is None:
        import shutil
        shutil.rmtree(work, ignore_errors=True)
    return 0 if not differ else 1


if __name__ == "__main__":
    sys.exit(main())
