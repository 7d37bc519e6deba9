"""2D ball detection and tracking: synthetic frames (a blurred ball over a
table scene with a moving player and a scoreboard) and the MuJoCo broadcast
fixture.

Scoring: ball2d.track.track_counts at 5 px (a point within 5 px of a visible ball
is a true positive, one within 5 px of an occluded or dropped ball counts
neither way, any other is a false positive; a visible ball without a true
positive is a false negative)."""
import functools
import time

import cv2
import numpy as np
import pytest
from conftest import broadcast_clip

from pipeline.video_annotation.ball2d.candidates import DIFF_THRESH
from pipeline.video_annotation.ball2d.track import BallTrack, f1_of, track_counts, write_track_csv
from pipeline.video_annotation.ball2d.tracker import BallTracker, track_ball
from pipeline.video_annotation.ball3d.cli import read_track

W, H, FPS = 640, 360, 50
TOL = 5.0
# floors (issue #6 target: F1 >= 0.9 at 5 px) under the F1 measured on the fixture clip below,
# over all frames (side 0.942, end 0.908) and over the main-view frames the pipeline tracks in
# (side 0.964, end 0.922): the end view is harder (the near player hides the ball, the net's tape
# hides it as it crosses; its 10 misses: 4 as the ball comes out from behind the near player's
# head, 2 just after the cut back to the main view, 1 in the close-up, 3 points 9-21 px off at the
# close-up's hit and on the net's tape)
F1_SIDE, F1_END = (0.93, 0.95), (0.90, 0.91)
FAR_PX = 20.0         # a reported detection this far from the ball is a wrong object
MAX_FAR_SHARE = 0.01  # measured 0 on both fixture clips (and on 8 clips, side and end, seeds 0-2)


def f1_score(track: BallTrack, truth_px, vis, tol=TOL):
    """F1, precision, recall of a track against per-frame truth (ball2d.track.track_counts)."""
    return f1_of(*track_counts(track, truth_px, vis, tol))


def background(i, rng, player=True, board_text="0 0"):
    """Grey floor, a blue table, a brown 'player' drifting sideways, a scoreboard."""
    img = np.full((H, W, 3), (92, 86, 90), np.uint8)
    cv2.fillPoly(img, [np.array([[150, 200], [490, 200], [560, 300], [80, 300]])], (115, 51, 13))
    if player:
        cx = int(560 - 1.5 * i)
        cv2.ellipse(img, (cx, 170), (18, 60), 0, 0, 360, (80, 120, 170), -1)
        cv2.circle(img, (cx, 100), 14, (95, 140, 190), -1)
    cv2.rectangle(img, (10, 10), (150, 45), (40, 30, 30), -1)
    cv2.putText(img, board_text, (20, 37), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2)
    return np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)


def draw_ball(img, p0, p1, radius=4.0, colour=(238, 238, 238), samples=7):
    """A blurred ball: the average of discs from p0 to p1 (the exposure), supersampled."""
    ss = 4
    acc = np.zeros((H * ss, W * ss), np.float32)
    for s in np.linspace(0, 1, samples):
        c = (np.asarray(p0) + s * (np.asarray(p1) - np.asarray(p0))) * ss + (ss - 1) / 2
        disc = np.zeros_like(acc)
        cv2.circle(disc, (int(round(c[0] * 16)), int(round(c[1] * 16))), int(radius * ss * 16), 1.0, -1,
                   cv2.LINE_8, 4)
        acc += disc
    alpha = cv2.resize(acc / samples, (W, H), interpolation=cv2.INTER_AREA)[..., None]
    return (img * (1 - alpha) + np.array(colour, np.float32) * alpha).astype(np.uint8)


def ball_path(n, p0=(60.0, 150.0), v0=(11.0, -6.0), acc=(0.0, 0.45)):
    k = np.arange(n, dtype=float)[:, None]
    return np.asarray(p0) + np.asarray(v0) * k + 0.5 * np.asarray(acc) * k ** 2


