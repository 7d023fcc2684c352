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
        self._width = width
        self._container = av.open(str(self._tmp), mode="w", options={"movflags": "+faststart"})
        stream = self._container.add_stream("libx264", rate=self.fps)
        # Coded CODED_WIDTH_STEP columns at a time, the extra ones cropped off in the
        # stream (H.264 frame cropping: players show ``width``): x264 reads memory it never
        # wrote beyond rows of other widths, and the same frames then encoded to different
        # bytes from run to run (the Panoptic capture's 2446-pixel-wide frames, about one
        # run in two; any width a multiple of 128 gave the same bytes whatever the memory
        # held, under glibc's MALLOC_PERTURB_).
        self._coded_width = -(-width // CODED_WIDTH_STEP) * CODED_WIDTH_STEP
        stream.width, stream.height = self._coded_width, height
        stream.pix_fmt = "yuv420p"
        # One encoder thread: with x264's frame threads the same frames did not always
        # encode to the same bytes (about one run in three, the 48-frame demo); on one
        # thread they do. It costs ~10 ms a frame of wall time, on the calling process.
        stream.options = {"crf": str(self.crf), "preset": "veryfast", "threads": "1"}
        if self._coded_width > width:
            stream.options = {
                **stream.options,
                "x264-params": f"crop-rect=0,0,{self._coded_width - width},0",
            }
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
        elif (h, w) != (self._stream.height, self._width):
            raise ValueError(
                f"frame: expected {self._width}x{self._stream.height} like the first frame, got {w}x{h}"
            )
        if self._coded_width > w:
            img = np.pad(img, ((0, 0), (0, self._coded_width - w), (0, 0)), mode="edge")
        picture = av.VideoFrame.from_ndarray(_yuv420(img), format="yuv420p")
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


#: Frames are coded this many columns at a time (:class:`VideoWriter`).
CODED_WIDTH_STEP = 128


def _yuv420(img: np.ndarray) -> np.ndarray:
    """(3 H / 2, W) uint8: the planar YUV 4:2:0 image of an (H, W, 3) uint8 RGB frame of even
    size (BT.601, video range, as FFmpeg converts by default), converted by OpenCV's
    integer arithmetic: the same bytes for the same frame on every run (the encoder's own
    conversion, swscale, is not held to that here)."""
    import cv2

    return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2YUV_I420)


#: The most frames in one segment of a :class:`SegmentedVideo` (5 s at 24 frames/s).
MAX_SEGMENT_FRAMES = 120


def segment_frames(total: int | None) -> int:
    """Frames per video segment for a run of ``total`` frames (None: not known).

    A run of up to 480 frames is cut into 4 segments, a longer one (or one of unknown
    length) into segments of :data:`MAX_SEGMENT_FRAMES`: a killed run redoes at most one
    segment's frames (seconds of work), and each segment starts with a key frame.
    Measured on the demo's relit frames: 4 segments of 12 frames make the video 10 % larger
    than one (163 kB), segments of 120 frames 0.9 % on 240 frames (30: 6 %).
    """
    if total is None:
        return MAX_SEGMENT_FRAMES
    return max(1, min(MAX_SEGMENT_FRAMES, -(-int(total) // 4)))


class SegmentedVideo:
    """An MP4 written as closed segments, joined into one file at the end.

    Each run of ``segment`` frames is encoded on its own (starting with a key frame) into
    ``folder/SSSSSS.mp4`` and closed, so that a killed run keeps every segment it finished
    and a resumed one encodes only the rest: the same frames give the same segments, and
    the same segments the same joined file, whether the run was interrupted or not.

    Parameters
    ----------
    folder : path
        Where the segments are written (made if missing).
    fps : int
        Frames per second.
    segment : int
        Frames per segment.
    start : int
        The first frame to write (a multiple of ``segment``): the segments before it are
        already in ``folder``.
    crf : int
        x264 constant rate factor (:class:`VideoWriter`).
    """

    def __init__(
        self, folder: str | os.PathLike, fps: int, segment: int, start: int = 0, crf: int = 20
    ):
        if segment < 1 or start % segment:
            raise ValueError(f"segment: {segment} frames cannot start at frame {start}")
        self.folder = Path(folder)
        self.fps = int(fps)
        self.segment = int(segment)
        self.crf = int(crf)
        self.frames = int(start)
        self._writer: VideoWriter | None = None

    def segment_path(self, number: int) -> Path:
        """The file of segment ``number`` (frames ``number * segment`` onward)."""
        return self.folder / f"{number:06d}.mp4"

    def write(self, frame: np.ndarray) -> Path | None:
        """Append one (H, W, 3) uint8 RGB frame; returns the segment it closed, if any."""
        if self._writer is None:
            self._writer = VideoWriter(
                self.segment_path(self.frames // self.segment), fps=self.fps, crf=self.crf
            )
        self._writer.write(frame)
        self.frames += 1
        if self.frames % self.segment == 0:
            return self.close_segment()
        return None

    def close_segment(self) -> Path | None:
        """Close the open segment (a last one of fewer frames); returns it, or None."""
        writer, self._writer = self._writer, None
        return None if writer is None else writer.close()

    def discard(self) -> None:
        """Drop the open segment (its temporary file); the closed ones stay."""
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.close(keep=False)

    def join(self, path: str | os.PathLike) -> Path:
        """Close the open segment and join every segment of the frames written into the
        MP4 ``path`` (atomically; the packets are copied, not encoded again)."""
        self.close_segment()
        count = -(-self.frames // self.segment)
        return join_segments([self.segment_path(s) for s in range(count)], path, self.fps)


def join_segments(segments: list[Path], path: str | os.PathLike, fps: int) -> Path:
    """Copy the packets of the MP4 ``segments`` (the same encoder settings and size), one
    after the other, into the MP4 ``path``: written under a temporary name and moved into
    place. Each segment's time stamps are shifted by the frames before it."""
    import av

    path = Path(path)
    if not segments:
        raise ValueError(f"{path}: no video segments to join")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp.mp4", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        with av.open(str(tmp), mode="w", options={"movflags": "+faststart"}) as out:
            stream = None
            offset = 0  # frames before the segment
            for seg in segments:
                with av.open(str(seg)) as src:
                    video = src.streams.video[0]
                    if stream is None:
                        stream = out.add_stream_from_template(video)
                    shift = int(Fraction(offset, fps) / video.time_base)
                    count = 0
                    for packet in src.demux(video):
                        if packet.dts is None:  # the demuxer's empty packet at the end
                            continue
                        packet.pts += shift
                        packet.dts += shift
                        packet.stream = stream
                        out.mux(packet)
                        count += 1
                offset += count
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path
