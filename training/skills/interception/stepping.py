"""Side steps by a balance controller on top of the PD servos (gravity and contact
feed-forward, the centre of mass steered through the pelvis).

The humanoid's actuators are position servos, tau = kp (target - q) - kv qdot, so
any joint torque within the limits is a target: q_des + tau_ff / kp puts the servo
at q_des with tau_ff added. Without that term a loaded leg sags by tau / kp (the
stance hip's roll under the upper body: 0.1-0.15 rad), which is why a kinematic
step rolled the pelvis onto the foot meant to lift (docs/results, "Fourth session").

Per control step, from the body's state:

* the phase of the step plan (``SideStepper.start``, ``StepTiming``): both feet down
  while the weight goes onto the stance foot, the swing foot lifted and carried
  sideways while the weight drifts towards its landing, both down while the weight
  goes to where the step ends (between the feet, by where the swing foot came down);
* the pelvis target: upright, at a fixed height (lower than standing: the swing leg must
  reach its landing), and moved so that
  the centre of mass follows its planned path (a PD on the centre of mass, whose
  output is the pelvis displacement the stiff legs then make);
* the legs' joint angles from an analytic leg inverse kinematics (footwork.leg_angles)
  in the pelvis's actual heading: stance ankles where they are on the floor, the swing
  ankle on its path, feet flat and at the plan's heading;
* feed-forward torques: static inverse dynamics at the current posture (gravity from
  MuJoCo's bias forces), the contact wrench under the stance feet solved so that the
  floating base is in equilibrium (shared by the feet as the centre of mass lies
  between them), tau = g_joints - J_joints^T w, added to the legs' targets.
"""
from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from training.skills.interception import footwork
from world import humanoid

RIGHT, LEFT = 0, 1
LEG_INDEX = footwork.LEG_INDEX             # right leg's 7, then the left's
LEG_OF = (LEG_INDEX[:7], LEG_INDEX[7:])
TOUCHDOWN = 0.01   # m: the swing ankle this close to its height on the floor has landed


