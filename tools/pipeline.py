"""The relighting pipeline: one frame of multi-view capture + one mirror-ball frame -> a relit image.

hull -> low-pass -> normals -> texture (+ the photo-consistent outline in quality mode) ->
surfels (+ simplify) -> lights from the ball -> splat + shade (+ Embree shadows in quality
mode). State that outlives a frame — compiled
kernels, the ball tracker and its per-geometry tables, the shadow helpers — is kept in the
:class:`Pipeline` and reused; the mode (a :class:`~tools.modes.PipelineConfig`) may change
from one frame to the next.

The per-pixel stages after the hull (low-pass, normals, texture, outline, surfels) work
on the window of the virtual view around the object (:func:`object_window`), with a
cropped camera: aligned and with a margin so that their results are the whole view's.

This module wires stages together and times them; the numerical work is in ``hull``,
``splat`` and ``lighting``.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hull.camera import Camera
from hull.dataset import Dataset, Probe, probe_path

from .modes import ModeSchedule, PipelineConfig, preset

STAGES = (
    "hull",
    "lowpass",
    "normals",
    "texture",
    "photo",
    "surfels",
    "lights",
    "shadows",
    "render",
)


@dataclass(frozen=True, eq=False)
class FrameInput:
    """What one frame of the pipeline consumes.

    Attributes
    ----------
    index : int
        Frame number.
    cameras : list[Camera]
        The capture rig (N cameras).
    masks : (N, H, W) bool
        Silhouettes.
    images : (N, H, W, 3) float32
        Linear RGB capture images (the texture source).
    probe : (h, w, 3) float32
        The mirror-ball frame, linear RGB (HDR or linearised 8-bit).
    """

    index: int
    cameras: list
    masks: np.ndarray
    images: np.ndarray
    probe: np.ndarray


@dataclass(frozen=True, eq=False)
class FrameResult:
    """One relit frame.

    Attributes
    ----------
    index : int
    mode : str
        The mode's name.
    image : (H, W, 3) float32
        Relit linear RGB.
    timings : dict[str, float]
        Milliseconds per stage (keys from :data:`STAGES` that ran) and ``"total"``.
    stats : dict[str, float]
        Counts: hull pixels, surfels, lights.
    window : (y0, y1, x0, x1) or None
        Where in the view the per-pixel stages worked (:func:`object_window`); None for
        the whole view.
    depth_window, normals_window, color_window : arrays
        The maps of that window (below).
    depth : (H, W) float32
        The hull's depth (NaN outside).
    normals : (H, W, 3) float32
        Camera-space normals (zeros outside).
    color : (H, W, 3) float32
        The texture map (linear RGB).

    The whole-view maps are made when first read: most frames of a run need only the
    image.
    """

    index: int
    mode: str
    image: np.ndarray
    timings: dict
    stats: dict
    window: tuple[int, int, int, int] | None
    depth_window: np.ndarray
    normals_window: np.ndarray
    color_window: np.ndarray

    @functools.cached_property
    def depth(self) -> np.ndarray:
        return _pasted(self.depth_window, self.window, self.image.shape[:2], np.nan)

    @functools.cached_property
    def normals(self) -> np.ndarray:
        return _pasted(self.normals_window, self.window, self.image.shape[:2], 0.0)

    @functools.cached_property
    def color(self) -> np.ndarray:
        return _pasted(self.color_window, self.window, self.image.shape[:2], 0.0)


class _Clock:
    def __init__(self):
        self.times: dict[str, float] = {}
        self._t = time.perf_counter()
        self._start = self._t

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.times[stage] = self.times.get(stage, 0.0) + (now - self._t) * 1e3
        self._t = now

    def total(self) -> dict[str, float]:
        self.times["total"] = (time.perf_counter() - self._start) * 1e3
        return self.times


# The per-pixel stages (low-pass, normals, texture, outline, surfels) see only the window
# of the virtual view around the object. Its corners lie on multiples of this many pixels
# (the largest block of the surfel simplification, so its blocks fall as in the whole
# view), with this margin of empty pixels around the object (so every object pixel keeps
# the neighbours it has in the whole view): the results are those of the whole view.
WINDOW_ALIGN = 8
WINDOW_MARGIN = 2


def object_window(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """``(y0, y1, x0, x1)``: the aligned window around the True pixels of ``mask`` (H, W)
    bool, with a margin, within the image; None when there are none."""
    rows = np.flatnonzero(mask.any(axis=1))
    if not len(rows):
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    H, W = mask.shape
    a, m = WINDOW_ALIGN, WINDOW_MARGIN
    y0 = max(0, (int(rows[0]) - m) // a * a)
    x0 = max(0, (int(cols[0]) - m) // a * a)
    y1 = min(H, -(-(int(rows[-1]) + 1 + m) // a) * a)
    x1 = min(W, -(-(int(cols[-1]) + 1 + m) // a) * a)
    return y0, y1, x0, x1


def _pasted(part: np.ndarray, window, shape, fill) -> np.ndarray:
    """A window's map ``part`` in a whole view of ``shape`` (H, W), ``fill`` elsewhere."""
    if window is None:
        return part
    y0, y1, x0, x1 = window
    out = np.full(tuple(shape) + part.shape[2:], fill, part.dtype)
    out[y0:y1, x0:x1] = part
    return out


