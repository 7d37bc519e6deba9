"""The TT3D benchmark reader (pipeline.video_annotation.tt3d) on small files
written here, and on the real benchmark when it is present (TT3D_ROOT, default
/work/data/tt3d/data/evaluation; skipped otherwise)."""
import os
from pathlib import Path

import numpy as np
import pytest

from pipeline.video_annotation import tt3d
from world.scene import TABLE_LENGTH

YAML = "rvec: [1.3574, -1.3785, 1.1363]\ntvec: [-0.0297, 0.3765, 4.4970]\nf: 1283.4\nw: 1280\nh: 720\n"
HEADER = "Timestamp,X,Y,Z,u,v,l,theta\n"
REAL = Path(os.environ.get("TT3D_ROOT", "/work/data/tt3d/data/evaluation"))


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_camera_frame_and_principal_point(tmp_path):
    cam = tt3d.read_camera(write(tmp_path, "side.yaml", YAML))
    assert (cam.cx, cam.cy) == (640.0, 360.0)           # TT3D's w / 2, h / 2
    # a point along TT3D's y (the table's length) is along our x: the table's
    # far end (our x = +L/2) projects where TT3D's (0, L/2, 0) projects
    import cv2
    R_tt = cv2.Rodrigues(np.array([1.3574, -1.3785, 1.1363]))[0]
    p_tt = np.array([0.0, TABLE_LENGTH / 2, 0.0])
    xc = R_tt @ p_tt + np.array([-0.0297, 0.3765, 4.4970])
    expected = 1283.4 * xc[:2] / xc[2] + (640, 360)
    np.testing.assert_allclose(cam.project(np.array([TABLE_LENGTH / 2, 0.0, 0.0])), expected, atol=1e-9)
    # the camera is above the table, on the side (|y| large, x small in our frame)
    assert cam.centre[2] > 1.0 and abs(cam.centre[1]) > 3 * abs(cam.centre[0])


def test_track_converted_to_table_frame(tmp_path):
    p = write(tmp_path, "007.csv", HEADER + "0.0,0.1,1.2,0.3,10,20,5,0.1\n0.04,0.2,1.0,0.35,11,21,5,0.1\n")
    tr = tt3d.read_track(p)
    assert tr.name == "007"
    np.testing.assert_allclose(tr.times, [0.0, 0.04])
    np.testing.assert_allclose(tr.uv, [[10, 20], [11, 21]])
    np.testing.assert_allclose(tr.truth[0], [1.2, -0.1, 0.3])     # ours = (y, -x, z)


@pytest.mark.parametrize("text, message", [
    ("rvec: [1, 2]\ntvec: [0, 0, 4]\nf: 1000\nw: 1280\nh: 720\n", "rvec must be a list of 3"),
    ("rvec: [1, 2, 3]\nf: 1000\nw: 1280\nh: 720\n", "field 'tvec' missing"),
    ("rvec: [1, 2, 3]\ntvec: [0, 0, 4]\nf: -5\nw: 1280\nh: 720\n", "f must be a positive number"),
    ("rvec: [1, 2, 3]\ntvec: [0, 0, 4]\nf: abc\nw: 1280\nh: 720\n", "line 3: f = 'abc' is not a number"),
    ("rvec: [1, 2, 3]\ntvec: [0, 0, 4]\nf: 1000\nw: 1280.5\nh: 720\n", "whole pixels"),
    ("rvec [1, 2, 3]\n", "line 1: expected 'key: value'"),
])
def test_bad_camera(tmp_path, text, message):
    p = write(tmp_path, "cam.yaml", text)
    with pytest.raises(tt3d.TT3DError, match=message) as info:
        tt3d.read_camera(p)
    assert str(p) in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("text, message", [
    ("", "empty file"),
    ("Timestamp,X,Y,Z,u\n0,0,0,0,1\n", "column.s. v missing"),
    (HEADER + "0,0,0,0,1,2,3,4\n0.04,0,0,0,1,2\n", "line 3: 6 fields"),
    (HEADER + "0,0,0,0,1,2,3,4\n0.04,0,0,0,x,2,3,4\n", "line 3: u = 'x' is not a number"),
    (HEADER + "0,0,0,0,1,2,3,4\n0.04,0,0,0,nan,2,3,4\n", "line 3: u = 'nan' is not finite"),
    (HEADER + "0,0,0,0,1,2,3,4\n0,0,0,0,1,2,3,4\n", "line 3: times must increase strictly"),
    (HEADER + "0,0,0,0,1,2,3,4\n", "1 sample"),
])
def test_bad_track(tmp_path, text, message):
    p = write(tmp_path, "001.csv", text)
    with pytest.raises(tt3d.TT3DError, match=message) as info:
        tt3d.read_track(p)
    assert str(p) in str(info.value)


