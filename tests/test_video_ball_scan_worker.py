"""The ball candidates' scan in a worker process (ball2d.scan_worker): the
tracker that adopts its records tracks exactly as one that scans itself,
through a pan over lettering and a cut, whether the plan comes at once or
frame by frame as a first pass settles them; the records' bytes round-trip; a
worker that fails, or dies half-way, leaves the tracker scanning for itself
with one logged line and the same result; a shot the worker stops scanning
is scanned by its tracker from there; the records' queue stays bounded."""
from __future__ import annotations

import logging
import os
import signal
import time

import cv2
import numpy as np
import pytest

from pipeline.video_annotation.ball2d import scan_worker
from pipeline.video_annotation.ball2d.candidates import CandidateDetector, ScanRecord
from pipeline.video_annotation.ball2d.tracker import BallTracker
from pipeline.video_annotation.video_io import open_video
from world.video_writer import VideoWriter

W, H, FPS = 1280, 720, 25
N = 24
CUT = 16           # the scene changes at this frame (a shot cut inside the clip)


def _scene(seed):
    rng = np.random.default_rng(seed)
    img = np.full((H + 40, W + 400, 3), 45 + 100 * seed, np.uint8)
    for _ in range(90):
        x, y = int(rng.integers(0, W + 380)), int(rng.integers(20, H + 30))
        text = "".join(rng.choice(list("WTTSMASHSPORT01"), 3))
        cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (235, 235, 235), 2, cv2.LINE_AA)
    return img


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """A pan over lettering with a ball flying through it, cut to another scene at CUT."""
    path = tmp_path_factory.mktemp("scan_worker") / "pan.mp4"
    scenes = (_scene(0), _scene(1))
    with VideoWriter(path, fps=FPS, size=(W, H), crf=18) as writer:
        for i in range(N):
            m = np.float32([[1, 0, -3.0 * i], [0, 1, 0]])
            img = cv2.warpAffine(scenes[i >= CUT], m, (W, H), flags=cv2.INTER_LINEAR)
            k = i % CUT
            cv2.circle(img, (int(300 + 22 * k), int(200 + 9 * k + 0.6 * k * k)), 5, (250, 250, 250), -1, cv2.LINE_AA)
            writer.write(img)
    return path


@pytest.fixture(scope="module")
def here(clip):
    """The tracker over the clip scanning for itself."""
    return _track(clip)


def _track(path, feed=None, shot=0, first=0):
    """The tracker over the clip from frame ``first``: its points by frame and its candidate counts."""
    video = open_video(path)
    tracker = BallTracker(video.width, video.height, video.fps)
    points, counts = {}, []
    for f in video:
        if f.index < first:
            continue
        record = feed.for_tracker(tracker, shot, f.index) if feed is not None else None
        det = tracker.update(f.image, f.time, f.index, scan=record)
        counts.append(len(tracker.candidates))
        for k in tracker.retracted:
            points.pop(k, None)
        for d in tracker.recovered + ([det] if det is not None else []):
            points[d.index] = (d.kind, d.u, d.v, d.conf)
    return points, counts


def _planned(feed, shots):
    """The feed told the whole plan at once: [(shot, first, last frame), ...]."""
    shots = sorted(shots, key=lambda s: s[1])
    for n, (k, first, last) in enumerate(shots):
        feed.start_shot(k, first)
        if n + 1 == len(shots) or shots[n + 1][1] > last + 1:
            feed.stop_shot(k, last + 1)      # the frames after it, up to the next shot: not scanned
    feed.end(max((s[2] for s in shots), default=-1))
    return feed


def test_adopted_scans_track_as_scanning_here(clip, here):
    here, counts_here = here
    assert len(here) >= 8 and max(counts_here) >= 1          # the ball is tracked at all
    with _planned(scan_worker.ScanFeed(clip, W, H), [(0, 0, N - 1)]) as feed:
        adopted, counts = _track(clip, feed)
        assert feed.active and feed.adopted == N - 1          # every frame but the first (the cut: a record too)
    assert adopted == here and counts == counts_here