class Pipeline:
    """Relights frames of one capture rig seen from one virtual camera.

    Parameters
    ----------
    virtual : Camera
        The view to render.
    probe_camera : camera-like
        The camera that films the mirror ball (orients the environment in the world).
    config : PipelineConfig or str
        The starting mode (a preset name or a config).
    """

    def __init__(self, virtual: Camera, probe_camera, config: PipelineConfig | str = "fast"):
        self.virtual = virtual
        self.probe_camera = probe_camera
        self.config = preset(config) if isinstance(config, str) else config
        self._light_sources: dict[tuple, object] = {}

    def set_config(self, config: PipelineConfig | str) -> None:
        """Switch the mode; the next frame uses it (nothing is restarted)."""
        self.config = preset(config) if isinstance(config, str) else config

    def _lights(self, cfg: PipelineConfig, probe: np.ndarray, index: int):
        from lighting.temporal import BallVideoLights

        key = (cfg.lights, cfg.sampler, cfg.sampler_cfg)
        source = self._light_sources.get(key)
        if source is None:
            source = BallVideoLights(self.probe_camera, cfg.lights, cfg.sampler, cfg.sampler_cfg)
            self._light_sources[key] = source
        return source(probe, name=f"probe frame {index}")

    def process(
        self,
        frame: FrameInput,
        config: PipelineConfig | None = None,
        lights=None,
        out: np.ndarray | None = None,
    ) -> FrameResult:
        """Relight one frame (with ``config`` for this frame only, if given).

        ``lights`` (a :class:`~lighting.lights.LightSet`) replaces the lights sampled from
        ``frame.probe``: a caller that relights frames out of order on several processes
        samples them in frame order itself (:class:`tools.framepool.FramePool`), since the
        ball tracker and the temporal sampler carry state from one frame to the next.
        ``out`` ((H, W, 3) float32) receives the relit image (the result's ``image``).
        """
        from hull.texture import texture
        from hull.visual_hull import hull_depth, prepare_frame
        from splat.lowpass import lowpass_depth
        from splat.normals import estimate_normals
        from splat.render import feather_outline, render_surfels
        from splat.simplify import simplify_surfels
        from splat.surfels import make_surfels

        cfg = config or self.config
        clock = _Clock()
        hull_frame = prepare_frame(frame.cameras, frame.masks, cfg.hull)
        hd_full = hull_depth(hull_frame, self.virtual)
        # the per-pixel stages work on the window around the object (module docstring)
        window = object_window(hd_full.mask)
        hd = hd_full
        if window is not None:
            y0, y1, x0, x1 = window
            hd = hd_full.cropped(x0, y0, x1 - x0, y1 - y0)
        view = hd.camera
        clock.lap("hull")
        depth = lowpass_depth(hd.depth, hd.mask, cfg.lowpass)
        clock.lap("lowpass")
        normals = estimate_normals(depth, hd.mask, view, cfg.normals)
        clock.lap("normals")
        color = texture(
            hull_frame, frame.images, hd, cfg.texture, normals.normals, seen=False
        ).color
        clock.lap("texture")
        if cfg.photo is not None:
            from hull.photo import photo_outline

            hd = photo_outline(hull_frame, frame.images, hd, cfg.photo)
            clock.lap("photo")
        if cfg.simplify is None:
            surfels = make_surfels(depth, hd.mask, normals, color, view, cfg.surfels)
        else:
            surfels = simplify_surfels(
                depth, hd.mask, normals, color, view, cfg.simplify, cfg.surfels
            ).surfels
        clock.lap("surfels")
        if lights is None:
            lights = self._lights(cfg, frame.probe, frame.index)
            clock.lap("lights")
        occluders = None
        if cfg.shadows:
            from lighting.shadows import ShadowScene

            # The object's own surfels, as discs, are the occluders (what the hull does not
            # see from this view cannot cast shadows here).
            occluders = ShadowScene.from_discs(
                surfels.positions, surfels.normals, surfels.radii, segments=4
            )
            clock.lap("shadows")
        render = render_surfels(
            surfels, self.virtual, lights, cfg.material, cfg=cfg.render, shadows=occluders, out=out
        )
        image = feather_outline(
            render.image, render.mask, cfg.feather_px, cfg.render.background, in_place=True
        )
        clock.lap("render")
        stats = {
            "hull_pixels": int(hd.mask.sum()),
            "surfels": len(surfels),
            "lights": len(lights),
        }
        return FrameResult(
            index=frame.index,
            mode=cfg.name,
            image=image,
            timings=clock.total(),
            stats=stats,
            window=window,
            depth_window=hd.depth,
            normals_window=normals.normals,
            color_window=color,
        )

    def run(
        self, frames: Iterable[FrameInput], schedule: ModeSchedule | None = None
    ) -> Iterator[FrameResult]:
        """Process frames as they come; ``schedule`` switches the mode at given frames."""
        for frame in frames:
            if schedule is not None:
                mode = schedule.mode_at(frame.index)
                if mode != self.config.name:
                    self.set_config(mode)
            yield self.process(frame)


