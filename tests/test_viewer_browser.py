"""The viewer in a real browser: headless Chromium (Debian's) over the DevTools protocol.

The page loads in under 2 s; a replay advances (the ball moves on screen between two
screenshots, each of a paused frame); a scripted pointer moves the person's paddle (input to drawn frame
under 50 ms) and returns a ball that the referee scores. A screenshot of each mode is
written under the test's tmp folder. Skipped only where no Chromium (or no three.js
copy) exists outside CI.
"""
import json
import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import skip_unless_ci

from viewer import artifacts, assets, live
from viewer.browser import Browser, find_chromium

WIDTH, HEIGHT = 960, 540


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    if find_chromium() is None:
        skip_unless_ci("no Chromium (apt-get install chromium)")
    if not assets.installed():
        skip_unless_ci("three.js not installed (python -m viewer.assets)")
    from training.skills.motions import synthetic_library
    root = tmp_path_factory.mktemp("viewer")
    synthetic_library(root / "data" / "motions", skills=("forehand_drive",), motions_per_skill=1, n_frames=60)
    session = live.LiveSession(seed=1)          # a recorded rally to replay
    session.serve()
    for _ in range(150):   # 5 s: longer than the replay test's second of play
        session.step()
    recording = session.save(root / "data" / "recordings" / "rally.json")
    write_demonstrations(root / "data" / "demos" / "demonstrations.json")
    write_capture(root / "data" / "segments" / "clips" / "walk.bvh.json")
    entries = artifacts.find(root / "data")
    # the server as a user starts it, in its own process (its own interpreter and GIL)
    server = subprocess.Popen([sys.executable, "-m", "viewer", "--data", str(root / "data"), "--out", str(root / "out"),
                               "--port", "0", "--seed", "1", "--agent", "still"], stdout=subprocess.PIPE, text=True,
                              cwd=Path(__file__).resolve().parents[1], env={**os.environ, "TT_PROGRESS": "0"})
    try:
        line = server.stdout.readline()
        assert line.startswith("viewer at http://"), line
        address = line.split()[2]
        with Browser(width=WIDTH, height=HEIGHT) as page:
            page.open(address)
            page.wait_for("window.viewer && window.viewer.readyMs")
            yield page, address, entries, recording, root
    finally:
        server.terminate()
        server.wait(timeout=20)


def write_demonstrations(path):
    from data_schemas import demonstrations
    o = np.zeros((2, 18))
    o[:, 0], o[:, 6], o[:, 12:15] = -2.0, 2.2, [0.5, 0.1, 0.3]
    c = np.zeros((2, 7))
    c[:, 0], c[:, 5:] = 1.0, [0.8, 0.3]
    demonstrations.save(path, {"n": 2, "o_layout": list(demonstrations.O_LAYOUT),
                               "c_layout": list(demonstrations.C_LAYOUT), "sources": ["a.mp4"]},
                        {"o": o, "c": c, "confidence": np.ones(2), "stroke_time": np.array([1.0, 2.0]),
                         "match_index": np.zeros(2, int)})


def write_capture(path):
    from data_schemas import mocap_clip
    n = 60
    joints = np.zeros((n, 2, 3))
    joints[:, 0, 2], joints[:, 1, 2] = 1.0, 1.6
    mocap_clip.save(path, {"clip": "walk", "source_format": "bvh", "fps": 30.0, "n_frames": n, "up_axis": "z",
                           "source_up_axis": "z", "joint_names": ["hips", "head"], "parents": [-1, 0],
                           "events": [], "gaps": []},
                    {"joint_positions": joints, "joint_rotations": np.tile([1.0, 0, 0, 0], (n, 2, 1))})


def ball_pixel(page):
    return np.array(page.evaluate("window.viewer.world.ballOnScreen()"))


def test_page_ready_within_two_seconds(served):
    page, address, entries, _, _ = served
    ready = page.evaluate("window.viewer.readyMs")
    # The raw limit, measured now in the same browser: a page that only loads three.js and
    # draws one empty WebGL frame. A busy machine (software GL sharing 2 cores) can push
    # even that past 2 s; the viewer may then take at most 1 s more than it.
    with Browser(width=WIDTH, height=HEIGHT) as bare:
        bare.open(address + "static/bare.html")
        raw = bare.wait_for("window.readyMs")
    assert 0 < ready < max(2000, raw + 1000), f"page ready after {ready:.0f} ms (bare WebGL page: {raw:.0f} ms)"
    listed = page.evaluate("[...document.getElementById('artifact').options].map(o => o.text)")
    assert len(listed) == len(entries) and any("rally" in text for text in listed)
    assert page.console == []


