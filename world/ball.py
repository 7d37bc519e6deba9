"""The ball model: analytic flight, bounces and paddle impacts for N balls at once.

Why analytic rather than MuJoCo contacts (or its ellipsoid fluid model): the
ball is 2.7 g against a 67 kg humanoid, so it cannot push anything, and what we
need from it is accuracy at closing speeds of 30 m/s. A MuJoCo contact ball
would need a tiny step for the whole humanoid (cost) or tunnel through the
7.5 mm blade at 120 Hz. Here the ball is integrated alone, vectorised with
numpy over N balls, with substeps, and every contact is a swept (continuous)
test, so no speed tunnels; the humanoid keeps its own 120 Hz MuJoCo step and the
ball body in MuJoCo only mirrors this state (a mocap body) for rendering.

Flight (table frame, SI): a = g - k_d |v| v + k_l C_L(S) |v| (w x v) / |w_x|,
k_d = rho A C_D / (2 m), k_l = rho A / (2 m), w_x = w - (w . v^) v^ the spin
across the velocity (spin along the velocity makes no lift), spin ratio
S = r |w_x| / |v| and C_L(S) = lift_max S / (S + lift_half). Spin decays in
flight as dw/dt = -spin_decay w (exactly exponential, also inside an RK4 step).
``aero=False`` leaves only gravity, as in the paper. Every constant, its
source and its fitted residuals: docs/physics.md; ``python -m world.calibrate``
fits them to measured flights and impacts and writes a params file that the
env config's ``ball: {params_file: ...}`` loads (``load_params_file``).
Integration: RK4 on each substep (h = dt /
substeps; one substep of 1/120 s by default: RK4 keeps the flight within
1e-6 m of the exact ODE over a second, a contact found on the chord of a
substep is off the arc by at most |a| h^2 / 8, about 0.1-0.2 mm, and after a
contact the rest of the substep is flown with RK4 again; the swept tests, not
the substep, are what prevents tunnelling; the cost is a few numpy operations
per ball and physics step, see bench/bench_sim.py).

Contacts (all share ``impact``): restitution e on the normal relative velocity,
e(v_n) = e_0 - slope min(|v_n|, restitution_speed_max) (clipped to [0.05, 1]:
real rubbers are less lively at speed; held above the measured range); a
tangential impulse on the contact point's slip, capped by Coulomb friction
(mu times the normal impulse) and by what brings the slip to -e_t times itself
(e_t = 0: the ball leaves rolling; e_t > 0: rubber grip, the slip reverses). A
thin-shell ball (I = 2/3 m r^2) makes the slip change 2.5 times the impulse per
unit mass. So topspin kicks forward and low off the table, backspin checks up.

Geometry, each a swept test of the ball centre over the substep:
    table   plane z = r inside the 2.74 x 1.525 m top (crossing it outside = out)
    net     plane x = 0 for |y| < 0.915 m: centre below the top 0.1525 m =
            the ball hits the net and drops back; within r above it = it clips
            the tape and goes over, slowed (both are "net touch" events)
    floor   plane z = -0.76 + r
    paddle  a disc of radius 0.0775 m and half thickness 0.00375 m; its pose at
            the start and end of the physics step is interpolated linearly over
            the substeps, and the signed distance of the ball centre to the
            blade plane is tested for entering the band |d| < r + half thickness
            (relative motion, so a 40 m/s closing speed cannot jump over it);
            the blade's velocity at the contact point (linear plus angular,
            from the two poses) enters ``paddle_impact``. The test runs only in
            steps where a ball is within reach of a blade.
Only the blade is tested (not the handle, nor the bodies: the ball passes
through a humanoid); one collision per substep is resolved (the earliest).
Net crossing is the centre passing the plane x = 0 anywhere. A bounce slower than V_REST leaves the ball resting on the
surface without an event, so a rolling ball does not flood events.

Events per call of ``BallSim.step`` (one physics step) are arrays, one row per
ball: table bounce (count, first position, time, side, velocity and spin just
after it), net touch, net crossing (direction), paddle hit (player index, time,
position), floor, out. Flying balls until an event, first bounces and aiming
are in ``world.ballistics``.
"""
from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from world import scene

GRAVITY = 9.81
RADIUS = scene.BALL_RADIUS
MASS = scene.BALL_MASS
AREA = math.pi * RADIUS ** 2
SPIN_STIFF = MASS * RADIUS ** 2 / (2.0 / 3.0 * MASS * RADIUS ** 2)   # m r^2 / I = 1.5
HALF_L, HALF_W = scene.TABLE_LENGTH / 2, scene.TABLE_WIDTH / 2
NET_HALF_WIDTH = HALF_W + scene.NET_OVERHANG
NET_HEIGHT = scene.NET_HEIGHT
FLOOR_Z = scene.FLOOR_Z
BLADE_RADIUS = 0.0775              # world.humanoid.PADDLE_BLADE_RADIUS
BLADE_HALF_THICKNESS = 0.00375
TABLE_E_VACUUM = math.sqrt(0.23 / 0.30)
TABLE_E_AERO = 0.905
V_REST = 0.25                      # m/s: slower bounces (< 3 mm high) rest without an event


PARAMS_SCHEMA = "ball_params"
PARAMS_SCHEMA_VERSION = 1
E_MIN = 0.05                       # the least restitution a speed-dependent e(v_n) is clipped to
DROP_SPEED = 2.4                   # m/s: normal speed of the 0.30 m drop at the table (with drag)


