"""The fast stroke model: what a commanded skill does to an incoming ball.

    model.sample(pos, vel, spin, skill, target, rng) -> outcome, landing, speed, topspin

for N strokes at once. Frame: the STRIKER's frame, i.e. the table frame turned
so that the striker plays from x < 0 (world.obs mirror convention); the
incoming ball state is taken at the contact point and the target (x, y) lies
on the other half, x > 0.

The function class (``StrokeModel``), per skill k:
    success      p = sigmoid(w_k . f), f = FEATURES of the incoming ball and
                 the target (speed, topspin, contact height and side and their
                 squares: too wide or too high / low either way is hard; how
                 close the target is to an edge or the net)
    failure kind given failure: a categorical over (miss, net, out), per skill
    landing      target + N(0, diag(sx^2, sy^2)), s_a^2 = a_ka + b_ka * |v_in| / 10
                 (clipped onto the far half: a success lands)
    speed        N(m_k + n_k |v_in| / 10, sd_k^2): the shot's nominal horizontal speed
    topspin      N(mu_k, sd_k^2), rad/s about z x v_h (negative = backspin)
``StrokeModel.fit(table)`` estimates every parameter from a rollout table with
the columns of ``ROLLOUT_COLUMNS`` (logistic regression by Newton steps,
least squares for the rest). The issue wants the table from rollouts of the
physical skill controllers; they do not exist yet, so ``prior_rollouts`` makes
one from the documented SKILL PRIOR below, flown with world.ball (drag,
Magnus, the net and the table decide success). Every number fitted on it is a
PRIOR-BASED STROKE MODEL number, not a physics-skill-controller number.

The skill prior (ours, from the paper's skill descriptions: a drive is fast and
flat with topspin, a push slow with backspin, a smash fast and downward); the
numbers live with each skill in data_schemas.skills (Skill.prior), and the
difficulty terms follow each skill's side and style there, not its name:
    skill            speed m/s  topspin rad/s  aim sd m  elevation sd rad
    forehand drive      9.0        +150          0.10       0.020
    forehand push       5.0        -120          0.08       0.015
    forehand smash     14.0         +60          0.16       0.025
    backhand drive      8.0        +120          0.11       0.020
    backhand push       4.5        -100          0.08       0.015
  difficulty d = 1 + 0.08 max(|v_in| - 6, 0) + 0.3 |topspin_in| / 100
                 + 1.5 max(y_c - 0.1, 0) for forehand-side skills (ball on the
                   backhand side; the player is right-handed, facing +x, so
                   its forehand side is -y), 1.5 max(-y_c - 0.1, 0) for backhand
                 + 2 max(z_c - 0.35, 0) for push-style skills (a high ball pops up)
                 + 3 max(0.30 - z_c, 0) for smash-style skills (a smash needs a high ball)
    (y_c, z_c: contact point, z above the playing surface)
  miss (blade misses the ball): probability min(0.02 d, 0.5)
  otherwise aim point = target + N(0, (aim sd d)^2) per axis; speed = nominal
  x (1 + N(0, 0.05^2)); the shot is solved to land on the aim point with that
  horizontal speed and spin (drag-free guess, then shooting steps with the
  ball model), its elevation is then perturbed by N(0, (elevation sd d)^2),
  and the ball is flown: landing on the far half = success, touching the net
  without landing = net, anything else = out.
Every function and the model take the skill registry (``registry``, default
data_schemas.skills.SKILL_REGISTRY): skill indices are its one-hot indices and
K = len(registry).
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from data_schemas.base import atomic_write_bytes
from data_schemas.skills import SKILL_REGISTRY, SkillRegistry
from world import ball
from world import ballistics
from world.launch import LaunchDistribution, mirror

SUCCESS, MISS, NET, OUT = 0, 1, 2, 3
OUTCOMES = ("success", "miss", "net", "out")
FEATURES = ("bias", "speed_in/10", "topspin_in/100", "contact_z", "contact_y", "target_margin", "contact_y^2",
            "(contact_z-0.25)^2")
CONTACT_Z_MID = 0.25            # m over the table: the quadratic term's centre (a player's comfortable height)
ROLLOUT_COLUMNS = ("pos", "vel", "spin", "skill", "target", "outcome", "landing", "speed", "topspin")
VERSION = 2                     # 2: the quadratic contact terms (a ball too wide or too high / low either way)
FLIGHT_PARAMS = ball.BallParams(substeps=2)
FLIGHT_DT = 1.0 / 60.0          # with 2 RK4 substeps: the env's 1/120 s
LAND_MARGIN = 0.02              # a sampled landing stays this far inside the edges
PELVIS_Z = 0.17                 # kinematic pelvis height above the table surface (ours)


# ----------------------------------------------------------------------------- features
def _topspin_axis(vel):
    """Unit axis z x v_h of topspin for velocities (N, 3)."""
    h = vel * [1, 1, 0]
    return np.cross([0, 0, 1.0], h) / np.maximum(np.linalg.norm(h, axis=1), 1e-9)[:, None]


def topspin_of(vel, spin):
    """Signed spin (rad/s) about z x v_h: positive topspin, negative backspin."""
    return np.einsum("ij,ij->i", _topspin_axis(vel), spin)


def spin_vector(vel, topspin):
    return _topspin_axis(vel) * np.asarray(topspin)[:, None]


def target_margin(target):
    """Distance (m) of a target on the far half to its nearest edge or the net
    (negative when outside that half)."""
    x, y = target[:, 0], target[:, 1]
    return np.minimum(np.minimum(x, ball.HALF_L - x), ball.HALF_W - np.abs(y))


def features(pos, vel, spin, target):
    """(N, len(FEATURES)) features of incoming balls (striker frame) and targets."""
    return np.stack([np.ones(len(pos)), np.linalg.norm(vel, axis=1) / 10, topspin_of(vel, spin) / 100,
                     pos[:, 2], pos[:, 1], target_margin(target), pos[:, 1] ** 2, (pos[:, 2] - CONTACT_Z_MID) ** 2], 1)


# ----------------------------------------------------------------------------- flight
def fly(p, v, w, t_max=1.6):
    """Fly balls struck towards +x. Returns a dict: landed (bool, first bounce on
    the far half), land (N, 3), plane (N, 3: where the ball first came down to
    the table plane, on the table or beside it, for shooting), net (touched
    the net), and the receiver's
    contact state (pos, vel, spin, time): after that bounce, the ball's apex or
    the moment it passes x = HALF_L + 0.3, whichever comes first."""
    n = len(p)
    steps = int(t_max / FLIGHT_DT)
    f = ballistics.fly(p, v, w, FLIGHT_PARAMS, dt=FLIGHT_DT, steps=steps, until=("bounce", "out", "floor"))
    landed = f.bounce.side == 1
    land = np.where(landed[:, None], f.bounce.pos, np.nan)
    net = f.net.happened
    cpos, cvel, cspin, ctime = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.full(n, np.nan)
    if landed.any():     # after the bounce: the receiver takes the ball at its apex or behind the end line
        i = np.flatnonzero(landed)
        r = ballistics.fly(f.pos[i], f.vel[i], f.spin[i], FLIGHT_PARAMS, dt=FLIGHT_DT, steps=steps - f.steps[i],
                           until=("apex", "plane"), plane_x=ball.HALF_L + 0.3, clock=f.clock[i])
        cpos[i], cvel[i], cspin[i], ctime[i] = r.pos, r.vel, r.spin, r.clock     # no apex in time: the last state
        net[i] |= r.net.happened
    return {"landed": landed, "land": land, "plane": f.down, "net": net, "pos": cpos, "vel": cvel, "spin": cspin,
            "time": ctime}


def solve_shot(p0, aim, speed, topspin, iters=2):
    """Velocity and spin that send balls from p0 (N, 3) to land on aim (N, 2)
    with nominal horizontal speed ``speed``: the drag-free solution with flight
    time T = distance / speed, then shooting steps on the horizontal velocity
    with the full ball model. Returns (v0, w0, flight of the last try)."""
    land = np.concatenate([aim, np.full((len(aim), 1), ball.RADIUS)], 1)
    T = np.linalg.norm((land - p0)[:, :2], axis=1) / np.asarray(speed)
    g = np.full(len(p0), ball.GRAVITY)
    for _ in range(2):  # the vertical pull of gravity + Magnus (+ drag) at launch, as if constant
        v = ballistics.drag_free(p0, land, T, g)
        w = spin_vector(v, topspin)
        g = -ball.acceleration(v, w, FLIGHT_PARAMS)[:, 2]

    def flight(v):
        f = fly(p0, v, spin_vector(v, topspin))
        return f["plane"], f

    v, f = ballistics.shoot(v, T, land, flight, iters)
    return v, spin_vector(v, topspin), f


def incoming_contacts(rng, n, dist: LaunchDistribution = LaunchDistribution()):
    """Contact states (pos, vel, spin, flight time) in the receiver's frame of n
    balls from the launch distribution (the serve / training incoming ball)."""
    p, v, w = dist.sample(rng, n)
    f = fly(mirror(p), mirror(v), mirror(w))      # fly() wants balls going to +x
    ok = f["landed"]
    if not ok.all():    # rare: drawn again
        q = incoming_contacts(rng, int((~ok).sum()), dist)
        for key, part in zip(("pos", "vel", "spin", "time"), q):
            f[key][~ok] = mirror(part) if key != "time" else part
    return mirror(f["pos"]), mirror(f["vel"]), mirror(f["spin"]), f["time"]


# ----------------------------------------------------------------------------- the prior
def prior_table(registry: SkillRegistry = SKILL_REGISTRY) -> np.ndarray:
    """(K, 4) the registry's stroke priors: speed, topspin, aim sd, elevation sd."""
    return np.array([s.prior.as_tuple() for s in registry])