# --------------------------------------------------------------------- frame sources
def dataset_frames(
    dataset: Dataset,
    probe: ProbeSource | None = None,
    frames: Iterable[int] | None = None,
) -> Iterator[FrameInput]:
    """Frames of a finished data set, with probe frames from ``probe`` (default: its own)."""
    probe = probe or ProbeSource.from_dataset(dataset)
    for f in range(dataset.num_frames) if frames is None else frames:
        yield FrameInput(f, dataset.cameras, dataset.masks(f), dataset.images(f), probe.frame(f))


@dataclass(frozen=True, eq=False)
class ProbeSource:
    """Where the mirror-ball frames come from, and the camera that filmed them.

    Attributes
    ----------
    camera : camera-like
        The probe camera.
    paths : list[Path]
        One image per frame (EXR / HDR / 8-bit); frames past the end repeat the last.
    pattern : str, optional
        Instead of ``paths``: a path with one ``{}`` field for the frame number (for
        example ``".../probe/{:06d}.exr"``), for frames that are still being written.

    A video file of the ball is read by :class:`VideoProbeSource` (same interface);
    :func:`open_probe` picks the source for a path.
    """

    camera: object
    paths: list = field(default_factory=list)
    pattern: str | None = None

    @classmethod
    def from_dataset(cls, dataset: Dataset) -> ProbeSource:
        if dataset.probe is None:
            raise ValueError(
                f"{dataset.root}: the data set has no mirror-ball probe; give one with --probe"
            )
        paths = [dataset.root / probe_path(f) for f in range(dataset.num_frames)]
        return cls(dataset.probe.camera, paths)

    @classmethod
    def from_folder(cls, folder: str | Path, camera) -> ProbeSource:
        folder = Path(folder)
        exts = {".exr", ".hdr", ".png", ".jpg", ".jpeg"}
        paths = sorted(
            p
            for p in folder.iterdir()
            if p.suffix.lower() in exts and not p.name.endswith("_preview.png")
        )
        if not paths:
            raise ValueError(f"{folder}: no probe images (.exr, .hdr, .png, .jpg) found")
        return cls(camera, paths)

    def path(self, index: int) -> Path:
        """The file of probe frame ``index``."""
        if self.pattern is not None:
            return Path(self.pattern.format(index))
        return Path(self.paths[min(index, len(self.paths) - 1)])

    def frame(self, index: int) -> np.ndarray:
        """(h, w, 3) float32 linear RGB of probe frame ``index``."""
        from lighting.hdr_io import read_hdr
        from lighting.mirrorball import frame_to_linear

        path = self.path(index)
        if path.suffix.lower() in (".exr", ".hdr"):
            return read_hdr(path)
        import cv2

        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"{path}: not a readable image")
        linear, _ = frame_to_linear(np.ascontiguousarray(bgr[..., ::-1]), name=str(path))
        return linear


