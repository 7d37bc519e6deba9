"""Strategy in the full physics: matches and stroke rollouts with skill controllers.

    PhysicsMatch(controllers, env_cfg).play(strategies, n, rng) -> match.MatchResult
    stroke_rollouts(controller, n, rng, env_cfg) -> rollout table (stroke_model.ROLLOUT_COLUMNS)
    make_players("interception" | "ours", skills) -> [agent controller, opponent controller]

Both players are humanoids in a world.env.TableTennisEnv world, each
driven by a controller with the training.skills.controllers.SkillController
interface: ``reset(ids)``, ``act(obs, skill, target_xy) -> (N, 31)``, the
target in the player's own frame (that of its o, where it plays from x < 0). The
strategy acts once per incoming ball: when a player becomes the receiver (the
serve, or the other player's valid hit) it sees its o in R^18 (its own frame,
the env's Observation.o, with the incoming ball taken where the stroke model
takes it: ``decision_obs``) and commands c = (skill one-hot, landing point); the
controller then plays that skill towards that target until the
next decision. A planning controller (one with ``bind(env)``, e.g.
training.skills.interception) is bound to the world it plays in. The env's referee (world.referee) decides every point.

A point starts like the stroke model's (training.strategy.match): the server's
"serve" is a ball from world.launch.LaunchDistribution just struck
towards the receiver (mirrored when the agent serves); serve faults are not
modelled. A stroke's outcome, for the same records as the stroke model's:
success = the ball then bounced on the other half (referee phase BOUNCED with
this player as striker); otherwise, when the point is lost by the striker or
the rally times out: miss (no paddle contact since the decision), net (the
ball touched the net) or out. Rounds = successful strokes after the serve,
counted as the stroke model counts them. A receiver's decision whose
incoming ball then failed (the other player's shot went out) is dropped: the
stroke model has no such record either.

Same strategy code, other world: match.Match and PhysicsMatch have the same
``play`` and MatchResult, so training.strategy.iterate and eval run on either;
results say which produced them (``produced_by``).
"""
from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import numpy as np
import torch

from core.log import progress
from data_schemas.skills import SKILL_REGISTRY, SkillRegistry
from world.ball import HALF_L, HALF_W
from world.env import EnvConfig, TableTennisEnv
from world.launch import LaunchDistribution, mirror
from world.obs import O_LAYOUT
from world.referee import AGENT, BOUNCED, OPP
from training.strategy import match
from training.strategy import stroke_model

log = logging.getLogger("training.strategy.physics")
VOID = -1     # a decision whose incoming ball was never good (dropped from the records)


def _failure(hit: np.ndarray, net: np.ndarray) -> np.ndarray:
    return np.where(~hit, stroke_model.MISS, np.where(net, stroke_model.NET, stroke_model.OUT))


def decision_obs(o: np.ndarray, pos: np.ndarray, vel: np.ndarray, spin: np.ndarray) -> np.ndarray:
    """The receiver's o (N, 18, own frame) in the stroke model's convention
    (training.strategy.match), the one the strategies are trained on: the ball
    (and the own paddle) at the predicted contact (stroke_model.fly: after the
    bounce, at the apex or behind the end line), not the ball just struck at the
    other end; the own root where the kinematic player stands to hit (the contact
    minus match.PADDLE_OFFSET, at match's pelvis height); the other player at
    match.HOME with its paddle at rest (the physical one is still in its
    follow-through). pos, vel, spin: the ball now, in the receiver's own frame.
    Why: the stroke model's o holds the other player at one place (spread 1 cm);
    fed the physical paddle (20-40 cm off, tens of normaliser units) and the ball at
    the far end, the strategies commanded backhand pushes to the end line
    whatever came. A ball the flight says misses the receiver's half keeps the
    env's o (its decision is void anyway)."""
    flight = stroke_model.fly(mirror(pos), mirror(vel), mirror(spin))   # fly() wants balls going to +x
    out = np.array(o, float, copy=True)
    landed = flight["landed"]
    contact, contact_vel = mirror(flight["pos"][landed]), mirror(flight["vel"][landed])
    stand = contact - match.PADDLE_OFFSET
    stand[:, 2] = stroke_model.PELVIS_Z
    for part, value in (("own_root", stand), ("own_paddle", contact), ("ball_pos", contact),
                        ("ball_vel", contact_vel)):
        out[landed, O_LAYOUT[part]] = value
    # the stroke model's other player is back home (spread 1 cm)
    out[:, O_LAYOUT["other_root"]] = mirror(match.HOME)
    out[:, O_LAYOUT["other_paddle"]] = mirror(match.HOME + match.PADDLE_OFFSET)
    return out


