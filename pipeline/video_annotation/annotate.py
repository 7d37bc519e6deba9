"""The annotate stage: broadcast videos -> strategy demonstrations (o, c).

    python -m pipeline.video_annotation.annotate --video PATH [--video ...] --out DIR
                                                 [--corrections CSV] [--seed N] [--jobs 1|2]

Without --video: the built-in sample, a synthetic broadcast clip
(``pipeline.fixtures.video``, side view, 720p, 6 s, a cut to a close-up and
back) generated into ``<data>/sample/video/`` if missing. Default --out:
``<data>/demos``.

Per video (``annotate_video``), streaming: at most one decoded frame is held,
plus small per-frame records (cameras, ball detections, player blobs) and
the downscaled frames at the hits for the review sheet.
  pass 1  ``shots.detect_shots``: cuts and main-view shots, and in the same
          decode (``split_and_calibrate``) each shot's
          per-frame cameras (``table_detect.calibrate_shot``, fed frame by
          frame) where its first DECIDE_SAMPLES table scores say main view
          and the shot's scores stay so (the same cameras as a pass of their
          own: the same frames in order);
  pass 2  per main shot, in one decode: ``table_detect.calibrate_shot``
          for the main shots pass 1 did not calibrate (none when every one
          looked main from its start: then no decode); then, in a second decode,
          ``ball2d.tracker.BallTracker`` (2D ball) with each frame's camera
          (``ball2d.gate``: candidates where a ball can be and as big as
          one there, tracks judged ballistic; a decode costs far less than
          tracking, see bench/bench_video_labels.py);
          with --jobs 2 (the default where two cores are free to this
          process, ``default_jobs``) each frame's candidate scan, which
          needs only the frames and the shots' starts, comes from
          ``ball2d.scan_worker``: a process started before pass 1 that
          decodes and scans each frame as pass 1 settles it, while this one
          finds the shots and calibrates their tables (the same records, so
          the same track; memory bounded by its queue of AHEAD frames);
          then ``ball3d.reconstruct_ball_3d`` (with --jobs 2 its stretches
          between sure cuts shared with a forked child, ``ball3d.parallel``:
          the worker is done by then) on the detected points (the
          tracker's bridged points are its predictions, not measurements),
          all in one reference camera, the shot's first calibrated one (the
          broadcast camera pans, tilts and zooms about a fixed centre, so
          each frame's point maps into it by the rotation homography
          K_ref R_ref R_k^T K_k^-1), cut at the hits the 2D track shows
          (``events.hits_2d``; ball3d's own segmentation does the rest: it
          misses fast hits), then ``events.find_events`` with those 2D hits
          (their times for the hits of the flights, and the hit where two
          flights poorly fixed in depth do not meet: end-on views);
          ShotResult keeps the 2D hit times (``hits_2d``) and the
          trajectory for bench/bench_events.py;
  pass 3  per main shot: ``players.PlayerFinder`` blobs with the frame's
          camera every PLAYER_EVERY frames (players move slowly; a blob
          search costs about what a frame's decode and ball tracking do;
          found in pass 2b's decode, whose images are converted already)
          and at the hits, whose frames are kept downscaled for the review
          sheet (this decode stops at a shot's last hit);
          ``players.track_players``, then ``demonstrations``:
          strokes, automatic skill, the corrections.
A bad video (unreadable, no main shot) or shot (too short, no table, no ball
track) gets a one-line message in the log and in summary.json; the others
still come through. Exit code 0 when at least one demonstration was
written, 1 when none (all inputs bad), 2 for bad arguments or a bad
corrections file.

Outputs in --out:
    demonstrations.json / .npz    data_schemas.demonstrations (atomic, validated,
                                  provenance: every video and the corrections file)
    review.csv                    one row per stroke (REVIEW_COLUMNS): what a person checks
    review_<n>.png                the review sheet, pages of SHEET_TILES tiles: the frame
                                  at each hit with the table outline of its camera, the
                                  ball track around the hit, the players' boxes, the label
    summary.json                  per video and shot: status, message, counts, calibration
                                  rms; with a fixture's truth beside the video
                                  (<stem>.truth.json) also the evaluation against it
    <video stem>/shot<k>_cameras.csv     per frame with a camera: frame (the video's index
                                         from 0), fx fy cx cy k1 rx ry rz tx ty tz (camera.cameras_csv)
    <video stem>/shot<k>_track.csv       2D track (ball2d columns, frame pixels; frame: the
                                         video's index from 0; kind: detected or bridged)
    <video stem>/shot<k>_trajectory.csv  3D ball (ball3d.trajectory_csv)
    <video stem>/shot<k>_events.csv      hits, bounces, net crossings (events.events_csv)
    <video stem>/shot<k>_players.csv     frame, t, side, root x y z, measured, box
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import sys
from pathlib import Path

import cv2
import numpy as np

from core.cli import EXIT_OK, EXIT_PARTIAL, exit_code, run_main
from core.log import progress, setup_logging
from core.safe_paths import distinct_names, inside, safe_name
from core.paths import stage_dir
from data_schemas.base import atomic_write_bytes
from pipeline.video_annotation import demonstrations
from pipeline.video_annotation.ball2d.scan_worker import ScanFeed
from pipeline.video_annotation.ball2d.track import BallTrack, track_csv
from pipeline.video_annotation.ball2d.tracker import BallTracker
from pipeline.video_annotation.ball3d.cli import trajectory_csv
from pipeline.video_annotation.ball3d.reconstruct import Trajectory, reconstruct_ball_3d
from pipeline.video_annotation.ball3d.track import TrackError
from pipeline.video_annotation.camera import TABLE_KEYPOINTS, Camera, cameras_csv
from pipeline.video_annotation.manual_table import ManualTable, ManualTableError, held_cameras, load_manual_tables
from pipeline.video_annotation.events import Events, events_csv, find_events, hits_2d
from pipeline.video_annotation.players import PlayerFinder, PlayerTrack, track_players
from pipeline.video_annotation.shots import MAIN_SCORE, ShotError, ShotSplitter
from pipeline.video_annotation.table_detect import ShotCalibrator, calibrate_shot
from pipeline.video_annotation.video_io import VideoError, open_video

log = logging.getLogger("pipeline.video_annotation.annotate")

MIN_SHOT_S = 1.0          # s: a shorter main shot cannot hold a rally worth fitting
CALIBRATE_EVERY = 5       # frames between camera key frames (table_detect.calibrate_shot)
DECIDE_SAMPLES = 3        # a shot's table scores (shots.SAMPLE_EVERY apart) before pass 1 calibrates it
PLAYER_EVERY = 4          # frames between player blob searches (players move slowly; the hit frames too)
TILE_WIDTH = 480          # px: review sheet tile
SHEET_TILES = 16          # tiles per review page (4 x 4)
TRACK_WINDOW_S = 0.4      # s: ball track drawn either side of a hit
SAMPLE = {"view": "side", "size": (1280, 720), "seconds": 6.0}
REVIEW_COLUMNS = ["video", "stroke", "shot", "time", "frame", "striker_end", "skill", "confidence", "label_source",
                  "auto_skill", "auto_confidence", "land_x", "land_y", "speed", "topspin", "side_m", "height",
                  "contact_x", "contact_y", "contact_z", "status", "depth_check", "opponent_paddle"]


@dataclasses.dataclass
class ShotResult:
    index: int
    start: int
    end: int
    kind: str
    status: str = "skipped"
    message: str = ""
    info: dict = dataclasses.field(default_factory=dict)
    cameras: dict = dataclasses.field(default_factory=dict)
    detections: dict = dataclasses.field(default_factory=dict)   # frame -> ball2d.tracker.Detection
    hits_2d: list = dataclasses.field(default_factory=list)      # s: the hits the 2D track shows
    trajectory: Trajectory | None = None                          # 3D ball, table frame
    events: Events | None = None
    players: PlayerTrack | None = None
    strokes: list = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class VideoResult:
    path: Path
    status: str
    message: str = ""
    shots: list[ShotResult] = dataclasses.field(default_factory=list)
    strokes: list = dataclasses.field(default_factory=list)
    correction_problems: list[str] = dataclasses.field(default_factory=list)
    evaluation: dict | None = None
    fps: float = 0.0
    n_frames: int = 0
    folder: str = ""             # its per-video output folder under --out
    scan_records: int = 0        # frames whose ball candidates' scan came from the worker (ball2d.scan_worker)
    truncated: str = ""          # why the file is incomplete ("" when it decoded whole)

    @property
    def summary_status(self) -> str:
        """'partial' for a video that annotated but did not decode whole."""
        return "partial" if self.status == "ok" and self.truncated else self.status


# --------------------------------------------------------------------------
# Geometry helpers.
def to_reference(ref: Camera, cam: Camera, u: float, v: float) -> tuple[float, float]:
    """A pixel of camera ``cam`` in the reference camera of the shot (same
    centre): the rotation homography K_ref R_ref R^T K^-1."""
    H = ref.K @ ref.R @ cam.R.T @ np.linalg.inv(cam.K)
    p = H @ np.array([u, v, 1.0])
    return float(p[0] / p[2]), float(p[1] / p[2])


def _shot_frames(it, shot, on_frame, last=None):
    """Frames [start, end] of a shot (through ``last`` if given) from the shared
    iterator ``it`` (frames in order), each handed to on_frame first."""
    last = shot.end if last is None else min(shot.end, last)
    for f in it:
        if f.index < shot.start:
            continue
        on_frame(f)
        yield f
        if f.index >= last:
            return


# --------------------------------------------------------------------------
# One video.
def default_jobs() -> int:
    """2 (the ball scan in a worker process beside the first pass) where this
    process may run on two cores or more, else 1."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return 2 if cores >= 2 else 1


