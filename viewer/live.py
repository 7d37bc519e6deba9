"""Live play: a person's paddle against the agent, in the world's own physics.

The world is world.env.TableTennisEnv with one world and the agent humanoid only
(120 Hz MuJoCo physics, the analytic ball of world.ball, the referee of
world.referee), stepped at its 30 Hz control rate. The person has no body: their
paddle is a free blade that follows the pointer on a vertical plane behind the x > 0
end line, and enters the world's ball model as player 1's paddle (OPP), so a
return is the same swept blade impact the agent's paddle gets, and the referee
scores it the same way. Within a control step the blade moves linearly from its
last pose to the pointer's, so its velocity is the pointer's motion.

The agent acts with a train-skills checkpoint folder's SkillController when one
is given (a stroke of the side the ball comes to, a drive where one was trained, aimed
at the middle of the person's half: a fixed rule, not the trained strategy), with the
planned strokes of training.skills.interception when ``agent="interception"`` (the
same rule picks the skill), and otherwise holds the untrained default pose. With a
``strategy`` (``load_strategy(run)``: a training.strategy.train run's last competition
iteration) the strategy chooses each stroke instead: skill and landing point, once per
incoming ball, from the agent's observation o, as in a physics match.
Serves are feeds from the launch distribution of world.launch: the agent's half-turned
toward the person, or the person's toward the agent; the server alternates every
two points.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from data_schemas import rally_recording
from data_schemas.skills import SKILL_REGISTRY
from world import humanoid, launch
from world.env import EnvConfig, TableTennisEnv
from world.referee import AGENT, OPP, REASONS
from viewer import world_view

log = logging.getLogger("viewer.live")

# The person's paddle plane and reach (table frame, m); the end line is at x = 1.37.
PLANE_X = 1.75
REACH_Y = 0.95                  # pointer u = +-1 -> y = -+REACH_Y (seen from behind the end)
REACH_Z = (-0.05, 0.75)         # pointer v = -1 .. +1
SWING_REACH = 0.35              # a swing pushes the blade this far towards the net
SWING_SPEED = 1.0               # m/s forwards while swinging (faster sends most returns long)
RETURN_SPEED = 1.5              # m/s back to the plane
TILT = 0.0                      # blade face tilt up from vertical, rad (0 returned best in a scripted sweep)
RALLY_SECONDS = 8.0             # a rally the referee has not decided ends here
FEED_POOL = 24                  # serves drawn at start (each is aimed with a few rollouts)
MAX_FRAMES = 30 * 600           # a recording keeps the last 10 minutes


def load_strategy(run_dir: Path, opponent: str = "random"):
    """The last competition iteration of a training.strategy.train run (trained
    against ``opponent``), as the agent's stroke chooser."""
    from training.strategy import config as strategy_config
    from training.strategy.train import load_policy, read_run

    info = read_run(run_dir)
    cfg = strategy_config.from_mapping(info["config"], str(Path(run_dir) / "run.json"))
    key = f"competition_vs_{opponent}_iter{cfg.iterate.iterations}"
    if key not in info["checkpoints"]:
        raise ValueError(f"{run_dir}/run.json: no checkpoint {key}")
    return load_policy(Path(run_dir) / info["checkpoints"][key], cfg)


def paddle_rotation(tilt: float = TILT) -> np.ndarray:
    """Blade frame of the person's paddle: column 2 (forehand normal) towards -x, tilted up."""
    normal = np.array([-math.cos(tilt), 0.0, math.sin(tilt)])
    up = np.array([math.sin(tilt), 0.0, math.cos(tilt)])
    return np.stack([np.cross(up, normal), up, normal], 1)


def pointer_to_paddle(u: float, v: float, push: float = 0.0) -> np.ndarray:
    """Blade centre for a pointer at (u, v) in [-1, 1]^2 (right, up as the person sees it)."""
    u, v = float(np.clip(u, -1, 1)), float(np.clip(v, -1, 1))
    z = REACH_Z[0] + (v + 1) / 2 * (REACH_Z[1] - REACH_Z[0])
    return np.array([PLANE_X - push, -u * REACH_Y, z])


@dataclass
class PersonPaddle:
    """The person's blade: pointer target, swing and the pose per physics step."""
    rotation: np.ndarray = field(default_factory=paddle_rotation)
    pointer: tuple = (0.0, 0.0)
    swinging: bool = False
    push: float = 0.0
    pos: np.ndarray = field(default_factory=lambda: pointer_to_paddle(0.0, 0.0))
    seq: int = 0                  # last pointer message applied (the page's latency probe)

    def target(self, control_dt: float) -> np.ndarray:
        """Advance the swing by one control step; the blade centre the step ends at."""
        if self.swinging:
            self.push = min(SWING_REACH, self.push + SWING_SPEED * control_dt)
        else:
            self.push = max(0.0, self.push - RETURN_SPEED * control_dt)
        return pointer_to_paddle(*self.pointer, self.push)


