"""The table tennis world that every stage shares: defined once, imported by all.

humanoid       the simulated player: bodies, joints, actuators, limits, PD gains, paddle
scene          the MuJoCo world in the table frame: ITTF table and net, floor, ball, players
ball           analytic ball: flight (drag, Magnus), bounces, paddle impacts, swept
               contact tests, per-step events; ``python -m world.ball rollout``
ballistics     the ball flown until an event (bounce, net, floor, a plane, apex), first
               bounces, whole trajectories, aiming a shot at a landing point; free
               and arc-accurate flights (the video reconstruction's)
env            TableTennisEnv: N worlds on mujoco.batch.Batch, two players, torch in/out
obs            observation layouts s (226), b (9), y (3), o (18)
referee        rally rules from events: who won the point
launch         random incoming balls for training; replay of evaluation cases
render         offscreen frames of the world (MuJoCo's renderer)
rollout_video  a rollout to MP4 with the ball's trail; ``python -m world.rollout_video``
video_writer   the one video writer: frames to an H.264 MP4, atomically (PyAV)
warp_backend   MuJoCo Warp behind the batch interface the env uses (GPU)

MuJoCo chooses its OpenGL backend when it is first imported; machines here have no
display, so default to EGL (Mesa renders on the CPU) unless the user chose one.
``scene`` and ``humanoid`` hold MuJoCo as a lazy module (``lazy_import``): it
loads on its first use, so a stage that needs only the world's sizes (the
video pipeline: the table, the net, the ball) does not pay its import
(about 0.1-0.2 s of CPU).
"""
import importlib.util
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")


def lazy_import(name: str):
    """The module ``name``, executed on its first attribute access (importlib's
    LazyLoader; it stands in sys.modules, so a later ``import name`` anywhere
    gets the same module). One already imported is returned as it is."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.find_spec(name)
    if spec is None or spec.loader is None:
        raise ModuleNotFoundError(f"No module named {name!r}", name=name)
    spec.loader = importlib.util.LazyLoader(spec.loader)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module
