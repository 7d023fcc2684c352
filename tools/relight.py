"""``hullsplat run`` and ``hullsplat demo``: relight a data set (finished, or still being
filled), write the video, the frames and the report."""

from __future__ import annotations

import contextlib
import os
import resource
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from hullsplat.hull.camera import Camera
from hullsplat.hull.dataset import (
    Dataset,
    atomic_write_bytes,
    dumps_json,
    image_path,
    linear_to_srgb8,
)

from .modes import ModeSchedule, PipelineConfig, apply_overrides, preset
from .pipeline import (
    STAGES,
    EnvProbeSource,
    FrameResult,
    HeldProbe,
    Pipeline,
    ProbeSource,
    VideoProbeSource,
    ball_record,
    dataset_frames,
    describe_probe,
    unwrapped_probe,
    view_image,
)


@dataclass(frozen=True)
class RunSummary:
    """What a run wrote and measured.

    Attributes
    ----------
    out : Path
        The output folder (``relit.mp4``, ``report.html``, ``timings.json``).
    frames : int
    median_ms : dict[str, float]
        Median milliseconds per stage and ``total``, over the frames after the warm-up
        (each worker's first frame pays for compilation; all frames where there are no
        others).
    psnr, ssim : list[float]
        Per frame against the ground truth, where the data set has one (else empty).
    peak_rss_mb : float
        This process's peak resident memory (the frame pool's workers not included).
    workers : int
        Processes that relit the frames (1: this one).
    wall_s : float
        Seconds from asking for the first frame to the last one written (with workers,
        their start-up and compilation included).
    probe : dict or None
        What lit the run (:func:`tools.pipeline.describe_probe`): ``path``, ``kind``
        (``ball``, ``latlong`` or ``angular``), ``rotation_deg``, ``frames``, and
        ``held_from_frame`` where the probe was shorter than the capture.
    first_frame_s : float
        Seconds from the run's start (:func:`run_dataset` called) to the first frame
        finished (relit, compared with the ground truth where there is one, and written):
        start-up, reading, compilation and warm-up included.
    first_frame_unix : float or None
        ``time.time()`` when the first frame was finished (seconds since the epoch), so
        that a benchmark can count from the launch of the process.
    warm_s : float
        Seconds from the run's start until every worker had finished its first frame (the
        warm-up: each worker compiles on its own first frame); ``first_frame_s`` with one.
    steady_fps : float or None
        Frames per second after the warm-up: the frames after ``steady_start`` over the
        seconds from its finishing to the last frame's (this process's work per frame
        included: writing, the ground-truth comparison). None where no frame came after
        it: too few frames to measure a rate.
    steady_frames : int
        The frames ``steady_fps`` is measured over (0: none).
    steady_start : int
        The frame from whose finishing ``steady_fps`` is timed (:func:`steady_start_frame`):
        the first in one process; on a frame pool the last one that the warm workers may
        have relit while the last worker was still warming up (counted among the frames
        this run relit).
    resumed_from : int
        The frames a killed run had finished, which this one (``--resume``) kept: the
        warm-up and the rate are of the frames after them.
    """

    out: Path
    frames: int
    median_ms: dict
    psnr: list
    ssim: list
    peak_rss_mb: float
    workers: int = 1
    wall_s: float = 0.0
    probe: dict | None = None
    first_frame_s: float = 0.0
    first_frame_unix: float | None = None
    warm_s: float = 0.0
    steady_fps: float | None = None
    steady_frames: int = 0
    steady_start: int = 0
    resumed_from: int = 0


def steady_start_frame(workers: int) -> int:
    """The frame from whose finishing a run's steady rate is timed (:func:`steady_rate`).

    In one process, the first: each next frame is relit after it. On a frame pool of
    ``workers`` (frames handed to the workers in turn, ``_IN_FLIGHT`` each ahead of the
    results, :mod:`tools.framepool`), the warm-up ends with the last worker's first frame,
    ``workers - 1``; but the other workers, warm sooner, may have relit up to
    ``_IN_FLIGHT * workers - 1`` frames after it meanwhile, which then come at once. The
    rate is timed from the last of those, so that every frame it counts was relit after
    the warm-up: a rate from the warm-up's end would count them as made in no time.
    """
    if workers <= 1:
        return 0
    from .framepool import _IN_FLIGHT

    return (workers - 1) + (_IN_FLIGHT * workers - 1)


def steady_rate(done_s, start: int) -> tuple[float | None, int]:
    """The rate after the warm-up, from when each frame was finished.

    Parameters
    ----------
    done_s : (n,) float
        Seconds (any one clock) at which frames 0 .. n-1 were finished, in order.
    start : int
        The frame from whose finishing the rate is timed (:func:`steady_start_frame`).

    Returns
    -------
    fps : float or None
        The frames after ``start`` over the seconds from its finishing to the last frame's;
        None where no frame came after it (or no time passed).
    frames : int
        The frames after ``start`` (0: none).
    """
    done_s = [float(t) for t in done_s]
    start = max(0, int(start))
    frames = max(0, len(done_s) - 1 - start)
    if frames == 0:
        return None, 0
    span = done_s[-1] - done_s[start]
    return (frames / span if span > 0 else None), frames


def describe_warmup(summary: RunSummary) -> str:
    """The warm-up and the steady rate of a run, in words, for its summary and its report:
    "compiled and warmed up in 21.3 s (first frame); 47 frames at 38.2 frames/s after it"."""
    if summary.workers > 1:
        text = (
            f"compiled and warmed up in {summary.warm_s:.1f} s (each of the {summary.workers} "
            f"workers' first frame; the first frame at {summary.first_frame_s:.1f} s)"
        )
        after = "after them"
    else:
        text = f"compiled and warmed up in {summary.first_frame_s:.1f} s (first frame)"
        after = "after it"
    if summary.steady_fps is None:
        need = summary.steady_start + 2
        return (
            f"{text}; too few frames {after} to measure a steady rate (a run of {need} "
            f"frames or more on {summary.workers} worker{'s' if summary.workers > 1 else ''} "
            "has one)"
        )
    plural = "s" if summary.steady_frames != 1 else ""
    return f"{text}; {summary.steady_frames} frame{plural} at {summary.steady_fps:.1f} frames/s {after}"


