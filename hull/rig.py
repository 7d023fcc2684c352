"""What a capture rig's cameras say about the scene before any silhouette: where they look,
which space enough of them see, which way is up and how large the rig is.

Used where the silhouettes alone cannot bound the hull (every view crops the object), by
the importers to find a capture's up axis and units, and by the command line to place a
default virtual camera.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .camera import Camera

#: How far a camera is taken to see the object, in units of its distance to the point the
#: rig looks at (:func:`look_at_point`). 1.5: an object may reach half again as far as the
#: rig's centre of attention, which holds for rigs around an object (domes, rings) and in
#: front of one (arcs); beyond it lies the far wall of a dome, where only phantoms are.
DEFAULT_FAR_FACTOR = 1.5


def _arrays(cameras) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) centres and (N, 3, 3) rotations of any objects with K, R, t."""
    R = np.array([np.asarray(c.R, np.float64) for c in cameras])
    t = np.array([np.asarray(c.t, np.float64).reshape(3) for c in cameras])
    return -np.einsum("nji,nj->ni", R, t), R


def look_at_point(cameras: Sequence[Camera]) -> np.ndarray:
    """(3,) float64 — the point nearest to every camera's optical axis (least squares).

    With cameras whose axes are (nearly) parallel the system is singular: the centroid of
    the centres moved along the mean axis by the centres' mean distance from it (at least
    1) is returned instead (a point in front of the rig).
    """
    A = np.zeros((3, 3))
    b = np.zeros(3)
    centres, R = _arrays(cameras)
    axes = R[:, 2]
    for c, d in zip(centres, axes, strict=True):
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ c
    if len(cameras) >= 2 and np.linalg.cond(A) < 1e8:
        p = np.linalg.solve(A, b)
        # the axes must meet in front of the cameras, not behind them
        if np.mean(np.einsum("ij,ij->i", p - centres, axes)) > 0:
            return p
    mean_axis = axes.mean(axis=0)
    n = np.linalg.norm(mean_axis)
    mean_axis = mean_axis / n if n > 0 else axes[0]
    spread = float(np.linalg.norm(centres - centres.mean(axis=0), axis=1).mean())
    return centres.mean(axis=0) + mean_axis * max(spread, 1.0)


def image_down(cameras: Sequence[Camera]) -> np.ndarray:
    """(3,) unit float64 — the mean of the cameras' image-down axes (+y of each camera) in
    the world: the direction of gravity for a rig of upright cameras."""
    d = _arrays(cameras)[1][:, 1].mean(axis=0)
    n = np.linalg.norm(d)
    return d / n if n > 0 else np.array([0.0, -1.0, 0.0])


def _key(cameras) -> tuple:
    return tuple(
        tuple(np.asarray(getattr(c, a), np.float64).tobytes() for a in ("K", "R", "t"))
        + (int(c.width), int(c.height))
        for c in cameras
    )


def rig_bounds(
    cameras: Sequence[Camera],
    min_views: int = 2,
    far_factor: float = DEFAULT_FAR_FACTOR,
    samples: int = 64,
) -> np.ndarray | None:
    """(6,) float64 box (xmin, xmax, ymin, ymax, zmin, zmax) of the space that at least
    ``min_views`` cameras see, each no farther than ``far_factor`` times its distance to
    :func:`look_at_point`; None where no point is seen by so many.

    The space is sampled on a ``samples``-cube grid around the look-at point and the box
    of the samples seen is widened by one grid step each way (space seen between the
    samples reaches up to about half a step beyond the outermost). Results are cached per
    rig.
    """
    if not (np.isfinite(far_factor) and far_factor > 0):
        raise ValueError(f"far_factor: expected a positive number, got {far_factor!r}")
    key = (_key(cameras), int(min_views), float(far_factor), int(samples))
    if key not in _BOUNDS_CACHE:
        if len(_BOUNDS_CACHE) >= 8:
            _BOUNDS_CACHE.pop(next(iter(_BOUNDS_CACHE)))
        _BOUNDS_CACHE[key] = _rig_bounds(cameras, *key[1:])
    return _BOUNDS_CACHE[key]


#: :func:`rig_bounds` of the last rigs asked for, keyed by their cameras' numbers (the
#: cameras may be any objects with K, R, t, width, height: not hashable themselves).
_BOUNDS_CACHE: dict = {}


def _rig_bounds(cameras, min_views, far_factor, samples):
    p = look_at_point(cameras)
    centres, _ = _arrays(cameras)
    far = far_factor * np.linalg.norm(centres - p, axis=1)
    r = float(far.max())
    lo, hi = p - r, p + r
    axes = [np.linspace(lo[k], hi[k], samples) for k in range(3)]
    X = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    count = np.zeros(len(X), np.int32)
    for cam, f in zip(cameras, far, strict=True):
        R = np.asarray(cam.R, np.float64)
        xc = X @ R.T + np.asarray(cam.t, np.float64).reshape(3)
        z = xc[:, 2]
        front = (z > 0) & (z < f)
        uv = xc[front] @ np.asarray(cam.K, np.float64).T
        u = uv[:, 0] / uv[:, 2]
        v = uv[:, 1] / uv[:, 2]
        w, h = int(cam.width), int(cam.height)
        seen = (u > -0.5) & (u < w - 0.5) & (v > -0.5) & (v < h - 0.5)
        count[np.flatnonzero(front)[seen]] += 1
    sel = X[count >= min_views]
    if len(sel) == 0:
        return None
    step = (hi - lo) / (samples - 1)
    box = np.empty(6)
    box[0::2] = sel.min(axis=0) - step
    box[1::2] = sel.max(axis=0) + step
    box.setflags(write=False)
    return box


def rig_scale(cameras: Sequence[Camera]) -> float:
    """Median distance from the cameras to :func:`look_at_point`, in the rig's units."""
    p = look_at_point(cameras)
    return float(np.median(np.linalg.norm(_arrays(cameras)[0] - p, axis=1)))


def _slerp(Ra: np.ndarray, Rb: np.ndarray, w: float) -> np.ndarray:
    """The rotation ``w`` of the way from ``Ra`` to ``Rb`` along the shortest path."""
    import cv2

    rvec = cv2.Rodrigues(Rb @ Ra.T)[0]
    return cv2.Rodrigues(rvec * w)[0] @ Ra


def between(a: Camera, b: Camera, w: float) -> Camera:
    """A camera ``w`` (0..1) of the way from ``a`` to ``b``: centre on the straight line,
    rotation along the shortest arc, intrinsics interpolated (``a``'s image size)."""
    R = _slerp(a.R, b.R, w)
    centre = (1 - w) * a.center + w * b.center
    K = (1 - w) * a.K + w * b.K
    return Camera(K, R, -R @ centre, a.width, a.height)


def framed(
    camera: Camera, box: tuple[float, float, float, float], size: tuple[int, int], fill: float
) -> Camera:
    """``camera``'s pose with intrinsics that put the pixel box ``(x0, y0, x1, y1)`` of its
    image at the centre of a ``size`` (width, height) view, its longer side (relative to
    the view's) spanning ``fill`` of it."""
    x0, y0, x1, y1 = box
    W, H = size
    span = max((x1 - x0 + 1) / W, (y1 - y0 + 1) / H, 1e-9)
    s = fill / span
    uc, vc = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    K = np.array(
        [
            [s * camera.fx, 0.0, s * (camera.cx - uc) + (W - 1) / 2],
            [0.0, s * camera.fy, s * (camera.cy - vc) + (H - 1) / 2],
            [0.0, 0.0, 1.0],
        ]
    )
    return Camera(K, camera.R, camera.t, W, H)