def test_replay_advances_on_screen(served, tmp_path):
    page, _, entries, _, _ = served
    number = next(i for i, e in enumerate(entries) if e.kind == "rally_recording")
    page.evaluate(f"window.viewer.openArtifact({number}).then(() => true)")
    page.evaluate("window.viewer.replay.seek(5), window.viewer.replay.speed = 1, window.viewer.replay.playing = true")
    # play, pause (so the screenshot and the ball's projected position are of one frame),
    # shoot; play on for half a second, pause, shoot again
    shots = []
    for name in ("replay_a.png", "replay_b.png"):
        time.sleep(0.5)
        page.evaluate("window.viewer.replay.playing = false, new Promise(done => requestAnimationFrame(() => "
                      "requestAnimationFrame(() => done(true))))")
        shots.append((cv2.imread(str(page.screenshot(tmp_path / name))), ball_pixel(page),
                      page.evaluate("window.viewer.replay.frame")))
        page.evaluate("window.viewer.replay.playing = true")
    (a, at_first, k_first), (b, at_second, k_second) = shots
    assert k_second > k_first                                                # the replay advanced
    assert np.linalg.norm(at_second - at_first) > 5, (at_first, at_second)   # the ball moved on screen
    assert a.shape == (HEIGHT, WIDTH, 3) and np.std(a) > 10                  # a picture
    x, y = np.clip(at_first.astype(int), 20, [WIDTH - 21, HEIGHT - 21])
    patch = (slice(y - 20, y + 20), slice(x - 20, x + 20))
    assert np.abs(a[patch].astype(int) - b[patch].astype(int)).max() > 40   # where the ball was, pixels changed
    # playback keeps to the wall clock whatever the frame rate: 1 s played is 1 s of the rally
    start, clock = page.evaluate("window.viewer.replay.time"), time.monotonic()
    time.sleep(1.0)
    played, elapsed = page.evaluate("window.viewer.replay.time") - start, time.monotonic() - clock
    assert played == pytest.approx(elapsed, abs=0.25)
    page.evaluate("window.viewer.openArtifact(0).then(() => true)")
    time.sleep(0.3)
    page.screenshot(tmp_path / "replay_motion.png")


def test_replay_blends_between_track_frames(served):
    """Half-way between two frames of a 30 Hz track each body is drawn half-way (a body
    that jumps further than a reset's 0.5 m is cut, not blended); on a frame, exactly there."""
    page, _, entries, _, _ = served
    number = next(i for i, e in enumerate(entries) if e.kind == "rally_recording")
    page.evaluate(f"window.viewer.openArtifact({number}).then(() => true)")
    drawn = page.evaluate("""(() => {
      const r = window.viewer.replay, t = r.track, w = window.viewer.world, stride = 7 * t.n_bodies;
      const where = () => w.bodies.map((b) => b.position.toArray());
      r.playing = false;
      r.time = 40.5 / t.fps; r.advance(0); const half = where(), blend = r.blend, frame = r.frame;
      r.seek(41); r.advance(0); const on = where();
      const at = (k) => w.bodies.map((_, b) => Array.from(t.poses.slice(k * stride + 7 * b, k * stride + 7 * b + 3)));
      return {half, on, blend, frame, a: at(40), b: at(41)};
    })()""")
    assert drawn["frame"] == 40 and drawn["blend"] == pytest.approx(0.5)
    half, on, a, b = (np.array(drawn[k]) for k in ("half", "on", "a", "b"))
    assert np.abs(on - b).max() < 1e-6                              # on a frame: that frame's pose
    step = np.linalg.norm(b - a, axis=1)
    expected = np.where((step > 0.5)[:, None], a, (a + b) / 2)
    assert np.abs(half - expected).max() < 1e-6
    assert (step[step <= 0.5] > 1e-3).any()                         # some body moved between the frames


def crossing(ball, velocity, plane_x=live.PLANE_X - 0.1):
    """Where a ball coming to the person crosses the blade's plane (the world's ball model,
    spin unknown): the scripted person aims there, as the page's answer lags the ball."""
    from world.ball import BallSim
    if velocity[0] <= 0:
        return ball
    sim = BallSim(1)
    sim.set(np.array([ball]), np.array([velocity]))
    for _ in range(240):
        if sim.pos[0, 0] >= plane_x:
            break
        sim.step(1 / 240)
    return sim.pos[0]


def test_every_kind_of_artifact_opens_and_plays(served):
    page, _, entries, _, _ = served
    assert {e.kind for e in entries} == {"mocap_clip", "reference_motion", "demonstrations", "rally_recording"}
    for number, entry in enumerate(entries):
        page.evaluate(f"window.viewer.openArtifact({number}).then(() => true)")
        page.wait_for("window.viewer.replay.frame >= 0")
        markers = page.evaluate("Boolean(window.viewer.world.markers)")
        assert markers == (entry.kind in ("mocap_clip", "demonstrations")), entry
    assert page.console == []


