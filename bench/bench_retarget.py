"""Benchmark of the retarget stage: frames per second and peak memory.

    python bench/bench_retarget.py [--minutes 10] [--iterations 1] [--workers 1] [--rounds 3] [--solve capture]

Two workloads, both from the fixture generator's synthetic player (BVH-style clips:
world joint positions and rotations, as the ingest stage writes them; built in memory
so only retargeting is timed):

* sample: the built-in sample set (3 clips x 10 strokes at 120 Hz, the same seeds as
  ``make fixtures``),
* long: a synthetic capture of ``--minutes`` minutes (clips of 30 strokes at 120 Hz).

The clips' strokes (the ground-truth segments) are retargeted with ``retarget_clips``:
mapping, scaled targets, per-frame IK (every stroke of a process's share in one lockstep
batch, Solver.solve_batch), FK, resampling to 30 Hz and the quality metrics; writing the
artifacts is not timed. frames/s = solved (stroke) source frames / wall time; "capture
frames/s" counts every frame of the clips, strokes or not (the pauses between strokes
are not solved). With ``--workers N`` the strokes go to N processes: each clip's strokes
are dealt out round-robin, every process getting a share of every clip (strokes are
solved independently, each from a cold start and its lead-in, so the motions are the
same as in one process to rounding; tests/test_mocap_retarget.py checks it). The best
of ``--rounds`` rounds is kept
(other work on a shared machine only slows a round down). Peak memory is the
process' maximum resident set (Linux ru_maxrss), workers included.

Raw limit, measured in the same run right before each workload, in the same number of
processes at once (so a machine shared with other jobs slows both alike): one IK
iteration alone (the solver's own QP for the same tasks and limits, ``Solver.velocities``
over a batch of RAW_BATCH configurations: the QP build, its solve and the integration,
from a fixed pose, nothing else) repeated for a second, every configuration counted; at
one iteration per frame in batches that size no retargeting beats that rate. "of raw" =
frames/s / raw limit.
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ.setdefault("MUJOCO_GL", "egl")
# One BLAS thread per process: the IK's matrices are 37 x 37, threads only contend.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from data_schemas import base  # noqa: E402
from data_schemas.skills import SKILL_INDEX  # noqa: E402
from pipeline.fixtures.skeleton import Skeleton  # noqa: E402
from pipeline.fixtures.strokes import StrokeSynthesizer, balanced_skills  # noqa: E402
from pipeline.mocap.retarget.clip import retarget_clips  # noqa: E402
from pipeline.mocap.retarget.config import SOLVES, RetargetConfig  # noqa: E402
from pipeline.mocap.retarget.rotations import quat_to_matrix  # noqa: E402
from pipeline.mocap.retarget.sim_humanoid import SimHumanoid  # noqa: E402

FPS = 120


def synth_clip(seed: int, index: int, strokes: int, name: str):
    """One clip as a mocap_clip artifact (in memory) and its ground-truth segments."""
    skel = Skeleton(1.75)
    rng = np.random.default_rng([seed, index, 0])   # the generator's motion stream
    motion = StrokeSynthesizer(skel, rng).build_clip(balanced_skills(rng, strokes), FPS)
    n, J = len(motion.time), len(skel.names)
    quat = Rotation.from_matrix(motion.world_rot.reshape(-1, 3, 3)).as_quat(scalar_first=True).reshape(n, J, 4)
    meta = {"clip": name, "source_format": "bvh", "fps": FPS, "n_frames": n, "up_axis": "z", "events": [],
            "joint_names": list(skel.names), "parents": skel.parents.tolist()}
    clip = base.Artifact("mocap_clip", meta, {"joint_positions": motion.world_pos.astype(np.float32),
                                              "joint_rotations": quat.astype(np.float32)})
    segs = [{"index": i, "skill": s.skill, "skill_index": SKILL_INDEX[s.skill], "start": s.start, "end": s.end,
             "start_frame": int(round(s.start * FPS)), "end_frame": min(n - 1, int(round(s.end * FPS))),
             "label_source": "manual", "confidence": 1.0} for i, s in enumerate(motion.strokes)]
    return clip, segs


_SIM = None
_CFG = None


def _init(iterations: int, solve: str = "default"):
    global _SIM, _CFG
    _SIM, _CFG = SimHumanoid(), RetargetConfig.for_solve(solve, iterations=iterations)


def _retarget(job):
    """One process's share: (clip, strokes) pairs, retargeted together."""
    cpu0 = time.process_time()
    results = retarget_clips(job, _CFG, sim=_SIM)
    return [m.quality for motions, _, _ in results for m in motions], time.process_time() - cpu0


