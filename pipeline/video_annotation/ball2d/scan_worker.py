"""The ball candidates' scan in a process of its own, beside annotate's first pass.

The candidate scan (``candidates.CandidateDetector.scan``: motion, colour and
the compact-object test round every moving blob) is most of the 2D tracker's
time, and it needs neither the camera nor the tracks: only the frames and
where each shot starts. So annotate starts a worker process before its first
pass (``python -m pipeline.video_annotation.ball2d.scan_worker``: a process
that imports only the scan, not annotate) and tells it, as the shot splitter
settles them, which frames are settled, where each shot starts and where a
shot stops looking like the main view (its rest is not scanned). The worker
decodes the video itself and scans each shot's frames as a shot's tracker
would (a fresh detector at the shot's start, a reset at a cut) while annotate
finds the shots and calibrates the tables; the tracker then adopts each
frame's record (``BallTracker.update(..., scan=)``) and does only the camera
gate, the faint search near its tracks, and the tracking.

    feed = ScanFeed(path, width, height)         # the worker starts decoding
    feed.start_shot(k, first_frame); feed.settle(frame); feed.stop_shot(k, frame); feed.end(last_frame)
    record = feed.for_tracker(tracker, k, frame) # ScanRecord, or None: scan here
    feed.close()

Both directions are plain bytes through pipes: the control as fixed-size
structs (written without blocking: annotate never waits on the worker), the records length-prefixed
(``encode`` / ``decode``: float64 numbers and the bit-packed motion mask;
nothing is unpickled), read by a thread into a queue of at most ``ahead``
frames; when it is full the worker blocks on its pipe (memory bounded
whatever the video's length: about 30 kB a frame at 720p). The same frames
(one decoder, decoding the same file) through the same code give the same
records as a scan in the tracker's own process (tests/test_video_ball_scan_worker.py).
A worker that fails or ends early, or a record that is not the frame asked
for, turns the feed off with one logged line: ``get`` returns None from then
on and the tracker scans for itself (its detector kept the past frames, so it
goes on as it would have, and the outputs are the same). A shot the worker
stopped scanning is scanned by its tracker from that frame on.
"""
from __future__ import annotations

import logging
import os
import queue
import struct
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

from pipeline.video_annotation.ball2d.candidates import Candidate, CandidateDetector, ScanRecord

log = logging.getLogger("pipeline.video_annotation.ball2d.scan_worker")

AHEAD = 512               # frames of records the worker may be ahead of the tracker (about 15 MB at 720p)
_HEAD = struct.Struct("<4sqqqq")      # kind, shot, frame, candidates, mask height (then width as the next q)
_START, _CUT, _SCAN, _SKIP, _DONE, _FAIL = b"strt", b"cut ", b"scan", b"skip", b"done", b"fail"
_CAND_FIELDS = 7          # u, v, area, colour, weak, moved, width
_CTRL = struct.Struct("<4sqq")        # control: kind, shot, frame
_SHOT, _STOP, _UPTO, _END = b"shot", b"stop", b"upto", b"end "
_LEN = struct.Struct("<I")            # a record's length before its bytes
_ROOT = Path(__file__).resolve().parents[3]    # the project (the worker imports it from here)


def encode(shot: int, index: int, record: ScanRecord | None) -> bytes:
    """One frame's record as bytes (None: the shot's first frame, no scan)."""
    if record is None:
        return _HEAD.pack(_START, shot, index, 0, 0) + struct.pack("<q", 0)
    if record.cut:
        return _HEAD.pack(_CUT, shot, index, 0, 0) + struct.pack("<q", 0)
    h, w = record.moving.shape
    cands = np.array([(c.u, c.v, c.area, c.colour, c.weak, c.moved, c.width) for c in record.candidates],
                     np.float64).reshape(-1, _CAND_FIELDS)
    mats = np.zeros((3, 2, 3))
    present = np.zeros(3)
    for k, m in enumerate((*record.shifts, record.motion)):
        if m is not None:
            mats[k], present[k] = m, 1.0
    flags = np.array([present[0], present[1], present[2], float(record.panning)])
    return (_HEAD.pack(_SCAN, shot, index, len(cands), h) + struct.pack("<q", w) + flags.tobytes()
            + mats.tobytes() + cands.tobytes() + np.packbits(record.moving > 0).tobytes())