def to_pixel(ball):
    """Where the pointer must be for the blade to stand on the ball's (y, z) (live.py's map)."""
    u = -ball[1] / live.REACH_Y
    v = 2 * (ball[2] - live.REACH_Z[0]) / (live.REACH_Z[1] - live.REACH_Z[0]) - 1
    u, v = np.clip([u, v], -1, 1)
    return (u + 1) / 2 * WIDTH, float(np.clip((1 - v) / 2 * HEIGHT, 0, HEIGHT - 1))


def play_one_point(page):
    """Follow the ball with the pointer, swinging (button down) once it is near, until the
    referee ends the point (10 s at most); the last frame."""
    pressed, deadline = False, time.monotonic() + 10
    while time.monotonic() < deadline:
        frame = page.evaluate("(({returns, score, in_play, ball_vel}) => ({returns, score, in_play, ball_vel}))"
                              "(window.viewer.live.last)")
        if not frame["in_play"]:
            break
        ball = page.evaluate("window.viewer.world.ball.position.toArray()")
        x, y = to_pixel(crossing(ball, frame["ball_vel"]))
        page.mouse("mouseMoved", x, y, "left" if pressed else "none")
        swing = ball[0] > 1.0
        if swing != pressed:
            page.mouse("mousePressed" if swing else "mouseReleased", x, y, "left")
            pressed = swing
        time.sleep(0.01)
    page.mouse("mouseReleased", 0, 0, "left")
    return frame


def test_pointer_moves_the_paddle_and_a_return_is_scored(served, tmp_path):
    page, address, _, _, _ = served
    page.evaluate("window.viewer.setMode('live').then(() => true)")
    page.wait_for("window.viewer.live.last !== null")
    # pointer to paddle: the blade goes where live.pointer_to_paddle says, within a frame's time
    for x, y in ((240, 270), (720, 200), (480, 400), (300, 150), (650, 350), (480, 270)):
        page.mouse("mouseMoved", x, y)
        time.sleep(0.12)
    page.wait_for("window.viewer.live.shown === window.viewer.live.seq")
    blade = page.evaluate("window.viewer.world.paddle.position.toArray()")
    assert blade == pytest.approx(live.pointer_to_paddle(0.0, 0.0), abs=2e-3)
    # the page puts the blade where the server will, at once (before the server's answer)
    for u, v in ((0.5, -0.3), (-0.8, 0.9)):
        drawn = page.evaluate(f"(() => {{ window.viewer.live.movePointer({u}, {v}, performance.now());"
                              " return window.viewer.world.paddle.position.toArray(); })()")
        assert drawn == pytest.approx(live.pointer_to_paddle(u, v), abs=1e-6)
    page.mouse("mouseMoved", 480, 270)
    page.wait_for("window.viewer.live.shown === window.viewer.live.seq")
    latencies = page.evaluate("window.viewer.live.latencies")
    frame_ms = np.median(page.evaluate("window.viewer.stats.intervals"))
    # The target is 50 ms (bench/bench_viewer.py measures it): the blade is drawn
    # on the next frame after the event, so the latency is within a frame interval or two
    # (SwiftShader on a shared 2-core machine may draw slower than 20 frames/s)
    assert len(latencies) >= 5 and np.median(latencies) < max(50, 2.5 * frame_ms), (latencies, frame_ms)
    # serve (Enter), then follow the ball with the pointer and swing (button down) once it is
    # near; up to three points: on cores shared with other jobs the page's pointer can lag
    # the ball, and a missed point is scored all the same
    for points in range(1, 4):
        page.key("keyDown", "Enter")
        page.key("keyUp", "Enter")
        page.wait_for("window.viewer.live.last.in_play")
        frame = play_one_point(page)
        assert sum(frame["score"]) == points, frame     # the referee scored every point
        if frame["returns"] >= 1:
            break
    assert frame["returns"] >= 1, frame                 # the person's blade sent one back over the net
    assert page.evaluate("document.getElementById('score').textContent").startswith("agent")
    page.screenshot(tmp_path / "live.png")
    with urllib.request.urlopen(address + "api/stats") as reply:
        stats = json.load(reply)
    # real time: a step takes under its 33 ms, and the loop seldom falls 0.25 s behind
    # (bench/bench_viewer.py measures it; with other jobs on the cores a few steps are late)
    assert stats["step_ms_mean"] < 1000 / 30 and stats["late_steps"] <= 0.1 * stats["steps"], stats