def annotate_video(path, out: Path, corrections: list[dict] | None = None, folder: str | None = None,
                   manual: dict[int, ManualTable] | None = None, jobs: int | None = None) -> VideoResult:
    """One video; its shot CSVs go to ``out/<folder>`` (default: its stem, made safe).
    ``manual``: shot index -> a manual table calibration, which wins (held
    for the shot; the shot is annotated whatever the shot detector said).
    ``jobs``: 2 or more scans the ball candidates in a worker process started
    before the first pass, fed the frames as the shot splitter settles them
    (``ball2d.scan_worker``: the same records, so the same outputs; this
    process finds the shots and the tables meanwhile); 1 does everything in
    this process; None: ``default_jobs()``."""
    path = Path(path)
    manual = manual or {}
    jobs = default_jobs() if jobs is None else int(jobs)
    folder = folder or safe_name(path.stem)
    corrections = [dict(r) for r in demonstrations.rows_for(corrections or [], str(path))]   # this video's, own flags
    try:
        video = open_video(path)
    except VideoError as exc:
        return VideoResult(path, "error", str(exc))
    # the ball candidates' scan needs only the frames and the shots' starts: a worker runs it beside pass 1
    feed = None
    if jobs >= 2:
        try:
            feed = ScanFeed(path, video.width, video.height)
        except OSError as exc:          # no second process here (limits): the same work in this one
            log.warning("%s: no ball scan worker (%s); scanning in this process", path, exc)
    try:
        return _annotate_video(video, path, out, corrections, folder, manual, feed, jobs)
    finally:
        if feed is not None:
            feed.close()


