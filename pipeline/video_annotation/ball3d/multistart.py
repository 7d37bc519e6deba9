"""Multi-start fit of a whole stretch of track as one flight with its bounce
inside: no kink test, so a short track (25 fps, a few points each side of
the bounce) is not cut in two at a false kink.

Starts. For each bounce time tb on a quarter-frame grid (at least 2
observations each side), the flight through a table point B (z = r) at tb
is linear in the unknowns (``guess.linear_in_rays``): X = B + v s + a s^2 / 2 (s =
t - tb, v the incoming velocity before tb, the outgoing one after), with a =
gravity, and with a free acceleration shared by both sides (drag and
Magnus, which gravity alone misses on a fast ball). Every start is flown with
the full model (one batched ``fly_through``: the model's own bounce, not the
linear one's) and scored by its pixel error; the best N_STARTS with bounce
times a frame apart are fitted a few (SCOUT_NFEV) iterations by
``flight_fit.fit_flight``, and the best of those to convergence. When the
winner goes below the table top's level (a flight past the table's end, or a
floor bounce beside it), a third family is scouted (``depth_starts``): the
coupled flights with the bounce point's x set across the table instead of
solved for (from a far camera behind an end, x is the depth), and the best
that stays above that level is refined; it wins if it is good and explains
the track at least as well (no higher cost: a ball hit long does fly past the
end).

Outliers: after the best fit, observations off by more than 3 gate_px are
given no weight and the fit is repeated from there (twice at most, at most
MAX_DROP of the points, and only while the refit stays good: a flight the
model misses as a whole is not made to fit by dropping its points). A
dropped point has no weight, so it counts as explained in ok_fraction; the
reconstruction's residuals are recomputed on every point.
"""
from __future__ import annotations

import numpy as np

from pipeline.video_annotation.ball3d.flight_fit import FlightFit, FlightProblem, batch_scout, fit_flight
from pipeline.video_annotation.ball3d.geometry import rays
from pipeline.video_annotation.ball3d.guess import linear_in_rays, plausible
from world.ball import FLOOR_Z, GRAVITY, HALF_L, HALF_W, RADIUS, BallParams, acceleration
from world.ballistics import fly_through

N_STARTS = 12           # grid starts of each family scouted by least squares (a long lob's right start
                        # reprojects worse than mirror ones until fitted: drag over 1 s; 6 missed it)
N_REFINE = 2            # the best scouts then fitted to convergence
SCOUT_ITERS = 15        # batched Levenberg-Marquardt iterations of every start
MIN_SIDE = 2            # observations each side of a grid bounce time
MAX_DROP = 0.1          # share of a stretch's points that may be dropped as outliers
TABLE_MARGIN = 0.1       # m: how far off the table a start's bounce point may be
TANGENTIAL_KEEP = (0.6, 0.8, 1.0)   # share of the tangential speed a bounce start keeps (spin: more or less)
DRAG_PASSES = 2         # fixed-point passes of a coupled start's drag (at its bounce speeds)
CAP_PX = 50.0           # a start's per-point error is capped here when scored (one wild point)
# m: the bounce points' x of the depth-set starts (``depth_starts``): 0.3 m
# apart across the table, the ball's centre at least 0.12 m inside its ends
DEPTH_XS = np.arange(-HALF_L + 0.12, HALF_L - 0.12 + 1e-9, 0.3)