def prior_difficulty(pos, vel, spin, skill, registry: SkillRegistry = SKILL_REGISTRY):
    """The prior's difficulty multiplier d (module docstring), per stroke."""
    speed = np.linalg.norm(vel, axis=1)
    y, z = pos[:, 1], pos[:, 2]
    fore = np.array(registry.mask(side="forehand"))[skill]
    d = 1 + 0.08 * np.maximum(speed - 6, 0) + 0.3 * np.abs(topspin_of(vel, spin)) / 100
    d += np.where(fore, 1.5 * np.maximum(y - 0.1, 0), 1.5 * np.maximum(-y - 0.1, 0))
    d += np.where(np.array(registry.mask(style="push"))[skill], 2 * np.maximum(z - 0.35, 0), 0)
    d += np.where(np.array(registry.mask(style="smash"))[skill], 3 * np.maximum(0.30 - z, 0), 0)
    return d


def prior_strokes(pos, vel, spin, skill, target, rng, registry: SkillRegistry = SKILL_REGISTRY):
    """Outcome of strokes under the skill prior, flown with the ball model.
    Returns (outcome, landing (N, 2), speed, topspin); NaN where not a success."""
    n = len(pos)
    d = prior_difficulty(pos, vel, spin, skill, registry)
    speed0, spin0, aim_sd, elev_sd = prior_table(registry)[skill].T
    outcome = np.where(rng.random(n) < np.minimum(0.02 * d, 0.5), MISS, SUCCESS)
    aim = target + rng.normal(size=(n, 2)) * (aim_sd * d)[:, None]
    aim[:, 0] = np.maximum(aim[:, 0], 0.05)   # the solver needs a point past the net
    speed = speed0 * (1 + 0.05 * rng.normal(size=n))
    v, w, _ = solve_shot(pos, aim, speed, spin0)
    hs = np.linalg.norm(v[:, :2], axis=1)
    elev = np.arctan2(v[:, 2], hs) + rng.normal(size=n) * elev_sd * d
    mag = np.linalg.norm(v, axis=1)
    v = np.concatenate([v[:, :2] / hs[:, None] * (mag * np.cos(elev))[:, None], (mag * np.sin(elev))[:, None]], 1)
    f = fly(pos, v, w)
    hit = outcome == SUCCESS
    outcome[hit & ~f["landed"]] = np.where(f["net"], NET, OUT)[hit & ~f["landed"]]
    ok = outcome == SUCCESS
    landing = np.where(ok[:, None], f["land"][:, :2], np.nan)
    return outcome, landing, np.where(ok, speed, np.nan), np.where(ok, spin0, np.nan)


