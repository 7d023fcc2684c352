"""Surfels: oriented ellipses, one per valid depth pixel, plus contour surfels, world space.

**Pixel surfels.** An ellipse centred on the pixel's surface point ``P``, in the tangent
plane of its normal, stored as two semi-axis vectors ``A``, ``B``: ``{P + s A + t B :
s^2 + t^2 <= 1}``. It is the ellipse through the corners of the parallelogram spanned by
``a = sqrt(2) A`` and ``b = sqrt(2) B`` along the image's columns and rows; facing the camera
on the optical axis, the circle of radius ``z / f * sqrt(2) / 2``. The footprint comes from
the **3-D distances to the neighbouring pixels' points** (the chords), not from the tangent
plane alone: tilted by ``gamma`` the tangent-plane step grows as ``1 / cos gamma`` without
bound toward a silhouette, where the surface itself curves away and its points stay a
bounded distance apart. Per image axis:

- between two neighbours of one surface: the longer chord (projected onto the tangent
  plane); the ellipse reaches past the midpoints toward both, so neighbouring ellipses
  overlap from any view of the surface;
- facing a boundary (no neighbour, or two with one chord over 3 times the other: a depth
  edge) along the tangent-plane step, ``edge_reach`` steps from ``P``, the step bounded by 2
  inner chords. The next pixel's ray met no surface, so reaching ``edge_reach < 1`` of the
  way to it stays inside the silhouette in the depth camera's own view;
- with no neighbour on either side (a line one pixel wide): the tangent-plane step with
  ``|cos gamma|`` clamped below at ``min_cos``, ``max(edge_reach, 1/sqrt(2))`` of it.

A grazing pixel therefore gets a long, thin ellipse (long along the tilt, a footprint
across), where a disc as long would stick out of the surface sideways.

**Contour surfels** (``SurfelConfig.contours``). The depth camera saw the surface up to its
silhouette, which lies between the last valid pixel centre and the next one; between the
two the surface turns away until the ray grazes it (the limb), seen from another view a strip
of the surface no pixel surfel covers (the strip's width in the image of a view 20 deg away
is several pixels for a sphere). A contour pixel — a valid pixel whose neighbour on one side
(within the image) is not valid, or is farther and across a depth edge — gets one more
surfel, after all pixel surfels (row-major): an ellipse in the plane through its ray along
the silhouette (normal perpendicular to the ray, pointing outward, tilted 1e-3 away so that
the depth camera never draws it), a footprint wide, from ``P`` back along the ray to the
limb. The limb's depth comes from the pixels one and two steps inward: the lateral offset as
a parabola in depth, ending at its vertex or at the next pixel's centre, at most 2.5 inner
depth steps, plus up to 4 footprints.

Positions, normals and axes are stored in **world** space (``x_world = R^T (x_cam - t)``), so
one surfel set can be drawn from any camera; the renderer moves them into its own camera.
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
    """A set of N surfels (oriented discs or ellipses), world space.

    Attributes
    ----------
    positions : (N, 3) float32
        Centres, world coordinates, metres.
    normals : (N, 3) float32
        Unit normals, world space (pointing out of the surface: toward the camera that saw
        it, for a contour surfel perpendicular to its rays).
    radii : (N,) float32
        Disc radii, metres, > 0; for ellipses the major semi-axis (so the disc of ``radii``
        always contains the surfel).
    albedo : (N, 3) float32
        Linear RGB diffuse colour.
    axes : (N, 2, 3) float32 or None
        Ellipses: two semi-axis vectors ``a``, ``b`` (metres, world space) perpendicular to
        the normal (within 1e-3 of their length), not necessarily to each other: the surfel is
        ``{position + s a + t b : s^2 + t^2 <= 1}``, and ``radii`` is at least its major
        semi-axis (within 1e-3). None (default): circular discs of radius ``radii``.

    Raises
    ------
    ValueError
        Shapes that disagree, non-finite values, radii <= 0, normals that are not of unit
        length (zero-length normals included), axes not perpendicular to the normals, or
        (nearly) parallel to each other, or reaching beyond ``radii`` — the message names the
        first bad index.
    """

    positions: np.ndarray
    normals: np.ndarray
    radii: np.ndarray
    albedo: np.ndarray
    axes: np.ndarray | None = None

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
        arrays = [("positions", p), ("normals", nrm), ("radii", r), ("albedo", alb)]
        if self.axes is not None:
            arrays.append(("axes", _check_axes(self.axes, nrm, r)))
        for name, arr in arrays:
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return len(self.positions)

    @classmethod
    def _trusted(cls, positions, normals, radii, albedo, axes=None) -> Surfels:
        """Wrap arrays our kernels wrote from checked inputs, skipping the per-surfel checks
        (C-contiguous float32 of consistent shapes, finite, unit normals, radii > 0, axes
        tangent and within the radii)."""
        self = object.__new__(cls)
        for name, arr in (
            ("positions", positions),
            ("normals", normals),
            ("radii", radii),
            ("albedo", albedo),
            ("axes", axes),
        ):
            if arr is not None:
                arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        return self

    @classmethod
    def empty(cls) -> Surfels:
        """A set of zero surfels."""
        z = np.zeros((0, 3), np.float32)
        return cls(z, z, np.zeros(0, np.float32), z)


def _check_axes(axes, normals, radii) -> np.ndarray:
    """The checked ``axes`` (N, 2, 3) float32 of an ellipse set (see :class:`Surfels`)."""
    n = len(normals)
    ax = np.asarray(axes)
    if ax.shape != (n, 2, 3):
        raise ValueError(f"Surfels.axes: expected shape ({n}, 2, 3), got {ax.shape}")
    ax = np.ascontiguousarray(ax, dtype=np.float32)
    if not n:
        return ax
    a = ax[:, 0].astype(np.float64)
    b = ax[:, 1].astype(np.float64)
    nn = normals.astype(np.float64)
    la = np.linalg.norm(a, axis=1)
    lb = np.linalg.norm(b, axis=1)
    checks = (
        (~np.all(np.isfinite(ax), axis=(1, 2)), "finite values"),
        (
            (np.abs(np.einsum("ij,ij->i", a, nn)) > 1e-3 * la)
            | (np.abs(np.einsum("ij,ij->i", b, nn)) > 1e-3 * lb),
            "vectors perpendicular to the normals",
        ),
        (np.linalg.norm(np.cross(a, b), axis=1) <= 1e-6 * la * lb, "two independent vectors"),
    )
    for bad, what in checks:
        if bad.any():
            k = int(np.argmax(bad))
            raise ValueError(
                f"Surfels.axes: expected {what}, got {int(bad.sum())} surfels without "
                f"(first at index {k}: {ax[k].tolist()})"
            )
    # major semi-axis: the largest singular value of [a b]
    p, q, g = la * la, lb * lb, np.einsum("ij,ij->i", a, b)
    major = np.sqrt(0.5 * (p + q) + np.sqrt(0.25 * (p - q) ** 2 + g * g))
    bad = major > radii * (1 + 1e-3)
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(
            f"Surfels.radii: expected at least the ellipses' major semi-axes, got "
            f"{int(bad.sum())} smaller (first at index {k}: {radii[k]:.4g} < {major[k]:.4g})"
        )
    return ax


@dataclass(frozen=True)
class SurfelConfig:
    """Settings of :func:`make_surfels`.

    Attributes
    ----------
    radius_scale : float
        Multiplies both semi-axes of every surfel (default 1.0: exactly covering).
    min_cos : float
        Lower bound of ``|cos|`` between normal and viewing ray in the tangent-plane step
        along an image axis on which a pixel has no valid neighbour, and in the radius of a
        merged block of :func:`splat.simplify.simplify_surfels` (default 0.2: at most 5x
        stretched). Elsewhere the chords to the neighbours bound the footprint.
    edge_reach : float
        Facing a boundary, the surfel reaches this many tangent-plane pixel steps outward
        (default 0.75: most of the way to the next pixel's ray, which met no surface;
        further covers more of the strip to the silhouette from other views, but the
        tangent plane leaves a curved surface there and shows beyond its outline).
    contours : bool
        Add one contour surfel per contour pixel after the pixels' surfels (default True;
        module docstring).
    """

    radius_scale: float = 1.0
    min_cos: float = 0.2
    edge_reach: float = 0.75
    contours: bool = True

    def __post_init__(self):
        if not (np.isfinite(self.radius_scale) and self.radius_scale > 0):
            raise ValueError(
                f"SurfelConfig.radius_scale: expected a finite value > 0, got {self.radius_scale}"
            )
        if not (0 < self.min_cos <= 1):
            raise ValueError(
                f"SurfelConfig.min_cos: expected a value in (0, 1], got {self.min_cos}"
            )
        if not (np.isfinite(self.edge_reach) and self.edge_reach >= 0):
            raise ValueError(
                f"SurfelConfig.edge_reach: expected a finite value >= 0, got {self.edge_reach}"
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
    """One surfel per valid depth pixel (row-major order), then the contour surfels.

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
        The ``mask & normals.mask`` pixels' ellipses (``N`` of them, row-major), then (with
        ``cfg.contours``) one contour surfel per contour pixel, row-major; world space
        (module docstring).
    """
    cfg = SurfelConfig() if cfg is None else cfg
    if not isinstance(cfg, SurfelConfig):
        raise TypeError(f"cfg: expected a SurfelConfig, got {type(cfg).__name__}")
    d, valid, nrm, alb = check_grid_inputs(depth, mask, normals, albedo, camera)
    offsets = _kernels.row_offsets(valid)
    n = int(offsets[-1])
    kinv = np.linalg.inv(np.asarray(camera.K, np.float64))
    R = np.asarray(camera.R, np.float64)
    t = np.asarray(camera.t, np.float64).reshape(3)
    # room for a contour surfel per pixel: only the rows written are touched (paged in)
    cap = 2 * n if cfg.contours else n
    pos = np.empty((cap, 3), np.float32)
    nw = np.empty((cap, 3), np.float32)
    rad = np.empty(cap, np.float32)
    al = np.empty((cap, 3), np.float32)
    axes = np.empty((cap, 2, 3), np.float32)
    m = 0
    if n:
        bad_n, bad_a, m = _kernels.surfels_grid(
            d,
            valid,
            nrm,
            alb,
            kinv,
            np.ascontiguousarray(R.T),
            -R.T @ t,
            float(cfg.radius_scale),
            float(cfg.min_cos),
            float(cfg.edge_reach),
            bool(cfg.contours),
            offsets,
            np.empty(d.shape, np.int8),
            pos,
            nw,
            rad,
            al,
            axes,
        )
        if bad_n or bad_a:
            _raise_bad_pixels(valid, nrm, alb, bad_n, bad_a)
    k = n + m
    pos, nw, rad, al, axes = pos[:k], nw[:k], rad[:k], al[:k], axes[:k]
    return Surfels._trusted(pos, nw, rad, al, axes)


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