def _mark(kind: bytes, shot: int = 0, index: int = 0, text: str = "") -> bytes:
    return _HEAD.pack(kind, shot, index, 0, 0) + struct.pack("<q", 0) + text.encode()[:500]


def decode(data: bytes) -> tuple[bytes, int, int, ScanRecord | None]:
    """(kind, shot, frame, record) of ``encode``'s bytes (record None for a shot's first frame)."""
    kind, shot, index, n, h = _HEAD.unpack_from(data)
    (w,) = struct.unpack_from("<q", data, _HEAD.size)
    if kind in (_START, _SKIP):
        return kind, shot, index, None
    if kind == _CUT:
        return kind, shot, index, ScanRecord(True)
    at = _HEAD.size + 8
    flags = np.frombuffer(data, np.float64, 4, at)
    at += 32
    mats = np.frombuffer(data, np.float64, 18, at).reshape(3, 2, 3).copy()
    at += 18 * 8
    cands = np.frombuffer(data, np.float64, n * _CAND_FIELDS, at).reshape(n, _CAND_FIELDS)
    at += n * _CAND_FIELDS * 8
    moving = np.unpackbits(np.frombuffer(data, np.uint8, offset=at), count=h * w).reshape(h, w) * np.uint8(255)
    shifts = tuple(mats[k] if flags[k] else None for k in range(2))
    candidates = [Candidate(float(u), float(v), int(a), float(c), bool(wk), moved=float(mv), width=float(wd))
                  for u, v, a, c, wk, mv, wd in cands]
    return kind, shot, index, ScanRecord(False, candidates, moving, shifts, mats[2] if flags[2] else None,
                                         bool(flags[3]))


# --------------------------------------------------------------------------
# The worker's side.
class _Plan:
    """What annotate has said so far (read from the control pipe by a thread)."""

    def __init__(self):
        self.cond = threading.Condition()
        self.starts: list[tuple[int, int]] = []    # (first frame, shot), in order
        self.stops: dict[int, int] = {}            # shot -> the first frame not scanned
        self.settled = -1                          # frames through this one are settled
        self.last: int | None = None               # no frame after this one (the end)

    def read(self, stream) -> None:
        try:
            while True:
                data = stream.read(_CTRL.size)
                if len(data) < _CTRL.size:
                    break
                kind, shot, index = _CTRL.unpack(data)
                with self.cond:
                    if kind == _SHOT:
                        self.starts.append((index, shot))
                    elif kind == _STOP:
                        self.stops.setdefault(shot, index)
                    elif kind == _UPTO:
                        self.settled = max(self.settled, index)
                    elif kind == _END:
                        self.last = index
                    self.cond.notify_all()
        finally:
            with self.cond:                        # annotate went away: no more frames
                if self.last is None:
                    self.last = self.settled
                self.cond.notify_all()

    def wait_for(self, index: int) -> bool:
        """Whether frame ``index`` is settled (False: past the end)."""
        with self.cond:
            while self.settled < index and (self.last is None or self.last >= index):
                self.cond.wait()
            return self.settled >= index and (self.last is None or index <= self.last)