def describe_resumed(summary: RunSummary) -> str | None:
    """For a run that continued a stopped one (``--resume``), which frames it kept, in
    words, for its report; else None."""
    kept = summary.resumed_from
    if not kept:
        return None
    first = "frame 0" if kept == 1 else f"frames 0-{kept - 1}"
    return (
        f"This run continued a stopped one (--resume): {first} of {summary.frames} were "
        "kept from it, checked by sha256; the warm-up and the rate are of the frames after."
    )


def default_workers() -> int:
    """``hullsplat run``'s default ``--workers``: the usable cores, at most 2.

    Two is what is measured (``hullsplat bench pipeline``: ``pipeline/fps_fast``, two
    workers on two cores). Past that, the work left in this process, in frame order, limits
    what more workers could give: on a data set with ground truth it renders the reference
    image and compares each frame with it, samples the lights and writes the video, and on
    the demo that already takes about as long per frame as a worker's relighting; and each
    worker holds its own kernels and frames (~380 MB on the demo).
    Each worker gets the cores left over as numba threads instead (:func:`worker_threads`).
    """
    return max(1, min(2, len(os.sched_getaffinity(0))))


def worker_threads(workers: int) -> int:
    """Numba threads per worker: the usable cores shared out, at least one each."""
    return max(1, len(os.sched_getaffinity(0)) // max(1, workers))


def check_workers(workers) -> int:
    """``workers`` as an int >= 1, else ValueError naming ``--workers``."""
    try:
        value = int(workers) if isinstance(workers, int | str) else None
    except ValueError:
        value = None
    if isinstance(workers, bool) or value is None or value < 1:
        raise ValueError(f"--workers: expected an integer >= 1, got {workers!r}")
    return value


def _exposure(result: FrameResult) -> float:
    """One exposure for the whole run: the 99th percentile of the first frame's object maps to 0.8."""
    lum = result.image @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    inside = lum[np.isfinite(result.depth)]
    level = float(np.percentile(inside, 99)) if inside.size else 0.0
    return 0.8 / level if level > 0 else 1.0


def _fit_height(image: np.ndarray, height: int) -> np.ndarray:
    import cv2

    h, w = image.shape[:2]
    if h == height:
        return image
    return cv2.resize(image, (max(1, round(w * height / h)), height), interpolation=cv2.INTER_AREA)


def _side_by_side(capture: np.ndarray, relit: np.ndarray, probe: np.ndarray) -> np.ndarray:
    h = relit.shape[0]
    return np.concatenate([_fit_height(capture, h), relit, _fit_height(probe, h)], axis=1)


def _probe_preview(probe: np.ndarray) -> np.ndarray:
    lum = probe @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    level = float(np.percentile(lum, 99)) or 1.0
    return linear_to_srgb8(probe * (0.8 / level))


def _depth_image(depth: np.ndarray) -> np.ndarray:
    m = np.isfinite(depth)
    out = np.zeros(depth.shape, np.uint8)
    if m.any():
        lo, hi = np.percentile(depth[m], [1, 99])
        out[m] = np.clip(255 * (1 - (depth[m] - lo) / max(hi - lo, 1e-9)), 0, 255).astype(np.uint8)
    return out


def _normal_image(normals: np.ndarray) -> np.ndarray:
    # Camera space (x right, y down, z forward) shown as the usual (x, -y, -z) colour code.
    vis = normals * np.array([1, -1, -1], np.float32)
    img = np.round((vis * 0.5 + 0.5) * 255).astype(np.uint8)
    img[~np.any(normals != 0, axis=-1)] = 0
    return img


def _error_image(image: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, float]:
    """The colour-coded mean absolute difference of two (H, W, 3) images, and the
    difference at the top of its colour scale (the 99.5th percentile)."""
    import cv2

    err = np.abs(image - reference).mean(axis=-1)
    scale = float(np.percentile(err, 99.5)) or 1.0
    grey = np.clip(err / scale * 255, 0, 255).astype(np.uint8)
    return cv2.applyColorMap(grey, cv2.COLORMAP_INFERNO)[..., ::-1].copy(), scale


def run_dataset(
    dataset_root,
    out,
    *,
    schedule: ModeSchedule | str = "fast",
    settings: list[str] = (),
    settings_file: str | None = None,
    probe: ProbeSource | VideoProbeSource | EnvProbeSource | None = None,
    frames: int | None = None,
    exr: bool = False,
    fps: int | None = None,
    progress: bool = True,
    virtual: Camera | None = None,
    workers: int = 1,
    save_view: bool = False,
    resume: bool = False,
    note=None,
) -> RunSummary:
    """Relight every frame of a data set and write ``relit.mp4``, ``report.html``, ``timings.json``.

    The outputs are written into a staging folder beside ``out`` and put in place together
    at the end (:class:`tools.outputs.RunOutput`: a lock beside ``out`` while running,
    ``run.json`` listing the files written): a run that fails, is killed or fills the disk
    leaves ``out`` as it was, whole.

    Parameters
    ----------
    dataset_root : path
        A finished data set with a virtual camera.
    out : path
        Output folder (made, or replaced as a whole at the end; files in it that no run
        wrote are carried over). Not the data set nor a folder inside it.
    schedule : ModeSchedule or str
        A mode name or a schedule (``"0:fast,24:quality"``).
    settings : list of "KEY=VALUE"
        Overrides applied to every mode (after ``settings_file``).
    settings_file : path, optional
        A TOML file of overrides.
    probe : ProbeSource, VideoProbeSource or EnvProbeSource, optional
        The light: a mirror-ball video (default: the data set's own) or environment maps
        (:func:`tools.pipeline.open_probe`). A probe with fewer frames than are relit
        lights the rest with its last frame, with a
        :class:`~tools.pipeline.ProbeWarning` naming it and both counts. Environment maps
        are not the light of the data set's ground truth: PSNR / SSIM are then left out,
        and the report's sampler table is of the probe's first map.
    frames : int, optional
        Relight only the first ``frames`` frames.
    exr : bool
        Also write each relit frame as ``frames/NNNNNN.exr`` (float32 RGB).
    fps : int, optional
        Video frame rate (default: the data set's, else 24).
    progress : bool
        Show a progress bar.
    virtual : Camera, optional
        The view to render (default: the data set's virtual camera). Another view has no
        ground truth, so PSNR / SSIM are then left out.
    workers : int
        1: relight in this process. 2 or more: on a :class:`~tools.framepool.FramePool` of
        that many processes (no more than there are frames), the lights sampled here in
        frame order; the outputs are the same, bit for bit, but for the times.
    save_view : bool
        Also write the view rendered as ``virtual_camera.json`` (``Camera.to_dict``).
    resume : bool
        Continue the run a kill (or Ctrl-C) stopped, if its staging folder beside ``out``
        is of the same data set, frames and settings (:mod:`tools.resume`): its finished
        frames, checked by sha256, are kept, the lights of frames 0 on sampled again, the
        rest relit. The outputs are the same bytes as an uninterrupted run's (but for the
        times in ``timings.json`` and the report).
    note : callable, optional
        Called with a line for the user (what ``resume`` found); default: not said.
    """
    started = time.perf_counter()  # the warm-up is counted from here (RunSummary.first_frame_s)
    workers = check_workers(workers)
    if isinstance(schedule, str):
        schedule = ModeSchedule.parse(schedule)
    ds = Dataset(dataset_root)
    view = virtual or ds.virtual_camera
    if view is None:
        raise ValueError(
            f"{ds.root}: the data set has no virtual camera to relight; give one with --virtual-camera"
        )
    own_light = probe is None  # the ground truth is lit by the data set's own ball
    probe = probe or ProbeSource.from_dataset(ds)
    configs = _configs(schedule, settings, settings_file)
    n = ds.num_frames if frames is None else min(int(frames), ds.num_frames)
    if n <= 0:
        raise ValueError(f"--frames: expected at least 1 frame, got {frames}")
    from hullsplat.hull.dataset import MANIFEST, check_frame_files

    from .viewpoint import check_view

    # a view too large to hold: refused before any buffer; one facing away: a warning
    check_view(ds, view, "--virtual-camera" if virtual else f"{ds.root / MANIFEST}: virtual_camera")
    check_frame_files(ds, range(n))  # a file changed since the manifest: refused, named
    env_probe = _is_env_probe(probe)
    probe = HeldProbe(probe, n)  # a shorter probe: a warning, its last frame held
    reference = None
    if (
        ds.has("gt/000000/depth.exr")
        and ds.has("env/000000.exr")
        and view == ds.virtual_camera
        and own_light  # another probe's light is not the one the ground truth was lit by
    ):
        from hullsplat.datasets_synth.evaluate import reference_relit

        def reference(index, material):
            return reference_relit(ds, index, material)

    workers = min(workers, n)
    from .outputs import RunOutput
    from .resume import RunProgress
    from .video import segment_frames

    fps = fps or int(ds.manifest.get("fps", 24) or 24)
    segment = segment_frames(n)
    key = _run_key(ds, n, exr, fps, schedule, configs, probe, view, save_view, segment)
    with contextlib.ExitStack() as stack:
        # first in, last out: the workers have stopped before a failed run's files go
        output = stack.enter_context(RunOutput(out, inputs=[ds.root], key=key, resume=resume))
        if output.adopted:
            record = RunProgress.load(output.root, segment, n)
            output.notes += record.notes
            output.notes.append(
                f"--resume: continuing {output.root.name} from frame {record.done} of {n} "
                f"({record.done} frames finished and checked)"
            )
        else:
            record = RunProgress.start(output.root, segment)
        for line in output.notes if note is not None else ():
            note(line)
        if save_view:
            _write_view(output, view)
        worker_rss = None
        if workers == 1:
            shown = _Samples(n).want
            relit = _resumed_here(ds, n, record.done, shown, view, probe, schedule, configs)
        else:
            from .framepool import FramePool

            pool = FramePool(
                ds.root,
                configs[schedule.mode_at(0)],
                workers=workers,
                probe=probe,
                virtual=view,
                threads=worker_threads(workers),
            )
            stack.enter_context(pool)  # stops the workers on the way out, error or not
            relit = _relit_on_pool(
                pool,
                n,
                ds.num_cameras,
                schedule,
                configs,
                reference=reference is not None,
                done=record.done,
            )
            worker_rss = pool.peak_rss_mb
        summary = _relight(
            relit,
            output,
            name=ds.root.name,
            virtual=view,
            total=n,
            exr=exr,
            fps=fps,
            progress=progress,
            reference=reference,
            env=_run_env(ds, probe, env_probe, own_light),
            schedule=schedule,
            configs=configs,
            workers=workers,
            worker_rss=worker_rss,
            probe_info=lambda: describe_probe(probe),
            ball=lambda i: ball_record(probe, i),
            started=started,
            record=record,
        )
        output.commit({"dataset": str(ds.root), "frames": summary.frames, "exr": bool(exr)})
        return summary


def _run_key(ds: Dataset, n, exr, fps, schedule, configs, probe, view, save_view, segment):
    """What a run of :func:`run_dataset` makes (:func:`tools.resume.run_key`): a killed
    run is continued only by one of the same key."""
    from hullsplat.hull.dataset import MANIFEST, sha256_file

    from .resume import run_key

    return run_key(
        dataset=str(ds.root.resolve()),
        manifest_sha256=sha256_file(ds.root / MANIFEST),
        frames=n,
        exr=bool(exr),
        fps=fps,
        schedule=[list(schedule.starts), list(schedule.modes)],
        configs={name: repr(cfg) for name, cfg in sorted(configs.items())},
        probe=describe_probe(probe),
        probe_circle=repr(getattr(probe.camera, "circle", None)),
        view=view.to_dict(),
        save_view=bool(save_view),
        segment=segment,
    )


def _write_view(output, view: Camera) -> None:
    """``virtual_camera.json``: the view rendered, among the run's outputs."""
    output_path = output.path("virtual_camera.json")
    with output.writing("virtual_camera.json"):
        atomic_write_bytes(output_path, dumps_json(view.to_dict()).encode())


def _is_env_probe(probe) -> bool:
    """Whether ``probe`` gives lat-long environment maps (no mirror ball)."""
    from .pipeline import LatLongProbe

    return isinstance(getattr(probe, "camera", None), LatLongProbe)


def _probe_env(probe):
    """The first map of an environment-map probe, for the report's sampler table."""
    from hullsplat.lighting.envmap import EnvironmentMap

    return EnvironmentMap(probe.frame(0)), "the probe's first map"


def _run_env(ds: Dataset, probe, env_probe: bool, own_light: bool):
    """``env`` for :func:`_relight`: the map the report's sampler table is of.

    An environment-map probe's first map; the data set's own frame-0 environment where it
    has one and its own ball lit the run; else None (:func:`_relight` then unwraps the
    mirror ball of the run's first probe frame: another ball's light is not the data set's).
    """
    if env_probe:
        return lambda: _probe_env(probe)
    if own_light:
        return lambda: _labelled(frame_zero_env(ds))
    return lambda: None


def _labelled(env):
    """``env`` (a frame-0 environment map, or None) with the sampler table's words for it."""
    return None if env is None else (env, "frame 0's environment")


def follow_dataset(
    root,
    out,
    *,
    virtual: Camera,
    probe: ProbeSource | VideoProbeSource | EnvProbeSource,
    schedule: ModeSchedule | str = "fast",
    settings: list[str] = (),
    settings_file: str | None = None,
    frames: int | None = None,
    idle_timeout_s: float = 10.0,
    poll_s: float = 0.05,
    exr: bool = False,
    fps: int | None = None,
    progress: bool = True,
) -> RunSummary:
    """Relight a data-set folder while it is being filled; the same outputs as :func:`run_dataset`.

    Frames are relit as they become complete (:func:`tools.pipeline.follow_frames`), in
    this process (no frame pool: each frame is relit as soon as it comes). The run ends
    when the folder's ``dataset.json`` has appeared and all its frames are relit, after
    ``frames`` frames, or when no new frame has come for ``idle_timeout_s`` seconds.

    Parameters
    ----------
    root : path
        The folder being filled (it must exist; ``transforms.json``, the rig, comes first).
    out : path
        Output folder, staged and put in place at the end as :func:`run_dataset`'s.
    virtual : Camera
        The view to render (a growing folder has no manifest to take it from).
    probe : ProbeSource, VideoProbeSource or EnvProbeSource
        The light: mirror-ball frames, e.g. ``ProbeSource(camera,
        pattern=".../probe/{:06d}.exr")`` for the folder's own, or environment maps. One
        that ends before the capture lights the rest with its last frame (a warning).
    schedule, settings, settings_file, exr, progress
        As for :func:`run_dataset`.
    frames : int, optional
        Stop after this many frames.
    idle_timeout_s : float
        Seconds to wait for the rig, and then for each next frame, before ending.
    poll_s : float
        Seconds between looks at the folder.
    fps : int, optional
        Video frame rate (default 24: the folder has no manifest to say).

    Raises
    ------
    ValueError
        The folder is missing, the rig does not come, or no frame comes within the timeout.
    """
    from itertools import islice

    from .pipeline import follow_frames

    started = time.perf_counter()  # the warm-up is counted from here, as run_dataset's
    if isinstance(schedule, str):
        schedule = ModeSchedule.parse(schedule)
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"{root}: no such folder to follow (create it before the capture starts)")
    if frames is not None and int(frames) <= 0:
        raise ValueError(f"--frames: expected at least 1 frame, got {frames}")
    if not idle_timeout_s > 0:
        raise ValueError(
            f"--idle-timeout: expected a positive number of seconds, got {idle_timeout_s}"
        )
    configs = _configs(schedule, settings, settings_file)
    env_probe = _is_env_probe(probe)
    probe = HeldProbe(probe)  # a shorter probe: a warning, its last frame held
    stream = follow_frames(root, probe, poll_s=poll_s, idle_timeout_s=idle_timeout_s)
    if frames is not None:
        stream = islice(stream, int(frames))

    def env():
        from hullsplat.hull.dataset import env_path

        path = root / env_path(0)
        if not path.is_file():
            return None
        from hullsplat.lighting.envmap import EnvironmentMap
        from hullsplat.lighting.hdr_io import read_exr

        return EnvironmentMap(read_exr(path)), "frame 0's environment"

    from .outputs import RunOutput

    with RunOutput(out, inputs=[root]) as output:
        summary = _relight(
            _relit_here(stream, virtual, probe, schedule, configs),
            output,
            name=root.name,
            virtual=virtual,
            schedule=schedule,
            configs=configs,
            total=None if frames is None else int(frames),
            exr=exr,
            fps=fps or 24,
            progress=progress,
            reference=None,
            env=(lambda: _probe_env(probe)) if env_probe else env,
            probe_info=lambda: describe_probe(probe),
            ball=lambda i: ball_record(probe, i),
            nothing_came=(
                f"{root}: no complete frame came within {idle_timeout_s} s (expected "
                f"{root / image_path(0, 0)} ..., the masks and probe frame 0 at {probe.path(0)})"
            ),
            started=started,
        )
        output.commit({"dataset": str(root), "frames": summary.frames, "exr": bool(exr)})
    return summary


