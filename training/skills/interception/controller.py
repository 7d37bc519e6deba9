"""The interception controller: plan, swing the paddle through the contact, recover.

Per world, every control step: while the ball comes towards the agent and has
not been met, plan (training.skills.interception.planner) from the world's
current ball and pelvis; the paddle's path is a straight swing through the
planned contact at the planned blade velocity (wind-up before it, follow-through
after), reached from the ready pose and left back to it; inverse kinematics
(paddle_ik) turns the path's point a little ahead in time (the PD servos lag)
into the chain's joint targets, the rest of the body holds the ready posture (or,
with a style, plays the commanded skill's reference posture: ``style``). For a
forehand or a backhand push the legs turn the pelvis on its feet towards a contact
off the skill's side (``footwork``); with ``StrokeTiming.step_reach`` set (off by default), a forehand
contact far across the body first gets a side step (``stepping``). A contact far in front
(a short ball met over the table) can get the pelvis carried forward over the planted feet
and the weight leaned in (``StrokeTiming.reach_in_from``, off by default). The player waits at
its ``ready_place`` (READY_PLACE: nearer the table than the world's start, so that short
balls are met over the table), which ``bind`` sets in the world for its next resets.

It reads the ball's state (position, velocity, spin) and the pelvis from the
environment it is bound to (``bind(env)``), as a player who sees the ball and
the opponent's stroke; everything else it does through PD targets, like any
policy in the world.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import torch

from data_schemas.skills import SKILL_REGISTRY, SKILLS
from training.skills.interception import footwork, planner, reach, stepping
from training.skills.interception.paddle_ik import CHAIN_INDEX, NORMAL_WEIGHT, PaddleIK
from training.skills.interception.style import Style
from training.skills.interception.tracking import PaddleTracker
from world import humanoid, scene
from world.referee import AGENT, BOUNCED


@dataclasses.dataclass(frozen=True)
class StrokeTiming:
    takeback: float = 0.2       # s the paddle takes to go back before the forward swing
    # m/s: the take-back's mean speed at most (inf: none; faster take-backs left the arm far
    # behind the path, docs/results/2026-12-24-players.md, "Ninth session")
    takeback_speed: float = 1.5
    windup: float = 0.55        # s of forward swing before the contact (longer: a gentler swing the PD arm follows)
    backswing: float = 0.5      # its length per (windup x blade speed); >= 1/3 keeps the cubic going forwards
    follow: float = 0.15        # s after it
    lead: float = 0.10          # s the joint targets run ahead of the path (PD lag; bench sweeps it)
    freeze: float = 0.12        # s before contact after which the plan is kept as it is
    recover: float = 0.35       # s back to the ready pose
    # centre of mass offset per m of contact beyond the preferred point, sideways
    # (0.4 tried: no gain beyond noise in bench_players, more falls; docs/results)
    lean_gain: float = 0.0
    max_lean: float = 0.10      # m (0.15 tips 1 in 3 over)
    match_velocity: float = 0.1  # s either side of the contact where the tracker matches the blade velocity too
    # planted footwork (footwork.py): the pelvis turned over the feet towards a contact
    # that lies off the skill's preferred bearing by more than the dead band
    turn_limit: float = 0.3       # rad either way (0: no footwork; 0.4 fell more)
    turn_deadband: float = 0.35   # rad
    turn_rate: float = 1.5        # rad/s into the turn
    turn_back_rate: float = 0.4   # rad/s back after the stroke, under the arm's recovery (0.75 fell more)
    turn_drop: float = 0.02       # m the pelvis sinks at the full turn (a turned straight leg is too short)
    # between strokes (and through the strokes of the styles that do not turn) the pelvis
    # turns over the feet back towards the table, as far as turn_limit, once the feet have
    # slid round by more than this (rad; inf: never). In the cases' rallies the backhand
    # drive's feet slid about 0.1 rad a stroke, up to 1.2 rad; 0.1 here cost forehand drives
    # (docs/results, "Tenth session"); at a reset the feet stand square
    face_table: float = 0.3
    # the backhand styles that turn too: pushes (far-left balls met, docs/results, "Eighth
    # session"); drives turned hit more but sent more balls out, and in the fourth session
    # fell in bench_rally's backhand exchange
    turn_backhand: tuple = ("push",)
    # side steps (stepping.py): a forehand contact planned further than step_reach left
    # of the pelvis (feet frame), with at least step_min_time s to go, gets a step of
    # step_distance to the left first; the stance is brought back after the stroke
    step_reach: float = float("inf")   # m (inf: no steps; 0.5 tried: most stepping worlds fell, docs/results)
    step_distance: float = 0.3       # m
    step_min_time: float = 0.7       # s
    step_share: float = 0.6          # where the weight ends between the trailing foot (0) and the stepping one (1)
    step_back_after: float = 0.5     # s after the contact the stance is brought back
    step_arm_waits: bool = False     # the arm holds the ready pose until the stepping foot is down
    step_hold_lean: bool = True      # the tracker holds the weight where the step put it (else the feet's middle)
    step_blend: float = 0.4          # s from the stepper's legs back to the ready legs after the step back
    # leaning in (short balls met over the table): a contact planned further than reach_in_from
    # m in front of the feet's middle gets the pelvis carried forward over the planted feet by
    # the legs, reach_in_carry per m beyond it, at most reach_in_max_carry m, lowered by
    # reach_in_drop per m carried, and the centre of mass moved forward of the feet's middle
    # by reach_in_gain per m beyond, at most reach_in_max m (the soles reach 0.13 m in front of
    # it); blended in over reach_in_ramp s from the ball's first plan, out over the recovery.
    # The planner prices the arm's reach from the carried pelvis (reach_in_priced). Off by
    # default: it returned more short balls but fewer rally balls on the development cases, and
    # no more on whole random draws; the lean without the carry, and with the hips bowing the
    # trunk forward, did not help (docs/results/2026-12-24-players.md, "Eleventh session")
    reach_in_from: float = float("inf")   # m (inf: upright; 0.6 with the values below: leaning in)
    reach_in_carry: float = 1.0
    reach_in_max_carry: float = 0.12
    reach_in_drop: float = 0.3
    reach_in_gain: float = 0.3
    reach_in_max: float = 0.06
    reach_in_ramp: float = 0.3
    reach_in_priced: bool = True


BACKSWING_RANGE = (0.1, 0.45)   # m behind the contact
TABLE_APPROACH = 0.1      # m in front of the end line over which the paddle path's floor rises
TABLE_CLEARANCE = 0.1     # m over the table top: the blade's radius and a little
MIN_WINDUP = 0.15               # s: the shortest forward swing
CONTACT_IK_ITERS = 20     # the two best starts, solved to the end
SCREEN_IK_ITERS = 4       # every start, to rank them
OFF_CHAIN = np.setdiff1d(np.arange(humanoid.NUM_JOINTS), CHAIN_INDEX)   # legs, left arm, neck
STYLE_BLEND_IN = 0.2      # s from the ready pose into a skill's style once a ball is planned
STYLE_SETTLE = 0.15       # s before the swing over which the styled paddle settles onto the swing's start
READY_NORMAL = np.array([1.0, 0.0, 0.0])    # the forehand face looks at the table
# the legs of the ready pose: feet apart, knees bent (hip, knee and ankle pitch sum to
# zero and the rolls cancel, so the feet stay flat); the balance tracker holds it
READY_STANCE = {"right_hip_x": -0.12, "left_hip_x": 0.12, "right_ankle_x": 0.12, "left_ankle_x": -0.12,
                "right_hip_y": -0.3, "left_hip_y": -0.3, "right_knee": 0.6, "left_knee": 0.6,
                "right_ankle_y": -0.3, "left_ankle_y": -0.3}


# where the player waits for a ball, from the world's start (0.63 m behind the end line):
# m towards the table, m to its left (docs/results/2026-12-24-players.md, "Seventh session")
READY_PLACE = (0.15, 0.0)


FOOT_BODIES = [humanoid.BODY_NAMES.index(f"{side}_foot") for side in footwork.SIDES]


def _feet_heading(state, ids) -> np.ndarray:
    """(len(ids), 2) the sum of both feet's forward axes in the floor plane: the heading
    the feet stand in, which a pelvis turning over them does not move."""
    return state["mat"][ids][:, FOOT_BODIES][:, :, :2, 0].sum(1)


def turn(start, end, s: float) -> np.ndarray:
    """A face normal turned from ``start`` towards ``end`` (fraction s): the straight
    blend, lifted towards up as far as the two differ, so that opposite normals (the
    forehand face's ready normal and a backhand's) never blend through zero."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    lift = s * (1 - s) * np.linalg.norm(start - end)
    return (1 - s) * start + s * end + lift * np.array([0.0, 0.0, 1.0])