_IMAGE_SUFFIXES = {".exr", ".hdr", ".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp"}


class VideoProbeSource:
    """Mirror-ball frames decoded from a video file (PyAV), with the camera that filmed them.

    The same interface as :class:`ProbeSource` (``camera``, ``path(index)``,
    ``frame(index)``). The file stays open between calls and frames are decoded in order:
    asking for frame ``i + 1`` after frame ``i`` decodes one more frame, asking again for
    ``i`` returns it from memory, and only a step backwards re-opens the file and decodes
    from the start. Frame ``i`` is the ``i``-th frame the decoder outputs (presentation
    order), whatever the container's time stamps.

    Parameters
    ----------
    video : path
        A video file (MP4, MKV, MOV ...) of the mirror ball, 8-bit sRGB (as cameras record).
    camera : camera-like
        The probe camera; its ``width`` x ``height`` must be the video's frame size, give
        or take one pixel of padding at the right / bottom edge (H.264 in yuv420p has even
        sizes only, so :class:`tools.video.VideoWriter` pads odd ones by a pixel), which is
        cropped off.

    Attributes
    ----------
    camera : camera-like
    video : Path
    num_frames : int or None
        The frame count the container declares (None where it does not say, e.g. MKV).
    opens : int
        How many times the file has been opened (1 for any run that only moves forward).
    """

    def __init__(self, video: str | Path, camera):
        self.video = Path(video)
        self.camera = camera
        if not self.video.is_file():
            raise ValueError(f"{self.video}: probe video not found")
        self._container = None
        self._decoded = None  # iterator over decoded av.VideoFrame
        self._next = 0  # index of the frame the iterator yields next
        self._last: tuple[int, np.ndarray] | None = None
        self.opens = 0  # how many times the file was opened (decoding from the start)
        self._open()
        frames = int(self._container.streams.video[0].frames or 0)
        self.num_frames = frames if frames > 0 else None

    def _open(self) -> None:
        import av

        self.close()
        try:
            container = av.open(str(self.video), mode="r")
        except av.error.FFmpegError as e:
            raise ValueError(f"{self.video}: not a readable video file ({e})") from None
        if not container.streams.video:
            container.close()
            raise ValueError(f"{self.video}: expected a video stream, got none")
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        self._container = container
        self._decoded = container.decode(stream)
        self._next = 0
        self.opens += 1

    def close(self) -> None:
        """Close the file (a later :meth:`frame` re-opens it)."""
        if self._container is not None:
            self._container.close()
        self._container = None
        self._decoded = None

    def __enter__(self) -> VideoProbeSource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def path(self, index: int) -> Path:
        """The file that holds probe frame ``index`` (the video itself)."""
        return self.video

    def frame(self, index: int) -> np.ndarray:
        """(h, w, 3) float32 linear RGB of probe frame ``index`` (0-based).

        Raises ValueError naming the file when ``index`` is past the end of the video or the
        video cannot be decoded.
        """
        import av

        from lighting.mirrorball import frame_to_linear

        index = int(index)
        if index < 0:
            raise ValueError(f"index: expected a frame number >= 0, got {index}")
        if self._last is not None and self._last[0] == index:
            return self._last[1]
        if self._decoded is None or index < self._next:
            self._open()
        decoded = None
        try:
            while self._next <= index:
                decoded = next(self._decoded, None)
                if decoded is None:
                    count = self._next
                    self.close()
                    raise ValueError(
                        f"{self.video}: expected probe frame {index}, got a video of "
                        f"{count} frames (0..{count - 1})"
                    )
                self._next += 1
        except av.error.FFmpegError as e:
            self.close()
            raise ValueError(
                f"{self.video}: cannot decode probe frame {self._next} (corrupt video? {e})"
            ) from None
        rgb = decoded.to_ndarray(format="rgb24")
        rgb = self._fit(rgb, index)
        linear, _ = frame_to_linear(rgb, name=f"{self.video} frame {index}")
        self._last = (index, linear)
        return linear

    def _fit(self, rgb: np.ndarray, index: int) -> np.ndarray:
        """Crop a one-pixel padding; refuse any other mismatch with the probe camera."""
        w, h = getattr(self.camera, "width", None), getattr(self.camera, "height", None)
        if w is None or h is None:
            return rgb
        got_h, got_w = rgb.shape[:2]
        if (got_h, got_w) == (h, w):
            return rgb
        if 0 <= got_h - h <= 1 and 0 <= got_w - w <= 1:
            return np.ascontiguousarray(rgb[:h, :w])
        raise ValueError(
            f"{self.video}: frame {index}: expected {w}x{h} to match the probe camera, "
            f"got {got_w}x{got_h}"
        )


