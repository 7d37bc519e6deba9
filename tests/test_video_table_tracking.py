"""The table followed between full searches (table_detect's cheap update):
the last full search's colour clusters assign the next key frame's pixels
(``tracked_region``, no k-means), the edge search starts where the last two
key cameras say the table will be (``_extrapolate``), and a full search
takes over where that does not fit."""
import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_video_table import SIZE, TABLES, FLOORS, render_table

from pipeline.video_annotation import table_detect
from pipeline.video_annotation.camera import TABLE_KEYPOINTS, Camera, project_points
from pipeline.video_annotation.table_detect import (_calibrate_first, _contrast_search, _extrapolate, calibrate_shot,
                                                    detect_table, tracked_region)

EYE, F = (0.4, -7.0, 3.5), 1800.0           # the high side view of test_video_table
X = np.array(list(TABLE_KEYPOINTS.values()) + [[0.5, 0.3, 0.4], [-1.0, -0.5, 0.2]])


def _grey_on_red(cam, seed):
    """A grey table on a red floor: no blue, so the colour-clustering path."""
    return render_table(cam, seed=seed, table_colour=TABLES["grey"], floor_colour=FLOORS["red"])


def _pan(n, step_m, zoom=0.0):
    """Cameras about one centre, the look-at point moving step_m a frame along x."""
    return [Camera.look_at(EYE, (step_m * i, 0.0, 0.0), F * (1 + zoom * i), *SIZE) for i in range(n)]


def _px_apart(a: Camera, b: Camera) -> float:
    return float(np.nanmax(np.linalg.norm(a.project(X) - b.project(X), axis=1)))


def test_the_tracked_region_matches_the_full_search_a_few_px_on():
    """The top found with the last frame's clusters is the full search's top
    on the new frame (the table moved about 9 px): the masks agree but for a
    fraction of a percent of their pixels."""
    cams = _pan(2, 0.04)
    first, moved = _grey_on_red(cams[0], 0), _grey_on_red(cams[1], 1)
    model = _contrast_search(first, first.shape[0] * first.shape[1])[3]
    quad = np.array([cams[0].project(TABLE_KEYPOINTS[k]) for k in table_detect._CYCLE])
    assert 5 < np.abs(np.array([cams[1].project(TABLE_KEYPOINTS[k]) for k in table_detect._CYCLE]) - quad).max() < 14
    cheap = tracked_region(moved, quad, model, 16.0)[0].astype(bool)
    full = _contrast_search(moved, moved.shape[0] * moved.shape[1])[0].astype(bool)
    assert (cheap ^ full).sum() < 0.005 * full.sum(), ((cheap ^ full).sum(), full.sum())


def test_a_pan_too_fast_for_the_last_quad_is_followed_cheaply_and_within_a_px_of_full_searches(monkeypatch):
    """Key frames 4 frames apart, the table 30-40 px further each time: more
    than the edge profiles reach from the last quad (12 px), so the search
    starts from the camera extrapolated from the last two. Each key frame from the third is
    found by the cheap update (no k-means: counted), within 1 px of the full
    search of that frame at the 10 keypoints and two points off the table,
    and within 2 px of the truth."""
    n, every = 17, 4
    cams = _pan(n, 0.035, zoom=0.002)
    imgs = [_grey_on_red(c, i) for i, c in enumerate(cams)]
    step = np.abs(cams[every].project(X[:4]) - cams[0].project(X[:4])).max()
    assert 30 < step < 45, step
    searches = []
    full_search = table_detect._contrast_search
    monkeypatch.setattr(table_detect, "_contrast_search", lambda *a: searches.append(1) or full_search(*a))
    shot = calibrate_shot(imgs, fps=25, every=every)
    assert not shot.failures
    keys = sorted(shot.detections)
    assert keys == list(range(0, n, every))
    # the second key frame has no motion to go by yet: the last quad is too far off, a full search
    assert [shot.detections[k].tracked for k in keys] == [False, False] + [True] * (len(keys) - 2), \
        [(k, shot.detections[k].tracked) for k in keys]
    # k-means in the first calibration and the second key frame's searches only
    assert 2 <= len(searches) <= 3, len(searches)
    monkeypatch.setattr(table_detect, "_contrast_search", full_search)
    for k in keys[1:]:
        _, full = _calibrate_first(imgs[k])
        assert _px_apart(shot.cameras[k], full.camera) < 1.0, k
    for i, c in enumerate(cams):
        assert _px_apart(shot.cameras[i], c) < 2.0, i