@dataclasses.dataclass(frozen=True)
class BallParams:
    """Every constant of the ball model (``aero=False`` is the paper's ball).

    ``params_file``: a params file written by ``python -m world.calibrate``
    (JSON, its ``ball`` mapping holds BallParams fields); its values replace
    the fields that are left at their defaults here, so a config may still set
    a field explicitly next to it. Sources and residuals: docs/physics.md."""
    aero: bool = True
    air_density: float = 1.2           # kg/m^3
    drag_coefficient: float = 0.5      # docs/physics.md: flight measurements of 40 mm balls
    lift_max: float = 0.384            # C_L(S) = lift_max S / (S + lift_half): C_L(0.2) = 0.064,
    lift_half: float = 1.0             # 1.8 m/s^2 at 10 m/s and 100 rad/s (docs/physics.md)
    spin_decay: float = 0.0            # 1/s: dw/dt = -spin_decay w in flight
    substeps: int = 1                  # per physics step (1/120 s at 120 Hz), see module doc
    table_restitution: float | None = None   # None: drop 0.30 m -> 0.23 m (see table_e)
    table_restitution_slope: float = 0.0     # e(v_n) = e_0 - slope |v_n|, per m/s
    table_friction: float = 0.25
    # the rubber: fitted on 10 measured rubbers (configs/ball/rubber_tt_rackets_train.json)
    paddle_restitution: float = 0.821  # e_0 (at zero normal speed): e(8 m/s) = 0.70
    paddle_restitution_slope: float = 0.0157   # per m/s of normal speed
    paddle_friction: float = 0.634
    paddle_grip: float = 0.483         # tangential restitution of the rubber
    restitution_speed_max: float = 10.5      # m/s: e(v_n) stops falling above (the measured range's top)
    net_restitution: float = 0.1       # the net is soft
    net_clip_keep: float = 0.6         # speed kept after clipping the tape
    floor_restitution: float = 0.75
    floor_friction: float = 0.3
    params_file: str | None = None     # a calibrate params file (see the class doc)

    def __post_init__(self):
        if self.params_file is not None:
            fitted = load_params_file(self.params_file)
            defaults = BallParams()
            for name, value in fitted.items():
                if getattr(self, name) == getattr(defaults, name):
                    object.__setattr__(self, name, value)
        for name in ("air_density", "drag_coefficient", "lift_max", "lift_half", "spin_decay",
                     "restitution_speed_max", "table_restitution_slope", "table_friction", "paddle_restitution",
                     "paddle_restitution_slope", "paddle_friction", "paddle_grip"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"ball: {name} must be a finite number >= 0, got {value!r}")
        if self.lift_half <= 0:
            raise ValueError(f"ball: lift_half must be > 0, got {self.lift_half!r}")
        if self.substeps < 1:
            raise ValueError(f"ball: substeps must be >= 1, got {self.substeps!r}")

    @property
    def table_e(self) -> float:
        """Table restitution e_0: given, or the one that makes a 0.30 m drop rebound
        0.23 m: 0.876 (= sqrt(0.23 / 0.30), paper) without air, 0.905 with drag,
        which takes about 7 % of the rebound height (calibrated by the drop test);
        with a slope, e_0 is raised so that e(DROP_SPEED) is still that value."""
        if self.table_restitution is not None:
            return self.table_restitution
        return (TABLE_E_AERO if self.aero else TABLE_E_VACUUM) + self.table_restitution_slope * DROP_SPEED

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["table_restitution"] = self.table_e
        return d


FITTABLE = ("air_density", "drag_coefficient", "lift_max", "lift_half", "spin_decay",
            "table_restitution", "table_restitution_slope", "table_friction", "paddle_restitution",
            "paddle_restitution_slope", "paddle_friction", "paddle_grip", "restitution_speed_max")


