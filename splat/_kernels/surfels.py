"""Surfels stage (``splat.surfels``): one surfel per valid pixel of a depth map, in world space
(:func:`surfels_grid`; contour pixels get a contour surfel from :mod:`.contour`), and the check
of a surfel set's values (:func:`count_bad_surfels`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from hullsplat.jit import kernel

from ._common import _FM
from .contour import _contour_surfel
from .footprint import _pixel_ellipse


@kernel(parallel=True)
def count_bad_surfels(positions, normals, radii, albedo):
    """Count surfels with a non-finite value, a radius <= 0, or a normal not of unit length.

    Returns
    -------
    n_nonfinite, n_bad_radius, n_bad_normal, first_bad_normal : int
        ``first_bad_normal`` is the smallest index with ``| |n| - 1 | > 1e-3``, or -1.
    """
    n = positions.shape[0]
    n_nf = 0
    n_r = 0
    n_n = 0
    first = n
    for s in prange(n):
        ok = True
        for c in range(3):
            if not (
                np.isfinite(positions[s, c])
                and np.isfinite(normals[s, c])
                and np.isfinite(albedo[s, c])
            ):
                ok = False
        if not np.isfinite(radii[s]):
            ok = False
        if not ok:
            n_nf += 1
            continue
        if radii[s] <= 0:
            n_r += 1
        l2 = normals[s, 0] ** 2 + normals[s, 1] ** 2 + normals[s, 2] ** 2
        if abs(math.sqrt(l2) - 1.0) > 1e-3:
            n_n += 1
            first = min(first, s)
    return n_nf, n_r, n_n, (first if first < n else -1)


# serial=False: compiled without numba's parallel passes it ran slower on one thread
# (a demo frame: 0.47 against 0.33 ms; hullsplat.jit)
@kernel(parallel=True, fastmath=_FM, serial=False)
def surfels_grid(
    depth,
    mask,
    normals,
    albedo,
    kinv,
    c2w,
    center,
    radius_scale,
    min_cos,
    edge_reach,
    contours,
    offsets,
    code,
    pos,
    nrm,
    rad,
    alb,
    axes,
):
    """One surfel per valid pixel, row-major order, world space; then, if ``contours``, one
    contour surfel (:func:`_contour_surfel`) per contour pixel, row-major.

    Parameters
    ----------
    depth : (H, W) float32; mask : (H, W) bool
    normals : (H, W, 3) float32
        Unit camera-space normals.
    albedo : (H, W, 3) float32
    kinv : (3, 3) float64
    c2w : (3, 3) float64
        Camera-to-world rotation ``R^T``; ``center`` (3,) float64 the camera centre.
    radius_scale, min_cos, edge_reach : float; contours : bool
        See ``SurfelConfig``.
    offsets : (H + 1,) int64
        From :func:`row_offsets`; N = offsets[-1] valid pixels.
    code : (H, W) int8
        Scratch: written at the valid pixels (contours only), ``4 (dv + 1) + (du + 1) + 1``
        for a contour pixel of outward direction (du, dv) (:func:`_outward`), else 0.
    pos, nrm, alb : (C, 3), rad : (C,), axes : (C, 2, 3), all float32, C >= N + M (2 N holds
        any M), written: position, normal, albedo, major semi-axis and semi-axis vectors
        (both scaled by ``radius_scale``) of the N pixels' ellipses (:func:`_pixel_ellipse`)
        and, in rows N .. N + M - 1, of the M contour surfels; rows beyond are not touched.

    Returns
    -------
    n_bad_normal, n_bad_albedo : int
        Valid pixels whose normal is not finite and of unit length (within 1e-3), and whose
        albedo is not finite (their surfels are written all the same).
    n_contour : int
        M.
    """
    h, w = depth.shape
    k00, k01, k02 = np.float32(kinv[0, 0]), np.float32(kinv[0, 1]), np.float32(kinv[0, 2])
    k11, k12 = np.float32(kinv[1, 1]), np.float32(kinv[1, 2])
    reach = np.float32(edge_reach)
    mc = np.float32(min_cos)
    rs = np.float32(radius_scale)
    c2w = c2w.astype(np.float32)  # float32 arithmetic throughout: outputs are float32
    center = center.astype(np.float32)
    n = offsets[h]
    c_off = np.zeros(h + 1, np.int64)
    n_bad_n = 0
    n_bad_a = 0
    for i in prange(h):
        s = offsets[i]
        fi = np.float32(i)
        nc = 0
        for j in range(w):
            if not mask[i, j]:
                continue
            l2 = normals[i, j, 0] ** 2 + normals[i, j, 1] ** 2 + normals[i, j, 2] ** 2
            if not (abs(l2 - 1.0) <= 2e-3):  # |n| within 1e-3 of 1; NaN fails too
                n_bad_n += 1
            if not (
                np.isfinite(albedo[i, j, 0])
                and np.isfinite(albedo[i, j, 1])
                and np.isfinite(albedo[i, j, 2])
            ):
                n_bad_a += 1
            z = depth[i, j]
            rx = k00 * np.float32(j) + k01 * fi + k02
            ry = k11 * fi + k12
            nx, ny, nz = normals[i, j, 0], normals[i, j, 1], normals[i, j, 2]
            ax, ay, az, bx, by, bz, major, du, dv = _pixel_ellipse(
                depth, mask, i, j, z, rx, ry, nx, ny, nz, k00, k01, k11, mc, reach
            )
            _write_surfel(
                s, z * rx, z * ry, z, nx, ny, nz, ax, ay, az, bx, by, bz, major, rs, c2w,
                center, albedo[i, j, 0], albedo[i, j, 1], albedo[i, j, 2], pos, nrm, rad, alb,
                axes,
            )  # fmt: skip
            s += 1
            if contours:
                out = du != 0 or dv != 0
                code[i, j] = 4 * (dv + 1) + (du + 1) + 1 if out else 0
                nc += out
        c_off[i + 1] = nc
    if not contours:
        return n_bad_n, n_bad_a, 0
    for i in range(h):
        c_off[i + 1] += c_off[i]
    for i in prange(h):
        if c_off[i + 1] == c_off[i]:
            continue
        sc = n + c_off[i]
        fi = np.float32(i)
        for j in range(w):
            if not mask[i, j] or code[i, j] == 0:
                continue
            cd = code[i, j]
            du = (cd - 1) % 4 - 1
            dv = (cd - 1) // 4 - 1
            z = depth[i, j]
            rx = k00 * np.float32(j) + k01 * fi + k02
            ry = k11 * fi + k12
            cx, cy, cz, nx, ny, nz, ax, ay, az, bx, by, bz, major = _contour_surfel(
                depth, mask, i, j, du, dv, z, rx, ry, k00, k01, k11
            )
            _write_surfel(
                sc, cx, cy, cz, nx, ny, nz, ax, ay, az, bx, by, bz, major, rs, c2w, center,
                albedo[i, j, 0], albedo[i, j, 1], albedo[i, j, 2], pos, nrm, rad, alb, axes,
            )  # fmt: skip
            sc += 1
    return n_bad_n, n_bad_a, c_off[h]


@kernel(inline="always")
def _write_surfel(
    s, px, py, pz, nx, ny, nz, ax, ay, az, bx, by, bz, major, rs, c2w, center, ar, ag, ab,
    pos, nrm, rad, alb, axes,
):  # fmt: skip
    """Write row ``s``: camera-space centre, normal and semi-axes moved to the world (axes
    and ``major`` scaled by ``rs``), and the albedo."""
    for c in range(3):
        pos[s, c] = c2w[c, 0] * px + c2w[c, 1] * py + c2w[c, 2] * pz + center[c]
        nrm[s, c] = c2w[c, 0] * nx + c2w[c, 1] * ny + c2w[c, 2] * nz
        axes[s, 0, c] = rs * (c2w[c, 0] * ax + c2w[c, 1] * ay + c2w[c, 2] * az)
        axes[s, 1, c] = rs * (c2w[c, 0] * bx + c2w[c, 1] * by + c2w[c, 2] * bz)
    alb[s, 0] = ar
    alb[s, 1] = ag
    alb[s, 2] = ab
    rad[s] = rs * major
