"""Pixel footprints, shared by the surfel, contour and simplify stages: the ellipse a pixel's
surface patch covers in its tangent plane (:func:`_pixel_ellipse`, its semi-axes from the chords
to the neighbours, bounded at depth edges and boundaries) and the radius of the disc round it
(:func:`_pixel_radius`).
"""

from __future__ import annotations

import math

import numpy as np

from hullsplat.jit import kernel

from ._common import _FM

# A neighbour whose chord is longer than this many times the other side's lies across a depth
# edge (consecutive chords of a smooth surface toward its own silhouette grow by at most
# 1 / (sqrt(2) - 1) = 2.41: a sphere's last two pixels before its limb).
_EDGE_RATIO = 3.0
_EDGE_RATIO2 = _EDGE_RATIO * _EDGE_RATIO
# At a boundary the tangent-plane step outward is bounded by this many chords inward (the step
# grows as 1 / cos without bound toward a silhouette; the surface there does not).
_STEP_BOUND = 2.0
_STEP_BOUND2 = _STEP_BOUND * _STEP_BOUND


@kernel(inline="always", fastmath=_FM)
def _axis_out(m2, cmz, okm, inm, p2, cpz, okp, inp):
    """Which sides of one image axis face outward from a contour pixel: +1 the side after,
    -1 the side before, 0 neither (or both). A side faces outward where its neighbour lies
    in the image and is not valid, or is valid but across a depth edge (its squared chord
    ``m2`` / ``p2`` more than ``_EDGE_RATIO^2`` times the other's) and deeper (chord z
    components: ``cmz = z - z_before``, ``cpz = z_after - z``). The image border is none."""
    if okm and okp:
        if p2 > np.float32(_EDGE_RATIO2) * m2 and cpz > 0:
            return 1
        if m2 > np.float32(_EDGE_RATIO2) * p2 and cmz < 0:
            return -1
        return 0
    return int(inp and not okp) - int(inm and not okm)


@kernel(inline="always", fastmath=_FM)
def _tangent_step(z, rx, ry, nx, ny, nz, e0, e1, lim2):
    """The move of the point where the ray meets the tangent plane as the ray moves by
    ``(e0, e1, 0)`` (one column: ``(k00, 0)``, one row: ``(k01, k11)``):
    ``z (dr - (n . dr) / (n . r) r)``, with ``(n . r)^2`` clamped below at ``lim2``."""
    nr = nx * rx + ny * ry + nz
    if nr * nr < lim2:
        lim = math.sqrt(lim2)
        nr = -lim if nr <= 0 else lim
    c = (nx * e0 + ny * e1) / nr
    return z * (e0 - c * rx), z * (e1 - c * ry), -z * c


@kernel(inline="always", fastmath=_FM)
def _pixel_radius(z, rx, ry, nx, ny, nz, k00, k01, k11, min_cos):
    """Radius of the disc, centred at the pixel's surface point in the tangent plane, that
    covers the pixel's footprint (a parallelogram with edges dP/du, dP/dv): half the
    longer diagonal. ``|cos|`` between normal and ray is clamped below at ``min_cos``."""
    lim2 = min_cos * min_cos * (rx * rx + ry * ry + 1.0)
    ax, ay, az = _tangent_step(z, rx, ry, nx, ny, nz, k00, 0.0, lim2)
    bx, by, bz = _tangent_step(z, rx, ry, nx, ny, nz, k01, k11, lim2)
    d1 = (ax + bx) ** 2 + (ay + by) ** 2 + (az + bz) ** 2
    d2 = (ax - bx) ** 2 + (ay - by) ** 2 + (az - bz) ** 2
    return 0.5 * math.sqrt(max(d1, d2))


@kernel(inline="always", fastmath=_FM)
def _axis_vector(
    cmx, cmy, cmz, okm, cpx, cpy, cpz, okp, z, rx, ry, nx, ny, nz, e0, e1, rn2, mc2, reach
):
    """The ellipse's generating vector along one image axis (float32).

    ``cm``, ``cp``: chords to the neighbour before / after (``okm``, ``okp``: it is valid);
    ``z``, ``r``, ``n``: the pixel's depth, ray and unit normal; ``(e0, e1)``: the ray's
    move along the axis (:func:`_tangent_step`); ``rn2 = |r|^2``; ``mc2 = min_cos^2``;
    ``reach = edge_reach``. The ellipse reaches ``|v| / sqrt(2)`` along the vector ``v``
    (the parallelogram convention of :func:`_pixel_ellipse`).

    - Between two neighbours of one surface: the longer chord, projected onto the tangent
      plane (a chord leaves it by half the angle the normal turns over it).
    - Facing a boundary (one neighbour, or two with the longer chord more than
      ``_EDGE_RATIO`` times the other: across a depth edge): along the tangent-plane step,
      reaching ``edge_reach`` steps (so that the ellipse stops short of the next pixel's ray
      in the depth camera's view), the step bounded by ``_STEP_BOUND`` inner chords.
    - No neighbour on either side: ``max(sqrt(2) edge_reach, 1)`` tangent-plane steps,
      ``|cos|`` clamped below at ``min_cos``.

    Returns the vector and the squared chords (0 where there is no neighbour).
    """
    m2 = cmx * cmx + cmy * cmy + cmz * cmz
    p2 = cpx * cpx + cpy * cpy + cpz * cpz
    if okm and okp:
        hi = max(m2, p2)
        lo = min(m2, p2)
        if hi <= np.float32(_EDGE_RATIO2) * lo:
            first = m2 >= p2
            cx = cmx if first else cpx
            cy = cmy if first else cpy
            cz = cmz if first else cpz
            cn = cx * nx + cy * ny + cz * nz
            return cx - cn * nx, cy - cn * ny, cz - cn * nz, m2, p2
        c2 = lo
    elif okm:
        c2 = m2
    elif okp:
        c2 = p2
    else:
        sx, sy, sz = _tangent_step(z, rx, ry, nx, ny, nz, e0, e1, mc2 * rn2)
        f = max(np.float32(1.41421356) * reach, np.float32(1.0))
        return f * sx, f * sy, f * sz, m2, p2
    sx, sy, sz = _tangent_step(z, rx, ry, nx, ny, nz, e0, e1, np.float32(1e-12) * rn2)
    s2 = sx * sx + sy * sy + sz * sz
    f = np.float32(1.41421356) * reach
    if s2 > np.float32(_STEP_BOUND2) * c2:
        f *= math.sqrt(np.float32(_STEP_BOUND2) * c2 / s2)
    return f * sx, f * sy, f * sz, m2, p2


