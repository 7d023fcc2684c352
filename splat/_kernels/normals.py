"""Normals stage (``splat.normals``): per-pixel normals of a depth map by one of three methods
(:func:`normals_grid`, ``METHOD_*``; neighbour choice at depth discontinuities by
:func:`_pick`) and the point-symmetric 3x3 mean of the normals (:func:`symmetric_normal_mean`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from hullsplat.jit import kernel

from ._common import _FM

METHOD_HEIGHT = 0  # the paper's (a): height difference of the opposite neighbours
METHOD_ANGLE = 1  # the paper's (b): mean of the two one-sided slope angles
METHOD_CROSS = 2  # cross product of back-projected neighbour differences

# Neighbour choice of one image axis (see _pick).
_NONE, _LEFT, _RIGHT, _BOTH = 0, 1, 2, 3


@kernel(inline="always")
def _pick(z5, zl, okl, zr, okr, thr):
    """Which differences of one axis to use: one-sided, central, or none.

    ``dl = z5 - zl`` and ``dr = zr - z5``. With both neighbours present, a second difference
    ``|dr - dl|`` above ``thr`` marks a depth discontinuity: the smaller one-sided difference
    (the side on the same surface) is used alone.
    """
    dl = z5 - zl
    dr = zr - z5
    if okl and okr:
        if abs(dr - dl) > thr:
            if abs(dl) <= abs(dr):
                return _LEFT, dl, dr
            return _RIGHT, dl, dr
        return _BOTH, dl, dr
    if okl:
        return _LEFT, dl, dr
    if okr:
        return _RIGHT, dl, dr
    return _NONE, dl, dr


@kernel(inline="always")
def _atan_tab(s, tab, half):
    """atan(s) by nearest lookup; the table samples u = s / (1 + |s|) uniformly on [-1, 1]."""
    u = s / (np.float32(1.0) + abs(s))
    return tab[int((u + np.float32(1.0)) * half + np.float32(0.5))]


@kernel(inline="always")
def _psi(mode, dl, dr, a, method, tab, half):
    """Slope angle psi (radians) of one axis: depth change per metre of footprint ``a``."""
    if mode == _NONE:
        return np.float32(0.0)
    if method == METHOD_HEIGHT:
        if mode == _BOTH:
            d = np.float32(0.5) * (dl + dr)
        elif mode == _LEFT:
            d = dl
        else:
            d = dr
        return _atan_tab(d / a, tab, half)
    # METHOD_ANGLE: the normal bisects the two one-sided segments
    if mode == _BOTH:
        return np.float32(0.5) * (_atan_tab(dl / a, tab, half) + _atan_tab(dr / a, tab, half))
    if mode == _LEFT:
        return _atan_tab(dl / a, tab, half)
    return _atan_tab(dr / a, tab, half)


@kernel(parallel=True, fastmath=_FM)
def normals_grid(
    depth, mask, kinv, method, paper_combine, perspective, disc, edge_order, atan_tab, sc_tab, out
):
    """Per-pixel unit normals of a depth map, camera space, facing the camera.

    Parameters
    ----------
    depth : (H, W) float32
        Metres along +z; finite and > 0 inside ``mask``.
    mask : (H, W) bool
    kinv : (3, 3) float64
        Inverse intrinsics.
    method : int
        METHOD_HEIGHT, METHOD_ANGLE or METHOD_CROSS.
    paper_combine : bool
        (height/angle) True: the paper's printed ``N = (cos t, cos p, sin t sin p)``;
        False: the exact normal of the two slopes, ``(cos t sin p, sin t cos p, sin t sin p)``.
    perspective : bool
        (height/angle) add the perspective term ``-(n_x r_x + n_y r_y)`` to n_z (exact for a
        plane seen off-axis); False treats the footprint as an orthographic height field.
    disc : float
        Discontinuity threshold: second differences above ``disc`` footprints select a
        one-sided difference.
    edge_order : int
        1: a one-sided difference is the chord to the neighbour. 2: where the pixel beyond
        that neighbour continues the surface (``|(z1 - z2) - (z - z1)|`` within ``disc``
        footprints and within ``|z - z1|``), the second-order difference
        ``1.5 (z - z1) - 0.5 (z1 - z2)`` (of the back-projected points for ``cross``;
        exact for planes as the chord is).
    atan_tab : (T,) float32
        ``atan(u / (1 - |u|))`` at ``u = -1 + 2 k / (T - 1)``.
    sc_tab : (T, 2) float32
        ``sin, cos`` of ``psi = -pi/2 + pi k / (T - 1)``.
    out : (H, W, 3) float32
        Written: unit normals inside ``mask``, zeros outside.
    """
    h, w = depth.shape
    k00, k01, k02 = kinv[0, 0], kinv[0, 1], kinv[0, 2]
    k11, k12 = kinv[1, 1], kinv[1, 2]
    half = np.float32((atan_tab.shape[0] - 1) / 2.0)
    sc_scale = np.float32((sc_tab.shape[0] - 1) / np.pi)
    hpi = np.float32(np.pi / 2)
    h15 = np.float32(1.5)
    h05 = np.float32(0.5)
    for i in prange(h):
        for j in range(w):
            if not mask[i, j]:
                out[i, j, 0] = 0.0
                out[i, j, 1] = 0.0
                out[i, j, 2] = 0.0
                continue
            z5 = depth[i, j]
            okl = j > 0 and mask[i, j - 1]
            okr = j < w - 1 and mask[i, j + 1]
            oku = i > 0 and mask[i - 1, j]
            okd = i < h - 1 and mask[i + 1, j]
            zl = depth[i, j - 1] if okl else z5
            zr = depth[i, j + 1] if okr else z5
            zu = depth[i - 1, j] if oku else z5
            zd = depth[i + 1, j] if okd else z5
            ax = np.float32(z5 * k00)  # footprint of one pixel step, metres
            ay = np.float32(z5 * k11)
            rx = np.float32(k00 * j + k01 * i + k02)
            ry = np.float32(k11 * i + k12)
            mx, dlx, drx = _pick(z5, zl, okl, zr, okr, disc * ax)
            my, dly, dry = _pick(z5, zu, oku, zd, okd, disc * ay)
            # second-order one-sided differences: the pixel two steps away, where it
            # continues the surface (dl2: the difference one step further out; it may
            # differ from dl by dl at most: the correction 0.5 (dl - dl2) stays a
            # correction, and a step the discontinuity test let pass is not extrapolated)
            o2x = False
            o2y = False
            dl2x = dr2x = dl2y = dr2y = np.float32(0.0)
            if edge_order == 2:
                if mx == _LEFT and j > 1 and mask[i, j - 2]:
                    dl2x = zl - depth[i, j - 2]
                    o2x = abs(dl2x - dlx) <= min(disc * ax, abs(dlx))
                elif mx == _RIGHT and j < w - 2 and mask[i, j + 2]:
                    dr2x = depth[i, j + 2] - zr
                    o2x = abs(dr2x - drx) <= min(disc * ax, abs(drx))
                if my == _LEFT and i > 1 and mask[i - 2, j]:
                    dl2y = zu - depth[i - 2, j]
                    o2y = abs(dl2y - dly) <= min(disc * ay, abs(dly))
                elif my == _RIGHT and i < h - 2 and mask[i + 2, j]:
                    dr2y = depth[i + 2, j] - zd
                    o2y = abs(dr2y - dry) <= min(disc * ay, abs(dry))
            if method == METHOD_CROSS:
                fk00 = np.float32(k00)
                fk01 = np.float32(k01)
                fk11 = np.float32(k11)
                # tangent along +u (columns)
                if mx == _BOTH:
                    tux = zr * (rx + fk00) - zl * (rx - fk00)
                    tuy = (zr - zl) * ry
                    tuz = zr - zl
                elif mx == _LEFT:
                    tux = z5 * rx - zl * (rx - fk00)
                    tuy = (z5 - zl) * ry
                    tuz = z5 - zl
                    if o2x:  # 1.5 (p - p1) - 0.5 (p1 - p2)
                        zl2 = zl - dl2x
                        tux = h15 * tux - h05 * (zl * (rx - fk00) - zl2 * (rx - fk00 - fk00))
                        tuy = h15 * tuy - h05 * dl2x * ry
                        tuz = h15 * tuz - h05 * dl2x
                elif mx == _RIGHT:
                    tux = zr * (rx + fk00) - z5 * rx
                    tuy = (zr - z5) * ry
                    tuz = zr - z5
                    if o2x:
                        zr2 = zr + dr2x
                        tux = h15 * tux - h05 * (zr2 * (rx + fk00 + fk00) - zr * (rx + fk00))
                        tuy = h15 * tuy - h05 * dr2x * ry
                        tuz = h15 * tuz - h05 * dr2x
                else:
                    tux = z5 * fk00
                    tuy = np.float32(0.0)
                    tuz = np.float32(0.0)
                # tangent along +v (rows, downward)
                if my == _BOTH:
                    tvx = zd * (rx + fk01) - zu * (rx - fk01)
                    tvy = zd * (ry + fk11) - zu * (ry - fk11)
                    tvz = zd - zu
                elif my == _LEFT:
                    tvx = z5 * rx - zu * (rx - fk01)
                    tvy = z5 * ry - zu * (ry - fk11)
                    tvz = z5 - zu
                    if o2y:
                        zu2 = zu - dl2y
                        tvx = h15 * tvx - h05 * (zu * (rx - fk01) - zu2 * (rx - fk01 - fk01))
                        tvy = h15 * tvy - h05 * (zu * (ry - fk11) - zu2 * (ry - fk11 - fk11))
                        tvz = h15 * tvz - h05 * dl2y
                elif my == _RIGHT:
                    tvx = zd * (rx + fk01) - z5 * rx
                    tvy = zd * (ry + fk11) - z5 * ry
                    tvz = zd - z5
                    if o2y:
                        zd2 = zd + dr2y
                        tvx = h15 * tvx - h05 * (zd2 * (rx + fk01 + fk01) - zd * (rx + fk01))
                        tvy = h15 * tvy - h05 * (zd2 * (ry + fk11 + fk11) - zd * (ry + fk11))
                        tvz = h15 * tvz - h05 * dr2y
                else:
                    tvx = z5 * fk01
                    tvy = z5 * fk11
                    tvz = np.float32(0.0)
                nx = tvy * tuz - tvz * tuy
                ny = tvz * tux - tvx * tuz
                nz = tvx * tuy - tvy * tux
                if nx * rx + ny * ry + nz > 0:  # face the camera: n . p < 0
                    nx, ny, nz = -nx, -ny, -nz
            else:
                if o2x and mx == _LEFT:
                    dlx = h15 * dlx - h05 * dl2x
                elif o2x:
                    drx = h15 * drx - h05 * dr2x
                if o2y and my == _LEFT:
                    dly = h15 * dly - h05 * dl2y
                elif o2y:
                    dry = h15 * dry - h05 * dr2y
                psx = _psi(mx, dlx, drx, ax, method, atan_tab, half)
                psy = _psi(my, dly, dry, ay, method, atan_tab, half)
                kx = int((psx + hpi) * sc_scale + np.float32(0.5))
                ky = int((psy + hpi) * sc_scale + np.float32(0.5))
                sx, cx = sc_tab[kx, 0], sc_tab[kx, 1]
                sy, cy = sc_tab[ky, 0], sc_tab[ky, 1]
                # paper angles: theta = pi/2 - psx, phi = pi/2 + psy (sign flips for depth
                # along +z, y down): cos theta = sx, sin theta = cx, -cos phi = sy, sin phi = cy
                if paper_combine:
                    nx = sx
                    ny = sy
                else:
                    nx = sx * cy
                    ny = sy * cx
                nz = -cx * cy
                if perspective:
                    nz -= nx * rx + ny * ry
            inv = np.float32(1.0) / math.sqrt(nx * nx + ny * ny + nz * nz)
            out[i, j, 0] = nx * inv
            out[i, j, 1] = ny * inv
            out[i, j, 2] = nz * inv


# The 3x3 normal mean: Gaussian weights of sigma 1 pixel, for the two axial and the two
# diagonal pairs of opposite neighbours.
_W_AXIAL = np.float32(math.exp(-0.5))
_W_DIAGONAL = np.float32(math.exp(-1.0))


@kernel(inline="always", fastmath=_FM)
def _pair_weight(depth, mask, ia, ja, ib, jb, z2, step, wt):
    """``wt`` where both pixels of the pair are inside and on the centre's surface (the
    pair's second difference ``|z_a + z_b - 2 z0|`` at most ``step``; ``z2 = 2 z0``), else 0."""
    if mask[ia, ja] and mask[ib, jb] and abs(depth[ia, ja] + depth[ib, jb] - z2) <= step:
        return wt
    return np.float32(0.0)