@functools.lru_cache(maxsize=8)
def make_clip(n=44, drop=(), with_ball=True, seed=0, colour=(238, 238, 238)):
    rng = np.random.default_rng(seed)
    path = ball_path(n + 1)
    frames, vis = [], []
    for i in range(n):
        img = background(i, rng, board_text=f"{i // 20} 0")
        if with_ball and i not in drop:
            # exposure of half a frame centred on the frame time
            img = draw_ball(img, path[i] - 0.25 * (path[i + 1] - path[i]), path[i] + 0.25 * (path[i + 1] - path[i]),
                            colour=colour)
            vis.append("visible")
        else:
            vis.append("dropped" if with_ball else "outside")
        frames.append(img)
    return frames, path[:n], np.array(vis)


def test_track_on_synthetic_frames():
    frames, path, vis = make_clip()
    t0 = time.perf_counter()
    track = track_ball(frames, FPS)
    rate = len(frames) / (time.perf_counter() - t0)
    f1, p, r = f1_score(track, path, vis)
    print(f"synthetic {W}x{H}: F1 {f1:.3f} (P {p:.3f}, R {r:.3f}), {rate:.0f} frames/s")
    assert f1 >= 0.95 and p == 1.0
    det = track.kind == "detected"
    err = np.hypot(track.u - path[track.frame, 0], track.v - path[track.frame, 1])
    assert np.median(err[det]) < 0.7 and err[det].max() < 2.0
    assert np.all(np.diff(track.frame) > 0) and np.allclose(track.t, track.frame / FPS)
    assert ((track.conf > 0) & (track.conf <= 1)).all()
    # same frames, same track
    again = track_ball(frames, FPS)
    assert np.array_equal(again.u, track.u) and np.array_equal(again.kind, track.kind)


def test_orange_ball():
    frames, path, vis = make_clip(colour=(30, 130, 250), seed=3)
    f1, p, _ = f1_score(track_ball(frames, FPS), path, vis)
    assert f1 >= 0.95 and p == 1.0


def test_bridges_a_three_frame_gap():
    gap = (20, 21, 22)
    frames, path, vis = make_clip(drop=gap)
    track = track_ball(frames, FPS)
    rows = {int(f): i for i, f in enumerate(track.frame)}
    assert all(g in rows for g in gap)
    for g in gap:
        i = rows[g]
        assert track.kind[i] == "bridged"
        assert np.hypot(track.u[i] - path[g, 0], track.v[i] - path[g, 1]) < 3.0
        assert track.conf[i] < 0.5
    assert track.conf[rows[19]] > 0.5 and track.kind[rows[23]] == "detected"
    # streaming: the gap's points come back in `recovered` when the ball is seen again
    tracker = BallTracker(W, H, FPS)
    seen = {}
    for i, img in enumerate(frames):
        det = tracker.update(img, i / FPS, i)
        for d in tracker.recovered:
            seen[d.index] = d
        if det is not None:
            seen[det.index] = det
        if i in gap:
            assert det is None
    assert {seen[g].kind for g in gap} == {"bridged"}


def test_a_dim_ball_in_a_gap_is_measured_once_the_track_finds_the_ball_again():
    """Frames 20-21 show the ball dimmed (grey 170: a candidate too weakly
    coloured to feed a track); when the track finds the ball again at 22 the
    gap's candidate on the chord becomes a detection (``BallTracker._fill_gaps``),
    not a bridged guess; the old tracker bridged both frames."""
    rng = np.random.default_rng(0)
    n, dim = 44, (20, 21)
    path = ball_path(n + 1)
    frames = []
    for i in range(n):
        img = background(i, rng, board_text=f"{i // 20} 0")
        colour = (170, 170, 170) if i in dim else (238, 238, 238)
        frames.append(draw_ball(img, path[i] - 0.25 * (path[i + 1] - path[i]),
                                path[i] + 0.25 * (path[i + 1] - path[i]), colour=colour))
    track = track_ball(frames, FPS)
    rows = {int(f): i for i, f in enumerate(track.frame)}
    assert all(g in rows for g in dim)
    measured = [g for g in dim if track.kind[rows[g]] == "detected"]
    assert measured == [20]
    for g in dim:
        assert np.hypot(track.u[rows[g]] - path[g, 0], track.v[rows[g]] - path[g, 1]) < (1.0 if g in measured else 3.0)
    assert 0.5 < track.conf[rows[20]] <= 1.0 and track.conf[rows[21]] < 0.5


