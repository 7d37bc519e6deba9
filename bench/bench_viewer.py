"""Benchmark of the browser viewer: live loop against real time, and the page in Chromium.

    python bench/bench_viewer.py [--steps 600] [--skills CHECKPOINTS | --agent interception] [--figures docs/results/figures]

Live loop (no browser): ``LiveSession.step`` (one 30 Hz control step: four 120 Hz
physics steps of world.env, the analytic ball against the person's blade, the
referee, the agent's action) over --steps steps of scripted play (a person that
follows the ball; a new serve whenever a point ends), paced at one step per 33 ms of
the wall clock as the server paces them (the interception agent's plans are made in
a worker process meanwhile: its CPU is printed apart), beside the raw limit measured
in the same run: ``TableTennisEnv.step`` alone on the same one-world env holding the
default pose, a launch every 90 steps. The budget is 33.3 ms per step (real time).

Page (headless Chromium over DevTools, WebGL on SwiftShader, 960x540; the server as
``python -m viewer`` in its own process): ready time (navigation start to the world
drawn and the artifact list filled) beside a bare page that only loads three.js and
draws an empty frame; the replay frame rate of a 1-minute recorded match (frames drawn
per second over --replay-seconds of it) beside the bare page's frame rate (the browser's
own ceiling), each twice: as the display paces it (60 Hz at most) and with Chromium's
frame-rate limit and vsync off (as fast as the page draws: how far above 60 it could
go), and the CPU ms of all of the
browser's processes per drawn frame beside the bare page's (frame rates stop at the
display's 60 Hz, the CPU per frame does not); input to paddle latency (a
pointer event's timestamp to the first frame drawn after the server's answer), with
the answer's round trip and the frame interval. Each page figure is the median of
--rounds fresh pages. On a shared machine other processes slow every figure: read
the raw limits beside them.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from viewer import live  # noqa: E402
from viewer.browser import Browser, find_chromium  # noqa: E402
from world import humanoid  # noqa: E402
from world.env import TableTennisEnv  # noqa: E402


def scripted_play(session: live.LiveSession, steps: int, real_time: bool = False) -> list[float]:
    """Step times (s) of ``steps`` steps of a person following the ball; with
    ``real_time`` one step per control period of the wall clock, as the server
    runs them (the interception agent plans in a worker process meanwhile)."""
    times = []
    next_time = time.perf_counter()
    for _ in range(steps):
        if not session.in_play:
            session.serve()
        b, v = session.env.ball.pos[0], session.env.ball.vel[0]
        session.set_pointer(-b[1] / live.REACH_Y, 2 * (b[2] - live.REACH_Z[0]) / (live.REACH_Z[1] - live.REACH_Z[0]) - 1)
        session.set_swing(b[0] > 1.0 and v[0] > 0)
        t = time.perf_counter()
        session.step()
        times.append(time.perf_counter() - t)
        if real_time:
            next_time += session.env.control_dt
            time.sleep(max(0.0, next_time - time.perf_counter()))
    return times


def worker_cpu_seconds(session: live.LiveSession) -> float:
    """CPU seconds of the agent's planning worker processes so far (Linux /proc), 0 without one."""
    pool = getattr(session.controller, "pool", None)
    total = 0.0
    for pid in (getattr(pool, "_processes", None) or {}):
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def bench_live(steps: int, skills, agent: str = "still") -> tuple[live.LiveSession, dict]:
    session = live.LiveSession(skills=skills, seed=0, agent=agent)
    cpu, worker = time.process_time(), worker_cpu_seconds(session)
    play = np.array(scripted_play(session, steps, real_time=True))
    cpu, worker = time.process_time() - cpu, worker_cpu_seconds(session) - worker
    env = TableTennisEnv(session.env.cfg)   # the same world without the viewer: physics, ball, referee
    hold = torch.tensor(humanoid.DEFAULT_POSE, dtype=torch.float32)[None]
    raw = []
    for k in range(steps):
        if k % 90 == 0:
            env.reset()
        t = time.perf_counter()
        env.step(hold)
        raw.append(time.perf_counter() - t)
    raw = np.array(raw)
    session.close()
    return session, {"steps": steps, "agent": session.controller_name, "step_ms_median": 1e3 * np.median(play),
                     "step_ms_p99": 1e3 * np.percentile(play, 99), "cpu_ms_per_step": 1e3 * cpu / steps,
                              "planner_cpu_ms_per_step": 1e3 * worker / steps,
                              "steps_over_budget": int((play > env.control_dt).sum()),
                     "raw_env_step_ms_median": 1e3 * np.median(raw), "budget_ms": 1e3 * env.control_dt,
                     "points": sum(session.score),
                     "valid_returns": int(sum(max(0, b["returns"] - a["returns"])
                                              for a, b in zip(session.frames, session.frames[1:])))}


