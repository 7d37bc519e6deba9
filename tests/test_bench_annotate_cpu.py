"""bench/bench_annotate_cpu.py: annotate's CPU by stage, this tree against
another checkout. The same tree as baseline on a tiny grey clip (no table:
annotate finds no shot to annotate, quickly) gives a stage table and the
same outputs; two output folders that differ in a CSV or in a JSON figure
are told apart, the run's own fields (output path, code version) are not; a
clip that is absent is one line; bad arguments are one line naming the
problem."""
from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from world.video_writer import VideoWriter

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench" / "bench_annotate_cpu.py"


def _bench(*args):
    return subprocess.run([sys.executable, str(BENCH), *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


def _module():
    spec = importlib.util.spec_from_file_location("bench_annotate_cpu", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def grey(tmp_path_factory):
    video = tmp_path_factory.mktemp("annotate_cpu") / "grey.mp4"
    rng = np.random.default_rng(0)
    with VideoWriter(video, 25.0, (160, 90)) as writer:
        for _ in range(12):
            writer.write(np.clip(rng.normal(110, 4, (90, 160, 3)), 0, 255).astype(np.uint8))
    return video


def test_same_tree_as_baseline(grey, tmp_path):
    proc = _bench("--video", grey, "--baseline", ROOT, "--repeat", "1", "--keep", tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "grey.mp4: 12 frames" in out and "raw limit: decode alone" in out
    for stage in ("decode", "shots", "table", "ball 2D", "3D fit", "players", "annotate process"):
        assert f"  {stage}" in out
    assert "decodes of the clip in annotate 1" in out        # the shots' pass only: no main view
    assert "  ball scan worker" in out and "  critical path" in out
    assert "annotate --jobs 2 (this tree), --jobs 1 (baseline)" in out
    assert "the whole command" in out and out.count("frames/s") == 2 and "CPU (annotate + worker)" in out
    assert "outputs: the same" in out
    assert (tmp_path / "this_tree_0_command" / "summary.json").is_file()
    assert (tmp_path / "baseline_0" / "summary.json").is_file() and (tmp_path / "this_tree_0" / "summary.json").is_file()


def test_outputs_compared_less_the_run_fields(tmp_path):
    bench = _module()
    a, b = tmp_path / "a", tmp_path / "b"
    for folder, path in ((a, "/x/a/demonstrations.json"), (b, "/y/b/demonstrations.json")):
        (folder / "clip").mkdir(parents=True)
        (folder / "clip" / "shot0_track.csv").write_text("frame,u\n0,1.5\n")
        (folder / "summary.json").write_text(json.dumps({"artifact": path, "videos": [{"frames": 12}]}))
    assert bench.compare_outputs(a, b) == []
    (b / "clip" / "shot0_track.csv").write_text("frame,u\n0,1.6\n")
    (b / "summary.json").write_text(json.dumps({"artifact": "/z", "videos": [{"frames": 13}]}))
    (b / "clip" / "shot0_events.csv").write_text("t\n")
    assert bench.compare_outputs(a, b) == ["clip/shot0_events.csv (in one only)", "clip/shot0_track.csv",
                                           "summary.json"]


def test_absent_clip_and_bad_arguments(grey, tmp_path):
    proc = _bench("--video", tmp_path / "none.mp4", "--baseline", ROOT)
    assert proc.returncode == 0 and "absent" in proc.stdout
    proc = _bench("--video", grey, "--baseline", tmp_path)
    assert proc.returncode == 2 and "not a checkout of this project" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    proc = _bench("--video", grey, "--baseline", ROOT, "--repeat", "0")
    assert proc.returncode == 2 and "--repeat must be at least 1" in proc.stderr