def grid_starts(camera, tau, xn, frame, params: BallParams = BallParams()):
    """(bounce time, state (9,) at tau = 0) of the linear flights through a
    table point, for both accelerations, over the grid of bounce times."""
    M = len(tau)
    e = params.table_e
    out = []
    for tb in np.arange(tau[MIN_SIDE - 1], tau[-MIN_SIDE] + 1e-9, frame / 4):
        s = tau - tb
        before = s < 0
        if before.sum() < MIN_SIDE or (~before).sum() < MIN_SIDE:
            continue
        for free_acc in (False, True):
            F = np.zeros((M, 3))
            F[:, 2] = RADIUS
            G = np.zeros((M, 3, 11 if free_acc else 8))
            G[:, 0, 0] = G[:, 1, 1] = 1.0
            G[before, :, 2:5] = np.eye(3) * s[before, None, None]
            G[~before, :, 5:8] = np.eye(3) * s[~before, None, None]
            if free_acc:
                G[:, :, 8:11] = np.eye(3) * 0.5 * (s ** 2)[:, None, None]
            else:
                F[:, 2] -= 0.5 * GRAVITY * s ** 2
            th = linear_in_rays(camera, xn, F, G)
            a = th[8:11] if free_acc else np.array([0.0, 0.0, -GRAVITY])
            B = np.array([th[0], th[1], RADIUS])
            v_in, s0 = th[2:5], -tb
            state = np.concatenate([B + v_in * s0 + 0.5 * a * s0 ** 2, v_in + a * s0, np.zeros(3)])
            # a table bounce: B on the table (a margin for the fit), the start above the floor
            on_table = abs(B[0]) < HALF_L + TABLE_MARGIN and abs(B[1]) < HALF_W + TABLE_MARGIN
            if on_table and state[2] > FLOOR_Z + RADIUS and plausible(camera, state):
                out.append((float(tb), state, 0))
        # the bounce's own law couples the two sides (outgoing = D incoming:
        # the normal speed reversed by the restitution, the tangential kept in
        # part): 5 unknowns, the depth fixed even when the camera is far and
        # nearly orthographic (the uncoupled starts above leave each side's
        # velocity free along the ray there)
        for keep in TANGENTIAL_KEEP:
            D = np.array([keep, keep, -e])
            a_in = a_out = np.array([0.0, 0.0, -GRAVITY])
            for _ in range(1 + DRAG_PASSES):
                F = np.zeros((M, 3))
                F[:, 2] = RADIUS
                F[before] += 0.5 * a_in * (s[before] ** 2)[:, None]
                F[~before] += 0.5 * a_out * (s[~before] ** 2)[:, None]
                G = np.zeros((M, 3, 5))
                G[:, 0, 0] = G[:, 1, 1] = 1.0
                G[before, :, 2:5] = np.eye(3) * s[before, None, None]
                G[~before, :, 2:5] = np.diag(D) * s[~before, None, None]
                th = linear_in_rays(camera, xn, F, G)
                v_in = th[2:5]
                # drag (no spin) at the bounce's speeds, constant on each side
                a_in = acceleration(v_in[None], np.zeros((1, 3)), params)[0]
                a_out = acceleration((D * v_in)[None], np.zeros((1, 3)), params)[0]
            if v_in[2] >= 0:      # the ball must come down onto the table
                continue
            B, s0 = np.array([th[0], th[1], RADIUS]), -tb
            state = np.concatenate([B + v_in * s0 + 0.5 * a_in * s0 ** 2, v_in + a_in * s0, np.zeros(3)])
            on_table = abs(B[0]) < HALF_L + TABLE_MARGIN and abs(B[1]) < HALF_W + TABLE_MARGIN
            if on_table and state[2] > FLOOR_Z + RADIUS and plausible(camera, state):
                out.append((float(tb), state, 1))
    return out