def skill_map(controller, registry: SkillRegistry = SKILL_REGISTRY) -> np.ndarray:
    """Commanded skill index (of ``registry``) -> the skill the controller plays. A
    controller trained on fewer skills (a tiny config) plays, for a missing skill,
    the available one on the same side (forehand / backhand), else its first; said
    once in the log. The records keep the commanded c."""
    names = registry.names
    have = [registry.index_of(k) for k in getattr(controller, "skills", names)]
    if not have:
        raise ValueError("the controller has no skills")
    nskill = len(registry)
    out = np.arange(nskill)
    for k in range(nskill):
        if k not in have:
            same = [h for h in have if registry.side(h) == registry.side(k)]
            out[k] = (same or have)[0]
    if (out != np.arange(nskill)).any():
        log.warning("controller lacks %s: played as %s", [names[k] for k in range(nskill) if out[k] != k],
                    [names[out[k]] for k in range(nskill) if out[k] != k])
    return out


def _launches(rng, n, server, params):
    """Incoming balls for n points: struck by ``server`` (array) towards the other player."""
    pos, vel, spin = LaunchDistribution().sample(rng, n, params)   # from x > 0 towards the agent
    a = server == AGENT
    pos[a], vel[a], spin[a] = mirror(pos[a]), mirror(vel[a]), mirror(spin[a])
    return pos, vel, spin


def make_players(players: str, skills=None, mode: str = "ours", sides=(AGENT, OPP)) -> list:
    """One controller per side in ``sides``: ``players`` "interception" (planned strokes,
    training.skills.interception: no checkpoints) or "ours" (the trained skill
    controllers of the train-skills folder ``skills``, SkillController mode ``mode``).
    ValueError (one line) for an unknown kind or ours without a skills folder."""
    if players == "interception":
        from training.skills.interception.controller import InterceptionController

        return [InterceptionController(player=side) for side in sides]
    if players == "ours":
        if skills is None:
            raise ValueError("players ours need a train-skills folder (--skills)")
        from training.skills.controllers import SkillController

        return [SkillController.load(skills, mode=mode) for _ in sides]
    raise ValueError(f"players {players!r} is not 'interception' or 'ours'")


def resolve_players(players: str | None, skills, skills_flag: str = "--skills") -> str | None:
    """The players a command line asked for: ``players`` ("interception", "ours" or
    None), or "ours" when only a skills folder is given. ValueError (one line, naming
    ``skills_flag``) for ours without a folder, a folder with interception, or a
    folder that does not exist."""
    players = players or ("ours" if skills else None)
    if players == "ours" and skills is None:
        raise ValueError(f"--players ours needs {skills_flag} (a train-skills output folder)")
    if players == "interception" and skills is not None:
        raise ValueError(f"{skills_flag} {skills}: only for --players ours (interception players need no checkpoints)")
    if skills is not None and not Path(skills).is_dir():
        raise ValueError(f"{skills}: no such train-skills folder")
    return players


def players_label(players: str, skills=None) -> str:
    """Which players, in words, for a run's or report's provenance."""
    if players == "interception":
        return "interception (training.skills.interception planned strokes, no checkpoints)"
    return f"ours (trained skill controllers of {skills})"


