"""Generate a synthetic data set from a recipe.

Each frame is independent work: :func:`generate_frame` depends on the recipe and the
frame index only (all randomness is seeded from ``(recipe.seed, frame)``), so frames may
be written in any order, by any process, and give byte-identical files. Per-process state
(the scene meshes, the pyrender scene, the rig, the mirror-ball geometry) is built on first
use and cached.

Files per frame ``f`` (paths from :mod:`hull.dataset`): ``frames/f/cam_c.png`` and
``cam_c_mask.png`` per camera; ``gt/f/{depth,normal,albedo}.exr`` and ``gt/f/mask.png`` for
the virtual view; ``env/f.exr``; ``probe/f.exr`` and ``probe/f_preview.png`` (and
``probe_side/`` the same, where the recipe films the ball from the side too).
"""

from __future__ import annotations

import threading
from contextlib import contextmanager
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from hullsplat.hull.camera import Camera
from hullsplat.hull.dataset import (
    DatasetWriter,
    Probe,
    atomic_write,
    atomic_write_bytes,
    env_path,
    gt_path,
    image_path,
    mask_path,
    probe_path,
    probe_preview_path,
    probe_side_path,
    probe_side_preview_path,
    sha256_file,
)

from .environment import (
    SEED_NOISE,
    check_environment,
    describe,
    environment_at,
    render_probe,
    tone_map,
)
from .recipe import Recipe
from .rig import check_sees_object, probe_camera, rig_cameras, side_probe, virtual_camera
from .scenes import SceneModel, build_scene

GT_FILES = ("depth.exr", "normal.exr", "albedo.exr", "mask.png")


@dataclass(frozen=True, eq=False)
class Setup:
    """Everything about a recipe that does not change from frame to frame.

    Attributes
    ----------
    model : SceneModel
    cameras : list[Camera]
        The capture rig.
    virtual : Camera
        The virtual view.
    probe : Probe
        Probe camera and ball.
    target : (3,) float64
        Where the cameras look.
    """

    model: SceneModel
    cameras: list
    virtual: Camera
    probe: Probe
    target: np.ndarray


def frame_time(recipe: Recipe, frame: int) -> float:
    """Seconds since the first frame."""
    return frame / recipe.fps


def setup(recipe: Recipe) -> Setup:
    """Build (once per process) and check the fixed parts of a recipe.

    Raises
    ------
    RecipeError
        A camera that does not see the whole object, or a light probe file that is missing.
    """
    return _setup_cached(recipe)


@lru_cache(maxsize=4)
def _setup_cached(recipe: Recipe) -> Setup:
    check_environment(recipe.environment)
    model = build_scene(recipe.scene, recipe.motion)
    boxes = [model.bounds([frame_time(recipe, f)]) for f in range(recipe.num_frames)]
    lo = np.min([b[0] for b in boxes], axis=0)
    hi = np.max([b[1] for b in boxes], axis=0)
    target = np.asarray(recipe.rig.target) if recipe.rig.target is not None else (lo + hi) / 2
    cameras = rig_cameras(recipe, target)
    virtual = virtual_camera(recipe, target)
    hints = (
        "move the cameras back (rig.distance_m), widen rig.fov_y_deg or aim rig.target",
        "move it back (virtual.distance_m) or widen virtual.fov_y_deg",
    )
    named = [(f"rig camera {i}", cam, hints[0]) for i, cam in enumerate(cameras)]
    for what, cam, hint in [*named, ("virtual camera", virtual, hints[1])]:
        for f, (blo, bhi) in enumerate(boxes):
            check_sees_object(cam, blo, bhi, f"{what} (frame {f})", hint)
    p = recipe.probe
    side = side_probe(p)
    probe = Probe(
        probe_camera(p),
        np.asarray(p.center, dtype=np.float64),
        p.radius_m,
        None if side is None else probe_camera(side),
    )
    return Setup(model, cameras, virtual, probe, target)


@lru_cache(maxsize=2)
def _scene_renderer(model: SceneModel):
    from .capture import SceneRenderer

    return SceneRenderer(model)


@lru_cache(maxsize=2)
def _tracer(model: SceneModel):
    from .capture import PartTracer

    return PartTracer(model)


# ------------------------------------------------------------------ writing
class FolderSink:
    """Writes files atomically under ``root`` and records their sha256 (for a frame written
    away from the :class:`hull.dataset.DatasetWriter`, e.g. on another worker)."""

    def __init__(self, root):
        self.root = Path(root)
        self.files: dict[str, str] = {}

    def write_bytes(self, relpath: str, data: bytes) -> str:
        import hashlib

        atomic_write_bytes(self.root / relpath, data)
        self.files[relpath] = hashlib.sha256(data).hexdigest()
        return self.files[relpath]

    def write_file(self, relpath: str, write) -> str:
        dest = atomic_write(self.root / relpath, write)
        self.files[relpath] = sha256_file(dest)
        return self.files[relpath]


