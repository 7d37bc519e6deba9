"""The table tennis world: floor, ITTF table, net, ball and one or two humanoids.

Frame (docs/reference.md §2, SI units): the table frame is the world frame. Origin at
the centre of the playing surface, x along the long edge, y across, z up
(gravity -z). The playing surface is z = 0 and stands TABLE_HEIGHT = 0.76 m above
the floor, so the floor plane is z = FLOOR_Z = -0.76.

Players: the agent (prefix ``AGENT_PREFIX``) stands on the floor behind the x < 0
end line facing +x; the optional opponent (prefix ``OPP_PREFIX``) behind the
x > 0 end facing -x. Humanoid names, joint/actuator orders and helpers come
from ``world.humanoid`` (use ``HumanoidIndex.from_model(model, prefix)``).

Named elements: geoms ``floor``, ``table_top``, ``table_leg_*``, ``net``,
``net_post_left`` (y > 0, the agent's left), ``net_post_right`` (y < 0);
body ``ball`` with free joint ``ball_free`` and geom ``ball_geom``.

Collisions use the bit groups of ``world.humanoid`` (COL_FLOOR, COL_TABLE,
COL_NET, COL_BALL, COL_PADDLE, COL_BODY; see COLLIDES_WITH there).

Physics step: TIMESTEP = 1/120 s, the paper's rate (implicitfast integrator);
imitation policies act every 4 steps (30 Hz), ball-control and mixer policies
every 8 (15 Hz). The humanoid is stable there thanks to the per-joint armature in
``world.humanoid`` (see ARMATURE_PER_KP).

The ball: by default a free body whose MuJoCo contacts are a soft, lightly
damped spring (``ball_solref``), calibrated at a 1/480 s step (it sinks at
1/120 s), good enough for previews. The simulated world
(``world``) builds the scene with ``ball_mocap=True`` instead: the ball is
then a mocap body without contacts that only mirrors the analytic ball model of
``world.ball`` (drag, Magnus, swept paddle tests), so it renders where
the model says.
"""

from __future__ import annotations

import math

from core.cli import run_main
from world import humanoid, lazy_import
from world.humanoid import (COL_BALL, COL_BODY, COL_FLOOR, COL_NET,  # noqa: F401
                               COL_PADDLE, COL_TABLE, COLLIDES_WITH, set_collision)

mujoco = lazy_import("mujoco")      # loaded on first use (world/__init__.py)

# ITTF geometry (m, kg).
TABLE_LENGTH = 2.74
TABLE_WIDTH = 1.525
TABLE_HEIGHT = 0.76
TABLE_THICKNESS = 0.025
NET_HEIGHT = 0.1525
NET_OVERHANG = 0.1525           # net posts stand this far outside the side lines
NET_THICKNESS = 0.008           # ours: the real net is a mesh
BALL_RADIUS = 0.02
BALL_MASS = 0.0027
FLOOR_Z = -TABLE_HEIGHT

PHYSICS_HZ = 120
TIMESTEP = 1.0 / PHYSICS_HZ      # the paper's 120 Hz; see the module docstring

# Players.
AGENT_PREFIX = "agent_"
OPP_PREFIX = "opp_"
PLAYER_DISTANCE = 2.0           # |x| of the pelvis at the start, 0.63 m behind the end line
AGENT_START = (-PLAYER_DISTANCE, 0.0, FLOOR_Z)   # floor point below the pelvis
OPP_START = (PLAYER_DISTANCE, 0.0, FLOOR_Z)
AGENT_YAW = 0.0
OPP_YAW = math.pi

# Ball element names and a neutral start (above the agent's half).
BALL_BODY = "ball"
BALL_JOINT = "ball_free"
BALL_GEOM = "ball_geom"
BALL_START = (-0.7, 0.0, 0.3)
# Ball contact as a mass-normalised spring-damper (MuJoCo's direct solref form
# (-stiffness, -damping)). MuJoCo's usual (timeconst, dampratio) form cannot
# bounce: a low dampratio makes it far too stiff for the step. Natural frequency
# BALL_CONTACT_OMEGA_DT / timestep keeps the contact stable at any timestep;
# damping ratio BALL_CONTACT_ZETA gives a 0.22 m rebound from a 0.3 m drop at
# 480 Hz (ITTF: about 0.23) and e of about 0.85-0.93 up to 10 m/s. The price is a
# soft contact (about 2 mm of penetration per m/s of impact speed).
BALL_CONTACT_OMEGA_DT = 1.0
BALL_CONTACT_ZETA = 0.03
BALL_FRICTION = (0.25, 0.005, 0.0001)