def depth_starts(camera, tau, xn, frame, params: BallParams = BallParams()):
    """(bounce time, state (9,) at tau = 0, family 2) of coupled flights
    (outgoing = D incoming, as in ``grid_starts``) whose bounce point's x is
    set, DEPTH_XS across the table, rather than solved for: from a far,
    nearly orthographic camera behind an end, x is the depth, and the rays
    fix the bounce point there only within tens of centimetres (TT3D back
    019: every coupled start bounced 0.2-0.4 m beyond the table's end, and
    the fit ran from them to flights past it). The lateral position and the
    incoming velocity stay linear unknowns, solved for every (bounce time,
    x, tangential keep) at once (normal equations, batched)."""
    M = len(tau)
    tbs = np.arange(tau[MIN_SIDE - 1], tau[-MIN_SIDE] + 1e-9, frame / 4)
    s = tau[None] - tbs[:, None]                                      # (nt, M)
    before = s < 0
    ok = (before.sum(1) >= MIN_SIDE) & ((~before).sum(1) >= MIN_SIDE)
    tbs, s, before = tbs[ok], s[ok], before[ok]
    if not len(tbs):
        return []
    nt, nb, nk = len(tbs), len(DEPTH_XS), len(TANGENTIAL_KEEP)
    # every combination (bounce time, x, keep), flattened to N rows
    ti, bi, ki = (g.ravel() for g in np.meshgrid(np.arange(nt), np.arange(nb), np.arange(nk), indexing="ij"))
    S, BEF = s[ti], before[ti][..., None]                             # (N, M), (N, M, 1)
    D = np.stack([np.array(TANGENTIAL_KEEP)[ki]] * 2 + [np.full(len(ti), -params.table_e)], 1)   # (N, 3)
    G = np.zeros((len(ti), M, 3, 4))
    G[:, :, 1, 0] = 1.0
    G[:, :, :, 1:4] = np.where(BEF[..., None], np.eye(3), D[:, None, :, None] * np.eye(3)) * S[..., None, None]
    R, t = camera.R, camera.t
    ax = xn[:, :1] * R[2] - R[0]
    ay = xn[:, 1:] * R[2] - R[1]
    A = np.concatenate([np.einsum("mi,nmik->nmk", ax, G), np.einsum("mi,nmik->nmk", ay, G)], 1)
    AtA = np.einsum("nri,nrj->nij", A, A)
    g = np.array([0.0, 0.0, -GRAVITY])
    a_in = a_out = np.broadcast_to(g, (len(ti), 3))
    for _ in range(1 + DRAG_PASSES):
        F = np.zeros((len(ti), M, 3))
        F[:, :, 0], F[:, :, 2] = DEPTH_XS[bi][:, None], RADIUS
        F += 0.5 * np.where(BEF, a_in[:, None], a_out[:, None]) * (S ** 2)[..., None]
        rhs = np.concatenate([t[0] - xn[:, 0] * t[2] - np.einsum("mi,nmi->nm", ax, F),
                              t[1] - xn[:, 1] * t[2] - np.einsum("mi,nmi->nm", ay, F)], 1)
        try:
            th = np.linalg.solve(AtA, np.einsum("nri,nr->ni", A, rhs)[..., None])[..., 0]
        except np.linalg.LinAlgError:     # a degenerate system somewhere (rays in a line): one by one
            th = np.stack([np.linalg.lstsq(A[n], rhs[n], rcond=None)[0] for n in range(len(A))])
        v_in = th[:, 1:4]
        a_in = acceleration(v_in, np.zeros_like(v_in), params)
        a_out = acceleration(D * v_in, np.zeros_like(v_in), params)
    s0 = -tbs[ti][:, None]
    B = np.stack([DEPTH_XS[bi], th[:, 0], np.full(len(ti), RADIUS)], 1)
    states = np.concatenate([B + v_in * s0 + 0.5 * a_in * s0 ** 2, v_in + a_in * s0, np.zeros((len(ti), 3))], 1)
    keep = (v_in[:, 2] < 0) & (np.abs(th[:, 0]) <= HALF_W + TABLE_MARGIN) & (states[:, 2] > FLOOR_Z + RADIUS)
    return [(float(tbs[ti[n]]), states[n], 2) for n in np.flatnonzero(keep) if plausible(camera, states[n])]


