"""The viewer without a browser: artifacts to frames, live play in the world's physics,
the rally recording artifact, MP4 export, the server's file rules and its CLI."""
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import skip_unless_ci

from core.cli import InputError, run_main
from data_schemas import base, eval_cases, rally_recording, reference_motion
from world import scene
from world.referee import AGENT, OPP
from viewer import artifacts, live, world_view
from viewer.__main__ import main


@pytest.fixture(scope="module")
def poser():
    return world_view.Poser()


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    from training.skills.motions import synthetic_library
    return synthetic_library(tmp_path_factory.mktemp("data") / "motions", n_frames=20)


def follow_the_ball(session: live.LiveSession, steps: int = 150) -> dict:
    """A scripted person: blade on the ball's line, swing once it has come past x = 1."""
    frame = None
    for _ in range(steps):
        b, v = session.env.ball.pos[0], session.env.ball.vel[0]
        u = -b[1] / live.REACH_Y
        w = 2 * (b[2] - live.REACH_Z[0]) / (live.REACH_Z[1] - live.REACH_Z[0]) - 1
        session.set_pointer(u, w)
        session.set_swing(b[0] > 1.0 and v[0] > 0)
        frame = session.step()
        if not session.in_play:
            break
    return frame


def write_case(path, pos, vel, land):
    n = 1
    arrays = {"ball_pos": np.array([pos]), "ball_vel": np.array([vel]), "ball_spin": np.zeros((n, 3)),
              "spin_known": np.zeros(n, bool), "landing_point": np.array([land]), "side": np.array([-1]),
              "player": np.array([1]), "residual_net": np.zeros(n), "residual_land": np.zeros(n),
              "rally_id": np.arange(n), "shot_index": np.zeros(n, int)}
    meta = {"n": n, "sources": ["log.csv"], "physics": {"aerodynamics": True}, "max_residual_m": 0.05, "rejected": []}
    return eval_cases.save(path, meta, arrays)


# ----------------------------------------------------------------------------- world view
def test_scene_description_has_every_drawn_part(poser):
    doc = world_view.describe(poser.model)
    names = {g["name"] for g in doc["geoms"]}
    assert {"table_top", "net", "floor", "ball_geom", "agent_paddle_blade", "opp_paddle_blade"} <= names
    assert doc["bodies"][doc["ball_body"]] == scene.BALL_BODY
    top = next(g for g in doc["geoms"] if g["name"] == "table_top")
    assert top["type"] == "box" and top["size"][:2] == pytest.approx([1.37, 0.7625])


def test_motion_track_poses_match_the_reference_bodies(library, poser):
    entries = artifacts.find(library.parent.parent)
    assert [e.kind for e in entries] == ["reference_motion"] * 4
    track = artifacts.track(entries[0], poser)
    motion = reference_motion.load(entries[0].path)
    poses = np.array(track["poses"]).reshape(track["n_frames"], track["n_bodies"], 7)
    agent = poser.players[AGENT]
    # the scene's floor is at FLOOR_Z, the reference motion's at 0
    expect = motion.arrays["body_pos"] + [0, 0, scene.FLOOR_Z]
    assert np.abs(poses[:, agent.body_ids, :3] - expect).max() < 2e-4
    assert track["n_frames"] == 20 and track["fps"] == 30.0 and not track["show_ball"]


def test_clip_track_places_the_capture_beside_the_table(tmp_path, poser):
    from data_schemas import mocap_clip
    n, fps = 240, 120.0      # 2 s at 120 Hz: the track keeps every second frame (60 Hz)
    t = np.arange(n) / fps
    joints = np.zeros((n, 3, 3))
    joints[:, 0] = np.stack([0.5 + 0.1 * t, np.full(n, 2.0), np.full(n, 1.0)], 1)   # root
    joints[:, 1] = joints[:, 0] + [0, 0, 0.5]
    joints[:, 2] = joints[:, 0] - [0, 0, 0.9]
    meta = {"clip": "walk", "source_format": "bvh", "fps": fps, "n_frames": n, "up_axis": "z", "source_up_axis": "y",
            "joint_names": ["hips", "head", "foot"], "parents": [-1, 0, 0], "events": [], "gaps": []}
    rot = np.tile([1.0, 0, 0, 0], (n, 3, 1))
    path = mocap_clip.save(tmp_path / "walk.bvh.json", meta, {"joint_positions": joints, "joint_rotations": rot})
    entries = artifacts.find(None, [path])
    assert [e.kind for e in entries] == ["mocap_clip"]
    track = artifacts.track(entries[0], poser)
    assert track["n_frames"] == 120 and track["fps"] == 60.0 and track["hide_players"]
    assert track["bones"] == [[1, 0], [2, 0]] and track["n_points"] == 3
    points = np.array(track["points"]).reshape(120, 3, 3)
    assert points[:, :, :2].reshape(-1, 2).mean(0) == pytest.approx(artifacts.CLIP_PLACE, abs=1e-3)
    assert points[0, 0, 2] == pytest.approx(1.0 + scene.FLOOR_Z, abs=1e-4)   # the lab floor on the scene's
    assert points[1, 0, 0] - points[0, 0, 0] == pytest.approx(0.1 / 60, abs=2e-4)
    assert len(track["poses"]) == track["n_bodies"] * 7      # one still pose for the scene


