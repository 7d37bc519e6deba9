"""Ball events of a reconstructed rally: paddle hits, table bounces, net crossings.

    hits_2d(camera, times, uv) -> [t]          # hit times from the 2D track (cut it for ball3d)
    find_events(traj, frames=None, params=None, camera=None, hits_2d_times=None) -> Events

``hits_2d`` (rule in its docstring) finds hits in the 2D track before any
3D fit, so the track can be cut there (``reconstruct_ball_3d(events=...)``).

Input of ``find_events``: a ``ball3d.Trajectory`` (table frame; segments cut
at hits and at some bounces) and, optionally, the frame index of each of its
samples (the 2D track's ``frame`` column) so events carry the video frame
nearest to them.

Hits. Every boundary between two fitted segments is a candidate. Both
flights are extended across the gap with the ball model (the earlier one
forwards from its last observation, the later one backwards from its first,
RK4 steps, ``world.ballistics.drift``, no contacts: a few frames only);
the event time is their closest approach on a 1 ms grid over the gap plus one
frame each side, its point the midpoint of the two there. The boundary is
    a hit       when the motion along the table reverses (vx changes sign, the
                slower side at least MIN_VX m/s) and the two flights meet
                within MAX_MEET_M, or (given the camera) within MAX_MEET_PX in
                the image: a flight with no bounce (a ball hit long) is
                poorly fixed in depth from one view, so it may miss the other
                in 3D; the contact point then comes from the flight whose
                depth a bounce pins (``Hit.image_only``);
    a bounce    when the meeting point is at the table top (z < BOUNCE_Z, over
                the table) with vz turning from down to up, whatever vx does;
                no stroke meets the ball at the table top, so a meeting there
                is never a hit (a reversal there is a flight off in depth, as
                end-on views give; checked first);
    neither     otherwise (a cut of the fit, or two flights that do not meet,
                e.g. across a long gap): logged, no event; unless (given
                ``hits_2d_times``, the 2D track's hits) the 2D track shows a
                hit in the boundary's gap: a fast ball seen in few frames
                leaves one flight fitted off, so the hit is the 2D one, at
                its time (where the image flights meet), its point and the
                striker from the better-fitted flight (``Hit.image_only``).
A hit of the flights takes the time of a 2D hit within SNAP_2D frames of it:
the image's turn is measured, while two flights poorly fixed in depth (an
end-on view) may meet a frame off. Given ``hits_2d_times``, an image-only
hit needs such a 2D hit (flights that miss each other in 3D and only cross
in the image, with no turn in the track there, are a depth-poor fit).
A hit, of either kind, that meets the ball under FLOOR_HIT_M above the floor is
none: no stroke is played there, it is the ball that left play bouncing on
the floor (or a flight fitted off in depth under it).
The striker of a hit is the player at the end the ball leaves from: side -1
(x < 0) when the outgoing vx > 0, else +1.

Bounces: the fitted flights' own table contacts (``traj.bounces``, the
model's exact z = r crossing) plus the bounce boundaries above, merged when
within MERGE_S; side = sign(x).

Net crossings: x = 0 crossings of the reconstructed path inside a segment
(linear interpolation between samples), with the height of the ball centre,
its clearance over the net top (z - NET_HEIGHT; the ball touches the tape
when the clearance is under its radius) and ``over`` (centre above the tape
and within the posts).
"""
from __future__ import annotations

import dataclasses
import logging
import math
from typing import NamedTuple

import numpy as np

from pipeline.video_annotation.ball3d.geometry import table_axes, table_point
from pipeline.video_annotation.ball3d.reconstruct import Trajectory
from pipeline.video_annotation.ball3d.track import KINK_WINDOW, kinks
from world.scene import BALL_RADIUS, FLOOR_Z, NET_HEIGHT, NET_OVERHANG, TABLE_LENGTH, TABLE_WIDTH
from world.ball import BallParams
from world.ballistics import drift

log = logging.getLogger("pipeline.video_annotation.events")

