"""Retarget speed of this tree against another commit: the same work, CPU seconds, alternated.

    python bench/bench_retarget_ab.py --ref COMMIT [--pairs 2]

On a machine shared with other jobs the wall rate of one run says more about the other
jobs than about the code. This script exports ``COMMIT`` (``git archive``) to a
temporary folder and runs the same workload with each tree in turn, ``--pairs`` times
(ref, this tree, ref, this tree, ...), each in a fresh process: the built-in sample's
3 clips x 10 strokes and one 30-stroke clip (bench_retarget.py's synthetic player at
120 Hz, the same seeds), every stroke retargeted in one process with ``retarget_clip``
clip by clip and the default settings, then again with ``retarget_clips`` (all the clips
at once, as the stage runs in one process) where the tree has it. It prints, per run,
the solved frames, the CPU seconds of that process (time.process_time: what a core of
its own would take), frames per CPU second both ways, and the mean error against the IK targets and against the capture, so a
speed-up that costs accuracy shows; and how far this tree's motions are from the
reference's (the largest joint angle and body position difference over every frame of
every stroke). The raw limit beside them: bare IK iterations per
CPU second, mink's own per-task FrameTasks, measured in each run (the same code in both
trees, so it shows how much the machine's load moved between runs).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

# Run inside each tree (its own pipeline package on the path); prints one JSON line.
_WORKER = r"""
import json, os, sys, time
sys.path.insert(0, os.getcwd())
sys.path.insert(0, os.path.join(os.getcwd(), "bench"))
sys.argv = ["bench"]
import numpy as np
import mink
import mujoco
import bench_retarget as bench
from pipeline.mocap.retarget.clip import retarget_clip
from pipeline.mocap.retarget.config import RetargetConfig
from pipeline.mocap.retarget.sim_humanoid import SimHumanoid
from world import humanoid

sim, cfg = SimHumanoid(), RetargetConfig()
jobs = [bench.synth_clip(0, i, 10, f"mocap_{i:02d}") for i in range(3)] + [bench.synth_clip(1, 0, 30, "long_00")]
cpu0 = time.process_time()
motions = [m for clip, segs in jobs for m in retarget_clip(clip, segs, cfg, sim=sim)[0]]
cpu = time.process_time() - cpu0
try:   # the trees whose stage solves every clip's strokes together in one process
    from pipeline.mocap.retarget.clip import retarget_clips
except ImportError:
    together = cpu
else:
    cpu0 = time.process_time()
    retarget_clips(jobs, cfg, sim=sim)
    together = time.process_time() - cpu0
q = [m.quality for m in motions]
w = [x["n_frames"] for x in q]

# raw limit: one bare iteration with mink's own FrameTasks (the same in both trees)
conf = mink.Configuration(sim.model)
q0 = sim.model.qpos0.copy()
q0[sim.index.qpos_adr] = humanoid.DEFAULT_POSE
conf.update(q0)
tasks = []
for b in sorted(set(cfg.position_cost) | set(cfg.orientation_cost)):
    name, kind = (humanoid.PADDLE_SITE, "site") if b == "paddle" else (b, "body")
    task = mink.FrameTask(name, kind, position_cost=cfg.position_cost.get(b, 0.0),
                          orientation_cost=cfg.orientation_cost.get(b, 0.0))
    task.set_target_from_configuration(conf)
    tasks.append(task)
posture = mink.PostureTask(sim.model, cost=cfg.posture_cost)
posture.set_target(q0)
start = q0.copy()
start[sim.index.qpos_adr] += 0.05
limits = [mink.ConfigurationLimit(sim.model)]
count, raw0 = 0, time.process_time()
while time.process_time() - raw0 < 1.0:
    conf.update(start)
    v = mink.solve_ik(conf, tasks + [posture], 1.0, "daqp", damping=cfg.damping, limits=limits)
    conf.integrate_inplace(v, 1.0)
    count += 1
np.savez(os.environ["RETARGET_AB_OUT"], *[m.source["dof_pos"] for m in motions],
         *[m.source["body_pos"] for m in motions])
print(json.dumps({"frames": sum(w), "cpu_s": cpu, "together_cpu_s": together, "tgt_cm": float(np.average([x["mean_keypoint_error_cm"] for x in q], weights=w)),
                  "cap_cm": float(np.average([x["mean_capture_error_cm"] for x in q], weights=w)),
                  "raw_per_cpu_s": count / (time.process_time() - raw0)}))
"""


def run_tree(tree: Path, out: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree), "TT_PROGRESS": "0", "OMP_NUM_THREADS": "1",
           "RETARGET_AB_OUT": str(out),
           "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", _WORKER], cwd=tree, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"error: the workload failed in {tree}:\n{out.stderr.strip().splitlines()[-1]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ref", required=True, help="the commit to compare with (any git revision)")
    ap.add_argument("--pairs", type=int, default=2, help="ref / this-tree runs, alternated")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="retarget_ab_") as tmp:
        ref_tree = Path(tmp)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.ref], capture_output=True)
        if archive.returncode != 0:
            print(f"error: git archive {args.ref}: {archive.stderr.decode().strip()}", file=sys.stderr)
            return 2
        subprocess.run(["tar", "-x", "-C", str(ref_tree)], input=archive.stdout, check=True)
        print(f"{'tree':<12} {'frames':>7} {'cpu s':>6} {'f/cpu-s':>8} {'together':>8} {'raw/cpu':>8} {'tgt cm':>7} {'cap cm':>7}")
        motions = {}
        for _ in range(args.pairs):
            for label, tree in ((args.ref[:12], ref_tree), ("this tree", ROOT)):
                out = Path(tmp) / f"motions_{len(motions)}.npz"
                r = run_tree(tree, out)
                motions.setdefault(label, out)
                print(f"{label:<12} {r['frames']:>7} {r['cpu_s']:>6.2f} {r['frames'] / r['cpu_s']:>8.0f} "
                      f"{r['frames'] / r['together_cpu_s']:>8.0f} "
                      f"{r['raw_per_cpu_s']:>8.0f} {r['tgt_cm']:>7.3f} {r['cap_cm']:>7.3f}")
        ref, mine = (np.load(motions[k]) for k in (args.ref[:12], "this tree"))
        half = len(ref.files) // 2
        angle = max(np.abs(ref[f"arr_{i}"] - mine[f"arr_{i}"]).max() for i in range(half))
        place = max(np.abs(ref[f"arr_{i}"] - mine[f"arr_{i}"]).max() for i in range(half, 2 * half))
        print(f"this tree's motions against {args.ref[:12]}'s: joint angles within {angle:.1e} rad, "
              f"body positions within {place:.1e} m ({half} strokes, every frame)")
    print("f/cpu-s: solved frames per CPU second of one process (what one core of its own gives), clip by clip "
          "(retarget_clip); together: the same with every clip's strokes at once (retarget_clips, what the stage "
          "does in one process; a tree without it: clip by clip); raw/cpu: "
          "bare IK iterations per CPU second with mink's per-task FrameTasks, the same code in both trees")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