def _configs(schedule: ModeSchedule, settings, settings_file) -> dict[str, PipelineConfig]:
    return {
        name: apply_overrides(preset(name), list(settings), settings_file)
        for name in set(schedule.modes)
    }


class _Samples:
    """The frames the report shows side by side: the first, one in the middle, the last.

    With the frame count known, those three are kept as they pass. Without it (a folder
    still being filled) frame 0 and every power-of-two frame are kept (copied), plus the
    latest frame (referenced, replaced by each next one), and the middle is picked at the
    end: O(log n) frames held, no per-frame copying.
    """

    def __init__(self, total: int | None):
        self.total = total
        self.want = (
            None
            if total is None
            else set(np.linspace(0, total - 1, min(3, total)).round().astype(int).tolist())
        )
        self.kept: dict[int, dict] = {}
        self.latest: dict | None = None

    def offer(self, index: int, raw: dict) -> None:
        """``raw``: the frame's arrays (capture8, relit8, depth, normals, image, reference)."""
        if self.want is not None and index not in self.want:
            return
        if self.want is not None or index & (index - 1) == 0:  # 0, 1, 2, 4, 8 ...
            # copies: the pipeline may reuse its buffers for later frames
            self.kept[index] = {
                k: np.array(v) if isinstance(v, np.ndarray) else v for k, v in raw.items()
            }
        else:
            # no copy: nothing overwrites the latest frame's buffers before the next offer
            self.latest = raw

    def pick(self, last: int) -> list[dict]:
        if self.want is None:
            if self.latest is not None and self.latest["frame"] == last:
                self.kept[last] = self.latest
            powers = [i for i in self.kept if 0 < i < last]
            chosen = {0, last}
            if powers:
                chosen.add(min(powers, key=lambda i: abs(i - last / 2)))
            return [self.kept[i] for i in sorted(chosen) if i in self.kept]
        return [self.kept[i] for i in sorted(self.kept)]