def test_a_jump_the_cheap_update_cannot_follow_falls_back_to_the_full_search(monkeypatch):
    """The view jumps between two key frames (the table 150 px off where the
    pan so far puts it): the cheap update finds no table edges there, the full
    search of the whole frame does, and the camera is right. Clustered: the
    first calibration's frame, then the jump's whole frame; not the jump's box
    near the last table, whose search would start from the same quad (its
    edges fail there too: checked)."""
    cams = _pan(9, 0.01)
    cams[8] = Camera.look_at(EYE, (0.9, 0.3, 0.0), F, *SIZE)
    assert np.abs(cams[8].project(X[:4]) - cams[7].project(X[:4])).max() > 150
    imgs = [_grey_on_red(c, i) for i, c in enumerate(cams)]
    searches = []
    full_search = table_detect._contrast_search
    monkeypatch.setattr(table_detect, "_contrast_search",
                        lambda bgr, area: searches.append(bgr.shape[:2]) or full_search(bgr, area))
    cheap_calls = []
    detect = table_detect._detect

    def recorded(image, box, camera, view, prev_quad=None, colour=None):
        try:
            return detect(image, box, camera, view, prev_quad, colour)
        except table_detect._EdgesNotFound:
            if colour is not None:
                cheap_calls.append(((image, box, camera, view, prev_quad), "edges"))
            raise

    monkeypatch.setattr(table_detect, "_detect", recorded)
    shot = calibrate_shot(imgs, fps=25, every=4)
    assert searches == [imgs[0].shape[:2]] * 2, searches
    assert not shot.failures
    assert shot.detections[4].tracked and not shot.detections[8].tracked
    assert _px_apart(shot.cameras[8], cams[8]) < 2.0
    # the box search skipped: from the quad the jump's key frame was searched from, it finds no edges either
    (image, box, cam, view, quad), outcome = cheap_calls[-1]
    assert image is imgs[8] and outcome == "edges"
    monkeypatch.setattr(table_detect, "_contrast_search", full_search)
    with pytest.raises(table_detect.TableNotFound):
        detect(image, box, cam, view, quad)


def test_cheap_false_is_the_full_search():
    """``detect_table(..., cheap=False)`` with a prev that has a colour model
    finds what a search without the model finds (the same pixels)."""
    cams = _pan(2, 0.03)
    first, moved = _grey_on_red(cams[0], 0), _grey_on_red(cams[1], 1)
    prev = detect_table(first)
    assert prev.colour is not None and not prev.tracked
    cheap = detect_table(moved, prev=prev)
    full = detect_table(moved, prev=prev, cheap=False)
    assert cheap.tracked and not full.tracked
    plain = detect_table(moved, prev=prev.__class__(prev.points, prev.score, prev.reason, prev.view, prev.lines))
    assert full.points == plain.points
    err = max(np.hypot(*np.subtract(cheap.points[k], full.points[k])) for k in full.points)
    assert err < 0.5, err


def test_extrapolate_continues_a_steady_pan_and_zoom():
    """Three cameras a steady step apart about one centre: the third from the
    first two, to 1e-6 px; half a step on is between them."""
    start = Camera.look_at(EYE, (0, 0, 0), F, *SIZE)
    turn = Rotation.from_rotvec([0.004, -0.011, 0.002])
    cams = []
    for i in range(3):
        R = (turn ** i).as_matrix() @ start.R
        cams.append(Camera(*SIZE, F * 1.01 ** i, F * 1.01 ** i, start.cx, start.cy, R, -R @ start.centre))
    nxt = _extrapolate(cams[0], cams[1], 1.0)
    assert _px_apart(nxt, cams[2]) < 1e-3
    assert np.allclose(nxt.centre, cams[1].centre)
    assert abs(nxt.fx / cams[2].fx - 1) < 1e-12
    two = _extrapolate(cams[0], cams[1], 0.0)
    assert _px_apart(two, cams[1]) < 1e-9


