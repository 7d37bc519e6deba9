"""Interception planner: where and how the paddle must meet an incoming ball.

For each ball (N at once): fly it with the world's ball model (the very model the
environment steps, so the prediction is exact up to the paddle's own error), pick
the contact among the predicted positions after its bounce on the agent's half
that lies closest to the skill's preferred contact point in the player's frame,
aim the outgoing ball at the commanded landing point with the skill's speed and
spin (world.ballistics.aim), then invert the paddle impact model
(world.ball.paddle_impact) for the face normal and blade velocity that turn the
incoming ball into that outgoing one.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from data_schemas.skills import SKILL_REGISTRY
from training.skills.interception import reach
from world import ball, ballistics, scene
from world.ball import RADIUS, BallParams, paddle_impact

UP = np.array([0.0, 0.0, 1.0])
# the incoming ball is predicted at 60 Hz (the world steps it at 120 Hz: the paths
# differ by millimetres, the contact time is kept to the step), half the cost
PREDICT_DT = 2 * scene.TIMESTEP


@dataclasses.dataclass(frozen=True)
class ContactPreference:
    """Where a skill likes to meet the ball, in the pelvis's heading frame
    (x forward, y left, z up, m), and how far from it the planner may go."""
    point: tuple           # preferred paddle position at contact
    spread: tuple          # per-axis scale of the cost (m): wider = cheaper to go there
    face: int              # +1 forehand face (site +z), -1 backhand face


# Forehands meet the ball to the right of the body, backhands in front of it;
# pushes lower and closer (ours, from the reach of the humanoid's arm).
PREFERENCES = {
    ("forehand", "drive"): ContactPreference((0.45, -0.50, 0.05), (0.20, 0.35, 0.15), +1),
    ("forehand", "push"): ContactPreference((0.45, -0.40, 0.00), (0.20, 0.35, 0.15), +1),
    ("forehand", "smash"): ContactPreference((0.40, -0.50, 0.20), (0.20, 0.35, 0.15), +1),
    ("backhand", "drive"): ContactPreference((0.45, -0.05, 0.05), (0.20, 0.30, 0.15), -1),
    ("backhand", "push"): ContactPreference((0.45, -0.05, 0.00), (0.20, 0.30, 0.15), -1),
}
OUT_OF_REACH_COST = 500.0    # per (0.1 m the paddle falls short)^2: a reachable point always wins
REACH_TOLERANCE = 0.02       # m of IK residual that still counts as reached
# a contact over the table (or within OVER_TABLE_MARGIN m of its edges) needs the ball this
# high over the top (m; the table top is z = 0): the blade's radius and a little below its centre
OVER_TABLE_MIN_Z = 0.08
OVER_TABLE_MARGIN = 0.05


def preference(skill: str) -> ContactPreference:
    s = SKILL_REGISTRY.get(skill)
    return PREFERENCES[(s.side, s.style)]


@dataclasses.dataclass
class Interception:
    """One plan per ball (arrays with N rows). ``valid``: a contact was found
    after the ball's bounce on the agent's half."""
    valid: np.ndarray          # (N,) bool
    time: np.ndarray           # (N,) s from now to the contact
    point: np.ndarray          # (N, 3) the paddle site at contact (table frame)
    ball_pos: np.ndarray       # (N, 3) the ball there
    ball_vel: np.ndarray       # (N, 3) its velocity just before contact
    ball_spin: np.ndarray
    normal: np.ndarray         # (N, 3) the struck face's normal at contact (towards the ball)
    paddle_vel: np.ndarray     # (N, 3) the blade's velocity at contact
    face: np.ndarray           # (N,) +1 forehand, -1 backhand
    out_vel: np.ndarray        # (N, 3) the planned outgoing ball
    predicted_landing: np.ndarray   # (N, 3) where the model lands that ball (NaN if not on the table)


def heading_frame(root_pos: np.ndarray, root_mat: np.ndarray):
    """(N, 3) origins and (N, 3, 3) rotations of the pelvis's heading frame
    (yaw only), columns forward, left, up, in the table frame."""
    fwd = root_mat[:, :, 0] * [1.0, 1.0, 0.0]
    fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
    left = np.cross(UP, fwd)
    return root_pos, np.stack([fwd, left, np.broadcast_to(UP, fwd.shape)], axis=2)


def invert_impact(v_in, w_in, v_out, params: BallParams, iters: int = 8):
    """Face normal and blade velocity that the paddle impact model maps
    (v_in, w_in) to v_out (N, 3 each): the blade moves along its normal, the
    normal starts as the direction of the velocity change and is corrected by the
    model's own residual (the rubber's friction bends the outgoing ball).
    Returns (normal, paddle_vel, v_model, w_model)."""
    aim = np.array(v_out, float)
    for _ in range(iters):
        change = aim - v_in
        normal = change / np.maximum(np.linalg.norm(change, axis=1, keepdims=True), 1e-9)
        vin_n = np.einsum("ij,ij->i", v_in, normal)
        vout_n = np.einsum("ij,ij->i", aim, normal)
        # e depends on the normal speed relative to the blade: two fixed-point passes
        e = np.full(len(v_in), params.paddle_restitution)
        for _ in range(2):
            blade_n = (vout_n + e * vin_n) / (1.0 + e)
            e = ball.speed_restitution(params.paddle_restitution, params.paddle_restitution_slope,
                                       vin_n - blade_n, params.restitution_speed_max)
        paddle_vel = blade_n[:, None] * normal
        v_model, w_model = paddle_impact(v_in, w_in, paddle_vel, normal, params=params)
        aim = aim + (v_out - v_model)
    return normal, paddle_vel, v_model, w_model


def plan(ball_pos, ball_vel, ball_spin, root_pos, root_mat, skills, targets, params: BallParams,
         horizon: float = 1.4, dt: float = PREDICT_DT, side: int = -1, bounced=None,
         reach_in: tuple | None = None) -> Interception:
    """Plan the contact for N balls. ``skills``: N skill names; ``targets``:
    (N, 2) landing points on the far half (table frame); ``side``: the half the
    player defends (-1: x < 0, the agent; +1 the opponent); ``bounced``: (N,) bool,
    the ball has already bounced on that half (its next bounce ends the window:
    without it, a plan made between the bounces of a short ball took the second
    bounce for the first and met the ball after it, a lost point); ``reach_in``:
    (from, gain, most) m, the player carries its pelvis forward by gain per m a contact
    lies beyond ``from`` in front of it, at most ``most`` (the controller's leaning in), so
    the arm's reach there is priced from the pelvis where it will be."""
    ball_pos, ball_vel, ball_spin = (np.atleast_2d(np.asarray(a, float)) for a in (ball_pos, ball_vel, ball_spin))
    n = len(ball_pos)
    steps = int(np.ceil(horizon / dt))
    positions, velocities, events = ballistics.trajectory(ball_pos, ball_vel, ball_spin, params, dt=dt, steps=steps)
    origin, frame = heading_frame(np.asarray(root_pos, float), np.asarray(root_mat, float))
    prefs = [preference(s) for s in skills]
    point = np.array([p.point for p in prefs])
    spread = np.array([p.spread for p in prefs])
    face = np.array([p.face for p in prefs], float)
    # local coordinates of every predicted position: (steps + 1, N, 3)
    local = np.einsum("nji,tnj->tni", frame, positions - origin[None])
    cost = (((local - point[None]) / spread[None]) ** 2).sum(-1)
    # what the arm cannot reach costs more than any reachable point (reach: the IK's residual)
    reach_local = local
    if reach_in is not None:
        start, gain, most = reach_in
        reach_local = local.copy()
        reach_local[..., 0] -= np.clip(gain * (local[..., 0] - start), 0.0, most)
    short = np.maximum(reach.residual(reach_local, face[None]) - REACH_TOLERANCE, 0.0)
    cost = cost + OUT_OF_REACH_COST * (short / 0.1) ** 2
    allowed = np.zeros_like(cost, bool)
    bounced = np.zeros(n, bool) if bounced is None else np.asarray(bounced, bool).reshape(n)
    for i, found in enumerate(events):
        if bounced[i]:     # playable from now until it lands again
            opens = 0.0
        else:
            bounce = [t for (t, kind, _, half) in found if kind == "bounce" and half == side]
            if not bounce:
                continue
            opens = bounce[0]
        first = int(np.ceil(opens / dt)) + 1
        ends = [t for (t, kind, _, _) in found if kind in ("floor", "out") or (kind == "bounce" and t > opens)]
        last = int(np.floor(min(ends) / dt)) if ends else steps
        # above the table plane and in front of the body (a ball behind it is lost); over
        # the table high enough that the blade's lower edge clears the top (a short ball met
        # near its second bounce had the blade under the end line: docs/results, "Eleventh session")
        window = positions[first:last + 1, i]
        over = (-side * window[:, 0] < scene.TABLE_LENGTH / 2 + OVER_TABLE_MARGIN) \
            & (np.abs(window[:, 1]) < scene.TABLE_WIDTH / 2 + OVER_TABLE_MARGIN)
        floor = np.where(over, OVER_TABLE_MIN_Z, RADIUS)
        allowed[first:last + 1, i] = (window[:, 2] > floor) & (local[first:last + 1, i, 0] > 0.05)
    cost = np.where(allowed, cost, np.inf)
    target = np.concatenate([np.asarray(targets, float), np.full((n, 1), RADIUS)], 1)
    k = np.argmin(cost, axis=0)
    valid = np.isfinite(cost[k, np.arange(n)])
    # strokes only for balls with a contact: the others (a point already over, the ball
    # below the floor) are not used, and aiming from there only diverges
    bp, bv, bw = positions[k, np.arange(n)], velocities[k, np.arange(n)], ball_spin.copy()
    normal, paddle_vel, v_out = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    landing = np.full((n, 3), np.nan)
    rows = np.flatnonzero(valid)
    if rows.size:
        found = _strokes_at(k[rows], rows, positions, velocities, ball_pos, ball_vel, ball_spin, target,
                            [skills[i] for i in rows], params, dt)
        for whole, part in zip((bp, bv, bw, normal, paddle_vel, v_out, landing), found):
            whole[rows] = part
    # a contact from which no stroke lands (too low behind the net, too far) gives way
    # to the next best contact at least a few steps away, while there is one
    for _ in range(RETRIES):
        todo = np.flatnonzero(valid & np.isnan(landing[:, 0]))
        if todo.size == 0:
            break
        for i in todo:
            cost[max(k[i] - RETRY_GAP, 0):k[i] + RETRY_GAP + 1, i] = np.inf
        alternative = np.argmin(cost[:, todo], axis=0)
        left = np.isfinite(cost[alternative, todo])
        todo, alternative = todo[left], alternative[left]
        if todo.size == 0:
            break
        found = _strokes_at(alternative, todo, positions, velocities, ball_pos, ball_vel, ball_spin, target,
                            [skills[i] for i in todo], params, dt)
        better = ~np.isnan(found[6][:, 0])
        rows = todo[better]
        k[rows] = alternative[better]
        for whole, part in zip((bp, bv, bw, normal, paddle_vel, v_out, landing), found):
            whole[rows] = part[better]
    # the blade centre sits one ball radius behind the ball along the face normal
    contact = bp - RADIUS * normal
    return Interception(valid, k * dt, contact, bp, bv, bw, normal, paddle_vel, face, v_out, landing)


RETRIES = 2        # further contacts tried for a ball whose first choice has no stroke that lands
RETRY_GAP = 3      # prediction steps (50 ms) either side of a failed contact left out


def _strokes_at(k, rows, positions, velocities, ball_pos, ball_vel, ball_spin, target, skills, params, dt):
    """The ball at prediction step k[j] of ball rows[j] and the stroke solved there:
    (ball pos, vel, spin, face normal, blade velocity, outgoing velocity, landing)."""
    bp, bv = positions[k, rows], velocities[k, rows]
    # spin at contact: re-fly to that instant (trajectory keeps no spin)
    flight = ballistics.fly(ball_pos[rows], ball_vel[rows], ball_spin[rows], params, dt=dt, steps=np.maximum(k, 1),
                            until=())
    bw = np.where((k > 0)[:, None], flight.spin, ball_spin[rows])
    normal, paddle_vel, v_out, landing = _solve_stroke(bp, bv, bw, target[rows], skills, params)
    return bp, bv, bw, normal, paddle_vel, v_out, landing


SPEED_FACTORS = (0.85, 0.65, 0.5, 0.4, 0.3, 0.22)   # tried in turn: the fastest that clears the net (net_margin)
# m the planned ball clears the net top by: room for the blade's error. A struck forehand
# drive or smash leaves a little low and slow, so it gets more room; pushes given as much
# go long and backhands rarely fall short (the figures: docs/results/2026-12-24-players.md,
# "Sixth session")
DEFAULT_NET_MARGIN = 0.15
NET_MARGIN = {("forehand", "drive"): 0.35, ("forehand", "smash"): 0.35}


def net_margin(skills) -> np.ndarray:
    """(N,) the net margin of each skill (NET_MARGIN by side and style, else the default)."""
    return np.array([NET_MARGIN.get((SKILL_REGISTRY.get(s).side, SKILL_REGISTRY.get(s).style), DEFAULT_NET_MARGIN)
                     for s in skills])


AIM_DT = 3 * scene.TIMESTEP   # aiming flies at 40 Hz: landing within a few cm of 120 Hz, a third of the cost


# A commanded point just past the net that no speed of the skill reaches over the net with its
# margin (the drives' topspin pulls a slow ball into the net; the aim corrects only the
# horizontal speed, so a flight that ends in the net is never lifted) is aimed deeper, the
# nearest of these shifts (m along x) that lands and clears; a ball none of them lands takes
# the slowest factor at the commanded point, as before (the figures: docs/results/
# 2026-12-24-strategy.md, "Eleventh session")
DEEPER = (0.15, 0.3, 0.45)
# The player's own aim point: a commanded point nearer a side line or the end line than this
# (m) is aimed this far inside them, as a player asked for the edge aims inside it: the
# strokes' landing spread (SD 0.1-0.25 m per axis) sends many balls aimed at an edge off the table
EDGE_AIM = 0.15
DEEPEST_X = ball.HALF_L - EDGE_AIM   # m past the net: a shifted aim stays as far inside the end line as any aim


def inside_edges(target: np.ndarray) -> np.ndarray:
    """The aim point of commanded landing points (N, 2 or 3; table frame, either half): at least
    EDGE_AIM inside the side lines and the end line of the half it is on."""
    out = np.array(target, float, copy=True)
    out[:, 0] = np.clip(out[:, 0], -(ball.HALF_L - EDGE_AIM), ball.HALF_L - EDGE_AIM)
    out[:, 1] = np.clip(out[:, 1], -(ball.HALF_W - EDGE_AIM), ball.HALF_W - EDGE_AIM)
    return out


def _first_good(bp, bv, bw, target, topspin, speed, margin, params, options: int):
    """Strokes for rows of ``options`` consecutive tries each (targets and speeds per try):
    per row the stroke and flight of every try, and the index of its first try that lands and
    clears the net by ``margin`` (-1: none)."""
    nrm, pv, v_model, flight = _aimed_strokes(bp, bv, bw, target, topspin, speed, params)
    clears = flight.cross.happened & (flight.cross.pos[:, 2] > scene.NET_HEIGHT + margin)
    good = ((flight.kind == "landing") & clears).reshape(-1, options)
    first = np.where(good.any(1), good.argmax(1), -1)
    return nrm, pv, v_model, flight, first


def _solve_stroke(bp, bv, bw, target, skills, params: BallParams):
    """The outgoing ball (aimed with the skill's speed and spin, the spin the
    rubber really gives fed back once) and the paddle that makes it. A shot
    too fast to clear the net from this contact height is slowed down (the
    skill's speed is a nominal one, as a player would loop a low ball): the
    fastest of SPEED_FACTORS that lands and clears the net (by net_margin) is kept.
    The first factor is tried alone (most balls take it); the
    rest in one batch, as one factor at a time costs a flight's per-step overhead
    per factor (a plan for one ball is mostly that overhead). Each row is flown on
    its own, so the batch gives what trying them in turn gives. A ball no factor
    lands at the commanded point tries it DEEPER (every shift with every factor in one
    batch: the smallest shift that lands, its fastest factor); failing that too, the
    slowest factor at the commanded point, whatever it gives."""
    priors = [SKILL_REGISTRY.get(s).prior for s in skills]
    nominal = np.array([p.speed for p in priors])
    topspin = np.array([p.topspin for p in priors])
    margin = net_margin(skills)
    target = inside_edges(target)
    n = len(bp)
    normal, paddle_vel, v_out = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    landing = np.full((n, 3), np.nan)

    def keep(done, pick, nrm, pv, v_model, flight):
        normal[done], paddle_vel[done], v_out[done] = nrm[pick], pv[pick], v_model[pick]
        landing[done] = np.where((flight.kind[pick] == "landing")[:, None], flight.pos[pick], np.nan)

    todo = np.arange(n)
    for factors in (SPEED_FACTORS[:1], SPEED_FACTORS[1:]):
        if todo.size == 0:
            return normal, paddle_vel, v_out, landing
        f = len(factors)
        rows = np.repeat(todo, f)      # every row with every factor of the group
        found = _first_good(bp[rows], bv[rows], bw[rows], target[rows], topspin[rows],
                            nominal[rows] * np.tile(factors, len(todo)), margin[rows], params, f)
        first = found[-1]
        take = first >= 0
        keep(todo[take], np.flatnonzero(take) * f + first[take], *found[:4])
        # the slowest factor, kept for the balls nothing below lands either
        keep(todo[~take], np.flatnonzero(~take) * f + f - 1, *found[:4])
        todo = todo[~take]
    if todo.size == 0:
        return normal, paddle_vel, v_out, landing
    tries = [(d, factor) for d in DEEPER for factor in SPEED_FACTORS]   # shift-major: the smallest shift first
    t = len(tries)
    rows = np.repeat(todo, t)
    shift = np.tile([d for d, _ in tries], len(todo))
    deeper = target[rows].copy()
    far = np.where(deeper[:, 0] < 0, -1.0, 1.0)    # the far half's side: the opponent player aims at x < 0
    depth = np.abs(deeper[:, 0])
    deeper[:, 0] = far * np.minimum(depth + shift, np.maximum(DEEPEST_X, depth))
    found = _first_good(bp[rows], bv[rows], bw[rows], deeper, topspin[rows],
                        nominal[rows] * np.tile([factor for _, factor in tries], len(todo)), margin[rows], params, t)
    first = found[-1]
    take = first >= 0
    keep(todo[take], np.flatnonzero(take) * t + first[take], *found[:4])
    return normal, paddle_vel, v_out, landing


def _aimed_strokes(bp, bv, bw, target, topspin, speed, params: BallParams):
    """Strokes aimed at ``target`` at horizontal ``speed`` (N rows): aimed with the
    skill's topspin, then once more from there with the spin the rubber gives.
    Returns (normal, paddle_vel, v_model, the flight of the outgoing ball)."""
    def skill_spin(v):
        horizontal = v * [1.0, 1.0, 0.0]
        axis = np.cross(UP, horizontal) / np.maximum(np.linalg.norm(horizontal, axis=1, keepdims=True), 1e-9)
        return axis * topspin[:, None]

    spin, v_aim = skill_spin, None
    for iters in (2, 1):
        v_aim, _, _ = ballistics.aim(bp, target, spin, params, speed=speed, iters=iters, v0=v_aim, point="landing",
                                     dt=AIM_DT, until=("landing", "net", "floor", "out"))
        normal, paddle_vel, v_model, w_model = invert_impact(bv, bw, v_aim, params)
        spin = w_model
    flight = ballistics.fly(bp, v_model, w_model, params, dt=AIM_DT, t_max=2.0, until=("landing", "net", "floor", "out"))
    return normal, paddle_vel, v_model, flight