TABLE_GEOM = "table_top"
NET_GEOM = "net"
FLOOR_GEOM = "floor"
NET_POSTS = ("net_post_left", "net_post_right")


def _add_table(spec: mujoco.MjSpec) -> None:
    table = spec.worldbody.add_body(name="table")
    half_l, half_w = TABLE_LENGTH / 2, TABLE_WIDTH / 2
    top = table.add_geom(
        name=TABLE_GEOM, type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=(0, 0, -TABLE_THICKNESS / 2), size=(half_l, half_w, TABLE_THICKNESS / 2),
        rgba=(0.05, 0.2, 0.45, 1))
    set_collision(top, COL_TABLE)
    leg_h = TABLE_HEIGHT - TABLE_THICKNESS
    for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        leg = table.add_geom(
            name=f"table_leg_{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=(sx * (half_l - 0.15), sy * (half_w - 0.1), -TABLE_THICKNESS - leg_h / 2),
            size=(0.025, 0.025, leg_h / 2), rgba=(0.2, 0.2, 0.2, 1))
        set_collision(leg, COL_TABLE)
    net_half_w = half_w + NET_OVERHANG
    net = table.add_geom(
        name=NET_GEOM, type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=(0, 0, NET_HEIGHT / 2), size=(NET_THICKNESS / 2, net_half_w, NET_HEIGHT / 2),
        rgba=(0.9, 0.9, 0.9, 0.6))
    set_collision(net, COL_NET)
    for name, sy in zip(NET_POSTS, (1, -1)):
        post = table.add_geom(
            name=name, type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            pos=(0, sy * net_half_w, NET_HEIGHT / 2), size=(0.01, NET_HEIGHT / 2, 0),
            rgba=(0.1, 0.1, 0.1, 1))
        set_collision(post, COL_NET)


def ball_solref(timestep: float = TIMESTEP) -> tuple[float, float]:
    """The ball geom's solref (-stiffness, -damping) for a given timestep."""
    omega = BALL_CONTACT_OMEGA_DT / timestep
    return (-omega * omega, -2.0 * BALL_CONTACT_ZETA * omega)


def _add_ball(spec: mujoco.MjSpec, timestep: float, mocap: bool = False) -> None:
    ball = spec.worldbody.add_body(name=BALL_BODY, pos=BALL_START, mocap=mocap)
    if not mocap:
        ball.add_freejoint(name=BALL_JOINT)
    g = ball.add_geom(
        name=BALL_GEOM, type=mujoco.mjtGeom.mjGEOM_SPHERE, size=(BALL_RADIUS, 0, 0),
        mass=BALL_MASS, rgba=(1.0, 0.55, 0.1, 1),
        # a celluloid/plastic ball is a thin shell: I = 2/3 m r^2
        typeinertia=mujoco.mjtGeomInertia.mjINERTIA_SHELL,
        solref=ball_solref(timestep), friction=BALL_FRICTION,
        priority=1)   # the ball's contact parameters win in every ball contact
    if mocap:   # a mirror of the analytic ball: drawn, never in contact
        g.contype = g.conaffinity = 0
    else:
        set_collision(g, COL_BALL)


def build_scene_spec(opponent: bool = True, timestep: float = TIMESTEP,
                     fixed_root: bool = False, ball_mocap: bool = False) -> mujoco.MjSpec:
    """The whole world as an editable spec (compile it, or tune it first).

    ``opponent`` adds the second humanoid (prefix OPP_PREFIX). ``fixed_root``
    welds both pelvises in place (no free joints). ``ball_mocap`` makes the ball
    a contact-free mocap body (no ``ball_free`` joint) for ``world``."""
    spec = mujoco.MjSpec()
    spec.modelname = "table_tennis"
    spec.compiler.degree = False
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.worldbody.add_light(name="sun", pos=(0, 0, 3.0), dir=(0, 0, -1),
                             type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    spec.worldbody.add_camera(name="side", pos=(0.0, -4.5, 1.0),
                              xyaxes=(1, 0, 0, 0, 0.25, 1))
    humanoid.add_floor(spec, FLOOR_Z, name=FLOOR_GEOM)
    _add_table(spec)
    _add_ball(spec, timestep, ball_mocap)
    humanoid.add_humanoid(spec, AGENT_PREFIX, pos=AGENT_START, yaw=AGENT_YAW,
                     fixed_root=fixed_root)
    if opponent:
        humanoid.add_humanoid(spec, OPP_PREFIX, pos=OPP_START, yaw=OPP_YAW,
                         fixed_root=fixed_root)
    return spec


def build_model(opponent: bool = True, timestep: float = TIMESTEP,
                fixed_root: bool = False, ball_mocap: bool = False) -> mujoco.MjModel:
    """Compiled scene; see build_scene_spec."""
    return build_scene_spec(opponent, timestep, fixed_root, ball_mocap).compile()


def ball_qpos_adr(model: mujoco.MjModel) -> int:
    """Start of the ball's 7 qpos slots (pos xyz, quat wxyz)."""
    j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, BALL_JOINT)
    return int(model.jnt_qposadr[j])


