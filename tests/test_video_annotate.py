"""The annotate stage end to end on a short synthetic broadcast clip (with a
cut to a close-up), plus bad videos and corrections files; the rotation
homography into the shot's reference camera."""
import csv
import json
import logging
import os

import numpy as np
import pytest

from data_schemas import demonstrations as demo_schema
from data_schemas.skills import SKILLS
from pipeline.video_annotation import annotate
from pipeline.video_annotation.camera import Camera
from world.video_writer import VideoWriter


@pytest.fixture(scope="session")
def clip(tmp_path_factory):
    from pipeline.fixtures.video.clip import make_broadcast_clip
    return make_broadcast_clip(tmp_path_factory.mktemp("annotate_clip"), view="side", size=(960, 540),
                               seconds=4.0, seed=0, cut=True)


@pytest.fixture(scope="session")
def bad_videos(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad_videos")
    (d / "broken.mp4").write_bytes(b"this is not a video\n" * 10)
    rng = np.random.default_rng(0)
    with VideoWriter(d / "no_table.mp4", fps=50, size=(320, 180)) as w:     # a grey hall, no table
        for _ in range(60):
            w.write(np.clip(rng.normal(110, 4, (180, 320, 3)), 0, 255).astype(np.uint8))
    return d / "broken.mp4", d / "no_table.mp4"


@pytest.fixture(scope="session")
def run(clip, bad_videos, tmp_path_factory):
    out = tmp_path_factory.mktemp("annotate_out")
    fix = out / "corrections.csv"
    # stroke 0 relabelled; a row for another video is ignored; one matches no stroke
    fix.write_text("video,stroke,skill,land_x,land_y\n"
                   f"{clip.video.name},0,forehand_push,,\n"
                   "elsewhere.mp4,3,backhand_push,,\n"
                   f"{clip.video.stem},99,backhand_drive,,\n")
    code = annotate.main(["--video", str(clip.video), "--video", str(bad_videos[0]), "--video", str(bad_videos[1]),
                    "--out", str(out), "--corrections", str(fix), "-q"])
    return code, out, json.loads((out / "summary.json").read_text())


def _same_outputs(a, b, stem, review=True):
    names = sorted(p.name for p in (a / stem).glob("shot*.csv"))
    assert any(n.endswith("_track.csv") for n in names)
    assert sorted(p.name for p in (b / stem).glob("shot*.csv")) == names
    for name in names:
        assert (a / stem / name).read_bytes() == (b / stem / name).read_bytes(), name
    if review:            # (the run fixture's has its corrections)
        assert (a / "review.csv").read_bytes() == (b / "review.csv").read_bytes()
    shots = [json.loads((d / "summary.json").read_text())["videos"][0]["shots"] for d in (a, b)]
    assert shots[0] == shots[1]


def test_one_and_two_jobs_give_the_same_outputs(run, clip, tmp_path, monkeypatch):
    # --jobs 2: the ball candidates scanned in a second process (ball2d.scan_worker) fed by pass 1, through the cut,
    # and the 3D fit's stretches shared with a forked child (ball3d.parallel); the default where two cores are
    # free (the run fixture's)
    from pipeline.video_annotation.ball3d import parallel, reconstruct
    _, out, _ = run
    cores = len(os.sched_getaffinity(0))
    assert annotate.default_jobs() == (2 if cores >= 2 else 1)
    calls = []
    solve = reconstruct.solve_stretches

    def spy(tasks, fn, size, jobs=1):
        got = solve(tasks, fn, size, jobs)
        calls.append((jobs, sum(size(t) > 0 for t in tasks), parallel.LAST.child_stretches))
        return got
    monkeypatch.setattr(reconstruct, "solve_stretches", spy)
    one, _ = annotate.run([clip.video], tmp_path / "one", jobs=1)
    assert calls and all(jobs == 1 and child == 0 for jobs, _, child in calls)
    calls.clear()
    two, _ = annotate.run([clip.video], tmp_path / "two", jobs=2)
    assert calls and all(jobs == 2 for jobs, _, _ in calls)
    assert one[0].scan_records == 0
    # every tracked frame's record but each shot's first (no scan there) came from the worker
    tracked = [s for s in two[0].shots if s.status == "ok"]
    assert tracked and two[0].scan_records == sum(s.end - s.start for s in tracked)
    _same_outputs(tmp_path / "one", tmp_path / "two", clip.video.stem)
    _same_outputs(tmp_path / "one", out, clip.video.stem, review=False)


def test_a_worker_that_dies_leaves_one_line_and_the_same_outputs(run, clip, tmp_path, monkeypatch, caplog):
    """The worker killed half-way through the ball pass: one logged line, the
    tracker scans for itself from there, every output whole and the same."""
    import signal

    from pipeline.video_annotation.ball2d import scan_worker

    class Dying(scan_worker.ScanFeed):
        calls = 0

        def __init__(self, *args, **kwargs):        # a short queue: the worker cannot be done by call 40
            super().__init__(*args, **kwargs, ahead=4)

        def get(self, shot, index):
            Dying.calls += 1
            if Dying.calls == 40:
                os.kill(self._proc.pid, signal.SIGKILL)
                self._proc.wait(timeout=10)
            return super().get(shot, index)

    monkeypatch.setattr(annotate, "ScanFeed", Dying)
    caplog.set_level(logging.WARNING)
    _, out, _ = run
    results, _ = annotate.run([clip.video], tmp_path, jobs=2)
    assert Dying.calls > 40 and 0 < results[0].scan_records < Dying.calls
    lines = [r.getMessage() for r in caplog.records if r.name.endswith("scan_worker")]
    assert len(lines) == 1 and "the scan worker ended (exit status -9)" in lines[0]
    _same_outputs(tmp_path, out, clip.video.stem, review=False)
    assert sorted(p.name for p in tmp_path.rglob("*")) == sorted(p.name for p in out.rglob("*")
                                                                 if p.name != "corrections.csv")


def test_end_to_end_outputs(run, clip):
    code, out, summary = run
    assert code == 1          # partial: demonstrations came through, two of the three videos were refused
    art = demo_schema.load(out / "demonstrations.json")
    n = art.meta["n"]
    assert n >= 1 and summary["demonstrations"] == n
    assert art.meta["sources"][0] == str(clip.video) and (art.arrays["match_index"] == 0).all()
    assert (art.arrays["o"][:, 0] < 0).all() and (art.arrays["c"][:, 5] > 0).all()      # mirrored
    assert {r["path"] for r in art.inputs} >= {str(clip.video), str(out / "corrections.csv")}
    rows = list(csv.DictReader((out / "review.csv").open()))
    assert rows and set(annotate.REVIEW_COLUMNS) <= set(rows[0])
    assert sum(r["status"] == "ok" for r in rows) == n
    assert (out / "review_0.png").stat().st_size > 10_000
    video = summary["videos"][0]
    kinds = [s["kind"] for s in video["shots"]]
    assert kinds == ["main", "other", "main"]            # the close-up is not annotated
    for s in video["shots"]:
        if s["kind"] == "main" and s["status"] == "ok":
            assert s["rms_px_median"] < 2.0 and s["calibrated_frames"] == s["end"] - s["start"] + 1
            stem = out / clip.video.stem
            for part in ("track", "trajectory", "events", "players"):
                assert (stem / f"shot{s['index']}_{part}.csv").is_file()


def test_cameras_and_track_csv_by_video_frame(run, clip):
    """shot<k>_cameras.csv: one camera per frame of each calibrated main shot
    (the video's frame index from 0), projecting the table's keypoints within
    2 px of the truth's camera; shot<k>_track.csv: its frame column the same
    index (the detected points within 5 px of the truth's ball at that
    frame, mostly), detected and bridged points told apart."""
    from pipeline.video_annotation.camera import TABLE_KEYPOINTS, read_cameras_csv
    _, out, summary = run
    X = np.array(list(TABLE_KEYPOINTS.values()))
    w, h = clip.size
    shots = [s for s in summary["videos"][0]["shots"] if s["kind"] == "main" and s["status"] == "ok"]
    assert shots
    for s in shots:
        cams = read_cameras_csv(out / clip.video.stem / f"shot{s['index']}_cameras.csv", w, h)
        assert sorted(cams) == list(range(s["start"], s["end"] + 1))
        err = [np.nanmax(np.linalg.norm(cams[f].project(X) - clip.camera(f).project(X), axis=1)) for f in cams]
        assert np.median(err) < 1.0 and np.max(err) < 2.0
        rows = list(csv.DictReader((out / clip.video.stem / f"shot{s['index']}_track.csv").open()))
        frames = np.array([int(r["frame"]) for r in rows])
        assert (np.diff(frames) > 0).all() and s["start"] <= frames[0] and frames[-1] <= s["end"]
        assert {r["kind"] for r in rows} <= {"detected", "bridged"}
        det = [r for r in rows if r["kind"] == "detected"]
        truth_px = clip.arrays["ball_px"][[int(r["frame"]) for r in det]]
        off = np.linalg.norm(np.array([[float(r["u"]), float(r["v"])] for r in det]) - truth_px, axis=1)
        assert np.mean(off < 5.0) > 0.8


def test_against_the_fixture_truth(run):
    _, _, summary = run
    e = summary["videos"][0]["evaluation"]
    # what came through matches the truth (numbers of the current detectors: see the report)
    assert e["strokes_matched"] >= 2
    assert e["bounce_error_m"]["median"] <= 0.05
    assert e["landing_error_m"]["median"] <= 0.10
    assert e["root_error_m"]["x<0"]["median"] <= 0.10 and e["root_error_m"]["x>0"]["median"] <= 0.10
    assert e["hits_within_one_frame"] >= 0.5


def test_manual_correction_wins(run, clip):
    _, out, summary = run
    rows = list(csv.DictReader((out / "review.csv").open()))
    first = next(r for r in rows if r["video"] == clip.video.name and r["stroke"] == "0")
    assert first["skill"] == "forehand_push" and first["label_source"] == "manual"
    assert float(first["confidence"]) == 1.0 and first["auto_skill"] in SKILLS
    problems = summary["videos"][0]["correction_problems"]
    assert len(problems) == 1 and "line 4: matches no stroke" in problems[0]


def test_bad_videos_are_reported_and_skipped(run, bad_videos):
    _, _, summary = run
    broken, no_table = summary["videos"][1], summary["videos"][2]
    assert broken["status"] == "error" and str(bad_videos[0]) in broken["message"]
    assert no_table["status"] == "error" and "no usable main-view shot" in no_table["message"]


def test_nothing_through_exits_non_zero(bad_videos, tmp_path):
    # every input refused: exit 2 (core.cli)
    assert annotate.main(["--video", str(bad_videos[0]), "--video", str(bad_videos[1]), "--out", str(tmp_path), "-q"]) == 2
    assert not (tmp_path / "demonstrations.json").exists()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["demonstrations"] == 0 and len(summary["videos"]) == 2


@pytest.mark.parametrize("text,message", [("stroke,skill\n0,backhand_smash\n", "unknown skill"),
                                          ("stroke,land_x\n0,0.5\n", "column 'skill' or columns")])
def test_bad_corrections_stop_before_any_work(bad_videos, tmp_path, capsys, text, message):
    fix = tmp_path / "fix.csv"
    fix.write_text(text)
    assert annotate.main(["--video", str(bad_videos[0]), "--out", str(tmp_path / "out"), "--corrections", str(fix)]) == 2
    err = capsys.readouterr().err
    assert message in err and str(fix) in err
    assert not (tmp_path / "out" / "summary.json").exists()


def test_help(capsys):
    with pytest.raises(SystemExit) as exc:
        annotate.main(["--help"])
    assert exc.value.code == 0 and "--corrections" in capsys.readouterr().out


def test_rotation_homography_into_the_reference_camera():
    ref = Camera.look_at((0.3, -7.5, 3.5), (0, 0, 0), 1800.0)
    turned = Camera.look_at((0.3, -7.5, 3.5), (0.6, 0.2, -0.1), 2100.0)     # pan, tilt, zoom about the centre
    X = np.array([[0.5, 0.3, 0.4], [-1.2, -0.5, 0.1], [1.3, 0.7, 0.25]])
    for p, q in zip(turned.project(X), ref.project(X)):
        assert np.allclose(annotate.to_reference(ref, turned, *p), q, atol=1e-6)


def test_output_folders_are_safe_and_distinct(tmp_path, monkeypatch):
    # '...mp4' once wrote its CSVs into the parent of --out; two clip.mp4 shared one folder
    seen = []

    def fake(path, out, corrections=None, folder=None, manual=None, jobs=1):
        seen.append(folder)
        return annotate.VideoResult(path, "error", "stub", folder=folder)
    monkeypatch.setattr(annotate, "annotate_video", fake)
    videos = [tmp_path / "a" / "clip.mp4", tmp_path / "b" / "clip.mp4", tmp_path / "...mp4"]
    results, summary = annotate.run(videos, tmp_path / "out")
    assert seen == ["clip", "clip-2", "unnamed"]
    assert [v["folder"] for v in summary["videos"]] == seen
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]          # nothing beside --out


