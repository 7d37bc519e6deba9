"""The simulated table tennis player: one module owns its whole definition.

Retargeting, training and evaluation all import the names, orders, limits and
gains from here; nothing else should hard-code them.

Topology (ASE / AMP humanoid, 15 bodies, ``BODY_NAMES`` order, pelvis first)::

    pelvis (root: free joint, or welded when fixed_root=True)
      torso            abdomen_x/y/z
        head           neck_x/y/z
        right_upper_arm  right_shoulder_x/y/z
          right_lower_arm  right_elbow
            right_hand       right_wrist_x/y/z   (+ paddle, rigid, no joint)
        left_upper_arm   left_shoulder_x/y/z
          left_lower_arm   left_elbow
            left_hand        (rigid, no joint)
      right_thigh      right_hip_x/y/z
        right_shin       right_knee
          right_foot       right_ankle_x/y/z
      left_thigh / left_shin / left_foot (mirror)

31 actuated hinge DoF (``JOINT_NAMES``); actuator i drives joint i.

Conventions (radians, metres, kilograms):

* Body frames: at the zero pose every body frame is aligned with the root frame:
  the humanoid stands upright facing +x, z up, its left is +y. Every hinge axis is
  a unit axis of its body frame.
* A 3-DoF joint ``j`` is three hinges ``j_x, j_y, j_z`` in that order on one body.
  MuJoCo composes hinges of one body left to right in the already-rotated frame,
  so the body's rotation relative to its parent is the intrinsic XYZ Euler product
  ``R = Rx(q_x) @ Ry(q_y) @ Rz(q_z)``. Retargeting must convert into this.
* Signs follow the right-hand rule about +x (forward), +y (left), +z (up):
  hip_y / shoulder_y negative = flexion (limb swings forward), abdomen_y positive
  = bend forward, knee positive = flexion (range [0, 2.6]), elbow NEGATIVE =
  flexion (range [-2.6, 0]). For right limbs x positive = adduction, for left
  limbs x positive = abduction. The right wrist hangs with the palm facing +y
  (medially): wrist_x = flexion(+)/extension(-), wrist_y = radial(-)/ulnar(+)
  deviation, wrist_z = pronation/supination (the forearm twist lives here).

Paddle: blade and handle geoms on ``right_hand`` (no joint). Site ``paddle`` sits at
the blade centre: its z axis is the normal of the FOREHAND face (same side as the
palm), -z the backhand face, its y axis points in the blade plane from the handle
towards the blade tip, its x axis across the blade.

Mass: 67 kg body distributed with de Leva (1996) male segment fractions (the trunk
split into pelvis = lower trunk, torso = middle + upper trunk) plus the 0.18 kg
paddle. Standing height (floor to top of head) 1.70 m; segment lengths roughly
follow Winter's fractions of stature.

Collision bit groups (``COL_*``): each geom's contype is its own bit and its
conaffinity is ``COLLIDES_WITH[bit]``; the table is symmetric so MuJoCo's OR rule
gives exactly these pairs. Body parts never collide with body parts (no
self-collision, and none between two humanoids); the paddle never collides with
bodies; everything collides with the ball.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from world import lazy_import

mujoco = lazy_import("mujoco")      # loaded on first use (world/__init__.py)


# --------------------------------------------------------------------------
# Collision groups (shared with world/scene.py).
COL_FLOOR = 1 << 0
COL_TABLE = 1 << 1
COL_NET = 1 << 2
COL_BALL = 1 << 3
COL_PADDLE = 1 << 4
COL_BODY = 1 << 5

COLLIDES_WITH = {
    COL_FLOOR: COL_BODY | COL_PADDLE | COL_BALL,
    COL_TABLE: COL_BODY | COL_PADDLE | COL_BALL,
    COL_NET: COL_BODY | COL_PADDLE | COL_BALL,
    COL_BALL: COL_FLOOR | COL_TABLE | COL_NET | COL_PADDLE | COL_BODY,
    COL_PADDLE: COL_FLOOR | COL_TABLE | COL_NET | COL_BALL,
    COL_BODY: COL_FLOOR | COL_TABLE | COL_NET | COL_BALL,
}


def set_collision(geom: mujoco.MjsGeom, bit: int) -> None:
    """Put a spec geom into collision group ``bit`` (one of the COL_* constants)."""
    geom.contype = bit
    geom.conaffinity = COLLIDES_WITH[bit]


# --------------------------------------------------------------------------
# Names.
BODY_NAMES = (
    "pelvis", "torso", "head",
    "right_upper_arm", "right_lower_arm", "right_hand",
    "left_upper_arm", "left_lower_arm", "left_hand",
    "right_thigh", "right_shin", "right_foot",
    "left_thigh", "left_shin", "left_foot",
)
ROOT_BODY = "pelvis"
ROOT_JOINT = "root"
PADDLE_SITE = "paddle"
PADDLE_BLADE_GEOM = "paddle_blade"
PADDLE_HANDLE_GEOM = "paddle_handle"
PADDLE_BODY = "right_hand"
FOOT_GEOMS = ("right_foot_geom", "left_foot_geom")
# Where the blade is relative to the root in the ready stance, in the player's own frame
# (facing +x): a right-hander holds it in front and to the right. The strategy's kinematic
# footwork and the video stage's racket fallback both use it.
READY_PADDLE_OFFSET = np.array([0.45, -0.25, 0.0])

# (body, joint base name, axes). 3-DoF joints get suffixes _x, _y, _z.
_JOINT_TABLE = (
    ("torso", "abdomen", "xyz"),
    ("head", "neck", "xyz"),
    ("right_upper_arm", "right_shoulder", "xyz"),
    ("right_lower_arm", "right_elbow", "y"),
    ("right_hand", "right_wrist", "xyz"),
    ("left_upper_arm", "left_shoulder", "xyz"),
    ("left_lower_arm", "left_elbow", "y"),
    ("right_thigh", "right_hip", "xyz"),
    ("right_shin", "right_knee", "y"),
    ("right_foot", "right_ankle", "xyz"),
    ("left_thigh", "left_hip", "xyz"),
    ("left_shin", "left_knee", "y"),
    ("left_foot", "left_ankle", "xyz"),
)
_AXIS = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def _joint_list():
    out = []
    for body, base, axes in _JOINT_TABLE:
        for a in axes:
            name = base if len(axes) == 1 else f"{base}_{a}"
            out.append((name, body, a, base))
    return out


_JOINTS = _joint_list()
JOINT_NAMES = tuple(j[0] for j in _JOINTS)          # 31, actuator order
JOINT_BODY = {j[0]: j[1] for j in _JOINTS}          # joint -> body it moves
NUM_BODIES = len(BODY_NAMES)
NUM_JOINTS = len(JOINT_NAMES)
assert NUM_BODIES == 15 and NUM_JOINTS == 31

# --------------------------------------------------------------------------
# Joint limits (rad), roughly human active ranges of motion.
_RANGES = {
    "abdomen_x": (-0.6, 0.6), "abdomen_y": (-0.5, 1.3), "abdomen_z": (-0.9, 0.9),
    "neck_x": (-0.6, 0.6), "neck_y": (-0.9, 1.0), "neck_z": (-1.2, 1.2),
    # right arm: x negative = abduction (arm out to the right side)
    "right_shoulder_x": (-3.0, 0.5), "right_shoulder_y": (-3.0, 1.0),
    "right_shoulder_z": (-1.6, 1.6), "right_elbow": (-2.6, 0.0),
    "right_wrist_x": (-1.2, 1.2), "right_wrist_y": (-0.6, 0.6),
    "right_wrist_z": (-1.5, 1.5),
    "left_shoulder_x": (-0.5, 3.0), "left_shoulder_y": (-3.0, 1.0),
    "left_shoulder_z": (-1.6, 1.6), "left_elbow": (-2.6, 0.0),
    # right leg: x negative = abduction
    "right_hip_x": (-0.8, 0.5), "right_hip_y": (-2.1, 0.5), "right_hip_z": (-0.8, 0.8),
    "right_knee": (0.0, 2.6),
    "right_ankle_x": (-0.5, 0.5), "right_ankle_y": (-0.6, 0.9), "right_ankle_z": (-0.4, 0.4),
    "left_hip_x": (-0.5, 0.8), "left_hip_y": (-2.1, 0.5), "left_hip_z": (-0.8, 0.8),
    "left_knee": (0.0, 2.6),
    "left_ankle_x": (-0.5, 0.5), "left_ankle_y": (-0.6, 0.9), "left_ankle_z": (-0.4, 0.4),
}
JOINT_RANGES = np.array([_RANGES[n] for n in JOINT_NAMES], dtype=np.float64)  # (31, 2)

# --------------------------------------------------------------------------
# PD gains per joint group: kp (N m / rad), kv (N m s / rad), torque limit (N m).
# Kept near kv = kp / 10; the wrist is lighter damped because hand + paddle
# has ~100x less inertia than a leg.
_GROUP_GAINS = {
    "abdomen": (600.0, 60.0, 300.0),
    "neck": (100.0, 10.0, 50.0),
    "right_shoulder": (300.0, 30.0, 150.0),
    "left_shoulder": (300.0, 30.0, 150.0),
    "right_elbow": (200.0, 20.0, 100.0),
    "left_elbow": (200.0, 20.0, 100.0),
    "right_wrist": (60.0, 2.0, 30.0),
    "right_hip": (600.0, 60.0, 300.0),
    "left_hip": (600.0, 60.0, 300.0),
    "right_knee": (500.0, 50.0, 300.0),
    "left_knee": (500.0, 50.0, 300.0),
    "right_ankle": (300.0, 30.0, 150.0),
    "left_ankle": (300.0, 30.0, 150.0),
}
# (31, 3) columns kp, kv, force limit, in JOINT_NAMES order.
PD_GAINS = np.array([_GROUP_GAINS[j[3]] for j in _JOINTS], dtype=np.float64)
KP = PD_GAINS[:, 0]
KV = PD_GAINS[:, 1]
FORCE_LIMITS = PD_GAINS[:, 2]
JOINT_ARMATURE = 0.01   # kg m^2, the least armature of any hinge
# PD position gains act explicitly in the integrator (only kv is implicit), so a
# stiff joint about a light axis (humeral and hip twist, ankles) rings at the
# 120 Hz physics step. Armature kp * ARMATURE_PER_KP keeps kp dt^2 / I_eff below
# about 0.7 at dt = 1/120 s (tracking error of random 30 Hz targets is then no
# worse than at 480 Hz). Per joint, JOINT_NAMES order:
ARMATURE_PER_KP = 1e-4  # s^2
ARMATURE = np.maximum(JOINT_ARMATURE, KP * ARMATURE_PER_KP)   # (31,) kg m^2

# Default pose: upright, arms hanging, elbows a little bent (keeps them off the
# elbow limit at 0). Legs straight so both feet sit flat on the floor.
DEFAULT_POSE = np.zeros(NUM_JOINTS)
DEFAULT_POSE[JOINT_NAMES.index("right_elbow")] = -0.5
DEFAULT_POSE[JOINT_NAMES.index("left_elbow")] = -0.3

for _a in (JOINT_RANGES, PD_GAINS, DEFAULT_POSE, ARMATURE):
    _a.flags.writeable = False   # shared constants: copy before modifying

# --------------------------------------------------------------------------
# Body table: dimensions (m) and masses.
BODY_MASS = 67.0                     # kg without paddle
PADDLE_BLADE_MASS = 0.14             # wood + two rubbers
PADDLE_HANDLE_MASS = 0.04
PADDLE_MASS = PADDLE_BLADE_MASS + PADDLE_HANDLE_MASS
TOTAL_MASS = BODY_MASS + PADDLE_MASS
PADDLE_BLADE_RADIUS = 0.0775         # 155 mm disc stands in for the 150 x 160 mm oval
PADDLE_BLADE_HALF_THICKNESS = 0.00375  # 7.5 mm with rubbers
PADDLE_HANDLE_LENGTH = 0.10

PELVIS_HEIGHT = 0.935                # floor to pelvis origin at the zero pose
HEIGHT = 1.70                        # floor to top of head at the zero pose

# de Leva (1996) male mass fractions (sum to 1 over the 15 bodies).
MASS_FRACTION = {
    "pelvis": 0.1117, "torso": 0.3229, "head": 0.0694,
    "upper_arm": 0.0271, "lower_arm": 0.0162, "hand": 0.0061,
    "thigh": 0.1416, "shin": 0.0433, "foot": 0.0137,
}


def _capsule(p0, p1, r, share=1.0):
    return ("capsule", dict(fromto=(*p0, *p1), size=(r, 0, 0)), share)


def _sphere(pos, r, share=1.0):
    return ("sphere", dict(pos=pos, size=(r, 0, 0)), share)


def _box(pos, half, share=1.0):
    return ("box", dict(pos=pos, size=half), share)


def _segments():
    """(body, parent, pos in parent frame, mass-fraction key, geoms) in tree order.

    A geom's share is the fraction of the body's mass it carries."""
    hand = [_box((0, 0, -0.08), (0.045, 0.015, 0.08))]
    foot = [_box((0.08, 0, -0.0375), (0.13, 0.045, 0.0375))]   # sole at the floor
    segs = [
        ("pelvis", None, (0, 0, PELVIS_HEIGHT), "pelvis",
         [_capsule((0, -0.07, 0), (0, 0.07, 0), 0.09)]),
        ("torso", "pelvis", (0, 0, 0.11), "torso",
         [_capsule((0, -0.06, 0.07), (0, 0.06, 0.07), 0.095, 0.4),
          _capsule((0, -0.085, 0.26), (0, 0.085, 0.26), 0.11, 0.6)]),
        # neck base 1.47 m; head sphere top = 1.47 + 0.13 + 0.10 = 1.70 m
        ("head", "torso", (0, 0, 0.425), "head",
         [_capsule((0, 0, 0), (0, 0, 0.04), 0.05, 0.1),
          _sphere((0, 0, 0.13), 0.10, 0.9)]),
    ]
    for side, s in (("right", -1.0), ("left", 1.0)):
        segs += [
            (f"{side}_upper_arm", "torso", (0, s * 0.19, 0.345), "upper_arm",
             [_capsule((0, 0, -0.03), (0, 0, -0.27), 0.045)]),
            (f"{side}_lower_arm", f"{side}_upper_arm", (0, 0, -0.30), "lower_arm",
             [_capsule((0, 0, -0.03), (0, 0, -0.22), 0.04)]),
            (f"{side}_hand", f"{side}_lower_arm", (0, 0, -0.25), "hand", hand),
        ]
    for side, s in (("right", -1.0), ("left", 1.0)):
        segs += [
            (f"{side}_thigh", "pelvis", (0, s * 0.085, -0.04), "thigh",
             [_capsule((0, 0, -0.05), (0, 0, -0.35), 0.07)]),
            (f"{side}_shin", f"{side}_thigh", (0, 0, -0.41), "shin",
             [_capsule((0, 0, -0.04), (0, 0, -0.35), 0.05)]),
            # ankle 0.075 m above the floor
            (f"{side}_foot", f"{side}_shin", (0, 0, -0.41), "foot", foot),
        ]
    return segs


_GEOM_TYPES = {"capsule": "mjGEOM_CAPSULE", "sphere": "mjGEOM_SPHERE", "box": "mjGEOM_BOX"}   # mujoco.mjtGeom's
_SKIN_RGBA = (0.8, 0.6, 0.4, 1.0)


def _quat_about_x(angle):
    return (math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0)


def _add_paddle(hand: mujoco.MjsBody, prefix: str) -> None:
    """Handle along the hand's -z axis inside the grip, blade beyond it.

    The blade disc lies in the hand's x-z plane; its normal (site z) is hand +y,
    the palm side, i.e. the forehand face."""
    q = _quat_about_x(-math.pi / 2)   # maps z -> +y (hand frame)
    h = PADDLE_HANDLE_LENGTH
    handle = hand.add_geom(
        name=prefix + PADDLE_HANDLE_GEOM, type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=(0, 0, -0.03 - h / 2), size=(0.013, 0.0115, h / 2),
        mass=PADDLE_HANDLE_MASS, rgba=(0.6, 0.4, 0.2, 1))
    centre = (0.0, 0.0, -0.03 - h - PADDLE_BLADE_RADIUS)
    blade = hand.add_geom(
        name=prefix + PADDLE_BLADE_GEOM, type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        pos=centre, quat=q,
        size=(PADDLE_BLADE_RADIUS, PADDLE_BLADE_HALF_THICKNESS, 0),
        mass=PADDLE_BLADE_MASS, rgba=(0.8, 0.1, 0.1, 1))
    for g in (handle, blade):
        set_collision(g, COL_PADDLE)
    hand.add_site(name=prefix + PADDLE_SITE, pos=centre, quat=q, size=(0.01, 0.01, 0.01))


def _build(spec: mujoco.MjSpec, parent: mujoco.MjsBody, prefix: str,
           pos, yaw: float, fixed_root: bool) -> mujoco.MjsBody:
    """Add the bodies under ``parent`` and the actuators to ``spec``."""
    # The spec may count angles in degrees (MjSpec's default, as in XML); only
    # joint ranges are affected (ctrlrange is never converted).
    to_unit = math.degrees if spec.compiler.degree else float
    bodies = {}
    for name, pname, bpos, mkey, geoms in _segments():
        if pname is None:   # pelvis: place and turn the whole humanoid
            body = parent.add_body(
                name=prefix + name,
                pos=(pos[0] + bpos[0], pos[1] + bpos[1], pos[2] + bpos[2]),
                quat=(math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)))
            if not fixed_root:
                body.add_freejoint(name=prefix + ROOT_JOINT)
        else:
            body = bodies[pname].add_body(name=prefix + name, pos=bpos)
        bodies[name] = body
        mass = BODY_MASS * MASS_FRACTION[mkey]
        for i, (kind, kw, share) in enumerate(geoms):
            gname = f"{prefix}{name}_geom" + (f"{i}" if i else "")
            g = body.add_geom(name=gname, type=getattr(mujoco.mjtGeom, _GEOM_TYPES[kind]), mass=mass * share,
                              rgba=_SKIN_RGBA, **kw)
            set_collision(g, COL_BODY)
    for i, (jname, bname, axis, _) in enumerate(_JOINTS):
        lo, hi = JOINT_RANGES[i]
        bodies[bname].add_joint(
            name=prefix + jname, type=mujoco.mjtJoint.mjJNT_HINGE, axis=_AXIS[axis],
            range=(to_unit(lo), to_unit(hi)), limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            armature=float(ARMATURE[i]))
    _add_paddle(bodies[PADDLE_BODY], prefix)
    for i, jname in enumerate(JOINT_NAMES):
        act = spec.add_actuator(name=prefix + jname, target=prefix + jname,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=float(KP[i]), kv=float(KV[i]))
        act.ctrlrange = JOINT_RANGES[i]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = (-FORCE_LIMITS[i], FORCE_LIMITS[i])
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    return bodies[ROOT_BODY]


def humanoid_spec(fixed_root: bool = False) -> mujoco.MjSpec:
    """A stand-alone spec holding one unprefixed humanoid (and nothing else).

    The pelvis sits at (0, 0, PELVIS_HEIGHT) so the soles touch z = 0. Angles in
    radians (compiler.degree = False)."""
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    _build(spec, spec.worldbody, "", (0.0, 0.0, 0.0), 0.0, fixed_root)
    return spec


def add_humanoid(spec_or_parent_body, prefix: str = "", pos=(0.0, 0.0, 0.0),
                 yaw: float = 0.0, fixed_root: bool = False) -> mujoco.MjsBody:
    """Add one humanoid to a spec (under its worldbody) or under a spec body.

    ``pos`` is the floor point below the pelvis at the zero pose (the soles rest
    at ``pos[2]``, in the parent's frame); ``yaw`` (rad, about +z) turns the
    facing direction away from +x. All names of bodies, joints, geoms, sites and
    actuators get ``prefix`` so several humanoids can coexist.

    Root holding: with ``fixed_root=True`` the pelvis gets no free joint, so it
    is welded to the parent at the build pose (tests, retarget previews); the
    31 hinges and actuators are unchanged. Returns the (prefixed) pelvis body.

    Given a body (the spec that owns it is not reachable from it), the humanoid
    is built in its own spec and attached; MuJoCo prints a warning if that is
    done with an empty prefix. MuJoCo allows a free joint only on a child of the
    world, so under any other body use ``fixed_root=True``."""
    if isinstance(spec_or_parent_body, mujoco.MjSpec):
        spec = spec_or_parent_body
        return _build(spec, spec.worldbody, prefix, pos, yaw, fixed_root)
    frame = spec_or_parent_body.add_frame(
        pos=tuple(float(v) for v in pos),
        quat=(math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)))
    child = humanoid_spec(fixed_root=fixed_root)
    return frame.attach_body(child.body(ROOT_BODY), prefix, "")


def add_floor(spec: mujoco.MjSpec, z: float = 0.0, name: str = "floor") -> mujoco.MjsGeom:
    """An infinite floor plane at height z in collision group COL_FLOOR."""
    g = spec.worldbody.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_PLANE,
                                pos=(0, 0, z), size=(0, 0, 0.05),
                                rgba=(0.35, 0.35, 0.4, 1))
    set_collision(g, COL_FLOOR)
    return g


def build_humanoid_model(fixed_root: bool = False, floor: bool = True,
                         timestep: float = 1.0 / 480.0) -> mujoco.MjModel:
    """One unprefixed humanoid on a floor at z = 0 (tests, retarget previews).

    Same integrator as the table tennis scene (implicitfast, which treats the
    actuators' kv implicitly)."""
    spec = mujoco.MjSpec()
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    if floor:
        add_floor(spec, 0.0)
    add_humanoid(spec, "", fixed_root=fixed_root)
    return spec.compile()


# --------------------------------------------------------------------------
# Finding one humanoid inside a compiled model.
def _id(model, objtype, name):
    i = mujoco.mj_name2id(model, objtype, name)
    if i < 0:
        raise KeyError(f"{name!r} not found in model")
    return i


@dataclasses.dataclass(frozen=True)
class HumanoidIndex:
    """Addresses of one (prefixed) humanoid in a compiled model.

    Arrays follow BODY_NAMES / JOINT_NAMES order. With a fixed root,
    ``root_joint_id``, ``root_qpos_adr`` and ``root_dof_adr`` are -1."""
    prefix: str
    body_ids: np.ndarray          # (15,)
    joint_ids: np.ndarray         # (31,) hinge joint ids
    qpos_adr: np.ndarray          # (31,) into data.qpos
    dof_adr: np.ndarray           # (31,) into data.qvel / qfrc
    actuator_ids: np.ndarray      # (31,) into data.ctrl
    root_body_id: int
    root_joint_id: int            # free joint id or -1
    root_qpos_adr: int            # 7 slots: pos (3), quat wxyz (4); or -1
    root_dof_adr: int             # 6 slots: lin vel (world), ang vel (local); or -1
    paddle_site_id: int
    paddle_blade_geom_id: int
    paddle_handle_geom_id: int
    foot_geom_ids: np.ndarray     # (2,) right, left
    geom_ids: np.ndarray          # every geom on the humanoid's bodies (incl. paddle)

    @classmethod
    def from_model(cls, model: mujoco.MjModel, prefix: str = "") -> "HumanoidIndex":
        B, J, A = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_ACTUATOR
        G, S = mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_SITE
        body_ids = np.array([_id(model, B, prefix + n) for n in BODY_NAMES])
        joint_ids = np.array([_id(model, J, prefix + n) for n in JOINT_NAMES])
        root_j = mujoco.mj_name2id(model, J, prefix + ROOT_JOINT)
        return cls(
            prefix=prefix,
            body_ids=body_ids,
            joint_ids=joint_ids,
            qpos_adr=model.jnt_qposadr[joint_ids].copy(),
            dof_adr=model.jnt_dofadr[joint_ids].copy(),
            actuator_ids=np.array([_id(model, A, prefix + n) for n in JOINT_NAMES]),
            root_body_id=int(body_ids[0]),
            root_joint_id=int(root_j),
            root_qpos_adr=int(model.jnt_qposadr[root_j]) if root_j >= 0 else -1,
            root_dof_adr=int(model.jnt_dofadr[root_j]) if root_j >= 0 else -1,
            paddle_site_id=_id(model, S, prefix + PADDLE_SITE),
            paddle_blade_geom_id=_id(model, G, prefix + PADDLE_BLADE_GEOM),
            paddle_handle_geom_id=_id(model, G, prefix + PADDLE_HANDLE_GEOM),
            foot_geom_ids=np.array([_id(model, G, prefix + n) for n in FOOT_GEOMS]),
            geom_ids=np.flatnonzero(np.isin(model.geom_bodyid, body_ids)),
        )

    @property
    def fixed_root(self) -> bool:
        return self.root_joint_id < 0

    def joint_pos(self, data: mujoco.MjData) -> np.ndarray:
        """(31,) hinge angles."""
        return data.qpos[self.qpos_adr].copy()

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData,
              joint_pos=None) -> None:
        """Root back to its build pose (model.qpos0), hinges to ``joint_pos``
        (default DEFAULT_POSE), PD targets equal to the pose, zero velocity.
        Call mj_forward afterwards if derived quantities are needed."""
        q = DEFAULT_POSE if joint_pos is None else np.asarray(joint_pos)
        if not self.fixed_root:
            a, d = self.root_qpos_adr, self.root_dof_adr
            data.qpos[a:a + 7] = model.qpos0[a:a + 7]
            data.qvel[d:d + 6] = 0.0
        data.qpos[self.qpos_adr] = q
        data.qvel[self.dof_adr] = 0.0
        data.ctrl[self.actuator_ids] = q