def ball_dof_adr(model: mujoco.MjModel) -> int:
    """Start of the ball's 6 qvel slots (linear vel world, angular vel local)."""
    j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, BALL_JOINT)
    return int(model.jnt_dofadr[j])


def set_ball(model: mujoco.MjModel, data: mujoco.MjData, pos, vel=(0.0, 0.0, 0.0),
             spin=(0.0, 0.0, 0.0)) -> None:
    """Place the ball (table frame) with linear velocity ``vel`` and angular
    velocity ``spin`` (rad/s, world frame; MuJoCo stores it in the ball frame,
    which is the world frame while the ball quat is identity, as set here)."""
    a, d = ball_qpos_adr(model), ball_dof_adr(model)
    data.qpos[a:a + 3] = pos
    data.qpos[a + 3:a + 7] = (1.0, 0.0, 0.0, 0.0)
    data.qvel[d:d + 3] = vel
    data.qvel[d + 3:d + 6] = spin


def reset_scene(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """Everything to the build state with both players in DEFAULT_POSE."""
    mujoco.mj_resetData(model, data)
    for prefix in (AGENT_PREFIX, OPP_PREFIX):
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, prefix + humanoid.ROOT_BODY) >= 0:
            humanoid.HumanoidIndex.from_model(model, prefix).reset(model, data)
    mujoco.mj_forward(model, data)




def summary(model: mujoco.MjModel) -> str:
    """A human-readable account of the compiled world (what `--summary` prints)."""
    idx = humanoid.HumanoidIndex.from_model(model, AGENT_PREFIX)
    data = mujoco.MjData(model)
    reset_scene(model, data)
    body_mass = model.body_subtreemass[idx.root_body_id] if idx.root_body_id >= 0 else float("nan")
    players = [p for p in (AGENT_PREFIX, OPP_PREFIX)
               if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, p + humanoid.ROOT_BODY) >= 0]
    lines = [
        f"table tennis world: {model.nbody} bodies, {model.njnt} joints, {model.nu} actuators, "
        f"{model.ngeom} geoms, timestep {model.opt.timestep:.6f} s",
        f"players: {', '.join(p.rstrip('_') for p in players)}; each {humanoid.NUM_BODIES} bodies, "
        f"{humanoid.NUM_JOINTS} actuated DoF (PD position), paddle site '{AGENT_PREFIX}{humanoid.PADDLE_SITE}'",
        f"agent humanoid: mass {body_mass:.2f} kg (paddle included), height {humanoid.HEIGHT:.3f} m",
        f"table {TABLE_LENGTH} x {TABLE_WIDTH} m, surface z = 0 ({TABLE_HEIGHT} m above the floor), "
        f"net {NET_HEIGHT} m; ball {BALL_RADIUS * 2000:.0f} mm, {BALL_MASS * 1000:.1f} g",
        "joint order: " + " ".join(humanoid.JOINT_NAMES),
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    import argparse
    import logging
    from pathlib import Path

    from core.log import setup_logging

    parser = argparse.ArgumentParser(prog="python -m world.scene",
                                     description="Build the table tennis world; print it and/or render a preview.")
    parser.add_argument("--summary", action="store_true", help="print bodies, joints, masses and geometry")
    parser.add_argument("--render", type=Path, metavar="PNG", help="write a preview image of the default scene")
    parser.add_argument("--no-opponent", action="store_true", help="leave the opponent slot empty")
    args = parser.parse_args(argv)
    setup_logging()
    log = logging.getLogger("world.scene")
    model = build_model(opponent=not args.no_opponent)
    if args.summary or not args.render:
        print(summary(model))
    if args.render:
        from data_schemas.base import atomic_write_with
        from world.render import render_frame

        import matplotlib.image

        data = mujoco.MjData(model)
        reset_scene(model, data)
        set_ball(model, data, (-0.8, 0.1, 0.35))
        mujoco.mj_forward(model, data)
        try:
            image = render_frame(model, data)
        except Exception as exc:  # no GL backend: say so, the rest of the demo still runs
            log.warning("could not render a preview (%s); set MUJOCO_GL=egl or osmesa", exc)
            return 0
        atomic_write_with(args.render, lambda tmp: matplotlib.image.imsave(tmp, image, format="png"))
        log.info("wrote %s", args.render)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
