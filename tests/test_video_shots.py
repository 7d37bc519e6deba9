"""Shot splitting on the synthetic broadcast clip, and on bad or table-less input."""
import json
import tracemalloc

import cv2
import numpy as np
import pytest

from pipeline.fixtures.video.clip import make_broadcast_clip
from pipeline.video_annotation.shots import MIN_SHOT, Shot, ShotError, ShotSplitter, detect_shots, main, table_evidence
from pipeline.video_annotation.video_io import open_video
from world.video_writer import VideoWriter

FPS = 25


@pytest.fixture(scope="session")
def side_clip(tmp_path_factory):
    out = tmp_path_factory.mktemp("video_shots")
    truth = make_broadcast_clip(out, view="side", size=(480, 270), seconds=3.2, fps=FPS, seed=11,
                                show_progress=False)
    return truth, [f.image for f in open_video(truth.video)]


@pytest.fixture(scope="session")
def end_clip(tmp_path_factory):
    out = tmp_path_factory.mktemp("video_shots_end")
    return make_broadcast_clip(out, view="end", size=(320, 180), seconds=2.6, fps=FPS, seed=12,
                               show_progress=False)


def test_end_view(end_clip):
    """End-on: the near player stands in front of the table, splitting its top."""
    shots = detect_shots(open_video(end_clip.video), FPS)
    assert [(s.start, s.end) for s in shots] == [(t["start"], t["end"]) for t in end_clip.shots]
    assert [s.kind for s in shots] == ["main", "other", "main"]


def test_cuts_exact_and_kinds(side_clip):
    truth, frames = side_clip
    shots = detect_shots(open_video(truth.video), FPS)
    assert all(isinstance(s, Shot) for s in shots)
    assert [s.start for s in shots[1:]] == truth.cuts           # every cut at its exact frame
    assert [(s.start, s.end) for s in shots] == [(t["start"], t["end"]) for t in truth.shots]
    assert [s.kind for s in shots] == ["main", "other", "main"]
    assert shots[0].score >= 0.9 and shots[1].score <= 0.1
    assert "table in view" in shots[0].reason
    assert "cut off" in shots[1].reason or "too little" in shots[1].reason
    # arrays work as well as Frame objects, and a generator is consumed in one pass
    again = detect_shots((im for im in frames), FPS)
    assert again == shots


def hue_shift_blue_to_green(img):
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    blue = (hsv[..., 0] >= 95) & (hsv[..., 0] <= 130) & (hsv[..., 1] >= 80)
    hsv[..., 0][blue] -= 50
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)


def test_green_and_grey_tables(side_clip):
    truth, frames = side_clip
    main_frames = frames[:truth.cuts[0]]
    green = [hue_shift_blue_to_green(im) for im in main_frames]
    shots = detect_shots(green, FPS)
    assert len(shots) == 1 and shots[0].kind == "main"
    # the same view with the table colour removed (a grey table, as on WTT
    # broadcasts): still the main view, found as a region of another colour
    grey = []
    for im in main_frames:
        hsv = cv2.cvtColor(im, cv2.COLOR_BGR2HSV)
        hsv[..., 1] = np.minimum(hsv[..., 1], 40)
        grey.append(cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR))
    shots = detect_shots(grey, FPS)
    assert [s.kind for s in shots] == ["main"]
    assert "another colour" in shots[0].reason


def test_video_without_table_is_all_other(tmp_path):
    """Crowd-like noise with two hard cuts between differently coloured scenes."""
    rng = np.random.default_rng(0)
    path = tmp_path / "crowd.mp4"
    scenes = [(40, 60, 150), (150, 140, 40), (90, 90, 90)]        # BGR tints: red-ish, teal-ish, grey
    with VideoWriter(path, FPS, (160, 96)) as w:
        for tint in scenes:
            base = np.clip(rng.normal(tint, 25, (96, 160, 3)), 0, 255).astype(np.uint8)
            for k in range(20):
                w.write(np.roll(base, 2 * k, axis=1))               # a slow pan
    shots = detect_shots(open_video(path), FPS)
    assert [(s.start, s.end) for s in shots] == [(0, 19), (20, 39), (40, 59)]
    assert all(s.kind == "other" and s.score < 0.5 and s.reason for s in shots)


def test_one_frame_and_no_frames():
    img = np.full((90, 160, 3), 120, np.uint8)
    shots = detect_shots([img], FPS)
    assert len(shots) == 1 and (shots[0].start, shots[0].end) == (0, 0) and shots[0].kind == "other"
    with pytest.raises(ShotError, match="no frames"):
        detect_shots([], FPS)
    with pytest.raises(ShotError, match="no frames"):
        detect_shots(iter(()), FPS)