def _sample_images(raw: dict) -> dict:
    reference = raw["reference"]
    ball = raw.get("ball")
    error, error_scale = (None, None)
    if reference is not None:  # of the exposed images, as the PSNR
        error, error_scale = _error_image(
            raw["image"] * raw["exposure"], reference * raw["exposure"]
        )
    return {
        "frame": raw["frame"],
        "capture": raw["capture"],
        "depth": _depth_image(raw["depth"]),
        "normals": _normal_image(raw["normals"]),
        "relit": raw["relit"],
        "reference": None if reference is None else linear_to_srgb8(reference * raw["exposure"]),
        "error": error,
        "error_scale": error_scale,
        "psnr_db": raw.get("psnr_db"),
        "probe": None if ball is None else _ball_overlay(raw["probe8"], ball),
        "ball": ball,
    }


def _ball_overlay(probe8: np.ndarray, ball: dict, size: int = 512) -> np.ndarray:
    """The probe frame (8-bit, at most ``size`` pixels across) with the ball's circle drawn
    (green: found, yellow: given) and the lights sampled on it: a red dot where each light's
    direction reflects on the ball, its area as the light's share of the power (the
    brightest ringed in white). Several ball views: each drawn so, side by side."""
    import cv2

    views = ball.get("views")
    if views:
        parts = [
            _ball_overlay(
                view_image(probe8, v),
                {key: val for key, val in v.items() if key != "views"},
                size,
            )
            for v in views
        ]
        height = max(p.shape[0] for p in parts)
        return np.hstack([np.pad(p, ((0, height - p.shape[0]), (0, 0), (0, 0))) for p in parts])
    from hullsplat.lighting.mirrorball import BallCircle, ball_from_circle, reflection_points

    h, w = probe8.shape[:2]
    k = min(1.0, size / max(h, w))
    img = (
        probe8
        if k == 1.0
        else cv2.resize(
            probe8, (max(1, round(w * k)), max(1, round(h * k))), interpolation=cv2.INTER_AREA
        )
    )
    img = np.ascontiguousarray(img)
    c = ball["circle"]
    sub = 4  # cv2's fixed-point drawing: 2 fractional bits

    def pt(x, y):
        return (int(round(((x + 0.5) * k - 0.5) * sub)), int(round(((y + 0.5) * k - 0.5) * sub)))

    colour = (255, 220, 0) if c["given"] else (0, 255, 0)
    cv2.circle(
        img, pt(c["cx"], c["cy"]), int(round(c["radius"] * k * sub)), colour, 1, cv2.LINE_AA, 2
    )
    lights = ball.get("lights")
    if lights is not None and len(lights) and ball.get("camera") is not None:
        circle = BallCircle(c["cx"], c["cy"], c["radius"])
        geom = ball_from_circle(ball["camera"], circle)
        pix, _, visible = reflection_points(geom, np.asarray(lights.directions, np.float64))
        power = np.asarray(lights.colors, np.float64) @ np.array([0.2126, 0.7152, 0.0722])
        share = np.clip(power / max(power.max(), 1e-30), 0, 1)
        for i in np.argsort(share):
            if not visible[i]:
                continue
            r = 1.0 + 5.0 * np.sqrt(share[i])
            cv2.circle(img, pt(*pix[i]), int(round(r * sub)), (255, 40, 40), -1, cv2.LINE_AA, 2)
        top = int(np.argmax(share))
        if visible[top]:
            cv2.circle(img, pt(*pix[top]), int(round(9 * sub)), (255, 255, 255), 1, cv2.LINE_AA, 2)
    return img


