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

import dataclasses
import functools
import math
import time
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from hullsplat.hull.camera import Camera
from hullsplat.hull.dataset import Dataset, Probe, probe_path, probe_side_path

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
    probe : (h, w, 3) float32 or None
        The mirror-ball frame, linear RGB (HDR or linearised 8-bit); for a pipeline whose
        probe camera is :data:`LATLONG_PROBE`, the frame's lat-long environment map
        (H, 2H, 3) in the world frame instead. None: no light (only for
        ``shading="unlit"``, which samples none).
    """

    index: int
    cameras: list
    masks: np.ndarray
    images: np.ndarray
    probe: np.ndarray | None

    def restricted(self, cameras) -> FrameInput:
        """This frame seen by the capture cameras ``cameras`` (indices, in that order) only:
        their cameras, masks and images (the probe as it is). For held-out views: the hull
        and texture of the other cameras, rendered into the one left out."""
        idx = [int(c) for c in cameras]
        n = len(self.cameras)
        bad = [c for c in idx if not 0 <= c < n]
        if bad or not idx:
            raise ValueError(
                f"cameras: expected indices of the frame's {n} cameras, got {list(cameras)!r}"
            )
        return FrameInput(
            self.index,
            [self.cameras[c] for c in idx],
            self.masks[idx],
            self.images[idx],
            self.probe,
        )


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
    covered_pixels : (M,) int64 or None
        Row-major indices of the pixels the splats cover, ascending (the renderer's
        ``pixels``); ``coverage`` is them as an (H, W) bool map.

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
    covered_pixels: np.ndarray | None = None

    @functools.cached_property
    def coverage(self) -> np.ndarray:
        out = np.zeros(self.image.shape[0] * self.image.shape[1], bool)
        if self.covered_pixels is not None:
            out[self.covered_pixels] = True
        return out.reshape(self.image.shape[:2])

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


class LatLongProbe:
    """The probe "camera" of a source whose frames are lat-long environment maps.

    Such maps (H, 2H, 3), row 0 = +Y, are already in the world frame: there is no ball to
    find and no camera to place it. :class:`Pipeline` samples its lights from each map
    directly when its ``probe_camera`` is one of these (:data:`LATLONG_PROBE`).
    """

    def __repr__(self) -> str:
        return "LATLONG_PROBE"


LATLONG_PROBE = LatLongProbe()


@dataclass(frozen=True)
class _FrameNames:
    """What errors call a ball probe's frames: its files (``paths`` or ``pattern``) or a
    video's frames (picklable, unlike a bound method of an open video)."""

    paths: tuple = ()
    pattern: str | None = None
    video: str | None = None

    def __call__(self, index: int) -> str:
        if self.video is not None:
            return f"{self.video}: frame {index}"
        if self.pattern is not None:
            return self.pattern.format(index)
        if self.paths:
            return str(self.paths[min(int(index), len(self.paths) - 1)])
        return f"probe frame {index}"


class BallProbeCamera:
    """The camera of a mirror-ball probe, with what the run knows of its ball.

    Camera-like: ``K``, ``R``, ``t``, ``width``, ``height`` are ``camera``'s. The probe
    sources (:class:`ProbeSource`, :class:`VideoProbeSource`) hand it to :class:`Pipeline`
    as their ``camera``; the pipeline takes the user's circle from it, names the frames'
    files in its errors, and records the circle and lights of every frame in it (for
    ``timings.json`` and the report: :func:`ball_record`).

    Parameters
    ----------
    camera : camera-like
    circle : BallCircle, optional
        The user's circle (``--probe-circle``): used as it is on every frame, no search.
    names : callable, optional
        Frame index -> what errors call that frame (its file).

    Attributes
    ----------
    circles : dict[int, dict]
        Per frame: the circle used (:meth:`lighting.mirrorball.BallCircle.to_dict`).
    lights : dict[int, LightSet]
        The lights of the last ``keep_lights`` frames recorded.
    """

    keep_lights = 256

    def __init__(self, camera, circle=None, names=None):
        self.camera = camera
        self.circle = circle
        self.names = names or _FrameNames()
        self.circles: dict[int, dict] = {}
        self.lights: dict = {}

    K = property(lambda self: self.camera.K)
    R = property(lambda self: self.camera.R)
    t = property(lambda self: self.camera.t)
    width = property(lambda self: self.camera.width)
    height = property(lambda self: self.camera.height)

    def __repr__(self) -> str:
        return f"BallProbeCamera({self.camera!r}, circle={self.circle!r})"

    def frame_name(self, index: int) -> str:
        return self.names(index)

    def record(self, index: int, circle, given: bool, lights) -> None:
        """Keep frame ``index``'s circle (and its lights, for a while)."""
        self.circles[int(index)] = circle.to_dict(given)
        self.lights[int(index)] = lights
        while len(self.lights) > self.keep_lights:
            self.lights.pop(next(iter(self.lights)))


def ball_camera(camera, circle=None, names=None):
    """``camera`` as a :class:`BallProbeCamera` with ``circle`` and ``names`` (its own
    camera taken out of an older one); None and :data:`LATLONG_PROBE` as they are."""
    if camera is None or isinstance(camera, LatLongProbe):
        return camera
    if isinstance(camera, BallProbeCamera):
        camera = camera.camera
    return BallProbeCamera(camera, circle, names)


