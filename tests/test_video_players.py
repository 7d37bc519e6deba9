"""Players from broadcast frames: roots on the floor against the synthetic
clip's truth (pipeline.fixtures.video, its true cameras, so only the player
step is measured), the floor geometry, the paddle estimate, bad input."""
import numpy as np
import pytest

from pipeline.video_annotation import players
from pipeline.video_annotation.camera import Camera
from pipeline.video_annotation.events import Hit
from pipeline.video_annotation.video_io import open_video
from world.scene import FLOOR_Z

CAM = Camera.look_at((0.3, -7.5, 3.5), (0, 0, 0), 1800.0)


@pytest.fixture(scope="session")
def clips(tmp_path_factory):
    from pipeline.fixtures.video.clip import make_broadcast_clip
    out = tmp_path_factory.mktemp("player_clips")
    return {view: make_broadcast_clip(out, view=view, size=(640, 360), seconds=2.0, seed=4, cut=False)
            for view in ("side", "end")}


def run_players(truth):
    A = truth.arrays
    w, h = truth.size
    finder = players.PlayerFinder()
    blobs, cams, times = {}, {}, {}
    for f in open_video(truth.video):
        cams[f.index] = Camera.from_params(w, h, A["cam_f"][f.index], A["cam_rvec"][f.index], A["cam_t"][f.index])
        blobs[f.index] = finder.blobs(f.image, cams[f.index])
        times[f.index] = f.time
    track = players.track_players(blobs, cams, times)
    err = np.linalg.norm(track.roots[:, :, :2] - A["player_root"][track.frames][:, :, :2], axis=2)
    return track, err


@pytest.mark.parametrize("view,limits", [("side", (0.10, 0.10)), ("end", (0.25, 0.16))])
def test_roots_against_the_fixture(clips, view, limits):
    track, err = run_players(clips[view])
    assert track.measured.mean(0).min() >= 0.9
    med = np.nanmedian(err, 0)
    assert med[0] <= limits[0] and med[1] <= limits[1], med
    assert np.nanpercentile(err, 90, 0).max() <= 1.5 * max(limits)
    # pelvis height of the standing humanoid, and each player at his own end
    assert np.allclose(track.roots[:, :, 2], clips[view].arrays["player_root"][track.frames][:, :, 2], atol=0.01)
    assert (track.roots[:, 0, 0] < 0).all() and (track.roots[:, 1, 0] > 0).all()
    # root_at: the nearest frame, NaN outside the track
    i = len(track.frames) // 2
    assert np.allclose(track.root_at(-1, track.times[i]), track.roots[i, 0])
    assert np.isnan(track.root_at(1, track.times[-1] + 5.0)).all()


def test_floor_point_inverts_projection():
    for X in ([-2.1, 0.3, FLOOR_Z], [2.4, -1.0, FLOOR_Z], [1.9, 1.2, FLOOR_Z]):
        uv = CAM.project(np.array(X))
        assert np.allclose(players.floor_point(CAM, uv, depth=0.0), X, atol=1e-6)
        head = np.array(X) + (0, 0, players.HEAD_TOP)
        assert np.allclose(players.floor_point(CAM, CAM.project(head), players.HEAD_TOP, 0.0), X, atol=1e-6)
    # the sole edge is moved away from the camera along the floor
    p = players.floor_point(CAM, CAM.project(np.array([-2.0, 0.0, FLOOR_Z])))
    assert p[1] > 0.0 and abs(np.linalg.norm(p[:2] - (-2.0, 0.0)) - players.FOOT_DEPTH) < 1e-6
    assert players.floor_point(CAM, (640.0, -2000.0)) is None      # above the horizon


def draw_scene(img, table, person=None, at=(-2.2, 0.1)):
    """The table top drawn from CAM in colour ``table`` and, with ``person``, a
    person-sized box of that colour standing at ``at`` (x, y)."""
    import cv2
    from pipeline.video_annotation.camera import TABLE_KEYPOINTS as K
    quad = CAM.project(np.array([K[k] for k in ("corner_xneg_yneg", "corner_xpos_yneg", "corner_xpos_ypos",
                                                "corner_xneg_ypos")]))
    cv2.fillConvexPoly(img, np.round(quad).astype(np.int32), table)
    if person is not None:
        foot = CAM.project(np.array([*at, FLOOR_Z]))
        head = CAM.project(np.array([*at, FLOOR_Z + players.HEAD_TOP]))
        h = foot[1] - head[1]
        cv2.rectangle(img, (int(foot[0] - 0.15 * h), int(head[1])), (int(foot[0] + 0.15 * h), int(foot[1])),
                      person, -1)
    return img