@dataclass(frozen=True, eq=False)
class _Relit:
    """One relit frame, with what the outputs take from its input.

    Attributes
    ----------
    index : int
    num_cameras : int
    capture : (Hc, Wc, 3) float32
        Camera 0's capture image, linear RGB.
    probe : (h, w, 3) float32
        The mirror-ball frame, linear RGB.
    result : FrameResult or tools.framepool.PooledResult
        ``depth`` and ``normals`` may be None on frames the report does not show
        (:class:`_Samples`) except the first (the exposure).
    reference : (H, W, 3) float32 or None
        The exact relit image, where a frame pool's worker made it (else the caller's
        ``reference`` makes it, where there is ground truth).
    done : bool
        A frame a killed run had finished, relit again only for the report (``--resume``).
    """

    index: int
    num_cameras: int
    capture: np.ndarray
    probe: np.ndarray
    result: object
    reference: np.ndarray | None = None
    done: bool = False


def _relit_here(
    stream: Iterable, virtual: Camera, probe, schedule: ModeSchedule, configs: dict
) -> Iterator[_Relit]:
    """The frames of ``stream`` (FrameInput) relit in this process, in order."""
    pipe = Pipeline(virtual, probe.camera, configs[schedule.mode_at(0)])
    for frame in stream:
        result = pipe.process(frame, configs[schedule.mode_at(frame.index)])
        yield _Relit(frame.index, len(frame.cameras), frame.images[0], frame.probe, result)


def _resumed_here(
    ds: Dataset, n: int, done: int, shown: set, virtual: Camera, probe, schedule, configs
) -> Iterator[_Relit]:
    """Frames ``done`` .. n-1 of ``ds`` relit in this process, in order, after the lights
    of frames 0 .. done-1 are sampled again (the ball tracker's and the temporal sampler's
    state); of those, the frames in ``shown`` are relit too, marked ``done``."""
    pipe = Pipeline(virtual, probe.camera, configs[schedule.mode_at(0)])
    for index in range(n):
        cfg = configs[schedule.mode_at(index)]
        if index < done and index not in shown:
            pipe.sample_lights(cfg, probe.frame(index), index)
            continue
        (frame,) = dataset_frames(ds, probe, [index])
        result = pipe.process(frame, cfg)
        yield _Relit(
            index, len(frame.cameras), frame.images[0], frame.probe, result, done=index < done
        )


