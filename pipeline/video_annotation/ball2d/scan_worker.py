"""The ball candidates' scan in a process of its own, ahead of the tracker.

The candidate scan (``candidates.CandidateDetector.scan``: motion, colour and
the compact-object test round every moving blob) is most of the 2D tracker's
time, and it needs neither the camera nor the tracks: only the frames. So
annotate starts a worker process once the shots are known; it decodes the
video itself and scans each shot's frames as a shot's tracker would (a
fresh detector at the shot's start, a reset at a cut), while annotate
calibrates the tables in its own process; the tracker then adopts each
frame's record (``BallTracker.update(..., scan=)``) and does only the camera
gate, the faint search near its tracks, and the tracking.

    feed = ScanFeed(path, [(shot_index, start, end), ...], width, height)
    record = feed.get(shot_index, frame_index)   # ScanRecord, or None: scan here
    feed.close()

The records come through a pipe as plain bytes (``encode`` / ``decode``:
float64 numbers and the bit-packed motion mask; nothing is unpickled), read
by a thread into a queue of at most ``ahead`` frames (memory bounded
whatever the video's length: about 30 kB a frame at 720p). The same frames
(one decoder, decoding the same file) through the same code give the same
records as a scan in the tracker's own process (tests/test_video_ball_scan_worker.py). A worker that fails or
ends early, or a record that is not the frame asked for, turns the feed off:
``get`` returns None from then on and the tracker scans for itself (its
detector kept the past frames, so it goes on as it would have).
"""
from __future__ import annotations

import logging
import multiprocessing
import os
import queue
import struct
import threading
from pathlib import Path

import numpy as np

from pipeline.video_annotation.ball2d.candidates import Candidate, CandidateDetector, ScanRecord

log = logging.getLogger("pipeline.video_annotation.ball2d.scan_worker")

AHEAD = 256               # frames of records the worker may be ahead of the tracker (about 8 MB at 720p)
WORKER_NICE = 5           # the worker's niceness above annotate's
_HEAD = struct.Struct("<4sqqqq")      # kind, shot, frame, candidates, mask height (then width as the next q)
_START, _CUT, _SCAN, _DONE, _FAIL = b"strt", b"cut ", b"scan", b"done", b"fail"
_CAND_FIELDS = 7          # u, v, area, colour, weak, moved, width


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


def decode(data: bytes) -> tuple[bytes, int, int, ScanRecord | None]:
    """(kind, shot, frame, record) of ``encode``'s bytes (record None for a shot's first frame)."""
    kind, shot, index, n, h = _HEAD.unpack_from(data)
    (w,) = struct.unpack_from("<q", data, _HEAD.size)
    if kind == _START:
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


def serve(conn, path: str, shots: list[tuple[int, int, int]], width: int, height: int) -> None:
    """The worker: scan frames [start, end] of each shot of ``path`` as a
    shot's tracker would, sending each frame's record through ``conn``."""
    import cv2

    from pipeline.video_annotation.video_io import open_video
    cv2.setNumThreads(1)            # one core: the other is annotate's (its windows are too small to share out)
    try:
        os.nice(WORKER_NICE)        # annotate's own passes come first where the cores are busy: it waits on them
    except OSError:
        pass
    try:
        frames = iter(open_video(path))
        detector = CandidateDetector(width, height)
        for shot, start, end in shots:
            detector.reset()
            for f in frames:
                if f.index < start:
                    continue
                small = detector.reduce(f.image)
                if not detector.started:
                    detector.start(small)
                    conn.send_bytes(encode(shot, f.index, None))
                else:
                    scan = detector.scan(f.image, small)
                    if scan is None:                 # a cut: the tracker starts afresh from this frame
                        detector.reset()
                        detector.start(small)
                    else:
                        detector.remember(scan)
                    conn.send_bytes(encode(shot, f.index, ScanRecord.of(detector, scan)))
                if f.index >= end:
                    break
        conn.send_bytes(_HEAD.pack(_DONE, 0, 0, 0, 0) + struct.pack("<q", 0))
    except (BrokenPipeError, EOFError):
        pass                                         # the parent went away
    except Exception as exc:                         # any failure: the tracker scans for itself
        try:
            conn.send_bytes(_HEAD.pack(_FAIL, 0, 0, 0, 0) + struct.pack("<q", 0) + str(exc).encode()[:500])
        except OSError:
            pass
    finally:
        conn.close()


class ScanFeed:
    """The worker's records, frame by frame (see the module doc)."""

    def __init__(self, path, shots: list[tuple[int, int, int]], width: int, height: int, ahead: int = AHEAD):
        ctx = multiprocessing.get_context("spawn")    # no fork of a process with decoder threads
        self._conn, child = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=serve, args=(child, str(Path(path)), list(shots), int(width), int(height)),
                                 daemon=True, name="ball-scan")
        self._proc.start()
        child.close()
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, int(ahead)))
        self._stop = threading.Event()
        self.active = True
        self.adopted = 0
        self._reader = threading.Thread(target=self._read, daemon=True, name="ball-scan-reader")
        self._reader.start()

    def _read(self) -> None:
        try:
            while not self._stop.is_set():
                data = self._conn.recv_bytes()
                while not self._stop.is_set():
                    try:
                        self._queue.put(data, timeout=0.2)
                        break
                    except queue.Full:
                        continue
                if data[:4] in (_DONE, _FAIL):
                    return
        except (EOFError, OSError):
            if not self._stop.is_set():
                self._queue.put(_HEAD.pack(_FAIL, 0, 0, 0, 0) + struct.pack("<q", 0) + b"the scan worker ended")

    def _off(self, why: str) -> None:
        if self.active:
            log.warning("ball scan worker: %s; scanning in this process from here", why)
        self.active = False

    def get(self, shot: int, index: int) -> ScanRecord | None:
        """Frame ``index`` of shot ``shot``'s record, None when the feed is off
        (or for the shot's first frame, which has no scan). Earlier records
        (a shot annotate does not track) are passed over."""
        while self.active:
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
            self.adopted += record is not None
            return record
        return None

    def for_tracker(self, tracker, shot: int, index: int) -> ScanRecord | None:
        """``get``, checked against the tracker that will adopt it: the worker
        and the tracker must agree on where a shot starts (no record: the
        tracker's detector is not started); where they do not, the feed goes off."""
        record = self.get(shot, index)
        if self.active and (record is None) == tracker.detector.started:
            self._off(f"frame {index}: the worker and the tracker disagree on a shot's start")
            return None
        return record

    def close(self) -> None:
        """End the worker (whether or not it finished) and the reader."""
        self._stop.set()
        self.active = False
        if self._proc.is_alive():
            self._proc.terminate()
        self._proc.join(timeout=5)
        self._reader.join(timeout=1)           # it sees the pipe's end once the worker is gone
        self._conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