def scene_image(with_player, at=(-2.2, 0.1)):
    """A grey floor, a blue table and (optionally) a skin-coloured person at ``at``."""
    img = np.full((720, 1280, 3), (100, 90, 90), np.uint8)
    return draw_scene(img, (115, 50, 12), (100, 150, 205) if with_player else None, at)


def test_synthetic_person_and_empty_scene():
    finder = players.PlayerFinder()
    blobs = finder.blobs(scene_image(True), CAM)
    assert len(blobs) == 1 and not blobs[0].feet_hidden
    track = players.track_players({0: blobs}, {0: CAM}, {0: 0.0})
    assert np.linalg.norm(track.roots[0, 0, :2] - (-2.2, 0.1)) < 0.15
    assert np.isnan(track.roots[0, 1]).all() and not track.measured[0, 1]
    empty = finder.blobs(scene_image(False), CAM)
    assert empty == []
    track = players.track_players({0: empty}, {0: CAM}, {0: 0.0})
    assert np.isnan(track.roots).all()


def test_gaps_are_interpolated_up_to_a_limit():
    blob = players.PlayerFinder().blobs(scene_image(True), CAM)
    frames = {0: blob, 1: [], 2: blob, 30: [], 60: blob}
    times = {f: f / 50 for f in frames}
    track = players.track_players(frames, {f: CAM for f in frames}, times)
    assert track.measured[:, 0].tolist() == [True, False, True, False, True]
    assert np.isfinite(track.roots[1, 0]).all()              # 40 ms gap: filled
    assert np.isnan(track.roots[3, 0]).all()                 # 1.16 s gap: left unknown


def test_paddle_at_contact_interpolated_ready():
    def hit(t, side, pos):
        return Hit(t, int(t * 50), np.array(pos, float), np.zeros(3), np.zeros(3), np.zeros(3), side, 0, 1, 0.0)

    def root_at(side, t):
        return np.array([-2.0 + 0.1 * t, 0.0, 0.175]) if side < 0 else np.array([2.0, 0.0, 0.175])

    hits = [hit(1.0, -1, (-1.5, -0.4, 0.2)), hit(2.0, -1, (-1.3, 0.1, 0.3))]
    p, how = players.paddle_at(-1, 1.0, hits, root_at)
    assert how == "contact" and np.allclose(p, (-1.5, -0.4, 0.2))
    p, how = players.paddle_at(-1, 1.5, hits, root_at)
    off = 0.5 * ((np.array([-1.5, -0.4, 0.2]) - root_at(-1, 1.0)) + (np.array([-1.3, 0.1, 0.3]) - root_at(-1, 2.0)))
    assert how == "interpolated" and np.allclose(p, root_at(-1, 1.5) + off)
    p, how = players.paddle_at(1, 1.5, hits, root_at)               # no hit of his: the ready offset, his frame
    assert how == "ready offset" and np.allclose(p, (2.0 - 0.45, 0.25, 0.175))


@pytest.mark.parametrize("image", [np.zeros((10, 10), np.uint8), np.zeros((10, 10, 3), np.float32), "frame"])
def test_bad_images(image):
    with pytest.raises(ValueError, match="uint8 BGR image"):
        players.PlayerFinder().blobs(image)


def test_a_step_is_bounded_by_the_time_since_the_last_measure():
    """0.9 m in one 40 ms frame is another blob (refused); 0.9 m after 0.36 s unseen is a
    player's footwork (2.5 m/s: kept), where a fixed per-frame bound refused it."""
    finder = players.PlayerFinder()
    here, there = finder.blobs(scene_image(True), CAM), finder.blobs(scene_image(True, (-2.2, 1.0)), CAM)
    quick = players.track_players({0: here, 1: there}, {0: CAM, 1: CAM}, {0: 0.0, 1: 0.04})
    assert quick.measured[:, 0].tolist() == [True, False]
    frames = {0: here, **{f: [] for f in range(1, 9)}, 9: there}
    later = players.track_players(frames, {f: CAM for f in frames}, {f: f / 25 for f in frames})
    assert later.measured[[0, 9], 0].tolist() == [True, True]
    assert np.linalg.norm(later.roots[9, 0, :2] - (-2.2, 1.0)) < 0.15


