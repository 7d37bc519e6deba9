"""``python -m viewer``: start the viewer's server, or export a recording to MP4."""
from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
from pathlib import Path

from core.cli import InputError, run_main
from core.paths import data_root

log = logging.getLogger("viewer")


def _serve_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m viewer",
        description="A local web viewer of the simulated world: replay artifacts (reference motions, "
                    "evaluation cases, rally recordings) and play against the agent. Prints its address.",
        epilog="'python -m viewer export --help': a rally recording to MP4; 'python -m viewer match --help': "
               "record a physics match of two agents. Keys and modes: docs/viewer.md.")
    _serve_args(ap)
    return ap


def _match_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m viewer match",
                                 description="Record a physics match of two agents for the replay.")
    ap.add_argument("--skills", type=Path, required=True, help="a train-skills output folder (both players)")
    ap.add_argument("--run", type=Path, default=None,
                    help="a training.strategy.train folder: the agent plays its last competition iteration "
                         "(default: random strategies)")
    ap.add_argument("--points", type=int, default=3)
    ap.add_argument("--out", type=Path, required=True, help="the rally_recording .json to write")
    ap.add_argument("--seed", type=int, default=0)
    return ap


def _export_parser() -> argparse.ArgumentParser:
    export = argparse.ArgumentParser(prog="python -m viewer export", description="Render a rally recording to MP4.")
    export.add_argument("--recording", type=Path, required=True, help="a rally_recording .json")
    export.add_argument("--out", type=Path, required=True, help="the MP4 file to write")
    export.add_argument("--width", type=int, default=640)
    export.add_argument("--height", type=int, default=360)
    return export


def _serve_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--data", type=Path, default=None,
                    help="the DATA folder to find artifacts in (default: $TT_DATA or ./data)")
    ap.add_argument("--open", type=Path, action="append", default=[], metavar="FILE",
                    help="an artifact to list as well (motion_library, reference_motion, eval_cases, rally_recording)")
    ap.add_argument("--out", type=Path, default=None,
                    help="where recordings are saved (default: DATA/recordings)")
    ap.add_argument("--skills", type=Path, default=None,
                    help="a train-skills output folder for --agent trained (default: DATA/checkpoints/skills)")
    ap.add_argument("--run", type=Path, default=None,
                    help="a training.strategy.train run: its strategy chooses the agent's strokes in live play")
    ap.add_argument("--agent", choices=("interception", "trained", "still"), default="interception",
                    help="who plays the person: the planned strokes (no checkpoints), the trained "
                         "controllers of --skills, or the untrained default pose")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8765, help="0 picks a free port")
    ap.add_argument("--seed", type=int, default=0, help="the serves' random draws")


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = argv[0] if argv and argv[0] in ("export", "match") else "serve"
    parser = {"export": _export_parser, "match": _match_parser, "serve": _serve_parser}[command]()
    args = parser.parse_args(argv[1:] if command != "serve" else argv)
    from core.log import setup_logging
    setup_logging()
    if command == "match":
        from viewer.match import record_match
        if not (args.skills / "mixer" / "final.json").is_file():
            raise InputError(f"{args.skills}: no mixer/final.json (a train-skills output folder)")
        if args.out.suffix != ".json":
            raise InputError(f"{args.out}: a recording ends in .json")
        print(f"wrote {record_match(args.skills, args.out, args.points, args.run, args.seed)}")
        return 0
    if command == "export":
        from viewer.export import export_mp4
        if not args.recording.is_file():
            raise InputError(f"{args.recording}: no such recording")
        if args.out.suffix.lower() != ".mp4":
            raise InputError(f"{args.out}: the output must end in .mp4")
        print(f"wrote {export_mp4(args.recording, args.out, args.width, args.height)}")
        return 0
    return asyncio.run(_serve(args))


async def _serve(args) -> int:
    from viewer import artifacts, assets
    from viewer.server import ViewerServer
    data = args.data or data_root()
    skills = None
    if args.agent == "trained":
        skills = args.skills or data / "checkpoints" / "skills"
        if not (skills / "mixer" / "final.json").is_file():
            raise InputError(f"{skills}: no mixer/final.json (a train-skills output folder, for --agent trained)")
    entries = artifacts.find(data, args.open, warn=log.warning)
    if not assets.installed():
        raise InputError(f"three.js is not installed in {assets.VENDOR}: run 'python -m viewer.assets' (make view does)")
    if args.run is not None and not (args.run / "run.json").is_file():
        raise InputError(f"{args.run}: no run.json (a training.strategy.train output folder)")
    server = ViewerServer(entries, args.out or data / "recordings", skills, args.seed, args.agent,
                          args.run, args.host, args.port)
    address = await server.start()
    print(f"viewer at {address}  ({len(entries)} artifacts; agent: {skills or args.agent}; Ctrl-C stops)",
          flush=True)
    stop = asyncio.Event()
    # a terminated server (kill, a supervisor, the bench) closes like Ctrl-C: the live
    # session's planning worker and its queues go with it
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    try:
        await stop.wait()
    finally:
        await server.close()
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