@pytest.mark.parametrize("dist", [(), (0.0,), (-0.12,), (0.05, -0.01, 0.001, -0.002, 0.003)])
def test_project_points_is_opencvs_projection(dist):
    """The projection the calibrations' least squares use is OpenCV's (its
    distortion model, k1 k2 p1 p2 k3), NaN behind the camera."""
    cam = Camera.look_at(EYE, (0, 0, 0), F, *SIZE, dist=dist)
    pts = np.vstack([X, [[0.4, -9.0, 3.5]]])          # the last behind the camera
    got = project_points(cam.fx, cam.fy, cam.cx, cam.cy, cam.R, cam.t, cam.dist, pts)
    assert np.isnan(got[-1]).all() and np.isfinite(got[:-1]).all()
    ref = cv2.projectPoints(pts[:-1], cam.rvec, cam.t, cam.K, np.r_[dist, np.zeros(5)][:max(5, len(dist))] if dist else None)[0][:, 0]
    assert np.abs(got[:-1] - ref).max() < 1e-6
    assert np.array_equal(cam.project(pts), got, equal_nan=True)


def test_the_whole_frame_search_is_made_once_per_image_the_net_per_camera(monkeypatch):
    """A key frame tracking does not fit detects the whole frame again with
    other cameras (the last key frame's, none, a first calibration's): the
    top, edges and corners once per image and box, the net's points with each
    camera; every detection the same as a fresh search's. A frame without a
    table fails alike each time, searched once; the next image is searched
    anew (the memo holds the last image only)."""
    cams = _pan(2, 0.03)
    img, other = _grey_on_red(cams[0], 0), _grey_on_red(cams[1], 1)
    calls = []
    surface = table_detect._surface
    monkeypatch.setattr(table_detect, "_surface", lambda *a: calls.append(a[0]) or surface(*a))

    def fresh(image, **kw):
        table_detect._SURFACE_MEMO.clear()
        table_detect._REGION_MEMO.clear()
        return detect_table(image, **kw)

    first, cal = _calibrate_first(img)
    tilted = Camera.look_at(EYE, (0.0, 0.0, 0.3), F, *SIZE)       # a camera whose vertical differs
    expected = [fresh(img), fresh(img, camera=cal.camera, view=first.view), fresh(img, camera=tilted, view="side")]
    calls.clear()
    table_detect._SURFACE_MEMO.clear()
    got = [detect_table(img), detect_table(img, camera=cal.camera, view=first.view),
           detect_table(img, camera=tilted, view="side")]
    assert len(calls) == 1
    for g, e in zip(got, expected):
        assert g.points == e.points and g.reason == e.reason and g.view == e.view and g.score == e.score
        assert np.array_equal(g.lines, e.lines)
    assert got[0].points != got[2].points        # the net's points follow the camera
    detect_table(other)
    assert len(calls) == 2 and np.array_equal(table_detect._SURFACE_MEMO.image, other)
    blank = np.full((SIZE[1], SIZE[0], 3), 90, np.uint8)
    for _ in range(2):
        with pytest.raises(table_detect.TableNotFound):
            detect_table(blank)
    assert len(calls) == 3


def test_members_is_isin():
    """The colour search's component masks: ``np.isin``'s, as uint8 0/1, for one
    label and several (in any order, repeated), on label images of cv2's kind."""
    rng = np.random.default_rng(3)
    for trial in range(60):
        n = int(rng.integers(2, 40))
        cc = rng.integers(0, n, (int(rng.integers(5, 90)), int(rng.integers(5, 160)))).astype(np.int32)
        labels = [int(v) for v in rng.integers(1, n, int(rng.integers(1, 6)))]
        got = table_detect._members(cc, labels, n)
        assert got.dtype == np.uint8 and got.shape == cc.shape
        assert np.array_equal(got, np.isin(cc, labels).astype(np.uint8))


def test_a_reused_frame_buffer_is_searched_anew():
    """A reader that decodes every frame into one array: the searches' memo compares the
    image by content, so the second frame gets its own table, not the first's."""
    cams = _pan(2, 0.03)
    img, other = _grey_on_red(cams[0], 0), _grey_on_red(cams[1], 1)
    table_detect._SURFACE_MEMO.clear()
    table_detect._REGION_MEMO.clear()
    expected = detect_table(other.copy())
    buffer = img.copy()
    first = detect_table(buffer)
    buffer[:] = other
    got = detect_table(buffer)
    assert got.points == expected.points and got.points != first.points
