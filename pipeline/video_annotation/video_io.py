"""Streaming video reading (PyAV), one frame at a time.

Reading::

    video = open_video("match.mp4")          # VideoError if it cannot be a video
    video.fps, video.width, video.height     # from the first video stream
    video.n_frames, video.duration           # from the container (may be estimates)
    for frame in video:                      # Frame(index, time, image)
        frame.image                          # (height, width, 3) uint8, BGR (OpenCV order)

Each iteration decodes the file afresh from the start, so a reader can be
iterated more than once and never holds more than one decoded frame. ``time``
is seconds since the stream's first frame (from the frame's timestamp; index /
fps when a frame has none). ``open_video`` decodes the first frame to make sure
the file is a video at all.

Errors (``VideoError``, a ValueError whose one-line message names the file):
missing file, not a video (unknown container, no video stream), no frame
decodes. A decode error after some frames (a truncated or corrupt file) ends
the iteration with a logged warning, keeping the frames so far; the
iterator's ``truncated`` attribute (``VideoReader.last_truncated``) says so.

Probe a file (``python -m pipeline.video_annotation.video_io VIDEO [--count]``):
prints its size, rate, frame count and duration; ``--count`` decodes it all
and reports the frames that decode (exit status 2 for an unreadable file).

Writing: ``world.video_writer.VideoWriter`` (the project's one H.264 writer).
"""
from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import av
import numpy as np

from core.cli import run_main

log = logging.getLogger("pipeline.video_annotation.video_io")


class VideoError(ValueError):
    """A video that cannot be read; the message names the file."""


class Frame:
    """One decoded frame: index (0-based decode order), time (s since the
    first frame), image ((height, width, 3) uint8 BGR). The image is converted
    from the decoder's picture when first read (a pass that looks at some
    frames only, the table's key frames or the players' every fourth, skips
    the conversion of the others), then kept."""

    __slots__ = ("index", "time", "_image", "_picture")

    def __init__(self, index: int, time: float, image: np.ndarray | None = None, picture=None):
        if image is None and picture is None:
            raise ValueError("a Frame needs an image or a decoded picture")
        self.index, self.time, self._image, self._picture = index, time, image, picture

    @property
    def image(self) -> np.ndarray:
        if self._image is None:
            self._image = self._picture.to_ndarray(format="bgr24")
            self._picture = None
        return self._image

    def __repr__(self) -> str:
        return f"Frame(index={self.index}, time={self.time:.4f})"


def _ffmpeg_msg(exc: Exception) -> str:
    msg = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    return str(msg).splitlines()[0]


class VideoReader:
    """A video file's first video stream, decoded on each iteration (see module doc)."""

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise VideoError(f"{self.path}: no such file")
        if not self.path.is_file():
            raise VideoError(f"{self.path}: not a file")
        if self.path.stat().st_size == 0:
            raise VideoError(f"{self.path}: empty file, not a video")
        container = self._open()
        try:
            stream = container.streams.video[0]
            rate = stream.average_rate or stream.base_rate or stream.guessed_rate
            if not rate or float(rate) <= 0:
                raise VideoError(f"{self.path}: the video stream has no frame rate")
            self.fps = float(rate)
            self.width = int(stream.codec_context.width)
            self.height = int(stream.codec_context.height)
            duration = None
            if stream.duration is not None and stream.time_base is not None:
                duration = float(stream.duration * stream.time_base)
            elif container.duration is not None:
                duration = container.duration / av.time_base
            n = int(stream.frames or 0)
            if n <= 0 and duration:
                n = int(round(duration * self.fps))     # an estimate
            self.n_frames = n
            self.duration = duration if duration else n / self.fps
            self.codec = stream.codec_context.name
        finally:
            container.close()
        self.last_truncated = False
        first = next(self._frames(limit=1), None)
        if first is None:
            raise VideoError(f"{self.path}: no frame decodes (empty or corrupt video)")
        if self.width <= 0 or self.height <= 0:
            self.height, self.width = first.image.shape[:2]

    def _open(self):
        try:
            container = av.open(str(self.path), mode="r")
        except (av.FFmpegError, OSError) as exc:
            raise VideoError(f"{self.path}: not a readable video ({_ffmpeg_msg(exc)})") from None
        if not container.streams.video:
            container.close()
            raise VideoError(f"{self.path}: no video stream in the file")
        return container

    def _frames(self, limit=None) -> Iterator[Frame]:
        container = self._open()
        self.last_truncated = False
        try:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            t0 = None
            index = 0
            decoded = container.decode(stream)
            while limit is None or index < limit:
                try:
                    vf = next(decoded)
                except StopIteration:
                    break
                except (av.FFmpegError, OSError, ValueError) as exc:
                    if index == 0:
                        raise VideoError(f"{self.path}: no frame decodes ({_ffmpeg_msg(exc)})") from None
                    self.last_truncated = True
                    log.warning("%s: decode error after %d frames (%s); keeping the frames so far",
                                self.path, index, _ffmpeg_msg(exc))
                    break
                if vf.pts is not None and vf.time_base is not None:
                    t = float(vf.pts * vf.time_base)
                    t0 = t if t0 is None else t0
                    t -= t0
                else:
                    t = index / self.fps
                yield Frame(index, t, picture=vf)
                index += 1
            if limit is None and self.n_frames and index < self.n_frames and stream.frames:
                # the index promised more frames than the data holds: a cut-off file
                self.last_truncated = True
                log.warning("%s: %d of %d frames decode (truncated file?)", self.path, index, self.n_frames)
        finally:
            container.close()

    def __iter__(self) -> Iterator[Frame]:
        return self._frames()

    def __repr__(self) -> str:
        return (f"VideoReader({str(self.path)!r}, {self.width}x{self.height}, {self.fps:g} fps, "
                f"~{self.n_frames} frames)")


def open_video(path) -> VideoReader:
    """A streaming reader of the video at ``path``; VideoError if it is not one."""
    return VideoReader(path)


def main(argv=None) -> int:
    import argparse

    from core.log import progress, setup_logging

    ap = argparse.ArgumentParser(prog="python -m pipeline.video_annotation.video_io",
                                 description="Print a video's size, frame rate, frame count and duration.")
    ap.add_argument("video", type=Path, help="video file (anything PyAV/FFmpeg reads)")
    ap.add_argument("--count", action="store_true", help="decode every frame and count those that decode")
    args = ap.parse_args(argv)
    setup_logging()
    try:
        v = open_video(args.video)
    except VideoError as exc:
        log.error("%s", exc)
        return 2
    print(f"{v.path}: {v.codec} {v.width}x{v.height}, {v.fps:g} fps, {v.n_frames} frames (index), "
          f"{v.duration:.3f} s")
    if args.count:
        n = sum(1 for _ in progress(v, desc="decode", total=v.n_frames or None, unit="frame"))
        print(f"{n} frames decode{' (truncated)' if v.last_truncated else ''}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