HALF_L, HALF_W = TABLE_LENGTH / 2, TABLE_WIDTH / 2
MAX_GAP_S = 0.5          # s: segments further apart are not paired (a lost ball, a new rally)
MAX_MEET_M = 0.3         # m: two flights of one hit meet within this
FLOOR_HIT_M = 0.2        # m: no stroke meets the ball this near the floor (or under it): a floor bounce
MAX_MEET_PX = 10.0       # px: ... or, one of them off in depth, within this in the image
MIN_VX = 0.5             # m/s: a reversal along the table needs this much speed on both sides
BOUNCE_Z = 0.08          # m: a bounce boundary meets at the table top (centre at z = r)
MERGE_S = 0.03           # s: bounces closer in time are one
GRID_S = 0.001           # s: closest-approach search step
RK4_STEP = 1 / 240       # s: step of the short flight extensions
REVERSE_SHARE = 0.2      # a 2D hit: motion along the table axis this share of the speed, both sides
END_MARGIN = 0.1         # m: an end-on kink whose table point is this far beyond an end line is a hit
MAX_2D_GAP = 5           # frames: the 2D fallback of a hit spans at most this gap
SNAP_2D = 1.5            # frames: a hit of the flights takes the time of a 2D hit this near it
NEAR_HIT_X = 0.8         # m: an end-on near hit's table point lies at |x| >= this
BREAK_PX = 1.5           # px: a stretch of the 2D track one smooth curve leaves this RMS ...
BREAK_RATIO = 1.3        # ... this many times that of two curves joined at a point has a break there
BREAK_SIDE = 4           # observations on each side of a break


@dataclasses.dataclass
class Hit:
    t: float                  # s, closest approach of the two flights
    frame: int                # video frame nearest to t (-1: no frame numbers given)
    position: np.ndarray      # (3,) ball centre at contact, table frame, m
    vel_in: np.ndarray        # (3,) incoming ball velocity at t, m/s
    vel_out: np.ndarray       # (3,) outgoing
    spin_out: np.ndarray      # (3,) fitted spin of the outgoing flight, rad/s
    side: int                 # striker's end: -1 (x < 0) or +1
    segment_in: int
    segment_out: int
    meet_m: float             # distance of the two flights at t (fit quality)
    image_only: bool = False  # the flights met in the image only (see the module docstring)


@dataclasses.dataclass
class TableBounce:
    t: float
    frame: int
    position: np.ndarray      # (3,) ball centre at contact (z = r)
    side: int                 # -1: x < 0 half, +1: x > 0 half
    segment: int
    source: str               # "flight" (inside a fitted flight) or "boundary"


@dataclasses.dataclass
class NetCrossing:
    t: float
    frame: int
    y: float
    z: float                  # ball centre height above the playing surface, m
    clearance: float          # z - NET_HEIGHT, m
    over: bool                # above the tape, between the posts
    direction: int            # +1 towards +x
    segment: int


@dataclasses.dataclass
class Events:
    hits: list[Hit]
    bounces: list[TableBounce]
    crossings: list[NetCrossing]
    rejected: list[dict]      # boundaries that are neither (t, reason)


