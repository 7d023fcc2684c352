"""Surfels: oriented discs, one per valid depth pixel, in world space.

A surfel is a disc centred on the pixel's surface point, in the tangent plane of its normal,
with the radius that covers the pixel's footprint on that plane: the footprint is the
parallelogram spanned by ``dP/du`` and ``dP/dv`` (the pixel's ray moved by one column / row,
cut with the tangent plane), and the disc reaching its corners has half its longer diagonal
as radius. Facing the camera on the optical axis that is ``z / f * sqrt(2) / 2``; tilted by
``gamma`` it grows as ``1 / cos gamma`` along the tilt (``cos gamma`` is clamped below at
``min_cos`` so grazing pixels do not get huge discs). Neighbouring discs therefore overlap and
leave no holes from any view of the surface the depth camera saw.

Positions and normals are stored in **world** space (``x_world = R^T (x_cam - t)``), so one
surfel set can be drawn from any camera; the renderer moves them into its own camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _kernels
from .lowpass import check_camera_size, check_depth_mask
from .normals import NormalMap


def _rows3(name: str, value, n: int | None) -> np.ndarray:
    a = np.asarray(value)
    if a.ndim != 2 or a.shape[1] != 3 or (n is not None and a.shape[0] != n):
        want = f"({n}, 3)" if n is not None else "(N, 3)"
        raise ValueError(f"Surfels.{name}: expected shape {want}, got {a.shape}")
    return np.ascontiguousarray(a, dtype=np.float32)


@dataclass(frozen=True, eq=False)
class Surfels:
    """A set of N surfels (oriented discs), world space.

    Attributes
    ----------
    positions : (N, 3) float32
        Disc centres, world coordinates, metres.
    normals : (N, 3) float32
        Unit normals, world space (pointing out of the surface, toward the camera that saw it).
    radii : (N,) float32
        Disc radii, metres, > 0.
    albedo : (N, 3) float32
        Linear RGB diffuse colour.

    Raises
    ------
    ValueError
        Shapes that disagree, non-finite values, radii <= 0, or normals that are not of unit
        length (zero-length normals included) — the message names the first bad index.
    """

    positions: np.ndarray
    normals: np.ndarray
    radii: np.ndarray
    albedo: np.ndarray

    def __post_init__(self):
        p = _rows3("positions", self.positions, None)
        n = len(p)
        nrm = _rows3("normals", self.normals, n)
        alb = _rows3("albedo", self.albedo, n)
        r = np.asarray(self.radii)
        if r.shape != (n,):
            raise ValueError(f"Surfels.radii: expected shape ({n},), got {r.shape}")
        r = np.ascontiguousarray(r, dtype=np.float32)
        if n:
            n_nf, n_r, n_n, first = _kernels.count_bad_surfels(p, nrm, r, alb)
            if n_nf:
                raise ValueError(
                    f"Surfels: expected finite positions, normals, radii and albedo, got {n_nf} surfels with NaN or Inf"
                )
            if n_r:
                raise ValueError(f"Surfels.radii: expected values > 0, got {n_r} <= 0")
            if n_n:
                raise ValueError(
                    f"Surfels.normals: expected unit vectors, got {n_n} not of unit length "
                    f"(first at index {first}: length {np.linalg.norm(nrm[first]):.4g})"
                )
        for name, arr in (("positions", p), ("normals", nrm), ("radii", r), ("albedo", alb)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return len(self.positions)

    @classmethod
    def _trusted(cls, positions, normals, radii, albedo) -> Surfels:
        """Wrap arrays our kernels wrote from checked inputs, skipping the per-surfel checks
        (C-contiguous float32 of consistent shapes, finite, unit normals, radii > 0)."""
        self = object.__new__(cls)
        for name, arr in (
            ("positions", positions),
            ("normals", normals),
            ("radii", radii),
            ("albedo", albedo),
        ):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        return self

    @classmethod
    def empty(cls) -> Surfels:
        """A set of zero surfels."""
        z = np.zeros((0, 3), np.float32)
        return cls(z, z, np.zeros(0, np.float32), z)


@dataclass(frozen=True)
class SurfelConfig:
    """Settings of :func:`make_surfels`.

    Attributes
    ----------
    radius_scale : float
        Multiplies every covering radius (default 1.0: exactly covering).
    min_cos : float
        Lower bound of ``|cos|`` between normal and viewing ray in the radius (default 0.2:
        discs at most 5x stretched).
    """

    radius_scale: float = 1.0
    min_cos: float = 0.2

    def __post_init__(self):
        if not (np.isfinite(self.radius_scale) and self.radius_scale > 0):
            raise ValueError(
                f"SurfelConfig.radius_scale: expected a finite value > 0, got {self.radius_scale}"
            )
        if not (0 < self.min_cos <= 1):
            raise ValueError(
                f"SurfelConfig.min_cos: expected a value in (0, 1], got {self.min_cos}"
            )


def check_grid_inputs(depth, mask, normals, albedo, camera):
    """Shared checks of the grid stages: returns depth, valid mask, normals, albedo arrays."""
    d, m = check_depth_mask(depth, mask, camera)
    if not isinstance(normals, NormalMap):
        raise TypeError(f"normals: expected a NormalMap, got {type(normals).__name__}")
    nrm = np.asarray(normals.normals)
    if nrm.shape != d.shape + (3,):
        raise ValueError(
            f"normals: expected shape {d.shape + (3,)} to match depth, got {nrm.shape}"
        )
    nrm = np.ascontiguousarray(nrm, dtype=np.float32)
    nmask = np.asarray(normals.mask)
    if nmask.shape != d.shape:
        raise ValueError(
            f"normals.mask: expected shape {d.shape} to match depth, got {nmask.shape}"
        )
    valid = m & nmask.astype(bool)
    if albedo is None:
        alb = np.ones(d.shape + (3,), np.float32)
    else:
        alb = np.asarray(albedo)
        if alb.shape != d.shape + (3,):
            raise ValueError(
                f"albedo: expected shape {d.shape + (3,)} to match depth, got {alb.shape}"
            )
        alb = np.ascontiguousarray(alb, dtype=np.float32)
    check_camera_size(camera, d.shape, "depth")
    return d, np.ascontiguousarray(valid), nrm, alb


def make_surfels(
    depth, mask, normals: NormalMap, albedo, camera, cfg: SurfelConfig | None = None
) -> Surfels:
    """One surfel per valid depth pixel (row-major order), in world space.

    Parameters
    ----------
    depth : (H, W) float
        Metres along +z of ``camera``; finite and > 0 inside ``mask``.
    mask : (H, W) bool
    normals : NormalMap
        Camera-space normals of the same map (:func:`splat.normals.estimate_normals`).
    albedo : (H, W, 3) float or None
        Linear RGB texture of the view (None: white).
    camera : hull.Camera (or camera-like with K, R, t, width, height)
        The camera of the depth map.
    cfg : SurfelConfig, optional

    Returns
    -------
    Surfels
        ``mask & normals.mask`` pixels, world space.
    """
    cfg = SurfelConfig() if cfg is None else cfg
    if not isinstance(cfg, SurfelConfig):
        raise TypeError(f"cfg: expected a SurfelConfig, got {type(cfg).__name__}")
    d, valid, nrm, alb = check_grid_inputs(depth, mask, normals, albedo, camera)
    offsets = _kernels.row_offsets(valid)
    n = int(offsets[-1])
    pos = np.empty((n, 3), np.float32)
    nw = np.empty((n, 3), np.float32)
    rad = np.empty(n, np.float32)
    al = np.empty((n, 3), np.float32)
    R = np.asarray(camera.R, np.float64)
    t = np.asarray(camera.t, np.float64).reshape(3)
    if n:
        bad_n, bad_a = _kernels.surfels_grid(
            d,
            valid,
            nrm,
            alb,
            np.linalg.inv(np.asarray(camera.K, np.float64)),
            np.ascontiguousarray(R.T),
            -R.T @ t,
            float(cfg.radius_scale),
            float(cfg.min_cos),
            offsets,
            pos,
            nw,
            rad,
            al,
        )
        if bad_n or bad_a:
            _raise_bad_pixels(valid, nrm, alb, bad_n, bad_a)
    return Surfels._trusted(pos, nw, rad, al)


def _raise_bad_pixels(valid, nrm, alb, bad_n, bad_a):
    if bad_n:
        length = np.linalg.norm(nrm, axis=2)
        i, j = np.argwhere(valid & ~(np.abs(length - 1) <= 1e-3))[0]
        raise ValueError(
            f"normals: expected unit vectors at the valid pixels, got {bad_n} others "
            f"(first at row {i}, column {j}: length {length[i, j]:.4g})"
        )
    i, j = np.argwhere(valid & ~np.all(np.isfinite(alb), axis=2))[0]
    raise ValueError(
        f"albedo: expected finite values at the valid pixels, got {bad_a} others (first at row {i}, column {j})"
    )