def serve(path: str, width: int, height: int, control, out) -> None:
    """The worker: scan each settled frame of ``path`` as its shot's tracker
    would, writing each frame's record to ``out`` (``control``: annotate's
    plan, read by a thread)."""
    import cv2

    from pipeline.video_annotation.video_io import open_video
    cv2.setNumThreads(1)            # one core: the other is annotate's (its windows are too small to share out)
    plan = _Plan()
    threading.Thread(target=plan.read, args=(control,), daemon=True, name="scan-control").start()

    def send(data: bytes) -> None:
        out.write(_LEN.pack(len(data)) + data)
        out.flush()

    try:
        detector = CandidateDetector(width, height)
        shot, skipped, at = None, False, 0
        for f in open_video(path):
            if not plan.wait_for(f.index):
                break
            with plan.cond:
                while at + 1 < len(plan.starts) and plan.starts[at + 1][0] <= f.index:
                    at += 1
                if not plan.starts or plan.starts[at][0] > f.index:
                    continue                         # before the first shot: nothing to scan
                k = plan.starts[at][1]
                stop = plan.stops.get(k)
            if k != shot:
                shot, skipped = k, False
                detector.reset()
            if skipped:
                continue
            if stop is not None and f.index >= stop:    # not a main view so far: its tracker scans if need be
                skipped = True
                send(_mark(_SKIP, k, f.index))
                continue
            small = detector.reduce(f.image)
            if not detector.started:
                detector.start(small)
                send(encode(k, f.index, None))
                continue
            scan = detector.scan(f.image, small)
            if scan is None:                 # a cut: the tracker starts afresh from this frame
                detector.reset()
                detector.start(small)
            else:
                detector.remember(scan)
            send(encode(k, f.index, ScanRecord.of(detector, scan)))
        send(_mark(_DONE))
    except (BrokenPipeError, EOFError):
        pass                                         # annotate went away
    except Exception as exc:                         # any failure: the tracker scans for itself
        try:
            send(_mark(_FAIL, text=f"{type(exc).__name__}: {exc}"))
        except OSError:
            pass


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 3:
        print("usage: python -m pipeline.video_annotation.ball2d.scan_worker VIDEO WIDTH HEIGHT "
              "(started by annotate: control on stdin, records on stdout)", file=sys.stderr)
        return 2
    out = sys.stdout.buffer
    sys.stdout = sys.stderr            # nothing but records on the records' pipe
    serve(argv[0], int(argv[1]), int(argv[2]), sys.stdin.buffer, out)
    # the control thread may still be blocked reading annotate's pipe: leave without
    # the interpreter's shutdown (which would wait on that read's lock)
    for stream in (out, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(0)


# --------------------------------------------------------------------------
# annotate's side.
class ScanFeed:
    """The worker's records, frame by frame (see the module doc); annotate
    tells the feed the plan as it goes (``start_shot``, ``stop_shot``,
    ``settle``, ``end``)."""

    def __init__(self, path, width: int, height: int, ahead: int = AHEAD):
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(_ROOT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "pipeline.video_annotation.ball2d.scan_worker", str(Path(path)), str(int(width)),
             str(int(height))], stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, cwd=str(_ROOT))
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, int(ahead)))
        self._stop = threading.Event()
        self._control = self._proc.stdin.fileno()
        os.set_blocking(self._control, False)   # annotate never waits on the worker's pipe
        self._pending = b""                     # control not yet written (the pipe was full)
        self._settled, self._sent = -1, -1
        self._own: set[int] = set()             # shots whose tracker scans for itself from a frame on
        self.active = True
        self.adopted = 0
        self._reader = threading.Thread(target=self._read, daemon=True, name="ball-scan-reader")
        self._reader.start()

    # the plan, as annotate's first pass settles the frames: written straight to
    # the pipe (a few bytes a frame; the worker reads its control as it comes, so
    # the pipe does not fill; where it is full what is left waits for the next call)
    def start_shot(self, shot: int, first: int) -> None:
        self._send(_CTRL.pack(_SHOT, shot, first))

    def stop_shot(self, shot: int, frame: int) -> None:
        """Shot ``shot``'s frames from ``frame`` on are not scanned there."""
        self._send(_CTRL.pack(_STOP, shot, frame))

    def settle(self, frame: int) -> None:
        """Frames through ``frame`` are settled (their shots' starts told before)."""
        self._settled = max(self._settled, frame)
        self._send(b"")

    def end(self, last: int) -> None:
        """No frame after ``last`` is scanned (what the full pipe held back is written now)."""
        self._settled = max(self._settled, last)
        self._send(_CTRL.pack(_END, 0, last), wait=True)

    def _send(self, event: bytes, wait: bool = False) -> None:
        if self._settled > self._sent:          # after the shot starts it covers
            event += _CTRL.pack(_UPTO, 0, self._settled)
            self._sent = self._settled
        self._pending += event
        if not self._pending or self._control is None:
            return
        try:
            if wait:                            # the worker's control thread reads as it comes: no deadlock
                os.set_blocking(self._control, True)
            n = os.write(self._control, self._pending)
            while wait and n < len(self._pending):
                self._pending = self._pending[n:]
                n = os.write(self._control, self._pending)
        except BlockingIOError:
            return                              # the pipe is full: the rest next time
        except OSError:                         # the worker is gone: the reader says so
            self._control, self._pending = None, b""
            return
        self._pending = self._pending[n:]

    def _read(self) -> None:
        pipe = self._proc.stdout
        why = "the scan worker ended"
        try:
            while not self._stop.is_set():
                head = pipe.read(_LEN.size)
                if len(head) < _LEN.size:
                    break
                (n,) = _LEN.unpack(head)
                data = pipe.read(n)
                if len(data) < n:
                    break
                self._put(data)
                if data[:4] in (_DONE, _FAIL):
                    return
        except (OSError, ValueError) as exc:
            why = f"the scan worker's pipe failed ({exc})"
        if not self._stop.is_set():
            try:
                code = self._proc.wait(timeout=2)
                why += f" (exit status {code})"
            except subprocess.TimeoutExpired:
                pass
            self._put(_mark(_FAIL, text=why))

    def _put(self, data: bytes) -> None:
        while not self._stop.is_set():
            try:
                self._queue.put(data, timeout=0.2)
                return
            except queue.Full:
                continue

    def _off(self, why: str) -> None:
        if self.active:
            log.warning("ball scan worker: %s; scanning in this process from here", why)
        self.active = False

    def get(self, shot: int, index: int) -> ScanRecord | None:
        """Frame ``index`` of shot ``shot``'s record, None when the feed is off,
        for the shot's first frame (which has no scan) or where the worker
        stopped scanning the shot. Earlier records (a shot annotate does not
        track) are passed over."""
        while self.active and shot not in self._own:
            data = self._queue.get()
            kind = data[:4]
            if kind == _FAIL:
                self._off(data[_HEAD.size + 8:].decode(errors="replace") or "failed")
                break
            if kind == _DONE:
                self._off(f"no record for frame {index} of shot {shot}")
                break
            kind, rec_shot, rec_index, record = decode(data)
            if (rec_shot, rec_index) < (shot, index):
                continue
            if (rec_shot, rec_index) > (shot, index):
                self._off(f"record of frame {rec_index} (shot {rec_shot}) where frame {index} (shot {shot}) was due")
                break
            if kind == _SKIP:
                self._own.add(shot)
                break
            self.adopted += record is not None
            return record
        return None

    def for_tracker(self, tracker, shot: int, index: int) -> ScanRecord | None:
        """``get``, checked against the tracker that will adopt it: the worker
        and the tracker must agree on where a shot starts (no record: the
        tracker's detector is not started); where they do not, the feed goes off."""
        record = self.get(shot, index)
        if self.active and shot not in self._own and (record is None) == tracker.detector.started:
            self._off(f"frame {index}: the worker and the tracker disagree on a shot's start")
            return None
        return record

    def close(self) -> None:
        """End the worker (whether or not it finished) and the threads; the
        worker is waited for (its CPU then counts in this process's children)."""
        self._stop.set()
        self.active = False
        self._control = None
        try:
            self._proc.stdin.close()
        except OSError:
            pass
        if self._proc.poll() is None:
            self._proc.terminate()
        try:
            self._proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._reader.join(timeout=1)           # it sees the pipe's end once the worker is gone
        self._proc.stdout.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


if __name__ == "__main__":
    raise SystemExit(main())