# --------------------------------------------------------------------------
def hits_2d(camera, times, uv, kink_px: float = 8.0) -> list[float]:
    """Hit times seen in the 2D track alone, to cut it before the 3D fit.

    Candidates are the kinks of the track (``ball3d.track.kinks``: the velocities of
    the local quadratics either side differ by more than kink_px per frame)
    and, between them, its breaks (``_breaks``: where one smooth curve
    through a stretch fits far worse than two that meet; a slow push at the
    far end of an end-on view turns the ball by a few px per frame only,
    under kink_px, and a kink's local curves straddle the bounce before it).
    P is where the candidate's ray meets the table plane. A candidate is a hit when
      side view (the image shows the long axis apart from the vertical): the
        image motion along that axis reverses, each side moving along it at
        least REVERSE_SHARE of its own speed;
      end-on view (x is depth and shares the image's vertical with z): P is
        beyond an end line (more than END_MARGIN) or there is none (no bounce
        projects there: the far player's hits), or P is on the camera's half
        near its end line (|x| >= NEAR_HIT_X: the near player's contact, 0.2-
        0.3 m above the table behind the line, projects there) and the ball
        turns from coming towards the camera to going away, faster than it
        came (and REVERSE_SHARE of its speed): a bounce keeps coming, its rise
        alone moving it up the image, slower than it came; a stroke sends it
        away. A deep bounce taken for a hit only adds a cut (events.find_events
        still calls it a bounce) or, with the 2D fallback there, a hit.
    A kink's time and point are where the two sides' local curves meet in
    the gap (``_meet_time``), not the gap's middle; a break's where its two
    curves join."""
    times = np.asarray(times, float)
    uv = np.asarray(uv, float)
    seen = np.flatnonzero(np.isfinite(uv).all(1))
    if len(seen) < 2 * KINK_WINDOW:
        return []
    t, p = times[seen], uv[seen]
    frame = float(np.median(np.diff(t)))
    ks = kinks(t, p, kink_px)
    found = [(*_meet_time(t, p, j), vb, va) for j, _, vb, va in ks]
    cuts = [j + 1 for j, *_ in ks]
    for lo, hi in zip([0] + cuts, cuts + [len(t)]):
        found += _breaks(t, p, lo, hi, frame)
    out = []
    cx = camera.centre[0]
    for tau, at, vb, va in found:
        P, ax, up = _image_axes(camera, at)
        if ax is None:
            continue
        if abs(ax @ up) <= 0.5:          # the view shows the long axis: a reversal along it
            before, after = float(vb @ ax), float(va @ ax)
            hit = (before * after < 0 and abs(before) > REVERSE_SHARE * np.linalg.norm(vb)
                   and abs(after) > REVERSE_SHARE * np.linalg.norm(va))
        else:                            # end-on: x is depth (see the docstring)
            away = -np.sign(cx) * ax     # image direction of moving away from the camera
            beyond = P is None or abs(P[0]) > HALF_L + END_MARGIN
            near = P is not None and np.sign(P[0]) == np.sign(cx) and NEAR_HIT_X <= abs(P[0]) <= HALF_L + END_MARGIN
            came, goes = float(vb @ away), float(va @ away)
            turn = came < 0 < goes and goes > max(REVERSE_SHARE * np.linalg.norm(va), -came)
            hit = beyond or (near and turn)
        if hit:
            out.append(tau)
    return sorted(out)


def _breaks(t, p, lo, hi, frame) -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]:
    """Breaks of the 2D track in observations lo..hi-1 (no kink inside):
    (time, image point, velocity before, after (px per frame)), recursively.
    A break is where quadratics that join there (same point, velocities
    free: ``_joined``) fit the stretch best; there is one when a single cubic
    through the stretch leaves an RMS of at least BREAK_PX and BREAK_RATIO
    times the joined curves' (a flight, even in perspective, is smooth over
    a stretch between events), with BREAK_SIDE observations on each side.
    One break first; if that does not explain the stretch, two (a hit and a
    bounce the kink test missed, close together); the pieces are searched again."""
    if hi - lo < 2 * BREAK_SIDE:
        return []
    tt, pp = t[lo:hi], p[lo:hi]
    s = (tt - tt.mean()) / frame
    cubic = np.stack([np.ones_like(s), s, s * s, s ** 3], 1)
    rms_one = math.sqrt(float(np.sum((cubic @ np.linalg.lstsq(cubic, pp, rcond=None)[0] - pp) ** 2)) / len(tt))
    if rms_one < BREAK_PX:
        return []
    n, m = len(tt), BREAK_SIDE
    mids = 0.5 * (tt[:-1] + tt[1:])           # mids[g]: the gap after observation g

    def fine(taus, k):
        """taus with the k-th moved to its best place (a twentieth of a frame) in its gap."""
        g = int(np.searchsorted(tt, taus[k])) - 1
        grid = tt[g] + (tt[g + 1] - tt[g]) * np.arange(1, 20) / 20
        rss = [_joined(tt, pp, [*taus[:k], x, *taus[k + 1:]], frame)[0] for x in grid]
        return [*taus[:k], float(grid[int(np.argmin(rss))]), *taus[k + 1:]]

    g1 = min(range(m - 1, n - m), key=lambda g: _joined(tt, pp, [mids[g]], frame)[0])
    taus = fine([mids[g1]], 0)
    rss, breaks = _joined(tt, pp, taus, frame)
    if rms_one < BREAK_RATIO * math.sqrt(rss / n) and n >= 3 * m:
        pairs = [(g, h) for g in range(m - 1, n - 2 * m) for h in range(g + m, n - m)]
        g, h = min(pairs, key=lambda gh: _joined(tt, pp, [mids[gh[0]], mids[gh[1]]], frame)[0])
        taus = fine(fine([mids[g], mids[h]], 0), 1)
        rss, breaks = _joined(tt, pp, taus, frame)
    if rms_one < BREAK_RATIO * math.sqrt(rss / n):
        return []
    cuts = [lo + int(np.searchsorted(tt, x)) for x in taus]       # first observation after each break
    out = _breaks(t, p, lo, cuts[0], frame)
    for k, br in enumerate(breaks):
        out += [br] + _breaks(t, p, cuts[k], cuts[k + 1] if k + 1 < len(cuts) else hi, frame)
    return out