def test_a_motion_shows_its_source_capture_found_by_provenance(tmp_path, library, poser):
    from data_schemas import base, mocap_clip, segments
    n, fps = 120, 60.0
    joints = np.zeros((n, 2, 3))
    joints[:, 0] = np.stack([np.arange(n) / fps, np.zeros(n), np.ones(n)], 1)   # the root walks at 1 m/s
    joints[:, 1] = joints[:, 0] + [0, 0, 0.6]
    clip = mocap_clip.save(tmp_path / "c.bvh.json", {
        "clip": "c", "source_format": "bvh", "fps": fps, "n_frames": n, "up_axis": "z", "source_up_axis": "z",
        "joint_names": ["hips", "head"], "parents": [-1, 0], "events": [], "gaps": []},
        {"joint_positions": joints, "joint_rotations": np.tile([1.0, 0, 0, 0], (n, 2, 1))})
    cut = segments.save(tmp_path / "c.segments.json", {"clip": "c", "source": str(clip), "fps": fps, "n_frames": n,
                        "segments": [{"index": 0, "skill": "forehand_drive", "skill_index": 0, "start": 0.5,
                                      "end": 1.5, "contact": None, "start_frame": 30, "end_frame": 90,
                                      "label_source": "manual", "confidence": 1.0}]})
    synthetic = reference_motion.load(artifacts.find(library.parent.parent)[0].path)   # 20 frames at 30 Hz
    motion = reference_motion.save(tmp_path / "m.json", {**synthetic.meta, "segment_index": 0},
                                   synthetic.arrays, inputs=[clip, cut])
    track = artifacts.track(artifacts.entries_of(motion)[0], poser)
    assert track["n_points"] == 2 and track["bones"] == [[1, 0]] and track["title"].endswith("beside it)")
    points = np.array(track["points"]).reshape(20, 2, 3)
    # motion frame k is source frame 30 + 2k: the root advances 2/60 m per motion frame
    assert np.diff(points[:, 0, 0]) == pytest.approx(np.full(19, 2 / 60), abs=1e-4)
    root = synthetic.arrays["root_pos"][:, :2].mean(0)
    assert points[:, :, 1].mean() == pytest.approx(root[1] + artifacts.SOURCE_BESIDE, abs=1e-4)
    # a changed source no longer matches its recorded hash: the motion plays alone
    doc = json.loads(cut.read_text())
    doc["meta"]["segments"][0]["confidence"] = 0.5
    cut.write_text(json.dumps(doc))
    assert artifacts.track(artifacts.entries_of(motion)[0], poser)["points"] is None


def test_demonstrations_show_each_stroke_in_video_order(tmp_path, poser):
    from data_schemas import demonstrations
    n = 3
    o = np.zeros((n, 18))
    o[:, 0], o[:, 6] = -2.0, 2.2
    o[:, 12:15] = [[0.5, 0.1, 0.3], [0.6, 0.2, 0.3], [0.7, 0.3, 0.3]]
    c = np.zeros((n, 7))
    c[np.arange(n), [0, 2, 4]] = 1.0
    c[:, 5:] = [[0.8, 0.3], [1.0, -0.5], [0.1, 0.0]]
    path = demonstrations.save(tmp_path / "demos.json", {
        "n": n, "o_layout": list(demonstrations.O_LAYOUT), "c_layout": list(demonstrations.C_LAYOUT),
        "sources": ["a.mp4", "b.mp4"]}, {"o": o, "c": c, "confidence": np.ones(n),
                                         "stroke_time": np.array([7.5, 3.0, 1.0]), "match_index": np.array([0, 0, 1])})
    track = artifacts.track(artifacts.entries_of(path)[0], poser)
    assert track["n_frames"] == 3 and track["n_points"] == 6 and track["bones"] == [[0, 1], [2, 3], [4, 5]]
    points = np.array(track["points"]).reshape(3, 6, 3)
    # video 0 at 3.0 s, video 0 at 7.5 s, video 1 at 1.0 s
    assert points[:, 4, 0] == pytest.approx([0.6, 0.5, 0.7]) and points[0, 5, :2] == pytest.approx([1.0, -0.5])
    assert track["labels"][0]["text"] == "stroke 1: forehand_smash to (+1.00, -0.50) m, video 0 at 3.0 s"