def test_no_false_track_without_a_ball():
    frames, _, _ = make_clip(with_ball=False)
    track = track_ball(frames, FPS)
    assert len(track) == 0


def test_a_long_gap_ends_the_track_and_a_cut_resets():
    frames, path, vis = make_clip(drop=tuple(range(20, 30)))
    track = track_ball(frames, FPS)
    assert not set(range(20, 30)) & set(track.frame.tolist())      # no guesses over 10 frames
    assert {18, 35} <= set(track.frame.tolist())                   # but the ball before and after
    # a shot cut (every pixel changes) restarts: no track across it, the ball found again after
    cut = frames[:20] + [np.clip(f.astype(int) + 90, 0, 255).astype(np.uint8)[::-1].copy() for f in frames[20:]]
    track = track_ball(cut, FPS)
    assert not {20, 21}.intersection(track.frame.tolist())
    assert {19, 30} <= set(track.frame.tolist())


def test_track_csv_round_trip(tmp_path):
    frames, path, vis = make_clip(drop=(20,))
    track = track_ball(frames, FPS)
    out = tmp_path / "track.csv"
    write_track_csv(track, out)
    t, uv, conf = read_track(out)
    assert np.allclose(t, track.t, atol=1e-6) and np.allclose(uv[:, 0], track.u, atol=1e-3)
    assert np.allclose(conf, track.conf, atol=1e-3)
    header = out.read_text().splitlines()[0]
    assert header == "frame,t,u,v,conf,kind"
    # a bad track is refused and nothing is written
    bad = BallTrack(track.frame, track.t, track.u.copy(), track.v, track.conf, track.kind)
    bad.u[3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        write_track_csv(bad, tmp_path / "bad.csv")
    assert not list(tmp_path.glob("bad.csv*")) and not list(tmp_path.glob(".bad.csv*"))


def test_bad_input():
    tr = BallTracker(W, H, FPS)
    with pytest.raises(ValueError, match="uint8"):
        tr.update(np.zeros((H, W, 3), np.float32), 0.0, 0)
    with pytest.raises(ValueError, match="shape"):
        tr.update(np.zeros((H, W), np.uint8), 0.0, 0)
    with pytest.raises(ValueError, match="shape"):
        tr.update(np.zeros((H + 2, W, 3), np.uint8), 0.0, 0)
    with pytest.raises(ValueError, match="numpy array"):
        tr.update([[0, 0, 0]], 0.0, 0)
    with pytest.raises(ValueError, match="finite"):
        tr.update(np.zeros((H, W, 3), np.uint8), float("nan"), 0)
    with pytest.raises(ValueError, match="fps"):
        BallTracker(W, H, 0)
    with pytest.raises(ValueError, match="width"):
        BallTracker(3.5, H, FPS)
    with pytest.raises(ValueError, match="table_mask"):
        BallTracker(W, H, FPS, table_mask=np.ones((10, 10), bool))
    with pytest.raises(ValueError, match="frames must be"):
        track_ball([np.zeros((H, W), np.uint8)], FPS)


def test_table_mask_drops_candidates_outside():
    frames, path, vis = make_clip()
    mask = np.zeros((H, W), bool)
    mask[:, :200] = True                                   # only the left part of the image
    track = track_ball(frames, FPS, table_mask=mask)
    assert len(track) and (track.u < 205).all()


def test_detects_the_ball_crossing_a_white_line():
    """Over a table line the ball's bright patch joins the line's: it is found on
    the pixels that moved (a weak candidate feeding the track), measured, not bridged."""
    rng = np.random.default_rng(4)
    path = ball_path(45)
    frames = []
    for i in range(44):
        img = background(i, rng)
        cv2.line(img, (318, 0), (318, H - 1), (235, 235, 235), 3)
        img = draw_ball(img, path[i] - 0.25 * (path[i + 1] - path[i]), path[i] + 0.25 * (path[i + 1] - path[i]))
        frames.append(img)
    track = track_ball(frames, FPS)
    f1, p, _ = f1_score(track, path, np.array(["visible"] * len(frames)))
    assert f1 >= 0.95 and p == 1.0
    on_line = [i for i in range(len(frames)) if abs(path[i, 0] - 318) < 12]
    assert on_line                                           # the path does cross it
    rows = {int(f): i for i, f in enumerate(track.frame)}
    for f in on_line:
        i = rows[f]
        assert track.kind[i] == "detected", f"frame {f} only bridged"
        assert np.hypot(track.u[i] - path[f, 0], track.v[i] - path[f, 1]) < 2.0


# --------------------------------------------------------------------------
# A paddle hit: the image velocity reverses at once, beside a moving paddle.
def hit_clip(n=40, k=20, v_in=(13.0, -6.0), v_out=(-15.0, -9.0), seed=5):
    """The ball flies right, is hit at frame k (its velocity turns from v_in
    to v_out, gravity throughout) by a red paddle swinging into it; returns
    frames, the true path and visibility."""
    rng = np.random.default_rng(seed)
    g = np.array([0.0, 0.4])

    def at(t):
        s = np.asarray(v_out) if t > k else np.asarray(v_in)
        return np.array([180.0, 230.0]) + np.asarray(v_in) * min(t, k) + s * max(t - k, 0) + 0.5 * g * t * t

    frames = []
    for i in range(n):
        img = background(i, rng)
        if abs(i - k) <= 6:                  # the paddle: a red disc swinging through the contact point
            c = at(k) + (9.0, 7.0) + (i - k) * np.array([-6.0, -3.0])
            cv2.circle(img, (int(round(c[0])), int(round(c[1]))), 9, (40, 40, 200), -1, cv2.LINE_AA)
        img = draw_ball(img, at(i - 0.25), at(i + 0.25))
        frames.append(img)
    return frames, np.array([at(i) for i in range(n)]), np.array(["visible"] * n)


@pytest.mark.parametrize("k,v_in,v_out,seed", [(20, (13.0, -6.0), (-15.0, -9.0), 5),
                                               (24, (9.0, -5.0), (-20.0, -6.0), 0),
                                               (18, (14.0, -3.0), (-9.0, -12.0), 2)])
def test_follows_a_paddle_hit_within_two_frames(k, v_in, v_out, seed):
    frames, path, vis = hit_clip(k=k, v_in=v_in, v_out=v_out, seed=seed)
    tracker = BallTracker(W, H, FPS)
    for i, img in enumerate(frames):
        det = tracker.update(img, i / FPS, i)
        if i >= k + 2:       # the turned ball is reported from the second frame after the hit
            assert det is not None and det.kind == "detected", f"frame {i}: no detection"
            assert np.hypot(det.u - path[i, 0], det.v - path[i, 1]) <= TOL, f"frame {i}: off the ball"
    track = track_ball(frames, FPS)
    err = np.hypot(track.u - path[track.frame, 0], track.v - path[track.frame, 1])
    # no point off the ball (the paddle is not followed), the frames round the hit come back
    assert err.max() <= TOL, f"worst point {err.max():.1f} px at frame {track.frame[np.argmax(err)]}"
    assert set(range(k - 10, len(frames))) <= set(track.frame.tolist())


# --------------------------------------------------------------------------
# A fast white ball washed out into the grey floor right after a hit (a smash,
# a drive): a pale streak, under the "white" colour class, found by its change.
def washed_clip(n=30, k=20, v_in=(9.0, -1.5), v_out=(-42.0, -2.0), seed=7, radius=3.5, colour=(238, 238, 238)):
    """A small ball (white, or ``colour``) flying right over the floor, hit
    back fast at frame k (its streak then covers a pixel by about a third);
    frames, true path."""
    rng = np.random.default_rng(seed)
    g = np.array([0.0, 0.15])

    def at(t):
        s = np.asarray(v_out) if t > k else np.asarray(v_in)
        return np.array([200.0, 150.0]) + np.asarray(v_in) * min(t, k) + s * max(t - k, 0) + 0.5 * g * t * t

    frames = [draw_ball(background(i, rng, player=False), at(i - 0.25), at(i + 0.25), radius=radius, colour=colour)
              for i in range(n)]
    return frames, np.array([at(i) for i in range(n)])


# an orange streak over the floor barely raises the grey level (red up, blue down): under the
# motion mask, found by the orange change since both earlier frames (missed before: side seed 1's smash)
ORANGE = (30, 130, 250)


@pytest.mark.parametrize("k,v_out,seed,colour", [(20, (-42.0, -2.0), 7, (238, 238, 238)),
                                                 (18, (-38.0, -3.0), 4, (238, 238, 238)),
                                                 (20, (-42.0, -2.0), 7, ORANGE), (18, (-46.0, -3.0), 4, ORANGE)])
def test_follows_a_washed_out_streak_after_a_hit(k, v_out, seed, colour):
    frames, path = washed_clip(k=k, v_out=v_out, seed=seed, colour=colour)
    after = k + 2
    centre = frames[after][int(round(path[after, 1])), int(round(path[after, 0]))].astype(float)
    assert centre.max() < 160                                   # pale, not white nor bright orange
    if colour == ORANGE:      # and under the motion threshold in grey
        floor = frames[after - 2][int(round(path[after, 1])), int(round(path[after, 0]))].astype(float)
        assert (centre - floor) @ (0.114, 0.587, 0.299) < DIFF_THRESH
    track = track_ball(frames, FPS)
    rows = {int(f): i for i, f in enumerate(track.frame)}
    inside = [f for f in range(after, len(frames)) if path[f, 0] >= 20]        # the streak inside the image
    assert len(inside) >= 6
    for f in inside:
        assert f in rows and track.kind[rows[f]] == "detected", f"frame {f}: not detected"
        assert np.hypot(track.u[rows[f]] - path[f, 0], track.v[rows[f]] - path[f, 1]) <= TOL
    err = np.hypot(track.u - path[track.frame, 0], track.v - path[track.frame, 1])
    assert err.max() <= 8.0                  # the contact frame's centre is drawn off the bend, nothing else


# --------------------------------------------------------------------------
# The MuJoCo broadcast fixture (blurred ball composited into rendered frames,
# players, scoreboard, a cut to a close-up, H.264): the main evidence.
# The clip: conftest.broadcast_clip (one per view per session).


@pytest.mark.parametrize("view,min_f1", [("side", F1_SIDE), ("end", F1_END)])
def test_track_on_the_fixture(tmp_path_factory, view, min_f1):
    from pipeline.video_annotation.table_detect import calibrate_shot
    from pipeline.video_annotation.video_io import open_video
    truth = broadcast_clip(tmp_path_factory, view)
    a = truth.arrays
    # the whole per-frame chain, streaming from the file: decode, table (every 5th frame), ball
    tracker = BallTracker(*truth.size, truth.fps)
    rows, ball_s = {}, [0.0]

    def feed(video):
        for fr in video:
            t0 = time.perf_counter()
            d = tracker.update(fr.image, fr.time, fr.index)
            ball_s[0] += time.perf_counter() - t0
            for k in tracker.retracted:
                rows.pop(k, None)
            rows.update({x.index: x for x in tracker.recovered + ([d] if d is not None else [])})
            yield fr

    t0 = time.perf_counter()
    calibrate_shot(feed(open_video(truth.video)), truth.fps, every=5)
    chain = truth.n_frames / (time.perf_counter() - t0)
    ds = [rows[k] for k in sorted(rows)]
    track = BallTrack(*(np.array([getattr(d, k) for d in ds]) for k in ("index", "t", "u", "v", "conf", "kind")))
    f1, p, r = f1_score(track, a["ball_px"], a["ball_vis"])
    main = a["shot_kind"] == "main"
    keep = main[track.frame]
    main_track = BallTrack(*(getattr(track, k)[keep] for k in ("frame", "t", "u", "v", "conf", "kind")))
    f1_main, _, _ = f1_score(main_track, a["ball_px"], np.where(main, a["ball_vis"], "outside"))
    det = track.kind == "detected"
    err = np.hypot(track.u - a["ball_px"][track.frame, 0], track.v - a["ball_px"][track.frame, 1])
    err = np.where(np.isfinite(err), err, np.inf)       # the ball behind the camera: far from anything
    good = det & (a["ball_vis"][track.frame] == "visible") & (err <= TOL)
    far = float(np.mean(err[det] > FAR_PX))
    print(f"fixture {view} 720p: F1 {f1:.3f} (P {p:.3f}, R {r:.3f}), main-view frames F1 {f1_main:.3f}, "
          f"median error {np.median(err[good]):.2f} px, detections over {FAR_PX:.0f} px off {far:.3f}; "
          f"ball2d {truth.n_frames / ball_s[0]:.0f} frames/s, "
          f"decode + table + ball {chain:.0f} frames/s")
    assert f1 >= min_f1[0] and f1_main >= min_f1[1] and p >= 0.95
    assert far <= MAX_FAR_SHARE, f"{far:.3f} of the detections are wrong objects"
    assert np.median(err[good]) < 1.0
    # the batch API gives the same track
    batch = track_ball(open_video(truth.video), truth.fps)
    assert np.array_equal(batch.frame, track.frame) and np.allclose(batch.u, track.u)
    # nothing across the cuts: the two frames after each are needed to see motion again
    for c in truth.cuts:
        assert not {c, c + 1}.intersection(track.frame.tolist())


def test_command_line(tmp_path, capsys):
    from pipeline.video_annotation.ball2d.cli import main
    from world.video_writer import VideoWriter
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0 and "--video" in capsys.readouterr().out
    frames, path, vis = make_clip()
    video = tmp_path / "clip.mp4"
    with VideoWriter(video, fps=FPS, size=(W, H), crf=18) as w:
        for img in frames:
            w.write(img)
    out = tmp_path / "track.csv"
    assert main(["--video", str(video), "--out", str(out)]) == 0
    t, uv, conf = read_track(out)
    frame = np.round(t * FPS).astype(int)
    err = np.hypot(uv[:, 0] - path[frame, 0], uv[:, 1] - path[frame, 1])
    assert len(t) >= 0.9 * len(frames) and np.median(err) < 1.0        # through H.264 too
    assert main(["--video", str(tmp_path / "missing.mp4"), "--out", str(tmp_path / "x.csv")]) == 2
    assert "missing.mp4" in capsys.readouterr().err and not (tmp_path / "x.csv").exists()


def test_a_restart_at_a_turn_keeps_the_ball_speed_of_two_equal_corners():
    """A track lost the ball at a hit (last seen at frame 5, flying right at 10
    px/frame); frame 6 holds the turned ball, frame 7 the ball and a far blob.
    Both corner paths through frame 6 fit exactly (the far one at 93 px/frame
    turning early); the restart takes the ball, whose speed out is near the
    speed in (TURN_SPEED). The tracker before took the blob, listed first."""
    from pipeline.video_annotation.ball2d.candidates import Candidate
    from pipeline.video_annotation.ball2d.tracker import Detection, _Kalman, _Track
    tracker = BallTracker(1280, 720, 25.0)
    c0 = np.array([100.0, 100.0])
    v_in, v_out = np.array([10.0, 0.0]), np.array([-10.0, -5.0])
    track = _Track(_Kalman(np.array([c0 - 2 * v_in, c0 - v_in, c0])))
    for i in range(6):
        p = c0 + (i - 5) * v_in
        track.hit(Detection(i, i / 25.0, float(p[0]), float(p[1]), 0.9, "detected"), 1.0)
    track.vel = v_in.copy()
    track.missed = 1
    track.push(Detection(6, 6 / 25.0, 110.0, 100.0, 0.4, "bridged"))
    c1_xy = c0 + 0.5 * v_in + 0.5 * v_out                  # the turn half way between frames 5 and 6
    c1 = Candidate(float(c1_xy[0]), float(c1_xy[1]), 30, 1.0)
    ball = Candidate(float(c1_xy[0] + v_out[0]), float(c1_xy[1] + v_out[1]), 30, 1.0)
    far_v = v_in + 10 * (c1_xy - c0 - v_in)                  # on the same corner line, 10x out
    blob = Candidate(float(c1_xy[0] + far_v[0]), float(c1_xy[1] + far_v[1]), 30, 1.0)
    tracker._tracks = [track]
    tracker._cands = [(6, 6 / 25.0, [c1], [c1])]
    restarts = tracker._restarts([blob, ball], 7, 7 / 25.0)
    assert len(restarts) == 1 and restarts[0][0] is track
    new = restarts[0][1]
    assert new.taken is ball
    assert np.allclose(new.vel, v_out)
    assert [d.kind for d in new.history if d.index >= 6] == ["detected", "detected"]


def test_a_new_track_is_run_back_onto_the_free_candidates_before_its_first_point():
    """``BallTracker._extend_back``: a track started on frames 10-12 (a parabola)
    takes the free candidates of frames 9 and 8 that lie on it run back, weakly
    coloured or not; it stops at a frame whose only candidate is off the
    parabola, and takes none another track holds."""
    from pipeline.video_annotation.ball2d.candidates import Candidate
    from pipeline.video_annotation.ball2d.tracker import Detection, _Kalman, _Track

    def parabola(k):                                # px: 12 px/frame right, falling 0.5 px/frame^2
        return 100.0 + 12.0 * k, 200.0 - 6.0 * k + 0.25 * k * k

    def started(past):
        tracker = BallTracker(640, 360, FPS)
        tracker._past = past
        pts = np.array([parabola(k) for k in (10, 11, 12)])
        track = _Track(_Kalman(pts))
        for k, (u, v) in zip((10, 11, 12), pts):
            track.hit(Detection(k, k / FPS, u, v, 0.9, "detected"), 1.0)
        tracker._extend_back(track)
        return {d.index: (d.u, d.v) for d in track.history if d.kind == "detected"}

    on9, on8, on7 = (Candidate(*parabola(k), 12, c) for k, c in ((9, 0.3), (8, 1.0), (7, 1.0)))
    got = started({9: [on9], 8: [on8], 7: [on7]})
    assert set(got) == {8, 9, 10, 11, 12}           # BACK_FRAMES (2) frames back, the weakly coloured one too
    assert np.allclose(got[9], parabola(9)) and np.allclose(got[8], parabola(8))
    assert on9.owner is not None and on8.owner is not None and on7.owner is None
    off9 = Candidate(parabola(9)[0] + 8.0, parabola(9)[1], 12, 1.0)         # 8 px off the run-back point
    assert set(started({9: [off9], 8: [Candidate(*parabola(8), 12, 1.0)]})) == {10, 11, 12}
    held = Candidate(*parabola(9), 12, 1.0)
    held.owner = object()                           # another track's
    assert set(started({9: [held]})) == {10, 11, 12}