def _relit_on_pool(
    pool,
    n: int,
    num_cameras: int,
    schedule: ModeSchedule,
    configs: dict,
    reference: bool,
    done: int = 0,
) -> Iterator[_Relit]:
    """Frames 0 .. n-1 relit on a frame pool, in order; the maps only of the report's
    samples; with ``reference``, the workers make each frame's exact relit image too.
    Frames before ``done`` (a killed run's, ``--resume``): only their lights are sampled,
    but those the report shows are relit, marked ``done``."""
    maps = _Samples(n).want  # frame 0 among them: the exposure
    skip = frozenset(i for i in range(done) if i not in maps)
    for r in pool.run(
        range(n),
        schedule,
        configs=configs,
        maps=maps,
        capture=True,
        reference=reference,
        lights_only=skip,
    ):
        yield _Relit(r.index, num_cameras, r.capture, r.probe, r, r.reference, r.index < done)


def _relight(
    relit: Iterable[_Relit],
    output,
    *,
    name: str,
    virtual: Camera,
    schedule: ModeSchedule,
    configs: dict[str, PipelineConfig],
    total: int | None,
    exr: bool,
    fps: int,
    progress: bool,
    reference,
    env,
    nothing_came: str = "no frames to relight",
    workers: int = 1,
    worker_rss=None,
    probe_info=None,
    ball=None,
    started: float | None = None,
    record=None,
) -> RunSummary:
    """Write the video, EXR frames, report and timings of the frames ``relit`` yields into
    ``output`` (a :class:`tools.outputs.RunOutput`'s staging folder; the caller commits).

    ``reference(index, material)`` gives the exact relit image where there is ground truth
    (else None); ``env()`` the environment map for the sampler table and the words for it
    (``(EnvironmentMap, "frame 0's environment")``), or None: the table is then of the
    first frame's mirror ball, unwrapped;
    ``worker_rss()`` the frame pool's workers' peak memory in MB (a list), where there
    is a pool; ``probe_info()`` what lit the run (:func:`tools.pipeline.describe_probe`),
    asked for once all frames are relit; ``ball(index)`` the mirror ball's circle and lights
    of a frame (:func:`tools.pipeline.ball_record`; None for environment maps): the circle
    goes into the frame's ``timings.json`` entry (``probe_circle``), both onto the report's
    probe frames. ``started``: ``time.perf_counter()`` when the run started, from which
    the warm-up is counted (default: now).

    ``record`` (a :class:`tools.resume.RunProgress`) holds the frames a killed run had
    finished (their timings entries; their video segments and EXR files in the staging
    folder): ``relit`` yields the frames after them, and those before that the report
    shows, relit again and marked ``done`` (only shown); each segment finished is recorded
    in it. Default: a fresh record in the staging folder.

    Each frame counts as finished once it is written (and compared); the first ``workers``
    frames are the warm-up (a frame pool hands frames to its workers in turn, so they are
    each worker's first), the steady rate is timed after it (:func:`steady_start_frame`,
    :func:`steady_rate`).
    """
    from hullsplat.hull.dataset import atomic_write, sha256_file
    from hullsplat.lighting.hdr_io import write_exr
    from tqdm import tqdm

    from .resume import RunProgress
    from .video import SegmentedVideo, segment_frames

    out = output.root  # the staging folder; errors name the files where they belong
    if record is None:
        record = RunProgress.start(out, segment_frames(total))
    resumed_from = record.done
    results: list[dict] = list(record.entries)  # the frames a killed run had finished
    psnrs: list[float] = [e["psnr_db"] for e in results if "psnr_db" in e]
    ssims: list[float] = [e["ssim"] for e in results if "ssim" in e]
    samples = _Samples(total)
    exposure = None
    num_cameras = 0
    preview = (None, None)  # (probe array, its preview): a static map is tone-mapped once
    start = time.perf_counter()
    started = start if started is None else started
    done_s: list[float] = []  # perf_counter when each frame was finished
    first_unix = None  # time.time() when the first one was
    first_probe = None  # the first frame's probe image: the sampler table's, for a ball
    # in segments, each recorded when closed (a killed run keeps them), joined at the end
    video = SegmentedVideo(record.video_folder, fps, record.segment, start=resumed_from)
    bar = tqdm(
        total=total, initial=resumed_from, desc="relighting", unit="frame", disable=not progress
    )
    try:
        for frame in relit:
            result = frame.result
            num_cameras = frame.num_cameras
            if exposure is None:
                exposure = _exposure(result)
                # held, not copied: the probe sources read each frame into a new array
                first_probe = frame.probe
            relit8 = linear_to_srgb8(result.image * exposure)
            capture8 = linear_to_srgb8(frame.capture)
            if preview[0] is not frame.probe:
                preview = (frame.probe, _probe_preview(frame.probe))
            ball_info = ball(frame.index) if ball is not None else None
            truth = None
            if reference is not None:
                truth = frame.reference
                if truth is None:
                    truth = reference(frame.index, configs[schedule.mode_at(frame.index)].material)
            if frame.done:  # finished before a kill: relit again only for the report
                entry = results[frame.index]
            else:
                files = {}
                if exr:
                    rel = f"frames/{frame.index:06d}.exr"
                    with output.writing(rel):
                        atomic_write(out / rel, lambda p, r=result: write_exr(p, r.image))
                        files[rel] = sha256_file(out / rel)
                entry = {
                    "frame": frame.index,
                    "mode": result.mode,
                    "timings_ms": result.timings,
                    **result.stats,
                }
                if ball_info is not None:
                    entry["probe_circle"] = ball_info["circle"]
                    if "views" in ball_info:
                        entry["probe_circles"] = [v["circle"] for v in ball_info["views"]]
                if truth is not None:
                    from hullsplat.datasets_synth.evaluate import compare

                    psnr, ssim = compare(result.image * exposure, truth * exposure)
                    entry["psnr_db"], entry["ssim"] = psnr, ssim
                    psnrs.append(psnr)
                    ssims.append(ssim)
                results.append(entry)
                record.frame_done(entry, files)
                with output.writing("relit.mp4"):
                    closed = video.write(_side_by_side(capture8, relit8, preview[1]))
                    if closed is not None:
                        record.segment_closed(closed)
            samples.offer(
                frame.index,
                {
                    "frame": frame.index,
                    "capture": capture8,
                    "relit": relit8,
                    "depth": result.depth,
                    "normals": result.normals,
                    "image": result.image,
                    "reference": truth,
                    "exposure": exposure,
                    "probe8": preview[1],
                    "ball": ball_info,
                    "psnr_db": entry.get("psnr_db"),
                },
            )
            if frame.done:
                continue
            done_s.append(time.perf_counter())
            if first_unix is None:
                first_unix = time.time()
            bar.update(1)
            postfix = {"ms": f"{result.timings['total']:.0f}", "mode": result.mode}
            if psnrs:
                postfix["psnr"] = f"{psnrs[-1]:.1f}"
            bar.set_postfix(postfix)
        bar.close()
        with output.writing("relit.mp4"):
            closed = video.close_segment()
            if closed is not None:
                record.segment_closed(closed)
            if results:
                video.join(out / "relit.mp4")
    except BaseException:
        bar.leave = False  # erased, so that the error is the last line (not redrawn after it)
        raise
    finally:
        bar.close()
        with contextlib.suppress(Exception):  # after an error: its temporary file goes
            video.discard()
    wall_s = time.perf_counter() - start
    if not results:
        raise ValueError(nothing_came)

    n = len(results)
    new = len(done_s)  # the frames relit by this run (all but a killed run's)
    warm_frames = min(max(1, workers), new)
    timed_from = steady_start_frame(workers)
    steady_fps, steady_frames = steady_rate(done_s, timed_from)
    warmup = {
        "first_frame_s": done_s[0] - started if new else 0.0,
        "first_frame_unix": first_unix,
        "steady_fps": steady_fps,
        "steady_frames": steady_frames,
        "warm_s": done_s[warm_frames - 1] - started if new else 0.0,
        "warm_frames": warm_frames,
        "steady_start": timed_from,
        "resumed_from": resumed_from,
    }
    # each process's first frames are the warm-up: this run's, and a killed run's
    warm = {
        *range(min(max(1, workers), resumed_from)),
        *range(resumed_from, resumed_from + warm_frames),
    }
    steady = [r for i, r in enumerate(results) if i not in warm] or results
    median_ms = {
        stage: float(np.median([r["timings_ms"].get(stage, 0.0) for r in steady]))
        for stage in (*STAGES, "total")
        if any(stage in r["timings_ms"] for r in steady)
    }
    probe = probe_info() if probe_info is not None else None
    final = output.given  # where the outputs will be once committed
    measured = dict(
        first_frame_s=warmup["first_frame_s"],
        first_frame_unix=first_unix,
        warm_s=warmup["warm_s"],
        steady_fps=steady_fps,
        steady_frames=steady_frames,
        steady_start=timed_from,
        resumed_from=resumed_from,
    )
    summary = RunSummary(final, n, median_ms, psnrs, ssims, 0.0, workers, wall_s, probe, **measured)
    shown = [_sample_images(raw) for raw in samples.pick(results[-1]["frame"])]
    light_map = _sampler_env(env, first_probe, ball(0) if ball is not None else None)
    report = _write_report(
        out / "report.html", name, virtual, num_cameras, results, summary, shown, configs, light_map
    )
    with output.writing("report.html"):
        report.save(out / "report.html")
    peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    summary = RunSummary(
        final, n, median_ms, psnrs, ssims, peak_rss_mb, workers, wall_s, probe, **measured
    )
    timings = dumps_json(
        {
            "dataset": name,
            "frames": results,
            "median_ms": median_ms,
            "fps_median": 1000.0 / median_ms["total"] if median_ms.get("total") else None,
            "psnr_mean_db": float(np.mean(psnrs)) if psnrs else None,
            "ssim_mean": float(np.mean(ssims)) if ssims else None,
            "peak_rss_mb": peak_rss_mb,
            "workers": workers,
            "peak_rss_workers_mb": worker_rss() if worker_rss is not None else [],
            "wall_s": wall_s,
            "fps_wall": n / wall_s if wall_s > 0 else None,
            "warmup": warmup,
            "probe": probe,
        }
    ).encode()
    with output.writing("timings.json"):
        atomic_write_bytes(out / "timings.json", timings)
    return summary


