"""One logging setup and one progress-bar style for every command-line entry."""
from __future__ import annotations

import logging
import os
import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")

_FORMAT = "%(asctime)s %(levelname)-7s %(name)s: %(message)s"


class _TqdmHandler(logging.StreamHandler):
    """Writes log lines through tqdm so they print above a running progress bar."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            tqdm.write(self.format(record), file=sys.stderr)
        except Exception:  # logging must never take the program down
            self.handleError(record)


def setup_logging(verbosity: int = 0) -> None:
    """Configure the root logger once; ``verbosity`` 0 = INFO, 1+ = DEBUG, -1 = WARNING.

    The environment variable TT_LOG_LEVEL (e.g. DEBUG) overrides the verbosity.
    """
    level = {-1: logging.WARNING, 0: logging.INFO}.get(verbosity, logging.DEBUG)
    level = os.environ.get("TT_LOG_LEVEL", logging.getLevelName(level)).upper()
    handler = _TqdmHandler()
    handler.setFormatter(logging.Formatter(_FORMAT, datefmt="%H:%M:%S"))
    logging.basicConfig(level=level, handlers=[handler], force=True)


def progress(items: Iterable[T], desc: str, total: int | None = None, unit: str = "it",
             enabled: bool = True) -> Iterator[T]:
    """A tqdm bar on stderr; silent when stderr is not a terminal unless TT_PROGRESS=1.

    Logs stay readable in CI while an interactive user sees every loop move.
    """
    forced = os.environ.get("TT_PROGRESS")
    disable = not enabled or (forced == "0") or (forced is None and not sys.stderr.isatty())
    return iter(tqdm(items, desc=desc, total=total, unit=unit, disable=disable, dynamic_ncols=True, leave=False))
