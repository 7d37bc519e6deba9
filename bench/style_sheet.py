"""A contact sheet of the interception player's strokes, one row per skill, to see the styles differ.

    python bench/style_sheet.py --motions motion_library.json --out sheet.png [--seed 0]
        [--candidates 8] [--times=-0.4,-0.2,0,0.15] [--size 200]

Per skill: the styled controller (training.skills.interception.style from --motions)
plays ``--candidates`` random launches (world.launch, seeded) in full physics, the skill
commanded; the first ball its paddle hits is drawn (MuJoCo's renderer, world.render) at
the given times from that hit, the world's ball included. The top row is the unstyled
controller on the first skill, for comparison. Bad input exits 2 with one line.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from core.cli import InputError, run_main  # noqa: E402
from data_schemas import base  # noqa: E402
from data_schemas.skills import SKILLS  # noqa: E402
from training.skills import eval as skills_eval  # noqa: E402
from training.skills.interception import style as interception_style  # noqa: E402
from training.skills.interception.controller import InterceptionController, StrokeTiming  # noqa: E402
from world import ball, launch, scene  # noqa: E402
from world.referee import AGENT  # noqa: E402


def camera() -> mujoco.MjvCamera:
    """A three-quarter front view of the agent (it stands behind x = -table/2, facing +x)."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = (scene.AGENT_START[0] + 0.1, scene.AGENT_START[1] - 0.1, -0.05)
    cam.distance, cam.azimuth, cam.elevation = 2.9, 145.0, -12.0
    return cam


def stroke_frames(ctrl, skill: str, launches, env, times, renderer, cam) -> tuple[list, int | None]:
    """Images at ``times`` (s) from the first paddle hit among the launches, and which launch it was."""
    n = env.n
    ctrl.bind(env)
    env.reset(None, ball_state=(launches[0], launches[1], launches[2]))
    ctrl.reset(np.arange(n))
    cmd = torch.full((n,), SKILLS.index(skill), dtype=torch.long)
    target = torch.tensor([[0.8, 0.0]] * n, dtype=torch.float32)
    env.set_targets(0, target.numpy())
    obs = env.observe()[0]
    history, hit_step = [], np.full(n, -1)
    steps = int(2.0 / env.control_dt)
    for k in range(steps):
        res = env.step(ctrl.act(obs, cmd, target))
        history.append([env.get_data(i).qpos.copy() for i in range(n)])
        hit = (res.events["paddle"].numpy() == AGENT) & (hit_step < 0)
        hit_step[hit] = k
        obs = res.obs[0]
    hits = np.flatnonzero(hit_step >= 0)
    if not hits.size:
        return [], None
    world = int(hits[0])
    data = mujoco.MjData(env.model)
    images = []
    for t in times:
        k = int(np.clip(hit_step[world] + round(t / env.control_dt), 0, steps - 1))
        data.qpos[:] = history[k][world]
        mujoco.mj_forward(env.model, data)
        renderer.update_scene(data, camera=cam)
        images.append(renderer.render().copy())
    return images, world


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motions", type=Path, required=True, help="motion_library.json (the styles)")
    ap.add_argument("--out", type=Path, required=True, help="the PNG to write")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--candidates", type=int, default=8, help="random launches tried per skill")
    ap.add_argument("--times", default="-0.4,-0.2,0,0.15", help="s from the paddle hit, comma list")
    ap.add_argument("--size", type=int, default=200, help="pixels per frame (square)")
    a = ap.parse_args(argv)
    if a.out.suffix.lower() != ".png":
        raise InputError(f"{a.out}: --out must be a .png file")
    try:
        times = [float(t) for t in a.times.split(",") if t.strip()]
    except ValueError:
        raise InputError(f"--times: not a comma list of seconds: {a.times!r}") from None
    if not times or a.candidates < 1 or a.size < 32:
        raise InputError("--times needs a time, --candidates at least 1, --size at least 32")
    timing = StrokeTiming()
    try:
        style = interception_style.from_library(a.motions, timing.windup, timing.follow)
    except (FileNotFoundError, ValueError) as e:
        raise InputError(str(e)) from None
    torch.set_num_threads(1)
    hc = skills_eval.HarnessConfig(episodes=a.candidates, num_envs=a.candidates)
    env = skills_eval.make_env(hc, a.seed)
    env.model.vis.global_.offwidth = max(env.model.vis.global_.offwidth, a.size)
    env.model.vis.global_.offheight = max(env.model.vis.global_.offheight, a.size)
    launches = launch.LaunchDistribution().sample(np.random.default_rng([a.seed, 4]), a.candidates, ball.BallParams())
    rows = [("unstyled " + style_skill, InterceptionController(), style_skill)
            for style_skill in list(style.skills)[:1]]
    styled = InterceptionController(style=style)
    rows += [(skill, styled, skill) for skill in style.skills]
    cam = camera()
    sheet, labels = [], []
    with mujoco.Renderer(env.model, a.size, a.size) as renderer:
        for label, ctrl, skill in rows:
            images, world = stroke_frames(ctrl, skill, launches, env, times, renderer, cam)
            if world is None:
                images = [np.full((a.size, a.size, 3), 255, np.uint8)] * len(times)
                label += " (no hit)"
            else:
                label += f" (launch {world})"
            sheet.append(images)
            labels.append(label)
            print(f"{label}", flush=True)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(len(sheet), len(times), figsize=(1.6 * len(times), 1.7 * len(sheet)), squeeze=False)
    for r, (images, label) in enumerate(zip(sheet, labels)):
        for c, image in enumerate(images):
            ax = axes[r, c]
            ax.imshow(image)
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(f"{times[c]:+.2f} s", fontsize=7)
        axes[r, 0].set_ylabel(label.replace(" (", "\n("), fontsize=6)
    fig.suptitle("interception strokes per skill (styled from the motion library), times from the paddle hit",
                 fontsize=7)
    fig.tight_layout()

    def write(tmp):
        from PIL import Image
        import io
        buffer = io.BytesIO()
        fig.savefig(buffer, format="png", dpi=110)
        Image.open(buffer).convert("RGB").quantize(colors=96).save(tmp, format="PNG", optimize=True)

    a.out.parent.mkdir(parents=True, exist_ok=True)
    base.atomic_write_with(a.out, write)
    plt.close(fig)
    print(f"wrote {a.out} ({a.out.stat().st_size / 1000:.0f} kB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
