"""The viewer's local web server: the page, the scene, replay tracks and live play.

One websockets server answers both plain HTTP (the page's files and a small JSON API)
and the live-play WebSocket at /ws:

    GET /                   the page (viewer/static/index.html)
    GET /static/<name>      the page's own files and the three.js copy (vendor/)
    GET /api/scene          bodies and geoms of the world (world_view.describe)
    GET /api/artifacts      the replayable entries (artifacts.find), by number
    GET /api/track?id=N     entry N's frames (artifacts.track)
    GET /api/stats          the live loop's measured step times and late steps
    WS  /ws                 live play: pointer, swing, serve, restart, save; export (a rally to MP4)

Nothing the page sends names a file: entries are asked for by number, recordings are
written under the --out folder with names the server makes.
"""
from __future__ import annotations

import asyncio
import json
import logging
import mimetypes
import time
from http import HTTPStatus
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import numpy as np
from websockets.asyncio.server import serve
from websockets.exceptions import ConnectionClosed
from websockets.datastructures import Headers
from websockets.http11 import Response

from core.safe_paths import safe_name
from data_schemas import base
from world.referee import AGENT, OPP
from viewer import artifacts, world_view
from viewer.live import PLANE_X, REACH_Y, REACH_Z, LiveSession

log = logging.getLogger("viewer.server")
STATIC = Path(__file__).resolve().parent / "static"


def _response(status: int, body: bytes, content_type: str) -> Response:
    headers = Headers([("Content-Type", content_type), ("Content-Length", str(len(body))),
                       ("Cache-Control", "no-store"), ("Connection", "close")])
    return Response(status, HTTPStatus(status).phrase, headers, body)


def _json(doc, status: int = 200) -> Response:
    return _response(status, json.dumps(doc, separators=(",", ":")).encode(), "application/json")


def static_file(name: str) -> Path | None:
    """The file under STATIC that ``name`` names, or None (no way out of the folder)."""
    if not name or "\\" in name or name.startswith("/"):
        return None
    path = (STATIC / name).resolve()
    if STATIC not in path.parents or not path.is_file():
        return None
    return path


