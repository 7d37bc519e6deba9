"""Ball candidate helpers (pipeline/video_annotation/ball2d/candidates.py): the ballness
image, the white-change mask and a patch's streak axis, on small hand-made windows."""
import cv2
import numpy as np

from pipeline.video_annotation.ball2d.candidates import (DIFF_THRESH, _ballness, _dilated_components, _streak_axis,
                                                        _white_change)


def test_ballness_follows_the_ball_colour_line():
    """A pixel a ball covers by a share a moves that share of the way from the
    background towards the ball's colour: a washed-out streak keeps a times
    the full contrast; the red blade and skin, off that line, score low."""
    floor = np.array([97, 85, 85], np.float32)

    def centre(colour, share):
        win = np.tile(floor, (15, 15, 1))
        win[5:10, 5:10] = (1 - share) * floor + share * np.array(colour, np.float32)
        b = _ballness(win.astype(np.uint8))
        assert abs(float(np.median(b[0]))) < 1.0             # the border is the background
        return float(b[7, 7])

    orange, white = (30, 130, 250), (238, 238, 238)
    full = centre(orange, 1.0)
    assert abs(centre(orange, 0.3) - 0.3 * full) < 0.05 * full   # linear in the cover
    # max(R - B, min(B, G, R)) gives a 30 % orange streak nothing over the floor: this does
    assert centre(orange, 0.3) > 2 * DIFF_THRESH and centre(white, 0.3) > 3 * DIFF_THRESH
    assert centre((25, 25, 204), 1.0) < 0.25 * full and centre((95, 140, 190), 1.0) < 0.3 * full


def test_white_change_and_streak_axis():
    before = np.zeros((4, 4, 3), np.uint8)
    before[:] = (97, 85, 85)                                 # the floor
    before[2:, :] = (95, 140, 190)                           # skin
    now = before.astype(np.float32)
    now[0, 0] = 0.7 * now[0, 0] + 0.3 * 240                  # white ball's cover over the floor
    now[2, 0] = now[2, 0] + (0, 40, 40)                      # skin brightening (not alike in share)
    now[0, 1] = now[0, 1] + (-10, 30, 60)                    # a colour change, not towards white
    mask = _white_change(now.astype(np.uint8), before)
    assert mask[0, 0] == 255 and mask[2, 0] == 0 and mask[0, 1] == 0 and mask.sum() == 255
    streak = np.zeros((30, 40), bool)
    cv2.line(streak.view(np.uint8), (5, 5), (34, 20), 1, 3)
    axis, elong = _streak_axis(streak)
    assert elong > 4 and abs(abs(axis @ np.array([29.0, 15.0]) / np.hypot(29, 15)) - 1) < 0.02
    disc = np.zeros((30, 30), np.uint8)
    cv2.circle(disc, (15, 15), 8, 1, -1)
    assert _streak_axis(disc > 0)[1] < 1.2


def _pink_streak_frames(textured: bool, n: int = 4):
    """640 x 360 frames: a red floor, a white ball blurred over it (a pink streak,
    40 % cover, 14 x 5 px) moving 12 px a frame; with ``textured``, 400 grey
    specks that move each frame (the motion blobs of a real scene's texture)."""
    rng = np.random.default_rng(5)
    red, white = np.array([50, 35, 150], np.float32), np.array([240, 240, 240], np.float32)
    frames, centres = [], []
    for k in range(n):
        img = np.tile(red, (360, 640, 1))
        if textured:
            for x, y in rng.integers((0, 0), (640, 360), size=(400, 2)):
                img[max(0, y - 1):y + 2, max(0, x - 1):x + 2] = (120, 120, 120)
        cx, cy = 200 + 12 * k, 180
        img[cy - 2:cy + 3, cx - 7:cx + 7] = 0.6 * red + 0.4 * white
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
        centres.append((cx - 0.5, float(cy)))
    return frames, centres


def test_a_pink_streak_over_a_red_floor_is_a_candidate_in_a_textured_scene():
    """A white ball blurred over a red floor is pink: in no colour class, and it
    changes red little (not the orange change); the white change finds it. Only
    in textured frames (BUSY_BLOBS): in the plain synthetic renders a player's
    highlight over the blue table changes that way too."""
    from pipeline.video_annotation.ball2d.candidates import CandidateDetector

    def found(textured):
        frames, centres = _pink_streak_frames(textured)
        det = CandidateDetector(640, 360)
        det.start(det.reduce(frames[0]))
        scan = None
        for img in frames[1:]:
            scan = det.scan(img, det.reduce(img))
            det.remember(scan)
        u, v = centres[-1]
        return [c for c in scan.candidates if np.hypot(c.u - u, c.v - v) <= 2.0]

    near = found(textured=True)
    assert len(near) == 1 and near[0].colour >= 0.45 and 4.0 <= near[0].width <= 7.5
    assert found(textured=False) == []


def test_dilated_components_are_the_whole_box_labelling():
    """The faint search labels only round the set pixels of its box: the same
    components, numbered alike, with the same stats and labels as the whole
    box's labelling (one and two OpenCV threads; set pixels at the box's
    edges, odd corners, scattered noise); None for an empty box."""
    rng = np.random.default_rng(7)
    threads = cv2.getNumThreads()
    shrunk = whole = 0
    try:
        for trial in range(400):
            hs, ws = 180, 320
            white = np.zeros((hs, ws), np.uint8)
            y0, x0 = int(rng.integers(0, 60)), int(rng.integers(0, 120))
            y1, x1 = int(rng.integers(y0 + 2, hs + 1)), int(rng.integers(x0 + 2, ws + 1))
            for _ in range(int(rng.integers(1, 30))):
                cy, cx = int(rng.integers(y0, y1)), int(rng.integers(x0, x1))
                white[cy:min(y1, cy + int(rng.integers(1, 10))), cx:min(x1, cx + int(rng.integers(1, 10)))] = 255
            if trial % 3 == 0:
                white[y0:y1, x0:x1] |= ((rng.random((y1 - y0, x1 - x0)) < 0.01) * 255).astype(np.uint8)
            if trial % 5 == 0:
                white[y0, x0] = white[y1 - 1, x1 - 1] = 255        # on the box's corners
            cv2.setNumThreads(1 + trial % 2)
            gy0, gx0, gy1, gx1 = max(0, y0 - 1), max(0, x0 - 1), min(hs, y1 + 1), min(ws, x1 + 1)
            n, lab, stats, _ = cv2.connectedComponentsWithStats(
                cv2.dilate(white[gy0:gy1, gx0:gx1], np.ones((3, 3), np.uint8)), connectivity=8)
            stats[:, 0] += gx0
            stats[:, 1] += gy0
            n2, lab2, stats2, top, left = _dilated_components(white, gy0, gx0, gy1, gx1)
            assert n2 == n and n > 1
            assert (stats2[1:] == stats[1:]).all()
            h, w = lab2.shape
            shrunk += h * w
            whole += lab.size
            assert (lab[top - gy0:top - gy0 + h, left - gx0:left - gx0 + w] == lab2).all()
            outside = np.ones(lab.shape, bool)
            outside[top - gy0:top - gy0 + h, left - gx0:left - gx0 + w] = False
            assert not lab[outside].any()                  # nothing labelled outside the shrunk box
        assert shrunk < 0.9 * whole                        # the point: fewer pixels labelled
        assert _dilated_components(np.zeros((40, 60), np.uint8), 0, 0, 40, 60) is None
    finally:
        cv2.setNumThreads(threads)