def _far_from_background_plain(lab8):
    """The formula _far_from_background replaces: float Lab, bins by floor
    division, per peak the Euclidean norm, the minimum over peaks."""
    lab = lab8.reshape(-1, 3).astype(np.float32)
    q = (lab // 16).astype(np.int32)
    code = (q[:, 0] * 16 + q[:, 1]) * 16 + q[:, 2]
    counts = np.bincount(code, minlength=4096)
    peaks = np.flatnonzero(counts >= players.PEAK_FRAC * len(code))
    if len(peaks) == 0:
        peaks = np.array([int(np.argmax(counts))])
    dist = np.full(len(lab), np.inf, np.float32)
    for p in peaks:
        dist = np.minimum(dist, np.linalg.norm(lab - lab[code == p].mean(0), axis=1))
    return dist > players.FG_DIST


@pytest.mark.parametrize("seed", range(4))
def test_background_distance_is_the_plain_formula(seed):
    rng = np.random.default_rng(seed)
    # a few flat colours (background peaks) with noise and a random patch, and pure noise (no peak: the largest bin)
    base = rng.integers(0, 256, (4, 3))[rng.integers(0, 4, (90, 160))]
    image = np.clip(base + rng.normal(0, 6 * seed, base.shape), 0, 255).astype(np.uint8)
    image[20:50, 30:70] = rng.integers(0, 256, (30, 40, 3))
    for lab8 in (image, rng.integers(0, 256, (37, 53, 3)).astype(np.uint8), image[::2, 1::3]):
        got = players._far_from_background(lab8)
        assert got.dtype == bool and got.shape == (lab8.shape[0] * lab8.shape[1],)
        assert np.array_equal(got, _far_from_background_plain(lab8))
        assert 0 < got.sum() < got.size or seed == 0


def dark_hall_image(at=(-2.2, 0.1), table=(45, 42, 42)):
    """A WTT-like hall: near-black stands over the upper image (more than a
    background peak's share of it), a mid-grey floor, a dark grey table top
    and a player in black standing at ``at``."""
    img = np.full((720, 1280, 3), (70, 70, 72), np.uint8)
    img[:130] = (14, 12, 12)          # above the head: the floor shows between them
    return draw_scene(img, table, (14, 12, 12), at)


def test_a_player_in_black_before_dark_stands_and_a_grey_table():
    img = dark_hall_image()
    assert (img[..., 0] == 14).mean() > players.PEAK_FRAC      # black is a peak of the whole frame
    finder = players.PlayerFinder()
    # without the camera the frame's peaks hold the stands' black: the player is background
    assert not any(b.box[3] - b.box[1] > 100 for b in finder.blobs(img))
    # with it the background is the floor's colours, and the grey top (its own colour) is masked
    blobs = finder.blobs(img, CAM)
    track = players.track_players({0: blobs}, {0: CAM}, {0: 0.0})
    assert track.measured[0, 0] and np.linalg.norm(track.roots[0, 0, :2] - (-2.2, 0.1)) < 0.15
    assert not track.measured[0, 1]
    fg, scale = finder.mask(img, CAM)
    from pipeline.video_annotation.camera import TABLE_KEYPOINTS as K
    centre = CAM.project(np.array([(K["corner_xneg_yneg"][0] + K["corner_xpos_ypos"][0]) / 2 + 0.4, 0.2, 0.0]))
    u, v = np.round(centre * scale).astype(int)
    assert fg[v - 3:v + 4, u - 3:u + 4].sum() == 0      # the top is not a foreground blob


def test_floor_and_top_masks_need_the_floor_in_front_of_the_camera():
    floor, top = players.PlayerFinder._floor_and_top(CAM, 0.25, (180, 320))
    assert floor.sum() > top.sum() > 0 and not (top & ~floor).any()
    # a camera over the table looking along it has the far floor corners behind it: no masks,
    # and the mask falls back to the whole frame's colours
    over = Camera.look_at((0.0, 0.0, 2.0), (3.0, 0.0, 0.0), 900.0)
    assert players.PlayerFinder._floor_and_top(over, 0.25, (180, 320)) == (None, None)
    img = dark_hall_image()
    fg, _ = players.PlayerFinder().mask(img, over)
    assert np.array_equal(fg, players.PlayerFinder().mask(img)[0])