class _BallWithPerson:
    """world.ball.BallSim as the env sees it, with the person's blade as player 1's
    paddle in every physics step (the env itself passes only its humanoids')."""

    def __init__(self, inner, paddle: PersonPaddle, segments: list):
        self.inner, self.paddle, self.segments = inner, paddle, segments

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def step(self, dt, paddles=()):
        # the blade's path in this physics step; held still if the session gave none
        c0, c1 = self.segments.pop(0) if self.segments else (self.paddle.pos, self.paddle.pos)
        rot = self.paddle.rotation[None]
        return self.inner.step(dt, [paddles[0], (c0[None], rot, c1[None], rot)])


class LiveSession:
    """One rally table: the agent against the person's paddle, stepped by ``step``."""

    def __init__(self, skills: Path | None = None, seed: int = 0, physics_steps: int = 4, agent: str = "still",
                 strategy=None):
        self.env = TableTennisEnv(EnvConfig(num_envs=1, opponent=False, nthread=1, seed=seed,
                                            physics_steps=physics_steps, launch_pool=1,
                                            max_time=RALLY_SECONDS))
        self.rng = np.random.default_rng(seed)
        self.paddle = PersonPaddle()
        self.segments: list = []
        self.env.ball = _BallWithPerson(self.env.ball, self.paddle, self.segments)
        self.feeds = launch.LaunchDistribution().sample(self.rng, FEED_POOL, self.env.ball.params)
        self.controller, self.controller_name = None, "default pose"
        if skills is not None:
            from training.skills.controllers import SkillController
            self.controller = SkillController.load(skills, mode="ours", seed=seed)
            self.controller_name = str(skills)
        elif agent == "interception":
            from training.skills.interception.background import BackgroundPlanningController
            # a plan costs several 33 ms steps: it is made in a worker process while the
            # world goes on (one per ball and a few more as the pelvis sways)
            self.controller = BackgroundPlanningController(replan_every=12).bind(self.env)
            self.controller_name = "interception (planned strokes)"
        elif agent != "still":
            raise ValueError(f"unknown agent {agent!r} (interception, still, or a skills folder)")
        self.hold = torch.tensor(humanoid.DEFAULT_POSE, dtype=torch.float32)[None]
        # a strategy (act(o, rng) -> c = skill one-hot, landing point) chooses each stroke
        self.strategy = strategy
        self.command = None             # (skill index, own-frame target) for the incoming ball
        self.incoming = False
        self.score = [0, 0]
        self.points: list[dict] = []
        self.in_play = False
        self.message = "press Enter to serve"
        self.obs = self.env.observe()
        self.time = 0.0
        self.frames: list[dict] = []
        self.step_seconds: list[float] = []

    # ------------------------------------------------------------------ input
    def set_pointer(self, u: float, v: float, seq: int = 0) -> np.ndarray:
        """The person moved the pointer; returns the blade centre it will go to."""
        self.paddle.pointer = (float(u), float(v))
        self.paddle.seq = int(seq)
        return pointer_to_paddle(u, v, self.paddle.push)

    def set_swing(self, on: bool) -> None:
        self.paddle.swinging = bool(on)

    @property
    def server(self) -> int:
        """Who serves the next point: two serves each, the agent first."""
        return AGENT if (sum(self.score) // 2) % 2 == 0 else OPP

    def serve(self) -> None:
        """Start a point: a feed from the server's side towards the other."""
        pos, vel, spin = (a[self.rng.integers(FEED_POOL)][None] for a in self.feeds)
        if self.server == AGENT:   # the pool flies towards x < 0: half-turn it
            pos, vel, spin = launch.mirror(pos), launch.mirror(vel), launch.mirror(spin)
        self.env.reset(ball_state=(pos, vel, spin), striker=self.server)
        if self.controller is not None:
            self.controller.reset([0])
        self.obs = self.env.observe()
        self.in_play = True
        self.message = f"{'agent' if self.server == AGENT else 'you'} served"

    def restart(self) -> None:
        """A new game: score to zero, the recording cleared."""
        self.score, self.points, self.frames = [0, 0], [], []
        self.in_play = False
        self.env.reset(ball_state=(np.array([[0.0, 0.0, -5.0]]), np.zeros((1, 3)), np.zeros((1, 3))))
        self.obs = self.env.observe()
        self.message = "press Enter to serve"

    # ------------------------------------------------------------------ stepping
    def _agent_action(self) -> torch.Tensor:
        if self.controller is None:
            return self.hold
        registry, names = getattr(self.controller, "registry", SKILL_REGISTRY), self.controller.skills
        incoming = float(self.env.ball.vel[0, 0]) < 0
        if self.strategy is not None:
            if incoming and not self.incoming:   # a new ball comes: the strategy decides once
                from training.strategy.match import clip_target
                c = np.asarray(self.strategy.act(self.obs[0].o.double().numpy(), self.rng), float)[0]
                skill = registry.get(int(np.argmax(c[:len(registry)]))).name
                if skill not in names:             # a skill the controllers lack: the same side's first
                    skill = next((s for s in names if registry.side(s) == registry.side(skill)), names[0])
                target = clip_target(c[None, len(registry):])[0]    # onto the far half, as matches do
                self.command = (registry.index_of(skill), target)
            self.incoming = incoming
            if self.command is not None:
                index, target = self.command
                return self.controller.act(self.obs[0], torch.tensor([index]),
                                           torch.as_tensor(np.asarray(target, np.float32)[None]))
        # the agent faces +x, so its right (forehand) side is y < 0; a drive where there is one
        side = "forehand" if float(self.env.ball.pos[0, 1]) < 0 else "backhand"
        fits = [s for s in names if registry.side(s) == side] or list(names)
        skill = next((s for s in fits if registry.style(s) == "drive"), fits[0])
        index = registry.index_of(skill)
        target = torch.tensor([[0.7, 0.0]], dtype=torch.float32)
        return self.controller.act(self.obs[0], torch.tensor([index]), target)

    def step(self) -> dict:
        """One control step (physics_steps physics steps); returns the frame."""
        started = time.perf_counter()
        env = self.env
        start = self.paddle.pos
        end = self.paddle.target(env.control_dt)
        k = env.cfg.physics_steps
        self.segments[:] = [(start + (end - start) * i / k, start + (end - start) * (i + 1) / k) for i in range(k)]
        result = env.step(self._agent_action())
        self.paddle.pos = end
        self.obs = result.obs
        self.time += env.control_dt
        if self.in_play and bool(result.done[0]):
            self.in_play = False
            winner = int(result.winner[0])
            if winner >= 0:
                self.score[winner] += 1
                reason = REASONS[int(env.referee.reason[0])]
                self.points.append({"frame": len(self.frames), "winner": winner, "reason": reason})
                self.message = f"point {'agent' if winner == AGENT else 'you'} ({reason}); Enter serves"
            else:
                self.message = "rally over (time); Enter serves"
        frame = self._frame()
        self.frames.append(frame)
        if len(self.frames) > MAX_FRAMES:
            drop = len(self.frames) - MAX_FRAMES
            del self.frames[:drop]
            self.points = [dict(p, frame=p["frame"] - drop) for p in self.points if p["frame"] >= drop]
        self.step_seconds.append(time.perf_counter() - started)
        return frame

    def _frame(self) -> dict:
        agent = self.env.players[AGENT]
        qpos = self.env._qpos[0]
        a = agent.root_qpos_adr
        return {"t": self.time, "root_pos": qpos[a:a + 3].copy(), "root_quat": qpos[a + 3:a + 7].copy(),
                "dof_pos": qpos[agent.qpos_adr].copy(), "ball": self.env.ball.pos[0].copy(),
                "ball_vel": self.env.ball.vel[0].copy(),
                "paddle": self.paddle.pos.copy(), "score": tuple(self.score),
                "returns": int(self.env.referee.returns[0]), "seq": self.paddle.seq}

    def close(self) -> None:
        """Stop the agent's planning worker, if it has one."""
        if hasattr(self.controller, "close"):
            self.controller.close()

    # ------------------------------------------------------------------ recording
    def save(self, path: Path, inputs=()) -> Path:
        """The frames since the last restart as a rally_recording artifact."""
        if not self.frames:
            raise ValueError("nothing to save: no frame was played yet")
        frames = self.frames
        quat = world_view.quat_of(self.paddle.rotation)
        arrays = {"time": np.array([f["t"] for f in frames]),
                  "agent_root_pos": np.array([f["root_pos"] for f in frames]),
                  "agent_root_quat": np.array([f["root_quat"] for f in frames]),
                  "agent_dof_pos": np.array([f["dof_pos"] for f in frames]),
                  "ball_pos": np.array([f["ball"] for f in frames]),
                  "score": np.array([f["score"] for f in frames], dtype=np.int64),
                  "paddle_pos": np.array([f["paddle"] for f in frames]),
                  "paddle_quat": np.tile(quat, (len(frames), 1))}
        # a point decided at frame f is in the score from frame f on: those at frame 0
        # (possible only after old frames were dropped) are already in the first score
        points = [p for p in self.points if 1 <= p["frame"] < len(frames)]
        meta = {"fps": 1.0 / self.env.control_dt, "n_frames": len(frames), "source": "live",
                "agent": {"controller": self.controller_name}, "opponent": "person", "points": points}
        return rally_recording.save(path, meta, arrays, inputs)