_POOL = None
IO_THREADS = 1  # threads that encode and write files while the next image renders (0: none)
_RENDER_LOCK = threading.Lock()


class _Inline:
    """Runs a job at once (an executor without threads)."""

    def submit(self, fn):
        from concurrent.futures import Future

        fut = Future()
        try:
            fut.set_result(fn())
        except Exception as e:  # handed to the caller through the future, as a pool would
            fut.set_exception(e)
        return fut


def _io_pool():
    """The process's executor for encoding and writing files (``IO_THREADS`` threads)."""
    global _POOL
    if _POOL is None:
        from concurrent.futures import ThreadPoolExecutor

        _POOL = (
            ThreadPoolExecutor(max_workers=IO_THREADS, thread_name_prefix="hullsplat-io")
            if IO_THREADS > 0
            else _Inline()
        )
    return _POOL


def _png(image: np.ndarray, level: int) -> bytes:
    """Deterministic PNG bytes: (H, W) grey or (H, W, 3) RGB uint8.

    One fixed row filter ("up") instead of libpng's per-row search: about three times
    faster, and as small on these mostly black images.
    """
    import cv2

    img = image[..., ::-1] if image.ndim == 3 else image
    params = [cv2.IMWRITE_PNG_COMPRESSION, level, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img), params)
    if not ok:
        raise ValueError("image: PNG encoding failed")
    return buf.tobytes()


def _exr_writer(image: np.ndarray):
    from hullsplat.lighting.hdr_io import write_exr

    return lambda path: write_exr(path, image)


def generate_frame(recipe: Recipe, frame_index: int, writer_or_root) -> dict[str, str]:
    """Render and write every file of one frame.

    Parameters
    ----------
    recipe : Recipe
    frame_index : int
        0 .. num_frames - 1.
    writer_or_root : DatasetWriter or path
        A writer (files are recorded in it) or a data-set folder (files are written there
        atomically; the caller merges the returned hashes into its writer).

    Returns
    -------
    dict
        Relative path -> sha256 of every file written for this frame.
    """
    f = int(frame_index)
    if not 0 <= f < recipe.num_frames:
        raise ValueError(f"frame_index: expected 0..{recipe.num_frames - 1}, got {frame_index}")
    sink = (
        writer_or_root
        if isinstance(writer_or_root, (DatasetWriter, FolderSink))
        else FolderSink(writer_or_root)
    )
    # Encoding and writing (cv2, OpenEXR: they release the GIL) overlap the rendering.
    pool = _io_pool()
    jobs = []
    level = recipe.capture.png_compression

    def put_png(rel, image):
        jobs.append(pool.submit(lambda: (rel, sink.write_bytes(rel, _png(image, level)))))

    def put_exr(rel, image):
        jobs.append(pool.submit(lambda: (rel, sink.write_file(rel, _exr_writer(image)))))

    try:
        with _RENDER_LOCK:  # one pyrender context per process: one frame at a time
            s = setup(recipe)
            t = frame_time(recipe, f)
            poses = s.model.poses(t)
            scene = _scene_renderer(s.model)
            scene.set_poses(poses)

            for c, cam in enumerate(s.cameras):
                shot = scene.capture(cam)
                color = shot.color
                if recipe.capture.noise_std > 0:
                    rng = np.random.default_rng(
                        np.random.SeedSequence(recipe.seed, spawn_key=(SEED_NOISE, f, c))
                    )
                    noisy = color + rng.normal(0.0, recipe.capture.noise_std, color.shape)
                    color = np.clip(np.round(noisy), 0, 255).astype(np.uint8)
                put_png(image_path(f, c), color)
                put_png(mask_path(f, c), shot.mask.astype(np.uint8) * 255)

            gt = _virtual_gt(s, scene, poses)
            put_exr(gt_path(f, "depth.exr"), gt.depth)
            put_exr(gt_path(f, "normal.exr"), gt.normal)
            put_exr(gt_path(f, "albedo.exr"), gt.albedo)
            put_png(gt_path(f, "mask.png"), gt.mask.astype(np.uint8) * 255)

            env = environment_at(recipe.environment, recipe.seed, t)
            put_exr(env_path(f), env.data)
            ball, _ = render_probe(env, recipe.probe)
            put_exr(probe_path(f), ball)
            put_png(probe_preview_path(f), tone_map(ball, recipe.probe.preview_exposure))
            side = side_probe(recipe.probe)
            if side is not None:
                ball, _ = render_probe(env, side)
                put_exr(probe_side_path(f), ball)
                put_png(probe_side_preview_path(f), tone_map(ball, side.preview_exposure))
    finally:
        # Every started write finishes (or fails) before this returns; the first error wins.
        results = [(job.result() if job.exception() is None else job.exception()) for job in jobs]
    for r in results:
        if isinstance(r, BaseException):
            raise r
    written = dict(results)
    return written