def test_missing_files(tmp_path):
    with pytest.raises(tt3d.TT3DError, match="cannot read"):
        tt3d.read_camera(tmp_path / "none.yaml")
    with pytest.raises(tt3d.TT3DError, match="not a folder"):
        tt3d.track_paths(tmp_path, "side", noisy=False)
    (tmp_path / "side").mkdir()
    with pytest.raises(tt3d.TT3DError, match="no track CSV"):
        tt3d.track_paths(tmp_path, "side", noisy=True)
    with pytest.raises(tt3d.TT3DError, match="unknown view"):
        tt3d.track_paths(tmp_path, "top", noisy=True)


@pytest.mark.skipif(not (REAL / "side.yaml").exists(), reason="TT3D benchmark not present")
@pytest.mark.parametrize("view", tt3d.VIEWS)
def test_real_benchmark_reprojects_exactly(view):
    """The noise-free tracks are the truth projected through the camera: the
    reader's frame change and principal point reproduce them to 1e-6 px."""
    cam = tt3d.read_camera(REAL / f"{view}.yaml")
    paths = tt3d.track_paths(REAL, view, noisy=False)
    assert len(paths) == 139
    for p in paths[:10]:
        tr = tt3d.read_track(p)
        assert np.abs(cam.project(tr.truth) - tr.uv).max() < 1e-6
        assert np.abs(tr.truth[:, 0]).max() < 3.0        # along the table is our x


def test_bench_end_to_end_on_a_written_benchmark(tmp_path, capsys):
    """bench/bench_tt3d.py on a one-track benchmark written here in TT3D's
    own frame and principal point (our ball model's flight, a TT3D-like side
    camera): the reader's conversions and the fit put the ball within 3 cm."""
    import importlib.util
    import json

    import cv2

    from pipeline.video_annotation.camera import Camera
    from world.ball import BallParams, rollout

    cam = Camera.look_at((0.1, -4.3, 1.3), (0, 0, 0.2), 1280.0)
    R_tt = cam.R @ tt3d.TT_TO_TABLE                  # TT3D's rotation: ours R = R_tt M^T
    rvec = cv2.Rodrigues(R_tt)[0].ravel()
    def numbers(values):
        return ", ".join(f"{float(v)!r}" for v in values)
    (tmp_path / "side.yaml").write_text(f"rvec: [{numbers(rvec)}]\ntvec: [{numbers(cam.t)}]\n"
                                        "f: 1280.0\nw: 1280\nh: 720\n")
    _, traj = rollout(np.array([[-1.9, 0.1, 0.35, 7.0, -0.5, 1.15, 0, -300, 0]]), BallParams(), duration=0.6,
                      dt=1 / 25)
    times, truth = traj[:, 0, 0], traj[:, 0, 1:4]
    tt_cam = Camera(cam.width, cam.height, cam.fx, cam.fy, 640.0, 360.0, cam.R, cam.t)   # TT3D's w / 2, h / 2
    uv = tt_cam.project(truth)
    truth_tt = truth @ tt3d.TT_TO_TABLE                # theirs = M^T ours
    (tmp_path / "side_no_noise").mkdir()
    rows = [HEADER.strip()] + [numbers([t, *p, *q, 5.0, 0.0]).replace(" ", "") for t, p, q in zip(times, truth_tt, uv)]
    (tmp_path / "side_no_noise" / "001.csv").write_text("\n".join(rows) + "\n")
    spec = importlib.util.spec_from_file_location("bench_tt3d", Path(__file__).parents[1] / "bench" / "bench_tt3d.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "scores.json"
    assert bench.main(["--root", str(tmp_path), "--views", "side", "--noise", "clean", "--json", str(out)]) == 0
    score = json.loads(out.read_text())["tracks"]["side/clean"][0]
    assert not score["failed"] and score["error_m"] < 0.03
    assert bench.main(["--root", str(tmp_path / "none")]) == 2
    assert "side.yaml: cannot read" in capsys.readouterr().err


@pytest.mark.skipif(not (REAL / "back.yaml").exists(), reason="TT3D benchmark not present")
def test_real_long_lob_from_the_back_is_found():
    """Track 015 of the noisy back view, a 1.1 s lob with its bounce near the end: its
    right start reprojects worse than the mirror ones (a floor bounce 3-5 m beyond the
    table) until fitted; the multi-start fit must still find it (was 5.2 m off)."""
    from pipeline.video_annotation.ball3d.reconstruct import reconstruct_ball_3d
    cam = tt3d.read_camera(REAL / "back.yaml")
    track = tt3d.read_track(next(p for p in tt3d.track_paths(REAL, "back", noisy=True) if p.stem == "015"))
    traj = reconstruct_ball_3d(cam, track.times, track.uv)
    assert np.linalg.norm(traj.pos - track.truth, axis=1).mean() < 0.5
    assert len(traj.bounces) == 1 and abs(traj.bounces[0].position[0]) < TABLE_LENGTH / 2
