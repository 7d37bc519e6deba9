"""The vectorised table tennis environment: N worlds, two players, torch in and out.

Clock: MuJoCo steps the humanoids at TIMESTEP = 1/120 s (world.scene). One
``step`` is one control step of ``physics_steps`` physics steps (4 = 30 Hz, the
imitation policies' rate; 8 = 15 Hz for ball control and mixer policies, or
call step twice). In every physics step the analytic ball (world.ball)
is advanced alongside, against each player's blade pose at the start and end of
that physics step, read from the world's ``paddle`` site; the referee applies
the step's events. The MuJoCo ball is a mocap body that mirrors the ball.

Backends (EnvConfig.backend): "cpu" steps the worlds with mujoco.batch.Batch on
its thread pool: one rollout() of the control step's physics steps, recording
the blade site poses MuJoCo computes before each of them, then one
forward(VEL) so that positions and velocities are current. The rollout is at
least as fast as one step(nstep=1) call per physics step, and faster than a
persistent batch (one MjData per world, current after every step), which is less
cache friendly; bench/bench_sim.py measures the whole environment (figures in
docs/results/). Note that rollout() stops a world whose MuJoCo warning counters
rise (a diverging simulation) rather than letting MuJoCo reset it. The ball is
then stepped through the physics steps with the blade poses at their
boundaries. "warp" steps the same worlds with MuJoCo Warp (world.warp_backend,
imported only then; ``pip install -e .[gpu]``) on ``warp_device`` ("cuda:0", or "cpu"
where Warp runs its kernels on the CPU, which is how the tests check it on machines
without a GPU); a world whose state turns non-finite is stopped like a diverging one.

Players: index 0 is the agent (x < 0, prefix agent_), 1 the opponent (x > 0,
prefix opp_). Each has its own action (N, 31) PD targets in JOINT_NAMES order
(clipped to the joint ranges) and its own observation (see Observation).

Rallies do not reset themselves: ``step`` reports ``done`` (point decided,
``max_time`` reached, or the world stopped by MuJoCo) and the trainer calls
``reset(ids)``.
"""
from __future__ import annotations

import dataclasses
import logging
import time
from collections import defaultdict

import mujoco
import mujoco.batch
import numpy as np
import torch

from world import humanoid, scene
from world import ball
from world import launch, obs
from world.referee import AGENT, OPP, Referee

PLAYERS = (scene.AGENT_PREFIX, scene.OPP_PREFIX)
log = logging.getLogger("world.env")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    num_envs: int = 16
    backend: str = "cpu"          # "cpu" (mujoco.batch) or "warp" (MuJoCo Warp)
    warp_device: str | None = None  # Warp device for backend "warp": None = Warp's default (a GPU if any)
    opponent: bool = True         # a second humanoid in every world
    # every constant of the ball model: the config's ``env: ball:`` section
    # (``ball: {aero: false}`` = the paper's ball, no drag or Magnus;
    # ``ball: {params_file: FILE}`` = constants fitted by python -m world.calibrate)
    ball: ball.BallParams = dataclasses.field(default_factory=ball.BallParams)
    physics_steps: int = 4        # per control step: 4 = 30 Hz
    nthread: int = 0              # mujoco.batch threads, 0 = all CPUs
    seed: int = 0
    max_time: float = 3.0         # s per rally before done (no winner)
    pose_noise: float = 0.0       # rad, uniform noise on the reset pose
    launch_pool: int = 512        # launches drawn once (aiming them costs rollouts), reused at random
    torch_device: str = "cpu"
    torch_dtype: torch.dtype = dataclasses.field(default=torch.float32, metadata={"config": False})   # runtime only


@dataclasses.dataclass
class Observation:
    """One player's observation, batch first (torch).

    s (N, 226), b (N, 9), y (N, 3) in the player's local frame; o (N, 18) in the
    table frame, half-turned for the opponent so every player sees itself at
    x < 0 (world.obs documents each layout)."""
    s: torch.Tensor
    b: torch.Tensor
    y: torch.Tensor
    o: torch.Tensor