def test_case_track_flies_the_case_with_the_ball_model(tmp_path, poser):
    path = write_case(tmp_path / "cases.json", [1.4, 0.1, 0.25], [-5.5, -0.2, 1.2], [-0.6, 0.0])
    entries = artifacts.find(None, [path])
    assert [(e.kind, e.index) for e in entries] == [("eval_case", 0)]
    track = artifacts.track(entries[0], poser)
    ball = np.array(track["poses"]).reshape(track["n_frames"], -1, 7)[:, poser.model.body(scene.BALL_BODY).id, :3]
    assert ball[0] == pytest.approx([1.4, 0.1, 0.25])
    assert ball[1, 0] - ball[0, 0] == pytest.approx(-5.5 / artifacts.CASE_FPS, rel=0.05)
    bounce = [label for label in track["labels"] if label["text"].startswith("bounce")]
    assert bounce and float(bounce[0]["text"].split("x ")[1].split(" m")[0]) < 0   # on the agent's half
    assert ball[-1, 2] < 0    # the flight ends on the floor (or after CASE_SECONDS)


def test_bad_artifacts_are_named_or_skipped(tmp_path, library):
    bad = tmp_path / "cases.json"
    write_case(bad, [1.4, 0.1, 0.25], [-5.5, -0.2, 1.2], [-0.6, 0.0])
    doc = json.loads(bad.read_text())
    doc["meta"]["n"] = "two"
    bad.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"cases\.json: meta\.n"):
        artifacts.find(None, [bad])
    with pytest.raises(InputError, match="no such artifact"):
        artifacts.find(None, [tmp_path / "missing.json"])
    other = tmp_path / "notes.json"
    other.write_text('{"schema": "segments"}')
    with pytest.raises(InputError, match="not an artifact the viewer replays"):
        artifacts.find(None, [other])
    # found while scanning DATA: reported and skipped, the good ones kept
    data = library.parent.parent
    (data / "eval_cases").mkdir(exist_ok=True)
    (data / "eval_cases" / "cases.json").write_text(bad.read_text())
    warnings = []
    entries = artifacts.find(data, warn=warnings.append)
    assert len(entries) == 4 and len(warnings) == 1 and warnings[0].count("cases.json") == 1


# ----------------------------------------------------------------------------- live play
def test_pointer_maps_onto_the_plane_behind_the_end_line():
    assert live.pointer_to_paddle(0, -1) == pytest.approx([live.PLANE_X, 0, live.REACH_Z[0]])
    assert live.pointer_to_paddle(1, 1) == pytest.approx([live.PLANE_X, -live.REACH_Y, live.REACH_Z[1]])
    assert live.pointer_to_paddle(5, -7, push=0.2) == pytest.approx([live.PLANE_X - 0.2, -live.REACH_Y, live.REACH_Z[0]])
    rot = live.paddle_rotation()
    assert rot @ rot.T == pytest.approx(np.eye(3)) and np.linalg.det(rot) == pytest.approx(1)
    assert rot[:, 2] @ [-1, 0, 0] == pytest.approx(np.cos(live.TILT))   # the face looks at the agent


def test_a_scripted_person_returns_and_the_referee_scores(tmp_path):
    session = live.LiveSession(seed=1)
    assert session.server == AGENT
    session.serve()
    frame = follow_the_ball(session)
    assert frame["returns"] >= 1                      # the person's blade sent it back over the net
    assert sum(frame["score"]) == 1 and len(session.points) == 1
    assert session.points[0]["winner"] in (AGENT, OPP)
    # the paddle moved with the pointer, from its start on the plane
    blade = np.array([f["paddle"] for f in session.frames])
    assert np.ptp(blade[:, 1]) > 0.05 and blade[:, 0].min() < live.PLANE_X
    # real time with room to spare: one 30 Hz control step in well under 33 ms
    assert np.median(session.step_seconds) < session.env.control_dt / 3


