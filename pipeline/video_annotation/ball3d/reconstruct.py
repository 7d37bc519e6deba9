"""The public entry of the ball reconstruction: ``reconstruct_ball_3d``, the
2D track cut into flights, each fitted, joined across hits, and the result
(``Trajectory``: per sample position, velocity and one-sigma uncertainty).

A segment that no flight explains (under 90 % of its points within
``gate_px``, or a flight passing under the table top), or a short one (at most
SHORT_OBS observations), is also fitted by ``multistart.fit_whole`` (starts
over a grid of bounce times), and the better fit kept. One that still no
flight explains is cut at its biggest kink (possible bounce, or a kink too
near a short stretch's end to cut at once: ``track.cut_points``), recursively;
the cut stands when the one flight is far off (under CUT_OK of the points
explained, or an RMS beyond FAR_GATES gates) and either both sides' flights
are good or a side of SURE_SIDE observations has a good flight and the two
together explain at least CUT_OK (the other may stay poor: a hit the 2D
track missed near a shot's start), or when both sides' flights are good and
both sides have SURE_SIDE observations (any flight explains 6 points: a
short side is no evidence).
The gate widens to NOISE_GATE sigmas of the track's own detection noise
(``track.noise_px``: 2 px of noise leaves 12 % of a right flight's points
beyond 4 px). The uncertainty of each position is the fit's covariance
propagated through the finite-difference Jacobian of the flight, one sigma
per axis in metres.
"""
from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np

from pipeline.video_annotation.ball3d.flight_fit import FD_EPS, fit_flights
from pipeline.video_annotation.ball3d.join import anchor, short_after_hit
from pipeline.video_annotation.ball3d.multistart import fit_whole
from pipeline.video_annotation.ball3d.parallel import solve_stretches
from pipeline.video_annotation.ball3d.track import MIN_OBS, SURE_SIDE, check_track, cut_points, noise_px, outliers
from pipeline.video_annotation.camera import Camera
from world.ball import BallParams
from world.ballistics import fly_through

log = logging.getLogger("pipeline.video_annotation.ball3d")

NOISE_GATE = 3.0         # gate at least this many noise sigmas (99 % of a 2D Gaussian's points within)
CUT_OK = 0.6             # a short cut stands only when the one flight explains less than this share
FAR_GATES = 3.0          # a one flight with an RMS beyond this many gates is far off (a hit, not a bounce it models poorly)
SHORT_OBS = 30           # stretches of at most this many observations always get the multi-start fit


@dataclasses.dataclass
class Bounce:
    t: float
    position: np.ndarray      # ball centre at contact (z = r), table frame, m
    segment: int


@dataclasses.dataclass
class Segment:
    start: int                # track indices [start, stop)
    stop: int
    state: np.ndarray         # (9,) position, velocity, spin at times[start]
    rms_px: float             # reprojection RMS over its observations
    n_obs: int


@dataclasses.dataclass
class Trajectory:
    """Per track sample: position, velocity, sigma (m, per axis), segment (-1:
    not reconstructed), residual (px, NaN where there was no observation)."""
    times: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    sigma: np.ndarray
    segment: np.ndarray
    residual_px: np.ndarray
    segments: list[Segment]
    bounces: list[Bounce]

    @property
    def rms_px(self) -> float:
        r = self.residual_px[np.isfinite(self.residual_px)]
        return float(np.sqrt(np.mean(r ** 2))) if len(r) else math.nan


