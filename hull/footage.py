"""Per-camera footage over time: video files and folders of frame images, frame by frame.

One camera's capture is either

- a **video file**: anything PyAV (FFmpeg) decodes, such as ``.mp4``/``.mov`` (H.264, ...),
  ``.avi`` (MJPEG, ...), ``.mkv``; or
- a **folder of frame images** (``.png``, ``.jpg``/``.jpeg``, ``.bmp``, ``.tif``/``.tiff``,
  ``.ppm``), in natural name order (``frame_2`` before ``frame_10``); hidden files (a name
  starting with ``.``) and sub-folders are ignored; or
- a **single image file**: a sequence of one frame (a background plate, a still rig).

:func:`open_sequence` opens either as a :class:`FrameSequence`; :func:`parse_frame_range`
reads a ``--frames START:STOP:STEP`` option; :func:`check_sequences` checks that a rig's
sequences fit together; :func:`median_plate` makes a background plate from a video of the
empty scene.

Frames come out as ``(H, W, 3)`` uint8 **sRGB** (8-bit, as stored: the I/O boundary of the
project's convention; :func:`hull.dataset.srgb_to_linear` makes them linear), with the
pixels as stored: neither a video's rotation tag nor an image's EXIF orientation is applied,
since calibrations refer to the sensor's layout.

Every problem with a file (missing, empty, not decodable, a folder without images, images of
different sizes in one folder, a video shorter than it declared) raises
:class:`hull.dataset.DatasetError` naming the file.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Iterator, Sequence
from fractions import Fraction
from pathlib import Path

import numpy as np

from .dataset import DatasetError

#: File name endings (lower case) read as frame images; any other file is tried as a video.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm")

#: A forward read at most this many frames past the decoder's position decodes forward
#: instead of seeking (a seek lands on a keyframe and decodes from there anyway).
_FORWARD_READ = 16


def natural_key(name: str) -> tuple:
    """Sort key for natural order: digit runs compare as numbers (``frame_2 < frame_10``).

    Ties between equal numbers written differently (``frame_01``, ``frame_1``) are broken by
    the name itself, so the order is total and does not depend on the listing's order.
    """
    parts = re.split(r"(\d+)", name)
    key = tuple((0, int(p), "") if p.isdigit() else (1, 0, p.casefold()) for p in parts if p)
    return (key, name)


def _fmt_rate(rate: Fraction | None) -> str:
    """``2.5 fps``, ``29.97 fps (30000/1001)``, ``no frame rate`` (a folder)."""
    if rate is None:
        return "no frame rate"
    if rate.denominator == 1:
        return f"{rate.numerator} fps"
    text = f"{float(rate):.6g}"
    return f"{text} fps" if Fraction(text) == rate else f"{text} fps ({rate})"


def _fmt_range(r: range) -> str:
    return f"{r.start}:{r.stop}" if r.step == 1 else f"{r.start}:{r.stop}:{r.step}"


# ------------------------------------------------------------------ sequences
class FrameSequence:
    """One camera's frames, from a video file or from a folder of images.

    Made by :func:`open_sequence`. A video stays open between reads (one decoder moving
    forward); use the sequence as a context manager, or call :meth:`close`, to release the
    file. A closed sequence re-opens its file on the next read.

    Attributes
    ----------
    path : Path
        The video file, the folder or the single image file.
    kind : str
        ``"video"`` or ``"images"`` (a folder or one image file).
    num_frames : int
        Exact number of frames (>= 1). Videos: the container's frame count where its index
        accounts for every frame in the file (MP4/MOV sample tables, an AVI's complete
        index), otherwise the number of video packets holding a picture, counted by reading
        the file through without decoding (MKV, a truncated AVI or MP4, ...).
    fps : fractions.Fraction or None
        Frames per second of a video, from the stream's average rate, exactly (2.5 stays
        ``Fraction(5, 2)``, NTSC stays ``Fraction(30000, 1001)``); None for images.
    size : (int, int)
        (width, height) of every frame, in pixels.
    files : tuple of Path
        The image files in frame order (images), or ``(path,)`` (a video).
    opens, seeks : int
        Diagnostics: how many times a video's file was opened (decoding from its start) and
        how often its decoder seeked; 0 for images.
    """

    kind: str = ""
    opens: int = 0
    seeks: int = 0

    def __init__(self, path: Path, num_frames: int, fps: Fraction | None, size, files):
        self.path = path
        self.num_frames = int(num_frames)
        self.fps = fps
        self.size = (int(size[0]), int(size[1]))
        self.files = tuple(files)

    def __repr__(self) -> str:
        w, h = self.size
        return (
            f"{type(self).__name__}({str(self.path)!r}, {self.num_frames} frames, {w}x{h}, "
            f"{_fmt_rate(self.fps)})"
        )

    def __len__(self) -> int:
        return self.num_frames

    def __enter__(self) -> FrameSequence:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Release the file (nothing to do for images)."""

    def frame_name(self, index: int) -> str:
        """Where frame ``index`` comes from, for messages: ``a.mp4 frame 12`` or the image path."""
        if self.kind == "images":
            return str(self.files[index])
        return f"{self.path} frame {index}"

    def _check_index(self, index, what: str = "index") -> int:
        if isinstance(index, bool) or not isinstance(index, int | np.integer):
            raise TypeError(f"{what}: expected an integer frame index, got {index!r}")
        i = int(index)
        if not 0 <= i < self.num_frames:
            raise ValueError(
                f"{what}: expected a frame of {self.path} in 0..{self.num_frames - 1}, got {i}"
            )
        return i

    def read(self, index: int) -> np.ndarray:
        """One frame.

        Parameters
        ----------
        index : int
            0-based frame number, ``0 <= index < num_frames``.

        Returns
        -------
        (H, W, 3) uint8
            RGB (8-bit sRGB as stored), a new array.
        """
        raise NotImplementedError

    def frames(self, indices: Iterable[int] | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """Frames one after the other.

        Parameters
        ----------
        indices : iterable of int, optional
            Frame numbers (default: every frame). All are checked before the first is read.
            Increasing indices (a ``range``, a sorted list) decode a video once from the
            first wanted frame on, without a seek per frame; any other order reads each
            frame as :meth:`read` does.

        Yields
        ------
        (int, (H, W, 3) uint8)
            The frame number and its RGB image (a new array each).
        """
        wanted = range(self.num_frames) if indices is None else indices
        wanted = [self._check_index(i, "indices") for i in wanted]
        for i in wanted:
            yield i, self.read(i)


class _ImageSequence(FrameSequence):
    kind = "images"

    def read(self, index: int) -> np.ndarray:
        i = self._check_index(index)
        img = _read_image(self.files[i])
        h, w = img.shape[:2]
        if (w, h) != self.size:
            raise DatasetError(
                f"{self.files[i]}: expected {self.size[0]}x{self.size[1]} like "
                f"{self.files[0].name}, got {w}x{h}"
            )
        return img


class _VideoSequence(FrameSequence):
    kind = "video"

    def __init__(self, path: Path):
        self.path = path
        self._container = None
        self._stream = None
        self._decoder = None  # iterator of av.VideoFrame
        self._next: int | None = 0  # index of the frame the decoder yields next (None: unknown)
        self._pts: list[int] | None = None  # presentation time stamp of every frame, sorted
        self._pts_index: dict[int, int] = {}
        self._pts_known = False
        self._seekable = True
        self._last: tuple[int, np.ndarray] | None = None
        self.opens = 0  # how many times the file was opened (for tests and diagnostics)
        self.seeks = 0  # how many seeks were made
        self._open()
        opened = False
        try:
            stream = self._stream
            size = (stream.codec_context.width, stream.codec_context.height)
            fps = stream.average_rate or stream.guessed_rate
            fps = Fraction(fps) if fps else None
            count = self._declared_count(stream, path)
            if count is None:
                count = self._count_packets()
            if count == 0:
                raise DatasetError(f"{path}: video has no frames (empty, or truncated?)")
            super().__init__(path, count, fps, size, (path,))
            first = self._decode_to(0, seek=False)  # decodable at all? (and frame 0 kept)
            opened = True
        finally:
            if not opened:
                self.close()  # a failed open leaves no file handle behind
        self._last = (0, first)
        self.size = (first.shape[1], first.shape[0])

    # ---------------------------------------------------------------- opening
    def _open(self) -> None:
        import av

        self.close()
        try:
            container = av.open(str(self.path), mode="r")
        except av.error.FFmpegError as e:
            raise DatasetError(
                f"{self.path}: not a readable video (corrupt or unknown format: {e})"
            ) from None
        if not container.streams.video:
            container.close()
            raise DatasetError(f"{self.path}: expected a video stream, got none")
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        self._container, self._stream = container, stream
        self._decoder = container.decode(stream)
        self._next = 0
        self.opens += 1

    @staticmethod
    def _declared_count(stream, path: Path) -> int | None:
        """The container's frame count where its index accounts for every frame, else None.

        Trusted only when the demuxer's index lists exactly that many pictures, none empty
        or to be discarded, all inside the file: a recording cut short keeps its header's
        count (an AVI's stream length, an MP4's sample table written up front) but not the
        frames.
        """
        declared = int(stream.frames or 0)
        if declared <= 0:
            return None
        entries = getattr(stream, "index_entries", None)
        if entries is None or len(entries) != declared:
            return None
        size = os.path.getsize(path)
        end = 0
        for e in entries:
            if e.size <= 0 or e.is_discard:
                return None
            end = max(end, e.pos + e.size)
        return declared if end <= size else None

    def _count_packets(self) -> int:
        """Frames counted by demuxing (no decoding); records every frame's time stamp."""
        import av

        pts: list[int | None] = []
        try:
            with av.open(str(self.path), mode="r") as container:
                stream = container.streams.video[0]
                for packet in container.demux(stream):
                    if packet.size > 0 and not packet.is_discard:
                        pts.append(packet.pts)
        except av.error.FFmpegError as e:
            raise DatasetError(
                f"{self.path}: cannot read the video's packets (corrupt? {e})"
            ) from None
        self._pts_known = True
        if any(p is None for p in pts) or len(set(pts)) != len(pts):
            self._pts = None  # frames cannot be found by time stamp: count from the start
        else:
            self._pts = sorted(pts)
            self._pts_index = {p: i for i, p in enumerate(self._pts)}
        return len(pts)

    def close(self) -> None:
        """Close the video file (a later read re-opens it)."""
        if self._container is not None:
            self._container.close()
        self._container = self._stream = self._decoder = None

    # ---------------------------------------------------------------- decoding
    def _pull(self):
        """The decoder's next av.VideoFrame, or None at the end of the stream."""
        import av

        try:
            return next(self._decoder, None)
        except av.error.FFmpegError as e:
            bad = "after a seek" if self._next is None else str(self._next)
            self.close()
            raise DatasetError(
                f"{self.path}: cannot decode frame {bad} (corrupt video? {e})"
            ) from None

    def _next_frame(self):
        """The av.VideoFrame numbered ``self._next``; advances the decoder by one."""
        frame = self._pull()
        if frame is None:
            got = self._next
            self.close()
            raise DatasetError(
                f"{self.path}: expected {self.num_frames} frames, but decoding ended after "
                f"{got} (a truncated or damaged file?)"
            )
        if (
            self._pts is not None
            and frame.pts is not None
            and (self._next >= len(self._pts) or frame.pts != self._pts[self._next])
        ):
            raise _LostTrack
        self._next += 1
        return frame

    def _seek(self, index: int) -> None:
        """Move the decoder to a keyframe at or before frame ``index``."""
        if index > 0 and self._seekable and not self._pts_known:
            if self._count_packets() != self.num_frames:  # the index and the count disagree
                self._pts = None
        if index == 0 or not self._seekable or self._pts is None or self._container is None:
            self._open()  # from the start
            return
        import av

        try:
            self._container.seek(
                self._pts[index], stream=self._stream, backward=True, any_frame=False
            )
        except av.error.FFmpegError:
            self._seekable = False
            self._open()
            return
        self.seeks += 1
        self._decoder = self._container.decode(self._stream)
        self._next = None  # known once the first frame after the seek is decoded

    def _decode_to(self, index: int, *, seek: bool = True) -> np.ndarray:
        """Frame ``index`` as (H, W, 3) uint8 RGB, moving the decoder as needed.

        The decoder moves forward when ``index`` lies ahead of it (within ``_FORWARD_READ``
        frames, or at any distance when ``seek`` is False), otherwise it seeks (or re-opens
        the file) first.
        """
        for _ in range(2):
            try:
                ahead = None if self._next is None else index - self._next
                if self._container is None or ahead is None or ahead < 0:
                    self._seek(index)
                elif seek and ahead > _FORWARD_READ:
                    self._seek(index)
                if self._next is None:  # just after a seek: where did it land?
                    frame = self._pull()
                    landed = None if frame is None else self._pts_index.get(frame.pts)
                    if landed is None or landed > index:
                        raise _LostTrack
                    self._next = landed + 1
                    if landed == index:
                        return frame.to_ndarray(format="rgb24")
                while self._next < index:
                    self._next_frame()
                return self._next_frame().to_ndarray(format="rgb24")
            except _LostTrack:
                # Time stamps did not match the packet index (an unusual file): stop
                # seeking and find frames by counting from the start, which is always right.
                self._seekable = False
                self._pts = None
                self._open()
        raise DatasetError(f"{self.path}: cannot find frame {index} by decoding")

    def read(self, index: int) -> np.ndarray:
        i = self._check_index(index)
        if self._last is None or self._last[0] != i:
            self._last = (i, self._decode_to(i))
        return self._last[1].copy()

    def frames(self, indices: Iterable[int] | None = None) -> Iterator[tuple[int, np.ndarray]]:
        wanted = range(self.num_frames) if indices is None else indices
        wanted = [self._check_index(i, "indices") for i in wanted]
        increasing = all(a < b for a, b in zip(wanted, wanted[1:], strict=False))
        for n, i in enumerate(wanted):
            if self._last is None or self._last[0] != i:
                # Increasing: at most one seek, to the first frame; then forward only.
                self._last = (i, self._decode_to(i, seek=not increasing or n == 0))
            yield i, self._last[1].copy()


class _LostTrack(Exception):
    """A decoded frame's time stamp is not the one the packet index expects."""


# ------------------------------------------------------------------ images
def _read_image(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of one image file, pixels as stored; DatasetError naming the file."""
    from .importers import read_image

    return read_image(path)


def _image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image file, from its header where it is PNG or JPEG."""
    from .importers import image_size

    return image_size(path)


def _open_images(path: Path, files: list[Path]) -> _ImageSequence:
    first = _read_image(files[0])  # decodable, and its size
    size = (first.shape[1], first.shape[0])
    for f in files[1:]:
        got = _image_size(f)
        if tuple(got) != size:
            raise DatasetError(
                f"{f}: expected {size[0]}x{size[1]} like {files[0].name}, got {got[0]}x{got[1]} "
                f"(every frame of a camera must have one size)"
            )
    return _ImageSequence(path, len(files), None, size, files)


def open_sequence(path: str | os.PathLike) -> FrameSequence:
    """Open one camera's footage: a video file, a folder of frame images or one image.

    Parameters
    ----------
    path : str or path-like
        A video file (anything PyAV decodes), a folder of images (natural name order,
        suffixes :data:`IMAGE_SUFFIXES`, case-insensitive; hidden files and sub-folders
        ignored) or a single image file (a sequence of one frame). A folder's images are
        all checked at open for one size, from their headers (no decoding).

    Returns
    -------
    FrameSequence
        Open; use it as a context manager (``with open_sequence(p) as seq:``) to close a
        video's file when done.

    Raises
    ------
    DatasetError
        Naming the file: not found, empty, not decodable (the first frame of a video is
        decoded to check), a folder without frame images, or frames of different sizes
        in one folder (read from the image headers).
    """
    path = Path(path)
    if path.is_dir():
        entries = [p for p in path.iterdir() if not p.name.startswith(".")]
        files = [p for p in entries if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
        if not files:
            others = sorted(p.name for p in entries if p.is_file())
            seen = f"; it holds {', '.join(others[:3])}{' ...' if len(others) > 3 else ''}"
            raise DatasetError(
                f"{path}: no frame images in the folder (expected files ending in "
                f"{', '.join(IMAGE_SUFFIXES)}{seen if others else ''})"
            )
        files.sort(key=lambda p: natural_key(p.name))
        return _open_images(path, files)
    if not path.exists():
        raise DatasetError(f"{path}: not found (expected a video file or a folder of frames)")
    if not path.is_file():
        raise DatasetError(f"{path}: expected a video file or a folder of frames")
    if path.stat().st_size == 0:
        raise DatasetError(f"{path}: empty file, expected a video or an image")
    if path.suffix.lower() in IMAGE_SUFFIXES:
        return _open_images(path, [path])
    return _VideoSequence(path)


# ------------------------------------------------------------------ frame ranges
def parse_frame_range(text: str, total: int) -> range:
    """The frames a ``--frames`` option selects, out of ``total``.

    ``START:STOP:STEP`` with Python slice semantics on ``range(total)``: each part may be
    empty (``10:`` from frame 10 to the end, ``:40:2`` every other frame of the first 40,
    ``::5`` every fifth), negative numbers count from the end (``-10:`` the last ten), and a
    STOP past the end is cut to it. A bare number selects that one frame, as an index
    does (``5`` is frame 5 alone, ``-1`` the last frame), not the first five.

    Parameters
    ----------
    text : str
        The option's value.
    total : int
        How many frames there are (for several cameras: the shortest's count).

    Returns
    -------
    range
        Non-empty, increasing, within ``0..total-1``.

    Raises
    ------
    ValueError
        Naming ``--frames``: not of that form, a step of 0 or below (frames go forward), a
        single frame that does not exist, or a range that selects no frame.
    """
    if isinstance(total, bool) or not isinstance(total, int | np.integer) or total < 0:
        raise ValueError(f"total: expected a frame count >= 0, got {total!r}")
    if not isinstance(text, str):
        raise TypeError(f"--frames: expected a string START:STOP:STEP, got {text!r}")
    total = int(total)
    parts = text.strip().split(":")
    form = "START:STOP:STEP (e.g. 10:, :40:2, 5 for frame 5 alone)"
    if len(parts) > 3:
        raise ValueError(f"--frames: expected {form}, got {text!r}")
    nums: list[int | None] = []
    for p in parts:
        p = p.strip()
        if not p:
            nums.append(None)
        elif re.fullmatch(r"[+-]?\d+", p):
            nums.append(int(p))
        else:
            raise ValueError(f"--frames: expected {form}, got {text!r} ({p!r} is not an integer)")
    have = f"the footage has {total} frames" + (f" (0..{total - 1})" if total else "")
    if len(parts) == 1:
        if nums[0] is None:
            raise ValueError(f"--frames: expected {form}, got an empty value")
        k = nums[0] + total if nums[0] < 0 else nums[0]
        if not 0 <= k < total:
            raise ValueError(f"--frames: frame {nums[0]} does not exist, {have}")
        return range(k, k + 1)
    step = nums[2] if len(nums) == 3 and nums[2] is not None else 1
    if step <= 0:
        raise ValueError(
            f"--frames: expected a step >= 1 (frames go forward), got {step} in {text!r}"
        )
    selected = range(total)[slice(nums[0], nums[1], step)]
    if len(selected) == 0:
        raise ValueError(f"--frames: {text!r} selects no frame, {have}")
    return selected


def check_sequences(
    sequences: Sequence[FrameSequence], names: Sequence[str], frames: range | None = None
) -> range:
    """Check that a rig's sequences fit together, and give the frames to import.

    Every video must have the same frame rate (folders and single images have none and are
    not compared). Without ``frames``, every sequence must have the same number of frames;
    with ``frames``, lengths may differ as long as every frame asked for exists in every
    sequence (a camera that started early or stopped late).

    Parameters
    ----------
    sequences : sequence of FrameSequence
        One per camera.
    names : sequence of str
        The cameras' names, in the same order (for messages).
    frames : range, optional
        The frames wanted (:func:`parse_frame_range`), increasing.

    Returns
    -------
    range
        ``frames`` when given, else ``range(num_frames)``.

    Raises
    ------
    DatasetError
        Naming the two cameras (and files) whose frame rates differ, or whose lengths differ
        when no ``frames`` are given.
    ValueError
        Bad arguments; ``--frames`` asking for a frame a camera does not have (naming it).
    """
    seqs, names = list(sequences), list(names)
    if not seqs:
        raise ValueError("sequences: expected one per camera, got none")
    if len(names) != len(seqs):
        raise ValueError(f"names: expected {len(seqs)} to match the sequences, got {len(names)}")
    for k, s in enumerate(seqs):
        if not isinstance(s, FrameSequence):
            raise TypeError(f"sequences[{k}]: expected a FrameSequence, got {type(s).__name__}")

    def who(k: int) -> str:
        return f"camera {names[k]!r} ({seqs[k].path})"

    videos = [k for k, s in enumerate(seqs) if s.fps is not None]
    for k in videos[1:]:
        a = videos[0]
        if seqs[k].fps != seqs[a].fps:
            raise DatasetError(
                f"frame rates differ: {who(a)} runs at {_fmt_rate(seqs[a].fps)}, {who(k)} at "
                f"{_fmt_rate(seqs[k].fps)}; synchronised cameras must share one rate"
            )
    counts = [s.num_frames for s in seqs]
    if frames is None:
        a = int(np.argmin(counts))
        b = int(np.argmax(counts))
        if counts[a] != counts[b]:
            raise DatasetError(
                f"lengths differ: {who(a)} has {counts[a]} frames, {who(b)} has {counts[b]}; "
                f"give --frames with a range every camera has (e.g. 0:{counts[a]})"
            )
        return range(counts[0])
    if not isinstance(frames, range):
        raise TypeError(f"frames: expected a range or None, got {type(frames).__name__}")
    if len(frames) == 0 or frames.step <= 0 or frames.start < 0:
        raise ValueError(f"--frames: expected a non-empty increasing range from 0 on, got {frames}")
    a = int(np.argmin(counts))
    if frames[-1] >= counts[a]:
        raise ValueError(
            f"--frames {_fmt_range(frames)}: asks for frame {frames[-1]}, but {who(a)} has only "
            f"{counts[a]} frames (0..{counts[a] - 1})"
        )
    return frames


# ------------------------------------------------------------------ plates
def median_plate(sequence: FrameSequence | str | os.PathLike, max_frames: int = 25) -> np.ndarray:
    """A background plate: the per-pixel median of frames spread over a video of the empty scene.

    Anything that passes through (people walking by, a moving object) and covers a pixel
    in fewer than half of the frames used is gone from the median; sensor noise is lowered.
    A single image (a file, or a folder of one) is returned as it is.

    Parameters
    ----------
    sequence : FrameSequence or path
        The background footage (a path is opened and closed here).
    max_frames : int, default 25
        At most this many frames, evenly spread from the first to the last, are used (all of
        them when there are fewer). Memory: ``max_frames * H * W * 3`` bytes.

    Returns
    -------
    (H, W, 3) uint8
        RGB (8-bit sRGB, like the frames). With an even number of frames, each pixel is the
        mean of the two middle values, rounded half up.
    """
    if isinstance(max_frames, bool) or not isinstance(max_frames, int | np.integer):
        raise ValueError(f"max_frames: expected an integer >= 1, got {max_frames!r}")
    if max_frames < 1:
        raise ValueError(f"max_frames: expected an integer >= 1, got {max_frames}")
    if not isinstance(sequence, FrameSequence):
        with open_sequence(sequence) as seq:
            return median_plate(seq, max_frames)
    n = sequence.num_frames
    k = min(int(max_frames), n)
    indices = np.unique(np.round(np.linspace(0, n - 1, k)).astype(np.int64))
    w, h = sequence.size
    stack = np.empty((len(indices), h, w, 3), np.uint8)
    for j, i in enumerate(indices.tolist()):
        stack[j] = sequence.read(i)  # far apart: read() seeks to each (few decodes)
    if len(indices) == 1:
        return stack[0].copy()
    m = len(indices)
    lo, hi = (m - 1) // 2, m // 2
    part = np.partition(stack, (lo, hi) if lo != hi else lo, axis=0)
    if lo == hi:
        return part[lo].copy()
    total = part[lo].astype(np.uint16) + part[hi]
    return ((total + 1) // 2).astype(np.uint8)