def _sampler_env(env, first_probe, ball0):
    """The sampler table's map and its words: ``env()``'s; else the first probe frame's
    mirror ball unwrapped; else ``(None, why)``."""
    got = env() if env is not None else None
    if got is not None:
        return got
    if first_probe is None or ball0 is None:
        return None, "the run sampled no lights from a mirror ball"
    try:
        env = unwrapped_probe(first_probe, ball0, name="probe frame 0")
        return env, "probe frame 0's mirror ball, unwrapped"
    except ValueError as e:
        return None, f"probe frame 0's mirror ball could not be unwrapped: {e}"


def frame_zero_env(ds: Dataset):
    """The environment of frame 0 (synthetic data sets), or None."""
    from hullsplat.hull.dataset import env_path

    if not ds.has(env_path(0)):
        return None
    from hullsplat.lighting.envmap import EnvironmentMap
    from hullsplat.lighting.hdr_io import read_exr

    return EnvironmentMap(read_exr(ds.root / env_path(0)))


def _sampler_table(env) -> tuple[list[str], list[list]]:
    from hullsplat.lighting.sampling import (
        exact_irradiance,
        fibonacci_sphere,
        irradiance_error,
        sample_lights,
    )

    if env.height > 64:
        # A 64 x 128 copy (solid-angle weighted) keeps the exact integrals small in memory;
        # the samplers' ranking does not change with it.
        env = env.downsampled(64)
    exact = exact_irradiance(env, fibonacci_sphere(2000))  # once for every sampler below
    header = ["sampler", "K = 16", "K = 64"]
    rows = []
    for method in ("ll", "ca", "median_cut", "hybrid", "hybrid_fast"):
        row = [method]
        for k in (16, 64):
            try:
                row.append(
                    f"{100 * irradiance_error(env, sample_lights(env, k, method), exact=exact):.2f} %"
                )
            except ValueError as e:
                row.append(f"n/a ({e})")
        rows.append(row)
    rows.append(
        [
            "sh (9 coefficients)",
            f"{100 * irradiance_error(env, sample_lights(env, 1, 'sh'), exact=exact):.2f} %",
            "",
        ]
    )
    return header, rows


