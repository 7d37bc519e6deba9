"""The 2D ball stage's faster forms give the values of the plain formulas they
replace, bit for bit (the annotate outputs must not move): the orange change
test on the few pixels whose red rose, the colour classes as uint8 boxes
(and converted at the moving pixels only), and a reduced mask's full-size window by repetition."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.video_annotation.ball2d import candidates as cand


def _change_colour_plain(now, before):
    d = now.astype(np.int16) - before.astype(np.int16)
    db, dg, dr = d[..., 0], d[..., 1], d[..., 2]
    return ((dr > cand.DIFF_THRESH) & (20 * db < -3 * dr) & (5 * dg > -dr)).astype(np.uint8) * 255


def _colour_plain(patch, blob):
    import cv2
    px = patch[blob]
    if len(px) > 4:
        px = px[np.argsort(px.sum(1))[-max(2, len(px) // 3):]]
    hsv = cv2.cvtColor(px.reshape(-1, 1, 3), cv2.COLOR_BGR2HSV).reshape(-1, 3).astype(float)
    hue, sat, val = hsv[:, 0], hsv[:, 1], hsv[:, 2]
    orange = (hue >= 4) & (hue <= 24) & (sat >= 145) & (val >= 120)
    white = ((sat <= 50) & (val >= 170)) | ((hue >= 95) & (hue <= 130) & (sat <= 130) & (val >= 150))
    return float(np.mean(orange | white))


def _frames(seed, shape):
    """Two frames alike but for a moved bright disc and orange smear, and noise: many pixels on each test's edges."""
    rng = np.random.default_rng(seed)
    before = rng.integers(0, 256, shape, np.uint8)
    now = np.clip(before.astype(int) + rng.integers(-60, 61, shape), 0, 255).astype(np.uint8)
    now[5:12, 5:12] = (20, 140, 250)
    return now, before


@pytest.mark.parametrize("shape", [(360, 640, 3), (37, 53, 3), (1, 1, 3), (0, 4, 3)])
def test_change_colour_matches_the_plain_test(shape):
    for seed in range(5):
        now, before = _frames(seed, shape)
        got = cand._change_colour(now, before)
        assert got.dtype == np.uint8 and got.shape == shape[:2]
        assert np.array_equal(got, _change_colour_plain(now, before))
        box = (slice(1, None), slice(2, None))     # a box of a frame: not contiguous
        assert np.array_equal(cand._change_colour(now[box], before[box]), _change_colour_plain(now[box], before[box]))
    now, before = _frames(0, (40, 40, 3))
    assert np.count_nonzero(cand._change_colour(now, before)) > 20     # the orange disc and noise do count


def test_colour_matches_the_float_classes():
    rng = np.random.default_rng(4)
    for i in range(300):
        patch = rng.integers(0, 256, (12, 12, 3), np.uint8)
        if i % 2:                                  # near the class edges: orange and white shades
            patch[: 6] = np.clip(np.array([(10, 120, 250), (200, 200, 200)])[i % 4 // 2]
                                 + rng.integers(-40, 41, (6, 12, 3)), 0, 255)
        blob = rng.random((12, 12)) < rng.uniform(0.05, 0.9)
        blob[0, 0] = True
        got = cand.CandidateDetector._colour(patch, blob)
        assert got == _colour_plain(patch, blob)
    ball = np.zeros((4, 4, 3), np.uint8)
    ball[:] = (0, 128, 255)                        # orange: all its pixels count
    assert cand.CandidateDetector._colour(ball, np.ones((4, 4), bool)) == 1.0


@pytest.mark.parametrize("ds", [1, 2, 3])
def test_full_size_window_is_the_per_pixel_lookup(ds):
    rng = np.random.default_rng(ds)
    reduced = (rng.random((30, 50)) > 0.6).astype(np.uint8) * 255
    for _ in range(200):
        y0, x0 = rng.integers(0, 30 * ds - 1), rng.integers(0, 50 * ds - 1)
        y1, x1 = rng.integers(y0 + 1, 30 * ds + 1), rng.integers(x0 + 1, 50 * ds + 1)
        got = cand._full_size(reduced, (slice(y0, y1), slice(x0, x1)), ds)
        want = reduced[np.arange(y0, y1)[:, None] // ds, np.arange(x0, x1)[None] // ds]
        assert np.array_equal(got, want)
    with pytest.raises(ValueError, match="not inside"):
        cand._full_size(reduced, (slice(0, 30 * ds + 2), slice(0, 4)), ds)


def test_colour_classes_at_the_moving_pixels_are_the_full_frame_ones():
    import cv2
    rng = np.random.default_rng(5)
    small = rng.integers(0, 256, (90, 160, 3), np.uint8)
    small[10:20, 10:40] = (20, 130, 250)           # orange and white patches: both classes hit
    small[30:40, 10:40] = (235, 240, 245)
    mask = (rng.random((90, 160)) > 0.7).astype(np.uint8) * 255
    mask[10:40, 10:40] = 255
    loose, strict = cand._colour_classes(small, mask)
    hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
    want_loose = (cv2.inRange(hsv, (4, 120, 110), (24, 255, 255)) | cv2.inRange(hsv, (0, 0, 150), (180, 80, 255))
                  | cv2.inRange(hsv, (95, 0, 140), (130, 140, 255)))
    want_strict = (cv2.inRange(hsv, (4, 145, 120), (24, 255, 255)) | cv2.inRange(hsv, (0, 0, 170), (180, 50, 255))
                   | cv2.inRange(hsv, (95, 0, 150), (130, 130, 255)))
    on = mask > 0
    assert np.array_equal(loose[on], want_loose[on]) and np.array_equal(strict[on], want_strict[on])
    assert not loose[~on].any() and not strict[~on].any()
    assert strict[10:20, 10:40].all() and strict[30:40, 10:40].all()
    empty = cand._colour_classes(small, np.zeros((90, 160), np.uint8))
    assert not empty[0].any() and not empty[1].any()