def virtual_ground_truth(recipe: Recipe, frame_index: int):
    """The virtual view's ground truth of one frame, rendered without writing anything.

    The same maps :func:`generate_frame` writes to ``gt/<frame>/`` (for experiments that
    need a frame of a long recipe without its whole data set).

    Returns
    -------
    camera : Camera
        The virtual view.
    gt : capture.GroundTruth
        Depth, normals, albedo and mask in that view.
    """
    f = int(frame_index)
    if not 0 <= f < recipe.num_frames:
        raise ValueError(f"frame_index: expected 0..{recipe.num_frames - 1}, got {frame_index}")
    with _RENDER_LOCK:
        s = setup(recipe)
        poses = s.model.poses(frame_time(recipe, f))
        scene = _scene_renderer(s.model)
        scene.set_poses(poses)
        return s.virtual, _virtual_gt(s, scene, poses)


@contextmanager
def posed_scene(recipe: Recipe, frame_index: int):
    """The process's scene renderer of ``recipe``, posed for one frame.

    For writers that render the capture cameras their own way (other cameras, other
    formats; :mod:`datasets_synth.rigformat`). The render lock is held while the ``with``
    block runs: render inside it, write files after it.

    Parameters
    ----------
    recipe : Recipe
    frame_index : int
        0 .. num_frames - 1.

    Yields
    ------
    capture.SceneRenderer
        Posed for the frame; its ``capture`` and ``mask`` render any camera.
    """
    f = int(frame_index)
    if not 0 <= f < recipe.num_frames:
        raise ValueError(f"frame_index: expected 0..{recipe.num_frames - 1}, got {frame_index}")
    with _RENDER_LOCK:
        s = setup(recipe)
        scene = _scene_renderer(s.model)
        scene.set_poses(s.model.poses(frame_time(recipe, f)))
        yield scene


def _virtual_gt(s: Setup, scene, poses):
    """The virtual view's ground truth of the posed ``scene`` (under ``_RENDER_LOCK``)."""
    from .capture import ground_truth

    mask, _ = scene.mask(s.virtual)
    return ground_truth(s.model, _tracer(s.model), poses, s.virtual, mask)


def manifest(recipe: Recipe, s: Setup) -> dict:
    """The ``dataset.json`` body (the writer adds the schema and the file hashes)."""
    from importlib import metadata

    try:
        version = metadata.version("hullsplat")
    except metadata.PackageNotFoundError:
        version = "unknown"
    return {
        "recipe": recipe.to_dict(),
        "name": recipe.name,
        "seed": recipe.seed,
        "num_cameras": len(s.cameras),
        "num_frames": recipe.num_frames,
        "fps": recipe.fps,
        "width": recipe.rig.width,
        "height": recipe.rig.height,
        "target": [float(x) for x in s.target],
        "virtual_camera": s.virtual.to_dict(),
        "probe": s.probe.to_dict(),
        "environment": describe(recipe.environment, recipe.seed),
        "ground_truth": {
            "files": list(GT_FILES),
            "depth": "float32 metres along camera z, NaN where no surface",
            "normal": "camera-space unit normals (OpenCV axes: x right, y down, z forward), facing the camera",
            "albedo": "linear RGB float32",
            "mask": "8-bit, 255 = object; the same rasterisation as the capture masks",
        },
        "hullsplat_version": version,
    }


def generate(recipe: Recipe, out, *, overwrite: bool = False, progress: bool = True) -> Path:
    """Write the whole data set of ``recipe`` into the folder ``out``.

    Parameters
    ----------
    recipe : Recipe
    out : path
        The data-set folder (created). One that already holds a data set is refused unless
        ``overwrite``.
    overwrite : bool
        Replace a data set already there. The new one is written into a folder beside
        ``out`` and put in place only when complete: the old one stays valid until then
        (a user's own files in ``out`` are kept).
    progress : bool
        Show a progress bar (stderr).

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    RecipeError
        Before anything is written: a camera that does not see the object, a missing probe.
    hull.dataset.DatasetError
        ``out`` holds another data set and ``overwrite`` is not set, or is not writable.
    """
    from hullsplat.hull.transforms import transforms_dict
    from tqdm import tqdm

    s = setup(recipe)
    # Written beside ``out`` and swapped into place when complete: a data set already there
    # stays whole and valid until then, however this process ends.
    writer = DatasetWriter(out, overwrite=overwrite, staged=True)
    try:
        frames = tqdm(
            range(recipe.num_frames),
            desc=f"generate {recipe.name}",
            unit="frame",
            disable=not progress,
            leave=False,
        )
        for f in frames:
            generate_frame(recipe, f, writer)
        writer.write_json(
            "transforms.json", transforms_dict(s.cameras, recipe.num_frames, image_path, mask_path)
        )
        writer.finalize(manifest(recipe, s))
    except BaseException:
        writer.abort()
        raise
    return Path(out)