def _annotate_video(video, path, out, corrections, folder, manual, feed, jobs=1) -> VideoResult:
    try:
        fps = float(video.fps)
        shots, early = split_and_calibrate(video, fps, skip=set(manual), feed=feed)
    except VideoError as exc:
        return VideoResult(path, "error", str(exc))
    except ShotError as exc:
        return VideoResult(path, "error", f"{path}: {exc}")
    res = VideoResult(path, "ok", fps=fps, n_frames=int(max((s.end for s in shots), default=-1) + 1), folder=folder)
    if getattr(video, "last_truncated", False):
        res.truncated = f"truncated file: {res.n_frames} of {video.n_frames} frames decode"
    res.shots = [ShotResult(i, int(s.start), int(s.end), s.kind, message=s.reason) for i, s in enumerate(shots)]
    work = []
    for sr in res.shots:
        if sr.index in manual and (sr.end - sr.start + 1) / fps >= MIN_SHOT_S:
            work.append(sr)
        elif sr.kind != "main":
            sr.message = f"not a main view ({sr.message})" if sr.message else "not a main view"
        elif (sr.end - sr.start + 1) / fps < MIN_SHOT_S:
            sr.status, sr.message = "error", f"too short ({(sr.end - sr.start + 1) / fps:.2f} s < {MIN_SHOT_S} s)"
        else:
            work.append(sr)
    if not work:
        res.status = "error"
        res.message = "no usable main-view shot (" + "; ".join(f"shot {s.index}: {s.message}" for s in res.shots) + ")"
        return res
    sub = inside(out, folder)
    try:
        _annotate_shots(video, path, res, work, sub, corrections, manual, fps, feed, early, jobs)
    finally:
        if feed is not None:
            res.scan_records = feed.adopted
    return res


def split_and_calibrate(video, fps: float, skip=frozenset(), feed=None):
    """Pass 1: the shots (``shots.ShotSplitter``, = ``detect_shots``) and, in the
    same decode, the cameras of each shot that looks like the main view as it
    goes (``table_detect.ShotCalibrator``, = ``calibrate_shot``: the same
    frames in the same order, so the same cameras; the key frames' images are
    the ones the splitter converted already). A shot's first frames are held
    until DECIDE_SAMPLES of its table scores are in (at most
    1 + (DECIDE_SAMPLES - 1) * shots.SAMPLE_EVERY frames: memory bounded); where
    their median is a main view's the calibration starts on them and follows
    the shot, dropped where the median of the shot's scores so far falls
    below it (a close-up's frames are not searched for a table all through).
    A shot that ends main and long enough keeps its calibration; one without
    (dropped, or ``skip``: a manual table wins) is calibrated by the second
    pass as before. ``feed``: the ball scan worker's (``ball2d.scan_worker.ScanFeed``),
    told each settled frame, each shot's start and where a shot stops looking
    like the main view (the worker does not scan its rest: its tracker will,
    should it end main). Returns (shots, {shot index: (ShotCalibration, {frame: time})})."""
    splitter = ShotSplitter(fps)
    early: dict[int, tuple] = {}
    shot = {"cal": None, "times": None, "held": None}     # the open shot's

    def start(frames):
        shot.update(cal=ShotCalibrator(fps, every=CALIBRATE_EVERY), times={}, held=None)
        for frame in frames:
            shot["times"][frame.index] = frame.time
            shot["cal"].add(frame)

    def settled(events):
        for event in events:
            if event[0] == "end":
                ended, k = event[1], len(splitter.shots) - 1
                if ended.kind == "main" and (ended.end - ended.start + 1) / fps >= MIN_SHOT_S:
                    if shot["held"] is not None:           # shorter than the decision: it is main
                        start(shot["held"])
                    if shot["cal"] is not None:
                        early[k] = (shot["cal"].finish(), shot["times"])
                shot.update(cal=None, times=None, held=None)
                continue
            _, index, frame = event
            acc = splitter.current
            k = len(splitter.shots)
            if index == acc.start:
                shot.update(cal=None, times=None, held=[] if k not in skip else None)
                if feed is not None:
                    feed.start_shot(k, index)
            main = bool(acc.samples) and float(np.median([score for score, _ in acc.samples])) >= MAIN_SCORE
            if shot["held"] is not None:
                shot["held"].append(frame)
                if len(acc.samples) >= DECIDE_SAMPLES:
                    if main:
                        start(shot["held"])
                    elif feed is not None:
                        feed.stop_shot(k, index + 1)
                    shot["held"] = None
            elif shot["cal"] is not None:
                if main:
                    shot["times"][index] = frame.time
                    shot["cal"].add(frame)
                else:                 # not the main view so far: the second pass calibrates it if it is
                    shot.update(cal=None, times=None)
                    if feed is not None:
                        feed.stop_shot(k, index)
            if feed is not None:
                feed.settle(index)

    for frame in video:
        settled(splitter.push(frame))
    settled(splitter.finish())
    if feed is not None:
        feed.end(splitter.shots[-1].end if splitter.shots else -1)
    return splitter.shots, early