def test_truncated_video_is_partial(clip, tmp_path):
    # a cut-off MP4 used to be "ok" in summary.json with no word about the lost frames
    data = clip.video.read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: int(len(data) * 0.8)])
    out = tmp_path / "out"
    code = annotate.main(["--video", str(cut), "--out", str(out), "-q"])
    video = json.loads((out / "summary.json").read_text())["videos"][0]
    assert code == 1 and video["status"] == "partial"
    assert "truncated file" in video["message"] and f"{video['frames']} of 200 frames decode" in video["message"]
    assert video["frames"] < 200


@pytest.fixture(scope="session")
def manual_run(clip, tmp_path_factory):
    """The clip with manual tables: corners clicked (the truth's, 0.3 px of
    noise) for shot 0, the truth's camera file for shot 2."""
    from pipeline.video_annotation.camera import TABLE_KEYPOINTS, save_camera
    out = tmp_path_factory.mktemp("annotate_manual")
    tables = out / "tables"
    tables.mkdir()
    shots = clip.shots
    rng = np.random.default_rng(0)
    f0 = shots[0]["start"]
    uv = clip.arrays["keypoints_px"][f0]
    vis = clip.arrays["keypoints_visible"][f0]
    points = {k: (uv[j] + rng.normal(0, 0.3, 2)).tolist() for j, k in enumerate(TABLE_KEYPOINTS) if vis[j]}
    w, h = clip.size
    (tables / f"{clip.video.stem}.shot0.corners.json").write_text(json.dumps({"width": w, "height": h,
                                                                               "points": points}))
    save_camera(clip.camera(shots[2]["start"]), tables / f"{clip.video.stem}.shot2.camera.json")
    (tables / "notes.txt").write_text("not a table file: ignored\n")
    code = annotate.main(["--video", str(clip.video), "--out", str(out / "demos"), "--tables", str(tables), "-q"])
    return code, out / "demos", json.loads((out / "demos" / "summary.json").read_text()), tables