def browser_cpu_seconds(browser: Browser) -> float:
    """CPU seconds so far of every process of this Chromium (renderer, GPU: SwiftShader,
    compositor), found by its own profile folder on their command lines (Linux /proc)."""
    found = subprocess.run(["pgrep", "-f", str(browser.profile)], capture_output=True, text=True).stdout.split()
    total = 0.0
    for pid in found:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue    # a helper process that has just ended
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def cpu_per_frame(browser: Browser, frames_expression: str, seconds: float = 2.0) -> float:
    """The browser's CPU ms per drawn frame over a few seconds: unlike the frame rate it
    does not stop at the display's 60 Hz, and two cores give 33 ms per frame at 60."""
    cpu, frames = browser_cpu_seconds(browser), browser.evaluate(frames_expression)
    time.sleep(seconds)
    cpu, frames = browser_cpu_seconds(browser) - cpu, browser.evaluate(frames_expression) - frames
    return 1e3 * cpu / max(1, frames)


# Chromium without its frame-rate limit and vsync: requestAnimationFrame runs as fast as the
# page can draw, so the replay's rate says how far above the display's 60 Hz it could go
UNCAPPED = ("--disable-frame-rate-limit", "--disable-gpu-vsync")


def frames_per_second(browser: Browser, frames_expression: str, seconds: float) -> float:
    """Frames drawn per second of the wall clock over ``seconds``."""
    frames, start = browser.evaluate(frames_expression), time.perf_counter()
    time.sleep(seconds)
    return (browser.evaluate(frames_expression) - frames) / (time.perf_counter() - start)


def open_replay(page: Browser, address: str, scale: str) -> None:
    """The viewer page on the 1-minute recorded match, broadcast view, once the auto
    resolution has settled."""
    page.open(address + ("" if scale == "auto" else f"?scale={scale}"))
    page.wait_for("window.viewer && window.viewer.readyMs")
    number = page.evaluate("(async () => (await window.viewer.loadArtifactList())"
                           ".findIndex(a => a.kind === 'rally_recording'))()")
    page.evaluate(f"window.viewer.openArtifact({number}).then(() => true)")
    page.evaluate("window.viewer.world.setView('broadcast'), true")
    time.sleep(3.5)     # auto resolution may step down twice, once a second