def _annotate_shots(video, path, res, work, sub, corrections, manual, fps, feed, early=None, jobs=1) -> None:
    """Passes 2 and 3 of annotate_video over its usable shots; ``early``: the
    cameras pass 1 found (split_and_calibrate), by shot index; ``jobs``: the
    3D fit's processes (``reconstruct_ball_3d``)."""
    early = early or {}
    # pass 2: the cameras of the shots pass 1 did not calibrate, one decode for all of them
    it = iter(video)
    for sr in progress(work, desc=f"{path.name}: table", unit="shot"):
        def on_frame(f, sr=sr):
            sr.info.setdefault("times", {})[f.index] = f.time

        if sr.index in manual:
            m = manual[sr.index]
            for _ in _shot_frames(it, sr, on_frame):
                pass
            try:
                sr.cameras = held_cameras(m, sr.start, sr.end, (video.width, video.height))
            except ManualTableError as exc:
                sr.status, sr.message = "error", str(exc)
                continue
            sr.info.update(camera_source=m.describe(), calibrated_frames=len(sr.cameras), key_frames=0,
                           rms_px_median=m.rms_px)
            atomic_write_bytes(sub / f"shot{sr.index}_cameras.csv", cameras_csv(sr.cameras).encode())
            continue
        if sr.index in early:
            cal, times = early[sr.index]
            sr.info["times"] = times
        else:
            cal = calibrate_shot(_shot_frames(it, sr, on_frame), fps, every=CALIBRATE_EVERY)
        sr.cameras = cal.cameras
        rms = list(cal.reprojection_rms_px.values())
        sr.info.update(camera_source="detected", calibrated_frames=len(cal.cameras), key_frames=len(rms),
                       rms_px_median=float(np.median(rms)) if rms else None)
        if not cal.cameras:
            reason = cal.failures[0][1] if cal.failures else "no frame calibrated"
            sr.status, sr.message = "error", f"no table found ({reason})"
            continue
        atomic_write_bytes(sub / f"shot{sr.index}_cameras.csv", cameras_csv(sr.cameras).encode())
    # pass 2b: the 2D ball with each frame's camera known (ball2d.gate), one decode; then 3D.
    # The players' blobs of every PLAYER_EVERY-th frame come from this decode too (they need
    # only the frame and its camera: the images converted here already); pass 3 does the hits'
    finder = PlayerFinder()
    regular: dict[int, tuple[dict, dict]] = {}       # shot -> (frame -> blobs, frame -> time)
    it = iter(video)
    for sr in progress([s for s in work if s.status != "error"], desc=f"{path.name}: ball", unit="shot"):
        tracker = BallTracker(video.width, video.height, fps)
        blobs, times = regular.setdefault(sr.index, ({}, {}))

        def on_frame(f, tracker=tracker, sr=sr, blobs=blobs, times=times):
            scan = feed.for_tracker(tracker, sr.index, f.index) if feed is not None else None
            cam = sr.cameras.get(f.index)
            det = tracker.update(f.image, f.time, f.index, camera=cam, scan=scan)
            for k in tracker.retracted:   # points the tracker withdrew (a false start)
                sr.detections.pop(k, None)
            for d in tracker.recovered + ([det] if det is not None else []):
                sr.detections[d.index] = d
            if cam is not None and (f.index - sr.start) % PLAYER_EVERY == 0:
                blobs[f.index] = finder.blobs(f.image, cam)
                times[f.index] = f.time

        for _ in _shot_frames(it, sr, on_frame):
            pass
        for k in tracker.finish():          # points no 3D flight explains (ball2d.flights)
            sr.detections.pop(k, None)
        sr.info.update(ball_detections=len(sr.detections), ball_gated_frames=tracker.gated_frames)
        _ball_3d(sr, fps, sub, jobs)
    # pass 3: players and the frames at the hits
    todo = [sr for sr in work if sr.status == "ok"]
    if todo:
        _players_pass(video, todo, sub, regular, finder)
    for sr in todo:
        _strokes(sr, res, corrections)
    for r in corrections:
        if r.get("rejected"):
            res.correction_problems.append(r["rejected"])
        elif not r.get("applied"):
            res.correction_problems.append(f"{r['path']}: line {r['line']}: matches no stroke of {path.name}")
    if not any(s.status == "ok" for s in res.shots):
        res.status = "error"
        res.message = "no shot came through (" + "; ".join(
            f"shot {s.index}: {s.message}" for s in res.shots if s.kind == "main") + ")"