SKILLS_TRAINED = ("forehand_drive", "backhand_push")


@pytest.fixture(scope="module")
def trained_skills(tmp_path_factory):
    """A tiny train-skills run (seconds) with a mixer: what the agent plays with."""
    import torch
    import yaml
    from conftest import tiny_skills_config
    from training.skills import motions, train as train_skills
    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("skills")
    lib = motions.synthetic_library(tmp / "lib", skills=SKILLS_TRAINED, motions_per_skill=1, n_frames=30)
    (tmp / "cfg.yaml").write_text(yaml.safe_dump(tiny_skills_config([*SKILLS_TRAINED, "universal"])))
    assert train_skills.main(["--config", str(tmp / "cfg.yaml"), "--motions", str(lib),
                              "--out", str(tmp / "skills"), "--seed", "4"]) == 0
    return tmp / "skills"


def test_the_agent_plays_with_trained_controllers(tmp_path, trained_skills):
    skills = SKILLS_TRAINED
    trained, untrained = live.LiveSession(skills=trained_skills, seed=1), live.LiveSession(seed=1)
    assert trained.controller.mode == "ours" and trained.controller.skills == skills
    for session in (trained, untrained):
        session.serve()
        for _ in range(20):
            session.step()
    gap = np.abs(trained.frames[-1]["dof_pos"] - untrained.frames[-1]["dof_pos"]).max()
    assert gap > 1e-3     # same seed, same serve: only the policies can move the agent otherwise
    assert np.median(trained.step_seconds) < trained.env.control_dt   # policy and physics in real time
    path = trained.save(tmp_path / "rally.json")
    assert rally_recording.load(path).meta["agent"]["controller"] == str(trained_skills)


def test_a_physics_match_of_two_agents_is_recorded_and_replayed(tmp_path, trained_skills, poser, capsys):
    from data_schemas.skills import SKILLS
    out = tmp_path / "match.json"
    assert run_main(main, ["match", "--skills", str(trained_skills), "--points", "2", "--out", str(out),
                           "--seed", "3"]) == 0
    rec = rally_recording.load(out)
    meta, a = rec.meta, rec.arrays
    assert meta["opponent"] == "humanoid" and meta["source"] == "match" and "paddle_pos" not in a
    assert len(meta["points"]) == a["score"][-1].sum() <= 2
    assert set(np.unique(a["skill"])) <= set(range(len(SKILLS)))
    assert np.abs(a["target"][..., 0]).max() <= 1.37 + 1e-6          # commanded landing points on the table
    # the opponent stands at the far end, the agent at the near one, both moving
    assert a["agent_root_pos"][0, 0] < 0 < a["opp_root_pos"][0, 0] and np.ptp(a["opp_dof_pos"], 0).max() > 0
    track = artifacts.track(artifacts.entries_of(out)[0], poser)
    assert track["n_points"] == 2 and not track["hide_opponent"]
    first = next(label["text"] for label in track["labels"] if label["frame"] == 0)
    assert first.startswith(f"agent {SKILLS[a['skill'][0, 0]]} to ")
    opp = poser.players[OPP]
    poses = np.array(track["poses"]).reshape(track["n_frames"], track["n_bodies"], 7)
    assert poses[:, opp.root_body_id, :3] == pytest.approx(a["opp_root_pos"], abs=1e-4)


def test_recording_round_trip_replay_and_mp4(tmp_path, poser):
    session = live.LiveSession(seed=1)
    session.serve()
    follow_the_ball(session)
    path = session.save(tmp_path / "out" / "rally.json")
    rec = rally_recording.load(path)
    assert rec.meta["n_frames"] == len(session.frames) and rec.meta["opponent"] == "person"
    assert rec.arrays["score"][-1].sum() == 1 and len(rec.meta["points"]) == 1
    assert rec.arrays["ball_pos"][3] == pytest.approx(session.frames[3]["ball"])
    track = artifacts.track(artifacts.entries_of(path)[0], poser)
    assert track["n_frames"] == rec.meta["n_frames"] and track["hide_opponent"]
    assert track["score"][-2:] == rec.arrays["score"][-1].tolist()
    assert np.array(track["paddle"]).reshape(-1, 7)[:, :3] == pytest.approx(rec.arrays["paddle_pos"], abs=1e-4)
    from viewer.export import export_mp4
    import av
    rec_short = tmp_path / "short.json"
    a = {k: v[:12] for k, v in rec.arrays.items()}
    a["score"] = np.zeros((12, 2), int)
    rally_recording.save(rec_short, {**rec.meta, "n_frames": 12, "points": []}, a)
    try:
        video = export_mp4(rec_short, tmp_path / "short.mp4", width=160, height=96)
    except Exception as exc:  # no GL on this machine
        skip_unless_ci(f"no OpenGL backend: {exc}")
    with av.open(str(video)) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    assert len(frames) == 12 and frames[0].shape == (96, 160, 3) and np.std(frames[-1]) > 10


