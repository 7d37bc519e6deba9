"""The 3D fit's independent stretches on two cores.

The stretches between the track's sure cuts (given hit times, kinks that
cannot be a bounce) are solved independently (``reconstruct_ball_3d``'s
``solve``), one after another in one process; with ``jobs`` 2 a forked child
(``os.fork``: it has every module and the track already, so it starts in
milliseconds, where a fresh process would import scipy again) takes some of
them. Both processes take stretches from one queue, the longest first: a
pipe holding the stretches' numbers, 4 bytes each, written before the fork
(a read of 4 bytes takes one number whole, whichever process reads it). The
child sends each stretch's result back as plain bytes (``encode_fits``: the
fits' numbers, float64 bit for bit; nothing is unpickled), so the result is
the same as one process's. The log records of every stretch (both
processes') are held and given to the logging system in the stretches'
order once all are done: the same lines as one process writes, in the same
order. A child that fails or dies: one logged line, its stretches without a
result are solved in this process (the same result). Memory: the child
shares this process's pages until it writes to them, and exits when the
queue is empty.
"""
from __future__ import annotations

import dataclasses
import logging
import os
import struct
from typing import Callable

import numpy as np

from pipeline.video_annotation.ball3d.flight_fit import FlightFit

log = logging.getLogger("pipeline.video_annotation.ball3d.parallel")

CAPTURED = "pipeline.video_annotation.ball3d"   # the loggers whose records a stretch holds
_TASK = struct.Struct("<i")
_HEAD = struct.Struct("<iI")                       # stretch number, payload bytes
_SEG = struct.Struct("<iiB")                       # start, stop, has a fit
_FIT = struct.Struct("<iiddBiB")                   # k, observations, ok_fraction, cost, plausible, bounces, low
_REC = struct.Struct("<idII")                      # level, created, name bytes, message bytes


@dataclasses.dataclass
class Stats:
    """What the last ``solve_stretches`` did: stretches solved in the child,
    its CPU seconds (user + system, from its rusage), and whether it failed."""
    child_stretches: int = 0
    child_cpu_s: float = 0.0
    child_failed: bool = False


LAST = Stats()


# ------------------------------------------------------------------ encoding
def encode_fits(segs: list, records: list) -> bytes:
    """A stretch's segments ([start, stop, FlightFit | None]) and its log
    records ((level, created, logger name, message)) as bytes."""
    out = [struct.pack("<I", len(segs))]
    for a, b, f in segs:
        out.append(_SEG.pack(int(a), int(b), f is not None))
        if f is None:
            continue
        k, m = len(f.cov), len(f.resid)
        out.append(_FIT.pack(k, m, f.ok_fraction, f.cost, bool(f.plausible), int(f.bounces), bool(f.low)))
        for arr, n in ((f.state, 9), (f.cov, k * k), (f.resid, m)):
            a64 = np.ascontiguousarray(arr, "<f8").reshape(-1)
            if a64.size != n:
                raise ValueError(f"a fit's array has {a64.size} values, {n} expected")
            out.append(a64.tobytes())
    out.append(struct.pack("<I", len(records)))
    for level, created, name, message in records:
        nb, mb = name.encode(), message.encode()
        out += [_REC.pack(level, created, len(nb), len(mb)), nb, mb]
    return b"".join(out)


def decode_fits(data: bytes) -> tuple[list, list]:
    """``encode_fits``'s (segments, records) from its bytes (ValueError if short or long)."""
    pos = 0

    def take(n):
        nonlocal pos
        if pos + n > len(data):
            raise ValueError("a stretch's result is cut short")
        pos += n
        return data[pos - n:pos]

    def floats(n):
        return np.frombuffer(take(8 * n), "<f8").astype(float)

    segs = []
    for _ in range(struct.unpack("<I", take(4))[0]):
        a, b, has = _SEG.unpack(take(_SEG.size))
        f = None
        if has:
            k, m, ok, cost, plausible, bounces, low = _FIT.unpack(take(_FIT.size))
            state, cov, resid = floats(9), floats(k * k).reshape(k, k), floats(m)
            f = FlightFit(state, cov, resid, ok, bool(plausible), cost, bounces, bool(low))
        segs.append([a, b, f])
    records = []
    for _ in range(struct.unpack("<I", take(4))[0]):
        level, created, nn, nm = _REC.unpack(take(_REC.size))
        records.append((level, created, take(nn).decode(), take(nm).decode()))
    if pos != len(data):
        raise ValueError("a stretch's result has bytes left over")
    return segs, records


# ------------------------------------------------------------------ log records
class _Hold(logging.Handler):
    """Holds the records of the ball3d loggers while a stretch is solved."""

    def __init__(self):
        super().__init__(logging.NOTSET)
        self.records: list[logging.LogRecord] = []

    def emit(self, record):
        self.records.append(record)


