"""bench/bench_ball2d_cpu.py: the 2D ball stage's CPU, this tree against another
checkout, on a tiny drawn clip (a white ball crossing a table, gated by its
camera): the same tree as baseline reports the same detections; a clip that
is absent is one line; bad arguments are one line naming the problem."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.video_annotation.camera import Camera, cameras_csv
from world.video_writer import VideoWriter

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench" / "bench_ball2d_cpu.py"
W, H, N = 320, 180, 16


def _bench(*args):
    return subprocess.run([sys.executable, str(BENCH), *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("ball2d_cpu")
    video = root / "tiny.mp4"
    with VideoWriter(video, 25.0, (W, H)) as writer:
        for i in range(N):
            img = np.full((H, W, 3), 60, np.uint8)
            cv2.rectangle(img, (60, 90), (260, 150), (90, 70, 40), -1)
            cv2.circle(img, (40 + 15 * i, 60 + i), 3, (255, 255, 255), -1)
            writer.write(img)
    cam = Camera.look_at((0.0, -7.0, 3.5), (0.0, 0.0, 0.0), 300.0, W, H)
    (root / "ann" / "tiny").mkdir(parents=True)
    (root / "ann" / "tiny" / "shot0_cameras.csv").write_text(cameras_csv({f: cam for f in range(N)}))
    return root, video


def test_same_tree_as_baseline_reports_the_same_detections(tiny):
    root, video = tiny
    proc = _bench("--video", video, "--cameras", root / "ann", "--baseline", ROOT, "--repeat", "2")
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert f"{N} frames; raw limit: decode alone" in out
    assert "least of 2" in out and "this tree" in out and "baseline" in out
    assert "detections the same in every frame" in out
    ratio = float(out.split("this tree / baseline: ")[1].split()[0])
    assert 0.2 < ratio < 5.0                      # the same code: the same CPU within the machine's noise


def test_absent_clip_is_one_line(tmp_path):
    proc = _bench("--video", tmp_path / "nothere.mp4", "--cameras", tmp_path)
    assert proc.returncode == 0 and len(proc.stdout.strip().splitlines()) == 1 and "absent" in proc.stdout


def test_bad_arguments_are_one_line(tiny, tmp_path):
    root, video = tiny
    proc = _bench("--video", video, "--cameras", tmp_path)              # no cameras of the clip there
    assert proc.returncode != 0 and "shot*_cameras.csv" in proc.stderr and "Traceback" not in proc.stderr
    proc = _bench("--video", video, "--cameras", root / "ann", "--baseline", tmp_path)
    assert proc.returncode != 0 and "not a checkout" in proc.stderr and "Traceback" not in proc.stderr
    proc = _bench("--video", video, "--cameras", root / "ann", "--repeat", "0")
    assert proc.returncode != 0 and "--repeat" in proc.stderr and "Traceback" not in proc.stderr