def reconstruct_ball_3d(camera: Camera, times, uv, conf=None, params: BallParams | None = None,
                        events=None, fit_spin: bool = True, gate_px: float = 4.0,
                        kink_px: float = 8.0, jobs: int = 1) -> Trajectory:
    """The 3D ball trajectory (table frame) of a timestamped 2D track.

    camera: intrinsics and extrinsics (``camera.Camera``, e.g. ``load_camera``).
    times: (T,) s, strictly increasing. uv: (T, 2) pixels, NaN for misses.
    conf: (T,) detection confidence in [0, 1] (weights; 0 = ignore), default 1.
    params: the ball model (default ``BallParams()``: drag and Magnus).
    events: optional hit times (s): the track is cut there, whatever its kinks.
    fit_spin: fit the spin too (else zero spin). gate_px: reprojection error
    (px) within which a point counts as explained (a segment needs 90 %; twice
    the Huber threshold of the fit). kink_px: 2D velocity jump (px per frame)
    that may be an event; about 3x the noise of the local velocity (1 px of
    detection noise gives ~2.4 px/frame; a bounce or a hit gives 15-60).
    jobs: 2 fits the stretches between sure cuts in two processes
    (``parallel.solve_stretches``: a forked child; the same result).

    Returns a Trajectory: position, velocity and one-sigma uncertainty (m) at
    every track time (extrapolated over misses inside a segment), the segment
    of each sample, the segments' fitted states, the table bounces (from the
    simulated flight) and the per-point reprojection residuals (px).
    Raises TrackError for unusable tracks."""
    params = BallParams() if params is None else params
    times, uv, conf, seen = check_track(times, uv, conf)
    obs_idx = np.flatnonzero(seen)
    # noisy detections widen the gate (a right flight leaves points > 4 px off at 2 px of noise)
    noise = noise_px(times[obs_idx], uv[obs_idx])
    if NOISE_GATE * noise > gate_px:
        log.info("detection noise %.1f px: gate %.1f -> %.1f px", noise, gate_px, NOISE_GATE * noise)
        gate_px = NOISE_GATE * noise
    bad = outliers(times[obs_idx], uv[obs_idx], 3 * gate_px)
    if bad.any():
        log.info("%d isolated outlier(s) in the 2D track dropped (samples %s)", bad.sum(), obs_idx[bad].tolist())
        obs_idx = obs_idx[~bad]

    starts, maybe, weak = cut_points(camera, times, uv, obs_idx, events, kink_px)
    candidates = {**weak, **maybe}           # where a segment no flight explains may be cut

    def fit_segment(a, b):
        return fit_flights(camera, times, uv, conf, obs_idx[a:b], sorted(k - a for k in maybe if a + 3 <= k < b),
                           params, fit_spin, gate_px)

    def solve(a, b):
        """Segments of observations a..b-1: one flight, else cut at the biggest kink."""
        inside = [k for k in candidates if a + MIN_OBS <= k <= b - MIN_OBS]
        if b - a < MIN_OBS:
            return [[a, b, None]]
        f = fit_segment(a, b)
        if not f.good or b - a <= SHORT_OBS:
            # multi-start over the bounce time, the kink-guided fit among the starts
            g = fit_whole(camera, times, uv, conf, obs_idx[a:b], params, fit_spin, gate_px, extra=[f.state])
            if g is not None and g.key() > f.key():
                f = g
        if f.good or not inside:
            if not f.good:
                log.warning("samples %d-%d: the best flight explains %.0f %% of the track within %.1f px%s",
                            obs_idx[a], obs_idx[b - 1], 100 * f.ok_fraction, gate_px,
                            "" if f.plausible else " and passes under the table top")
            return [[a, b, f]]
        k = max(inside, key=candidates.get)
        far = f.ok_fraction < CUT_OK or float(np.sqrt(np.mean(f.resid ** 2))) > FAR_GATES * gate_px
        if not far and min(k - a, b - k) < SURE_SIDE:
            # the rule below cannot let this cut stand: spare fitting its halves
            log.warning("samples %d-%d: the best flight explains %.0f %% of the track within %.1f px and a cut "
                        "does not help", obs_idx[a], obs_idx[b - 1], 100 * f.ok_fraction, gate_px)
            return [[a, b, f]]
        halves = solve(a, k) + solve(k, b)
        # a cut stands when the one flight is far off (a hit: under CUT_OK of
        # the points explained, or an RMS beyond FAR_GATES gates) and either
        # the cut's flights explain their stretches or a side of SURE_SIDE
        # observations has a good flight and the cut's flights together explain
        # at least CUT_OK of the points (the other side may stay poor: a hit
        # the 2D track missed, hidden by the player, a few points from a shot's
        # start); or when its flights explain their stretches and both sides
        # are long enough to fix a flight by themselves; else the one flight (a
        # false kink near a short track's end: the bounce distorts the test;
        # any flight explains 6 points)
        good = [h[2] is not None and h[2].good for h in halves]
        explained = sum(h[2].ok_fraction * (h[1] - h[0]) for h in halves if h[2] is not None) / (b - a)
        long_good = any(g and h[1] - h[0] >= SURE_SIDE for g, h in zip(good, halves))
        if (far and (all(good) or (long_good and explained >= CUT_OK))
                or (all(good) and min(k - a, b - k) >= SURE_SIDE)):
            return halves
        log.warning("samples %d-%d: the best flight explains %.0f %% of the track within %.1f px and a cut "
                    "does not help", obs_idx[a], obs_idx[b - 1], 100 * f.ok_fraction, gate_px)
        return [[a, b, f]]

    # the stretches between sure cuts are independent: with jobs 2 shared out between two processes
    stretches = list(zip(starts, starts[1:] + [len(obs_idx)]))
    segs = [s for found in solve_stretches(stretches, lambda ab: solve(*ab),
                                           lambda ab: ab[1] - ab[0] if ab[1] - ab[0] >= MIN_OBS else 0, jobs)
            for s in found]
    anchor(camera, times, uv, conf, obs_idx, segs, params, fit_spin, gate_px)
    short_after_hit(camera, times, uv, conf, obs_idx, segs, sorted(events or []), params, fit_spin, gate_px)
    return _assemble(camera, times, uv, obs_idx, segs, params)


