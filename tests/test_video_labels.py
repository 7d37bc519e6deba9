"""Hand labels of real clips and the bench that scores the video stage against them
(pipeline/video_annotation/video_labels.py, bench/bench_video_labels.py).

The scorer is tested on a tiny drawn clip whose truth is known: its labels, a
camera CSV, a 2D track and an annotate summary written as annotate writes
them, so that a label moved by 10 px must count as a miss. The committed
labels of the real TT3D clips are checked against the clip when it is here."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.cli import InputError
from pipeline.video_annotation import video_labels
from pipeline.video_annotation.camera import TABLE_KEYPOINTS, Camera, cameras_csv
from world.video_writer import VideoWriter

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench" / "bench_video_labels.py"
LABELS = ROOT / "pipeline" / "video_annotation" / "labels"
REAL = Path("/work/data/tt3d/videos")
W, H, N = 320, 180, 20
CORNERS = ["corner_xneg_yneg", "corner_xpos_yneg", "corner_xpos_ypos", "corner_xneg_ypos"]


def _camera():
    return Camera.look_at((0.0, -7.0, 3.5), (0.0, 0.0, 0.0), 300.0, W, H)


def _ball_px(i):
    return np.array([60.0 + 10 * i, 60.0 + 0.3 * (i - 10) ** 2])


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A drawn clip (table quad, white ball on frames 0-11, none after), its
    labels and an annotate-like output folder."""
    root = tmp_path_factory.mktemp("labels")
    cam = _camera()
    quad = np.array([cam.project(np.array(TABLE_KEYPOINTS[k])) for k in CORNERS])
    video = root / "tiny.mp4"
    with VideoWriter(video, 25.0, (W, H)) as writer:
        for i in range(N):
            img = np.full((H, W, 3), 60, np.uint8)
            cv2.fillPoly(img, [np.round(quad).astype(np.int32)], (90, 70, 40))
            if i < 12:
                cv2.circle(img, tuple(np.round(_ball_px(i)).astype(int)), 3, (255, 255, 255), -1)
            writer.write(img)
    tables = [{"frame": f, "points": {k: [float(c) for c in cam.project(np.array(TABLE_KEYPOINTS[k]))]
                                      for k in CORNERS + ["net_post_top_ypos"]}} for f in (0, 8, 16)]
    ball = ([{"frame": i, "visible": True, "uv": _ball_px(i).tolist()} for i in range(8)]
            + [{"frame": i, "visible": False} for i in range(14, 18)])
    labels = {"schema": "video_labels", "schema_version": 1, "view": "side",
              "clip": {"name": "tiny.mp4", "width": W, "height": H, "fps": 25.0, "frames": N,
                       "sha256": video_labels.sha256_of(video)},
              "tables": tables, "ball": ball}
    (root / "tiny.json").write_text(json.dumps(labels))
    out = root / "ann"
    (out / "tiny").mkdir(parents=True)
    (out / "tiny" / "shot0_cameras.csv").write_text(cameras_csv({f: cam for f in range(18)}))   # 18 of 20 frames
    rows = ["frame,t,u,v,conf,kind"]
    for i in range(8):
        u, v = _ball_px(i) + (1.0, -1.0)                           # 1.4 px off: a hit at 5 px
        rows.append(f"{i},{i / 25:.6f},{u:.3f},{v:.3f},0.9,detected")
    rows.append("9,0.36,150.0,80.0,0.5,bridged")                   # bridged: not a detection
    rows.append("15,0.6,200.0,50.0,0.7,detected")                 # on a "not visible" frame: a false positive
    (out / "tiny" / "shot0_track.csv").write_text("\n".join(rows) + "\n")
    summary = {"videos": [{"video": str(video), "folder": "tiny", "status": "ok", "message": "", "fps": 25.0,
                           "frames": N, "shots": [{"index": 0, "start": 0, "end": N - 1, "kind": "main"}],
                           "strokes": 2, "demonstrations": 1}]}
    (out / "summary.json").write_text(json.dumps(summary))
    (out / "review.csv").write_text("video,stroke,shot,time,frame,skill,label_source\n"
                                    f"{video},0,0,0.2,5,drive,auto\n{video},1,0,0.6,15,,\n")
    return {"root": root, "video": video, "labels": root / "tiny.json", "out": out, "camera": cam, "raw": labels}