def _joined(tt, pp, taus, frame):
    """(residual sum of squares, breaks) of quadratics joined at the times
    taus (same point there, a velocity jump): a quadratic plus, per break, a
    truncated line and square (s - s_k)+ and (s - s_k)+^2, s in frames.
    Each break: (time, point, velocity before, after (px per frame))."""
    s = (tt - tt[0]) / frame
    sk = [(x - tt[0]) / frame for x in taus]
    cols = [np.ones_like(s), s, s * s]
    for x in sk:
        r = np.maximum(s - x, 0.0)
        cols += [r, r * r]
    A = np.stack(cols, 1)
    c = np.linalg.lstsq(A, pp, rcond=None)[0]
    rss = float(np.sum((A @ c - pp) ** 2))
    out = []
    for k, x in enumerate(sk):
        before = c[1] + 2 * c[2] * x + sum(c[3 + 2 * i] + 2 * c[4 + 2 * i] * (x - sk[i]) for i in range(k))
        point = c[0] + c[1] * x + c[2] * x * x + sum(c[3 + 2 * i] * (x - sk[i]) + c[4 + 2 * i] * (x - sk[i]) ** 2
                                                     for i in range(k))
        out.append((float(taus[k]), point, before, before + c[3 + 2 * k]))
    return rss, out


def _meet_time(t, p, j, w: int = KINK_WINDOW) -> tuple[float, np.ndarray]:
    """Where the flights either side of gap j (between observations j and
    j + 1) meet in the image: the time in the gap at which the quadratics
    through the w observations on each side come closest, and the image
    point there (the middle of the two curves). A hit turns the
    ball at once, so this is the contact time even when the ball is lost for
    a few frames after it (a washed-out streak), where the gap's middle
    would be late."""
    frame = float(np.median(np.diff(t)))
    left, right = slice(max(0, j - w + 1), j + 1), slice(j + 1, min(len(t), j + 1 + w))
    n = max(2, int(round((t[j + 1] - t[j]) / frame * 20)))
    tau = t[j] + (t[j + 1] - t[j]) * np.arange(1, n) / n      # inside the gap: the cut stays between j and j + 1
    curves = []
    for side in (left, right):
        deg = min(2, len(t[side]) - 1)
        c = np.polyfit((t[side] - t[j]) / frame, p[side], deg)
        curves.append(np.stack([np.polyval(c[:, k], (tau - t[j]) / frame) for k in range(2)], axis=1))
    gap = np.linalg.norm(curves[0] - curves[1], axis=1)
    k = int(np.argmin(gap))
    return float(tau[k]), 0.5 * (curves[0][k] + curves[1][k])


def _image_axes(camera, uv):
    """The table-plane point seen at uv (None if the ray does not come down to
    it) and the unit image directions of the table's +x and +z there (at the
    table centre when there is no such point)."""
    P = table_point(camera, ((uv[0] - camera.cx) / camera.fx, (uv[1] - camera.cy) / camera.fy))
    ax, up = table_axes(camera, np.zeros(3) if P is None else P)
    if not (np.isfinite(ax).all() and np.isfinite(up).all()):
        return P, None, None
    return P, ax, up


