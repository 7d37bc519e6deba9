"""Ball candidates and tracks while the camera pans over a textured scene
(ball2d.candidates: the shifted comparison of busy frames; ball2d.tracker:
still things are not reported)."""
from __future__ import annotations

import cv2
import numpy as np

from pipeline.video_annotation.ball2d.candidates import CandidateDetector, _dft_size
from pipeline.video_annotation.ball2d.tracker import BallTracker

W, H = 1280, 720
PAN = 3.0          # px/frame the view moves right (the scene moves left in the image)


def _scene(seed=0):
    """A dark floor with white lettering all over it (the boards and floor logos of a real hall)."""
    rng = np.random.default_rng(seed)
    img = np.full((H + 40, W + 400, 3), 45, np.uint8)
    for _ in range(90):
        x, y = int(rng.integers(0, W + 380)), int(rng.integers(20, H + 30))
        text = "".join(rng.choice(list("WTTSMASHSPORT01"), 3))
        cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (235, 235, 235), 2, cv2.LINE_AA)
    return img


def _frames(n=14, ball=True):
    scene = _scene()
    out, path = [], []
    for i in range(n):
        x0 = PAN * i
        m = np.float32([[1, 0, -x0], [0, 1, 0]])
        img = cv2.warpAffine(scene, m, (W, H), flags=cv2.INTER_LINEAR)
        p = np.array([300.0 + 22 * i, 200.0 + 9 * i + 0.6 * i * i])
        if ball:
            cv2.circle(img, (int(round(p[0])), int(round(p[1]))), 4, (250, 250, 250), -1, cv2.LINE_AA)
        out.append(img)
        path.append(p)
    return out, np.array(path)


def test_pan_over_lettering_leaves_the_ball():
    frames, path = _frames()
    plain, shifted = [], []
    for compare in (False, True):
        det = CandidateDetector(W, H)
        if not compare:
            det.busy_blobs = float("inf")       # the plain double difference, for the contrast
        counts, found, flows = [], [], []
        for i, img in enumerate(frames):
            small = det.reduce(img)
            if not det.started:
                det.start(small)
                continue
            scan = det.scan(img, small)
            det.remember(scan)
            if i < 2:
                continue
            counts.append(len(scan.candidates))
            found.append(min(np.hypot(c.u - path[i, 0], c.v - path[i, 1]) for c in scan.candidates)
                         if scan.candidates else np.inf)
            flows.append(det.flow_at(640.0, 360.0))
        (plain if not compare else shifted).append((np.array(counts), np.array(found), np.array(flows)))
    p_counts, _, _ = plain[0]
    s_counts, s_found, s_flows = shifted[0]
    assert np.median(p_counts) >= 60                  # the pan lights up the lettering ...
    assert np.median(s_counts) <= 0.25 * np.median(p_counts)   # ... the shifted comparison far less
    assert (s_found <= 2.0).all()                     # and the ball is found in every frame
    # the pan measured: its direction, and its size to about a third (phase correlation's
    # subpixel peak pulls a half-pixel shift at the reduced size towards a whole one; the
    # comparison's 3 x 3 neighbourhood covers that)
    assert np.allclose(s_flows[:, 1], 0.0, atol=0.4)
    assert (s_flows[:, 0] < -0.5 * PAN).all() and (s_flows[:, 0] > -1.4 * PAN).all()


def test_still_lettering_is_not_reported_while_panning():
    frames, path = _frames(n=24, ball=False)
    tracker = BallTracker(W, H, 25.0)
    reported = [tracker.update(img, i / 25, i) for i, img in enumerate(frames)]
    assert all(d is None for d in reported)


def test_the_ball_is_tracked_through_the_pan():
    frames, path = _frames(n=16)
    tracker = BallTracker(W, H, 25.0)
    got = {}
    for i, img in enumerate(frames):
        d = tracker.update(img, i / 25, i)
        for x in tracker.recovered + ([d] if d is not None else []):
            got[x.index] = (x.u, x.v)
    assert len(got) >= 12
    assert max(np.hypot(u - path[k, 0], v - path[k, 1]) for k, (u, v) in got.items()) <= 3.0


def test_dft_sizes_are_even_and_unpadded():
    for n in (45, 53, 90, 107, 180):
        k = _dft_size(n)
        assert k <= n and k % 2 == 0 and cv2.getOptimalDFTSize(k) == k and k >= n - 8