def test_manual_tables_win(manual_run, clip):
    from pipeline.video_annotation.camera import TABLE_KEYPOINTS, read_cameras_csv
    code, out, summary, tables = manual_run
    assert code == 0
    shots = {s["index"]: s for s in summary["videos"][0]["shots"]}
    assert shots[0]["camera_source"] == f"manual corners file {clip.video.stem}.shot0.corners.json"
    assert shots[2]["camera_source"] == f"manual camera file {clip.video.stem}.shot2.camera.json"
    assert shots[0]["rms_px_median"] < 1.0 and shots[2]["rms_px_median"] is None
    assert len(summary["manual_tables"]) == 2
    X = np.array(list(TABLE_KEYPOINTS.values()))
    w, h = clip.size
    for k in (0, 2):
        cams = read_cameras_csv(out / clip.video.stem / f"shot{k}_cameras.csv", w, h)
        assert sorted(cams) == list(range(shots[k]["start"], shots[k]["end"] + 1))
        first = cams[shots[k]["start"]]
        # held for the shot: the same camera in every row, near the truth's at the shot's start
        assert all(np.abs(c.project(X) - first.project(X)).max() < 1e-3 for c in cams.values())
        assert np.nanmax(np.linalg.norm(first.project(X) - clip.camera(shots[k]["start"]).project(X), axis=1)) < 2.0
    art = demo_schema.load(out / "demonstrations.json")
    assert {str(tables / f"{clip.video.stem}.shot0.corners.json")} <= {r["path"] for r in art.inputs}