def load_params_file(path) -> dict:
    """The ``ball`` mapping of a params file (ValueError, one line, naming the file,
    if it is missing, not JSON, of another schema, or holds an unknown or
    non-numeric key)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no such ball params file") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON (line {exc.lineno}: {exc.msg})") from None
    if not isinstance(doc, dict) or doc.get("schema") != PARAMS_SCHEMA:
        raise ValueError(f"{path}: not a ball params file (schema {PARAMS_SCHEMA!r} expected)")
    if doc.get("schema_version") != PARAMS_SCHEMA_VERSION:
        raise ValueError(f"{path}: schema_version {doc.get('schema_version')!r}, this code reads "
                         f"{PARAMS_SCHEMA_VERSION}")
    fitted = doc.get("ball")
    if not isinstance(fitted, dict) or not fitted:
        raise ValueError(f"{path}: no 'ball' mapping of fitted constants")
    for name, value in fitted.items():
        if name not in FITTABLE:
            raise ValueError(f"{path}: ball: unknown key {name!r} (known: {', '.join(FITTABLE)})")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{path}: ball: {name} = {value!r} is not a finite number")
    return {name: float(value) for name, value in fitted.items()}


# --------------------------------------------------------------------------
# Small vector helpers over (N, 3) arrays.
def _dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def _norm(a):
    return np.sqrt(_dot(a, a))


def _cross(a, b):
    """np.cross for (..., 3) arrays, without its per-call overhead."""
    a, b = np.broadcast_arrays(a, b)
    out = np.empty(a.shape)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def acceleration(v: np.ndarray, w: np.ndarray, params: BallParams) -> np.ndarray:
    """Flight acceleration (N, 3) of balls with velocity v and spin w (N, 3)."""
    a = np.zeros_like(v)
    a[..., 2] = -GRAVITY
    if not params.aero:
        return a
    k = params.air_density * AREA / (2.0 * MASS)
    speed = _norm(v)[..., None]
    a -= k * params.drag_coefficient * speed * v
    # only the spin across the velocity makes lift: |w x v| = |w_x| |v|
    wv = _cross(w, v)
    wv_norm = _norm(wv)[..., None]
    speed2 = np.maximum(speed * speed, 1e-18)
    s = RADIUS * wv_norm / speed2
    cl = params.lift_max * s / (s + params.lift_half)
    # |v|^2 C_L (w x v) / (|w_x||v|); no spin across or no speed gives no lift
    a += k * cl * speed2 * wv / np.maximum(wv_norm, 1e-12)
    return a


def spin_factor(h, params: BallParams):
    """exp(-spin_decay h): what spin keeps after h seconds of flight (1 without air)."""
    if not params.aero or params.spin_decay == 0.0:
        return 1.0
    return np.exp(-params.spin_decay * np.asarray(h, float))


def rk4_step(p, v, w, h, params):
    """One RK4 step of free flight (N balls): positions and velocities after h
    seconds (h a number or an (N, 1) array). The spin w is the step's start
    spin; it decays inside the step (``spin_factor``), and what it is at the
    end is ``w * spin_factor(h, params)``."""
    k1v = acceleration(v, w, params)
    v2 = v + 0.5 * h * k1v
    w_mid = w * spin_factor(0.5 * h, params)
    k2v = acceleration(v2, w_mid, params)
    v3 = v + 0.5 * h * k2v
    k3v = acceleration(v3, w_mid, params)
    v4 = v + h * k3v
    k4v = acceleration(v4, w * spin_factor(h, params), params)
    p1 = p + h / 6.0 * (v + 2 * v2 + 2 * v3 + v4)
    v1 = v + h / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return p1, v1


def speed_restitution(e0, slope, normal_speed, speed_max=np.inf):
    """Speed-dependent restitution e(v_n) = e0 - slope min(|v_n|, speed_max), clipped
    to [E_MIN, 1]: above the measured range (speed_max) e is held, not extrapolated."""
    return np.clip(e0 - slope * np.minimum(np.abs(normal_speed), speed_max), E_MIN, 1.0)


def impact(v, w, surface_vel, normal, restitution, friction, grip=0.0, restitution_slope=0.0,
           speed_max=np.inf):
    """Ball velocity and spin after an impact on a surface (any common frame).

    v, w: ball velocity (m/s) and spin (rad/s); surface_vel: the surface's
    velocity at the contact point; normal: unit normal of the surface pointing
    at the ball. All (3,) or (N, 3). Returns (v_out, w_out), same shape.
    Normal: the relative normal velocity is reversed and scaled by
    ``restitution``. Tangential: an impulse against the contact point's slip
    u = (v - surface_vel) + w x (-r n), at most ``friction`` times the normal
    impulse (sliding) and at most what turns the slip into -``grip`` * slip
    (rolling when grip = 0). ``restitution_slope``: e falls by that much per
    m/s of normal speed up to ``speed_max`` (``restitution``, e0 at zero speed;
    see world.ball.speed_restitution)."""
    v, w = np.asarray(v, float), np.asarray(w, float)
    sv, n = np.broadcast_to(surface_vel, v.shape), np.broadcast_to(normal, v.shape)
    vr = v - sv
    vn = _dot(vr, n)[..., None]
    slip = vr + _cross(w, -RADIUS * n)
    slip_t = slip - _dot(slip, n)[..., None] * n
    slip_speed = _norm(slip_t)[..., None]
    e = restitution if np.all(np.asarray(restitution_slope) == 0) else speed_restitution(
        restitution, restitution_slope, vn, speed_max)
    jn = -(1.0 + e) * np.minimum(vn, 0.0)          # per unit mass, >= 0
    jt = np.minimum(friction * jn, (1.0 + grip) * slip_speed / (1.0 + SPIN_STIFF))
    jvec = jn * n - jt * slip_t / np.maximum(slip_speed, 1e-12)
    v_out = v + jvec
    w_out = w + SPIN_STIFF / RADIUS * _cross(-n, jvec)     # (m/I) (-r n) x J
    return v_out, w_out


def paddle_impact(v_in, w_in, paddle_vel, paddle_normal, restitution=None,
                  friction=None, grip=None, params: BallParams = BallParams(), restitution_slope=None):
    """The paddle impact model: ball velocity and spin after the blade hits it.

    All vectors in one frame; in the paddle's own frame (site ``paddle``) the
    forehand face normal is (0, 0, 1) and the backhand face (0, 0, -1).
    v_in: ball velocity (m/s), w_in: ball spin (rad/s), paddle_vel: velocity of
    the blade at the contact point (m/s), paddle_normal: unit normal of the
    struck face, pointing at the ball. (3,) or (N, 3) each.
    Normal: the velocity relative to the blade is reversed with ``restitution``
    (default params.paddle_restitution e0 and paddle_restitution_slope: e falls
    with the normal speed; a ``restitution`` given without a slope is constant).
    Tangential: the rubber grips (``friction``, ``grip`` the tangential
    restitution, from params), so a brushing
    stroke turns the blade's tangential velocity into spin (a push under the
    ball gives backspin, a brush up the back gives topspin) and a spinning ball
    kicks off the rubber. Returns (v_out, w_out)."""
    return impact(v_in, w_in, paddle_vel, paddle_normal,
                  params.paddle_restitution if restitution is None else restitution,
                  params.paddle_friction if friction is None else friction,
                  params.paddle_grip if grip is None else grip,
                  # a restitution given alone is a constant e
                  (params.paddle_restitution_slope if restitution is None else 0.0)
                  if restitution_slope is None else restitution_slope,
                  params.restitution_speed_max)


# --------------------------------------------------------------------------
@dataclasses.dataclass
class StepEvents:
    """What happened to each ball during one ``BallSim.step`` (arrays, (N,) rows).

    Times are ball times (s since the ball was set). Data of an event is its
    first occurrence in the step; ``table`` counts table bounces."""
    table: np.ndarray          # int, table bounces in this step
    table_pos: np.ndarray      # (N, 3) first bounce position (ball centre)
    table_time: np.ndarray
    table_side: np.ndarray     # int, -1 agent half (x < 0), +1 opponent half, 0 none
    table_vel: np.ndarray      # (N, 3) velocity just after the first bounce
    table_spin: np.ndarray     # (N, 3) spin just after the first bounce
    net_touch: np.ndarray      # bool
    net_touch_time: np.ndarray
    net_cross: np.ndarray      # int, +1 crossed towards +x, -1 towards -x, 0 none
    net_cross_pos: np.ndarray  # (N, 3)
    net_cross_time: np.ndarray
    paddle: np.ndarray         # int, index of the player whose blade hit, -1 none
    paddle_pos: np.ndarray     # (N, 3)
    paddle_time: np.ndarray
    floor: np.ndarray          # bool
    floor_time: np.ndarray
    out: np.ndarray            # bool: fell through the table plane beside the table
    out_time: np.ndarray

    @classmethod
    def empty(cls, n: int) -> "StepEvents":
        # one allocation per kind, rows of it as the fields (each a contiguous array):
        # a step's 18 separate allocations were most of the cost of a one-ball step
        z3, nan = np.zeros((5, n, 3)), np.empty((6, n))
        nan.fill(np.nan)
        ints, flags = np.zeros((4, n), int), np.zeros((3, n), bool)
        ints[3].fill(-1)
        return cls(ints[0], z3[0], nan[0], ints[1], z3[1], z3[2], flags[0], nan[1],
                   ints[2], z3[3], nan[2], ints[3], z3[4], nan[3],
                   flags[1], nan[4], flags[2], nan[5])


class BallSim:
    """N balls stepped together. State arrays pos, vel, spin (N, 3), time (N,)."""

    def __init__(self, n: int, params: BallParams = BallParams()):
        self.n, self.params = n, params
        self.pos = np.zeros((n, 3))
        self.vel = np.zeros((n, 3))
        self.spin = np.zeros((n, 3))
        self.time = np.zeros(n)

    def set(self, pos, vel, spin=None, ids=None) -> None:
        """Put balls ``ids`` (default all) in a state; their time restarts at 0."""
        ids = slice(None) if ids is None else ids
        self.pos[ids] = pos
        self.vel[ids] = vel
        self.spin[ids] = 0.0 if spin is None else spin
        self.time[ids] = 0.0

    def step(self, dt: float, paddles=()) -> StepEvents:
        """Advance every ball by dt.

        ``paddles``: per player, (c0, R0, c1, R1): blade centre (N, 3) and
        rotation (N, 3, 3; column 2 = forehand normal) at the start and end of
        the step. Returns the step's events."""
        p = self.params
        K = p.substeps
        h = dt / K
        pads = [_PaddleMotion(*pd, dt) for pd in paddles]
        # the swept blade test only for steps where some ball is near the blade
        pads = [(k, pm) for k, pm in enumerate(pads) if pm.reach(self.pos, self.vel).any()]
        if (not pads and 0 < self.n <= SCALAR_MAX_BALLS and (not p.aero or p.spin_decay == 0.0)
                and _plain(self.pos) and _plain(self.vel) and _plain(self.spin)):
            if getattr(self, "_scalar_of", None) is not p:
                self._scalar, self._scalar_of = _Scalar(p), p
            return _step_scalar(self, dt)
        ev = StepEvents.empty(self.n)
        for j in range(K):
            p0, v0, w = self.pos, self.vel, self.spin
            p1, v1 = rk4_step(p0, v0, w, h, p)
            t0 = self.time
            # earliest collision in the substep: fraction t in [0, 1] and its kind
            best = np.full(self.n, np.inf)
            kind = np.full(self.n, -1)          # 0 table, 1 net, 2 floor, 3+k paddle k
            r = RADIUS
            t_table = _cross_down(p0[:, 2], p1[:, 2], r)
            xy = p0[:, :2] + np.where(np.isfinite(t_table), t_table, 0.0)[:, None] * (p1[:, :2] - p0[:, :2])
            on_top = (np.abs(xy[:, 0]) <= HALF_L) & (np.abs(xy[:, 1]) <= HALF_W)
            hit = np.isfinite(t_table) & on_top
            _take(best, kind, np.where(hit, t_table, np.inf), 0)
            out = np.isfinite(t_table) & ~on_top
            t_net, net_z, net_y = _cross_net(p0, p1)
            near_net = (np.isfinite(t_net) & (np.abs(net_y) <= NET_HALF_WIDTH)
                        & (net_z > 0) & (net_z < NET_HEIGHT + r))
            _take(best, kind, np.where(near_net, t_net, np.inf), 1)
            _take(best, kind, _cross_down(p0[:, 2], p1[:, 2], FLOOR_Z + r), 2)
            pad_hits = {}
            for k, pm in pads:
                t_pad, info = pm.sweep(p0, p1, v0, v1, j / K, (j + 1) / K)
                if info is not None:
                    pad_hits[k] = info
                    _take(best, kind, t_pad, 3 + k)
            # no collision: plain flight
            free = kind < 0
            new_p, new_v, new_w = p1.copy(), v1.copy(), w * spin_factor(h, p)
            coll = ~free
            if coll.any():
                t = np.where(coll, best, 0.0)[:, None]
                pc = p0 + t * (p1 - p0)
                vc = v0 + t * (v1 - v0)
                wc = w * spin_factor(t * h, p)
                normal = np.zeros((self.n, 3))
                surf_v = np.zeros((self.n, 3))
                e = np.zeros(self.n)
                mu = np.zeros(self.n)
                grip = np.zeros(self.n)
                slope = np.zeros(self.n)
                tsec = t0 + t[:, 0] * h          # t0 is the substep's start
                # table
                m = kind == 0
                normal[m] = (0, 0, 1)
                e[m], mu[m], slope[m] = p.table_e, p.table_friction, p.table_restitution_slope
                pc[m, 2] = r
                loud = m & (-vc[:, 2] >= V_REST)
                table_first = loud & (ev.table == 0)
                ev.table_pos[table_first] = pc[table_first]
                ev.table_time[table_first] = tsec[table_first]
                ev.table_side[table_first] = np.where(pc[table_first, 0] < 0, -1, 1)
                ev.table += loud
                # net: below the top it bounces back, above it clips the tape
                m = kind == 1
                ev.net_touch_time[m & ~ev.net_touch] = tsec[m & ~ev.net_touch]
                ev.net_touch |= m
                below = m & (net_z < NET_HEIGHT)
                side = np.sign(p0[:, 0])
                normal[below] = np.stack([side[below], 0 * side[below], 0 * side[below]], 1)
                e[below], mu[below] = p.net_restitution, 0.1
                pc[below, 0] = side[below] * r    # back on its side: no re-crossing
                clip = m & ~below
                vc[clip] *= p.net_clip_keep
                # floor
                m = kind == 2
                normal[m] = (0, 0, 1)
                e[m], mu[m] = p.floor_restitution, p.floor_friction
                pc[m, 2] = FLOOR_Z + r
                ev.floor_time[m & ~ev.floor] = tsec[m & ~ev.floor]
                ev.floor |= m
                # paddles
                for k, info in pad_hits.items():
                    m = kind == 3 + k
                    if not m.any():
                        continue
                    pc[m], normal[m], surf_v[m] = info["pos"][m], info["normal"][m], info["vel"][m]
                    e[m], mu[m], grip[m] = p.paddle_restitution, p.paddle_friction, p.paddle_grip
                    slope[m] = p.paddle_restitution_slope
                    fresh = m & (ev.paddle < 0)
                    ev.paddle[fresh] = k
                    ev.paddle_pos[fresh] = pc[fresh]
                    ev.paddle_time[fresh] = tsec[fresh]
                bounce = coll & ~clip
                vb, wb = impact(vc[bounce], wc[bounce], surf_v[bounce], normal[bounce],
                                e[bounce][:, None], mu[bounce][:, None], grip[bounce][:, None],
                                slope[bounce][:, None], p.restitution_speed_max)
                # a resting ball: no normal speed left, no event (see V_REST)
                quiet = (kind[bounce] == 0) & (-vc[bounce, 2] < V_REST)
                vb[quiet, 2] = 0.0
                vc[bounce], wc[bounce] = vb, wb
                ev.table_vel[table_first], ev.table_spin[table_first] = vc[table_first], wc[table_first]
                # the rest of the substep in flight (one collision per substep)
                pr, vr = rk4_step(pc[coll], vc[coll], wc[coll], (1.0 - t[coll]) * h, p)
                still = np.zeros(self.n, bool)
                still[np.flatnonzero(bounce)[quiet]] = True
                s_ = still[coll]
                pr[s_, 2], vr[s_, 2] = r, 0.0     # a resting ball stays on the table
                new_p[coll], new_v[coll] = pr, vr
                new_w[coll] = wc[coll] * spin_factor((1.0 - t[coll]) * h, p)
            # net crossing (no velocity change): centre passes x = 0 this substep
            crossed = (np.sign(new_p[:, 0]) != np.sign(p0[:, 0])) & (p0[:, 0] != 0)
            fresh = crossed & (ev.net_cross == 0)
            if fresh.any():
                tc = p0[fresh, 0] / (p0[fresh, 0] - new_p[fresh, 0])
                ev.net_cross[fresh] = np.sign(new_p[fresh, 0] - p0[fresh, 0]).astype(int)
                ev.net_cross_pos[fresh] = p0[fresh] + tc[:, None] * (new_p[fresh] - p0[fresh])
                ev.net_cross_time[fresh] = t0[fresh] + tc * h
            fresh = out & ~ev.out
            ev.out_time[fresh] = t0[fresh] + t_table[fresh] * h
            ev.out |= out
            self.pos, self.vel, self.spin = new_p, new_v, new_w
            self.time = t0 + h
        return ev