def test_bad_frames_and_fps():
    ok = np.zeros((90, 160, 3), np.uint8)
    with pytest.raises(ShotError, match="fps"):
        detect_shots([ok], 0)
    with pytest.raises(ShotError, match="fps"):
        detect_shots([ok], float("nan"))
    with pytest.raises(ShotError, match="frame 1: expected an \\(H, W, 3\\) uint8"):
        detect_shots([ok, ok.astype(np.float32)], FPS)
    with pytest.raises(ShotError, match="frame 2: size 80x90 differs"):
        detect_shots([ok, ok, ok[:, :80]], FPS)
    with pytest.raises(ShotError, match="frame 0"):
        detect_shots([None], FPS)


def test_flash_shorter_than_min_shot_is_not_a_shot():
    a = np.full((90, 160, 3), (60, 60, 60), np.uint8)
    b = np.full((90, 160, 3), (200, 30, 200), np.uint8)
    frames = [a] * 10 + [b] + [a] * 10 + [b] * 10
    shots = detect_shots(frames, FPS)
    # the one-frame flash at 10 is not a cut (nor the return from it); the change at 21 is
    assert [s.start for s in shots] == [0, 21]
    # two frames of a flash neither; three are a shot
    assert [s.start for s in detect_shots([a] * 10 + [b] * 2 + [a] * 10, FPS)] == [0]
    assert [s.start for s in detect_shots([a] * 10 + [b] * 3 + [a] * 10, FPS)] == [0, 10, 13]


def test_memory_does_not_grow_with_length():
    rng = np.random.default_rng(1)
    base = rng.integers(0, 255, (72, 128, 3), dtype=np.uint8)

    def stream(n):
        for k in range(n):
            yield np.roll(base, k % 50, axis=1)

    def peak(n):
        tracemalloc.start()
        detect_shots(stream(n), FPS)
        _, p = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        return p

    short, long = peak(200), peak(1600)
    assert long < 1.5 * short + 200_000


def test_table_evidence_reasons():
    hsv = np.zeros((90, 160, 3), np.uint8)
    score, why = table_evidence(hsv)
    assert score == 0 and "no table colour" in why
    # a blue slab cut by two frame edges (a close-up)
    img = np.full((90, 160, 3), 90, np.uint8)
    img[50:, 100:] = (120, 50, 10)
    score, why = table_evidence(cv2.cvtColor(img, cv2.COLOR_BGR2HSV))
    assert score < 0.5 and "cut off" in why
    # a whole trapezoid in the middle: a table
    img = np.full((90, 160, 3), 90, np.uint8)
    cv2.fillPoly(img, [np.array([[50, 30], [110, 30], [125, 55], [35, 55]], np.int32)], (120, 50, 10))
    score, why = table_evidence(cv2.cvtColor(img, cv2.COLOR_BGR2HSV))
    assert score >= 0.9 and "table in view" in why


def test_cli(side_clip, tmp_path, capsys):
    truth, _ = side_clip
    out = tmp_path / "shots.json"
    assert main([str(truth.video), "--json", str(out), "-q"]) == 0
    d = json.loads(out.read_text())
    assert [s["kind"] for s in d["shots"]] == ["main", "other", "main"]
    bad = tmp_path / "bad.mp4"
    bad.write_text("not a video")
    assert main([str(bad), "-q"]) == 2
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0


def test_splitter_settles_each_frame_once_in_its_shot(side_clip):
    """ShotSplitter, detect_shots one frame at a time: every frame settled once,
    in order, after the end of the shot before it and before its own shot's
    end; at most MIN_SHOT - 1 frames held back; the same shots."""
    truth, frames = side_clip
    splitter = ShotSplitter(FPS)
    events = []
    for k, image in enumerate(frames):
        out = splitter.push(image)
        events += out
        settled = [e[1] for e in events if e[0] == "frame"]
        assert len(settled) >= k + 1 - (MIN_SHOT - 1)
    events += splitter.finish()
    assert [e[1] for e in events if e[0] == "frame"] == list(range(len(frames)))
    ends = [e[1] for e in events if e[0] == "end"]
    assert ends == splitter.shots == detect_shots(frames, FPS)
    shot = 0
    for e in events:
        if e[0] == "end":
            shot += 1
        else:
            assert ends[shot].start <= e[1] <= ends[shot].end
            assert e[2] is frames[e[1]]             # the frame itself, not a copy
    with pytest.raises(ShotError, match="no frames"):
        ShotSplitter(FPS).finish()
    with pytest.raises(ShotError, match="fps"):
        ShotSplitter(0)