def ball_record(probe, index: int) -> dict | None:
    """What lit frame ``index`` of a run from a mirror-ball ``probe``: ``circle`` (the circle
    used, :meth:`lighting.mirrorball.BallCircle.to_dict`), and where the lights were kept
    ``lights`` (the frame's LightSet) and ``camera``; None for environment maps or a frame
    not (yet) sampled. For several ball views (:class:`BallViewsSource`) the first view's,
    with ``views``: every view's, each with ``y0``, its first row in the frame."""
    cam = getattr(probe, "camera", None)
    if isinstance(cam, BallViewsCamera):
        views = [_view_record(v, index) for v in cam.views]
        if any(v is None for v in views):
            return None
        for v, y0 in zip(views, cam.offsets, strict=True):
            v["y0"] = y0
        return {**views[0], "views": views}
    return _view_record(cam, index)


def _view_record(cam, index: int) -> dict | None:
    """:func:`ball_record` of one ball's camera."""
    if not isinstance(cam, BallProbeCamera) or int(index) not in cam.circles:
        return None
    return {
        "circle": cam.circles[int(index)],
        "lights": cam.lights.get(int(index)),
        "camera": cam.camera,
    }


def view_image(frame: np.ndarray, view: dict) -> np.ndarray:
    """One view's image in a probe frame of several ball views, by its record (``view``:
    an entry of :func:`ball_record`'s ``views``)."""
    cam = view["camera"]
    return frame[view["y0"] : view["y0"] + int(cam.height), : int(cam.width)]


def unwrapped_probe(frame: np.ndarray, record: dict, height: int = 64, *, name="probe frame"):
    """The lat-long :class:`~lighting.envmap.EnvironmentMap` (``height`` x 2 ``height``) of
    a mirror-ball probe frame (linear RGB), unwrapped on the circles the run used for it
    (``record``: :func:`ball_record`); several views' maps merged by their shares
    (:meth:`lighting.sampling.BallLightSampler.unwrap`)."""
    from hullsplat.lighting.mirrorball import (
        BallCircle,
        UnwrapConfig,
        ball_from_circle,
        unwrap_ball,
    )

    def geom(r):
        c = r["circle"]
        return ball_from_circle(r["camera"], BallCircle(c["cx"], c["cy"], c["radius"]))

    cfg = UnwrapConfig(height=height)
    views = record.get("views")
    if not views:
        return unwrap_ball(frame, geom(record), cfg, name=name).env
    from hullsplat.lighting.sampling import BallLightSampler, SamplerConfig

    sampler = BallLightSampler(
        [geom(v) for v in views], 1, "median_cut", SamplerConfig(work_height=height), cfg
    )
    return sampler.unwrap([view_image(frame, v) for v in views], name=name).env


class _MapLights:
    """Lat-long maps in, light sets out, for one (k, method, cfg): through a
    :class:`~lighting.temporal.TemporalSampler` (steady lights over a changing map), and
    the lights of the last map kept: the same array again (a static environment, or a
    probe holding its last frame) costs an identity check, not a sampling."""

    def __init__(self, k: int, method: str, cfg):
        from hullsplat.lighting.temporal import TemporalSampler

        self._sampler = TemporalSampler(k, method, cfg)
        self._map = None
        self._lights = None

    def __call__(self, data: np.ndarray, *, name: str = "map"):
        from hullsplat.lighting.envmap import EnvironmentMap

        if data is self._map:
            return self._lights
        try:
            env = EnvironmentMap(data)
        except ValueError as e:
            raise ValueError(f"{name}: {e}") from None
        lights = self._sampler(env)
        self._map, self._lights = data, lights
        return lights