def best_starts(camera, tau, obs, uv, starts, params, n=None):
    """Per family of starts (uncoupled, coupled; depth-set), the n whose
    full-model flights reproject best (capped mean px error), their bounce
    times at least a frame apart."""
    if not starts:
        return []
    n = N_STARTS if n is None else n      # read at call time (bench_tt3d --n-starts sets it)
    S = np.stack([s for _, s, _ in starts])
    pos = fly_through(S, tau, params)[0][:, obs]
    err = np.linalg.norm(camera.project(pos) - uv, axis=-1)
    score = np.where(np.isfinite(err), np.minimum(err, CAP_PX), CAP_PX).mean(1)
    frame = float(np.median(np.diff(tau[obs])))
    chosen = []
    for family in sorted({f for _, _, f in starts}):
        mine = []
        for k in np.argsort(score):
            if starts[k][2] == family and all(abs(starts[k][0] - starts[c][0]) >= frame for c in mine):
                mine.append(int(k))
            if len(mine) == n:
                break
        chosen += mine
    return [S[k] for k in chosen]


def fit_whole(camera, times, uv, conf, i, params: BallParams, fit_spin: bool, gate_px: float,
              extra=()) -> FlightFit | None:
    """The best flight through observations i (track indices) from the grid
    starts (and the states in ``extra``), outliers dropped; None without starts."""
    tau = times[i[0]:i[-1] + 1] - times[i[0]]
    obs = i - i[0]
    frame = float(np.median(np.diff(times[i])))
    t_obs, xn = times[i] - times[i[0]], rays(camera, uv[i])    # both start families solve from them
    starts = best_starts(camera, tau, obs, uv[i], grid_starts(camera, t_obs, xn, frame, params), params)
    starts += [s for s in extra if plausible(camera, s)]
    if not starts:
        return None
    weight = conf[i].copy()
    pr = FlightProblem(camera, tau, obs, uv[i], weight, params, fit_spin)
    # a few iterations from every start at once, then the best ones to
    # convergence; if those go below the table top's level (a floor bounce
    # beside the table mimics the table bounce), the best that does not too
    X, cost = batch_scout(pr, np.stack(starts), gate_px, SCOUT_ITERS)
    low = pr.evaluate(X)[2][..., 2].min(-1) < 0.0
    order = [int(k) for k in np.argsort(cost)]
    picks = order[:N_REFINE]
    high = [k for k in order if not low[k]]
    if high and not any(not low[k] for k in picks):
        picks.append(high[0])
    best = max((fit_flight(pr, X[k], gate_px) for k in picks), key=FlightFit.key)
    if best.low:
        # no flight that stays above the table top's level won: look again
        # from starts whose bounce depth is set across the table (far views);
        # one found wins only if it explains the track at least as well (a
        # ball hit long does fly past the table's end)
        deep = best_starts(camera, tau, obs, uv[i], depth_starts(camera, t_obs, xn, frame, params), params)
        if deep:
            X, cost = batch_scout(pr, np.stack(deep), gate_px, SCOUT_ITERS)
            low = pr.evaluate(X)[2][..., 2].min(-1) < 0.0
            high = [int(k) for k in np.argsort(cost) if not low[k]][:N_REFINE]
            found = [f for f in (fit_flight(pr, X[k], gate_px) for k in high)
                     if f.good and not f.low and f.cost <= best.cost]
            if found:
                best = min(found, key=lambda f: f.cost)
    # per-point outliers: at most MAX_DROP of the points, kept only when the refit is good
    limit = max(1, int(MAX_DROP * len(i)))
    for _ in range(2):
        bad = (best.resid > 3 * gate_px) & (weight > 0)
        if not bad.any() or (weight == 0).sum() + bad.sum() > limit:
            break
        weight = np.where(bad, 0.0, weight)
        pr = FlightProblem(camera, tau, obs, uv[i], weight, params, fit_spin)
        refit = fit_flight(pr, best.state, gate_px)
        if not refit.good:
            break
        best = refit
    return best