@pytest.mark.parametrize("name,text,message", [
    ("clip.shot0.corners.json", "{not json", "not valid JSON"),
    ("clip.shot0.corners.json", '{"width": 640, "height": 360, "points": {"corner_xneg_yneg": [1, 2]}}',
     "the four corners are needed"),
    ("clip.shot0.corners.json", '{"width": 640, "height": 360, "points": {"corner_a": [1, 2]}}', "unknown keypoint"),
    ("clip.shot0.corners.json", '{"width": 0, "height": 360, "points": {}}', "'width' must be a positive"),
    ("clip.shot1.camera.json", '{"width": 640}', "field 'height' is missing"),
])
def test_bad_manual_tables_stop_before_any_work(bad_videos, tmp_path, capsys, name, text, message):
    tables = tmp_path / "tables"
    tables.mkdir()
    (tables / name).write_text(text)
    out = tmp_path / "out"
    code = annotate.main(["--video", str(bad_videos[0]), "--out", str(out), "--tables", str(tables), "-q"])
    err = capsys.readouterr().err
    assert code == 2 and message in err and name in err and "Traceback" not in err
    assert not out.exists()


def test_two_manual_files_for_one_shot(tmp_path):
    from pipeline.video_annotation.manual_table import ManualTableError, load_manual_tables
    cam = Camera.look_at((0.4, -7.0, 3.5), (0, 0, 0), 1800.0, 1280, 720)
    from pipeline.video_annotation.camera import save_camera
    save_camera(cam, tmp_path / "clip.shot0.camera.json")
    save_camera(cam, tmp_path / "clip.shot0.camera.yaml")
    with pytest.raises(ManualTableError, match="a second manual file for clip shot 0"):
        load_manual_tables(tmp_path)