def _held(fn, task):
    """fn(task) with the ball3d loggers' records held: (result, records)."""
    logger = logging.getLogger(CAPTURED)
    hold, propagate = _Hold(), logger.propagate
    logger.addHandler(hold)
    logger.propagate = False
    try:
        return fn(task), hold.records
    finally:
        logger.removeHandler(hold)
        logger.propagate = propagate


def _release(records) -> None:
    """Hand held records to the ball3d logger's handlers and up, as their
    logging would have (the child's are rebuilt: logger name, level, time,
    message)."""
    logger = logging.getLogger(CAPTURED)
    for r in records:
        if not isinstance(r, logging.LogRecord):
            level, created, name, message = r
            r = logging.makeLogRecord({"name": name, "levelno": level, "levelname": logging.getLevelName(level),
                                       "msg": message, "created": created,
                                       "msecs": (created - int(created)) * 1000})
        logger.handle(r)


# ------------------------------------------------------------------ the queue
def _read_exact(fd: int, n: int) -> bytes:
    """n bytes from fd, b'' at its end (a stream cut short is what is there)."""
    chunks, got = [], 0
    while got < n:
        b = os.read(fd, n - got)
        if not b:
            break
        chunks.append(b)
        got += len(b)
    return b"".join(chunks)


def _take(fd: int):
    b = os.read(fd, _TASK.size)
    return _TASK.unpack(b)[0] if len(b) == _TASK.size else None


def _collect(fd: int, results: dict) -> None:
    """The child's results from its pipe until it closes (or a record is cut short)."""
    while len(head := _read_exact(fd, _HEAD.size)) == _HEAD.size:
        i, n = _HEAD.unpack(head)
        payload = _read_exact(fd, n)
        if len(payload) < n:
            return
        try:
            results[i] = decode_fits(payload)
        except ValueError as exc:
            log.warning("3D fit: the second process's result for stretch %d is unreadable (%s)", i, exc)
            return
        LAST.child_stretches += 1


def solve_stretches(tasks: list, solve: Callable, size: Callable, jobs: int = 1) -> list:
    """[solve(t) for t in tasks] (each a list of [start, stop, FlightFit | None]),
    with ``jobs`` >= 2 shared with a forked child (module doc) when at least
    two tasks are worth it (size(t) > 0: a stretch to fit); the same result."""
    global LAST
    LAST = Stats()
    work = sorted((i for i, t in enumerate(tasks) if size(t) > 0), key=lambda i: (-size(tasks[i]), i))
    # (the queue is written whole before the fork: at most PIPE_BUF bytes, so in one piece)
    if jobs < 2 or len(work) < 2 or len(work) * _TASK.size > 4096 or not hasattr(os, "fork"):
        return [solve(t) for t in tasks]
    results: dict[int, tuple] = {}
    queue_r, queue_w = os.pipe()
    res_r, res_w = os.pipe()
    os.write(queue_w, b"".join(_TASK.pack(i) for i in work))
    os.close(queue_w)
    try:
        # (the child runs the fit alone: it needs no lock another thread of this process may
        # hold at the fork, and logging re-creates its own locks in a forked child)
        pid = os.fork()
    except OSError as exc:
        log.warning("3D fit: no second process (%s); every stretch fitted here", exc)
        pid = -1
    if pid == 0:                                    # the child: stretches from the queue until it is empty
        code = 1
        try:
            os.close(res_r)
            while (i := _take(queue_r)) is not None:
                segs, records = _held(solve, tasks[i])
                payload = encode_fits(segs, [(r.levelno, r.created, r.name, r.getMessage()) for r in records])
                data = _HEAD.pack(i, len(payload)) + payload
                view = memoryview(data)
                while view:
                    view = view[os.write(res_w, view):]
            code = 0
        except BaseException:                       # noqa: BLE001 - the parent solves what is left
            code = 1
        finally:
            os._exit(code)                          # no interpreter shutdown: the parent's files and threads are its own
    os.close(res_w)
    waited = pid <= 0
    try:
        if pid > 0:
            while (i := _take(queue_r)) is not None:
                results[i] = _held(solve, tasks[i])
            _collect(res_r, results)
            _, status, usage = os.wait4(pid, 0)
            waited = True
            LAST.child_cpu_s = usage.ru_utime + usage.ru_stime
            if os.waitstatus_to_exitcode(status) != 0:
                LAST.child_failed = True
                log.warning("3D fit: the second process exited with status %d; its stretches fitted here",
                            os.waitstatus_to_exitcode(status))
    finally:
        os.close(queue_r)
        os.close(res_r)
        if not waited:                  # this process failed first: end the child, leave no zombie
            os.kill(pid, 9)
            os.waitpid(pid, 0)
    out = []
    for i, t in enumerate(tasks):
        if i in results:
            segs, records = results[i]
            _release(records)
        else:
            segs = solve(t)
        out.append(segs)
    return out
