"""Contour surfels (used by ``splat.surfels`` and ``splat.simplify``): the pixels on a depth
map's contour and their outward direction (:func:`contour_codes`), and for each a surfel that
reaches from the pixel back toward the surface's limb (:func:`_limb_depth`,
:func:`_contour_surfel`, :func:`contour_grid`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from hullsplat.jit import kernel

from ._common import _FM
from .footprint import _axis_out

_CONTOUR_STEPS = 2.5  # at most this many inner depth steps from a contour pixel to its limb
_CONTOUR_MARGIN = 4.0  # footprints of depth added beyond the limb (at most the depth itself)


@kernel(inline="always", fastmath=_FM)
def _outward(depth, mask, i, j, z, rx, ry, k00, k01, k11):
    """Outward image direction (du, dv) of pixel (i, j) (:func:`_axis_out` of each axis,
    from the chords of :func:`_pixel_ellipse`); (0, 0): not a contour pixel. Float32."""
    h, w = depth.shape
    zero = np.float32(0.0)
    okl = j > 0 and mask[i, j - 1]
    okr = j < w - 1 and mask[i, j + 1]
    oku = i > 0 and mask[i - 1, j]
    okd = i < h - 1 and mask[i + 1, j]
    l2 = r2 = u2 = d2 = lz = rz = uz = dz = zero
    if okl:
        zz = depth[i, j - 1]
        e = zz - z
        l2 = (zz * k00 - e * rx) ** 2 + (e * ry) ** 2 + e * e
        lz = -e
    if okr:
        zz = depth[i, j + 1]
        e = zz - z
        r2 = (e * rx + zz * k00) ** 2 + (e * ry) ** 2 + e * e
        rz = e
    if oku:
        zz = depth[i - 1, j]
        e = zz - z
        u2 = (zz * k01 - e * rx) ** 2 + (zz * k11 - e * ry) ** 2 + e * e
        uz = -e
    if okd:
        zz = depth[i + 1, j]
        e = zz - z
        d2 = (e * rx + zz * k01) ** 2 + (e * ry + zz * k11) ** 2 + e * e
        dz = e
    du = _axis_out(l2, lz, okl, j > 0, r2, rz, okr, j < w - 1)
    dv = _axis_out(u2, uz, oku, i > 0, d2, dz, okd, i < h - 1)
    return du, dv


@kernel(inline="always", fastmath=_FM)
def _limb_depth(depth, mask, z, i1, j1, i2, j2):
    """Depth from a contour pixel (depth ``z``) back to its limb along its ray, extrapolated
    from the pixels one and two steps inward, (i1, j1) and (i2, j2): the lateral position ``x``
    (pixels, 0 at the contour pixel, -1 and -2 inward) as a parabola in the depth ``s`` behind
    the contour pixel; the limb is where ``x`` reaches its vertex (the ray grazes the surface)
    or the next pixel's centre (``x = 1``: that ray missed it), whichever comes first; at most
    ``_CONTOUR_STEPS`` inner depth steps. One step where the second pixel is not valid (a
    plane's edge lies within one step), 0 where the first is not."""
    h, w = depth.shape
    if not (i1 >= 0 and i1 < h and j1 >= 0 and j1 < w and mask[i1, j1]):
        return 0.0
    e1 = depth[i1, j1] - z
    if not (i2 >= 0 and i2 < h and j2 >= 0 and j2 < w and mask[i2, j2]):
        return abs(e1)
    e2 = depth[i2, j2] - z
    det = e1 * e2 * (e2 - e1)
    cap = _CONTOUR_STEPS * abs(e1)
    if abs(det) <= 1e-30:
        return abs(e1)
    b = (2.0 * e1 * e1 - e2 * e2) / det
    c = (e2 - 2.0 * e1) / det
    if b <= 0.0:
        return 0.0  # the surface comes toward the camera at its edge: nothing behind
    disc = b * b + 4.0 * c
    if disc >= 0.0:
        s = 2.0 / (b + math.sqrt(disc))  # the first s > 0 with x(s) = 1
    else:
        s = -b / (2.0 * c)  # c < 0: the vertex, before x reaches 1
    return min(s, cap)


@kernel(inline="always", fastmath=_FM)
def _contour_surfel(depth, mask, i, j, du, dv, z, rx, ry, k00, k01, k11):
    """The contour surfel of a contour pixel with outward direction (du, dv), camera space.

    The depth camera saw the surface up to its silhouette, which lies between this pixel's
    centre and the next one outward; there the surface turns away until its normal is
    perpendicular to the ray (the limb). The contour surfel stands in for that strip: an
    ellipse in the plane through the pixel's ray and along the silhouette (its normal points
    outward, perpendicular to the ray, tilted 1e-3 away from the camera so that the depth
    camera never draws it), from the pixel's point back along the ray to the limb
    (:func:`_limb_depth`, plus up to ``_CONTOUR_MARGIN`` footprints), a footprint wide.

    Returns
    -------
    cx, cy, cz, nx, ny, nz : float — centre and unit normal
    ax, ay, az, bx, by, bz : float — semi-axis vectors (along the ray, along the silhouette)
    major : float — the longer semi-axis
    """
    d_u = _limb_depth(depth, mask, z, i, j - du, i, j - 2 * du) if du != 0 else 0.0
    d_v = _limb_depth(depth, mask, z, i - dv, j, i - 2 * dv, j) if dv != 0 else 0.0
    foot = z * max(k00, k11)
    d = max(d_u, d_v)
    d += min(_CONTOUR_MARGIN * foot, d)
    rn = math.sqrt(rx * rx + ry * ry + 1.0)
    hx, hy, hz = rx / rn, ry / rn, 1.0 / rn
    lx = du * k00 + dv * k01
    ly = dv * k11
    lr = lx * hx + ly * hy
    nx = lx - lr * hx
    ny = ly - lr * hy
    nz = -lr * hz
    il = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
    nx, ny, nz = nx * il + 1e-3 * hx, ny * il + 1e-3 * hy, nz * il + 1e-3 * hz
    il = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
    nx, ny, nz = nx * il, ny * il, nz * il
    hn = hx * nx + hy * ny + hz * nz
    tx, ty, tz = hx - hn * nx, hy - hn * ny, hz - hn * nz
    it = 1.0 / math.sqrt(tx * tx + ty * ty + tz * tz)
    tx, ty, tz = tx * it, ty * it, tz * it
    a_long = 0.5 * d * rn + foot
    sx, sy, sz = ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx
    return (
        z * rx + 0.5 * d * rx,
        z * ry + 0.5 * d * ry,
        z + 0.5 * d,
        nx,
        ny,
        nz,
        a_long * tx,
        a_long * ty,
        a_long * tz,
        foot * sx,
        foot * sy,
        foot * sz,
        a_long,
    )


# serial=False: compiled without numba's parallel passes it ran slower on one thread
# (a demo frame: 0.27 against 0.08 ms; hullsplat.jit)
@kernel(parallel=True, fastmath=_FM, serial=False)
def contour_codes(depth, mask, kinv, code):
    """Mark the contour pixels (:func:`_outward`) of a depth map.

    ``code`` (H, W) int8 is written: ``4 (dv + 1) + (du + 1) + 1`` at contour pixels, 0
    elsewhere. Returns (H + 1,) int64: the start of each row's contour pixels, row-major.
    """
    h, w = depth.shape
    k00, k01, k02 = np.float32(kinv[0, 0]), np.float32(kinv[0, 1]), np.float32(kinv[0, 2])
    k11, k12 = np.float32(kinv[1, 1]), np.float32(kinv[1, 2])
    counts = np.zeros(h + 1, np.int64)
    for i in prange(h):
        c = 0
        fi = np.float32(i)
        for j in range(w):
            code[i, j] = 0
            if not mask[i, j]:
                continue
            rx = k00 * np.float32(j) + k01 * fi + k02
            ry = k11 * fi + k12
            du, dv = _outward(depth, mask, i, j, depth[i, j], rx, ry, k00, k01, k11)
            if du != 0 or dv != 0:
                code[i, j] = 4 * (dv + 1) + (du + 1) + 1
                c += 1
        counts[i + 1] = c
    for i in range(h):
        counts[i + 1] += counts[i]
    return counts


@kernel(parallel=True, fastmath=_FM)
def contour_grid(
    depth, mask, albedo, code, kinv, c2w, center, radius_scale, offsets, pos, nrm, rad, alb, axes
):
    """The contour surfels (:func:`_contour_surfel`) of the pixels ``code`` marks, row-major,
    world space, written from row ``offsets[i]`` of the output arrays (as in
    :func:`surfels_grid`; ``offsets`` from :func:`contour_codes`, shifted by the rows before)."""
    h, w = depth.shape
    k00, k01, k02 = np.float32(kinv[0, 0]), np.float32(kinv[0, 1]), np.float32(kinv[0, 2])
    k11, k12 = np.float32(kinv[1, 1]), np.float32(kinv[1, 2])
    for i in prange(h):
        s = offsets[i]
        fi = np.float32(i)
        for j in range(w):
            cd = code[i, j]
            if cd == 0:
                continue
            du = (cd - 1) % 4 - 1
            dv = (cd - 1) // 4 - 1
            rx = k00 * np.float32(j) + k01 * fi + k02
            ry = k11 * fi + k12
            cx, cy, cz, nx, ny, nz, ax, ay, az, bx, by, bz, major = _contour_surfel(
                depth, mask, i, j, du, dv, depth[i, j], rx, ry, k00, k01, k11
            )
            for c in range(3):
                pos[s, c] = c2w[c, 0] * cx + c2w[c, 1] * cy + c2w[c, 2] * cz + center[c]
                nrm[s, c] = c2w[c, 0] * nx + c2w[c, 1] * ny + c2w[c, 2] * nz
                axes[s, 0, c] = radius_scale * (c2w[c, 0] * ax + c2w[c, 1] * ay + c2w[c, 2] * az)
                axes[s, 1, c] = radius_scale * (c2w[c, 0] * bx + c2w[c, 1] * by + c2w[c, 2] * bz)
                alb[s, c] = albedo[i, j, c]
            rad[s] = radius_scale * major
            s += 1