class ViewerServer:
    def __init__(self, entries: list, out_dir: Path, skills: Path | None = None, seed: int = 0, agent: str = "still",
                 strategy_run: Path | None = None,
                 host: str = "127.0.0.1", port: int = 8765):
        self.entries, self.out_dir = list(entries), Path(out_dir)
        self.skills, self.seed, self.host, self.port = skills, seed, host, port
        self.agent, self.strategy_run = agent, strategy_run
        self.model = world_view.build_model()
        self.scene_doc = world_view.describe(self.model)
        self.poser = world_view.Poser(self.model)
        self.live_poser = world_view.Poser(self.model)
        self.tracks: dict[int, dict] = {}
        self.session: LiveSession | None = None
        self.live_clients: set = set()
        self.live_task: asyncio.Task | None = None
        self.late_steps = 0
        self.behind: list[float] = []    # s each step started after its time (the loop's lateness)
        self.server = None

    # ------------------------------------------------------------------ HTTP
    def _new_session(self) -> LiveSession:
        """The live table, built off the event loop (the world and controllers take a moment)."""
        from viewer.live import load_strategy
        strategy = load_strategy(self.strategy_run) if self.strategy_run is not None else None
        return LiveSession(self.skills, self.seed, 4, self.agent, strategy)

    def process_request(self, connection, request):
        url = urlsplit(request.path)
        if url.path == "/ws":
            return None   # the WebSocket handshake goes on
        if url.path in ("/", "/index.html"):
            return self._file(STATIC / "index.html")
        if url.path.startswith("/static/"):
            path = static_file(url.path[len("/static/"):])
            return self._file(path) if path else _json({"error": "no such file"}, 404)
        if url.path == "/api/scene":
            return _json(self.scene_doc)
        if url.path == "/api/artifacts":
            return _json([e.as_dict(i) for i, e in enumerate(self.entries)])
        if url.path == "/api/stats":
            return _json(self.stats())
        if url.path == "/api/track":
            return self._track(parse_qs(url.query).get("id", [""])[0])
        return _json({"error": "not found"}, 404)

    def _file(self, path: Path) -> Response:
        kind = "text/javascript" if path.suffix == ".js" else (mimetypes.guess_type(path.name)[0] or "application/octet-stream")
        return _response(200, path.read_bytes(), kind)

    def _track(self, text: str) -> Response:
        if not text.isdigit() or int(text) >= len(self.entries):
            return _json({"error": f"no artifact number {text[:20]!r}"}, 404)
        number = int(text)
        if number not in self.tracks:
            try:
                self.tracks[number] = artifacts.track(self.entries[number], self.poser)
            except (base.SchemaError, ValueError, OSError) as exc:
                return _json({"error": str(exc).splitlines()[0]}, 422)
        return _json(self.tracks[number])

    def stats(self) -> dict:
        steps = np.array(self.session.step_seconds[-3000:]) if self.session else np.zeros(0)
        return {"steps": int(steps.size), "step_ms_mean": float(steps.mean() * 1e3) if steps.size else None,
                "step_ms_p99": float(np.percentile(steps, 99) * 1e3) if steps.size else None,
                "late_steps": self.late_steps,
                "behind_ms_p50": float(np.percentile(self.behind[-3000:], 50) * 1e3) if self.behind else None,
                "behind_ms_p99": float(np.percentile(self.behind[-3000:], 99) * 1e3) if self.behind else None,
                "control_hz": 1.0 / self.session.env.control_dt if self.session else None}

    # ------------------------------------------------------------------ live play
    async def handler(self, socket):
        try:
            async for text in socket:
                try:
                    message = json.loads(text)
                except ValueError:
                    continue
                if isinstance(message, dict):
                    await self._on_message(socket, message)
        except ConnectionClosed:
            pass   # a page closed without a goodbye: nothing to clean up but its place in the loop
        finally:
            self.live_clients.discard(socket)

    async def _on_message(self, socket, message: dict) -> None:
        kind = message.get("type")
        if kind == "export":
            await self._export(socket, message.get("id"))
            return
        if kind == "live":
            if self.session is None:
                self.session = await asyncio.to_thread(self._new_session)
            self.live_clients.add(socket)
            if self.live_task is None or self.live_task.done():
                self.live_task = asyncio.create_task(self._live_loop())
            await socket.send(json.dumps({"type": "live", "controller": self.session.controller_name,
                                          "fps": 1.0 / self.session.env.control_dt,
                                          "paddle_quat": world_view.flat(world_view.quat_of(self.session.paddle.rotation)),
                                          # the pointer's map onto the blade's plane: the page draws
                                          # the blade there at once, before the server's answer
                                          "pointer_map": {"plane_x": PLANE_X, "reach_y": REACH_Y,
                                                          "reach_z": list(REACH_Z)}}))
            return
        session = self.session
        if session is None:
            return
        if kind == "pointer":
            pos = session.set_pointer(_number(message.get("u")), _number(message.get("v")), int(_number(message.get("seq"))))
            # the blade's new target, at once: the page draws it without waiting for a step
            await socket.send(json.dumps({"type": "paddle", "pos": world_view.flat(pos), "seq": session.paddle.seq}))
        elif kind == "swing":
            session.set_swing(bool(message.get("on")))
        elif kind == "serve" and not session.in_play:
            session.serve()
        elif kind == "restart":
            session.restart()
        elif kind == "save":
            await self._save(socket)

    async def _save(self, socket) -> None:
        path = self.out_dir / f"rally_{time.strftime('%Y%m%d-%H%M%S')}.json"
        try:
            inputs = [self.skills / "mixer" / "final.json"] if self.skills and (self.skills / "mixer" / "final.json").is_file() else []
            saved = await asyncio.to_thread(self.session.save, path, inputs)
        except (ValueError, OSError) as exc:
            await socket.send(json.dumps({"type": "error", "text": str(exc).splitlines()[0]}))
            return
        self.entries.extend(artifacts.entries_of(saved))
        await socket.send(json.dumps({"type": "saved", "file": saved.name, "id": len(self.entries) - 1}))

    async def _export(self, socket, number) -> None:
        """A recorded rally to MP4 under --out (the server names the file)."""
        from viewer.export import export_mp4
        if not isinstance(number, int) or not 0 <= number < len(self.entries) \
                or self.entries[number].kind != "rally_recording":
            await socket.send(json.dumps({"type": "error", "text": "only a rally recording exports to MP4"}))
            return
        entry = self.entries[number]
        target = self.out_dir / f"{safe_name(entry.path.stem)}.mp4"
        try:
            done = await asyncio.to_thread(export_mp4, entry.path, target)
        except (ValueError, OSError, RuntimeError) as exc:
            await socket.send(json.dumps({"type": "error", "text": str(exc).splitlines()[0]}))
            return
        await socket.send(json.dumps({"type": "exported", "file": str(done)}))

    def _live_message(self, frame: dict) -> str:
        poser = self.live_poser
        poser.set_player(AGENT, frame["root_pos"], frame["root_quat"], frame["dof_pos"])
        poser.set_player(OPP, world_view.HIDDEN_ROOT)
        poses = poser.poses(frame["ball"])
        s = self.session
        return json.dumps({"type": "frame", "t": round(frame["t"], 4), "poses": world_view.flat(poses),
                           "paddle": world_view.flat(frame["paddle"]), "ball_vel": world_view.flat(frame["ball_vel"]),
                           "score": frame["score"],
                           "returns": frame["returns"], "seq": frame["seq"], "in_play": s.in_play,
                           "message": s.message, "server": "agent" if s.server == AGENT else "you"})

    async def _live_loop(self) -> None:
        """Step the session in real time while a page plays; a step later than 0.25 s
        (the machine was busy) restarts the clock rather than running to catch up."""
        loop = asyncio.get_running_loop()
        dt = self.session.env.control_dt
        next_time = loop.time()
        while self.live_clients:
            self.behind.append(max(0.0, loop.time() - next_time))
            frame = self.session.step()
            text = self._live_message(frame)
            for socket in list(self.live_clients):
                try:
                    await socket.send(text)
                except ConnectionClosed:   # a page that went away
                    self.live_clients.discard(socket)
            next_time += dt
            delay = next_time - loop.time()
            if delay < -0.25:
                self.late_steps += 1
                next_time = loop.time()
            await asyncio.sleep(max(0.0, delay))

    # ------------------------------------------------------------------ running
    async def start(self) -> str:
        self.server = await serve(self.handler, self.host, self.port, process_request=self.process_request,
                                  max_size=1 << 16)
        port = self.server.sockets[0].getsockname()[1]
        return f"http://{self.host}:{port}/"

    async def close(self) -> None:
        if self.live_task is not None:
            self.live_clients.clear()
            await asyncio.gather(self.live_task, return_exceptions=True)
        if self.server is not None:
            self.server.close()
            await self.server.wait_closed()
        if self.session is not None:
            self.session.close()


def _number(value) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return 0.0
    return number if np.isfinite(number) else 0.0