def _bench(*args):
    return subprocess.run([sys.executable, str(BENCH), *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)


def test_bench_scores_the_tiny_clip(tiny):
    out_json = tiny["root"] / "figures.json"
    proc = _bench("--video", tiny["video"], "--labels", tiny["labels"], "--annotate-out", tiny["out"],
                  "--json", out_json)
    assert proc.returncode == 0, proc.stderr
    assert "raw limit: decode alone" in proc.stdout
    fig = json.loads(out_json.read_text())
    assert fig["tables"]["calibrated_share"] == pytest.approx(18 / 20)
    assert fig["tables"]["labelled_frames_without_camera"] == 0        # frames 0, 8, 16 have cameras
    assert fig["tables"]["points"] == 15
    assert fig["tables"]["max_px"] < 0.01
    ball = fig["ball"]
    assert (ball["tp"], ball["fp"], ball["fn"]) == (8, 1, 0)
    assert ball["precision"] == pytest.approx(8 / 9) and ball["recall"] == 1.0
    assert fig["strokes"] == 2 and fig["hit_frames"] == [5, 15] and fig["demonstrations"] == 1


def test_a_label_moved_10px_is_a_miss(tiny, tmp_path):
    raw = json.loads(json.dumps(tiny["raw"]))
    raw["ball"][3]["uv"][0] += 10.0
    raw["tables"][1]["points"]["corner_xpos_ypos"][1] += 10.0
    path = tmp_path / "moved.json"
    path.write_text(json.dumps(raw))
    labels = video_labels.load_labels(path)
    from bench.bench_video_labels import read_outputs
    res = read_outputs(tiny["out"], tiny["video"], W, H)
    ball = video_labels.score_ball(labels, res["detections"])
    assert (ball["tp"], ball["fp"], ball["fn"]) == (7, 2, 1)           # the moved one: a false positive and a miss
    tables = video_labels.score_tables(labels, res["cameras"], res["main_frames"])
    assert tables["max_px"] == pytest.approx(10.0, abs=0.01)
    assert tables["within_2px"] == pytest.approx(14 / 15)
    # 5 px is the boundary: 4.9 px off is a hit, 5.1 px a miss
    assert video_labels.score_ball(labels, {3: (raw["ball"][3]["uv"][0] - 4.9, raw["ball"][3]["uv"][1])})["tp"] == 1
    assert video_labels.score_ball(labels, {3: (raw["ball"][3]["uv"][0] - 15.1, raw["ball"][3]["uv"][1])})["tp"] == 0


def test_a_camera_on_the_other_side_is_scored_turned(tiny):
    labels = video_labels.load_labels(tiny["labels"])
    cam = tiny["camera"]
    turn = np.diag([-1.0, -1.0, 1.0])                  # a half turn about z: the table names the other end
    turned = Camera(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, cam.R @ turn, cam.t)
    s = video_labels.score_tables(labels, {0: turned, 8: turned}, 20)
    assert s["frames_scored_turned"] == 2 and s["max_px"] < 0.01
    assert s["labelled_frames_without_camera"] == 1 and s["points"] == 10


def test_absent_clip_skips(tmp_path):
    proc = _bench("--video", tmp_path / "nothere.mp4", "--labels", LABELS / "test_01.json")
    assert proc.returncode == 0
    assert proc.stdout.startswith("skip:") and len(proc.stdout.strip().splitlines()) == 1


def test_another_clip_is_refused(tiny, tmp_path):
    raw = json.loads(json.dumps(tiny["raw"]))
    raw["clip"]["sha256"] = "0" * 64
    path = tmp_path / "other.json"
    path.write_text(json.dumps(raw))
    proc = _bench("--video", tiny["video"], "--labels", path, "--annotate-out", tiny["out"])
    assert proc.returncode == 2
    assert "sha256" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("edit, message", [
    (lambda d: "not json {", "not JSON"),
    (lambda d: {**d, "schema": "other"}, "not a video_labels file"),
    (lambda d: {**d, "schema_version": 2}, "schema_version 2"),
    (lambda d: {**d, "clip": {**d["clip"], "fps": "25"}}, "clip.fps"),
    (lambda d: {**d, "clip": {**d["clip"], "sha256": "abc"}}, "64 lower-case hex"),
    (lambda d: {**d, "view": "top"}, "view must be"),
    (lambda d: {**d, "tables": [{"frame": 99, "points": {}}]}, "frame must be a whole number in 0..19"),
    (lambda d: {**d, "tables": [{"frame": 1, "points": {"corner": [1, 2]}}]}, "unknown keypoint 'corner'"),
    (lambda d: {**d, "tables": [{"frame": 1, "points": {"corner_xneg_yneg": [1, float("nan")]}}]}, "two finite"),
    (lambda d: {**d, "ball": [{"frame": 1, "visible": True, "uv": [1, 2]}, {"frame": 1, "visible": False}]},
     "labelled twice"),
    (lambda d: {**d, "ball": [{"frame": 1, "visible": "yes"}]}, r"visible \(true or false\)"),
    (lambda d: {**d, "ball": [{"frame": 1, "visible": True}]}, r"ball\[0\]\.uv"),
    (lambda d: {**d, "tables": [], "ball": []}, "no table or ball labels"),
])
def test_bad_labels_files(tiny, tmp_path, edit, message):
    d = edit(json.loads(json.dumps(tiny["raw"])))
    path = tmp_path / "bad.json"
    path.write_text(d if isinstance(d, str) else json.dumps(d))
    with pytest.raises(InputError, match=message) as err:
        video_labels.load_labels(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_missing_labels_file(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        video_labels.load_labels(tmp_path / "none.json")


def test_label_sheet_is_drawn(tiny, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "pipeline.video_annotation.video_labels", "--video",
                           str(tiny["video"]), "--labels", str(tiny["labels"]), "--out", str(tmp_path / "sheets")],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    sheets = sorted((tmp_path / "sheets").glob("labels_tiny_*.png"))
    # 3 frames x 5 keypoints + 8 ball tiles = 23 tiles: one sheet of 3 rows of 10
    assert len(sheets) == 1 and cv2.imread(str(sheets[0])).shape == (3 * 152, 10 * 152, 3)


@pytest.mark.parametrize("clip, view, not_visible", [("test_01", "side", 20), ("test_02", "end", 4)])
def test_real_clip_labels(clip, view, not_visible):
    """The committed labels: enough of them, spread over the clip, and made on
    this very file when it is here."""
    labels = video_labels.load_labels(LABELS / f"{clip}.json")
    assert labels.view == view and labels.clip["name"] == f"{clip}.mp4"
    frames = sorted(labels.tables)
    assert len(frames) >= 10 and frames[-1] - frames[0] >= 0.7 * labels.clip["frames"]
    assert all(sum(k.startswith("corner") for k in labels.tables[f]) >= 3 for f in frames)
    assert sum(v is not None for v in labels.ball.values()) >= 60
    assert sum(v is None for v in labels.ball.values()) >= not_visible
    path = REAL / f"{clip}.mp4"
    if not path.is_file():
        pytest.skip(f"{path} not here")
    from pipeline.video_annotation.video_io import open_video
    video_labels.check_clip(labels, open_video(path))


def test_bench_ball_only_on_the_tiny_clip(tiny):
    out_json = tiny["root"] / "ball_only.json"
    proc = _bench("--video", tiny["video"], "--labels", tiny["labels"], "--ball-only", "--json", out_json)
    assert proc.returncode == 0, proc.stderr
    assert "2D ball tracker alone" in proc.stdout and "raw limit: decode alone" in proc.stdout
    fig = json.loads(out_json.read_text())
    # the drawn ball on a flat floor: found on most labelled frames, nothing on the empty ones
    assert fig["ball"]["recall"] >= 0.5 and fig["ball"]["fp"] == 0
    assert fig["ball_fps_cpu"] > 0


def test_bench_candidate_recall_and_the_cameras_gate(tiny):
    from bench.bench_video_labels import candidate_recall
    labels = video_labels.load_labels(tiny["labels"])
    first = _ball_px(0)
    cands = {0: [(first[0] + 3.0, first[1] + 4.0)], 1: [(0.0, 0.0)], 14: [(5.0, 5.0)]}
    assert candidate_recall(labels, cands) == (1, 8)                  # 5 px away counts, nothing else
    assert candidate_recall(labels, cands, tol=4.9) == (0, 8)
    out_json = tiny["root"] / "ball_gated.json"
    proc = _bench("--video", tiny["video"], "--labels", tiny["labels"], "--ball-only", "--cameras", tiny["out"],
                  "--json", out_json)
    assert proc.returncode == 0, proc.stderr
    gated = json.loads(out_json.read_text())
    proc = _bench("--video", tiny["video"], "--labels", tiny["labels"], "--ball-only", "--json", out_json)
    plain = json.loads(out_json.read_text())
    assert "candidate recall" in proc.stdout
    # the drawn ball is 7 px wide; a 40 mm ball is under 3 px through that camera (f = 300 px, 5-9 m away):
    # the size gate drops it on the 18 frames with a camera
    assert plain["gated_frames"] == 0 and plain["candidate_recall"] >= 0.75
    assert gated["gated_frames"] == 18 and gated["candidate_recall"] == 0.0
    proc = _bench("--video", tiny["video"], "--labels", tiny["labels"], "--ball-only", "--cameras", tiny["root"])
    assert proc.returncode == 2 and "no shot*_cameras.csv" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_bench_table_only_on_the_tiny_clip(tiny):
    """--table-only: the table pass alone over the main shot, its CPU less the
    decoder's, the parts of the search counted, the cameras scored (a 320 px
    clip with a plain quad and no net: its camera a few px off the labels)."""
    out_json = tiny["root"] / "table_only.json"
    proc = _bench("--video", tiny["video"], "--labels", tiny["labels"], "--table-only", "--repeat", "2",
                  "--json", out_json)
    assert proc.returncode == 0, proc.stderr
    assert "table pass alone" in proc.stdout and "raw limit: decode alone" in proc.stdout
    fig = json.loads(out_json.read_text())
    assert fig["frames"] == N and fig["repeat"] == 2 and fig["table_cpu_s"] > 0
    assert fig["counts"]["detections"] >= fig["key_frames"] >= 4       # every 5 frames and the last
    assert fig["tables"]["calibrated_share"] == 1.0
    assert fig["tables"]["median_px"] < 3.0
    proc = _bench("--video", tiny["video"], "--labels", tiny["labels"], "--table-only", "--repeat", "0")
    assert proc.returncode == 2 and "--repeat" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