def hermite(start, end, end_velocity, duration: float, t: float) -> np.ndarray:
    """Cubic from ``start`` at rest (t = 0) to ``end`` at ``end_velocity`` (t = duration)."""
    s = np.clip(t / duration, 0.0, 1.0)
    h01 = s * s * (3 - 2 * s)
    h11 = s * s * (s - 1)
    return start + h01 * (end - start) + h11 * duration * end_velocity


class InterceptionController:
    """SkillController's interface (skills, mode, reset, act) over planned strokes."""

    mode = "interception"

    def __init__(self, skills=SKILLS, timing: StrokeTiming = StrokeTiming(), ik_iters: int = 6,
                 replan_every: int = 5, predictive: bool = True, player: int = AGENT,
                 stance: dict | None = None, style: Style | None = None,
                 step_timing: stepping.StepTiming = stepping.StepTiming(), ready_place: tuple = READY_PLACE):
        self.skills = tuple(skills)
        # the skills' whole-body postures around the contact (training.skills.interception.style);
        # None: the body off the paddle chain holds the ready pose, every skill alike
        self.style = style
        if style is not None and (style.windup, style.follow) != (timing.windup, timing.follow):
            raise ValueError(f"style built for a {style.windup} + {style.follow} s stroke, the timing is "
                             f"{timing.windup} + {timing.follow} s")
        # READY_STANCE tried with the lean: no gain beyond noise in bench_players (docs/results)
        stance = {} if stance is None else stance
        self.player = player
        self.side = -1 if player == AGENT else 1     # the half of the table this player defends
        self.ready_place = tuple(float(v) for v in ready_place)
        # the body simulated ahead corrects the PD lag (training.skills.interception.tracking)
        self.tracker = PaddleTracker() if predictive else None
        self.tracker_time = (self.tracker.horizon_steps * scene.TIMESTEP) if predictive else 0.0
        self.replan_every = replan_every
        self.timing = timing
        self.step_timing = step_timing     # the side steps' (StrokeTiming.step_reach turns them on)
        self.ik_iters = ik_iters
        self.ik = PaddleIK()
        self.env = None
        start = np.array(humanoid.DEFAULT_POSE)
        for name, angle in stance.items():
            start[humanoid.JOINT_NAMES.index(name)] = angle
        ready_point = humanoid.READY_PADDLE_OFFSET + np.array([0.0, 0.0, 0.05])
        self.ready, _, _ = self.ik.solve(ready_point, READY_NORMAL, start, iters=30)
        self.ready_point = self.ik.paddle_pose(self.ready)[0]
        reach.reach_maps()      # built now (seconds, once per process), not in the first plan
        self.n = 0

    def bind(self, env) -> "InterceptionController":
        """Read the ball and this player's body from this environment (world.env.TableTennisEnv),
        and stand at ``ready_place`` from its next reset on."""
        self.env = env
        env.set_start_offset(self.player, *self.ready_place)
        self._ensure(env.n)
        return self

    def _ensure(self, n: int) -> None:
        if n == self.n:
            return
        self.n = n
        self.clock = np.zeros(n)                  # s since the current plan was made
        self.plan_time = np.full(n, np.nan)       # contact time on that clock
        self.have_plan = np.zeros(n, bool)
        self.met = np.zeros(n, bool)              # the ball was struck (or passed): recover
        self.point = np.zeros((n, 3))
        self.velocity = np.zeros((n, 3))
        self.normal = np.zeros((n, 3))
        self.face = np.ones(n)
        self.preferred_y = np.zeros(n)           # the skill's preferred contact, sideways (pelvis frame)
        self.start_point = np.tile(self.ready_point, (n, 1))   # pelvis frame, where the swing begins
        self.joints = np.tile(self.ready, (n, 1))
        self.contact_joints = np.tile(self.ready, (n, 1))   # the posture planned for the contact
        self.takeback = np.zeros(n)                # s the take-back of the current stroke lasts
        self.windup = np.full(n, self.timing.windup)   # s its forward swing lasts
        self.back_share = np.ones(n)               # how far towards the backswing point the take-back goes
        self.since_contact = np.full(n, np.inf)
        self.last_ball_vx = np.zeros(n)
        self.style_skill = np.full(n, -1)           # the skill whose style the current stroke plays
        self.style_clock = np.zeros(n)              # s since this ball's first plan: the style blends in
        self.reach_in = np.zeros(n)                 # m the contact lies beyond reach_in_from (leaning in)
        self.reach_heading = np.tile([1.0, 0.0], (n, 1))   # the feet's heading the lean goes along
        self.reach_weight = np.zeros(n)             # 0..1: how far the leaning in has come now
        self.turn = np.zeros(n)                     # rad the pelvis is turned over the feet now (footwork)
        self.turn_target = np.zeros(n)              # rad it turns towards while a stroke is planned
        # side steps: 0 none, 1 stepping out (or holding the wide stance), 2 stepping back
        self.step_state = np.zeros(n, int)
        self.step_clock = np.zeros(n)               # s since the current step began
        self.step_since = np.full(n, np.inf)        # s since the last step back ended (legs blend to ready)
        self.step_legs = np.zeros((n, len(footwork.LEG_INDEX)))   # the stepper's last leg targets
        self.steppers = [None] * n

    def reset(self, ids) -> None:
        ids = np.asarray(ids, int)
        self.have_plan[ids] = False
        self.met[ids] = False
        self.since_contact[ids] = np.inf
        self.joints[ids] = self.ready
        self.contact_joints[ids] = self.ready   # the contact IK starts from it: nothing of the last episode
        self.style_skill[ids] = -1
        self.turn[ids] = 0.0
        self.turn_target[ids] = 0.0
        self.reach_in[ids] = 0.0
        self.reach_weight[ids] = 0.0
        self.step_state[ids] = 0
        self.step_since[ids] = np.inf

    # ------------------------------------------------------------------
    def act(self, obs, skill, target_xy, deterministic: bool = True) -> torch.Tensor:
        env = self.env
        if env is None:
            raise RuntimeError("InterceptionController.act: bind(env) first (it reads the ball from the world)")
        n = env.n
        self._ensure(n)
        dt = env.control_dt
        state = env.state()[self.player]
        root_pos, root_mat = state["pos"][:, 0], state["mat"][:, 0]
        ball_pos, ball_vel, ball_spin = env.ball.pos.copy(), env.ball.vel.copy(), env.ball.spin.copy()
        skill = np.asarray(torch.as_tensor(skill).cpu().numpy(), int).reshape(-1)
        # the target comes in the player's own frame (world.obs: every player sees itself at x < 0)
        target = np.asarray(torch.as_tensor(target_xy).cpu().numpy(), float).reshape(n, 2) * -self.side
        # a new ball towards this player (a reset, or the next ball of a rally)
        towards = self.side * ball_vel[:, 0]           # > 0: coming at this player
        incoming = towards > 0
        fresh = incoming & (self.last_ball_vx <= 0)
        self.met &= ~fresh
        self.have_plan &= ~fresh
        self.last_ball_vx = towards
        self.clock += dt
        self.since_contact += dt
        self.style_clock += dt
        self.step_clock += dt
        self.step_since += dt
        time_left = self.plan_time - self.clock
        # the model is the world's own: a plan made once holds; it is redone a few times
        # (every replan_every steps) only because the pelvis sways under the swing
        due = (np.round(self.clock / dt).astype(int) % self.replan_every) == 0
        # once the ball has bounced the plan made before it holds (replanning every ball
        # there cost hits: docs/results, "Seventh session"); a ball without a plan yet
        # is planned from there
        replan = incoming & ~self.met & (~self.have_plan | (due & (time_left > self.timing.freeze)
                                                             & ~self._bounced()))
        body = env.player_state(self.player)
        ids, plan = self._plans(np.flatnonzero(replan), ball_pos, ball_vel, ball_spin, root_pos, root_mat, skill,
                                target)
        if ids.size:
            ok = ids[plan.valid]
            first = ok[~self.have_plan[ok]]
            self.clock[ok] = 0.0
            self.plan_time[ok] = plan.time[plan.valid]
            self.point[ok] = plan.point[plan.valid]
            self.velocity[ok] = plan.paddle_vel[plan.valid]
            self.normal[ok] = plan.normal[plan.valid]
            self.face[ok] = plan.face[plan.valid]
            self.preferred_y[ok] = [planner.preference(SKILLS[k]).point[1] for k in skill[ok]]
            self.have_plan[ok] = True
            self.style_skill[ok] = skill[ok]
            self.style_clock[first] = 0.0
            for i in ok:
                self.contact_joints[i] = self.contact_posture(i, root_pos[i], root_mat[i])
            self._plan_turn(ok, state, root_pos, skill, self._rest_turn(state))
            self._plan_reach_in(ok, state)
            if np.isfinite(self.timing.step_reach):
                self._plan_step(ok, state, root_pos, body_state=body)
            if first.size:   # the swing starts from where the paddle is now
                self.start_point[first] = self._to_pelvis(state["paddle"][first], root_pos[first], root_mat[first])
                # the take-back fits in the time before the forward swing (none when the plan comes late)
                # a ball that comes late gets a shorter forward swing and no take-back
                self.windup[first] = np.clip(self.plan_time[first], MIN_WINDUP, self.timing.windup)
                for i in first:
                    self._fit_takeback(i, root_pos[i], root_mat[i])
        # the ball was met or has gone past: follow through, then recover
        passed = self.have_plan & (self.clock > self.plan_time + self.timing.follow)
        hit_now = self.have_plan & ~self.met & passed
        self.met |= hit_now
        self.since_contact[hit_now] = 0.0
        self.have_plan &= ~hit_now
        # footwork: towards the planned turn while a stroke is planned; held while the arm
        # recovers (both at once tipped the player over), then back
        holding = self.have_plan | (self.since_contact < self.timing.recover)
        goal_turn = np.where(holding, self.turn_target, self._rest_turn(state))
        rate = np.where(self.have_plan, self.timing.turn_rate, self.timing.turn_back_rate) * dt
        self.turn += np.clip(goal_turn - self.turn, -rate, rate)
        # leaning in: in while a stroke is planned, out over the recovery (a next ball's plan
        # takes it on from where it is)
        leaning = self.have_plan & (self.reach_in > 0)
        self.reach_weight = np.clip(self.reach_weight + np.where(leaning, dt / max(self.timing.reach_in_ramp, 1e-9),
                                                                 -dt / max(self.timing.recover, 1e-9)), 0.0, 1.0)
        self.reach_in[~self.have_plan & (self.reach_weight == 0)] = 0.0
        out = np.empty((n, humanoid.NUM_JOINTS))
        self._step_back(body)
        for i in range(n):
            out[i] = self._targets(i, root_pos[i], root_mat[i])
            lean_in, carry = self._reach_in_now(i)
            if self.turn[i] != 0.0 or carry:
                drop = self.timing.turn_drop * abs(self.turn[i]) / max(self.timing.turn_limit, 1e-9)
                out[i, footwork.LEG_INDEX] += footwork.leg_offsets(self.turn[i], drop + self.timing.reach_in_drop * carry,
                                                                   carry)
            # the legs are the stepper's while a step is under way (its balance, not the
            # tracker's); once it has landed and the weight is over, the tracker balances
            # the wide stance the stepper's legs hold
            stepping_now = self.step_state[i] > 0 and self.step_clock[i] <= self.steppers[i].timing.duration
            lean = None
            arm_waits = (self.step_state[i] == 1 and self.timing.step_arm_waits
                         and self.steppers[i].phase(self.step_clock[i]) != "transfer")
            if arm_waits:   # the arm holds the ready pose until the stepping foot is down
                out[i] = self.ready
            if self.step_state[i] > 0:
                legs = self.steppers[i].targets(self.step_clock[i], *(part[i] for part in body), out[i])
                out[i, footwork.LEG_INDEX] = self.step_legs[i] = legs[footwork.LEG_INDEX]
                if not stepping_now and self.timing.step_hold_lean:
                    ankles = self.steppers[i].body(*(part[i] for part in body))[2]
                    lean = self.steppers[i].plan["end"] - ankles[:, :2].mean(0)
            elif self.step_since[i] < self.timing.step_blend:
                w = self.step_since[i] / self.timing.step_blend
                out[i, footwork.LEG_INDEX] = (1 - w) * self.step_legs[i] + w * out[i, footwork.LEG_INDEX]
            if self.tracker is None:
                continue
            if self.have_plan[i] and not arm_waits:
                ahead = self.tracker_time
                goal, face = self._goal(i, root_pos[i], root_mat[i], ahead)
                velocity = None
                if abs(self.clock[i] + ahead - self.plan_time[i]) < self.timing.match_velocity:
                    # the path's velocity there, by a central difference of the path
                    h = 0.5 * scene.TIMESTEP
                    velocity = root_mat[i] @ (self._goal(i, root_pos[i], root_mat[i], ahead + h)[0]
                                              - self._goal(i, root_pos[i], root_mat[i], ahead - h)[0]) / (2 * h)
                out[i], _ = self.tracker.correct(body[0][i], body[1][i], body[2][i], body[3][i], out[i],
                                                 root_pos[i] + root_mat[i] @ goal, root_mat[i] @ face, velocity,
                                                 (self._lean(i, root_pos[i], root_mat[i]) + lean_in) if lean is None
                                                 else lean,
                                                 balance=False if stepping_now else None)
            elif not stepping_now:   # between strokes: balance only
                out[i], _ = self.tracker.correct(body[0][i], body[1][i], body[2][i], body[3][i], out[i],
                                                 lean=lean_in if lean is None else lean)
        return torch.as_tensor(out, dtype=torch.float32)

    def _plans(self, ids, ball_pos, ball_vel, ball_spin, root_pos, root_mat, skill, target):
        """(ids, planner.Interception) of the worlds ``ids`` that want a plan now: here
        planned at once; a subclass may hand back plans made earlier (their contact
        times counted from now)."""
        if ids.size == 0:
            return ids, None
        names = [SKILLS[k] for k in skill[ids]]
        return ids, planner.plan(ball_pos[ids], ball_vel[ids], ball_spin[ids], root_pos[ids], root_mat[ids], names,
                                 target[ids], self.env.ball.params, side=self.side, bounced=self._bounced()[ids],
                                 reach_in=self._reach_in_plan())

    def _reach_in_plan(self):
        """The leaning in the planner prices the arm's reach with: (from, carry per m, most),
        or None where it is off or not priced (reach_in_priced)."""
        timing = self.timing
        if not (np.isfinite(timing.reach_in_from) and timing.reach_in_priced and timing.reach_in_max_carry > 0):
            return None
        return timing.reach_in_from, timing.reach_in_carry, timing.reach_in_max_carry

    def _bounced(self) -> np.ndarray:
        """(N,) the ball coming at this player has already bounced on its half (as the
        player sees it; read from the world's referee)."""
        ref = self.env.referee
        return (ref.phase == BOUNCED) & (ref.striker != self.player)

    # ------------------------------------------------------------------
    def _rest_turn(self, state) -> np.ndarray:
        """(N,) the turn over the feet that faces the pelvis to the table (the opponent's
        end) again, at most turn_limit either way; 0 while the feet stand within
        ``face_table`` of square to it."""
        heading = _feet_heading(state, np.arange(self.n))
        square = 0.0 if self.side < 0 else np.pi
        off = np.angle(np.exp(1j * (square - np.arctan2(heading[:, 1], heading[:, 0]))))
        limit = self.timing.turn_limit
        return np.where(np.abs(off) > self.timing.face_table, np.clip(off, -limit, limit), 0.0)

    def _plan_turn(self, ids, state, root_pos, skill, rest=None) -> None:
        """The footwork's turn for these worlds' new plans: the contact's bearing from
        the pelvis in the feet's frame (they stay put, so the turn does not chase the
        turning pelvis) against the skill's preferred bearing; a style that does not turn
        holds ``rest`` ((N,) the turn it has between strokes, 0 if None)."""
        if self.timing.turn_limit == 0 or len(ids) == 0:
            return
        heading = _feet_heading(state, ids)
        towards = self.point[ids, :2] - root_pos[ids, :2]
        bearing = np.arctan2(heading[:, 0] * towards[:, 1] - heading[:, 1] * towards[:, 0],
                             (heading * towards).sum(1))
        for row, i in enumerate(ids):
            if self.face[i] < 0 and SKILL_REGISTRY.get(SKILLS[skill[i]]).style not in self.timing.turn_backhand:
                self.turn_target[i] = 0.0 if rest is None else rest[i]
                continue
            preferred = planner.preference(SKILLS[skill[i]]).point
            self.turn_target[i] = footwork.turn_target(bearing[row], np.arctan2(preferred[1], preferred[0]),
                                                       self.timing.turn_deadband, self.timing.turn_limit)

    def _stepper(self, i: int) -> stepping.SideStepper:
        if self.steppers[i] is None:
            self.steppers[i] = stepping.SideStepper(self.step_timing)
        return self.steppers[i]

    def _plan_step(self, ids, state, root_pos, body_state) -> None:
        """A side step for these worlds' new plans: a forehand contact far across the
        body (beyond step_reach left of the pelvis, in the feet's frame), with time for
        the step, while the player stands in its own stance (no step under way)."""
        timing = self.timing
        if not np.isfinite(timing.step_reach) or len(ids) == 0:
            return
        heading = _feet_heading(state, ids)
        heading /= np.linalg.norm(heading, axis=1, keepdims=True)
        towards = self.point[ids, :2] - root_pos[ids, :2]
        lateral = heading[:, 0] * towards[:, 1] - heading[:, 1] * towards[:, 0]
        for row, i in enumerate(ids):
            if (self.step_state[i] != 0 or self.step_since[i] < timing.step_blend or self.face[i] < 0
                    or lateral[row] < timing.step_reach or self.plan_time[i] < timing.step_min_time):
                continue
            stepper = self._stepper(i)
            com, _, ankles = stepper.body(*(part[i] for part in body_state))
            stepper.start(ankles, float(np.arctan2(heading[row, 1], heading[row, 0])), com, body_state[0][i][2],
                          timing.step_distance, end_share=timing.step_share)
            self.step_state[i] = 1
            self.step_clock[i] = 0.0
            self.turn_target[i] = 0.0       # the planted turn assumes the ready stance's feet

    def _step_back(self, body_state) -> None:
        """The wide stance brought back once the stroke is over: the foot that stepped
        out steps back (the weight first onto the trailing foot), ending between the
        feet; then the legs blend back to the ready stance."""
        timing = self.timing
        for i in np.flatnonzero(self.step_state > 0):
            stepper = self.steppers[i]
            if self.step_state[i] == 1 and not self.have_plan[i] and self.since_contact[i] > timing.step_back_after \
                    and self.step_clock[i] > stepper.timing.duration:
                plan = stepper.plan
                com, _, ankles = stepper.body(*(part[i] for part in body_state))
                back = float((plan["ankles"][plan["swing"]] - ankles[plan["swing"]])[:2]
                             @ np.array([-np.sin(plan["heading"]), np.cos(plan["heading"])]))
                height = float(body_state[0][i][2])
                stepper.start(ankles, plan["heading"], com, height, back, swing=plan["swing"], end_share=0.5,
                              height=height)
                self.step_state[i] = 2
                self.step_clock[i] = 0.0
            elif self.step_state[i] == 2 and self.step_clock[i] > stepper.timing.duration:
                self.step_state[i] = 0
                self.step_since[i] = 0.0

    def _plan_reach_in(self, ids, state) -> None:
        """How far these worlds' new contacts lie beyond reach_in_from in front of the
        feet's middle, along the feet's heading (the feet stay put: the lean does not
        chase the pelvis it moves)."""
        if not np.isfinite(self.timing.reach_in_from) or len(ids) == 0:
            return
        heading = _feet_heading(state, ids)
        heading /= np.maximum(np.linalg.norm(heading, axis=1, keepdims=True), 1e-9)
        feet = state["pos"][ids][:, FOOT_BODIES, :2].mean(1)
        ahead = ((self.point[ids, :2] - feet) * heading).sum(1)
        self.reach_in[ids] = np.maximum(ahead - self.timing.reach_in_from, 0.0)
        self.reach_heading[ids] = heading

    def _reach_in_now(self, i: int):
        """((2,) the centre of mass's offset forward, m; the pelvis carried forward over
        the feet, m) for world i now, at its weight (reach_weight, smoothed)."""
        if self.reach_in[i] == 0.0 or self.reach_weight[i] == 0.0:
            return np.zeros(2), 0.0
        timing = self.timing
        w = self.reach_weight[i] * self.reach_weight[i] * (3 - 2 * self.reach_weight[i])
        lean = w * min(timing.reach_in_gain * self.reach_in[i], timing.reach_in_max)
        carry = w * min(timing.reach_in_carry * self.reach_in[i], timing.reach_in_max_carry)
        return lean * self.reach_heading[i], carry

    @staticmethod
    def _to_pelvis(points, root_pos, root_mat):
        return np.einsum("...ji,...j->...i", root_mat, points - root_pos)

    def _lean(self, i: int, root_pos, root_mat) -> np.ndarray:
        """Where the centre of mass should go (xy offset from the feet's middle, m):
        towards the contact, so the pelvis carries the shoulder closer to a far ball."""
        if self.timing.lean_gain == 0:
            return np.zeros(2)
        local = self._to_pelvis(self.point[i], root_pos, root_mat)
        lateral = np.clip(self.timing.lean_gain * (local[1] - self.preferred_y[i]), -self.timing.max_lean,
                          self.timing.max_lean)
        offset_local = np.array([0.0, lateral, 0.0])
        return (root_mat @ offset_local)[:2]

    def contact_posture(self, i: int, root_pos, root_mat) -> np.ndarray:
        """The chain's posture at the planned contact. The paddle IK is local (from the
        ready pose it stalls short of points across the body): it starts from the
        reach map's postures around the contact, the last plan's and the current
        targets, a few iterations each, and the two best are solved to the end."""
        contact = self._to_pelvis(self.point[i], root_pos, root_mat)
        normal = root_mat.T @ self.normal[i] * self.face[i]
        starts = [self.contact_joints[i], self.joints[i]]
        nominal = self.ready
        styled = self._style_posture(i, 0.0, blend=False)
        if styled is not None:    # the skill's contact posture: a start, and the null space's lean
            nominal = styled
            starts.append(styled)
        for chain in reach.chain_postures(contact, int(self.face[i])):
            start = self.ready.copy()
            start[CHAIN_INDEX] = chain
            starts.append(start)
        def solved(start, iters):    # (score, posture): position error plus weighted face error
            q, err, angle = self.ik.solve(contact, normal, start, nominal=nominal, iters=iters)
            return err + NORMAL_WEIGHT * angle, q

        screened = sorted((solved(start, SCREEN_IK_ITERS) for start in starts), key=lambda item: item[0])
        return min((solved(q, CONTACT_IK_ITERS) for _, q in screened[:2]), key=lambda item: item[0])[1]

    def _swing(self, i: int):
        """(duration s, length m) of the forward swing: the backswing lies behind the
        contact along the blade's velocity, and the swing is short enough that its
        cubic never runs backwards (length >= duration x speed / 3): fast blades
        get the longest backswing and a quicker swing."""
        speed = float(np.linalg.norm(self.velocity[i]))
        length = float(np.clip(self.timing.backswing * self.windup[i] * speed, *BACKSWING_RANGE))
        return min(self.windup[i], 3.0 * length / max(speed, 1e-6)), length

    def _backswing(self, i: int, root_pos, root_mat):
        """(contact, blade velocity, face normal, backswing point) in the pelvis frame, and
        the forward swing's duration."""
        contact = self._to_pelvis(self.point[i], root_pos, root_mat)
        velocity = root_mat.T @ self.velocity[i]
        normal = root_mat.T @ self.normal[i] * self.face[i]
        windup, reach_back = self._swing(i)
        back = contact - velocity / max(np.linalg.norm(velocity), 1e-6) * reach_back
        back = self.start_point[i] + self.back_share[i] * (back - self.start_point[i])
        return contact, velocity, normal, back, windup

    def _fit_takeback(self, i: int, root_pos, root_mat) -> None:
        """A new plan's take-back: it fits in the time before the forward swing, at most
        ``takeback`` s or, longer, what its length takes at ``takeback_speed``; where the time
        is too short for that, it stops short of the backswing point at that speed (a path
        that jumped there left the arm up to a metre behind it, and its catch-up met the ball
        at twice the planned blade speed: docs/results, "Ninth session")."""
        timing = self.timing
        self.back_share[i] = 1.0
        length = float(np.linalg.norm(self._backswing(i, root_pos, root_mat)[3] - self.start_point[i]))
        longest = max(timing.takeback, length / timing.takeback_speed)
        self.takeback[i] = np.clip(self.plan_time[i] - self.windup[i], 0.0, longest)
        if np.isfinite(timing.takeback_speed):
            self.back_share[i] = min(1.0, self.takeback[i] * timing.takeback_speed / max(length, 1e-6))

    def _goal(self, i: int, root_pos, root_mat, ahead: float):
        """The path's paddle point and face (pelvis frame) ``ahead`` s from now."""
        timing = self.timing
        t = self.clock[i] + ahead
        contact, velocity, normal, back, windup = self._backswing(i, root_pos, root_mat)
        swing_start = self.plan_time[i] - windup
        if t < swing_start:
            # wait, then take the paddle back (over the time there is, at most timing.takeback),
            # the face turning towards the stroke's
            s = np.clip(1.0 - (swing_start - t) / max(self.takeback[i], 1e-3), 0.0, 1.0)
            s = s * s * (3 - 2 * s)
            goal = (1 - s) * self.start_point[i] + s * back
            face = turn(READY_NORMAL, normal, s)
            styled = self._style_paddle(i, t - self.plan_time[i])
            if styled is not None:
                # the skill's approach as its reference motion moves, settling onto the
                # backswing (a swing from the reference's own backswing returned fewer balls)
                settle = self._style_settle(i, t)
                goal, face = goal + settle * (styled[0] - goal), turn(face, styled[1], settle)
        elif t < self.plan_time[i]:
            # the forward swing: a cubic from the backswing (at rest) into the contact at
            # the blade velocity
            goal = hermite(back, contact, velocity, windup, t - swing_start)
            face = normal
        else:
            goal = contact + velocity * min(t - self.plan_time[i], timing.follow)
            face = normal
        return self._above_table(goal, root_pos, root_mat, float(self.point[i][2])), face

    def _above_table(self, goal, root_pos, root_mat, contact_z: float) -> np.ndarray:
        """The path's point (pelvis frame) lifted over the table top where it lies over
        the table: the ready paddle is below the table's height, and a swing towards a
        contact over the table (a short ball) ran into the table's edge. The floor ramps
        up over TABLE_APPROACH m in front of the end line to TABLE_CLEARANCE m, never above
        the contact's own height (the path may come in level with a low contact)."""
        world = root_pos + root_mat @ goal
        over = scene.TABLE_LENGTH / 2 + TABLE_APPROACH - self.side * world[0]
        if over <= 0 or abs(world[1]) > scene.TABLE_WIDTH / 2 + TABLE_APPROACH:
            return goal
        ramp = min(1.0, over / TABLE_APPROACH)
        floor = min(TABLE_CLEARANCE * ramp * ramp * (3 - 2 * ramp), contact_z)   # the table top is z = 0
        if world[2] >= floor:
            return goal
        world[2] = floor
        return root_mat.T @ (world - root_pos)

    def _targets(self, i: int, root_pos, root_mat) -> np.ndarray:
        timing = self.timing
        if not self.have_plan[i]:
            # recover: blend the last targets back to the ready pose
            w = min(1.0, max(0.0, self.since_contact[i] / timing.recover)) if np.isfinite(self.since_contact[i]) else 1.0
            ready = self.ready if (styled := self._style_recovery(i)) is None else styled
            self.joints[i] = (1 - w) * self.joints[i] + w * ready if w < 1 else ready
            return self.joints[i].copy()
        goal, face = self._goal(i, root_pos, root_mat, timing.lead)
        # through the swing the solve starts ever nearer the contact posture, and the
        # null space leans towards it, so the arm ends in the planned basin
        windup = self._swing(i)[0]
        s = np.clip((self.clock[i] + timing.lead - (self.plan_time[i] - windup)) / windup, 0.0, 1.0)
        start = (1 - s) * self.joints[i] + s * self.contact_joints[i]
        nominal = (1 - s) * self.ready + s * self.contact_joints[i]
        styled = self._style_posture(i, self.clock[i] + timing.lead - self.plan_time[i])
        if styled is not None:
            # off the chain the body takes the skill's posture at the stroke's tau; on it
            # the null space leans towards the skill's arm and trunk instead of the ready pose
            start[OFF_CHAIN] = styled[OFF_CHAIN]
            # before the swing the arm, too, starts from the style (its paddle is the goal then)
            settle = self._style_settle(i, self.clock[i] + timing.lead)
            start[CHAIN_INDEX] += settle * (styled[CHAIN_INDEX] - start[CHAIN_INDEX])
            nominal = (1 - s) * styled + s * self.contact_joints[i]
        q, _, _ = self.ik.solve(goal, face, start, nominal=nominal, iters=self.ik_iters)
        self.joints[i] = q
        return q

    def _style_posture(self, i: int, tau: float, blend: bool = True) -> np.ndarray | None:
        """(31,) the commanded skill's style posture at ``tau`` s from the contact (with
        ``blend``, blended in from the ready pose over STYLE_BLEND_IN s since this ball's
        first plan; the recovery after the stroke blends it out); None when unstyled."""
        if self.style is None or self.style_skill[i] < 0:
            return None
        posture = self.style.posture(SKILLS[self.style_skill[i]], tau)
        if posture is None:
            return None
        weight = min(1.0, self.style_clock[i] / STYLE_BLEND_IN) if blend else 1.0
        return self.style.blend(self.ready, posture, weight)

    def _style_recovery(self, i: int) -> np.ndarray | None:
        """(31,) after the stroke: the skill's own recovery (its posture at follow + the
        time since), faded back to the ready pose over ``recover`` s once the style's
        curve ends; None when unstyled or no stroke was played."""
        if self.style is None or self.style_skill[i] < 0 or not np.isfinite(self.since_contact[i]):
            return None
        skill_style = self.style.skills.get(SKILLS[self.style_skill[i]])
        if skill_style is None:
            return None
        tau = self.timing.follow + self.since_contact[i]
        fade = float(np.clip(1.0 - (tau - skill_style.tau[-1]) / self.timing.recover, 0.0, 1.0))
        return self.style.blend(self.ready, skill_style.at(tau), fade)

    def _style_paddle(self, i: int, tau: float):
        """(paddle point, face normal) in the pelvis frame of the style posture at ``tau``,
        or None when unstyled."""
        posture = self._style_posture(i, tau)
        if posture is None:
            return None
        point, rot = self.ik.paddle_pose(posture)
        return point, rot[:, 2]

    def _style_settle(self, i: int, t: float) -> float:
        """How much of the styled paddle path the goal follows at ``t`` on the plan's clock:
        1 until STYLE_SETTLE s before the swing, then down to 0 at its start."""
        return float(np.clip((self.plan_time[i] - self._swing(i)[0] - t) / STYLE_SETTLE, 0.0, 1.0))