def _ball_3d(sr: ShotResult, fps: float, sub: Path, jobs: int = 1) -> None:
    """2D track in the reference camera -> 3D trajectory -> events; writes the CSVs.
    ``jobs`` 2: the fit's stretches between sure cuts in two processes (the same result)."""
    frames = np.arange(sr.start, sr.end + 1)
    times = np.array([sr.info["times"].get(int(f), f / fps) for f in frames])
    cal_frames = sorted(sr.cameras)
    ref_frame = cal_frames[0]
    ref = sr.cameras[ref_frame]
    uv = np.full((len(frames), 2), np.nan)
    conf = np.zeros(len(frames))
    for i, f in enumerate(frames):
        d = sr.detections.get(int(f))
        cam = sr.cameras.get(int(f))
        if d is None or cam is None or d.kind != "detected":     # bridged points are predictions
            continue
        uv[i] = to_reference(ref, cam, d.u, d.v)
        conf[i] = d.conf
    dets = [sr.detections[k] for k in sorted(sr.detections)]
    track = BallTrack(np.array([d.index for d in dets], int), np.array([d.t for d in dets]),
                      np.array([d.u for d in dets]), np.array([d.v for d in dets]),
                      np.array([d.conf for d in dets]), np.array([d.kind for d in dets], dtype="<U8"))
    atomic_write_bytes(sub / f"shot{sr.index}_track.csv", track_csv(track).encode())
    drift = max(float(np.linalg.norm(sr.cameras[f].centre - ref.centre)) for f in cal_frames)
    sr.info.update(reference_frame=int(ref_frame), camera_centre_drift_m=drift)
    cuts = hits_2d(ref, times, uv)      # cut at the hits the 2D track shows: ball3d fits flight by flight
    sr.info["hits_2d"] = len(cuts)
    sr.hits_2d = list(cuts)
    try:
        traj = reconstruct_ball_3d(ref, times, uv, conf, events=cuts, jobs=min(jobs, 2))
    except TrackError as exc:
        sr.status, sr.message = "error", f"no usable ball track ({exc})"
        return
    ev = find_events(traj, frames, camera=ref, hits_2d_times=cuts)
    sr.trajectory, sr.events = traj, ev
    atomic_write_bytes(sub / f"shot{sr.index}_trajectory.csv", trajectory_csv(traj).encode())
    atomic_write_bytes(sub / f"shot{sr.index}_events.csv", events_csv(ev).encode())
    sr.info.update(segments=len(traj.segments), reprojection_rms_px=traj.rms_px, hits=len(ev.hits),
                   bounces=len(ev.bounces), net_crossings=len(ev.crossings), rejected_boundaries=len(ev.rejected))
    sr.status, sr.message = "ok", ""


def _players_pass(video, shots: list[ShotResult], sub: Path, regular: dict | None = None,
                  finder: PlayerFinder | None = None) -> None:
    """Player blobs at the hits (with the frame's camera) and the frames at the
    hits, beside ``regular``'s (shot -> (frame -> blobs, frame -> time): every
    PLAYER_EVERY-th frame's, from the ball pass; found here where not given).
    The decode stops at a shot's last hit."""
    finder = finder or PlayerFinder()
    it = iter(video)
    for sr in shots:
        given = regular is not None and sr.index in regular
        blobs, times = (dict(d) for d in regular[sr.index]) if given else ({}, {})
        hit_frames = {h.frame for h in sr.events.hits}
        sr.info["hit_images"] = {}

        def on_frame(f, sr=sr, blobs=blobs, times=times, hit_frames=hit_frames, given=given):
            cam = sr.cameras.get(f.index)
            if cam is not None and (f.index in hit_frames or not given and (f.index - sr.start) % PLAYER_EVERY == 0):
                if f.index not in blobs:        # (a blob search depends on the frame and its camera only)
                    blobs[f.index] = finder.blobs(f.image, cam)
                times[f.index] = f.time
            if f.index in hit_frames:
                s = TILE_WIDTH / f.image.shape[1]
                sr.info["hit_images"][f.index] = cv2.resize(f.image, (TILE_WIDTH, round(f.image.shape[0] * s)),
                                                            interpolation=cv2.INTER_AREA)

        if not given or hit_frames:
            for _ in _shot_frames(it, sr, on_frame, last=max(hit_frames) if given else None):
                pass
        order = sorted(blobs)                   # frame order, as one pass over the shot gives them
        sr.players = track_players({k: blobs[k] for k in order}, sr.cameras, {k: times[k] for k in order})
        rows = ["frame,t,side,x,y,z,measured,box_x0,box_y0,box_x1,box_y1"]
        p = sr.players
        for i, f in enumerate(p.frames):
            for k, side in enumerate((-1, 1)):
                vals = [*p.roots[i, k], int(p.measured[i, k]), *p.boxes[i, k]]
                rows.append(f"{f},{p.times[i]:.4f},{side}," + ",".join(
                    "" if isinstance(v, float) and not math.isfinite(v) else f"{v:.4f}" if isinstance(v, float)
                    else str(v) for v in vals))
        atomic_write_bytes(sub / f"shot{sr.index}_players.csv", ("\n".join(rows) + "\n").encode())
        sr.info["players_measured"] = p.measured.mean(0).round(3).tolist() if len(p.frames) else [0.0, 0.0]


def _strokes(sr: ShotResult, res: VideoResult, corrections: list[dict]) -> None:
    strokes = demonstrations.make_strokes(sr.events.hits, sr.events.bounces, sr.players.root_at, shot=sr.index,
                             first_index=len(res.strokes))
    demonstrations.classify_strokes(strokes)
    if corrections:      # rows for later shots match nothing here: checked once the video is done
        demonstrations.apply_corrections(strokes, [r for r in corrections if not r.get("applied")], str(res.path), strict=False)
    sr.strokes = strokes
    sr.info["strokes"] = len(strokes)
    sr.info["demonstrations"] = sum(s.status == "ok" for s in strokes)
    res.strokes += strokes