def test_recording_schema_refuses_bad_files(tmp_path):
    n = 4
    arrays = {"time": np.arange(n) / 30, "agent_root_pos": np.zeros((n, 3)),
              "agent_root_quat": np.tile([1.0, 0, 0, 0], (n, 1)), "agent_dof_pos": np.zeros((n, 31)),
              "ball_pos": np.zeros((n, 3)), "score": np.array([[0, 0], [0, 0], [1, 0], [1, 0]]),
              "paddle_pos": np.zeros((n, 3)), "paddle_quat": np.tile([1.0, 0, 0, 0], (n, 1))}
    meta = {"fps": 30.0, "n_frames": n, "source": "live", "agent": {"controller": "default pose"},
            "opponent": "person", "points": [{"frame": 2, "winner": 0, "reason": "floor"}]}
    rally_recording.save(tmp_path / "ok.json", meta, arrays)

    def refused(field, meta=meta, **change):
        bad = {k: v for k, v in {**arrays, **change}.items() if v is not None}
        with pytest.raises(base.SchemaError, match=field):
            rally_recording.save(tmp_path / "bad.json", meta, bad)
        assert not (tmp_path / "bad.json").exists()    # nothing half written

    refused("arrays.time", time=np.array([0, 0.1, 0.05, 0.2]))
    refused("arrays.paddle_pos", paddle_pos=None)
    refused("arrays.agent_root_quat", agent_root_quat=np.tile([1.0, 1, 0, 0], (n, 1)))
    refused("arrays.score", score=np.array([[0, 0], [1, 0], [0, 0], [1, 0]]))
    refused("meta.points", meta={**meta, "points": []})
    refused("meta.points.0.frame", meta={**meta, "points": [{"frame": 9, "winner": 0, "reason": "x"}]})
    refused("arrays.opp_dof_pos", opp_dof_pos=np.zeros((n, 31)))
    refused("arrays.ball_pos", ball_pos=np.full((n, 3), 50.0))


# ----------------------------------------------------------------------------- server, CLI
def test_static_files_stay_inside_the_page_folder():
    from viewer.server import STATIC, static_file
    assert static_file("app.js") == STATIC / "app.js"
    for name in ("../server.py", "/etc/passwd", "vendor/../../server.py", "..\\server.py", "", "nothing.js"):
        assert static_file(name) is None


def test_track_requests_by_number_only(tmp_path, library):
    from viewer.server import ViewerServer
    srv = ViewerServer(artifacts.find(library.parent.parent), tmp_path)
    class Request:
        path = "/api/track?id=../../etc/passwd"
    assert srv.process_request(None, Request).status_code == 404
    Request.path = "/api/track?id=1"
    reply = srv.process_request(None, Request)
    assert reply.status_code == 200 and json.loads(reply.body)["n_frames"] == 20
    Request.path = "/api/artifacts"
    assert [a["id"] for a in json.loads(srv.process_request(None, Request).body)] == [0, 1, 2, 3]


def test_export_from_the_page_writes_under_out_only(tmp_path, library):
    import asyncio
    from viewer.server import ViewerServer
    session = live.LiveSession(seed=1)
    session.serve()
    for _ in range(8):
        session.step()
    recording = session.save(tmp_path / "rec" / "rally.json")
    srv = ViewerServer(artifacts.find(library.parent.parent, [recording]), tmp_path / "out")

    class Socket:
        sent = []

        async def send(self, text):
            self.sent.append(json.loads(text))

    socket = Socket()
    asyncio.run(srv._export(socket, 0))            # a reference motion: refused
    asyncio.run(srv._export(socket, "../x"))       # not a number: refused
    assert [m["type"] for m in socket.sent] == ["error", "error"] and not (tmp_path / "out").exists()
    try:
        asyncio.run(srv._export(socket, len(srv.entries) - 1))
    except Exception as exc:  # no GL on this machine
        skip_unless_ci(f"no OpenGL backend: {exc}")
    if socket.sent[-1]["type"] == "error":
        skip_unless_ci(f"no OpenGL backend: {socket.sent[-1]['text']}")
    assert socket.sent[-1] == {"type": "exported", "file": str(tmp_path / "out" / "rally.mp4")}
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["rally.mp4"]


