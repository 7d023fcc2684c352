"""The view a run renders when the data set brings none: chosen from the capture rig.

``--virtual-camera`` takes a JSON camera file, a capture camera by name (``cam_03``), or a
point between two of them (``between:cam_01,cam_02:0.5``). Without it, a data set with no
virtual camera of its own is rendered from the capture camera nearest the rig's mean
viewing direction, reframed so that the object fills about :data:`FILL` of the view.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hullsplat.hull import rig
from hullsplat.hull.camera import Camera
from hullsplat.hull.dataset import Dataset
from hullsplat.hull.rig import between

#: The share of the view's longer side that the object's outline spans in a default view.
FILL = 0.8
#: The default view's size, pixels.
DEFAULT_SIZE = (512, 512)
#: Frames of the capture whose silhouettes frame the default view (spread over the run).
FRAMING_FRAMES = 8


def camera_names(ds: Dataset) -> list[str]:
    """The capture cameras' names: the importer's (``dataset.json``'s ``source.views``) where
    it kept them, else ``cam_00``, ``cam_01`` ... as the files are named."""
    views = (ds.manifest.get("source") or {}).get("views") or []
    names = [f"cam_{c:02d}" for c in range(ds.num_cameras)]
    if len(views) == ds.num_cameras:
        names = [str(v.get("name", n)) for v, n in zip(views, names, strict=True)]
    return names


def _camera_by_name(ds: Dataset, name: str, option: str) -> Camera:
    names = camera_names(ds)
    # the files' position names first, the importer's names over them (cam_02 is the
    # camera the capture called cam_02, wherever it stands in the data set)
    index = {f"cam_{c:02d}": c for c in range(ds.num_cameras)}
    index.update({n: i for i, n in enumerate(names)})
    if name not in index:
        shown = ", ".join(names[:6]) + (" ..." if len(names) > 6 else "")
        raise ValueError(
            f"{option}: no capture camera named {name!r} in {ds.root} (cameras: {shown})"
        )
    return ds.cameras[index[name]]


def rig_view(ds: Dataset) -> tuple[int, Camera]:
    """The capture camera whose axis is nearest the rig's mean viewing direction."""
    axes = np.array([c.R[2] for c in ds.cameras])
    mean = axes.mean(axis=0)
    if np.linalg.norm(mean) < 1e-9:
        mean = axes[0]
    best = int(np.argmax(axes @ (mean / np.linalg.norm(mean))))
    return best, ds.cameras[best]


def framed(camera: Camera, box: tuple[float, float, float, float], size=DEFAULT_SIZE) -> Camera:
    """:func:`hull.rig.framed` with the default view's :data:`FILL`."""
    return rig.framed(camera, box, size, FILL)


def default_view(ds: Dataset) -> tuple[Camera, str]:
    """The default virtual camera of a data set without one, and a line saying how it was
    chosen: :func:`rig_view`, framed (:func:`framed`) on the union of its silhouettes'
    boxes over up to :data:`FRAMING_FRAMES` frames spread over the capture."""
    index, cam = rig_view(ds)
    frames = np.unique(np.linspace(0, ds.num_frames - 1, FRAMING_FRAMES).round().astype(int))
    box = None
    for f in frames:
        mask = ds.masks(int(f))[index]
        ys, xs = np.nonzero(mask)
        if len(xs):
            b = (xs.min(), ys.min(), xs.max(), ys.max())
            box = b if box is None else (*np.minimum(box[:2], b[:2]), *np.maximum(box[2:], b[2:]))
    name = camera_names(ds)[index]
    if box is None:
        return framed(cam, (0, 0, cam.width - 1, cam.height - 1)), (
            f"virtual camera: {name} (nearest the rig's mean viewing direction; its "
            "silhouettes are empty, so the whole image is framed)"
        )
    return framed(cam, tuple(float(v) for v in box)), (
        f"virtual camera: {name} (nearest the rig's mean viewing direction), reframed to "
        f"{DEFAULT_SIZE[0]}x{DEFAULT_SIZE[1]} with the object filling {FILL:.0%} of it"
    )


def resolve_view(ds: Dataset, spec: str | None, option: str = "--virtual-camera"):
    """The camera named by ``spec`` for data set ``ds`` (module docstring), and a line
    saying where it came from; (None, None) where the data set's own virtual camera is to be
    used. ``spec`` None: the data set's own, or :func:`default_view`."""
    from .cli import _read_camera

    if spec is None:
        if ds.virtual_camera is not None:
            return None, None
        return default_view(ds)
    if spec.startswith("between:"):
        body = spec[len("between:") :]
        names, _, weight = body.rpartition(":")
        a, sep, b = names.partition(",")
        try:
            w = float(weight)
        except ValueError:
            w = float("nan")
        if not sep or not a or not b or not 0.0 <= w <= 1.0:
            raise ValueError(
                f"{option}: expected between:CAM_A,CAM_B:W with W in 0..1, got {spec!r}"
            )
        cam = between(_camera_by_name(ds, a, option), _camera_by_name(ds, b, option), w)
        return cam, f"virtual camera: {w:g} of the way from {a} to {b}"
    if not spec.lower().endswith(".json") and not Path(spec).exists():
        return _camera_by_name(ds, spec, option), f"virtual camera: capture camera {spec}"
    return _read_camera(spec, option, "virtual_camera"), f"virtual camera: {spec}"


#: A lower bound of the bytes per pixel a run holds for the view it renders: relit float32
#: RGB (12), normals float32 (12), depth float32 (4), the 8-bit frame (3) and its mask (1).
VIEW_BYTES_PER_PIXEL = 32


class ViewWarning(UserWarning):
    """The view rendered looks away from what the rig filmed."""


def _memory_available() -> int:
    """Bytes of memory this process could still take (``MemAvailable``, else all of it)."""
    import os

    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def check_view(ds: Dataset, view: Camera, option: str = "--virtual-camera") -> None:
    """Check the view a run is to render before anything is allocated for it.

    Raises ValueError naming ``option``, the view's size and the memory it would take where
    its buffers (:data:`VIEW_BYTES_PER_PIXEL` each pixel at least) exceed the memory
    available. Warns (:class:`ViewWarning`, naming ``option``) where the view faces away from
    the rig: the point the capture cameras look at (:func:`hull.rig.look_at_point`) is behind
    it (on the -z side of its +z viewing axis).
    """
    import warnings

    from hullsplat.hull.rig import look_at_point

    need = view.width * view.height * VIEW_BYTES_PER_PIXEL
    have = _memory_available()
    if need > have:
        raise ValueError(
            f"{option}: a {view.width}x{view.height} view would take at least "
            f"{need / 2**30:.1f} GiB for its buffers, more than the {have / 2**30:.1f} GiB "
            "of memory available"
        )
    target = look_at_point(ds.cameras)
    depth = float(view.R[2] @ (target - view.center))
    if depth <= 0:
        warnings.warn(
            ViewWarning(
                f"{option}: the view faces away from the rig (the point the capture cameras "
                f"look at is {-depth:.3g} behind it): the object will not be in it"
            ),
            stacklevel=2,
        )