def extend(pos, vel, spin, t0, times, params: BallParams) -> np.ndarray:
    """Positions (T, 3) of a free flight (no contacts) from (pos, vel) at t0
    to each of ``times`` (either direction), RK4 steps of at most RK4_STEP."""
    out = np.empty((len(times), 3))
    w = np.asarray(spin, float)[None]
    for sgn in (1.0, -1.0):
        idx = np.flatnonzero((np.asarray(times) - t0) * sgn >= 0)
        idx = idx[np.argsort(np.abs(times[idx] - t0))]
        p, v, t = np.asarray(pos, float)[None].copy(), np.asarray(vel, float)[None].copy(), t0
        for i in idx:
            p, v = drift(p, v, w, times[i] - t, params, RK4_STEP)     # as world.ball flies
            out[i], t = p[0], times[i]
    return out


def _frame_at(t, times, frames):
    if frames is None:
        return -1
    return int(frames[int(np.argmin(np.abs(times - t)))])


def _observed_range(traj: Trajectory, k: int):
    """First and last sample of segment k with an observation (residual known)."""
    seg = traj.segments[k]
    seen = np.flatnonzero(np.isfinite(traj.residual_px[seg.start:seg.stop])) + seg.start
    return (int(seen[0]), int(seen[-1])) if len(seen) else (seg.start, seg.stop - 1)


def _meet(traj: Trajectory, k: int, params: BallParams, camera=None):
    """Closest approach of segments k and k + 1: (t, point, dist, vel_in, vel_out,
    image_only) or None. With a camera, flights that do not meet in 3D may meet
    in the image (one of them off in depth): then t is the image's closest
    approach and the point comes from the flight with a table bounce (its depth
    is pinned), else the one with more observations."""
    ia = _observed_range(traj, k)[1]
    ib = _observed_range(traj, k + 1)[0]
    ta, tb = traj.times[ia], traj.times[ib]
    if tb - ta > MAX_GAP_S:
        return None
    frame = float(np.median(np.diff(traj.times))) if len(traj.times) > 1 else 0.02
    grid = np.arange(ta - frame, tb + frame + GRID_S / 2, GRID_S)
    sa, sb = traj.segments[k].state, traj.segments[k + 1].state
    pa = extend(traj.pos[ia], traj.vel[ia], sa[6:9], ta, grid, params)
    pb = extend(traj.pos[ib], traj.vel[ib], sb[6:9], tb, grid, params)
    d = np.linalg.norm(pa - pb, axis=1)
    j = int(np.argmin(d))
    image_only = False
    if d[j] > MAX_MEET_M and camera is not None:
        dpx = np.linalg.norm(camera.project(pa) - camera.project(pb), axis=1)
        jpx = int(np.nanargmin(np.where(np.isfinite(dpx), dpx, np.inf)))
        if dpx[jpx] <= MAX_MEET_PX:
            j, image_only = jpx, True
    t = float(grid[j])
    # velocities at t: finite differences of the two extended flights
    j0, j1 = max(j - 1, 0), min(j + 1, len(grid) - 1)
    va = (pa[j1] - pa[j0]) / (grid[j1] - grid[j0])
    vb = (pb[j1] - pb[j0]) / (grid[j1] - grid[j0])
    point = 0.5 * (pa[j] + pb[j])
    if image_only:
        pinned = {b.segment for b in traj.bounces}
        a_first = (k in pinned) if (k in pinned) != (k + 1 in pinned) else \
            traj.segments[k].n_obs >= traj.segments[k + 1].n_obs
        point = pa[j] if a_first else pb[j]
    return t, point, float(d[j]), va, vb, image_only


class _Hit2D(NamedTuple):
    t: float
    position: np.ndarray
    vel_in: np.ndarray
    vel_out: np.ndarray
    side: int
    meet_m: float