@dataclasses.dataclass
class StepResult:
    obs: list              # [Observation] per player
    events: dict           # per-control-step event tensors (see _EventSum)
    winner: torch.Tensor   # (N,) int, -1 while the point is open
    done: torch.Tensor     # (N,) bool: point decided or rally timed out
    new_done: torch.Tensor  # (N,) bool: done happened in this step


class TableTennisEnv:
    def __init__(self, cfg: EnvConfig = EnvConfig()):
        if cfg.backend not in ("cpu", "warp"):
            raise ValueError(f"unknown backend {cfg.backend!r} (cpu, warp)")
        self.cfg = cfg
        n = self.n = cfg.num_envs
        self.model = scene.build_model(opponent=cfg.opponent, ball_mocap=True)
        self.dt = self.model.opt.timestep
        self.control_dt = self.dt * cfg.physics_steps
        self.rng = np.random.default_rng(cfg.seed)
        self.players = [humanoid.HumanoidIndex.from_model(self.model, p)
                        for p in PLAYERS[:2 if cfg.opponent else 1]]
        if cfg.backend == "warp":
            from world.warp_backend import WarpBatch

            self.batch = WarpBatch(self.model, n, device=cfg.warp_device)
        else:
            self.batch = mujoco.batch.Batch(self.model, nsim=n, nthread=cfg.nthread)
        b = self.batch
        self._qpos, self._qvel, self._ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self._mocap, self._time = b.bind("mocap_pos"), b.bind("time")
        self.stalled = np.zeros(n, bool)    # worlds the rollout stopped, until reset
        self._xpos, self._xmat = b.bind("xpos"), b.bind("xmat")
        self._cvel, self._com = b.bind("cvel"), b.bind("subtree_com")
        self._site_pos, self._site_mat = b.bind("site_xpos"), b.bind("site_xmat")
        ns, K = self.model.nsite, cfg.physics_steps
        self._rec = {"site_xpos": np.empty((n, K, ns, 3)), "site_xmat": np.empty((n, K, ns, 9))}
        self._ball_mocap = int(self.model.body_mocapid[self.model.body(scene.BALL_BODY).id])
        self.ball = ball.BallSim(n, cfg.ball)
        self.referee = Referee(n)
        # where each player stands at a reset, from its start (AGENT_START / OPP_START): m towards
        # the table and to its own left (set_start_offset; a player may choose its ready place)
        self.start_offsets = np.zeros((len(self.players), 2))
        self.targets = np.zeros((n, len(self.players), 2))   # landing targets (x, y) per player
        self.targets[:, AGENT] = (0.7, 0.0)
        if cfg.opponent:
            self.targets[:, OPP] = (-0.7, 0.0)
        self.timing = defaultdict(float)   # s spent in step() by part (bench/bench_sim.py)
        self.launcher = launch.LaunchDistribution()
        self._pool = self.launcher.sample(self.rng, cfg.launch_pool, self.ball.params)
        self.reset()

    # ------------------------------------------------------------------
    def reset(self, ids=None, ball_state=None, striker: int = OPP) -> list:
        """Reset worlds ``ids`` (default all): players in DEFAULT_POSE (plus
        cfg.pose_noise), the ball from ``ball_state`` = (pos, vel, spin) arrays
        (len(ids), 3) or drawn from the launch distribution, the referee's rally
        started as sent by ``striker``. Returns every world's observations."""
        ids = np.arange(self.n) if ids is None else np.asarray(ids, dtype=int).reshape(-1)
        if ids.size == 0:
            return self.observe()
        b = self.batch
        b.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)
        for p in self.players:
            pose = np.broadcast_to(humanoid.DEFAULT_POSE, (ids.size, humanoid.NUM_JOINTS)).copy()
            if self.cfg.pose_noise:
                pose += self.rng.uniform(-self.cfg.pose_noise, self.cfg.pose_noise, pose.shape)
                pose = np.clip(pose, humanoid.JOINT_RANGES[:, 0], humanoid.JOINT_RANGES[:, 1])
            self._qpos[np.ix_(ids, p.qpos_adr)] = pose
            self._ctrl[np.ix_(ids, p.actuator_ids)] = pose
        for player, (forward, left) in enumerate(self.start_offsets):
            a = self.players[player].root_qpos_adr
            if (forward or left) and a >= 0:    # the agent faces +x, the opponent -x
                facing = 1.0 if player == AGENT else -1.0
                self._qpos[ids, a] += facing * forward
                self._qpos[ids, a + 1] += facing * left
        if ball_state is None:   # a launch from the pool
            pick = self.rng.integers(0, len(self._pool[0]), ids.size)
            ball_state = tuple(a[pick] for a in self._pool)
        pos, vel, spin = (np.asarray(a, float).reshape(ids.size, 3) for a in ball_state)
        self.ball.set(pos, vel, spin, ids)
        self._mocap[ids, self._ball_mocap] = pos
        self.referee.start(ids, striker=striker)
        self.stalled[ids] = False
        b.forward(ids, stage=mujoco.mjtStage.mjSTAGE_VEL)
        return self.observe()

    def set_player_state(self, ids, player: int, root_pos, root_quat, root_lin_vel, root_ang_vel,
                         dof_pos, dof_vel) -> None:
        """Put one player of worlds ``ids`` into a given state (e.g. a reference frame).

        Arrays are (len(ids), ...) in the world frame: root position, quaternion wxyz,
        linear and angular velocity, then joint angles and velocities (JOINT_NAMES
        order); the PD targets are set to the joint angles. MuJoCo's free joint keeps
        its angular velocity in the body frame, so it is rotated into that here."""
        ids = np.asarray(ids, dtype=int).reshape(-1)
        p = self.players[player]
        if p.root_qpos_adr < 0:
            raise ValueError("set_player_state needs a free root (the scene was built with fixed_root)")
        a, d = p.root_qpos_adr, p.root_dof_adr
        quat = np.asarray(root_quat, float).reshape(ids.size, 4)
        rot = np.empty((ids.size, 9))
        for k, q in enumerate(quat):
            mujoco.mju_quat2Mat(rot[k], q / np.linalg.norm(q))
        ang_body = np.einsum("nji,nj->ni", rot.reshape(-1, 3, 3), np.asarray(root_ang_vel, float).reshape(ids.size, 3))
        self._qpos[ids, a:a + 3] = np.asarray(root_pos, float).reshape(ids.size, 3)
        self._qpos[ids, a + 3:a + 7] = quat
        self._qvel[ids, d:d + 3] = np.asarray(root_lin_vel, float).reshape(ids.size, 3)
        self._qvel[ids, d + 3:d + 6] = ang_body
        self._qpos[np.ix_(ids, p.qpos_adr)] = dof_pos
        self._qvel[np.ix_(ids, p.dof_adr)] = dof_vel
        self._ctrl[np.ix_(ids, p.actuator_ids)] = dof_pos
        self.batch.forward(ids, stage=mujoco.mjtStage.mjSTAGE_VEL)

    def set_start_offset(self, player: int, forward: float, left: float) -> None:
        """Where ``player`` stands from the next reset on: ``forward`` m towards the table
        and ``left`` m to its own left of its start (the scene's AGENT_START / OPP_START)."""
        self.start_offsets[player] = (float(forward), float(left))

    def set_targets(self, player: int, xy) -> None:
        """Landing targets (N, 2) (table frame) that player's y is measured to."""
        self.targets[:, player] = xy.cpu().numpy() if torch.is_tensor(xy) else np.asarray(xy)

    # ------------------------------------------------------------------
    def _paddle_pose(self, p):
        sid = p.paddle_site_id
        return self._site_pos[:, sid].copy(), self._site_mat[:, sid].reshape(self.n, 3, 3).copy()

    def step(self, *actions) -> StepResult:
        """One control step. ``actions``: per player a (N, 31) tensor of PD
        targets (agent first; an opponent without one keeps its last targets)."""
        clock, tm = time.perf_counter, self.timing
        t0 = clock()
        if len(actions) > len(self.players):
            raise ValueError(f"{len(actions)} actions for {len(self.players)} players")
        for p, a in zip(self.players, actions):
            a = torch.as_tensor(a).detach().to("cpu", torch.float64).numpy()
            if a.shape != (self.n, humanoid.NUM_JOINTS):
                raise ValueError(f"action shape {a.shape}, expected {(self.n, humanoid.NUM_JOINTS)}")
            lo, hi = humanoid.JOINT_RANGES[:, 0], humanoid.JOINT_RANGES[:, 1]
            self._ctrl[:, p.actuator_ids] = np.clip(a, lo, hi)
        was_done = self.referee.done | (self.ball.time >= self.cfg.max_time) | self.stalled
        # Physics: one rollout of the physics steps records the blade poses
        # before each of them (MuJoCo's derived fields lag the state by a step),
        # then one forward(VEL) makes every pose and velocity current.
        t1 = clock()
        K = self.cfg.physics_steps
        before = self._time.copy()
        rec = self.batch.rollout(K, record=("site_xpos", "site_xmat"), out=self._rec)
        self.batch.forward(stage=mujoco.mjtStage.mjSTAGE_VEL)
        if self.cfg.backend == "warp":
            stalled = self.batch.diverged()
        else:
            stalled = np.abs(self._time - before - K * self.dt) > 1e-9
        if stalled.any():   # rollout stopped a diverging world: end its rally, say so
            log.warning("worlds %s stopped (MuJoCo warnings); their rallies end", np.flatnonzero(stalled))
            self.stalled |= stalled
        poses = [[(rec["site_xpos"][:, k, p.paddle_site_id],
                   rec["site_xmat"][:, k, p.paddle_site_id].reshape(self.n, 3, 3)) for p in self.players]
                 for k in range(K)]
        poses.append([self._paddle_pose(p) for p in self.players])
        t2 = clock()
        tm["physics"] += t2 - t1
        self.last_paddle_poses = poses   # [physics step boundary][player] (pos, mat)
        acc = _EventSum(self.n)
        for k in range(self.cfg.physics_steps):
            ev = self.ball.step(self.dt, [(c0, R0, c1, R1)
                                          for (c0, R0), (c1, R1) in zip(poses[k], poses[k + 1])])
            t3 = clock()
            self.referee.update(ev)
            acc.add(ev)
            tm["ball"] += t3 - t2
            t2 = clock()
            tm["events"] += t2 - t3
        self._mocap[:, self._ball_mocap] = self.ball.pos
        done = self.referee.done | (self.ball.time >= self.cfg.max_time) | self.stalled
        t = self._t
        t4 = clock()
        observation = self.observe()
        t5 = clock()
        res = StepResult(observation, acc.tensors(t), t(self.referee.winner, torch.long),
                         t(done, torch.bool), t(done & ~was_done, torch.bool))
        tm["obs"] += t5 - t4
        tm["events"] += clock() - t5
        tm["total"] += clock() - t0
        tm["steps"] += 1
        return res

    def _t(self, a, dtype=None):
        dtype = dtype or self.cfg.torch_dtype
        if dtype.is_floating_point:   # numpy's float64 -> float32 copy is the fast one
            a = np.ascontiguousarray(a, dtype=np.float32 if dtype == torch.float32 else np.float64)
        return torch.from_numpy(np.ascontiguousarray(a)).to(self.cfg.torch_device, dtype)

    # ------------------------------------------------------------------
    def joint_pos(self, player: int = 0) -> np.ndarray:
        """(N, 31) joint angles of one player, JOINT_NAMES order."""
        return self._qpos[:, self.players[player].qpos_adr].copy()

    def player_state(self, player: int = 0):
        """(root qpos (N, 7): position, quaternion wxyz; root qvel (N, 6): linear
        (world), angular (local); joint angles (N, 31); joint velocities (N, 31))
        of one player: what a controller that predicts its own body starts from."""
        p = self.players[player]
        a, d = p.root_qpos_adr, p.root_dof_adr
        return (self._qpos[:, a:a + 7].copy(), self._qvel[:, d:d + 6].copy(),
                self._qpos[:, p.qpos_adr].copy(), self._qvel[:, p.dof_adr].copy())

    def state(self):
        """Per player world data (numpy): body pos (N,15,3), mat (N,15,3,3),
        lin vel, ang vel (N,15,3), paddle pos (N,3)."""
        out = []
        for p in self.players:
            pos = self._xpos[:, p.body_ids]
            mat = self._xmat[:, p.body_ids].reshape(self.n, -1, 3, 3)
            lin, ang = obs.body_velocities(self._cvel[:, p.body_ids], pos, self._com[:, p.root_body_id])
            out.append(dict(pos=pos, mat=mat, lin=lin, ang=ang,
                            paddle=self._site_pos[:, p.paddle_site_id]))
        return out

    def observe(self) -> list:
        """[Observation] per player, for the current state."""
        st = self.state()
        bp, bv = self.ball.pos, self.ball.vel
        res = []
        for i, me in enumerate(st):
            other = st[1 - i] if len(st) > 1 else me
            root, rmat = me["pos"][:, 0], me["mat"][:, 0]
            s = obs.skill_state(me["pos"], me["mat"], me["lin"], me["ang"])
            bb = obs.ball_state(bp, bv, root, rmat, me["paddle"])
            y = obs.target_state(bp, self.targets[:, i], rmat)
            o = obs.strategy_obs(root, me["paddle"], other["pos"][:, 0], other["paddle"], bp, bv,
                                 mirror=(i == OPP))
            res.append(Observation(*(self._t(a) for a in (s, bb, y, o))))
        return res

    def get_data(self, i: int) -> mujoco.MjData:
        """World i as an MjData (with the ball mirrored), e.g. to render it."""
        d = self.batch.get_data(i)
        mujoco.mj_forward(self.model, d)
        return d