def page_figures(address: str, rounds: int, figures: Path | None, scale: str = "auto",
                 replay_seconds: float = 10.0) -> dict:
    out = {k: [] for k in ("ready_ms", "bare_ready_ms", "replay_fps", "replay_fps_uncapped", "render_ms",
                           "pixel_ratio", "pixel_ratio_uncapped", "draw_calls", "browser_cpu_ms_per_frame",
                           "bare_fps", "bare_fps_uncapped", "bare_cpu_ms_per_frame", "latency_ms", "ack_ms",
                           "frame_ms")}
    for r in range(rounds):
        with Browser() as bare:
            bare.open(address + "static/bare.html")
            out["bare_ready_ms"].append(bare.wait_for("window.readyMs"))
            time.sleep(1.0)
            out["bare_cpu_ms_per_frame"].append(cpu_per_frame(bare, "window.framesDrawn"))
            out["bare_fps"].append(frames_per_second(bare, "window.framesDrawn", 3.0))
        with Browser(flags=UNCAPPED) as bare:
            bare.open(address + "static/bare.html")
            bare.wait_for("window.readyMs")
            time.sleep(1.0)
            out["bare_fps_uncapped"].append(frames_per_second(bare, "window.framesDrawn", 3.0))
        with Browser(flags=UNCAPPED) as page:
            open_replay(page, address, scale)
            out["replay_fps_uncapped"].append(frames_per_second(page, "window.viewer.stats.frames", replay_seconds))
            out["pixel_ratio_uncapped"].append(page.evaluate("window.viewer.world.renderer.getPixelRatio()"))
        with Browser() as page:
            open_replay(page, address, scale)
            out["ready_ms"].append(page.evaluate("window.viewer.readyMs"))
            out["replay_fps"].append(frames_per_second(page, "window.viewer.stats.frames", replay_seconds))
            out["render_ms"].append(page.evaluate("window.viewer.stats.renderMs"))
            out["pixel_ratio"].append(page.evaluate("window.viewer.world.renderer.getPixelRatio()"))
            out["draw_calls"].append(page.evaluate("window.viewer.world.renderer.info.render.calls"))
            out["browser_cpu_ms_per_frame"].append(cpu_per_frame(page, "window.viewer.stats.frames"))
            if figures and r == 0:
                page.screenshot(figures / "viewer_replay.png")
                page.evaluate("window.viewer.openArtifact(0).then(() => true)")
                page.evaluate("window.viewer.world.setView('side'), true")
                time.sleep(0.6)
                page.screenshot(figures / "viewer_motion.png")
            page.evaluate("window.viewer.setMode('live').then(() => true)")
            page.wait_for("window.viewer.live.last !== null")
            for i in range(20):
                page.mouse("mouseMoved", 240 + 24 * i, 200 + 6 * (i % 5))
                time.sleep(0.15)
            out["latency_ms"].append(float(np.median(page.evaluate("window.viewer.live.latencies"))))
            out["ack_ms"].append(float(np.median(page.evaluate("window.viewer.live.acks"))))
            out["frame_ms"].append(float(np.median(page.evaluate("window.viewer.stats.intervals"))))
            if figures and r == 0:
                page.key("keyDown", "Enter")
                time.sleep(0.7)
                page.screenshot(figures / "viewer_live.png")
    return {k: float(np.median(v)) for k, v in out.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--skills", type=Path, default=None, help="a train-skills folder: the agent uses its controllers")
    ap.add_argument("--agent", choices=("still", "interception"), default="still",
                    help="without --skills: the untrained pose or the planned strokes")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--figures", type=Path, default=None, help="write the screenshots here (from the first scale)")
    ap.add_argument("--replay-seconds", type=float, default=10.0,
                    help="how long each replay frame rate is counted (the match is 60 s long)")
    ap.add_argument("--scales", nargs="+", default=["auto"],
                    help="page resolution: auto (lowered a quarter at a time, down to half, under 55 frames/s) or a pixel ratio, e.g. 1 0.5")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"load average before: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    session, live_fig = bench_live(args.steps, args.skills, args.agent)
    print("live loop:", json.dumps({k: round(v, 2) if isinstance(v, float) else v for k, v in live_fig.items()}))
    if find_chromium() is None:
        print("no Chromium: page figures skipped")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "data"
        from training.skills.motions import synthetic_library
        synthetic_library(data / "motions", skills=("forehand_drive",), motions_per_skill=1, n_frames=60)
        minute = live.LiveSession(seed=1)
        scripted_play(minute, 1800)                       # 1 minute at 30 frames/s
        minute.save(data / "recordings" / "match_1min.json")
        server = subprocess.Popen([sys.executable, "-m", "viewer", "--data", str(data), "--out", str(Path(tmp) / "out"),
                                   "--port", "0"], stdout=subprocess.PIPE, text=True, cwd=ROOT,
                                  env={**os.environ, "PYTHONPATH": str(ROOT), "TT_PROGRESS": "0"})
        try:
            address = server.stdout.readline().split()[2]
            if args.figures:
                args.figures.mkdir(parents=True, exist_ok=True)
            pages = {scale: page_figures(address, args.rounds, args.figures if i == 0 else None, scale,
                                         args.replay_seconds)
                     for i, scale in enumerate(args.scales)}
            with urllib_open(address + "api/stats") as reply:
                stats = json.load(reply)
        finally:
            server.terminate()
            server.wait(timeout=20)
    for scale, page in pages.items():
        print(f"page, scale {scale} (median of {args.rounds} pages):", json.dumps({k: round(v, 1) for k, v in page.items()}))
    print("server live loop during the page runs:", json.dumps({k: round(v, 2) if isinstance(v, float) else v
                                                                for k, v in stats.items()}))
    print(f"load average after: {os.getloadavg()[0]:.1f}")
    return 0


def urllib_open(url):
    import urllib.request
    return urllib.request.urlopen(url, timeout=10)


if __name__ == "__main__":
    raise SystemExit(main())