def default_frame_poses(solver) -> np.ndarray:
    """The tracked frames' poses (wxyz_xyz) at the solver's current configuration."""
    d = solver.conf.data
    poses = []
    for is_site, fid in solver.frames.frames:
        xmat, xpos = (d.site_xmat[fid], d.site_xpos[fid]) if is_site else (d.xmat[fid], d.xpos[fid])
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, xmat)
        poses.append(np.concatenate([quat, xpos]))
    return np.array(poses)


RAW_BATCH = 15   # configurations per bare batched iteration (a 30-stroke clip dealt to two processes)


def raw_iteration_rate(seconds: float = 1.0, solve: str = "default") -> tuple[float, float]:
    """IK iterations per second of the bare solve (see the module docstring), one process:
    a batch of RAW_BATCH configurations stepped at once (Solver.velocities and the
    integration), each counted; per wall second and per CPU second of this process."""
    from pipeline.mocap.retarget.ik import Solver

    sim = SimHumanoid()
    solver = Solver(sim, RetargetConfig.for_solve(solve))
    solver.conf.update(solver.q_default)
    poses = default_frame_poses(solver)   # every iteration starts off these
    quat, pos = np.repeat(poses[None, :, :4], RAW_BATCH, 0), np.repeat(poses[None, :, 4:], RAW_BATCH, 0)
    rot = quat_to_matrix(quat)
    q = solver.q_default.copy()
    q[sim.index.qpos_adr] += 0.05
    datas = [mujoco.MjData(sim.model) for _ in range(RAW_BATCH)]
    side = np.zeros((RAW_BATCH, sim.model.nv), np.int8)
    count, t0, cpu0 = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - t0 < seconds:
        for d in datas:
            solver._set(d, q)
        for d, v in zip(datas, solver.velocities(datas, quat, pos, rot, bound_side=side)):
            solver._integrate(d, v)
        count += RAW_BATCH
    return count / (time.perf_counter() - t0), count / max(time.process_time() - cpu0, 1e-9)


def raw_limit(workers: int, solve: str = "default") -> tuple[float, float]:
    """Bare IK iterations per wall second summed over ``workers`` processes running at
    once, and per CPU second (mean over the processes)."""
    if workers <= 1:
        return raw_iteration_rate(solve=solve)
    with ProcessPoolExecutor(workers) as pool:
        rates = list(pool.map(raw_iteration_rate, [1.0] * workers, [solve] * workers))
    return float(sum(r[0] for r in rates)), float(np.mean([r[1] for r in rates]))


def _deal(clips, workers: int):
    """``workers`` shares of (clip, strokes) pairs: each clip's strokes dealt round-robin."""
    shares = [[(clip, segs[k::workers]) for clip, segs in clips if segs[k::workers]] for k in range(max(1, workers))]
    return [share for share in shares if share]


def run_workload(jobs, iterations: int, workers: int, rounds: int, solve: str = "default") -> dict:
    best, qualities, cpu = None, None, None
    clips = jobs
    jobs = _deal(jobs, workers)
    pool = ProcessPoolExecutor(workers, initializer=_init, initargs=(iterations, solve)) if workers > 1 else None
    if pool is None:
        _init(iterations, solve)
    try:
        for _ in range(rounds):
            t0 = time.perf_counter()
            results = [_retarget(j) for j in jobs] if pool is None else list(pool.map(_retarget, jobs))
            wall = time.perf_counter() - t0
            if best is None or wall < best:
                best, qualities, cpu = wall, [r[0] for r in results], sum(r[1] for r in results)
    finally:
        if pool is not None:
            pool.shutdown()
    flat = [q for qs in qualities for q in qs]
    solved = sum(q["n_frames"] for q in flat)
    frames = sum(clip.meta["n_frames"] for clip, _ in clips)
    w = np.array([q["n_frames"] for q in flat], float)
    return {"clips": len(clips), "strokes": len(flat), "capture_frames": frames, "solved_frames": solved,
            "wall_s": best, "fps": solved / best, "capture_fps": frames / best, "cpu_s": cpu,
            "cpu_fps": solved / cpu,
            "kp_mean_cm": float(np.average([q["mean_keypoint_error_cm"] for q in flat], weights=w)),
            "capture_mean_cm": float(np.average([q["mean_capture_error_cm"] for q in flat], weights=w)),
            "paddle_mean_cm": float(np.average([q["mean_paddle_error_cm"] for q in flat], weights=w)),
            "skate_cm_per_frame": float(np.average([q["foot_skating_cm_per_frame"] for q in flat], weights=w)),
            "max_pen_cm": max(q["max_floor_penetration_cm"] for q in flat),
            "limit_violations": sum(q["joint_limit_violations"] for q in flat),
            "max_joint_acc": max(q["max_joint_acc"] for q in flat),
            "p99_joint_acc": float(np.median([q["p99_joint_acc"] for q in flat]))}


