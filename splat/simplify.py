"""Simplified surfels: fewer over flat parts, more at detail.

Two methods:

- ``quadtree`` (default, numba, ~3 ms at 512x512): aligned 2x2 blocks of pixels, then 2x2
  blocks of those (4x4), up to ``2^levels``. A block may merge when all its pixels are
  valid, its points lie within ``max_plane_px`` pixel footprints of its mean plane (no depth
  edge, no strong curvature) and its albedo varies by at most ``max_albedo``. Its error is
  the largest angle between a pixel normal and the block's mean normal (bounded from the
  children's statistics at the upper levels, so a parent's error is never below a child's).
  Blocks whose error is at most a threshold become one surfel: mean position, mean normal,
  mean albedo, and a radius covering every pixel's own surfel (a circle); single pixels keep
  their ellipses (:mod:`splat.surfels`), and the contour surfels follow all others. The
  threshold is ``max_angle_deg``, or — with ``target_fraction`` — the one that leaves that
  fraction of the pixels, contour surfels included (found with one partial sort; the count
  is met exactly up to ties, unless too few blocks may merge). What it loses: albedo detail
  inside merged blocks (bounded by ``max_albedo``) and normal detail (bounded by the
  threshold): a merged disc is flat, one normal per block, which ``disc`` rendering shows as
  facets and ``ewa`` blends away. It keeps the silhouette at full resolution (blocks
  touching it never merge).
- ``quadric``: the depth grid as a triangle mesh (two triangles per valid 2x2 cell, none
  across depth edges) decimated by fast-simplification's quadric edge collapse, then
  per-vertex normals (area-weighted), radii (the largest circumradius of the vertex's
  triangles) and albedo (sampled at the vertex's projection), as circular discs; pixels in
  no triangle (at grazing silhouettes every cell spans too much depth) and the contour
  pixels keep their own surfels (:mod:`splat.surfels`) from the budget. Irregular
  triangles give big,
  overlapping discs (lower PSNR than the quadtree at the same count), it is ~40x slower
  (150-240 ms at 512x512), and the albedo is point-sampled (aliased) rather than averaged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _kernels
from .normals import NormalMap
from .surfels import SurfelConfig, Surfels, check_grid_inputs, make_surfels

SIMPLIFY_METHODS = ("quadtree", "quadric")
# A grid cell deeper than this many pixel footprints (a 76 deg slope across its diagonal)
# straddles a depth edge and gets no triangles.
_EDGE_FOOTPRINTS = 6.0


@dataclass(frozen=True)
class SimplifyConfig:
    """Settings of :func:`simplify_surfels`.

    Attributes
    ----------
    method : str
        ``"quadtree"`` (default) or ``"quadric"``.
    target_fraction : float or None
        Keep this fraction of the valid pixels' surfels (default 0.3). None: use
        ``max_angle_deg`` as the error bound instead (quadtree only).
    max_angle_deg : float
        Error bound in degrees when ``target_fraction`` is None (default 3).
    levels : int
        Largest block is ``2^levels`` pixels wide, 1 to 3 (default 3: 8x8).
    max_plane_px : float
        A block's points must lie within this many pixel footprints of its mean plane
        (default 0.5).
    max_albedo : float
        A block's albedo may differ from its mean by at most this (linear RGB, default 0.05).
    """

    method: str = "quadtree"
    target_fraction: float | None = 0.3
    max_angle_deg: float = 3.0
    levels: int = 3
    max_plane_px: float = 0.5
    max_albedo: float = 0.05

    def __post_init__(self):
        if self.method not in SIMPLIFY_METHODS:
            raise ValueError(
                f"SimplifyConfig.method: expected one of {SIMPLIFY_METHODS}, got {self.method!r}"
            )
        if self.target_fraction is not None and not (0 < self.target_fraction <= 1):
            raise ValueError(
                f"SimplifyConfig.target_fraction: expected a value in (0, 1] or None, got {self.target_fraction}"
            )
        if self.method == "quadric" and self.target_fraction is None:
            raise ValueError("SimplifyConfig.target_fraction: the quadric method needs a target")
        if self.levels not in (1, 2, 3):
            raise ValueError(f"SimplifyConfig.levels: expected 1, 2 or 3, got {self.levels}")
        for name in ("max_angle_deg", "max_plane_px", "max_albedo"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"SimplifyConfig.{name}: expected a finite value >= 0, got {v}")


@dataclass(frozen=True, eq=False)
class SimplifyResult:
    """Simplified surfels and how they came about.

    Attributes
    ----------
    surfels : Surfels
        World space.
    level : (N,) int8
        Quadtree level of each surfel: 0 a pixel, k a 2^k x 2^k block, -1 a contour surfel
        (:mod:`splat.surfels`; zeros for quadric).
    threshold_deg : float
        The merge threshold used (quadtree; NaN for quadric).
    n_pixels : int
        Valid pixels (the unsimplified count).
    """

    surfels: Surfels
    level: np.ndarray
    threshold_deg: float
    n_pixels: int

    @property
    def fraction(self) -> float:
        """Surfels kept per valid pixel."""
        return len(self.surfels) / self.n_pixels if self.n_pixels else 1.0


def simplify_surfels(
    depth,
    mask,
    normals: NormalMap,
    albedo,
    camera,
    cfg: SimplifyConfig | None = None,
    surfel_cfg: SurfelConfig | None = None,
) -> SimplifyResult:
    """Simplified surfels straight from the depth grid (same inputs as :func:`make_surfels`).

    Parameters
    ----------
    depth : (H, W) float; mask : (H, W) bool
    normals : NormalMap (camera space)
    albedo : (H, W, 3) float or None
    camera : hull.Camera
    cfg : SimplifyConfig, optional
    surfel_cfg : SurfelConfig, optional
        Radius settings shared with :func:`splat.surfels.make_surfels`.

    Returns
    -------
    SimplifyResult
    """
    cfg = SimplifyConfig() if cfg is None else cfg
    scfg = SurfelConfig() if surfel_cfg is None else surfel_cfg
    if not isinstance(cfg, SimplifyConfig):
        raise TypeError(f"cfg: expected a SimplifyConfig, got {type(cfg).__name__}")
    if not isinstance(scfg, SurfelConfig):
        raise TypeError(f"surfel_cfg: expected a SurfelConfig, got {type(scfg).__name__}")
    d, valid, nrm, alb = check_grid_inputs(depth, mask, normals, albedo, camera)
    if cfg.method == "quadric":
        return _quadric(d, valid, nrm, alb, camera, cfg, scfg)
    return _quadtree(d, valid, nrm, alb, camera, cfg, scfg)


def _quadtree(d, valid, nrm, alb, camera, cfg, scfg) -> SimplifyResult:
    h, w = d.shape
    K = np.asarray(camera.K, np.float64)
    kinv = np.linalg.inv(K)
    R = np.asarray(camera.R, np.float64)
    t = np.asarray(camera.t, np.float64).reshape(3)
    levels = int(cfg.levels)
    stats = []
    st = np.empty((h // 2, w // 2, _kernels._NSTAT), np.float32)
    _kernels.simplify_level1(d, valid, nrm, alb, kinv, cfg.max_plane_px, cfg.max_albedo, st)
    stats.append(st)
    for _ in range(1, levels):
        prev = stats[-1]
        st = np.empty((prev.shape[0] // 2, prev.shape[1] // 2, _kernels._NSTAT), np.float32)
        _kernels.simplify_parent(prev, kinv, cfg.max_plane_px, cfg.max_albedo, st)
        stats.append(st)
    dummy = np.full((1, 1, _kernels._NSTAT), np.inf, np.float32)
    while len(stats) < 3:
        stats.append(dummy)
    rows = _kernels.row_offsets(valid)
    n_pixels = int(rows[-1])
    n_contour = 0
    if n_pixels and scfg.contours:
        code = np.empty(d.shape, np.int8)
        c_rows = _kernels.contour_codes(d, valid, kinv, code)
        n_contour = int(c_rows[-1])
    if cfg.target_fraction is None:
        tau = float(cfg.max_angle_deg)
    else:
        tau = _threshold_for(stats, levels, n_pixels, cfg.target_fraction * n_pixels - n_contour)
    size = 1 << levels
    starts = np.ascontiguousarray(rows[0 : h + 1 : size][: (h + size - 1) // size])
    pos = np.empty((n_pixels, 3), np.float32)
    nw = np.empty((n_pixels, 3), np.float32)
    rad = np.empty(n_pixels, np.float32)
    al = np.empty((n_pixels, 3), np.float32)
    axes = np.empty((n_pixels, 2, 3), np.float32)
    lvl = np.empty(n_pixels, np.int8)
    c2w = np.ascontiguousarray(R.T)
    center = -R.T @ t
    if n_pixels:
        counts = _kernels.simplify_emit(
            d,
            valid,
            nrm,
            alb,
            stats[0],
            stats[1],
            stats[2],
            levels,
            tau,
            kinv,
            c2w,
            center,
            float(scfg.radius_scale),
            float(scfg.min_cos),
            float(scfg.edge_reach),
            starts,
            pos,
            nw,
            rad,
            al,
            axes,
            lvl,
        )
        pos, nw, rad, al, axes, lvl = _kernels.compact_segments(
            starts, counts, pos, nw, rad, al, axes, lvl, n_contour
        )
        if n_contour:
            k = len(pos) - n_contour
            _kernels.contour_grid(
                d, valid, alb, code, kinv, c2w, center, float(scfg.radius_scale), c_rows + k,
                pos, nw, rad, al, axes,
            )  # fmt: skip
            lvl[k:] = -1
    return SimplifyResult(Surfels._trusted(pos, nw, rad, al, axes), lvl, tau, n_pixels)


def _threshold_for(stats, levels: int, n_pixels: int, target: float) -> float:
    """The smallest error threshold that leaves at most ``target`` of the pixels' surfels.

    Every merge of four surfels into one saves three, and a block merges only if its children
    do (its error is at least theirs), so the count at threshold ``tau`` is
    ``n_pixels - 3 * #{blocks of any level with error <= tau}``.
    """
    k = math.ceil((n_pixels - target) / 3.0)
    if k <= 0:
        return -1.0
    errs = _kernels.finite_errors(stats[0], stats[1], stats[2], levels)
    if len(errs) == 0:
        return -1.0
    if k >= len(errs):
        return float(errs.max())
    return float(np.partition(errs, k - 1)[k - 1])


def _quadric(d, valid, nrm, alb, camera, cfg, scfg) -> SimplifyResult:
    import fast_simplification

    h, w = d.shape
    K = np.asarray(camera.K, np.float64)
    kinv = np.linalg.inv(K)
    R = np.asarray(camera.R, np.float64)
    t = np.asarray(camera.t, np.float64).reshape(3)
    n_pixels = int(valid.sum())
    ys, xs = np.mgrid[0:h, 0:w]
    z = np.where(valid, d, 0.0).astype(np.float64)
    pts = np.stack(
        [
            z * (kinv[0, 0] * xs + kinv[0, 1] * ys + kinv[0, 2]),
            z * (kinv[1, 1] * ys + kinv[1, 2]),
            z,
        ],
        axis=-1,
    )
    index = np.full((h, w), -1, np.int64)
    index[valid] = np.arange(n_pixels)
    # cells whose four corners are valid and span at most _EDGE_FOOTPRINTS in depth
    a, b, c, e = index[:-1, :-1], index[:-1, 1:], index[1:, :-1], index[1:, 1:]
    zf = np.where(valid, d, 0.0).astype(np.float64)
    corners = np.stack([zf[:-1, :-1], zf[:-1, 1:], zf[1:, :-1], zf[1:, 1:]])
    spread = corners.max(0) - corners.min(0)
    foot = corners[0] * kinv[0, 0]
    ok = (a >= 0) & (b >= 0) & (c >= 0) & (e >= 0) & (spread <= _EDGE_FOOTPRINTS * foot)
    faces = np.concatenate(
        [np.stack([a[ok], c[ok], b[ok]], 1), np.stack([b[ok], c[ok], e[ok]], 1)]
    ).astype(np.int32)
    verts = pts[valid]
    if len(faces) < 8:
        return _quadtree(
            d, valid, nrm, alb, camera, SimplifyConfig(target_fraction=cfg.target_fraction), scfg
        )
    # Pixels in no triangle (at grazing silhouettes every cell spans too much depth) keep
    # their own surfels, as do the contour pixels: the mesh gets the rest of the budget.
    whole = make_surfels(d, valid, NormalMap(nrm, valid, "x"), alb, camera, scfg)
    in_mesh = np.zeros(n_pixels, bool)
    in_mesh[faces.ravel()] = True
    keep_rows = np.concatenate([np.flatnonzero(~in_mesh), np.arange(n_pixels, len(whole))])
    budget = cfg.target_fraction * n_pixels - len(keep_rows)
    reduction = min(max(1.0 - budget / len(verts), 0.0), 0.99)
    new_pts, new_faces = fast_simplification.simplify(
        verts, faces, target_reduction=float(reduction), preserve_border=True
    )
    used = np.unique(new_faces)
    remap = np.full(len(new_pts), -1, np.int64)
    remap[used] = np.arange(len(used))
    P = new_pts[used]
    F = remap[new_faces]
    v0, v1, v2 = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    fn = np.cross(v1 - v0, v2 - v0)  # length = 2 * area: area weighting for free
    vn = np.zeros_like(P)
    for k in range(3):
        np.add.at(vn, F[:, k], fn)
    ln = np.linalg.norm(vn, axis=1)
    vn = vn / np.maximum(ln, 1e-30)[:, None]
    away = np.einsum("ij,ij->i", vn, P) > 0
    vn[away] *= -1
    la = np.linalg.norm(v1 - v2, axis=1)
    lb = np.linalg.norm(v2 - v0, axis=1)
    lc = np.linalg.norm(v0 - v1, axis=1)
    area2 = np.linalg.norm(fn, axis=1)
    circ = la * lb * lc / np.maximum(2.0 * area2, 1e-30)
    circ = np.minimum(circ, np.maximum(np.maximum(la, lb), lc))
    rad = np.zeros(len(P))
    for k in range(3):
        np.maximum.at(rad, F[:, k], circ)
    u = np.clip(
        np.rint(K[0, 0] * P[:, 0] / P[:, 2] + K[0, 1] * P[:, 1] / P[:, 2] + K[0, 2]), 0, w - 1
    )
    v = np.clip(np.rint(K[1, 1] * P[:, 1] / P[:, 2] + K[1, 2]), 0, h - 1)
    col = alb[v.astype(np.int64), u.astype(np.int64)]
    keep = (ln > 0) & (rad > 0)
    pw = (P[keep] - t) @ R
    nw = vn[keep] @ R
    rw = scfg.radius_scale * rad[keep]
    lone = keep_rows[keep_rows < n_pixels]
    surf = Surfels(
        np.concatenate([pw, whole.positions[keep_rows]]),
        np.concatenate([nw, whole.normals[keep_rows]]),
        np.concatenate([rw, whole.radii[keep_rows]]),
        np.concatenate([col[keep], whole.albedo[keep_rows]]),
        np.concatenate([_disc_axes(nw, rw), whole.axes[keep_rows]]),
    )
    level = np.zeros(len(surf), np.int8)
    level[len(pw) + len(lone) :] = -1
    return SimplifyResult(surf, level, float("nan"), n_pixels)


def _disc_axes(normals, radii) -> np.ndarray:
    """(N, 2, 3) semi-axes of discs: two orthogonal tangents of each normal, ``radii`` long."""
    n = np.asarray(normals, np.float64)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    helper = np.where((np.abs(n[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    u = np.cross(n, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(n, u)
    return (np.stack([u, v], axis=1) * np.asarray(radii, np.float64)[:, None, None]).astype(
        np.float32
    )
