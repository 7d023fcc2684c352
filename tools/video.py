"""H.264 MP4 output that browsers play (PyAV: libx264, yuv420p, +faststart), written atomically."""

from __future__ import annotations

import os
import tempfile
from fractions import Fraction
from pathlib import Path

import numpy as np
from hullsplat.hull.dataset import FILE_MODE


class VideoWriter:
    """Append 8-bit RGB frames to an MP4; the file appears under its name only when closed cleanly.

    Parameters
    ----------
    path : path
        Destination ``.mp4``.
    fps : int
        Frames per second.
    crf : int
        x264 constant rate factor (lower is better quality; 18 is visually lossless).

    Frames are (H, W, 3) uint8 RGB; the size is fixed by the first frame and must be even
    in both directions (yuv420p); odd sizes are padded by one pixel with the edge colour.
    The same frames always give the same file (the encoder runs on one thread).
    """

    def __init__(self, path: str | os.PathLike, fps: int = 24, crf: int = 20):
        if fps <= 0:
            raise ValueError(f"fps: expected a positive integer, got {fps}")
        self.path = Path(path)
        self.fps = int(fps)
        self.crf = int(crf)
        self._container = None
        self._stream = None
        self._tmp: Path | None = None
        self.frames = 0

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(keep=exc_type is None)

    def _open(self, height: int, width: int) -> None:
        import av

        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{self.path.stem}.", suffix=".tmp.mp4", dir=self.path.parent
        )
        os.close(fd)
        self._tmp = Path(tmp)
        self._container = av.open(str(self._tmp), mode="w", options={"movflags": "+faststart"})
        stream = self._container.add_stream("libx264", rate=self.fps)
        stream.width, stream.height = width, height
        stream.pix_fmt = "yuv420p"
        # One encoder thread: with x264's frame threads the same frames did not always
        # encode to the same bytes (about one run in three, the 48-frame demo); on one
        # thread they do. It costs ~10 ms a frame of wall time, on the calling process.
        stream.options = {"crf": str(self.crf), "preset": "veryfast", "threads": "1"}
        stream.codec_context.time_base = Fraction(1, self.fps)
        self._stream = stream

    def write(self, frame: np.ndarray) -> None:
        """Append one (H, W, 3) uint8 RGB frame."""
        import av

        img = np.asarray(frame)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"frame: expected (H, W, 3) uint8, got {img.dtype} {img.shape}")
        h, w = img.shape[0] + img.shape[0] % 2, img.shape[1] + img.shape[1] % 2
        if (h, w) != img.shape[:2]:
            img = np.pad(img, ((0, h - img.shape[0]), (0, w - img.shape[1]), (0, 0)), mode="edge")
        if self._container is None:
            self._open(h, w)
        elif (h, w) != (self._stream.height, self._stream.width):
            raise ValueError(
                f"frame: expected {self._stream.width}x{self._stream.height} like the first frame, got {w}x{h}"
            )
        picture = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
        # frame n at n / fps, stated rather than left to the encoder wrapper to guess
        picture.pts = self.frames
        picture.time_base = Fraction(1, self.fps)
        for packet in self._stream.encode(picture):
            self._container.mux(packet)
        self.frames += 1

    def close(self, keep: bool = True) -> Path | None:
        """Flush and move the file into place (``keep``), or discard it."""
        if self._container is None:
            return None
        try:
            if keep:
                for packet in self._stream.encode():
                    self._container.mux(packet)
            self._container.close()
            if keep:
                os.chmod(self._tmp, FILE_MODE)
                os.replace(self._tmp, self.path)
                return self.path
        finally:
            self._container = None
            if self._tmp is not None and self._tmp.exists():
                self._tmp.unlink()
        return None