class _EventSum:
    """Events of the physics steps of one control step, merged."""

    def __init__(self, n):
        self.table = np.zeros(n, int)
        self.table_side = np.zeros(n, int)
        self.table_pos = np.full((n, 3), np.nan)
        self.net_touch = np.zeros(n, bool)
        self.net_cross = np.zeros(n, int)
        self.paddle = np.full(n, -1)
        self.paddle_pos = np.full((n, 3), np.nan)
        self.floor = np.zeros(n, bool)
        self.out = np.zeros(n, bool)

    def add(self, ev):
        first = (ev.table > 0) & (self.table == 0)
        self.table_side[first], self.table_pos[first] = ev.table_side[first], ev.table_pos[first]
        self.table += ev.table
        self.net_touch |= ev.net_touch
        self.net_cross = np.where(self.net_cross == 0, ev.net_cross, self.net_cross)
        first = (ev.paddle >= 0) & (self.paddle < 0)
        self.paddle[first], self.paddle_pos[first] = ev.paddle[first], ev.paddle_pos[first]
        self.floor |= ev.floor
        self.out |= ev.out

    def tensors(self, t):
        return {"table": t(self.table, torch.long), "table_side": t(self.table_side, torch.long),
                "table_pos": t(self.table_pos), "net_touch": t(self.net_touch, torch.bool),
                "net_cross": t(self.net_cross, torch.long), "paddle": t(self.paddle, torch.long),
                "paddle_pos": t(self.paddle_pos), "floor": t(self.floor, torch.bool),
                "out": t(self.out, torch.bool)}