def _write_report(
    path: Path,
    name: str,
    virtual,
    num_cameras: int,
    results,
    summary: RunSummary,
    samples,
    configs,
    env,
):
    """The report (a :class:`tools.report.Report`, to be saved at ``path`` by the caller).

    ``env``: ``(EnvironmentMap or None, words for it)``, the sampler table's map (or,
    where there is none, why); None: no table."""
    from .report import Report, new_figure

    rep = Report(f"hullsplat — relighting of {name}")
    total = summary.median_ms.get("total")
    fps = 1000.0 / total if total else float("nan")
    warm = "the first" if summary.workers == 1 else "each worker's first"
    rep.paragraph(
        f"{summary.frames} frames, virtual view {virtual.width}x{virtual.height}, "
        f"{num_cameras} cameras; median {total:.1f} ms per frame ({fps:.1f} frames/s) after "
        f"{warm}; peak memory {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0:.0f} MB."
    )
    rep.paragraph(
        "Warm-up and steady rate (from the run's start; a frame counts once it is written"
        + (" and compared with the ground truth" if summary.psnr else "")
        + f"): {describe_warmup(summary)}."
    )
    resumed = describe_resumed(summary)
    if resumed is not None:
        rep.paragraph(resumed)
    if summary.workers > 1:
        rep.paragraph(
            f"Relit on {summary.workers} worker processes, whole frames at a time (the times "
            f"above are each frame's own): {summary.frames / summary.wall_s:.1f} frames/s over "
            f"the whole run ({summary.wall_s:.1f} s, start-up included); the peak memory is "
            "this process's, without the workers'."
        )
    if summary.probe:
        p = summary.probe
        held = p.get("held_from_frame")
        rep.paragraph(
            f"Light: {p['kind']} probe {p['path']}"
            + (f", turned {p['rotation_deg']:g} degrees about +Y" if p.get("rotation_deg") else "")
            + (f"; its last frame held from frame {held} on" if held is not None else "")
            + "."
        )
    if summary.psnr:
        rep.paragraph(
            f"Against the ground truth: PSNR mean {np.mean(summary.psnr):.2f} dB "
            f"(min {np.min(summary.psnr):.2f}), SSIM mean {np.mean(summary.ssim):.4f}."
        )

    rep.heading("Time per stage")
    stages = [s for s in STAGES if s in summary.median_ms]
    rep.table(["stage", "median ms"], [[s, summary.median_ms[s]] for s in (*stages, "total")])
    fig, ax = new_figure(9, 3.4)
    bottom = np.zeros(len(results))
    x = [r["frame"] for r in results]
    for stage in stages:
        values = np.array([r["timings_ms"].get(stage, 0.0) for r in results])
        ax.bar(x, values, bottom=bottom, label=stage, width=0.9)
        bottom += values
    ax.set_xlabel("frame")
    ax.set_ylabel("ms")
    ax.set_ylim(0, max(1.0, float(np.percentile(bottom, 95)) * 1.3))
    ax.legend(ncol=4, fontsize=8)
    ax.set_title("stage times per frame (first frame includes compilation)")
    rep.chart(fig)

    if summary.psnr:
        rep.heading("Quality per frame")
        fig, ax = new_figure(9, 3.0)
        ax.plot(x, summary.psnr, marker=".", label="PSNR (dB)")
        ax.set_xlabel("frame")
        ax.set_ylabel("PSNR dB")
        ax2 = ax.twinx()
        ax2.plot(x, summary.ssim, color="tab:orange", marker=".", label="SSIM")
        ax2.set_ylabel("SSIM")
        ax.set_title("relit frames against the ground truth")
        rep.chart(fig)

    modes = sorted({r["mode"] for r in results})
    rep.heading("Modes")
    rep.table(
        ["mode", "frames", "lights", "sampler", "normals", "splats", "shadows"],
        [
            [
                m,
                sum(r["mode"] == m for r in results),
                configs[m].lights,
                configs[m].sampler,
                configs[m].normals.method,
                configs[m].render.mode,
                configs[m].shadows,
            ]
            for m in modes
        ],
    )

    env, env_what = env if env is not None else (None, "no map")
    if env is not None:
        rep.heading(f"Light samplers on {env_what} (irradiance relative RMS)")
        rep.paragraph(
            "Each sampler's lights against the exact irradiance of the same map, over 2000 "
            "normals: no ground truth needed."
        )
        header, rows = _sampler_table(env)
        rep.table(header, rows)
    else:
        rep.heading("Light samplers")
        rep.paragraph(f"No sampler table: {env_what}.")

    rep.heading("Frames")
    for s in samples:
        items = [
            (s["capture"], f"capture (camera 0), frame {s['frame']}"),
            (s["depth"], "hull depth"),
            (s["normals"], "normals"),
            (s["relit"], "relit"),
        ]
        if s["reference"] is not None:
            caption = "error |relit - ground truth|"
            if s.get("psnr_db") is not None:
                caption += f": PSNR {s['psnr_db']:.2f} dB"
            caption += f" (colour scale 0 to {s['error_scale']:.3g}, linear)"
            items += [(s["reference"], "ground truth"), (s["error"], caption)]
        if s.get("probe") is not None:

            def circle_words(c):
                how = "given" if c["given"] else f"found, confidence {c['confidence']:.2f}"
                return f"({c['cx']:.1f}, {c['cy']:.1f}) r={c['radius']:.1f} px ({how})"

            views = s["ball"].get("views") or [s["ball"]]
            balls = "; ".join(circle_words(v["circle"]) for v in views)
            n = len(s["ball"]["lights"]) if s["ball"].get("lights") is not None else 0
            what = "ball" if len(views) == 1 else f"{len(views)} views of the ball"
            items.append((s["probe"], f"probe: {what} {balls}; {n} lights"))
        rep.images(items, width=220)
    return rep


__all__ = [
    "RunSummary",
    "default_workers",
    "describe_resumed",
    "describe_warmup",
    "follow_dataset",
    "run_dataset",
    "steady_rate",
    "steady_start_frame",
]