def _hit_from_2d(traj: Trajectory, k: int, hits_2d_times: np.ndarray, params: BallParams) -> _Hit2D | None:
    """A hit at the boundary of segments k and k + 1 whose flights do not meet
    (one fitted poorly: a fast ball seen in few frames), when the 2D track
    shows a hit in its gap (within a frame of its last and first
    observations, at most MAX_2D_GAP frames apart). Its time is the 2D one
    (``_meet_time``: where the image flights meet); point and velocities
    come from both flights extended to it, the point and the striker's side
    from the better-fitted one (the incoming ball arrives at the striker,
    the outgoing one leaves him)."""
    if not len(hits_2d_times):
        return None
    ia, ib = _observed_range(traj, k)[1], _observed_range(traj, k + 1)[0]
    frame = float(np.median(np.diff(traj.times))) if len(traj.times) > 1 else 0.02
    if traj.times[ib] - traj.times[ia] > MAX_2D_GAP * frame:
        return None                  # the image flights' meeting is a guess across a long gap
    inside = hits_2d_times[(hits_2d_times >= traj.times[ia] - frame) & (hits_2d_times <= traj.times[ib] + frame)]
    if not len(inside):
        return None
    t = float(inside[0])
    grid = np.array([t - GRID_S, t, t + GRID_S])
    sa, sb = traj.segments[k], traj.segments[k + 1]
    pa = extend(traj.pos[ia], traj.vel[ia], sa.state[6:9], traj.times[ia], grid, params)
    pb = extend(traj.pos[ib], traj.vel[ib], sb.state[6:9], traj.times[ib], grid, params)
    va, vb = (pa[2] - pa[0]) / (2 * GRID_S), (pb[2] - pb[0]) / (2 * GRID_S)
    if sa.rms_px <= sb.rms_px:
        point, side = pa[1], (-1 if va[0] < 0 else 1)
    else:
        point, side = pb[1], (-1 if vb[0] > 0 else 1)
    return _Hit2D(t, point, va, vb, side, float(np.linalg.norm(pa[1] - pb[1])))


def classify_boundary(point, dist, vel_in, vel_out, image_only=False) -> tuple[str, str]:
    """("hit" | "bounce" | "none", reason) of a segment boundary (rule in the module docstring)."""
    reverse = vel_in[0] * vel_out[0] < 0 and min(abs(vel_in[0]), abs(vel_out[0])) >= MIN_VX
    on_table = point[2] < BOUNCE_Z and abs(point[0]) <= HALF_L + 0.05 and abs(point[1]) <= HALF_W + 0.05
    if on_table and (dist <= MAX_MEET_M or image_only):
        # no stroke meets the ball at the table top: a reversal there is a flight off in depth (end-on)
        if vel_in[2] < 0 < vel_out[2]:
            return "bounce", "meets on the table top, vz turns up"
        return "none", "meets at the table top, where no stroke is played"
    if image_only and reverse:
        return "hit", f"motion along the table reverses; the flights meet in the image only ({dist:.2f} m apart)"
    if dist > MAX_MEET_M:
        return "none", f"the flights do not meet (closest {dist:.2f} m)"
    if reverse:
        return "hit", "motion along the table reverses"
    if on_table and vel_in[2] < 0 < vel_out[2]:
        return "bounce", "meets on the table top, vz turns up"
    return "none", "no reversal along the table and not at the table top"