def prior_rollouts(n, rng, registry: SkillRegistry = SKILL_REGISTRY):
    """A rollout table (dict of ROLLOUT_COLUMNS arrays) of n strokes from the
    skill prior: incoming balls from the launch distribution, skills (of
    ``registry``) and targets uniform (targets on the far half)."""
    pos, vel, spin, _ = incoming_contacts(rng, n)
    skill = rng.integers(0, len(registry), n)
    target = np.stack([rng.uniform(0, ball.HALF_L, n), rng.uniform(-ball.HALF_W, ball.HALF_W, n)], 1)
    outcome, landing, speed, topspin = prior_strokes(pos, vel, spin, skill, target, rng, registry)
    return {"pos": pos, "vel": vel, "spin": spin, "skill": skill, "target": target, "outcome": outcome,
            "landing": landing, "speed": speed, "topspin": topspin}


# ----------------------------------------------------------------------------- the model
def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-np.clip(x, -40, 40)))


def fit_logistic(X, y, ridge=1e-3, iters=30):
    """Logistic regression weights by Newton steps (ridge keeps separable data finite)."""
    w = np.zeros(X.shape[1])
    for _ in range(iters):
        p = _sigmoid(X @ w)
        g = X.T @ (y - p) - ridge * w
        H = (X * (p * (1 - p))[:, None]).T @ X + ridge * np.eye(len(w))
        step = np.linalg.solve(H, g)
        w += step
        if np.abs(step).max() < 1e-8:
            break
    return w