@kernel(inline="always", fastmath=_FM)
def _pixel_ellipse(depth, mask, i, j, z, rx, ry, nx, ny, nz, k00, k01, k11, min_cos, reach):
    """The surfel ellipse of pixel (i, j) on its tangent plane, float32 in and out.

    The ellipse through the corners of the parallelogram spanned by ``a`` and ``b`` is
    ``{P + s a + t b : s^2 + t^2 <= 1/2}``; ``a``, ``b`` are the generating vectors of
    :func:`_axis_vector` along the image's columns and rows (for a pixel between neighbours
    of one surface, the chords to them: the ellipse reaches past their midpoints).

    Returns
    -------
    ax, ay, az, bx, by, bz : float
        The semi-axis vectors ``a / sqrt(2)``, ``b / sqrt(2)`` (camera space): the ellipse
        is ``{P + s A + t B : s^2 + t^2 <= 1}``.
    major : float
        Its major semi-axis (metres): the largest singular value of ``[A B]``.
    du, dv : int
        The outward image direction of a contour pixel (:func:`_axis_out` of each axis;
        (0, 0) for none).
    """
    h, w = depth.shape
    zero = np.float32(0.0)
    rn2 = rx * rx + ry * ry + np.float32(1.0)
    mc2 = min_cos * min_cos
    okl = j > 0 and mask[i, j - 1]
    okr = j < w - 1 and mask[i, j + 1]
    oku = i > 0 and mask[i - 1, j]
    okd = i < h - 1 and mask[i + 1, j]
    # chords P - P_left, P_right - P, P - P_up, P_down - P (rays r -+ (k00, 0, 0),
    # r -+ (k01, k11, 0)): with zz the neighbour's depth, e = zz - z
    lx = ly = lz = rx_ = ry_ = rz_ = ux = uy = uz = dx = dy = dz_ = zero
    if okl:
        zz = depth[i, j - 1]
        e = zz - z
        lx, ly, lz = zz * k00 - e * rx, -e * ry, -e
    if okr:
        zz = depth[i, j + 1]
        e = zz - z
        rx_, ry_, rz_ = e * rx + zz * k00, e * ry, e
    if oku:
        zz = depth[i - 1, j]
        e = zz - z
        ux, uy, uz = zz * k01 - e * rx, zz * k11 - e * ry, -e
    if okd:
        zz = depth[i + 1, j]
        e = zz - z
        dx, dy, dz_ = e * rx + zz * k01, e * ry + zz * k11, e
    ax, ay, az, l2, r2 = _axis_vector(
        lx, ly, lz, okl, rx_, ry_, rz_, okr, z, rx, ry, nx, ny, nz, k00, zero, rn2, mc2, reach
    )
    bx, by, bz, u2, d2 = _axis_vector(
        ux, uy, uz, oku, dx, dy, dz_, okd, z, rx, ry, nx, ny, nz, k01, k11, rn2, mc2, reach
    )
    du = _axis_out(l2, lz, okl, j > 0, r2, rz_, okr, j < w - 1)
    dv = _axis_out(u2, uz, oku, i > 0, d2, dz_, okd, i < h - 1)
    h2 = np.float32(0.70710678)
    ax, ay, az, bx, by, bz = h2 * ax, h2 * ay, h2 * az, h2 * bx, h2 * by, h2 * bz
    # largest eigenvalue of the Gram matrix [[A.A, A.B], [A.B, B.B]]
    p = ax * ax + ay * ay + az * az
    q = bx * bx + by * by + bz * bz
    g = ax * bx + ay * by + az * bz
    hd = np.float32(0.5) * (p - q)
    major = math.sqrt(np.float32(0.5) * (p + q) + math.sqrt(hd * hd + g * g))
    return ax, ay, az, bx, by, bz, major, du, dv