def smooth(s):
    """Minimum-jerk blend 0 -> 1 on s in [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


@dataclasses.dataclass(frozen=True)
class StepTiming:
    shift: float = 0.25       # s: the weight onto the stance foot, both feet down
    swing: float = 0.25       # s: the swing foot in the air
    transfer: float = 0.50    # s: the weight to the step's end, both feet down
    lift: float = 0.05        # m the swing foot rises
    drop: float = 0.10        # m the pelvis sinks from its standing height (bent knees)
    com_gain: float = 1.5     # pelvis displacement per m of centre-of-mass error
    com_damping: float = 0.4  # s: per m/s of centre-of-mass velocity error
    max_shift: float = 0.12   # m: the most the pelvis target leads the pelvis (the legs must reach it)
    press: float = 0.01       # m below the floor the landed foot is aimed (it lands, and stays loaded)
    inside: float = 0.045     # m: the weight goes this far inside the stance ankle (towards the swing foot)
    # m the weight drifts towards the landing while the swing foot is up (a step falls
    # into its landing: from rest over the stance foot the transfer is slow, the centre of
    # pressure cannot get far enough behind the centre of mass)
    drift: float = 0.15
    feedforward: bool = True  # the static inverse dynamics' torques on the legs (off: it falls, bench_side_step)
    # where the weight ends between the feet (0 the trailing foot, 1 the stepping one)
    end_share: float = 0.85

    @property
    def duration(self) -> float:
        return self.shift + self.swing + self.transfer


class SideStepper:
    """Leg targets that step one foot sideways and move the body over it.

    ``start(feet, com, distance)`` plans a step (``distance`` m along the pelvis's
    left, negative: right; the foot on that side steps); ``targets(...)`` gives the
    31 PD targets at time t of the step, the upper body's from ``upper``."""

    def __init__(self, timing: StepTiming = StepTiming()):
        self.timing = timing
        self.model = humanoid.build_humanoid_model(fixed_root=False, floor=False)
        self.data = mujoco.MjData(self.model)
        self.index = humanoid.HumanoidIndex.from_model(self.model)
        self.foot_body = [self.index.body_ids[humanoid.BODY_NAMES.index(f"{side}_foot")] for side in footwork.SIDES]
        self.root = self.index.root_body_id
        self.mass = float(self.model.body_subtreemass[self.root])
        self.plan = None

    # -- the plan ------------------------------------------------------
    def start(self, ankles, heading: float, com, pelvis_z: float, distance: float, swing: int | None = None,
              end_share: float | None = None, height: float | None = None) -> None:
        """Plan a side step: ``ankles`` (2, 3) world positions of the right and left
        ankle now, ``heading`` the pelvis yaw (rad), ``com`` (3,) the centre of mass,
        ``pelvis_z`` the pelvis height now, ``distance`` m sideways (positive: to the
        pelvis's left). ``swing``: the foot that steps (RIGHT or LEFT); by default the
        one on the side of the step (a step out; the other foot brings a wide stance back).
        ``end_share``: where the weight ends between the stance foot (0) and the landed
        one (1); StepTiming.end_share by default. ``height``: the pelvis height the
        step sinks to (by default StepTiming.drop below ``pelvis_z``)."""
        t = self.timing
        left_axis = np.array([-np.sin(heading), np.cos(heading), 0.0])
        if swing is None:
            swing = LEFT if distance > 0 else RIGHT
        stance = 1 - swing
        ankles = np.asarray(ankles, float)
        landing = ankles[swing] + distance * left_axis
        share = t.end_share if end_share is None else end_share
        end = ankles[stance] + share * (landing - ankles[stance])
        # the weight goes over the stance foot, a little inside it towards the landing
        towards = np.sign((landing - ankles[stance])[:2] @ left_axis[:2]) * left_axis[:2]
        over = ankles[stance, :2] + t.inside * towards
        drifted = over + t.drift * towards
        self.plan = dict(ankles=ankles.copy(), landing=landing, drifted=drifted, swing=swing, stance=stance,
                         heading=heading, com0=np.asarray(com, float)[:2].copy(), end=end[:2], over=over,
                         pelvis_z=pelvis_z - t.drop if height is None else height, pelvis_z0=pelvis_z,
                         share=share)

    def phase(self, time: float) -> str:
        t = self.timing
        if time < t.shift:
            return "shift"
        if time < t.shift + t.swing:
            return "swing"
        return "transfer"

    def references(self, time: float):
        """(centre of mass xy, ankles (2, 3) world, the feet on the floor (2,) bool) at ``time``."""
        t, plan = self.timing, self.plan
        ankles = plan["ankles"].copy()
        down = np.ones(2, bool)
        stance_xy = plan["over"]
        if time < t.shift:
            com = plan["com0"] + smooth(time / t.shift) * (stance_xy - plan["com0"])
        elif time < t.shift + t.swing:
            s = (time - t.shift) / t.swing
            com = stance_xy + smooth(s) * (plan["drifted"] - stance_xy)
            swing = plan["swing"]
            ankles[swing] = plan["ankles"][swing] + smooth(s) * (plan["landing"] - plan["ankles"][swing])
            ankles[swing, 2] += t.lift * np.sin(np.pi * np.clip(s, 0, 1))
            down[swing] = False
        else:
            s = (time - t.shift - t.swing) / t.transfer
            ankles[plan["swing"]] = plan["landing"] - np.array([0.0, 0.0, t.press])
            com = plan["drifted"] + smooth(s) * (plan["end"] - plan["drifted"])
        return com, ankles, down

    # -- the controller --------------------------------------------------
    def body(self, root_qpos, root_qvel, joints, joint_vel):
        """(centre of mass (3,), its velocity (3,), ankles (2, 3)) of this state (world frame)."""
        m, d = self.model, self.data
        d.qpos[:7] = root_qpos
        d.qvel[:6] = root_qvel
        d.qpos[self.index.qpos_adr] = joints
        d.qvel[self.index.dof_adr] = joint_vel
        mujoco.mj_forward(m, d)
        mujoco.mj_subtreeVel(m, d)
        return (d.subtree_com[self.root].copy(), d.subtree_linvel[self.root].copy(),
                d.xpos[self.foot_body].copy())

    def targets(self, time: float, root_qpos, root_qvel, joints, joint_vel, upper) -> np.ndarray:
        """(31,) PD targets at ``time`` s into the planned step: ``upper`` (31,) gives
        every joint off the legs; the legs come from the pelvis target and the feet's
        references, plus the feed-forward torques."""
        t, plan = self.timing, self.plan
        com, com_vel, measured = self.body(root_qpos, root_qvel, joints, joint_vel)
        if (self.phase(time) == "transfer" and "landed" not in plan
                and measured[plan["swing"], 2] < plan["ankles"][plan["swing"], 2] + TOUCHDOWN):
            # the weight goes where the foot came down (it lands short or slides a few cm),
            # and the leg holds it there
            swing, stance = plan["swing"], plan["stance"]
            plan["landed"] = True
            plan["landing"] = np.append(measured[swing, :2], plan["landing"][2])
            plan["end"] = (plan["ankles"][stance] + plan["share"] * (plan["landing"] - plan["ankles"][stance]))[:2]
        com_ref, ankles, down = self.references(time)
        dt = 1e-3
        com_ref_vel = (self.references(time + dt)[0] - com_ref) / dt
        pelvis = np.asarray(root_qpos[:3], float)
        # the centre of mass steered by moving the pelvis (the legs are stiff servos)
        shift = t.com_gain * (com_ref - com[:2]) + t.com_damping * (com_ref_vel - com_vel[:2])
        # capped along each axis of the heading apart: a large sideways error (the weight
        # held back by the arm's reach) must not starve the fore-aft correction
        axes = np.array([[np.cos(plan["heading"]), np.sin(plan["heading"])],
                         [-np.sin(plan["heading"]), np.cos(plan["heading"])]])
        shift = axes.T @ np.clip(axes @ shift, -t.max_shift, t.max_shift)
        height = plan["pelvis_z0"] + smooth(time / t.shift) * (plan["pelvis_z"] - plan["pelvis_z0"])
        pelvis_goal = np.array([pelvis[0] + shift[0], pelvis[1] + shift[1], height])
        # the legs are solved in the pelvis's actual heading (the arm's swing twists it):
        # the feet keep the plan's heading on the floor, the hips' yaw takes the difference
        quat = np.asarray(root_qpos[3:7], float)
        yaw = float(np.arctan2(2 * (quat[0] * quat[3] + quat[1] * quat[2]), 1 - 2 * (quat[2] ** 2 + quat[3] ** 2)))
        rot = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
        out = np.array(upper, float).copy()
        for side, name in enumerate(footwork.SIDES):
            local = rot.T @ (ankles[side] - pelvis_goal)
            out[LEG_OF[side]] = footwork.leg_angles(name, local, yaw=plan["heading"] - yaw)
        if t.feedforward:
            tau = self.feedforward(root_qpos, joints, com, down)
            out[LEG_INDEX] += tau[LEG_INDEX] / humanoid.KP[LEG_INDEX]
        return out

    def feedforward(self, root_qpos, joints, com, down) -> np.ndarray:
        """(31,) joint torques that hold the current posture still on the feet ``down``:
        gravity (MuJoCo's bias forces at rest) less the stance feet's contact wrench
        through their Jacobians, the wrench solved for the floating base's balance,
        nearest to vertical forces shared by the centre of mass's place between the feet."""
        m, d = self.model, self.data
        d.qpos[:7] = root_qpos
        d.qpos[self.index.qpos_adr] = joints
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        gravity = d.qfrc_bias.copy()
        feet = [f for f in (RIGHT, LEFT) if down[f]]
        jac = []
        for f in feet:
            jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
            mujoco.mj_jacBody(m, d, jp, jr, self.foot_body[f])
            jac.append(np.vstack([jp, jr]))
        jac = np.vstack(jac)                       # (6 k, nv) force and moment at each ankle
        base = slice(self.index.root_dof_adr, self.index.root_dof_adr + 6)
        a = jac[:, base].T                         # (6, 6 k)
        b = gravity[base]
        # nominal wrenches: vertical forces by the centre of mass's place between the feet
        nominal = np.zeros(6 * len(feet))
        weight = self.mass * -m.opt.gravity[2]
        if len(feet) == 1:
            nominal[2] = weight
        else:
            ankle_xy = d.xpos[self.foot_body, :2]
            axis = ankle_xy[LEFT] - ankle_xy[RIGHT]
            share = float(np.clip((com[:2] - ankle_xy[RIGHT]) @ axis / max(axis @ axis, 1e-9), 0.0, 1.0))
            nominal[2], nominal[8] = (1 - share) * weight, share * weight
        # min |W (w - nominal)| subject to a w = b; moments cost more than forces
        scale = np.tile(np.array([1.0, 1.0, 1.0, 10.0, 10.0, 10.0]), len(feet))
        inv = 1.0 / scale ** 2
        residual = b - a @ nominal
        w = nominal + inv * (a.T @ np.linalg.solve((a * inv) @ a.T, residual))
        tau = gravity[self.index.dof_adr] - jac[:, self.index.dof_adr].T @ w
        return np.clip(tau, -humanoid.FORCE_LIMITS, humanoid.FORCE_LIMITS)