def open_probe(path: str | Path, camera=None) -> ProbeSource | VideoProbeSource:
    """The mirror-ball video at ``path``: a data set, a folder of frames, or a video file.

    Parameters
    ----------
    path : path
        A finished data set (its probe frames and probe camera), a folder of probe images
        (.exr / .hdr / 8-bit), or a video file.
    camera : camera-like, optional
        The probe camera. Needed for a folder or a video; for a data set it replaces the
        data set's own.
    """
    from dataclasses import replace

    from hull.dataset import MANIFEST

    path = Path(path)
    if (path / MANIFEST).is_file():
        source = ProbeSource.from_dataset(Dataset(path))
        return source if camera is None else replace(source, camera=camera)
    if not path.exists():
        raise ValueError(f"{path}: no such data set, folder of probe frames or video file")
    kind = "folder of probe frames" if path.is_dir() else "probe video"
    if path.is_file() and path.suffix.lower() in _IMAGE_SUFFIXES:
        raise ValueError(
            f"{path}: expected a data set, a folder of probe frames or a video file, got an image "
            "(put the frames in a folder)"
        )
    if camera is None:
        raise ValueError(
            f"--probe-camera: a {kind} ({path}) needs its camera "
            "(a JSON file with K, R, t, width, height)"
        )
    if path.is_dir():
        return ProbeSource.from_folder(path, camera)
    return VideoProbeSource(path, camera)