def _assemble(camera, times, uv, obs_idx, segs, params) -> Trajectory:
    T = len(times)
    pos = np.full((T, 3), np.nan)
    vel = np.full((T, 3), np.nan)
    sigma = np.full((T, 3), np.nan)
    segment = np.full(T, -1)
    resid = np.full(T, np.nan)
    segments, bounces = [], []
    for n, (a, b, f) in enumerate(segs):
        start = obs_idx[a]
        stop = obs_idx[b] if b < len(obs_idx) else T    # misses after the last observation belong here
        if f is None:
            log.warning("samples %d-%d: too few observations (%d) for a 3D fit", start, stop - 1, b - a)
            continue
        k = len(f.cov)
        tau = times[start:stop] - times[start]
        S = np.tile(f.state, (k + 1, 1))
        S[1:, :k] += np.diag(FD_EPS[:k])
        p, v, bnc = fly_through(S, tau, params)
        Jp = (p[1:] - p[0]) / FD_EPS[:k, None, None]          # (k, T, 3)
        var = np.einsum("kti,kl,lti->ti", Jp, f.cov, Jp)
        idx = len(segments)
        pos[start:stop], vel[start:stop] = p[0], v[0]
        sigma[start:stop] = np.sqrt(np.maximum(var, 0))
        segment[start:stop] = idx
        seen = obs_idx[a:b]
        resid[seen] = np.linalg.norm(camera.project(pos[seen]) - uv[seen], axis=1)
        rms = float(np.sqrt(np.nanmean(resid[seen] ** 2)))
        segments.append(Segment(int(start), int(stop), f.state, rms, int(b - a)))
        bounces += [Bounce(float(times[start] + tb), pb, idx) for tb, pb in bnc]
        log.debug("segment %d: samples %d-%d, %d observations, rms %.2f px, %d bounce(s)",
                  idx, start, stop - 1, b - a, rms, len(bnc))
    return Trajectory(times, pos, vel, sigma, segment, resid, segments, bounces)