def _decodes(monkeypatch):
    """Count the passes over a clip (a reader's frame generator that yields more
    than the one frame opening a video decodes)."""
    from pipeline.video_annotation import video_io
    passes = []
    frames = video_io.VideoReader._frames

    def counted(self, *args, **kwargs):
        n = 0
        for f in frames(self, *args, **kwargs):
            n += 1
            if n == 2:
                passes.append(self.path.name)
            yield f
    monkeypatch.setattr(video_io.VideoReader, "_frames", counted)
    return passes


def test_one_decode_splits_the_shots_and_calibrates_them(clip, monkeypatch):
    """Pass 1 (split_and_calibrate): the shots of detect_shots and, in the same
    decode, each long main shot's cameras exactly as calibrate_shot gives
    them over that shot's frames; the close-up is not calibrated."""
    from pipeline.video_annotation.shots import detect_shots
    from pipeline.video_annotation.table_detect import calibrate_shot
    from pipeline.video_annotation.video_io import open_video
    video = open_video(clip.video)
    passes = _decodes(monkeypatch)
    shots, early = annotate.split_and_calibrate(video, video.fps)
    assert len(passes) == 1
    assert shots == detect_shots(video, video.fps)
    assert [s.kind for s in shots] == ["main", "other", "main"]
    long_main = {k for k, s in enumerate(shots)
                 if s.kind == "main" and (s.end - s.start + 1) / video.fps >= annotate.MIN_SHOT_S}
    assert long_main and set(early) == long_main
    for k in long_main:
        cal, times = early[k]
        frames = [f for f in video if shots[k].start <= f.index <= shots[k].end]
        assert times == {f.index: f.time for f in frames}
        again = calibrate_shot(frames, video.fps, every=annotate.CALIBRATE_EVERY)
        assert sorted(cal.cameras) == sorted(again.cameras) and len(cal.cameras) > 0.9 * len(frames)
        for j, cam in cal.cameras.items():
            other = again.cameras[j]
            assert np.array_equal(cam.K, other.K) and np.array_equal(cam.R, other.R) and np.array_equal(cam.t, other.t)
        assert cal.reprojection_rms_px == again.reprojection_rms_px and cal.failures == again.failures
    # skip (a manual table) leaves every shot to the second pass
    assert annotate.split_and_calibrate(video, video.fps, skip=long_main)[1] == {}