def follow_frames(
    root,
    probe: ProbeSource,
    *,
    poll_s: float = 0.05,
    idle_timeout_s: float = 10.0,
) -> Iterator[FrameInput]:
    """Frames of a data-set folder that is still being filled, each as soon as it is complete.

    The rig (``transforms.json``) must be there first. Frame ``f`` is complete when every
    camera's image and mask and the probe frame exist; writers rename whole files into
    place (``hull.dataset.atomic_write``), so an existing file is a finished one. The
    frames are yielded in order; the generator ends when ``dataset.json`` has appeared and
    every frame it counts has been yielded, or when no new frame has come for
    ``idle_timeout_s`` seconds.

    Parameters
    ----------
    root : path
        The folder being filled.
    probe : ProbeSource
        Where each frame's mirror-ball image will appear (e.g. ``pattern=".../probe/{:06d}.exr"``).
    poll_s : float
        Seconds between looks at the folder.
    idle_timeout_s : float
        Give up waiting after this long without a new frame.
    """
    from hull.dataset import MANIFEST, image_path, mask_path, read_png, srgb_to_linear
    from hull.transforms import read_transforms

    root = Path(root)
    deadline = time.monotonic() + idle_timeout_s
    rig = root / "transforms.json"
    while True:
        # A rig file copied in place rather than renamed may be seen half written: it is
        # read again until it parses or the wait runs out (then its error is raised).
        try:
            cameras = read_transforms(rig).cameras
            break
        except ValueError as e:
            if time.monotonic() > deadline:
                if not rig.is_file():
                    raise ValueError(
                        f"{rig}: not there after {idle_timeout_s} s (the rig comes first)"
                    ) from None
                raise e from None
        time.sleep(poll_s)
    f = 0
    while True:
        needed = [root / image_path(f, c) for c in range(len(cameras))]
        needed += [root / mask_path(f, c) for c in range(len(cameras))] + [probe.path(f)]
        if all(p.is_file() for p in needed):
            images = np.stack(
                [srgb_to_linear(read_png(root / image_path(f, c))) for c in range(len(cameras))]
            )
            masks = np.stack(
                [read_png(root / mask_path(f, c), grey=True) > 127 for c in range(len(cameras))]
            )
            yield FrameInput(f, cameras, masks, images, probe.frame(f))
            f += 1
            deadline = time.monotonic() + idle_timeout_s
            continue
        if f >= _manifest_frames(root / MANIFEST):
            return
        if time.monotonic() > deadline:
            return
        time.sleep(poll_s)


def _manifest_frames(manifest: Path) -> float:
    """The frame count of a data set's manifest; infinite while it is absent or half written."""
    import json

    try:
        return int(json.loads(manifest.read_text()).get("num_frames", 0))
    except (OSError, ValueError, TypeError, AttributeError):
        return math.inf


def relight_frame(dataset_root, frame: int, *, probe_root=None, mode: str = "fast") -> np.ndarray:
    """Relight one frame of a data set in one call (a fresh pipeline; for offline batch jobs).

    Parameters
    ----------
    dataset_root : path
        A finished data set.
    frame : int
    probe_root : path, optional
        Another data set whose mirror-ball video lights the frame (default: the data set's own).
    mode : str
        ``fast`` or ``quality``.

    Returns
    -------
    (H, W, 3) float32 linear RGB of the virtual view.
    """
    ds = Dataset(dataset_root)
    if ds.virtual_camera is None:
        raise ValueError(f"{dataset_root}: the data set has no virtual camera")
    probe = ProbeSource.from_dataset(Dataset(probe_root) if probe_root else ds)
    pipe = Pipeline(ds.virtual_camera, probe.camera, mode)
    (result,) = list(pipe.run(dataset_frames(ds, probe, [frame])))
    return result.image


__all__ = [
    "STAGES",
    "FrameInput",
    "FrameResult",
    "Pipeline",
    "ProbeSource",
    "Probe",
    "VideoProbeSource",
    "open_probe",
    "dataset_frames",
    "follow_frames",
    "relight_frame",
]