def _peak_mb() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return (own + kids) / 1024.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the long synthetic capture")
    ap.add_argument("--iterations", type=int, default=RetargetConfig.iterations, help="IK iterations per frame")
    ap.add_argument("--workers", type=int, default=1, help="processes (clips are shared out)")
    ap.add_argument("--rounds", type=int, default=3, help="timed rounds per workload (best kept)")
    ap.add_argument("--skip-long", action="store_true", help="only the built-in sample")
    ap.add_argument("--solve", choices=sorted(SOLVES), default="default", help="the IK's weights (RetargetConfig.for_solve)")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    workloads = {"sample": [synth_clip(0, i, 10, f"mocap_{i:02d}") for i in range(3)]}
    if not args.skip_long:
        n_clips = max(1, int(np.ceil(args.minutes * 60 / 99.0)))   # a 30-stroke clip is about 99 s
        workloads[f"long ({args.minutes:g} min)"] = [synth_clip(1, i, 30, f"long_{i:02d}") for i in range(n_clips)]
    print(f"synthesised the clips in {time.perf_counter() - t0:.1f} s (not timed below)")
    print(f"cpus: {os.cpu_count()}, workers: {args.workers}, IK iterations per frame: {args.iterations}, "
          f"solve: {args.solve}")
    head = (f"{'workload':<16} {'clips':>5} {'strokes':>7} {'capture s':>9} {'solved':>7} {'wall s':>7} "
            f"{'frames/s':>8} {'raw f/s':>8} {'of raw':>6} {'f/cpu-s':>7} {'raw/cpu':>7} {'x cores':>7} {'capt f/s':>8} {'tgt cm':>6} {'cap cm':>6} {'paddle':>6} {'skate':>6} "
            f"{'pen cm':>6} {'lim':>4} {'p99 acc':>7} {'max acc':>7}")
    print(head)
    cores = min(args.workers, os.cpu_count() or 1)
    for name, jobs in workloads.items():
        raw, raw_cpu = raw_limit(args.workers, args.solve)
        r = run_workload(jobs, args.iterations, args.workers, args.rounds, args.solve)
        print(f"{name:<16} {r['clips']:>5} {r['strokes']:>7} {r['capture_frames'] / FPS:>9.0f} "
              f"{r['solved_frames']:>7} {r['wall_s']:>7.1f} {r['fps']:>8.0f} {raw:>8.0f} {r['fps'] / raw:>6.2f} "
              f"{r['cpu_fps']:>7.0f} {raw_cpu:>7.0f} {r['cpu_fps'] * cores:>7.0f} {r['capture_fps']:>8.0f} "
              f"{r['kp_mean_cm']:>6.2f} {r['capture_mean_cm']:>6.2f} {r['paddle_mean_cm']:>6.2f} "
              f"{r['skate_cm_per_frame']:>6.3f} {r['max_pen_cm']:>6.3f} {r['limit_violations']:>4} "
              f"{r['p99_joint_acc']:>7.0f} {r['max_joint_acc']:>7.0f}")
    print(f"f/cpu-s: solved frames per CPU second of the worker processes (time.process_time), what a "
          f"core gives when it is not shared; raw/cpu the same for the bare IK iteration; x cores: f/cpu-s "
          f"x {cores} (the workers, at most the cores), the rate on that many cores of their own with the "
          "strokes dealt evenly")
    print(f"raw f/s: bare IK iterations per second (QP build + solve + integrate, a batch of {RAW_BATCH} from a "
          "fixed pose) in "
          f"{args.workers} process(es) at once, measured just before the workload: the most frames/s at one "
          "iteration per frame (cold starts, lead-ins, FK and resampling come on top)")
    print(f"peak memory (max RSS, this process + workers): {_peak_mb():.0f} MB")
    print("18-minute capture at 120 Hz = 130k frames: at the long workload's capture frames/s that is "
          "the retarget share of the 5-minute budget (segment is timed by its own bench).")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