@kernel(inline="always", fastmath=_FM)
def _pair_sum(normals, i, j, k, cr, cc, cd, ca, jr, jl, ib, ia):
    """Component ``k`` of the centre's normal plus the weighted normals of its four pairs."""
    return (
        normals[i, j, k]
        + cr * (normals[i, jr, k] + normals[i, jl, k])
        + cc * (normals[ib, j, k] + normals[ia, j, k])
        + cd * (normals[ib, jr, k] + normals[ia, jl, k])
        + ca * (normals[ib, jl, k] + normals[ia, jr, k])
    )


# serial=False: compiled without numba's parallel passes it ran slower on one thread
# (a demo frame: 0.90 against 0.12 ms; hullsplat.jit)
@kernel(parallel=True, fastmath=_FM, serial=False)
def symmetric_normal_mean(normals, depth, mask, step, out):
    """Unit mean of the normals over the 3x3 window's pairs of opposite neighbours.

    Pixel (i, j) adds the two normals of every pair (i + di, j + dj), (i - di, j - dj),
    (di, dj) in {(0, 1), (1, 0), (1, 1), (1, -1)}, whose two pixels are inside ``mask`` and
    on the centre's surface (``|z_a + z_b - 2 z0| <= step``: a depth edge between them and
    the centre fails it, any plane passes), with weight ``exp(-(di^2 + dj^2) / 2)``, to its
    own normal (weight 1), and normalises. A normal field that is linear across the window
    is kept, cut window or not.

    Parameters
    ----------
    normals : (H, W, 3) float32, unit where ``mask``
    depth : (H, W) float32, metres (read inside ``mask`` only)
    mask : (H, W) bool
    step : float32, metres
    out : (H, W, 3) float32, written everywhere: zeros outside ``mask``
    """
    h, w = depth.shape
    zero = np.float32(0.0)
    for i in prange(h):
        for j in range(w):
            if not mask[i, j]:
                out[i, j, 0] = zero
                out[i, j, 1] = zero
                out[i, j, 2] = zero
                continue
            z2 = depth[i, j] + depth[i, j]
            if 0 < i < h - 1 and 0 < j < w - 1:
                cr = _pair_weight(depth, mask, i, j + 1, i, j - 1, z2, step, _W_AXIAL)
                cc = _pair_weight(depth, mask, i + 1, j, i - 1, j, z2, step, _W_AXIAL)
                cd = _pair_weight(depth, mask, i + 1, j + 1, i - 1, j - 1, z2, step, _W_DIAGONAL)
                ca = _pair_weight(depth, mask, i + 1, j - 1, i - 1, j + 1, z2, step, _W_DIAGONAL)
            else:  # the image's border: only the pairs inside it
                rows = 0 < i < h - 1
                cols = 0 < j < w - 1
                cr = cc = cd = ca = zero
                if cols:
                    cr = _pair_weight(depth, mask, i, j + 1, i, j - 1, z2, step, _W_AXIAL)
                if rows:
                    cc = _pair_weight(depth, mask, i + 1, j, i - 1, j, z2, step, _W_AXIAL)
            # (a pair of weight 0 may name the centre itself, at the image's border)
            jr, jl = min(j + 1, w - 1), max(j - 1, 0)
            ib, ia = min(i + 1, h - 1), max(i - 1, 0)
            sx = _pair_sum(normals, i, j, 0, cr, cc, cd, ca, jr, jl, ib, ia)
            sy = _pair_sum(normals, i, j, 1, cr, cc, cd, ca, jr, jl, ib, ia)
            sz = _pair_sum(normals, i, j, 2, cr, cc, cd, ca, jr, jl, ib, ia)
            inv = np.float32(1.0) / math.sqrt(sx * sx + sy * sy + sz * sz)
            out[i, j, 0] = sx * inv
            out[i, j, 1] = sy * inv
            out[i, j, 2] = sz * inv