# --------------------------------------------------------------------------
# Review.
def review_rows(results: list[VideoResult]) -> list[dict]:
    rows = []
    for vr in results:
        for s in vr.strokes:
            f = s.features
            rows.append({"video": vr.path.name, "stroke": s.index, "shot": s.shot, "time": round(s.t, 4),
                         "frame": s.frame, "striker_end": "x<0" if s.side < 0 else "x>0", "skill": s.skill,
                         "confidence": round(s.confidence, 3), "label_source": s.label_source,
                         "auto_skill": s.auto_skill, "auto_confidence": round(s.auto_confidence, 3),
                         "land_x": "" if s.landing is None else round(float(s.landing[0]), 4),
                         "land_y": "" if s.landing is None else round(float(s.landing[1]), 4),
                         "speed": round(f["speed"], 3), "topspin": round(f["topspin"], 1),
                         "side_m": round(f["side_m"], 3), "height": round(f["height"], 3),
                         "contact_x": round(float(s.contact[0]), 4), "contact_y": round(float(s.contact[1]), 4),
                         "contact_z": round(float(s.contact[2]), 4), "status": s.status,
                         "depth_check": "image only" if s.image_only else "3d", "opponent_paddle": s.paddle_source})
    return rows


def _csv_text(columns, rows) -> str:
    import csv
    import io
    buf = io.StringIO()
    w = csv.DictWriter(buf, columns, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: r.get(k, "") for k in columns})
    return buf.getvalue()