class PhysicsMatch:
    """Points between two strategies, both players driven by skill controllers.

    controllers: (agent controller, opponent controller); env_cfg: the world
    (num_envs = points played at once; opponent is forced on); max_time: s per
    point before it is called undecided; registry: the skills the strategies command;
    track_balls: the records also hold, per stroke, what stroke_rollouts records
    (``ball_in`` (9: the incoming ball's pos, vel, spin at the control step before the
    paddle contact, or where it came closest to the paddle for a miss), ``landing``,
    ``speed``, ``topspin``, all in the striker's own frame; NaN where not a success;
    ``capped``: the stroke was still open when the point hit max_time), for
    rollout tables of rally balls (training.strategy.rally_rollouts) and per-stroke logs."""

    def __init__(self, controllers, env_cfg: EnvConfig | None = None, max_time: float = 15.0,
                 registry: SkillRegistry = SKILL_REGISTRY, track_balls: bool = False):
        if len(controllers) != 2:
            raise ValueError("PhysicsMatch needs two controllers (agent, opponent)")
        self.controllers = controllers
        cfg = dataclasses.replace(env_cfg or EnvConfig(), opponent=True, max_time=max_time)
        self.env = TableTennisEnv(cfg)
        for c in controllers:
            if hasattr(c, "bind"):     # a planning controller reads the ball from the world
                c.bind(self.env)
        self.max_steps = int(np.ceil(max_time / self.env.control_dt)) + 1
        self.registry = registry
        self.maps = [skill_map(c, registry) for c in controllers]
        self.track_balls = track_balls

    def play(self, strategies, n: int, rng: np.random.Generator, first_server: int = AGENT,
             on_step=None) -> match.MatchResult:
        """Play n points (in batches of the env's worlds); servers alternate from
        ``first_server``. ``on_step(env)`` is called after every control step
        (e.g. to render)."""
        server = (first_server + np.arange(n)) % 2
        parts = []
        for start in progress(range(0, n, self.env.n), desc="physics points", unit="batch"):
            parts.append(self._play_batch(strategies, server[start:start + self.env.n], rng, on_step))
        winner = np.concatenate([p[0] for p in parts])
        returns = np.concatenate([p[1] for p in parts])
        records = {}
        offset = 0
        for w, _, rec in parts:
            rec = dict(rec)
            rec["rally"] = rec["rally"] + offset
            offset += len(w)
            for k, v in rec.items():
                records.setdefault(k, []).append(v)
        records = {k: np.concatenate(v) for k, v in records.items()}
        return match.MatchResult(winner, returns, server, records)

    def _play_batch(self, strategies, server, rng, on_step):
        env, m, N = self.env, len(server), self.env.n
        srv = np.full(N, OPP)
        srv[:m] = server
        pos, vel, spin = _launches(rng, N, srv, env.ball.params)
        for s in (AGENT, OPP):
            ids = np.flatnonzero(srv == s)
            if ids.size:
                env.reset(ids, (pos[ids], vel[ids], spin[ids]), striker=s)
        for c in self.controllers:
            c.reset(np.arange(N))
        ref = env.referee
        active = np.zeros(N, bool)
        active[:m] = True                     # worlds past m only fill the batch
        skill = self.skill = np.zeros((N, 2), int)   # the commanded skill per world and player, now
        target = np.zeros((N, 2, 2))          # per player, in its own (o) frame: what the controller takes
        receiver_seen = np.full(N, -1)        # the receiver the last decision was made for
        pending = np.full((N, 2), -1)         # record index of each player's open stroke
        hit = np.zeros((N, 2), bool)          # paddle contact since that decision
        net = np.zeros(N, bool)               # net touched since the last decision
        rec = {k: [] for k in ("rally", "player", "stroke", "o", "c", "outcome")}
        track = self.track_balls
        if track:   # per world and player, the open stroke's ball (world frame until closed)
            rec.update({k: [] for k in ("ball_in", "landing", "speed", "topspin", "capped")})
            best = np.full((N, 2), np.inf)
            state_in = np.full((N, 2, 9), np.nan)
            state_out = np.full((N, 2, 6), np.nan)
            landing = np.full((N, 2, 2), np.nan)
        strokes_in_rally = np.zeros(N, int)
        returns = self.returns = np.zeros(N, int)   # valid returns per world so far (match_video labels them)
        obs = env.observe()

        def close(ws, player, outcome):
            for w in ws:
                k = pending[w, player]
                if k >= 0:
                    rec["outcome"][k] = outcome[w] if np.ndim(outcome) else outcome
                    pending[w, player] = -1
                    if track:
                        _close_ball(k, w, player, rec["outcome"][k] == stroke_model.SUCCESS)

        def _close_ball(k, w, player, ok):
            flip = mirror if player == OPP else (lambda a: a)   # the striker's own frame
            b = state_in[w, player]
            rec["ball_in"][k] = np.concatenate([flip(b[:3]), flip(b[3:6]), flip(b[6:])])
            if ok:
                v_out, w_out = flip(state_out[w, player, :3]), flip(state_out[w, player, 3:])
                rec["landing"][k] = landing[w, player] * ([1, 1] if player == AGENT else [-1, -1])
                rec["speed"][k] = float(np.linalg.norm(v_out[:2]))
                rec["topspin"][k] = float(stroke_model.topspin_of(v_out[None], w_out[None])[0])

        for _ in range(self.max_steps):
            open_ = active & ~ref.done
            if not open_.any():
                break
            recv = 1 - ref.striker
            new = open_ & (recv != receiver_seen)
            for p in (AGENT, OPP):
                ws = np.flatnonzero(new & (recv == p))
                if ws.size == 0:
                    continue
                ball_now = [env.ball.pos[ws], env.ball.vel[ws], env.ball.spin[ws]]
                if p == OPP:
                    ball_now = [mirror(a) for a in ball_now]
                o = decision_obs(obs[p].o[ws].double().numpy(), *ball_now)
                c = np.asarray(strategies[p].act(o, rng), float)
                nskill = len(self.registry)
                own = match.clip_target(c[:, nskill:])
                skill[ws, p] = np.argmax(c[:, :nskill], 1)
                target[ws, p] = own
                env.targets[ws, p] = own if p == AGENT else -own   # the env's y: table frame
                for j, w in enumerate(ws):
                    pending[w, p] = len(rec["outcome"])
                    for key, val in (("rally", w), ("player", p), ("stroke", strokes_in_rally[w]), ("o", o[j]),
                                     ("c", c[j])):
                        rec[key].append(val)
                    rec["outcome"].append(stroke_model.MISS)
                    if track:
                        rec["ball_in"].append(np.full(9, np.nan))
                        rec["landing"].append(np.full(2, np.nan))
                        rec["speed"].append(np.nan)
                        rec["topspin"].append(np.nan)
                        rec["capped"].append(False)
                    strokes_in_rally[w] += 1
                if track:
                    best[ws, p] = np.inf
                    state_in[ws, p] = state_out[ws, p] = np.nan
                    landing[ws, p] = np.nan
                hit[ws, p] = False
                net[ws] = False
                receiver_seen[ws] = p
            actions = [ctl.act(obs[p], torch.as_tensor(self.maps[p][skill[:, p]]),
                               torch.as_tensor(target[:, p], dtype=torch.float32))
                       for p, ctl in enumerate(self.controllers)]
            if track:   # the ball before this step, and where it comes closest to each open striker's paddle
                before = np.concatenate([env.ball.pos, env.ball.vel, env.ball.spin], 1)
                paddles = [st["paddle"] for st in env.state()]
                for p in (AGENT, OPP):
                    d = np.linalg.norm(env.ball.pos - paddles[p], axis=1)
                    closer = (pending[:, p] >= 0) & ~hit[:, p] & (d < best[:, p])
                    best[closer, p], state_in[closer, p] = d[closer], before[closer]
            res = env.step(*actions)
            obs = res.obs
            if on_step is not None:
                on_step(env)
            ev = res.events
            who = ev["paddle"].numpy()
            for p in (AGENT, OPP):
                if track:
                    now = (pending[:, p] >= 0) & ~hit[:, p] & (who == p)
                    state_in[now, p] = before[now]
                    state_out[now, p] = np.concatenate([env.ball.vel[now], env.ball.spin[now]], 1)
                hit[:, p] |= who == p
            net |= ev["net_touch"].numpy()
            for p in (AGENT, OPP):   # a stroke that landed on the other half
                ok = np.flatnonzero(active & (pending[:, p] >= 0) & (ref.striker == p) & (ref.phase == BOUNCED))
                if track:
                    landing[ok, p] = ev["table_pos"].numpy()[ok, :2]
                close(ok, p, stroke_model.SUCCESS)
                returns[ok] += 1
            ended = np.flatnonzero(active & res.done.numpy())
            if track:   # a point the world's clock ended (no winner): its open strokes have no outcome
                for w in ended[ref.winner[ended] < 0]:
                    for p in (AGENT, OPP):
                        if pending[w, p] >= 0:
                            rec["capped"][pending[w, p]] = True
            for p in (AGENT, OPP):
                # the winner's open stroke never faced a good ball (the other's went wrong): void
                won = ended[ref.winner[ended] == p]
                close(won, p, VOID)
                close(ended, p, _failure(hit[:, p], net))
            active[ended] = False
        for p in (AGENT, OPP):   # rallies still open at the step cap
            if track:   # their open strokes never got an outcome: a rollout table drops them
                for w in np.flatnonzero(active & (pending[:, p] >= 0)):
                    rec["capped"][pending[w, p]] = True
            close(np.flatnonzero(active), p, _failure(hit[:, p], net))
        winner = np.where(ref.done, ref.winner, -1)[:m].copy()
        keep = (np.asarray(rec["rally"], int) < m) & (np.asarray(rec["outcome"], int) != VOID)
        records = {k: np.asarray(v)[keep] if v else np.zeros((0,)) for k, v in rec.items()}
        return winner, returns[:m].copy(), records