class Pipeline:
    """Relights frames of one capture rig seen from one virtual camera.

    Parameters
    ----------
    virtual : Camera
        The view to render.
    probe_camera : camera-like or LatLongProbe
        The camera that films the mirror ball (orients the environment in the world); or
        :data:`LATLONG_PROBE` (an :class:`EnvProbeSource`'s ``camera``): the frames' probes
        are lat-long environment maps, and the lights are sampled from them directly
        (with the mode's sampler and number of lights). A map that comes again (the same
        array object: a static environment file) reuses the lights sampled from it.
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

    def sample_lights(self, config: PipelineConfig, probe: np.ndarray | None, index: int):
        """The lights of frame ``index`` sampled from its probe frame ``probe`` with
        ``config``, as :meth:`process` would, without relighting the frame: the ball
        tracker and the temporal sampler advance as if it had been (a resumed run samples
        the frames it does not relight again, in order). None for an unlit mode."""
        return self._lights(config, probe, index)

    def _lights(self, cfg: PipelineConfig, probe: np.ndarray | None, index: int):
        """The lights of frame ``index`` sampled from ``probe``; None for an unlit mode
        (nothing is sampled)."""
        from hullsplat.lighting.temporal import BallVideoLights

        if cfg.shading == "unlit":
            return None
        if probe is None:
            raise ValueError(
                f"probe: frame {index} has no probe frame; shading={cfg.shading!r} needs one "
                "(or shading='unlit')"
            )
        scfg = cfg.sampler_cfg
        if scfg.glossy_shininess is not None and scfg.glossy_shininess != cfg.material.shininess:
            # the glossy residual is prefiltered for the material being shaded
            scfg = dataclasses.replace(scfg, glossy_shininess=float(cfg.material.shininess))
        key = (cfg.lights, cfg.sampler, scfg)
        source = self._light_sources.get(key)
        if source is None:
            if isinstance(self.probe_camera, LatLongProbe):
                source = _MapLights(cfg.lights, cfg.sampler, scfg)
            else:  # one ball's camera, or every view's; the given circle(s) with them
                cam = self.probe_camera
                source = BallVideoLights(
                    list(cam.views) if isinstance(cam, BallViewsCamera) else cam,
                    cfg.lights,
                    cfg.sampler,
                    scfg,
                    initial=getattr(cam, "circle", None),
                    initial_name="--probe-circle",
                )
            self._light_sources[key] = source
        cam = self.probe_camera
        if isinstance(cam, BallViewsCamera):
            lights = source(cam.split(probe), name=cam.frame_names(index))
            for v, circle, given in zip(
                cam.views, source.last_circles, source.circles_given, strict=True
            ):
                v.record(index, circle, given, lights)
            return lights
        if not isinstance(cam, BallProbeCamera):
            return source(probe, name=f"probe frame {index}")
        lights = source(probe, name=cam.frame_name(index))
        if source.last_circle is not None:
            cam.record(index, source.last_circle, source.circle_given, lights)
        return lights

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
        With ``shading="unlit"`` no lights are sampled (``lights`` is not used) and the
        image is the texture's colour as splatted (:attr:`PipelineConfig.shading`).
        """
        from hullsplat.hull.texture import texture
        from hullsplat.hull.visual_hull import hull_depth, prepare_frame
        from hullsplat.splat.lowpass import lowpass_depth
        from hullsplat.splat.normals import estimate_normals
        from hullsplat.splat.render import feather_outline, render_surfels
        from hullsplat.splat.simplify import simplify_surfels
        from hullsplat.splat.surfels import make_surfels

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
        if cfg.refine is not None:
            from hullsplat.hull.refine import refine_depth

            hd = refine_depth(hull_frame, frame.images, hd, cfg.refine)
            clock.lap("refine")
        depth = lowpass_depth(hd.depth, hd.mask, cfg.lowpass)
        clock.lap("lowpass")
        normals = estimate_normals(depth, hd.mask, view, cfg.normals)
        clock.lap("normals")
        color = texture(
            hull_frame, frame.images, hd, cfg.texture, normals.normals, seen=False
        ).color
        clock.lap("texture")
        if cfg.photo is not None:
            from hullsplat.hull.photo import photo_outline

            hd = photo_outline(hull_frame, frame.images, hd, cfg.photo)
            clock.lap("photo")
        if cfg.simplify is None:
            surfels = make_surfels(depth, hd.mask, normals, color, view, cfg.surfels)
        else:
            surfels = simplify_surfels(
                depth, hd.mask, normals, color, view, cfg.simplify, cfg.surfels
            ).surfels
        clock.lap("surfels")
        unlit = cfg.shading == "unlit"
        if unlit:
            lights = None
        elif lights is None:
            lights = self._lights(cfg, frame.probe, frame.index)
            clock.lap("lights")
        occluders = None
        if cfg.shadows and not unlit:
            from hullsplat.lighting.shadows import ShadowScene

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
            "lights": 0 if lights is None else len(lights),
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
            covered_pixels=render.pixels,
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
        The probe camera, in the world the lights are sampled in (turned by
        ``rotation_deg``: see :meth:`with_rotation`).
    paths : list[Path]
        One image per frame (EXR / HDR / 8-bit); frames past the end repeat the last.
    pattern : str, optional
        Instead of ``paths``: a path with one ``{}`` field for the frame number (for
        example ``".../probe/{:06d}.exr"``), for frames that are still being written.
    rotation_deg : float
        How far the environment has been turned about +Y (:meth:`with_rotation`), for the
        record; the turn itself is in ``camera``.
    circle : BallCircle, optional
        The ball's circle in the frames, given by the user (``--probe-circle``): used as it
        is on every frame, no search. ``camera`` becomes a :class:`BallProbeCamera` that
        carries it (and names the frames' files in errors).

    A video file of the ball is read by :class:`VideoProbeSource` (same interface);
    lat-long / angular environment files by :class:`EnvProbeSource`; :func:`open_probe`
    picks the source for a path.
    """

    camera: object
    paths: list = field(default_factory=list)
    pattern: str | None = None
    rotation_deg: float = 0.0
    circle: object = None

    def __post_init__(self):
        names = _FrameNames(tuple(str(p) for p in self.paths), self.pattern)
        object.__setattr__(self, "camera", ball_camera(self.camera, self.circle, names))
        object.__setattr__(self, "_warned", [])

    @property
    def num_frames(self) -> int | None:
        """The number of probe frames (None for a ``pattern``: frames still to come)."""
        return None if self.pattern is not None else len(self.paths)

    def with_rotation(self, degrees: float) -> ProbeSource:
        """The same frames, the environment they show turned about +Y by ``degrees``
        (counter-clockwise seen from above): the probe camera turned with it
        (:func:`turned_camera`), so every sampler sees the turned world."""
        return replace(
            self,
            camera=turned_camera(self.camera, degrees),
            rotation_deg=self.rotation_deg + float(degrees),
        )

    def describe(self) -> dict:
        """What lights the run, for ``timings.json``: path, kind, rotation, frame count."""
        where = self.pattern if self.pattern is not None else Path(self.paths[0]).parent
        return {
            "path": str(where),
            "kind": "ball",
            "rotation_deg": self.rotation_deg,
            "frames": self.num_frames,
        }

    @classmethod
    def from_dataset(cls, dataset: Dataset, circle=None) -> ProbeSource | BallViewsSource:
        """The data set's probe frames and camera; where the data set films its ball from
        the side too (``probe.side_camera``, ``probe_side/``), both views as one
        :class:`BallViewsSource` (``circle``, if given, is the first view's)."""
        if dataset.probe is None:
            raise ValueError(
                f"{dataset.root}: the data set has no mirror-ball probe; give one with --probe"
            )
        paths = [dataset.root / probe_path(f) for f in range(dataset.num_frames)]
        source = cls(dataset.probe.camera, paths, circle=circle)
        side = dataset.probe.side_camera
        if side is None:
            return source
        side_paths = [dataset.root / probe_side_path(f) for f in range(dataset.num_frames)]
        return BallViewsSource((source, cls(side, side_paths)))

    @classmethod
    def from_folder(cls, folder: str | Path, camera, circle=None) -> ProbeSource:
        folder = Path(folder)
        exts = _BALL_SUFFIXES
        paths = sorted(
            p
            for p in folder.iterdir()
            if p.suffix.lower() in exts and not p.name.endswith("_preview.png")
        )
        if not paths:
            raise ValueError(
                f"{folder}: no probe images ({', '.join(sorted(_BALL_SUFFIXES))}) found"
            )
        return cls(camera, paths, circle=circle)

    def path(self, index: int) -> Path:
        """The file of probe frame ``index``."""
        if self.pattern is not None:
            return Path(self.pattern.format(index))
        return Path(self.paths[min(index, len(self.paths) - 1)])

    def frame(self, index: int) -> np.ndarray:
        """(h, w, 3) float32 linear RGB of probe frame ``index``: HDR files as they are,
        8- and 16-bit images (PNG, JPEG, TGA, TIFF ...) decoded from sRGB, with one
        :class:`ProbeWarning` that their highlights are clipped
        (:func:`lighting.envmap.read_map_image`)."""
        from hullsplat.lighting.envmap import check_radiance, read_map_image

        path = self.path(index)
        image, clipped = read_map_image(path)
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"{path}: expected an RGB image, got shape {image.shape}")
        if clipped and not self._warned:
            self._warned.append(path)
            _warn(
                f"{path}: an 8-bit image, not HDR: decoded from sRGB to linear, but its "
                "highlights are clipped (the ball's reflections of the sun and lamps are "
                "dimmer than they were); .hdr or .exr frames hold the true light"
            )
        return check_radiance(image, str(path))


_IMAGE_SUFFIXES = {".exr", ".hdr", ".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp"}
_BALL_SUFFIXES = {
    ".exr",
    ".hdr",
    ".png",
    ".jpg",
    ".jpeg",
    ".tga",
    ".tif",
    ".tiff",
    ".bmp",
    ".webp",
}
_HDR_SUFFIXES = {".exr", ".hdr"}


class ProbeWarning(UserWarning):
    """A probe that lights the run, but not as asked: shorter than the capture (its last
    frame held), or an 8-bit file (its highlights clipped)."""


def _warn(message: str) -> None:
    """Issue a :class:`ProbeWarning`: one line on stderr (the command line shows it as
    ``hullsplat: warning: message``; Python's default display, for library use, as
    ``hullsplat:0: ProbeWarning: message``: its location is no source file, so no line of
    code is printed under it). Filters and ``pytest.warns`` see it as any warning."""
    warnings.warn_explicit(
        message, ProbeWarning, filename="hullsplat", lineno=0, module="hullsplat"
    )


def check_degrees(degrees, name: str = "--probe-rotate") -> float:
    """``degrees`` as a finite float, else ValueError naming ``name``."""
    try:
        value = float(degrees)
    except (TypeError, ValueError):
        value = math.nan
    if isinstance(degrees, bool) or not math.isfinite(value):
        raise ValueError(f"{name}: expected a finite number of degrees, got {degrees!r}")
    return value


def turned_camera(camera, degrees: float):
    """The probe camera of a world turned about +Y by ``degrees``.

    Positive degrees turn the environment counter-clockwise seen from above (+Y toward the
    eye), the right-handed turn R_y: +X moves toward -Z. A direction d that the camera saw
    in the world is then seen as ``R_y d``: the camera's world-to-camera rotation becomes
    ``R @ R_y.T`` (its centre turns with it). Every sampler then samples the turned
    world: the ball's pixels see turned directions, and the cells of LL, median cut or the
    unwrapped map, fixed in the world, cut it as they would any other environment (a turn
    by a whole number of LL columns moves the lights' colours exactly, one cell over).

    Parameters
    ----------
    camera : camera-like
        ``K``, ``R``, ``t``, ``width``, ``height``.
    degrees : float

    Returns
    -------
    Camera
        ``camera`` itself when ``degrees`` is 0.
    """
    degrees = check_degrees(degrees)
    if degrees == 0.0:
        return camera
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    r_y = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return Camera(
        camera.K, np.asarray(camera.R, np.float64) @ r_y.T, camera.t, camera.width, camera.height
    )


class ProbeEndError(ValueError):
    """A probe video ran out of frames: ``count`` is how many it has."""

    def __init__(self, message: str, count: int):
        super().__init__(message)
        self.count = count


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
    rotation_deg : float
        Turn the environment about +Y by this much (counter-clockwise seen from above):
        the camera is turned with it (:func:`turned_camera`).
    circle : BallCircle, optional
        The ball's circle in the frames (``--probe-circle``): used as it is, no search.

    Attributes
    ----------
    camera : BallProbeCamera
        The probe camera, turned by ``rotation_deg``, with ``circle``.
    rotation_deg : float
    video : Path
    num_frames : int or None
        The frame count the container declares (None where it does not say, e.g. MKV).
    opens : int
        How many times the file has been opened (1 for any run that only moves forward).
    """

    def __init__(self, video: str | Path, camera, rotation_deg: float = 0.0, circle=None):
        self.video = Path(video)
        self.rotation_deg = check_degrees(rotation_deg)
        self.circle = circle
        self.camera = ball_camera(
            turned_camera(camera, self.rotation_deg), circle, _FrameNames(video=str(self.video))
        )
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

    def describe(self) -> dict:
        """What lights the run, for ``timings.json``: path, kind, rotation, frame count."""
        return {
            "path": str(self.video),
            "kind": "ball",
            "rotation_deg": self.rotation_deg,
            "frames": self.num_frames,
        }

    def frame(self, index: int) -> np.ndarray:
        """(h, w, 3) float32 linear RGB of probe frame ``index`` (0-based).

        Raises ValueError naming the file when ``index`` is past the end of the video
        (:class:`ProbeEndError`, with the video's frame count) or the video cannot be decoded.
        """
        import av
        from hullsplat.lighting.mirrorball import frame_to_linear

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
                    raise ProbeEndError(
                        f"{self.video}: expected probe frame {index}, got a video of "
                        f"{count} frames (0..{count - 1})",
                        count,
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


class EnvProbeSource:
    """Environment maps as the light: one static file, or a folder of one map per frame.

    Each file is a lat-long map (w = 2 h, row 0 = +Y: DESIGN.md) or an angular map (square:
    Debevec's light-probe format, turned into a lat-long map of half its size by
    :func:`lighting.envmap.angular_to_latlong`), told apart by its shape
    (:func:`lighting.envmap.map_format`) unless ``format`` says which. HDR files (.hdr,
    .exr) are read as they are; an 8- or 16-bit image is decoded from sRGB to linear, with
    one :class:`ProbeWarning` that its highlights are clipped. The frames this source
    gives are lat-long maps in the world frame, turned about +Y by ``rotation_deg``; its
    ``camera`` is :data:`LATLONG_PROBE`, so :class:`Pipeline` samples its lights from the
    maps (no ball, no probe camera). The first file is read when the source is made, so a
    bad one is refused before anything is written.

    Parameters
    ----------
    paths : list of path
        The map files: one per frame, in frame order, or one (``static``).
    static : bool
        ``paths[0]`` lights every frame: it is read once, and every frame gets the same
        array (the pipeline samples its lights once).
    format : {"latlong", "angular"} or None
        The files' format; None: by each file's shape.
    rotation_deg : float
        Turn the environment about +Y by this many degrees, counter-clockwise seen from
        above (:meth:`lighting.envmap.EnvironmentMap.turned_y`: a whole number of texel
        columns is an exact shift).
    where : path, optional
        What the source is called in messages and in :meth:`describe` (default: the file,
        or the folder of the files).

    Attributes
    ----------
    camera : LatLongProbe
    kind : str
        The first file's format (``latlong`` or ``angular``); every file has its size.
    size : (int, int)
        The files' width and height in pixels.
    num_frames : int or None
        The number of maps; None for a static file (it lights any number of frames).
    clipped : bool
        An 8- or 16-bit file was read.
    """

    camera = LATLONG_PROBE

    def __init__(
        self,
        paths,
        *,
        static: bool = False,
        format: str | None = None,
        rotation_deg: float = 0.0,
        where=None,
    ):
        if format not in (None, "latlong", "angular"):
            raise ValueError(
                f"--probe-format: expected latlong or angular (or nothing: by shape), got {format!r}"
            )
        self.paths = [Path(p) for p in paths]
        if not self.paths:
            raise ValueError(f"{where}: no environment maps (.hdr, .exr) found")
        self.static = bool(static)
        self.format = format
        self.rotation_deg = check_degrees(rotation_deg)
        self.where = Path(where) if where is not None else self.paths[0]
        self.clipped = False
        self.kind: str | None = None
        self.size: tuple[int, int] | None = None
        self._cached: tuple[int, np.ndarray] = (0, self._read(self.paths[0]))

    @classmethod
    def from_file(cls, path, format: str | None = None, rotation_deg: float = 0.0):
        """One environment file that lights every frame."""
        return cls([path], static=True, format=format, rotation_deg=rotation_deg)

    @classmethod
    def from_folder(cls, folder, format: str | None = None, rotation_deg: float = 0.0):
        """A folder of .hdr / .exr maps, one per frame, sorted by name.

        Without ``format``, a first file of any other shape than 2:1 or square is refused
        as a folder of mirror-ball frames without their camera.
        """
        folder = Path(folder)
        paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in _HDR_SUFFIXES)
        if not paths:
            raise ValueError(f"{folder}: no environment maps (.hdr, .exr) found")
        if format is None:
            from hullsplat.lighting.envmap import read_map_image

            first, _ = read_map_image(paths[0])
            h, w = first.shape[:2]
            if w not in (h, 2 * h):
                raise ValueError(
                    f"--probe-camera: {folder} holds HDR images ({paths[0].name}: {w}x{h}) that "
                    "are neither 2:1 lat-long nor square angular environment maps; as mirror-ball "
                    "frames they need their camera (a JSON file with K, R, t, width, height)"
                )
        return cls(paths, format=format, rotation_deg=rotation_deg, where=folder)

    @property
    def num_frames(self) -> int | None:
        return None if self.static else len(self.paths)

    def _read(self, path: Path) -> np.ndarray:
        """The lat-long map (H, 2H, 3) float32, read-only, of the file ``path``."""
        from hullsplat.lighting.envmap import environment_from_image, map_format, read_map_image

        image, clipped = read_map_image(path)
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"{path}: expected an RGB image, got shape {image.shape}")
        h, w = image.shape[:2]
        if self.size is not None and (w, h) != self.size:
            raise ValueError(
                f"{path}: expected a {self.size[0]}x{self.size[1]} {self.kind} map like "
                f"{self.paths[0].name}, got {w}x{h}"
            )
        kind = self.format or map_format(w, h)
        if kind is None:
            raise ValueError(
                f"{path}: expected a 2:1 lat-long or a square angular environment map, got {w}x{h}"
            )
        if map_format(w, h) != kind:
            shape = "2:1" if kind == "latlong" else "square"
            raise ValueError(
                f"--probe-format {kind}: {path}: expected a {shape} {kind} map, got {w}x{h}"
            )
        if clipped and not self.clipped:
            _warn(
                f"{path}: an 8-bit image, not HDR: decoded from sRGB to linear, but its "
                "highlights are clipped (the sun's and lamps' light is lost); an .hdr or .exr "
                "file holds the true light"
            )
        self.clipped = self.clipped or clipped
        env = environment_from_image(image, kind, name=str(path))
        if self.rotation_deg:
            env = env.turned_y(math.radians(self.rotation_deg))
        self.kind, self.size = kind, (w, h)
        return env.data

    def path(self, index: int) -> Path:
        """The file of frame ``index`` (past the end of a folder: its last)."""
        return self.paths[0 if self.static else min(int(index), len(self.paths) - 1)]

    def frame(self, index: int) -> np.ndarray:
        """(H, 2H, 3) float32 lat-long map of frame ``index``, read-only; the same array for
        the same file (a static source gives one array for every frame)."""
        i = 0 if self.static else min(int(index), len(self.paths) - 1)
        if i < 0:
            raise ValueError(f"index: expected a frame number >= 0, got {index}")
        if self._cached[0] != i:
            self._cached = (i, self._read(self.paths[i]))
        return self._cached[1]

    def describe(self) -> dict:
        """What lights the run, for ``timings.json``: path, kind, rotation, frame count."""
        return {
            "path": str(self.where),
            "kind": self.kind,
            "rotation_deg": self.rotation_deg,
            "frames": self.num_frames,
            "hdr": not self.clipped,
        }


class HeldProbe:
    """A probe source that holds its last frame for the frames past its end.

    One :class:`ProbeWarning` names the probe and both counts: at once when the source
    knows its length (``num_frames``) and ``needed`` is more; else at the first frame past
    the end (a video whose container does not say its length ends with a
    :class:`ProbeEndError`, caught here). A source of any length (a static environment
    file, frames still being written) is passed through.

    Parameters
    ----------
    source : ProbeSource, VideoProbeSource or EnvProbeSource
    needed : int, optional
        How many frames the capture has (for the warning).

    Every other attribute is the source's (``camera``, ``video``, ``opens`` ...).
    """

    def __init__(self, source, needed: int | None = None):
        self.source = source
        self.needed = needed
        self.available = getattr(source, "num_frames", None)
        self.held = False  # whether a frame past the end has been (or will be) held
        if self.available is not None and needed is not None and self.available < needed:
            self._warn_short(None)

    def __getattr__(self, name):
        if name == "source":  # not set yet (copying, unpickling)
            raise AttributeError(name)
        return getattr(self.source, name)

    def _warn_short(self, asked: int | None) -> None:
        if self.held:
            return
        self.held = True
        n = self.available
        first = n if asked is None else asked
        if self.needed is None:
            counts, frames = "fewer than the capture", f"frame {first} and later are"
        elif first == self.needed - 1:
            counts, frames = f"the capture {self.needed}", f"frame {first} is"
        else:
            counts, frames = f"the capture {self.needed}", f"frames {first}..{self.needed - 1} are"
        _warn(
            f"{describe_probe(self.source)['path']}: the probe has {n} frame{'s' * (n != 1)}, "
            f"{counts}: {frames} lit by its last frame ({n - 1})"
        )

    def path(self, index: int) -> Path:
        if self.available is not None:
            index = min(int(index), self.available - 1)
        return self.source.path(index)

    def frame(self, index: int) -> np.ndarray:
        index = int(index)
        if self.available is not None and index >= self.available:
            self._warn_short(index)
            index = self.available - 1
        try:
            return self.source.frame(index)
        except ProbeEndError as e:
            if e.count < 1:
                raise
            self.available = e.count
            self._warn_short(index)
            return self.source.frame(e.count - 1)

    def describe(self) -> dict:
        info = dict(describe_probe(self.source))
        if self.held:
            info["frames"] = self.available
            info["held_from_frame"] = self.available
        return info


class BallViewsCamera:
    """The "camera" of a probe of several mirror-ball views filmed at once: each view's
    :class:`BallProbeCamera`, and where it sits in the probe frame.

    A frame of such a probe is the views' images one above the other, top to bottom, each
    at the left of a band as tall as it (the frame as wide as the widest): one array, so it
    goes everywhere a one-ball frame goes (the frame pool, the report's probe pictures).
    :class:`Pipeline` splits it (:meth:`split`: views as wide as the frame are contiguous
    rows of it, no copy) and samples the views together
    (:class:`lighting.temporal.BallVideoLights` with a camera per view).

    Parameters
    ----------
    views : sequence of BallProbeCamera

    Attributes
    ----------
    offsets : list of int
        Each view's first row in the frame.
    width, height : int
        The frame's size.
    """

    def __init__(self, views):
        self.views = list(views)
        if len(self.views) < 2:
            raise ValueError(f"--probe: expected two or more ball views, got {len(self.views)}")
        heights = [int(v.height) for v in self.views]
        self.offsets = [int(y) for y in np.cumsum([0, *heights[:-1]])]
        self.height = int(sum(heights))
        self.width = max(int(v.width) for v in self.views)

    @property
    def circle(self) -> tuple:
        """Every view's given circle (None where it is tracked), for the run's record."""
        return tuple(v.circle for v in self.views)

    def __repr__(self) -> str:
        return f"BallViewsCamera({self.views!r})"

    def split(self, frame: np.ndarray) -> list[np.ndarray]:
        """The views' images (views of the array) of one probe frame."""
        return [
            frame[y0 : y0 + int(v.height), : int(v.width)]
            for v, y0 in zip(self.views, self.offsets, strict=True)
        ]

    def frame_names(self, index: int) -> list[str]:
        """What errors call frame ``index`` of each view (its file)."""
        return [v.frame_name(index) for v in self.views]


@dataclass(frozen=True)
class BallViewsSource:
    """Several mirror-ball probes (:class:`ProbeSource` or :class:`VideoProbeSource`) of the
    same ball filmed at once from different sides, as one probe: frame ``i`` is every view's
    frame ``i`` one above the other (:class:`BallViewsCamera`). Each view fills the others' blind
    spots (what lies behind the ball, or behind a view's own camera).

    Parameters
    ----------
    views : tuple
        Two or more ball probes. They must hold the same number of frames (ValueError
        naming them); a view whose frame count its container does not declare is taken
        to match.
    """

    views: tuple

    def __post_init__(self):
        views = tuple(self.views)
        for v in views:
            if not isinstance(getattr(v, "camera", None), BallProbeCamera):
                raise ValueError(
                    f"--probe: several probes are the views of one mirror ball; "
                    f"{describe_probe(v)['path']} is not a mirror-ball probe"
                )
        counts = {describe_probe(v)["path"]: v.num_frames for v in views}
        known = {n for n in counts.values() if n is not None}
        if len(known) > 1:
            listed = ", ".join(f"{p} ({n} frames)" for p, n in counts.items())
            raise ValueError(
                f"--probe: the ball views must have the same number of frames, got {listed}"
            )
        object.__setattr__(self, "views", views)
        object.__setattr__(self, "camera", BallViewsCamera([v.camera for v in views]))

    @property
    def num_frames(self) -> int | None:
        counts = [v.num_frames for v in self.views if v.num_frames is not None]
        return min(counts) if counts else None

    @property
    def rotation_deg(self) -> float:
        return self.views[0].rotation_deg

    def with_rotation(self, degrees: float) -> BallViewsSource:
        """Every view turned about +Y by ``degrees`` (:meth:`ProbeSource.with_rotation`;
        video views are turned when opened: :func:`open_probe`'s ``rotation_deg``)."""
        if not degrees:
            return self
        for v in self.views:
            if not hasattr(v, "with_rotation"):
                raise ValueError(f"{describe_probe(v)['path']}: a video view is turned when opened")
        return BallViewsSource(tuple(v.with_rotation(degrees) for v in self.views))

    def describe(self) -> dict:
        """What lights the run, for ``timings.json``: as one view's, with ``kind``
        ``"balls"`` and ``views``, every view's."""
        views = [describe_probe(v) for v in self.views]
        return {
            "path": views[0]["path"],
            "kind": "balls",
            "rotation_deg": self.rotation_deg,
            "frames": self.num_frames,
            "views": views,
        }

    def path(self, index: int) -> Path:
        """The file of the first view's frame ``index``."""
        return self.views[0].path(index)

    def frame(self, index: int) -> np.ndarray:
        """(h, w, 3) float32 linear RGB: every view's frame ``index``, one above the other."""
        cam = self.camera
        out = np.zeros((cam.height, cam.width, 3), np.float32)
        for view, v, y0 in zip(self.views, cam.views, cam.offsets, strict=True):
            image = view.frame(index)
            if image.shape[:2] != (int(v.height), int(v.width)):
                raise ValueError(
                    f"{view.path(index)}: expected a {int(v.width)}x{int(v.height)} frame to "
                    f"match its probe camera, got shape {image.shape}"
                )
            out[y0 : y0 + image.shape[0], : image.shape[1]] = image
        return out

    def close(self) -> None:
        for v in self.views:
            close = getattr(v, "close", None)
            if close is not None:
                close()


def describe_probe(probe) -> dict:
    """What lights a run (``timings.json``'s ``probe``): ``path``, ``kind`` (``ball``,
    ``latlong`` or ``angular``), ``rotation_deg`` (about +Y), ``frames`` (None: any number),
    and for a probe shorter than the capture ``held_from_frame``: the first frame lit by
    the probe's last."""
    describe = getattr(probe, "describe", None)
    if describe is not None:
        return describe()
    return {"path": str(probe.path(0)), "kind": "ball", "rotation_deg": 0.0, "frames": None}


def open_probe(
    path: str | Path,
    camera=None,
    *,
    format: str | None = None,
    rotation_deg: float = 0.0,
    circle=None,
) -> ProbeSource | VideoProbeSource | EnvProbeSource:
    """The light at ``path``: a mirror-ball video (a data set, a folder of frames, a video
    file) or environment maps (a file, or a folder of one per frame).

    Parameters
    ----------
    path : path
        A finished data set (its probe frames and probe camera); a folder of probe images
        (.exr / .hdr / 8-bit) with ``camera``; a video file with ``camera``; an environment
        map file (.hdr / .exr, or an 8-bit image: clipped, with a warning) without
        ``camera``; or a folder of .hdr / .exr maps without ``camera`` (:class:`EnvProbeSource`:
        a 2:1 file is lat-long, a square one angular).
    camera : camera-like, optional
        The probe camera. Needed for a folder of ball frames or a video; for a data set it
        replaces the data set's own; refused with an environment map file.
    format : {"latlong", "angular"}, optional
        Environment maps only: their format, instead of telling it by their shape.
    rotation_deg : float
        Turn the environment about +Y by this many degrees, counter-clockwise seen from
        above: environment maps are turned (:meth:`~lighting.envmap.EnvironmentMap.turned_y`),
        a mirror ball's camera with them (:func:`turned_camera`).
    circle : BallCircle or (x, y, radius), optional
        Mirror balls only: the ball's circle in the frames, in pixels (``--probe-circle``),
        used as it is on every frame (no search); its radius must be positive.
    """
    from hullsplat.hull.dataset import MANIFEST

    path = Path(path)
    rotation_deg = check_degrees(rotation_deg)
    if format is not None and format not in ("latlong", "angular"):
        raise ValueError(f"--probe-format: expected latlong or angular, got {format!r}")

    if circle is not None:
        from hullsplat.lighting.mirrorball import check_circle

        circle = check_circle(circle, name="--probe-circle")

    def ball(what: str):
        if format is not None:
            raise ValueError(
                f"--probe-format: only for environment map files or folders, got {what} ({path})"
            )

    def no_circle():
        if circle is not None:
            raise ValueError(
                f"--probe-circle: only for mirror-ball frames, got environment maps ({path})"
            )

    if (path / MANIFEST).is_file():
        ball("a data set of mirror-ball frames")
        source = ProbeSource.from_dataset(Dataset(path), circle)
        if camera is not None and isinstance(source, BallViewsSource):
            raise ValueError(
                f"--probe-camera: {path} films its ball from two sides, each view with its "
                "own camera; it takes no other"
            )
        source = source if camera is None else replace(source, camera=camera)
        return source.with_rotation(rotation_deg)
    if not path.exists():
        raise ValueError(
            f"{path}: no such data set, folder of probe frames, video or environment map file"
        )
    if path.is_file() and path.suffix.lower() in _IMAGE_SUFFIXES:
        if camera is not None:
            raise ValueError(
                f"--probe-camera: expected a data set, a folder of probe frames or a video file "
                f"with a probe camera, got an image ({path}): an environment map needs no "
                "camera, mirror-ball frames go in a folder"
            )
        no_circle()
        return EnvProbeSource.from_file(path, format, rotation_deg)
    if path.is_dir() and camera is None:
        if format is not None or any(p.suffix.lower() in _HDR_SUFFIXES for p in path.iterdir()):
            no_circle()
            return EnvProbeSource.from_folder(path, format, rotation_deg)
    kind = "folder of probe frames" if path.is_dir() else "probe video"
    ball(f"a {kind}")
    if camera is None:
        raise ValueError(
            f"--probe-camera: a {kind} ({path}) needs its camera "
            "(a JSON file with K, R, t, width, height)"
        )
    if path.is_dir():
        return ProbeSource.from_folder(path, camera, circle).with_rotation(rotation_deg)
    return VideoProbeSource(path, camera, rotation_deg, circle)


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
    from hullsplat.hull.dataset import MANIFEST, image_path, mask_path, read_png, srgb_to_linear
    from hullsplat.hull.transforms import read_transforms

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
    "EnvProbeSource",
    "HeldProbe",
    "LatLongProbe",
    "LATLONG_PROBE",
    "ProbeEndError",
    "ProbeWarning",
    "describe_probe",
    "turned_camera",
    "check_degrees",
    "open_probe",
    "dataset_frames",
    "follow_frames",
    "relight_frame",
]