def _draw_tile(img, s, sr: ShotResult, video_name: str) -> np.ndarray:
    """One review tile: the hit frame with the table outline, ball track, players, label."""
    img = img.copy()
    cam = sr.cameras.get(s.frame)
    scale = img.shape[1] / cam.width if cam is not None else 1.0
    if cam is not None:
        K = TABLE_KEYPOINTS
        lines = [("corner_xneg_yneg", "corner_xpos_yneg"), ("corner_xpos_yneg", "corner_xpos_ypos"),
                 ("corner_xpos_ypos", "corner_xneg_ypos"), ("corner_xneg_ypos", "corner_xneg_yneg"),
                 ("centre_line_xneg", "centre_line_xpos"), ("net_top_yneg", "net_top_ypos"),
                 ("side_net_yneg", "net_post_top_yneg"), ("side_net_ypos", "net_post_top_ypos")]
        for a, b in lines:
            pa, pb = cam.project(np.array([K[a], K[b]])) * scale
            if np.isfinite(pa).all() and np.isfinite(pb).all():
                cv2.line(img, tuple(np.round(pa).astype(int)), tuple(np.round(pb).astype(int)), (0, 255, 255), 1,
                         cv2.LINE_AA)
    for f, d in sr.detections.items():
        if abs(d.t - s.t) <= TRACK_WINDOW_S:
            colour = (0, 140, 255) if d.kind == "detected" else (160, 160, 160)
            cv2.circle(img, (round(d.u * scale), round(d.v * scale)), 2, colour, -1, cv2.LINE_AA)
    if cam is not None:
        c = cam.project(s.contact) * scale
        if np.isfinite(c).all():
            cv2.circle(img, tuple(np.round(c).astype(int)), 7, (0, 0, 255), 1, cv2.LINE_AA)
    p = sr.players
    if p is not None and len(p.frames):
        i = int(np.argmin(np.abs(p.frames - s.frame)))
        for k, colour in ((0, (0, 220, 0)), (1, (255, 0, 255))):
            box = p.boxes[i, k]
            if np.isfinite(box).all():
                x0, y0, x1, y1 = np.round(box * scale).astype(int)
                cv2.rectangle(img, (x0, y0), (x1, y1), colour, 1)
    land = "no landing" if s.landing is None else f"land ({s.landing[0]:+.2f}, {s.landing[1]:+.2f})"
    text = [f"{video_name} #{s.index} t={s.t:.2f}s f{s.frame} end {'x<0' if s.side < 0 else 'x>0'}",
            f"{s.skill} {s.confidence:.2f} [{s.label_source}]", f"{land}  {s.status if s.status != 'ok' else ''}"]
    if sr.info.get("camera_source", "detected") != "detected":      # a person's calibration: say so
        text.append(f"camera: {sr.info['camera_source']}")
    cv2.rectangle(img, (0, 0), (img.shape[1], 16 * len(text) + 6), (0, 0, 0), -1)
    for j, line in enumerate(text):
        cv2.putText(img, line, (4, 16 * (j + 1)), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def write_review_sheets(results: list[VideoResult], out: Path) -> list[Path]:
    """review_<n>.png pages of SHEET_TILES tiles (4 per row), one per stroke."""
    tiles = []
    for vr in results:
        for sr in vr.shots:
            imgs = sr.info.get("hit_images", {})
            for s in sr.strokes:
                if s.frame in imgs:
                    tiles.append(_draw_tile(imgs[s.frame], s, sr, vr.path.stem))
    for old in out.glob("review_*.png"):
        old.unlink()
    paths = []
    for page in range(0, len(tiles), SHEET_TILES):
        chunk = tiles[page:page + SHEET_TILES]
        h, w = chunk[0].shape[:2]
        cols = 4
        sheet = np.full((h * math.ceil(len(chunk) / cols), w * cols, 3), 255, np.uint8)
        for j, tile in enumerate(chunk):
            r, c = divmod(j, cols)
            sheet[r * h:(r + 1) * h, c * w:(c + 1) * w] = tile[:h, :w]
        ok, png = cv2.imencode(".png", sheet)
        path = out / f"review_{page // SHEET_TILES}.png"
        atomic_write_bytes(path, png.tobytes())
        paths.append(path)
    return paths


# --------------------------------------------------------------------------
# Against a fixture's truth.
def evaluate(vr: VideoResult, truth) -> dict:
    """Hit timing, bounce points, player roots, skill and landing against a
    pipeline.fixtures.video truth (main shots that came through only). A
    stroke matches the true hit within one frame; skill accuracy over all
    matched strokes and over those that became demonstrations."""
    fps = truth.fps
    A = truth.arrays
    ok_shots = [s for s in vr.shots if s.status == "ok"]

    def inside(frame):
        return any(s.start <= frame <= s.end for s in ok_shots)

    true_hits = [h for h in truth.meta["hits"] if inside(h["frame"])]
    found = [h for s in ok_shots for h in s.events.hits]
    # a true hit is seen when a found hit is within one frame; the first hit of a shot has no incoming flight
    first = {min((h["frame"] for h in true_hits if s.start <= h["frame"] <= s.end), default=-1) for s in ok_shots}
    seen_hits = [h for h in true_hits if h["frame"] not in first]
    within = [any(abs(f.t - h["time"]) <= 1.0 / fps for f in found) for h in seen_hits]
    bounce_err = []
    for b in truth.meta["bounces"]:
        if not inside(b["frame"]):
            continue
        cands = [x for s in ok_shots for x in s.events.bounces if abs(x.t - b["time"]) <= 2.0 / fps]
        if cands:
            x = min(cands, key=lambda x: abs(x.t - b["time"]))
            bounce_err.append(float(np.linalg.norm(x.position[:2] - np.array(b["point"][:2]))))
    root_err = []
    for s in ok_shots:
        p = s.players
        if p is None or not len(p.frames):
            continue
        e = np.linalg.norm(p.roots[:, :, :2] - A["player_root"][p.frames][:, :, :2], axis=2)
        root_err.append(e)
    root_err = np.concatenate(root_err) if root_err else np.zeros((0, 2))
    skill_ok, demo_ok, land_err, matched = [], [], [], 0
    for st in vr.strokes:
        h = min(truth.meta["hits"], key=lambda h: abs(h["time"] - st.t))
        if abs(h["time"] - st.t) > 1.0 / fps:
            continue
        matched += 1
        skill_ok.append(st.skill == h["skill"])
        if st.status == "ok":
            demo_ok.append(st.skill == h["skill"])
        if st.landing is not None and h.get("landing"):
            land_err.append(float(np.linalg.norm(st.landing - np.array(h["landing"]["point"][:2]))))

    def stats(x):
        x = np.asarray(x, float)
        return {"n": int(x.size), "median": float(np.median(x)) if x.size else None,
                "p90": float(np.percentile(x, 90)) if x.size else None, "max": float(x.max()) if x.size else None}

    return {"hits_true": len(seen_hits), "hits_within_one_frame": float(np.mean(within)) if within else None,
            "hits_found": len(found), "bounce_error_m": stats(bounce_err),
            "root_error_m": {side: stats(root_err[:, k][np.isfinite(root_err[:, k])])
                             for k, side in enumerate(("x<0", "x>0"))},
            "strokes_matched": matched, "skill_accuracy": float(np.mean(skill_ok)) if skill_ok else None,
            "skill_accuracy_demonstrations": float(np.mean(demo_ok)) if demo_ok else None,
            "landing_error_m": stats(land_err)}


def _truth_for(path: Path):
    t = path.with_name(path.stem + ".truth.json")
    if not t.is_file():
        return None
    from pipeline.fixtures.video.truth import TruthError, load_truth
    try:
        return load_truth(t)
    except TruthError as exc:
        log.warning("%s", exc)
        return None


# --------------------------------------------------------------------------
def run(videos: list[Path], out: Path, corrections_path: Path | None = None,
        tables_dir: Path | None = None, jobs: int | None = None) -> tuple[list[VideoResult], dict]:
    """Annotate every video; write the artifact, review and summary. Returns
    (results, summary). tables_dir: manual table calibrations (manual_table);
    jobs: processes per video (annotate_video; None: default_jobs())."""
    corrections = demonstrations.load_corrections(corrections_path) if corrections_path else []
    manual = load_manual_tables(tables_dir) if tables_dir else {}
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for v, folder in zip(videos, distinct_names(videos)):    # two clip.mp4 get clip/ and clip-2/
        log.info("%s: annotating", v)
        vr = annotate_video(v, out, corrections, folder, {k: m for (stem, k), m in manual.items() if stem == v.stem},
                            jobs=jobs)
        if vr.status != "ok":
            log.error("%s: %s", v, vr.message)
        if vr.truncated:
            log.error("%s: %s (annotated what decodes)", v, vr.truncated)
        for s in vr.shots:
            if s.status == "error":
                log.error("%s: shot %d (frames %d-%d): %s", v.name, s.index, s.start, s.end, s.message)
        for problem in vr.correction_problems:
            log.error("%s", problem)
        truth = _truth_for(v) if vr.status == "ok" else None
        if truth is not None:
            vr.evaluation = evaluate(vr, truth)
        results.append(vr)
    sources = [str(vr.path) for vr in results]
    n_demos = sum(s.status == "ok" for vr in results for s in vr.strokes)
    written = None
    if n_demos:
        inputs = ([vr.path for vr in results if vr.path.is_file()] + ([corrections_path] if corrections_path else [])
                  + sorted({m.path for m in manual.values()}))
        written = demonstrations.save(out / "demonstrations.json", [vr.strokes for vr in results], sources, inputs)
    atomic_write_bytes(out / "review.csv", _csv_text(REVIEW_COLUMNS, review_rows(results)).encode())
    sheets = write_review_sheets(results, out)
    summary = {"videos": [_video_summary(vr) for vr in results], "demonstrations": n_demos,
               "artifact": str(written) if written else None, "review_sheets": [p.name for p in sheets],
               "corrections": str(corrections_path) if corrections_path else None,
               "manual_tables": sorted(str(m.path) for m in manual.values())}
    atomic_write_bytes(out / "summary.json", (json.dumps(summary, indent=1) + "\n").encode())
    return results, summary


def _video_summary(vr: VideoResult) -> dict:
    shots = []
    for s in vr.shots:
        info = {k: v for k, v in s.info.items() if k not in ("times", "hit_images")}
        shots.append({"index": s.index, "start": s.start, "end": s.end, "kind": s.kind, "status": s.status,
                      "message": s.message, **info})
    message = "; ".join(m for m in (vr.message, vr.truncated) if m)
    d = {"video": str(vr.path), "folder": vr.folder, "status": vr.summary_status, "message": message,
         "fps": vr.fps, "frames": vr.n_frames,
         "shots": shots, "strokes": len(vr.strokes), "demonstrations": sum(s.status == "ok" for s in vr.strokes),
         "correction_problems": vr.correction_problems}
    if vr.evaluation is not None:
        d["evaluation"] = vr.evaluation
    return d


def sample_video(seed: int = 0) -> Path:
    """The built-in sample clip (generated on first use) under <data>/sample/video."""
    from pipeline.fixtures.video.clip import make_broadcast_clip
    folder = stage_dir("sample_video")
    w, h = SAMPLE["size"]
    path = folder / f"{SAMPLE['view']}_{h}p_s{seed}.mp4"
    if not (path.is_file() and path.with_name(path.stem + ".truth.json").is_file()):
        log.info("generating the sample clip %s", path)
        make_broadcast_clip(folder, view=SAMPLE["view"], size=SAMPLE["size"], seconds=SAMPLE["seconds"], seed=seed)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipeline.video_annotation.annotate",
                                 description="Broadcast table tennis videos -> strategy demonstrations (o, c).")
    ap.add_argument("--video", action="append", type=Path, default=None,
                    help="a video file (repeatable); default: the built-in sample clip (generated if missing)")
    ap.add_argument("--out", type=Path, default=None, help="output folder (default: <data>/demos)")
    ap.add_argument("--corrections", type=Path, default=None,
                    help="manual corrections CSV: video, stroke or time, skill, land_x, land_y (table frame, m)")
    ap.add_argument("--tables", type=Path, default=None,
                    help="folder of manual table calibrations, one per shot: <video stem>.shot<k>.camera.json "
                         "(a camera file) or <video stem>.shot<k>.corners.json (clicked keypoints); they win")
    ap.add_argument("--seed", type=int, default=0, help="seed of the built-in sample clip")
    ap.add_argument("--jobs", type=int, default=None, choices=(1, 2),
                    help="processes per video: 2 scans the ball candidates in a second process beside the "
                         "shots' and tables' pass and shares the 3D fit with a forked child (the same result); "
                         "1: one; default: 2 where two cores or "
                         "more are available, else 1")
    ap.add_argument("-v", "--verbose", action="count", default=0)
    ap.add_argument("-q", "--quiet", action="store_true")
    args = ap.parse_args(argv)
    setup_logging(-1 if args.quiet else args.verbose)
    out = args.out if args.out else stage_dir("demos", create=True)
    videos = args.video or [sample_video(args.seed)]
    try:
        results, summary = run(videos, out, args.corrections, args.tables, jobs=args.jobs)
    except (demonstrations.CorrectionError, ManualTableError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for vr in results:
        message = "; ".join(m for m in (vr.message, vr.truncated) if m)
        line = (f"{vr.path.name}: {vr.summary_status}" + (f" ({message})" if message else "")
                + f", {len(vr.strokes)} strokes, {sum(s.status == 'ok' for s in vr.strokes)} demonstrations")
        print(line)
        if vr.evaluation:
            e = vr.evaluation
            print(f"  against the fixture truth: hits within one frame {e['hits_within_one_frame']}, "
                  f"skill accuracy {e['skill_accuracy']}, landing median {e['landing_error_m']['median']} m, "
                  f"bounce median {e['bounce_error_m']['median']} m")
    if not summary["demonstrations"]:
        print(f"error: no demonstrations came through (see {out / 'summary.json'})", file=sys.stderr)
    else:
        print(f"wrote {summary['demonstrations']} demonstrations to {summary['artifact']} "
              f"(review.csv, {len(summary['review_sheets'])} review sheet(s), summary.json)")
    refused = sum(vr.status != "ok" for vr in results)
    incomplete = sum(vr.status == "ok" and bool(vr.truncated) for vr in results)
    return exit_code(len(results), refused, summary["demonstrations"]) or (EXIT_PARTIAL if incomplete else EXIT_OK)


if __name__ == "__main__":
    raise SystemExit(run_main(main))