def test_cli_help_and_one_line_errors(tmp_path, capsys):
    assert run_main(main, ["--help"]) == 0
    assert "replay artifacts" in capsys.readouterr().out
    assert run_main(main, ["export", "--recording", str(tmp_path / "none.json"), "--out", str(tmp_path / "x.mp4")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "none.json: no such recording" in err
    bad = tmp_path / "bad.json"
    bad.write_text("{ not json")
    assert run_main(main, ["--data", str(tmp_path), "--open", str(bad), "--port", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "bad.json" in err


def test_live_session_with_the_interception_agent_returns_a_feed():
    """The agent of live play on planned strokes: serves from the person's side come back.
    Its plans come from a worker process; waited for after each step here (they arrive
    one step late), so that the test does not depend on the machine's load."""
    import torch  # noqa: F401  (the controller's tensors)

    session = live.LiveSession(seed=3, agent="interception")
    assert session.controller_name.startswith("interception")
    returned = 0
    for _ in range(8):
        while session.server != live.OPP:      # the person's serves: the ball flies at the agent
            session.score[live.OPP] += 1
        session.serve()
        for _ in range(60):
            frame = session.step()
            for future, _, _ in list(session.controller.pending.values()):
                future.result(timeout=60)
            if not session.in_play:
                break
        returned += int(frame["returns"] >= 1)
    session.controller.close()
    assert returned >= 2      # the default pose returns none
    with pytest.raises(ValueError, match="unknown agent"):
        live.LiveSession(seed=3, agent="nobody")


def test_terminated_server_closes_its_live_session(tmp_path):
    """SIGTERM (a supervisor, kill) stops the server as Ctrl-C does: exit 0, the live
    session's planning worker gone, no semaphores left for multiprocessing to warn of."""
    import asyncio
    import os
    import signal
    import subprocess
    import sys
    import time

    from websockets.asyncio.client import connect

    server = subprocess.Popen([sys.executable, "-m", "viewer", "--data", str(tmp_path / "data"), "--out",
                               str(tmp_path / "out"), "--port", "0", "--agent", "interception"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              cwd=Path(__file__).resolve().parents[1], env={**os.environ, "TT_PROGRESS": "0"})
    try:
        address = server.stdout.readline().split()[2]

        async def start_live():
            async with connect(address.replace("http", "ws") + "ws") as socket:
                await socket.send(json.dumps({"type": "live"}))
                while json.loads(await socket.recv())["type"] != "live":
                    pass
        asyncio.run(start_live())
        workers = subprocess.run(["pgrep", "-P", str(server.pid)], capture_output=True, text=True).stdout.split()
        assert workers, "the interception agent plans in a worker process"
        server.send_signal(signal.SIGTERM)
        _, err = server.communicate(timeout=60)
    finally:
        server.kill()
    assert server.returncode == 0, err
    assert "leaked semaphore" not in err and "Traceback" not in err, err
    time.sleep(0.5)

    def running(pid):   # gone, or a zombie left for a parent that does not reap
        try:
            return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
        except OSError:
            return False
    assert not [pid for pid in workers if running(pid)], [Path(f"/proc/{pid}/cmdline").read_text() for pid in workers if running(pid)]


def test_live_strategy_chooses_the_agents_strokes():
    """With a strategy, each incoming ball's skill and landing point are its choice."""
    from data_schemas.skills import SKILL_REGISTRY

    class Chooser:
        calls = 0

        def act(self, o, rng):
            assert o.shape == (1, 18)
            Chooser.calls += 1
            c = np.zeros((1, len(SKILL_REGISTRY) + 2))
            c[0, SKILL_REGISTRY.index_of("backhand_push")] = 1.0
            c[0, -2:] = (0.6, 0.2)
            return c

    session = live.LiveSession(seed=3, agent="interception", strategy=Chooser())
    while session.server != live.OPP:
        session.score[live.OPP] += 1
    session.serve()
    for _ in range(20):
        session.step()
    assert Chooser.calls == 1          # once per incoming ball
    index, target = session.command
    assert index == SKILL_REGISTRY.index_of("backhand_push") and np.allclose(target, (0.6, 0.2))
    with pytest.raises(ValueError, match="run.json"):
        live.load_strategy(Path("/nonexistent/run"))