def stroke_rollouts(controller, n: int, rng: np.random.Generator, env_cfg: EnvConfig | None = None,
                    max_time: float = 2.5, registry: SkillRegistry = SKILL_REGISTRY) -> dict:
    """A rollout table of n strokes of the physical skill controller (the agent,
    alone in its world) for stroke_model.StrokeModel.fit: launched incoming balls,
    skills and targets uniform (targets on the far half, table frame = the
    agent's frame). pos, vel, spin: the incoming ball at the control step before
    the paddle contact, or where it came closest to the paddle for a miss;
    speed, topspin: the ball just after the contact; landing: its first bounce
    on the far half (NaN unless success)."""
    cfg = dataclasses.replace(env_cfg or EnvConfig(), opponent=False, max_time=max_time)
    env = TableTennisEnv(cfg)
    if hasattr(controller, "bind"):     # a planning controller reads the ball from the world
        controller.bind(env)
    played = skill_map(controller, registry)
    N = env.n
    cols = {k: [] for k in stroke_model.ROLLOUT_COLUMNS}
    starts = range(0, n, N)
    every = rng.permutation(np.arange(len(starts) * N) % len(registry))   # every skill about equally often
    for start in progress(starts, desc="stroke rollouts", unit="batch"):
        ball = LaunchDistribution().sample(rng, N, env.ball.params)
        obs = env.reset(None, ball, striker=OPP)
        controller.reset(np.arange(N))
        skill = every[start:start + N]
        tgt = np.stack([rng.uniform(0, HALF_L, N), rng.uniform(-HALF_W, HALF_W, N)], 1)
        env.targets[:, AGENT] = tgt
        best = np.full(N, np.inf)
        state_in = np.full((N, 9), np.nan)
        state_out = np.full((N, 6), np.nan)
        landing = np.full((N, 2), np.nan)
        outcome = np.full(N, stroke_model.MISS)
        hit = np.zeros(N, bool)
        net = np.zeros(N, bool)
        running = np.ones(N, bool)
        ref = env.referee
        for _ in range(int(np.ceil(max_time / env.control_dt)) + 1):
            if not running.any():
                break
            before = np.concatenate([env.ball.pos, env.ball.vel, env.ball.spin], 1)
            paddle = env.state()[AGENT]["paddle"]
            d = np.linalg.norm(env.ball.pos - paddle, axis=1)
            closer = running & ~hit & (d < best)
            best[closer], state_in[closer] = d[closer], before[closer]
            a = controller.act(obs[AGENT], torch.as_tensor(played[skill]), torch.as_tensor(tgt, dtype=torch.float32))
            res = env.step(a)
            obs = res.obs
            ev = res.events
            now = running & ~hit & (ev["paddle"].numpy() == AGENT)
            state_in[now] = before[now]
            state_out[now] = np.concatenate([env.ball.vel[now], env.ball.spin[now]], 1)
            hit |= now
            net |= running & ev["net_touch"].numpy()
            ok = running & (ref.striker == AGENT) & (ref.phase == BOUNCED)
            landing[ok] = ev["table_pos"].numpy()[ok, :2]
            outcome[ok] = stroke_model.SUCCESS
            finished = ok | (running & res.done.numpy())
            outcome[finished & ~ok] = _failure(hit, net)[finished & ~ok]
            running &= ~finished
        outcome[running] = _failure(hit, net)[running]
        v_out, w_out = state_out[:, :3], state_out[:, 3:]
        cols["pos"].append(state_in[:, :3])
        cols["vel"].append(state_in[:, 3:6])
        cols["spin"].append(state_in[:, 6:])
        cols["skill"].append(skill)
        cols["target"].append(tgt)
        cols["outcome"].append(outcome)
        cols["landing"].append(landing)
        cols["speed"].append(np.linalg.norm(v_out[:, :2], axis=1))
        cols["topspin"].append(stroke_model.topspin_of(np.nan_to_num(v_out), np.nan_to_num(w_out)))
    table = {k: np.concatenate(v)[:n] for k, v in cols.items()}
    table["topspin"][table["outcome"] != stroke_model.SUCCESS] = np.nan
    table["speed"][table["outcome"] != stroke_model.SUCCESS] = np.nan
    log.info("physics stroke rollouts: %d strokes, success %.3f, miss %.3f", n,
             np.mean(table["outcome"] == stroke_model.SUCCESS), np.mean(table["outcome"] == stroke_model.MISS))
    return table