def test_records_round_trip(clip):
    detector = CandidateDetector(W, H)
    records = []
    for f in open_video(clip):
        small = detector.reduce(f.image)
        if not detector.started:
            detector.start(small)
            continue
        scan = detector.scan(f.image, small)
        if scan is None:
            detector.reset()
            detector.start(small)
        else:
            detector.remember(scan)
        records.append(ScanRecord.of(detector, scan))
    assert sum(r.cut for r in records) == 1 and any(r.panning for r in records)
    for i, rec in enumerate(records):
        kind, shot, index, back = scan_worker.decode(scan_worker.encode(3, i + 1, rec))
        assert (shot, index, back.cut) == (3, i + 1, rec.cut)
        if rec.cut:
            continue
        assert back.candidates == rec.candidates and back.panning == rec.panning
        assert np.array_equal(back.moving, rec.moving) and back.moving.dtype == np.uint8
        for a, b in zip((*back.shifts, back.motion), (*rec.shifts, rec.motion)):
            assert (a is None and b is None) or np.array_equal(a, b)
    kind, shot, index, back = scan_worker.decode(scan_worker.encode(1, 0, None))
    assert (kind, shot, index, back) == (b"strt", 1, 0, None)


def test_a_failed_worker_leaves_the_tracker_scanning(clip, here, tmp_path, caplog):
    here, _ = here
    with _planned(scan_worker.ScanFeed(tmp_path / "missing.mp4", W, H), [(0, 0, N - 1)]) as feed:
        again, _ = _track(clip, feed)
        assert not feed.active and feed.adopted == 0
    assert again == here
    assert "ball scan worker" in caplog.text and "missing.mp4" in caplog.text


def test_records_of_shots_not_tracked_are_passed_over(clip):
    """A shot annotate does not track (no table) is scanned by the worker too: its records are skipped."""
    with _planned(scan_worker.ScanFeed(clip, W, H), [(0, 0, 5), (1, 6, N - 1)]) as feed:
        points, _ = _track(clip, feed, shot=1, first=6)
        assert feed.active and feed.adopted == N - 6 - 1
    # the same as a tracker over frames 6 on that scans itself
    own, _ = _track(clip, first=6)
    assert points == own


def test_the_plan_frame_by_frame_gives_the_same_track(clip, here):
    """As annotate's first pass feeds it: the shot's start, then each frame as it is settled."""
    here, counts_here = here
    with scan_worker.ScanFeed(clip, W, H) as feed:
        feed.start_shot(0, 0)
        for i in range(N):
            feed.settle(i)
            time.sleep(0.01)               # the worker waits for frames not yet settled
        feed.end(N - 1)
        adopted, counts = _track(clip, feed)
        assert feed.active and feed.adopted == N - 1
    assert adopted == here and counts == counts_here


def test_a_shot_the_worker_stops_scanning_is_scanned_by_its_tracker(clip, here):
    here, counts_here = here
    with scan_worker.ScanFeed(clip, W, H) as feed:
        feed.start_shot(0, 0)
        feed.stop_shot(0, 9)               # "not the main view so far" at frame 9
        feed.end(N - 1)
        adopted, counts = _track(clip, feed)
        assert feed.active and feed.adopted == 8       # frames 1-8 adopted, 9 on scanned here
    assert adopted == here and counts == counts_here


def test_a_worker_that_dies_half_way_leaves_one_line_and_the_same_track(clip, here, caplog):
    here, counts_here = here
    caplog.set_level(logging.WARNING, logger="pipeline.video_annotation.ball2d.scan_worker")
    with scan_worker.ScanFeed(clip, W, H, ahead=4) as feed:
        feed.start_shot(0, 0)
        feed.end(N - 1)
        assert feed.get(0, 0) is None and feed.get(0, 1) is not None
        os.kill(feed._proc.pid, signal.SIGKILL)
        feed._proc.wait(timeout=10)
        tracker_points, counts = _track(clip, feed)
        assert not feed.active
    assert tracker_points == here and counts == counts_here
    lines = [r for r in caplog.records if r.name.endswith("scan_worker")]
    assert len(lines) == 1 and "ended" in lines[0].getMessage() and "exit status -9" in lines[0].getMessage()


def test_the_records_queue_is_bounded(clip, here):
    """A tracker that does not read: the worker blocks once ``ahead`` records wait."""
    here, _ = here
    with _planned(scan_worker.ScanFeed(clip, W, H, ahead=3), [(0, 0, N - 1)]) as feed:
        deadline = time.monotonic() + 60
        while feed._queue.qsize() < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)                    # time for far more frames than the queue holds
        assert feed._queue.qsize() == 3 and feed._proc.poll() is None
        adopted, _ = _track(clip, feed)    # then everything comes through, in order
        assert feed.active and feed.adopted == N - 1
    assert adopted == here


def test_the_worker_refuses_bad_arguments():
    import subprocess
    import sys
    done = subprocess.run([sys.executable, "-m", "pipeline.video_annotation.ball2d.scan_worker", "x"],
                          capture_output=True, text=True, cwd=scan_worker._ROOT)
    assert done.returncode == 2 and done.stdout == "" and len(done.stderr.strip().splitlines()) == 1