def find_events(traj: Trajectory, frames=None, params: BallParams | None = None, camera=None,
                hits_2d_times=None) -> Events:
    """Hits, table bounces and net crossings of a reconstructed trajectory
    (``camera``: the one the trajectory was reconstructed in, for the image
    fallback of the hit meeting test; ``hits_2d_times``: the hits the 2D
    track shows, ``hits_2d``, for the 2D fallback of a boundary whose
    flights do not meet)."""
    params = BallParams() if params is None else params
    times = traj.times
    frames = None if frames is None else np.asarray(frames)
    seen_2d = np.asarray([] if hits_2d_times is None else hits_2d_times, float)
    hits, bounces, rejected = [], [], []
    frame = float(np.median(np.diff(times))) if len(times) > 1 else 0.02
    for k in range(len(traj.segments) - 1):
        m = _meet(traj, k, params, camera)
        if m is None:
            rejected.append({"t": float(times[traj.segments[k + 1].start]),
                             "reason": f"gap over {MAX_GAP_S} s between segments {k} and {k + 1}"})
            continue
        t, point, dist, vin, vout, image_only = m
        kind, reason = classify_boundary(point, dist, vin, vout, image_only)
        near = seen_2d[np.abs(seen_2d - t) <= SNAP_2D * frame] if len(seen_2d) else seen_2d
        if kind == "hit" and image_only and hits_2d_times is not None and not len(near):
            # flights that miss each other in 3D and only cross in the image, with no turn in the
            # 2D track there: a depth-poor (end-on) fit, not a stroke
            kind, reason = "none", reason + "; no hit in the 2D track there"
        if kind == "hit" and point[2] < FLOOR_Z + FLOOR_HIT_M:
            kind, reason = "none", f"meets {point[2] - FLOOR_Z:.2f} m above the floor: a floor bounce, no stroke"
        if kind == "hit":
            if len(near):         # the image's turn is measured; two flights off in depth may meet a frame off
                t = float(near[np.argmin(np.abs(near - t))])
            hits.append(Hit(t, _frame_at(t, times, frames), point, vin, vout,
                            traj.segments[k + 1].state[6:9].copy(), -1 if vout[0] > 0 else 1, k, k + 1, dist,
                            image_only))
        elif kind == "bounce":
            p = point.copy()
            p[2] = BALL_RADIUS
            bounces.append(TableBounce(t, _frame_at(t, times, frames), p, -1 if p[0] < 0 else 1, k, "boundary"))
        elif (h2 := _hit_from_2d(traj, k, seen_2d, params)) is not None and h2.position[2] >= FLOOR_Z + FLOOR_HIT_M:
            hits.append(Hit(h2.t, _frame_at(h2.t, times, frames), *h2[1:4],
                            traj.segments[k + 1].state[6:9].copy(), h2.side, k, k + 1, h2.meet_m, True))
            log.debug("boundary %d/%d: %s; a hit in the 2D track at %.3f s", k, k + 1, reason, h2.t)
        else:
            rejected.append({"t": t, "reason": reason})
            log.debug("boundary %d/%d at %.3f s: %s", k, k + 1, t, reason)
    for b in traj.bounces:
        near = [x for x in bounces if abs(x.t - b.t) < MERGE_S]
        if near:          # the flight's own contact is exact: it replaces the boundary estimate
            bounces.remove(near[0])
        bounces.append(TableBounce(b.t, _frame_at(b.t, times, frames), np.asarray(b.position, float).copy(),
                                   -1 if b.position[0] < 0 else 1, b.segment, "flight"))
    bounces.sort(key=lambda b: b.t)
    crossings = net_crossings(traj, frames)
    return Events(hits, bounces, crossings, rejected)


def net_crossings(traj: Trajectory, frames=None) -> list[NetCrossing]:
    """x = 0 crossings inside each segment (see the module docstring)."""
    out = []
    x, seg = traj.pos[:, 0], traj.segment
    for i in range(len(x) - 1):
        if seg[i] < 0 or seg[i] != seg[i + 1] or not (np.isfinite(x[i]) and np.isfinite(x[i + 1])):
            continue
        if x[i] == 0 or np.sign(x[i]) == np.sign(x[i + 1]):
            continue
        f = x[i] / (x[i] - x[i + 1])
        p = traj.pos[i] + f * (traj.pos[i + 1] - traj.pos[i])
        t = float(traj.times[i] + f * (traj.times[i + 1] - traj.times[i]))
        clearance = float(p[2] - NET_HEIGHT)
        over = clearance > BALL_RADIUS and abs(p[1]) <= HALF_W + NET_OVERHANG
        out.append(NetCrossing(t, _frame_at(t, traj.times, frames), float(p[1]), float(p[2]), clearance,
                               bool(over), 1 if x[i + 1] > x[i] else -1, int(seg[i])))
    return out


def events_csv(ev: Events) -> str:
    """One row per event: kind, t, frame, x, y, z, side/direction, detail."""
    rows = ["kind,t,frame,x,y,z,side,detail"]
    items = ([(h.t, "hit", h.frame, h.position, h.side, f"meet_m={h.meet_m:.3f}") for h in ev.hits]
             + [(b.t, "bounce", b.frame, b.position, b.side, b.source) for b in ev.bounces]
             + [(c.t, "net", c.frame, (0.0, c.y, c.z), c.direction,
                 f"clearance_m={c.clearance:.3f} over={int(c.over)}") for c in ev.crossings])
    for t, kind, frame, p, side, detail in sorted(items, key=lambda r: r[0]):
        rows.append(f"{kind},{t:.4f},{frame},{p[0]:.4f},{p[1]:.4f},{p[2]:.4f},{side},{detail}")
    return "\n".join(rows) + "\n"