def logistic_cov(X, w, ridge=1e-3):
    """The weights' covariance at the fit (Laplace: the inverse Hessian of the penalised log-likelihood)."""
    p = _sigmoid(X @ w)
    return np.linalg.inv((X * (p * (1 - p))[:, None]).T @ X + ridge * np.eye(X.shape[1]))


@dataclasses.dataclass
class StrokeModel:
    w_success: np.ndarray      # (K, F)
    fail_probs: np.ndarray     # (K, 3): miss, net, out given a failure
    var_coef: np.ndarray       # (K, 2 axes, 2): landing variance = a + b |v_in| / 10
    speed_coef: np.ndarray     # (K, 2): mean speed = m + n |v_in| / 10
    speed_sd: np.ndarray       # (K,)
    spin_mean: np.ndarray      # (K,)
    spin_sd: np.ndarray        # (K,)
    source: str = "prior"      # where the rollout table came from: "prior" or "physics"
    borrowed: tuple = ()       # skills whose landing/speed/spin came from a fallback model (too few successes)
    registry: SkillRegistry = SKILL_REGISTRY   # the skills indexed by the K rows
    w_cov: np.ndarray | None = None   # (K, F, F): the success weights' covariance (None: a model saved without it)

    def __post_init__(self):
        if len(self.w_success) != len(self.registry):
            raise ValueError(f"stroke model: {len(self.w_success)} skill rows, the registry has {len(self.registry)} "
                             f"({', '.join(self.registry.names)})")

    def success_logit_sd(self, pos, vel, spin, skill, target):
        """The success logit's standard deviation per stroke (Laplace, from ``w_cov``): large
        where the rollouts held few strokes like it."""
        if self.w_cov is None:
            raise ValueError("stroke model: no weight covariance (fitted before it was kept): refit it")
        f = features(pos, vel, spin, target)
        return np.sqrt(np.maximum(np.einsum("nf,nfg,ng->n", f, self.w_cov[skill], f), 0.0))

    def success_prob(self, pos, vel, spin, skill, target):
        f = features(pos, vel, spin, target)
        return _sigmoid(np.einsum("nf,nf->n", f, self.w_success[skill]))

    def sample(self, pos, vel, spin, skill, target, rng):
        """Outcome (int, OUTCOMES), landing (N, 2), speed, topspin of N strokes;
        NaN landing/speed/topspin where the stroke failed."""
        n = len(pos)
        ok = rng.random(n) < self.success_prob(pos, vel, spin, skill, target)
        cum = np.cumsum(self.fail_probs[skill], 1)
        kind = 1 + (rng.random(n)[:, None] > cum[:, :2]).sum(1)
        outcome = np.where(ok, SUCCESS, kind)
        s_in = np.linalg.norm(vel, axis=1) / 10
        var = self.var_coef[skill, :, 0] + self.var_coef[skill, :, 1] * s_in[:, None]
        landing = target + rng.normal(size=(n, 2)) * np.sqrt(np.maximum(var, 1e-6))
        landing[:, 0] = np.clip(landing[:, 0], LAND_MARGIN, ball.HALF_L - LAND_MARGIN)
        landing[:, 1] = np.clip(landing[:, 1], -ball.HALF_W + LAND_MARGIN, ball.HALF_W - LAND_MARGIN)
        speed = self.speed_coef[skill, 0] + self.speed_coef[skill, 1] * s_in + self.speed_sd[skill] * rng.normal(size=n)
        speed = np.maximum(speed, 2.0)
        topspin = self.spin_mean[skill] + self.spin_sd[skill] * rng.normal(size=n)
        nan = np.where(ok, 1.0, np.nan)
        return outcome, landing * nan[:, None], speed * nan, topspin * nan

    @classmethod
    def fit(cls, table, source="prior", ridge=1e-3, fallback: "StrokeModel | None" = None, min_success: int = 10,
            registry: SkillRegistry = SKILL_REGISTRY):
        """Estimate every parameter from a rollout table (dict of ROLLOUT_COLUMNS)
        whose skill column indexes ``registry``.

        A skill with fewer than ``min_success`` successes (weak physics
        controllers) has no landing, speed or spin data: those parameters are
        taken from ``fallback`` (listed in ``borrowed``) or it is an error. Its
        success probability is always fitted on the table."""
        f = features(table["pos"], table["vel"], table["spin"], table["target"])
        if not np.isfinite(f).all():    # one such row makes every weight of its skill NaN
            raise ValueError(f"rollout table: {int((~np.isfinite(f).all(1)).sum())} row(s) with an unknown ball "
                             f"(NaN pos, vel or spin): drop them before fitting")
        s_in = np.linalg.norm(table["vel"], axis=1) / 10
        skill, outcome = np.asarray(table["skill"]), np.asarray(table["outcome"])
        F, K, names = f.shape[1], len(registry), registry.names
        if fallback is not None and fallback.registry != registry:
            raise ValueError(f"fallback model's skills {fallback.registry.names} differ from {names}")
        w, fail, cov = np.zeros((K, F)), np.full((K, 3), 1 / 3), np.zeros((K, F, F))
        var, spd, spd_sd = np.zeros((K, 2, 2)), np.zeros((K, 2)), np.zeros(K)
        spin_m, spin_sd = np.zeros(K), np.zeros(K)
        borrowed = []
        for k in range(K):
            m = skill == k
            if m.sum() < F:
                raise ValueError(f"rollout table: {m.sum()} rows of skill {names[k]}, need at least {F}")
            ok = m & (outcome == SUCCESS)
            w[k] = fit_logistic(f[m], (outcome[m] == SUCCESS).astype(float), ridge)
            cov[k] = logistic_cov(f[m], w[k], ridge)
            counts = np.array([(m & (outcome == o)).sum() for o in (MISS, NET, OUT)], float)
            fail[k] = (counts + 0.5) / (counts.sum() + 1.5)     # add-half: no zero probability
            if ok.sum() < min_success:
                if fallback is None:
                    raise ValueError(f"rollout table: {ok.sum()} successes of skill {names[k]}, need at least "
                                     f"{min_success} (or a fallback model)")
                var[k], spd[k], spd_sd[k] = fallback.var_coef[k], fallback.speed_coef[k], fallback.speed_sd[k]
                spin_m[k], spin_sd[k] = fallback.spin_mean[k], fallback.spin_sd[k]
                borrowed.append(names[k])
                continue
            A = np.stack([np.ones(ok.sum()), s_in[ok]], 1)
            r2 = (table["landing"][ok] - table["target"][ok]) ** 2
            for a in range(2):
                var[k, a] = np.linalg.lstsq(A, r2[:, a], rcond=None)[0]
            spd[k] = np.linalg.lstsq(A, table["speed"][ok], rcond=None)[0]
            spd_sd[k] = np.std(table["speed"][ok] - A @ spd[k])
            spin_m[k], spin_sd[k] = np.mean(table["topspin"][ok]), np.std(table["topspin"][ok])
        return cls(w, fail, var, spd, spd_sd, spin_m, spin_sd, source, tuple(borrowed), registry, cov)

    def to_json(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "registry"}
        d = {k: (v.tolist() if isinstance(v, np.ndarray) else list(v) if isinstance(v, tuple) else v)
             for k, v in d.items()}
        return {"version": VERSION, "kind": "stroke_model", "skills": list(self.registry.names),
                "features": list(FEATURES),
                "note": ("fitted from a PRIOR-BASED rollout table (training.strategy.stroke_model skill prior), "
                         "not from physics skill controllers") if self.source == "prior" else
                        "fitted from physics skill controller rollouts" + (
                            f"; landing, speed and spin of {', '.join(self.borrowed)} borrowed from the prior "
                            f"(too few successes)" if self.borrowed else ""), **d}

    def save(self, path) -> None:
        atomic_write_bytes(path, json.dumps(self.to_json(), indent=1).encode())

    @classmethod
    def load(cls, path, registry: SkillRegistry = SKILL_REGISTRY) -> "StrokeModel":
        """A saved model; its skills must be ``registry``'s, in its order."""
        d = json.loads(Path(path).read_text())
        if d.get("kind") != "stroke_model" or d.get("version") != VERSION:
            raise ValueError(f"{path}: not a stroke model of version {VERSION}")
        if d["skills"] != list(registry.names) or d["features"] != list(FEATURES):
            raise ValueError(f"{path}: skills or features differ from this code's")
        names = [f.name for f in dataclasses.fields(cls)]
        vals = {k: (d[k] if k == "source" else np.asarray(d[k], float)) for k in names
                if k not in ("borrowed", "registry", "w_cov")}
        if d.get("w_cov") is not None:     # absent from models saved before it was kept
            vals["w_cov"] = np.asarray(d["w_cov"], float)
        return cls(**vals, borrowed=tuple(d.get("borrowed", ())), registry=registry)


