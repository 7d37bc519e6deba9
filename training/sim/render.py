"""Offscreen rendering of an environment rollout to MP4, with the ball's trail.

    python -m training.sim.render --out rollout.mp4 [--seconds 3] [--seed 0] [--no-aero]

MuJoCo's renderer draws world ``index`` of a TableTennisEnv every control step
(30 Hz, so the video plays in real time); the ball's positions at the last
``trail`` control steps are drawn as small fading spheres.
GL backend: EGL (Mesa, CPU) works on this project's machines without a display;
MUJOCO_GL=osmesa needs libOSMesa, which this machine lacks. Frames are encoded by
OpenCV's MPEG-4 writer (``mp4v``, no ffmpeg needed); if that writer cannot open,
the frames are written as PNG files into a folder named after the video.
Without a policy, both players hold their default pose.
"""
from __future__ import annotations

import logging
import shutil
import tempfile
from pathlib import Path

import mujoco
import numpy as np
import torch

from training import humanoid
from training.render import side_camera
from training.sim.env import EnvConfig, TableTennisEnv

log = logging.getLogger("training.sim.render")
TRAIL_RGBA = np.array([1.0, 0.9, 0.2, 1.0], dtype=np.float32)


def _add_trail(scn: mujoco.MjvScene, points: np.ndarray) -> None:
    """Small spheres at ``points`` (oldest first), fading towards the past."""
    k = len(points)
    for i, p in enumerate(points):
        if scn.ngeom >= scn.maxgeom:
            return
        rgba = TRAIL_RGBA.copy()
        rgba[3] = 0.2 + 0.7 * (i + 1) / k
        mujoco.mjv_initGeom(scn.geoms[scn.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
                            np.array([0.008, 0, 0]), np.asarray(p, float), np.eye(3).ravel(), rgba)
        scn.ngeom += 1


def hold_policy(env):
    """Both players keep their default pose (a stand-in until policies exist)."""
    a = torch.tensor(humanoid.DEFAULT_POSE, dtype=torch.float32).repeat(env.n, 1)
    return lambda obs: [a] * len(env.players)


def render_rollout(env: TableTennisEnv, out, seconds: float = 3.0, index: int = 0, policy=None,
                   width: int = 640, height: int = 360, trail: int = 15, camera=None) -> Path:
    """Step ``env`` for ``seconds`` and write world ``index`` to ``out`` (MP4).

    ``policy(obs) -> [action per player]`` (default: hold the pose). Returns the
    path written: ``out``, or the PNG folder if no MP4 writer could be opened."""
    import cv2

    out = Path(out)
    policy = policy or hold_policy(env)
    fps = int(round(1.0 / env.control_dt))
    model = env.model
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    cam = camera or side_camera(distance=5.0, azimuth=-70.0, elevation=-15.0)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp_dir = Path(tempfile.mkdtemp(prefix=f".{out.stem}.", dir=out.parent))
    tmp = tmp_dir / ("video" + out.suffix)
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    frames_dir = None
    if not writer.isOpened():
        log.warning("no MP4 writer available: writing PNG frames instead")
        frames_dir = tmp_dir / "frames"
        frames_dir.mkdir()
    history = []
    obs = env.observe()
    try:
        with mujoco.Renderer(model, height, width) as renderer:
            for k in range(int(round(seconds * fps))):
                history.append(env.ball.pos[index].copy())
                res = env.step(*policy(obs))
                obs = res.obs
                history = history[-trail:]
                data = env.get_data(index)
                renderer.update_scene(data, camera=cam)
                _add_trail(renderer.scene, np.array(history + [env.ball.pos[index]]))
                rgb = renderer.render()
                if frames_dir is None:
                    writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
                else:
                    cv2.imwrite(str(frames_dir / f"{k:05d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        writer.release()
        if frames_dir is None:
            tmp.replace(out)
            return out
        target = out.with_suffix("")
        shutil.rmtree(target, ignore_errors=True)
        frames_dir.replace(target)
        return target
    finally:
        writer.release()
        shutil.rmtree(tmp_dir, ignore_errors=True)


def main(argv=None) -> int:
    import argparse

    from core.log import setup_logging

    ap = argparse.ArgumentParser(prog="python -m training.sim.render",
                                 description="Render a rollout of the simulated world to MP4 (ball trail drawn).")
    ap.add_argument("--out", type=Path, required=True, help="the MP4 file to write")
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-aero", action="store_true", help="the paper's ball: no drag, no Magnus")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=360)
    args = ap.parse_args(argv)
    setup_logging()
    env = TableTennisEnv(EnvConfig(num_envs=1, seed=args.seed, aero=not args.no_aero, launch_pool=16,
                                   max_time=1e9))
    path = render_rollout(env, args.out, args.seconds, width=args.width, height=args.height)
    log.info("wrote %s", path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