def test_one_decode_less_and_the_same_outputs(run, clip, tmp_path, monkeypatch):
    """annotate with pass 1 calibrating the main shots decodes the clip three
    times (shots and tables, ball, players), where the two-pass route (the
    tables after the shots, as --jobs 2 runs it) decodes it four; the CSVs
    and the summary's shot figures are the same."""
    _, out, summary = run
    passes = _decodes(monkeypatch)
    annotate.run([clip.video], tmp_path / "one")
    assert passes.count(clip.video.name) == 3
    passes.clear()
    split = annotate.split_and_calibrate
    # pass 1's cameras dropped: every shot calibrated by the second pass, in a decode of its own
    monkeypatch.setattr(annotate, "split_and_calibrate",
                        lambda video, fps, skip=(), feed=None: (split(video, fps, skip=skip, feed=feed)[0], {}))
    annotate.run([clip.video], tmp_path / "two")
    assert passes.count(clip.video.name) == 4
    names = sorted(p.name for p in (out / clip.video.stem).glob("shot*.csv"))
    assert any(n.endswith("_cameras.csv") for n in names)
    for folder in ("one", "two"):
        got = tmp_path / folder / clip.video.stem
        assert sorted(p.name for p in got.glob("shot*.csv")) == names
        for name in names:
            assert (got / name).read_bytes() == (out / clip.video.stem / name).read_bytes(), (folder, name)
    shots = {folder: json.loads((tmp_path / folder / "summary.json").read_text())["videos"][0]["shots"]
             for folder in ("one", "two")}
    assert shots["one"] == shots["two"]


def test_the_players_blobs_from_the_ball_pass_are_a_pass_of_their_own(clip, tmp_path):
    """Every PLAYER_EVERY-th frame's blobs come from the ball pass's decode, the
    hits' from pass 3 (which stops at a shot's last hit): the same player
    tracks as pass 3 finding them all over the whole shot."""
    import copy

    from pipeline.video_annotation.video_io import open_video
    results, _ = annotate.run([clip.video], tmp_path / "run", jobs=1)
    shots = [s for s in results[0].shots if s.status == "ok" and s.events.hits]
    assert shots
    again = copy.deepcopy(shots)
    annotate._players_pass(open_video(clip.video), again, tmp_path / "run" / clip.video.stem)
    for a, b in zip(shots, again):
        pa, pb = a.players, b.players
        assert len(pa.frames) > 10 and np.array_equal(pa.frames, pb.frames)
        for name in ("roots", "measured", "boxes", "times"):
            assert np.array_equal(getattr(pa, name), getattr(pb, name), equal_nan=name != "measured"), name
        assert sorted(a.info["hit_images"]) == sorted(b.info["hit_images"])
        for k, img in a.info["hit_images"].items():
            assert np.array_equal(img, b.info["hit_images"][k])