def split_table(table: dict, holdout: float, rng: np.random.Generator) -> tuple[dict, dict]:
    """(fit part, held-out part) of a rollout table: ``holdout`` of its rows, drawn per skill
    so that every skill keeps the same share on both sides."""
    skill = np.asarray(table["skill"])
    held = np.zeros(len(skill), bool)
    for k in np.unique(skill):
        rows = rng.permutation(np.flatnonzero(skill == k))
        held[rows[:int(round(holdout * len(rows)))]] = True
    return ({c: np.asarray(v)[~held] for c, v in table.items()}, {c: np.asarray(v)[held] for c, v in table.items()})


def fit_quality(model: StrokeModel, table: dict) -> dict:
    """How well ``model`` predicts a rollout table it was not fitted on, per skill and over all:
    strokes, simulated vs predicted success rate (the mean of the model's success probability
    on those balls and targets) and its gap in points; on the simulated successes the landing
    spread (RMS of landing - target per axis) vs the model's, and the mean speed and topspin
    vs the model's. None where a skill has no (successful) rows."""
    skill = np.asarray(table["skill"])
    outcome = np.asarray(table["outcome"])
    pred = model.success_prob(table["pos"], table["vel"], table["spin"], skill, table["target"])
    s_in = np.linalg.norm(table["vel"], axis=1) / 10

    def summary(m):
        if not m.any():
            return {"strokes": 0, "success_sim": None, "success_pred": None, "gap_points": None}
        ok = m & (outcome == SUCCESS)
        sim, prd = float(np.mean(outcome[m] == SUCCESS)), float(np.mean(pred[m]))
        row = {"strokes": int(m.sum()), "successes": int(ok.sum()), "success_sim": sim, "success_pred": prd,
               "gap_points": 100.0 * (prd - sim)}
        if ok.any():
            k = skill[ok]
            var = model.var_coef[k, :, 0] + model.var_coef[k, :, 1] * s_in[ok, None]
            err = table["landing"][ok] - table["target"][ok]
            row.update({
                "landing_rms_sim": np.sqrt(np.mean(err ** 2, 0)).tolist(),
                "landing_rms_pred": np.sqrt(np.mean(np.maximum(var, 1e-6), 0)).tolist(),
                "speed_sim": float(np.mean(table["speed"][ok])),
                "speed_pred": float(np.mean(model.speed_coef[k, 0] + model.speed_coef[k, 1] * s_in[ok])),
                "topspin_sim": float(np.mean(table["topspin"][ok])),
                "topspin_pred": float(np.mean(model.spin_mean[k]))})
        return row

    return {"per_skill": {name: summary(skill == k) for k, name in enumerate(model.registry.names)},
            "all": summary(np.ones(len(skill), bool))}