def _take(best, kind, t, k):
    better = t < best
    best[better] = t[better]
    kind[better] = k


def _cross_down(z0, z1, level):
    """Fraction of the substep at which z falls through ``level``, inf if not."""
    hit = (z0 >= level) & (z1 < level)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z0 - level) / (z0 - z1)
    return np.where(hit, np.clip(t, 0.0, 1.0), np.inf)


def _cross_net(p0, p1):
    """Fraction at which the centre crosses x = 0, and its z and y there."""
    x0, x1 = p0[:, 0], p1[:, 0]
    hit = (np.sign(x0) != np.sign(x1)) & (x0 != 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(hit, x0 / (x0 - x1), np.inf)
    tt = np.where(hit, t, 0.0)
    z = p0[:, 2] + tt * (p1[:, 2] - p0[:, 2])
    y = p0[:, 1] + tt * (p1[:, 1] - p0[:, 1])
    return np.clip(t, 0, np.inf), np.where(hit, z, np.inf), y


class _PaddleMotion:
    """One blade's motion over a physics step, interpolated linearly."""

    def __init__(self, c0, R0, c1, R1, dt):
        self.c0, self.c1 = np.asarray(c0, float), np.asarray(c1, float)
        self.R0, self.R1 = np.asarray(R0, float), np.asarray(R1, float)
        self.n0, self.n1 = self.R0[..., :, 2], self.R1[..., :, 2]
        self.dt = dt
        self.lin = (self.c1 - self.c0) / dt
        self._omega = None

    def reach(self, p0, v0):
        """Balls that could touch the blade this step: within the blade's
        radius, its band, the ball's travel, the centre's travel and 2 radii
        (the most a rim point can move by turning) of the centre."""
        d = _norm(p0 - self.c0)
        return d <= 3 * BLADE_RADIUS + RADIUS + BLADE_HALF_THICKNESS + (
            _norm(v0) + _norm(self.lin) + GRAVITY * self.dt) * self.dt + 1e-3

    @property
    def omega(self):
        """Angular velocity (N, 3) from R1 R0^T (rotation vector / dt), on demand."""
        if self._omega is None:
            D = self.R1 @ np.swapaxes(self.R0, -1, -2)
            vee = np.stack([D[..., 2, 1] - D[..., 1, 2], D[..., 0, 2] - D[..., 2, 0],
                            D[..., 1, 0] - D[..., 0, 1]], -1)
            cos = np.clip((np.trace(D, axis1=-2, axis2=-1) - 1) / 2, -1, 1)
            ang = np.arccos(cos)
            scale = np.where(ang > 1e-6, ang / (2 * np.sin(np.maximum(ang, 1e-6))), 0.5)
            self._omega = scale[..., None] * vee / self.dt
        return self._omega

    def pose(self, tau):
        tau = np.asarray(tau)[..., None]
        c = self.c0 + tau * (self.c1 - self.c0)
        n = self.n0 + tau * (self.n1 - self.n0)
        return c, n / _norm(n)[..., None]

    def sweep(self, p0, p1, v0, v1, ta, tb):
        """Fraction of the substep [ta, tb] (of the step) when the ball enters the
        blade's band, inf if it does not; and the contact data."""
        band = RADIUS + BLADE_HALF_THICKNESS
        ca, na = self.pose(ta)
        cb, nb = self.pose(tb)
        da, db = _dot(p0 - ca, na), _dot(p1 - cb, nb)
        s = np.where(da >= 0, 1.0, -1.0)
        enter = (s * db < band) & (s * da >= s * db)    # ends inside the band (or beyond), closing
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(np.abs(da - db) > 1e-12, (da - s * band) / (da - db), 0.0)
        t = np.clip(t, 0.0, 1.0)
        c, n = self.pose(ta + t * (tb - ta))
        pc = p0 + t[:, None] * (p1 - p0)
        rel = pc - c
        dn = _dot(rel, n)
        q = rel - dn[:, None] * n
        inside = _norm(q) <= BLADE_RADIUS
        if not (enter & inside).any():
            return np.full(len(t), np.inf), None
        face = s[:, None] * n
        vp = self.lin + _cross(self.omega, rel)
        vb = v0 + t[:, None] * (v1 - v0)
        closing = _dot(vb - vp, face) < 0
        hit = enter & inside & closing
        contact = c + q + face * (band + 1e-6)    # on the face, out of the band
        return np.where(hit, t, np.inf), {"pos": contact, "normal": face, "vel": vp}


# --------------------------------------------------------------------------
# The same step on Python floats, one ball at a time, for a few balls and no
# blade in reach (the planners' and aimers' flights of 1-20 balls, where numpy's
# per-call overhead on (N, 3) arrays is most of the cost). Every expression
# repeats the array code's operations in the array code's order, so the floats
# are the same bit for bit (tests/test_ball_scalar.py compares the two paths):
# numpy's einsum over a contiguous last axis of 3 sums (x0 y0 + x2 y2) + x1 y1;
# np.minimum / np.maximum / np.clip keep their first operand on ties.
SCALAR_MAX_BALLS = 32


def _plain(a) -> bool:
    """float64 with a contiguous last axis: the arrays whose einsum order the scalar step
    repeats (the sim's own arrays are; one rebound to another layout takes the array step)."""
    return a.dtype == np.float64 and a.strides[-1] == 8


def _fmin(a, b):
    return a if (a <= b or a != a) else b


def _fmax(a, b):
    return a if (a >= b or a != a) else b


def _fclip(x, lo, hi):
    x = x if (x > lo or x != x) else lo
    return x if (x < hi or x != x) else hi


def _fsign(x):
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


class _Scalar:
    """A BallParams' constants as floats, for the scalar step."""

    def __init__(self, p: BallParams):
        self.aero = p.aero
        k = p.air_density * AREA / (2.0 * MASS)
        self.k, self.kd = k, k * p.drag_coefficient
        self.lift_max, self.lift_half = p.lift_max, p.lift_half


def _accel1(vx, vy, vz, wx, wy, wz, c: _Scalar):
    """``acceleration`` of one ball (no spin decay), as floats."""
    if not c.aero:
        return 0.0, 0.0, -GRAVITY
    speed = math.sqrt((vx * vx + vz * vz) + vy * vy)
    f = c.kd * speed
    ax, ay, az = 0.0 - f * vx, 0.0 - f * vy, -GRAVITY - f * vz
    cx, cy, cz = wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx
    wv_norm = math.sqrt((cx * cx + cz * cz) + cy * cy)
    speed2 = speed * speed     # _fmax written out: this runs four times per ball and step
    speed2 = speed2 if (speed2 >= 1e-18 or speed2 != speed2) else 1e-18
    s = RADIUS * wv_norm / speed2
    cl = c.lift_max * s / (s + c.lift_half)
    g = c.k * cl * speed2
    m = wv_norm if (wv_norm >= 1e-12 or wv_norm != wv_norm) else 1e-12
    return ax + g * cx / m, ay + g * cy / m, az + g * cz / m


def _rk4_1(px, py, pz, vx, vy, vz, wx, wy, wz, h, c: _Scalar):
    """``rk4_step`` of one ball (no spin decay), as floats."""
    k1 = _accel1(vx, vy, vz, wx, wy, wz, c)
    hh = 0.5 * h
    v2 = (vx + hh * k1[0], vy + hh * k1[1], vz + hh * k1[2])
    k2 = _accel1(*v2, wx, wy, wz, c)
    v3 = (vx + hh * k2[0], vy + hh * k2[1], vz + hh * k2[2])
    k3 = _accel1(*v3, wx, wy, wz, c)
    v4 = (vx + h * k3[0], vy + h * k3[1], vz + h * k3[2])
    k4 = _accel1(*v4, wx, wy, wz, c)
    h6 = h / 6.0
    return ((px + h6 * (((vx + 2 * v2[0]) + 2 * v3[0]) + v4[0]),
             py + h6 * (((vy + 2 * v2[1]) + 2 * v3[1]) + v4[1]),
             pz + h6 * (((vz + 2 * v2[2]) + 2 * v3[2]) + v4[2])),
            (vx + h6 * (((k1[0] + 2 * k2[0]) + 2 * k3[0]) + k4[0]),
             vy + h6 * (((k1[1] + 2 * k2[1]) + 2 * k3[1]) + k4[1]),
             vz + h6 * (((k1[2] + 2 * k2[2]) + 2 * k3[2]) + k4[2])))


def _impact1(v, w, n, e0, mu, slope, speed_max):
    """``impact`` of one ball on a surface at rest (no grip), as floats."""
    vx, vy, vz = v
    wx, wy, wz = w
    n0, n1, n2 = n
    vn = (vx * n0 + vz * n2) + vy * n1
    m0, m1, m2 = -RADIUS * n0, -RADIUS * n1, -RADIUS * n2
    sx, sy, sz = vx + (wy * m2 - wz * m1), vy + (wz * m0 - wx * m2), vz + (wx * m1 - wy * m0)
    sn = (sx * n0 + sz * n2) + sy * n1
    tx, ty, tz = sx - sn * n0, sy - sn * n1, sz - sn * n2
    slip_speed = math.sqrt((tx * tx + tz * tz) + ty * ty)
    e = e0 if slope == 0 else _fclip(e0 - slope * _fmin(abs(vn), speed_max), E_MIN, 1.0)
    jn = -(1.0 + e) * _fmin(vn, 0.0)
    jt = _fmin(mu * jn, (1.0 + 0.0) * slip_speed / (1.0 + SPIN_STIFF))
    d = _fmax(slip_speed, 1e-12)
    jx, jy, jz = jn * n0 - jt * tx / d, jn * n1 - jt * ty / d, jn * n2 - jt * tz / d
    q0, q1, q2 = -n0, -n1, -n2
    k = SPIN_STIFF / RADIUS
    return ((vx + jx, vy + jy, vz + jz),
            (wx + k * (q1 * jz - q2 * jy), wy + k * (q2 * jx - q0 * jz), wz + k * (q0 * jy - q1 * jx)))


def _cross_down1(z0, z1, level):
    if z0 >= level and z1 < level:
        return _fclip((z0 - level) / (z0 - z1), 0.0, 1.0)
    return math.inf


def _step_scalar(sim: "BallSim", dt: float) -> StepEvents:
    """``BallSim.step`` without blades in reach, one ball at a time on floats
    (spin_factor must be 1: no spin decay). Same events, same new arrays."""
    p = sim.params
    c = sim._scalar
    n, K = sim.n, p.substeps
    h = dt / K
    r = RADIUS
    ev = StepEvents.empty(n)
    P, V, W, T = sim.pos.tolist(), sim.vel.tolist(), sim.spin.tolist(), sim.time.tolist()
    floor_level = FLOOR_Z + r
    net_top = NET_HEIGHT + r
    table_e, table_mu, table_slope = p.table_e, p.table_friction, p.table_restitution_slope
    smax = p.restitution_speed_max
    for i in range(n):
        (px, py, pz), (vx, vy, vz), w, t0 = P[i], V[i], W[i], T[i]
        wx, wy, wz = w
        table_count, touched, crossed, floored, fell = 0, False, False, False, False
        for j in range(K):
            (qx, qy, qz), v1 = _rk4_1(px, py, pz, vx, vy, vz, wx, wy, wz, h, c)
            best, kind = math.inf, -1
            t_table = _cross_down1(pz, qz, r)
            out = False
            if t_table != math.inf:
                x = px + t_table * (qx - px)
                y = py + t_table * (qy - py)
                if abs(x) <= HALF_L and abs(y) <= HALF_W:
                    best, kind = t_table, 0
                else:
                    out = True
            # the net plane
            sx0, sx1 = _fsign(px), _fsign(qx)
            net_z = math.inf
            if sx0 != sx1 and px != 0:
                t_net = px / (px - qx)
                net_z = pz + t_net * (qz - pz)
                net_y = py + t_net * (qy - py)
                t_net = _fclip(t_net, 0.0, math.inf)
                if abs(net_y) <= NET_HALF_WIDTH and net_z > 0 and net_z < net_top and t_net < best:
                    best, kind = t_net, 1
            t_floor = _cross_down1(pz, qz, floor_level)
            if t_floor < best:
                best, kind = t_floor, 2
            if kind < 0:
                nx, ny, nz = qx, qy, qz
                ux, uy, uz = v1
            else:
                t = best
                cx, cy, cz = px + t * (qx - px), py + t * (qy - py), pz + t * (qz - pz)
                ux, uy, uz = vx + t * (v1[0] - vx), vy + t * (v1[1] - vy), vz + t * (v1[2] - vz)
                tsec = t0 + t * h
                bounce, quiet = True, False
                if kind == 0:
                    cz = r
                    if -uz >= V_REST:
                        if table_count == 0:
                            ev.table_pos[i] = (cx, cy, cz)
                            ev.table_time[i] = tsec
                            ev.table_side[i] = -1 if cx < 0 else 1
                        table_count += 1
                        first = table_count == 1
                    else:
                        first, quiet = False, True
                    normal, e0, mu, slope = (0.0, 0.0, 1.0), table_e, table_mu, table_slope
                elif kind == 1:
                    first = False
                    if not touched:
                        ev.net_touch_time[i] = tsec
                    touched = True
                    if net_z < NET_HEIGHT:        # below the top: back off the net
                        side = _fsign(px)
                        normal, e0, mu, slope = (side, 0 * side, 0 * side), p.net_restitution, 0.1, 0.0
                        cx = side * r
                    else:                         # clips the tape: slowed, no bounce
                        bounce = False
                        k = p.net_clip_keep
                        ux, uy, uz = ux * k, uy * k, uz * k
                else:
                    first = False
                    cz = floor_level
                    if not floored:
                        ev.floor_time[i] = tsec
                    floored = True
                    normal, e0, mu, slope = (0.0, 0.0, 1.0), p.floor_restitution, p.floor_friction, 0.0
                if bounce:
                    (bx, by, bz), (wx, wy, wz) = _impact1((ux, uy, uz), (wx, wy, wz), normal, e0, mu, slope, smax)
                    if quiet:
                        bz = 0.0
                    ux, uy, uz = bx, by, bz
                if first:
                    ev.table_vel[i] = (ux, uy, uz)
                    ev.table_spin[i] = (wx, wy, wz)
                (nx, ny, nz), (ux, uy, uz) = _rk4_1(cx, cy, cz, ux, uy, uz, wx, wy, wz, (1.0 - t) * h, c)
                if quiet:
                    nz, uz = r, 0.0
            # net crossing: the centre passes x = 0
            if _fsign(nx) != _fsign(px) and px != 0 and not crossed:
                tc = px / (px - nx)
                ev.net_cross[i] = int(_fsign(nx - px))
                ev.net_cross_pos[i] = (px + tc * (nx - px), py + tc * (ny - py), pz + tc * (nz - pz))
                ev.net_cross_time[i] = t0 + tc * h
                crossed = True
            if out and not fell:
                ev.out_time[i] = t0 + t_table * h
                fell = True
            px, py, pz, vx, vy, vz, t0 = nx, ny, nz, ux, uy, uz, t0 + h
        P[i], V[i], W[i], T[i] = (px, py, pz), (vx, vy, vz), (wx, wy, wz), t0
        ev.table[i], ev.net_touch[i], ev.floor[i], ev.out[i] = table_count, touched, floored, fell
    sim.pos, sim.vel, sim.spin, sim.time = np.array(P), np.array(V), np.array(W), np.array(T)
    return ev


# --------------------------------------------------------------------------
# The command-line tool.
COLUMNS = ("x", "y", "z", "vx", "vy", "vz", "wx", "wy", "wz")


class InputError(ValueError):
    pass


def read_states(path) -> np.ndarray:
    """(n, 9) ball states from a CSV (header row) or JSON Lines file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if ln.strip()]
    if not lines:
        raise InputError(f"{path}: empty file, no ball states")
    records = []
    if path.suffix.lower() in (".jsonl", ".json", ".ndjson") or lines[0][1].lstrip().startswith("{"):
        for lineno, ln in lines:
            try:
                rec = json.loads(ln)
            except json.JSONDecodeError as exc:
                raise InputError(f"{path}: line {lineno}: not JSON ({exc.msg})") from None
            if not isinstance(rec, dict):
                raise InputError(f"{path}: line {lineno}: expected a JSON object")
            records.append((lineno, rec))
    else:
        import csv
        rows = list(csv.reader([ln for _, ln in lines]))
        header = [h.strip() for h in rows[0]]
        if len(lines) == 1:
            raise InputError(f"{path}: only a header, no ball states")
        for (lineno, _), row in zip(lines[1:], rows[1:]):
            if len(row) != len(header):
                raise InputError(f"{path}: line {lineno}: {len(row)} fields, the header has {len(header)}")
            records.append((lineno, dict(zip(header, (c.strip() for c in row)))))
    out = np.empty((len(records), 9))
    for r, (lineno, rec) in enumerate(records):
        where = f"{path}: line {lineno} (ball {r})"
        for c, col in enumerate(COLUMNS):
            if col not in rec:
                raise InputError(f"{where}: column {col!r} is missing (need {', '.join(COLUMNS)})")
            try:
                val = float(rec[col])
            except (TypeError, ValueError):
                raise InputError(f"{where}: {col} = {rec[col]!r} is not a number") from None
            if not math.isfinite(val):
                raise InputError(f"{where}: {col} = {rec[col]!r} is not finite")
            out[r, c] = val
    return out


def rollout(states: np.ndarray, params: BallParams = BallParams(), duration: float = 3.0,
            dt: float = scene.TIMESTEP, stop_at_floor: bool = True):
    """Fly balls from (n, 9) states. Returns (events per ball, trajectory).

    Events: per ball a list of dicts in time order (type table/net_touch/
    net_cross/out/floor). Trajectory: (steps + 1, n, 10) of t, pos, vel, spin
    sampled every dt; a ball stays put after its floor event if stop_at_floor."""
    n = len(states)
    sim = BallSim(n, params)
    sim.set(states[:, :3], states[:, 3:6], states[:, 6:9])
    events = [[] for _ in range(n)]
    done = np.zeros(n, bool)
    traj = [np.concatenate([sim.time[:, None], sim.pos, sim.vel, sim.spin], 1)]
    for _ in range(int(round(duration / dt))):
        if done.all():
            break
        keep = (sim.pos.copy(), sim.vel.copy(), sim.spin.copy(), sim.time.copy())
        ev = sim.step(dt)
        happened = (ev.table > 0) | ev.net_touch | (ev.net_cross != 0) | ev.out | ev.floor
        for i in np.flatnonzero(happened & ~done):
            found = []
            if ev.table[i]:
                found.append({"type": "table", "time": ev.table_time[i], "position": ev.table_pos[i].tolist(),
                              "side": int(ev.table_side[i])})
            if ev.net_touch[i]:
                found.append({"type": "net_touch", "time": ev.net_touch_time[i]})
            if ev.net_cross[i]:
                found.append({"type": "net_cross", "time": ev.net_cross_time[i],
                              "position": ev.net_cross_pos[i].tolist(), "direction": int(ev.net_cross[i])})
            if ev.out[i]:
                found.append({"type": "out", "time": ev.out_time[i]})
            if ev.floor[i]:
                found.append({"type": "floor", "time": ev.floor_time[i]})
            found.sort(key=lambda e: e["time"])
            for e in found:
                e["time"] = round(float(e["time"]), 6)
                if "position" in e:
                    e["position"] = [round(v, 6) for v in e["position"]]
            events[i] += found
        if stop_at_floor:
            stop = done.copy()
            for arr, old in zip((sim.pos, sim.vel, sim.spin, sim.time), keep):
                arr[stop] = old[stop]
            done |= ev.floor
        traj.append(np.concatenate([sim.time[:, None], sim.pos, sim.vel, sim.spin], 1))
    return events, np.stack(traj)


def main(argv=None) -> int:
    import argparse

    from data_schemas.base import atomic_write_bytes

    parser = argparse.ArgumentParser(
        prog="python -m world.ball",
        description="Fly table tennis balls with the simulator's ball model (table frame, SI units).")
    sub = parser.add_subparsers(dest="cmd", required=True)
    ro = sub.add_parser("rollout", help="simulate ball states; write each ball's events")
    ro.add_argument("states", type=Path, help="CSV (header) or JSON Lines with x,y,z,vx,vy,vz,wx,wy,wz "
                    "(m, m/s, rad/s)")
    ro.add_argument("--out", type=Path, help="events as JSON Lines, one line per ball (default: stdout)")
    ro.add_argument("--trajectory", type=Path, help="also write the sampled trajectory (CSV)")
    ro.add_argument("--no-aero", action="store_true", help="no drag, no Magnus (the paper's ball)")
    ro.add_argument("--duration", type=float, default=3.0, help="seconds to simulate at most (default 3)")
    ro.add_argument("--dt", type=float, default=scene.TIMESTEP, help="sample step, s (default 1/120)")
    args = parser.parse_args(argv)
    if not (args.dt > 0 and args.duration > 0):
        print("error: --dt and --duration must be positive", file=sys.stderr)
        return 2
    try:
        states = read_states(args.states)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    params = BallParams(aero=not args.no_aero)
    events, traj = rollout(states, params, args.duration, args.dt)
    lines = [json.dumps({"ball": i, "aero": params.aero, "events": ev}) for i, ev in enumerate(events)]
    text = "\n".join(lines) + "\n"
    if args.out:
        atomic_write_bytes(args.out, text.encode())
    else:
        sys.stdout.write(text)
    if args.trajectory:
        rows = ["ball,t,x,y,z,vx,vy,vz,wx,wy,wz"]
        for i in range(traj.shape[1]):
            last = None
            for row in traj[:, i]:
                if last is not None and row[0] == last:
                    continue   # the ball stopped (floor)
                last = row[0]
                rows.append(f"{i}," + ",".join(f"{v:.6g}" for v in row))
        atomic_write_bytes(args.trajectory, ("\n".join(rows) + "\n").encode())
    return 0


if __name__ == "__main__":
    from core.cli import run_main   # one error line, exit codes 0/1/2 (docs/cli.md)

    raise SystemExit(run_main(main))
