"""Numba kernels of the splat package: plain arrays in and out, no dataclasses, no I/O.

Every kernel has a slow, readable numpy twin in ``splat/_reference.py``; the tests compare
them. Conventions: OpenCV camera (x right, y down, z forward), pixel centres at integer
coordinates, depth in metres along +z, ``kinv`` the inverse intrinsic matrix, so the camera
ray of pixel (row i, column j) with z = 1 is ``(kinv00 j + kinv01 i + kinv02, kinv11 i + kinv12, 1)``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from hullsplat.jit import kernel

# Fast-math flags without nnan/ninf, so that NaN tests keep working inside the kernels.
_FM = {"contract", "arcp", "nsz", "afn", "reassoc"}

METHOD_HEIGHT = 0  # the paper's (a): height difference of the opposite neighbours
METHOD_ANGLE = 1  # the paper's (b): mean of the two one-sided slope angles
METHOD_CROSS = 2  # cross product of back-projected neighbour differences

# Neighbour choice of one image axis (see _pick).
_NONE, _LEFT, _RIGHT, _BOTH = 0, 1, 2, 3


# ---------------------------------------------------------------------------------- input checks
@kernel(parallel=True)
def depth_stats(depth, mask):
    """Check the depths inside ``mask``: counts of bad values, and the range of the good ones.

    Parameters
    ----------
    depth : (H, W) float32
    mask : (H, W) bool

    Returns
    -------
    n_nonfinite, n_nonpositive, n_valid : int
    zmin, zmax : float
        Range of the finite, positive depths (inf, -inf when there are none).
    """
    h, w = depth.shape
    stats = np.zeros((h, 3), np.int64)
    lo = np.full(h, np.inf)
    hi = np.full(h, -np.inf)
    for i in prange(h):
        a = 0
        b = 0
        c = 0
        zl = np.inf
        zh = -np.inf
        for j in range(w):
            if mask[i, j]:
                z = depth[i, j]
                if not np.isfinite(z):
                    a += 1
                elif z <= 0:
                    b += 1
                else:
                    c += 1
                    zl = min(zl, z)
                    zh = max(zh, z)
        stats[i, 0] = a
        stats[i, 1] = b
        stats[i, 2] = c
        lo[i] = zl
        hi[i] = zh
    return stats[:, 0].sum(), stats[:, 1].sum(), stats[:, 2].sum(), lo.min(), hi.max()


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


# ----------------------------------------------------------------------------------- low-pass
@kernel(parallel=True)
def masked_median_at(depth, mask, where, radius, out):
    """Median of the in-mask depths of the (2 radius + 1)^2 window, at the pixels of ``where``.

    Even counts take the mean of the two middle values. Pixels of ``where`` outside ``mask``
    are left untouched, so are all pixels not in ``where``.

    Parameters
    ----------
    depth : (H, W) float32
    mask, where : (H, W) bool
    radius : int
    out : (H, W) float32, written in place.
    """
    h, w = depth.shape
    k = 2 * radius + 1
    for i in prange(h):
        buf = np.empty(k * k, np.float32)
        for j in range(w):
            if not (where[i, j] and mask[i, j]):
                continue
            n = 0
            for ii in range(max(i - radius, 0), min(i + radius + 1, h)):
                for jj in range(max(j - radius, 0), min(j + radius + 1, w)):
                    if mask[ii, jj]:
                        # insertion into the sorted prefix buf[:n]
                        v = depth[ii, jj]
                        q = n
                        while q > 0 and buf[q - 1] > v:
                            buf[q] = buf[q - 1]
                            q -= 1
                        buf[q] = v
                        n += 1
            if n % 2 == 1:
                out[i, j] = buf[n // 2]
            else:
                out[i, j] = np.float32(0.5) * (buf[n // 2 - 1] + buf[n // 2])


@kernel(inline="always", fastmath=_FM)
def _pair_term(depth, mask, ip, jp, im, jm, z0, ws, inv_r):
    """The pair's weight and its weighted ``dz+ + dz-``; (0, 0) unless both pixels are inside."""
    if not (mask[ip, jp] and mask[im, jm]):
        return np.float32(0.0), np.float32(0.0)
    dp = depth[ip, jp] - z0
    dm = depth[im, jm] - z0
    wt = ws * np.float32(math.exp(-(dp * dp + dm * dm) * inv_r))
    return wt, wt * (dp + dm)


# serial=False: compiled without numba's parallel passes it ran slower on one thread
# (a demo frame: 5.8 against 1.2 ms; hullsplat.jit)
@kernel(parallel=True, fastmath=_FM, serial=False)
def symmetric_bilateral(depth, mask, radius, sigma_space, sigma_depth, out):
    """Bilateral mean over pairs of opposite neighbours, both inside the mask.

    Pixel (i, j) averages itself (weight 1) with every pair (i + di, j + dj), (i - di,
    j - dj) of the (2 radius + 1)^2 window whose two pixels lie in ``mask``, each pair
    weighted ``exp(-(di^2 + dj^2) / (2 sigma_space^2) - (dz+^2 + dz-^2) / (2 sigma_depth^2))``
    (dz: the two depths less the centre's). The pairs are point-symmetric, so a plane comes
    out unchanged wherever the window is cut by the silhouette. Float32 sums of the depth
    differences (a few millimetres each: their rounding is far below the output's).

    Parameters
    ----------
    depth : (H, W) float32, metres (read inside ``mask`` only)
    mask : (H, W) bool
    radius : int; sigma_space : float, pixels; sigma_depth : float, metres
    out : (H, W) float32, written at the pixels of ``mask`` (the others are left untouched)
    """
    h, w = depth.shape
    inv_r = np.float32(1.0 / (2.0 * sigma_depth * sigma_depth))
    # the spatial weight of offset (di, dj), di >= 0
    ws = np.empty((radius + 1, 2 * radius + 1), np.float32)
    for di in range(radius + 1):
        for dj in range(-radius, radius + 1):
            ws[di, dj + radius] = math.exp(-(di * di + dj * dj) / (2.0 * sigma_space**2))
    for i in prange(h):
        for j in range(w):
            if not mask[i, j]:
                continue
            z0 = depth[i, j]
            num = np.float32(0.0)  # sum of weight * (dz+ + dz-)
            den = np.float32(0.0)  # sum of the pairs' weights
            inside = radius <= i < h - radius and radius <= j < w - radius
            for di in range(0, radius + 1):
                for dj in range(-radius, radius + 1):
                    if di == 0 and dj <= 0:
                        continue  # each pair once
                    ip, jp, im, jm = i + di, j + dj, i - di, j - dj
                    if not inside and (ip >= h or im < 0 or jp < 0 or jp >= w or jm < 0 or jm >= w):
                        continue
                    wt, t = _pair_term(depth, mask, ip, jp, im, jm, z0, ws[di, dj + radius], inv_r)
                    num += t
                    den += wt
            out[i, j] = z0 + num / (np.float32(1.0) + np.float32(2.0) * den)


# ------------------------------------------------------------------------------------ normals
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


# ------------------------------------------------------------------------------------ surfels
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
def _any_tangent(nx, ny, nz):
    """A unit vector perpendicular to the unit vector n: ``e_x x n``, or ``e_y x n`` where n
    is near the x axis."""
    if abs(nx) < 0.9:
        ux, uy, uz = 0.0, -nz, ny
    else:
        ux, uy, uz = nz, 0.0, -nx
    il = 1.0 / math.sqrt(ux * ux + uy * uy + uz * uz)
    return ux * il, uy * il, uz * il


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


@kernel
def _row_offsets(mask):
    h = mask.shape[0]
    counts = np.zeros(h + 1, np.int64)
    for i in prange(h):
        c = 0
        for j in range(mask.shape[1]):
            if mask[i, j]:
                c += 1
        counts[i + 1] = c
    for i in range(h):
        counts[i + 1] += counts[i]
    return counts


@kernel
def row_offsets(mask):
    """(H + 1,) int64 — start of each row's valid pixels in row-major order of ``mask``."""
    return _row_offsets(mask)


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


# ------------------------------------------------------------------------------ contour surfels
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


# --------------------------------------------------------------------------------- simplify
# Block statistics, one row of ``_NSTAT`` floats per block:
_S_OK = 0  # 1 where every pixel of the block is valid
_S_NX, _S_NY, _S_NZ = 1, 2, 3  # unit mean normal (camera space)
_S_PX, _S_PY, _S_PZ = 4, 5, 6  # mean position (camera space)
_S_AR, _S_AG, _S_AB = 7, 8, 9  # mean albedo
_S_ANG = 10  # bound on the angle (degrees) between any pixel normal and the mean normal
_S_PLANE = 11  # bound on the distance of any pixel point from the block's mean plane
_S_EXT = 12  # bound on the distance of any pixel point from the mean position
_S_ALB = 13  # bound on the largest albedo difference from the mean albedo
_S_ERR = 14  # the block's merge error (degrees; inf where the block may not merge)
_NSTAT = 15


@kernel(inline="always", fastmath=_FM)
def _angle_deg(c):
    """acos(c) in degrees, polynomial (Abramowitz & Stegun 4.4.45: |error| <= 6.7e-5 rad,
    0.004 deg), a third of ``math.acos``'s cost; c is clamped to [-1, 1]."""
    x = min(abs(c), 1.0)
    a = math.sqrt(1.0 - x) * (1.5707288 + x * (-0.2121144 + x * (0.0742610 - 0.0187293 * x)))
    if c < 0:
        a = math.pi - a
    return a * (180.0 / math.pi)


@kernel(parallel=True, fastmath=_FM)
def simplify_level1(depth, mask, normals, albedo, kinv, max_plane_px, max_albedo, st):
    """Statistics of the 2x2 blocks (from the pixels). ``st``: (H // 2, W // 2, _NSTAT) float32."""
    hb, wb = st.shape[0], st.shape[1]
    k00, k01, k02 = kinv[0, 0], kinv[0, 1], kinv[0, 2]
    k11, k12 = kinv[1, 1], kinv[1, 2]
    for bi in prange(hb):
        for bj in range(wb):
            ok = True
            for di in range(2):
                for dj in range(2):
                    if not mask[2 * bi + di, 2 * bj + dj]:
                        ok = False
            if not ok:
                st[bi, bj, _S_OK] = 0.0
                st[bi, bj, _S_ERR] = np.inf
                continue
            snx = 0.0
            sny = 0.0
            snz = 0.0
            spx = 0.0
            spy = 0.0
            spz = 0.0
            sar = 0.0
            sag = 0.0
            sab = 0.0
            for di in range(2):
                for dj in range(2):
                    i = 2 * bi + di
                    j = 2 * bj + dj
                    z = depth[i, j]
                    snx += normals[i, j, 0]
                    sny += normals[i, j, 1]
                    snz += normals[i, j, 2]
                    spx += z * (k00 * j + k01 * i + k02)
                    spy += z * (k11 * i + k12)
                    spz += z
                    sar += albedo[i, j, 0]
                    sag += albedo[i, j, 1]
                    sab += albedo[i, j, 2]
            ln = math.sqrt(snx * snx + sny * sny + snz * snz)
            if ln < 1e-12:
                st[bi, bj, _S_OK] = 0.0
                st[bi, bj, _S_ERR] = np.inf
                continue
            mnx, mny, mnz = snx / ln, sny / ln, snz / ln
            mpx, mpy, mpz = 0.25 * spx, 0.25 * spy, 0.25 * spz
            mar, mag, mab = 0.25 * sar, 0.25 * sag, 0.25 * sab
            cmin = 1.0
            plane = 0.0
            ext = 0.0
            adev = 0.0
            for di in range(2):
                for dj in range(2):
                    i = 2 * bi + di
                    j = 2 * bj + dj
                    z = depth[i, j]
                    cmin = min(
                        cmin,
                        normals[i, j, 0] * mnx + normals[i, j, 1] * mny + normals[i, j, 2] * mnz,
                    )
                    qx = z * (k00 * j + k01 * i + k02) - mpx
                    qy = z * (k11 * i + k12) - mpy
                    qz = z - mpz
                    plane = max(plane, abs(qx * mnx + qy * mny + qz * mnz))
                    ext = max(ext, math.sqrt(qx * qx + qy * qy + qz * qz))
                    adev = max(adev, abs(albedo[i, j, 0] - mar))
                    adev = max(adev, abs(albedo[i, j, 1] - mag))
                    adev = max(adev, abs(albedo[i, j, 2] - mab))
            ang = _angle_deg(cmin)
            row = st[bi, bj]
            row[_S_OK] = 1.0
            row[_S_NX], row[_S_NY], row[_S_NZ] = mnx, mny, mnz
            row[_S_PX], row[_S_PY], row[_S_PZ] = mpx, mpy, mpz
            row[_S_AR], row[_S_AG], row[_S_AB] = mar, mag, mab
            row[_S_ANG], row[_S_PLANE], row[_S_EXT], row[_S_ALB] = ang, plane, ext, adev
            foot = mpz * k00  # one pixel's footprint at the block's depth, metres
            if plane <= max_plane_px * foot and adev <= max_albedo:
                row[_S_ERR] = ang
            else:
                row[_S_ERR] = np.inf


@kernel(parallel=True, fastmath=_FM)
def simplify_parent(child, kinv, max_plane_px, max_albedo, st):
    """Statistics of the next level's blocks from their four children's (conservative bounds).

    ``child``: (Hc, Wc, _NSTAT), ``st``: (Hc // 2, Wc // 2, _NSTAT), both float32. The bounds
    follow from the triangle inequality: a pixel's angle to the parent's mean normal is at most
    its angle to the child's mean plus the child mean's angle to the parent's; likewise for the
    plane distance, the extent and the albedo difference. A parent's error is at least each
    child's, so merging is monotone in the threshold.
    """
    hb, wb = st.shape[0], st.shape[1]
    k00 = kinv[0, 0]
    for bi in prange(hb):
        for bj in range(wb):
            ok = True
            snx = 0.0
            sny = 0.0
            snz = 0.0
            for di in range(2):
                for dj in range(2):
                    c = child[2 * bi + di, 2 * bj + dj]
                    if c[_S_OK] == 0.0 or not np.isfinite(c[_S_ERR]):
                        ok = False
                    snx += c[_S_NX]
                    sny += c[_S_NY]
                    snz += c[_S_NZ]
            ln = math.sqrt(snx * snx + sny * sny + snz * snz)
            if not ok or ln < 1e-12:
                st[bi, bj, _S_OK] = 0.0
                st[bi, bj, _S_ERR] = np.inf
                continue
            mnx, mny, mnz = snx / ln, sny / ln, snz / ln
            mpx = 0.0
            mpy = 0.0
            mpz = 0.0
            mar = 0.0
            mag = 0.0
            mab = 0.0
            for di in range(2):
                for dj in range(2):
                    c = child[2 * bi + di, 2 * bj + dj]
                    mpx += 0.25 * c[_S_PX]
                    mpy += 0.25 * c[_S_PY]
                    mpz += 0.25 * c[_S_PZ]
                    mar += 0.25 * c[_S_AR]
                    mag += 0.25 * c[_S_AG]
                    mab += 0.25 * c[_S_AB]
            ang = 0.0
            plane = 0.0
            ext = 0.0
            adev = 0.0
            err = 0.0
            for di in range(2):
                for dj in range(2):
                    c = child[2 * bi + di, 2 * bj + dj]
                    dot = c[_S_NX] * mnx + c[_S_NY] * mny + c[_S_NZ] * mnz
                    ang = max(ang, c[_S_ANG] + _angle_deg(dot))
                    qx = c[_S_PX] - mpx
                    qy = c[_S_PY] - mpy
                    qz = c[_S_PZ] - mpz
                    dq = math.sqrt(qx * qx + qy * qy + qz * qz)
                    dn = math.sqrt(
                        (c[_S_NX] - mnx) ** 2 + (c[_S_NY] - mny) ** 2 + (c[_S_NZ] - mnz) ** 2
                    )
                    plane = max(
                        plane, c[_S_PLANE] + c[_S_EXT] * dn + abs(qx * mnx + qy * mny + qz * mnz)
                    )
                    ext = max(ext, c[_S_EXT] + dq)
                    da = max(abs(c[_S_AR] - mar), max(abs(c[_S_AG] - mag), abs(c[_S_AB] - mab)))
                    adev = max(adev, c[_S_ALB] + da)
                    err = max(err, c[_S_ERR])
            row = st[bi, bj]
            row[_S_OK] = 1.0
            row[_S_NX], row[_S_NY], row[_S_NZ] = mnx, mny, mnz
            row[_S_PX], row[_S_PY], row[_S_PZ] = mpx, mpy, mpz
            row[_S_AR], row[_S_AG], row[_S_AB] = mar, mag, mab
            row[_S_ANG], row[_S_PLANE], row[_S_EXT], row[_S_ALB] = ang, plane, ext, adev
            foot = mpz * k00
            if plane <= max_plane_px * foot and adev <= max_albedo:
                row[_S_ERR] = max(err, ang)
            else:
                row[_S_ERR] = np.inf


@kernel(inline="always")
def _block_merged(lv1, lv2, lv3, level, bi, bj, tau):
    if level == 1:
        return lv1[bi, bj, _S_ERR] <= tau
    if level == 2:
        return lv2[bi, bj, _S_ERR] <= tau
    return lv3[bi, bj, _S_ERR] <= tau


@kernel(inline="always")
def _visit_top(mask, lv1, lv2, lv3, levels, ti, tj, tau, emit, h, w, stack):
    """Walk the quadtree of top block (ti, tj): each surfel it yields goes into ``emit``
    ((K, 3) int64) as (level, block row, block column); returns how many. ``stack``:
    (4 levels + 4, 3) int64 room for the walk's (level, bi, bj)."""
    n = 0
    stack[0, 0] = levels
    stack[0, 1] = ti
    stack[0, 2] = tj
    sp = 1
    while sp > 0:
        sp -= 1
        lv = stack[sp, 0]
        bi = stack[sp, 1]
        bj = stack[sp, 2]
        if lv == 0:
            if bi < h and bj < w and mask[bi, bj]:
                emit[n, 0] = 0
                emit[n, 1] = bi
                emit[n, 2] = bj
                n += 1
            continue
        bs = 1 << lv
        if (
            (bi + 1) * bs <= h
            and (bj + 1) * bs <= w
            and _block_merged(lv1, lv2, lv3, lv, bi, bj, tau)
        ):
            emit[n, 0] = lv
            emit[n, 1] = bi
            emit[n, 2] = bj
            n += 1
            continue
        if bi * bs >= h or bj * bs >= w:
            continue
        for q in range(4):
            stack[sp, 0] = lv - 1
            stack[sp, 1] = 2 * bi + (q >> 1)
            stack[sp, 2] = 2 * bj + (q & 1)
            sp += 1
    return n


@kernel
def compact_segments(starts, counts, pos, nrm, rad, alb, axes, lvl, extra):
    """Gather the rows ``starts[k] .. starts[k] + counts[k] - 1`` of the six arrays, in order.

    Returns new (M, 3), (M, 3), (M,), (M, 3), (M, 2, 3), (M,) arrays, M = counts.sum() +
    ``extra``: the last ``extra`` rows are left for the caller to fill.
    """
    m = counts.sum() + extra
    p2 = np.empty((m, 3), np.float32)
    n2 = np.empty((m, 3), np.float32)
    r2 = np.empty(m, np.float32)
    a2 = np.empty((m, 3), np.float32)
    x2 = np.empty((m, 2, 3), np.float32)
    l2 = np.empty(m, np.int8)
    q = 0
    for k in range(starts.shape[0]):
        for e in range(starts[k], starts[k] + counts[k]):
            for c in range(3):
                p2[q, c] = pos[e, c]
                n2[q, c] = nrm[e, c]
                a2[q, c] = alb[e, c]
                x2[q, 0, c] = axes[e, 0, c]
                x2[q, 1, c] = axes[e, 1, c]
            r2[q] = rad[e]
            l2[q] = lvl[e]
            q += 1
    return p2, n2, r2, a2, x2, l2


@kernel
def finite_errors(lv1, lv2, lv3, levels):
    """(M,) float32 — the finite merge errors of the blocks of levels 1..``levels``."""
    total = lv1.shape[0] * lv1.shape[1]
    if levels >= 2:
        total += lv2.shape[0] * lv2.shape[1]
    if levels >= 3:
        total += lv3.shape[0] * lv3.shape[1]
    out = np.empty(total, np.float32)
    q = 0
    for lv in range(1, levels + 1):
        st = lv1 if lv == 1 else (lv2 if lv == 2 else lv3)
        for bi in range(st.shape[0]):
            for bj in range(st.shape[1]):
                e = st[bi, bj, _S_ERR]
                if np.isfinite(e):
                    out[q] = e
                    q += 1
    return out[:q]


@kernel(parallel=True, fastmath=_FM)
def simplify_emit(
    depth,
    mask,
    normals,
    albedo,
    lv1,
    lv2,
    lv3,
    levels,
    tau,
    kinv,
    c2w,
    center,
    radius_scale,
    min_cos,
    edge_reach,
    offsets,
    pos,
    nrm,
    rad,
    alb,
    axes,
    lvl,
):
    """Write the simplified surfels (world space), top-block rows in parallel.

    A pixel (level 0) becomes the ellipse of :func:`_pixel_ellipse`, as in
    :func:`surfels_grid`. A merged block becomes one circular surfel (``axes``: two orthogonal
    tangents as long as the radius) at its mean position with its mean normal and albedo,
    radius = (extent bound) + (the covering radius of one pixel at the block's centre), so it
    covers every pixel's own surfel. ``lvl`` (N,) int8 gets the block level (0 = pixel).

    Row ``ti`` of top blocks writes from ``offsets[ti]``, the number of valid pixels above it
    (an upper bound of the surfels before it), so one traversal suffices; the returned
    ``(n_top_rows,)`` int64 counts say how many each row wrote (:func:`compact_segments`
    gathers them).
    """
    h, w = depth.shape
    size = 1 << levels
    th = (h + size - 1) // size
    tw = (w + size - 1) // size
    k00, k01, k02 = kinv[0, 0], kinv[0, 1], kinv[0, 2]
    k11, k12 = kinv[1, 1], kinv[1, 2]
    f00, f01, f02 = np.float32(k00), np.float32(k01), np.float32(k02)
    f11, f12 = np.float32(k11), np.float32(k12)
    reach = np.float32(edge_reach)
    mc = np.float32(min_cos)
    counts = np.zeros(th, np.int64)
    for ti in prange(th):
        buf = np.empty((size * size, 3), np.int64)
        stack = np.empty((4 * levels + 4, 3), np.int64)
        s = offsets[ti]
        # the columns of this row of top blocks that hold a valid pixel: the walk of a top
        # block without one would visit each of its pixels for nothing
        col_any = np.zeros(tw * size, np.uint8)
        for i in range(ti * size, min((ti + 1) * size, h)):
            for j in range(w):  # no branch: vectorised
                col_any[j] |= mask[i, j]
        for tj in range(tw):
            any_valid = False
            for j in range(tj * size, (tj + 1) * size):
                any_valid |= col_any[j] != 0
            if not any_valid:
                continue
            m = _visit_top(mask, lv1, lv2, lv3, levels, ti, tj, tau, buf, h, w, stack)
            for e in range(m):
                lv = buf[e, 0]
                bi = buf[e, 1]
                bj = buf[e, 2]
                if lv == 0:
                    z = depth[bi, bj]
                    frx = f00 * np.float32(bj) + f01 * np.float32(bi) + f02
                    fry = f11 * np.float32(bi) + f12
                    px, py, pz = z * frx, z * fry, z
                    nx, ny, nz = normals[bi, bj, 0], normals[bi, bj, 1], normals[bi, bj, 2]
                    ar, ag, ab = albedo[bi, bj, 0], albedo[bi, bj, 1], albedo[bi, bj, 2]
                    ax, ay, az, bx, by, bz, r, du, dv = _pixel_ellipse(
                        depth, mask, bi, bj, z, frx, fry, nx, ny, nz, f00, f01, f11, mc, reach
                    )
                else:
                    if lv == 1:
                        row = lv1[bi, bj]
                    elif lv == 2:
                        row = lv2[bi, bj]
                    else:
                        row = lv3[bi, bj]
                    px, py, pz = row[_S_PX], row[_S_PY], row[_S_PZ]
                    nx, ny, nz = row[_S_NX], row[_S_NY], row[_S_NZ]
                    ar, ag, ab = row[_S_AR], row[_S_AG], row[_S_AB]
                    bs = 1 << lv
                    ci = bi * bs + 0.5 * (bs - 1)
                    cj = bj * bs + 0.5 * (bs - 1)
                    rx = k00 * cj + k01 * ci + k02
                    ry = k11 * ci + k12
                    r = row[_S_EXT] + _pixel_radius(pz, rx, ry, nx, ny, nz, k00, k01, k11, min_cos)
                    ax, ay, az = _any_tangent(nx, ny, nz)
                    bx, by, bz = ny * az - nz * ay, nz * ax - nx * az, nx * ay - ny * ax
                    ax, ay, az, bx, by, bz = r * ax, r * ay, r * az, r * bx, r * by, r * bz
                for c in range(3):
                    pos[s, c] = c2w[c, 0] * px + c2w[c, 1] * py + c2w[c, 2] * pz + center[c]
                    nrm[s, c] = c2w[c, 0] * nx + c2w[c, 1] * ny + c2w[c, 2] * nz
                    axes[s, 0, c] = radius_scale * (
                        c2w[c, 0] * ax + c2w[c, 1] * ay + c2w[c, 2] * az
                    )
                    axes[s, 1, c] = radius_scale * (
                        c2w[c, 0] * bx + c2w[c, 1] * by + c2w[c, 2] * bz
                    )
                alb[s, 0] = ar
                alb[s, 1] = ag
                alb[s, 2] = ab
                rad[s] = radius_scale * r
                lvl[s] = lv
                s += 1
        counts[ti] = s - offsets[ti]
    return counts


# ----------------------------------------------------------------------------------- renderer
# Per-surfel setup, one row of _NG floats per surfel (camera space):
_G_PX, _G_PY, _G_PZ = 0, 1, 2
_G_NX, _G_NY, _G_NZ = 3, 4, 5
_G_NP = 6  # n . p
_G_UC, _G_VC = 7, 8  # projected centre (pixels)
_G_TOL = 9  # blending depth tolerance (metres)
_G_R = 10  # major support semi-axis (metres)
_G_AX, _G_AY, _G_AZ = 11, 12, 13  # dual axis A* of the support ellipse (1 / metres)
_G_BX, _G_BY, _G_BZ = 14, 15, 16  # dual axis B* (1 / metres)
_G_PA, _G_PB = 17, 18  # p . A*, p . B*
_G_W = 19  # blending weight scale: 1 / the support ellipse's area (1 / metres^2)
_NG = 20
# Surfels whose plane passes the camera closer than this many times their distance (seen
# within 0.11 deg of edge-on, as a contour surfel from its own camera) are dropped.
_EDGE_ON = 2e-3


@kernel(parallel=True, fastmath=_FM)
def splat_setup(
    positions,
    normals,
    radii,
    axes,
    R,
    t,
    K,
    width,
    height,
    near,
    cull_back,
    support,
    prefilter,
    tol,
    geom,
    box,
):
    """Transform surfels into the camera and find each one's pixel bounding box.

    Parameters
    ----------
    positions, normals : (N, 3) float32 (world); radii : (N,) float32 (metres)
    axes : (N, 2, 3) float32 (world), or of length 0
        Elliptical surfels ``{p + s a + t b : s^2 + t^2 <= 1}`` (``a``, ``b`` tangent to the
        surfel); length 0: circular discs of radius ``radii``.
    R : (3, 3) float64, t : (3,) float64 — world to camera; K : (3, 3) float64
    width, height : int
    near : float — surfels whose disc reaches closer than ``near`` are dropped
    cull_back : bool — drop surfels facing away; otherwise flip their normal. Surfels seen
        (nearly) edge-on (``_EDGE_ON``) are dropped either way.
    support : float — the splat's radius is ``support * radius``
    prefilter : float — screen-space low-pass radius in pixels (0: none)
    tol : float — blending depth tolerance, in support radii
    geom : (N, _NG) float32, written
    box : (N, 4) int32, written: i0, i1, j0, j1 inclusive; i0 > i1 for a dropped surfel
    """
    n = positions.shape[0]
    elliptic = axes.shape[0] == n and n > 0
    fx, s01, cx = K[0, 0], K[0, 1], K[0, 2]
    fy, cy = K[1, 1], K[1, 2]
    for s in prange(n):
        box[s, 0] = 1
        box[s, 1] = 0
        box[s, 2] = 1
        box[s, 3] = 0
        wx, wy, wz = positions[s, 0], positions[s, 1], positions[s, 2]
        mx, my, mz = normals[s, 0], normals[s, 1], normals[s, 2]
        x = R[0, 0] * wx + R[0, 1] * wy + R[0, 2] * wz + t[0]
        y = R[1, 0] * wx + R[1, 1] * wy + R[1, 2] * wz + t[1]
        z = R[2, 0] * wx + R[2, 1] * wy + R[2, 2] * wz + t[2]
        nx = R[0, 0] * mx + R[0, 1] * my + R[0, 2] * mz
        ny = R[1, 0] * mx + R[1, 1] * my + R[1, 2] * mz
        nz = R[2, 0] * mx + R[2, 1] * my + R[2, 2] * mz
        npd = nx * x + ny * y + nz * z
        if abs(npd) <= _EDGE_ON * math.sqrt(x * x + y * y + z * z):
            continue  # seen edge-on (a contour surfel in its own camera): covers nothing
        if npd >= 0:
            if cull_back:
                continue
            nx, ny, nz, npd = -nx, -ny, -nz, -npd
        r = support * radii[s]
        if elliptic:
            ex, ey, ez = axes[s, 0, 0], axes[s, 0, 1], axes[s, 0, 2]
            ux = support * (R[0, 0] * ex + R[0, 1] * ey + R[0, 2] * ez)
            uy = support * (R[1, 0] * ex + R[1, 1] * ey + R[1, 2] * ez)
            uz = support * (R[2, 0] * ex + R[2, 1] * ey + R[2, 2] * ez)
            ex, ey, ez = axes[s, 1, 0], axes[s, 1, 1], axes[s, 1, 2]
            vx = support * (R[0, 0] * ex + R[0, 1] * ey + R[0, 2] * ez)
            vy = support * (R[1, 0] * ex + R[1, 1] * ey + R[1, 2] * ez)
            vz = support * (R[2, 0] * ex + R[2, 1] * ey + R[2, 2] * ez)
        else:
            ux, uy, uz = _any_tangent(nx, ny, nz)
            vx = ny * uz - nz * uy
            vy = nz * ux - nx * uz
            vz = nx * uy - ny * ux
            ux, uy, uz, vx, vy, vz = r * ux, r * uy, r * uz, r * vx, r * vy, r * vz
        # the support ellipse is {p + s U + t V : s^2 + t^2 <= 1}; its dual basis in the
        # plane, U* = (V x n) / c and V* = (n x U) / c with c = (U x V) . n, gives s = e . U*
        wx = uy * vz - uz * vy
        wy = uz * vx - ux * vz
        wz = ux * vy - uy * vx
        area = wx * nx + wy * ny + wz * nz
        if area == 0.0:
            continue
        ia = 1.0 / area
        dux = (vy * nz - vz * ny) * ia
        duy = (vz * nx - vx * nz) * ia
        duz = (vx * ny - vy * nx) * ia
        dvx = (ny * uz - nz * uy) * ia
        dvy = (nz * ux - nx * uz) * ia
        dvz = (nx * uy - ny * ux) * ia
        ez = math.sqrt(uz * uz + vz * vz)  # the ellipse's extent in depth
        if z - ez <= near:
            continue
        iz = 1.0 / z
        uc = (fx * x + s01 * y) * iz + cx
        vc = fy * y * iz + cy
        # Exact screen bounding box of the projected ellipse: with M = K [U | V | p] its
        # outline has the dual conic Q* = M diag(1, 1, -1) M^T, and the vertical tangents
        # x = c solve Q*11 - 2 c Q*13 + c^2 Q*33 = 0 (rows: likewise).
        a1x = fx * ux + s01 * uy + cx * uz
        a1y = fy * uy + cy * uz
        a1z = uz
        a2x = fx * vx + s01 * vy + cx * vz
        a2y = fy * vy + cy * vz
        a2z = vz
        a3x = fx * x + s01 * y + cx * z
        a3y = fy * y + cy * z
        a3z = z
        q11 = a1x * a1x + a2x * a2x - a3x * a3x
        q22 = a1y * a1y + a2y * a2y - a3y * a3y
        q13 = a1x * a1z + a2x * a2z - a3x * a3z
        q23 = a1y * a1z + a2y * a2z - a3y * a3z
        q33 = a1z * a1z + a2z * a2z - a3z * a3z  # < 0: the disc lies in front of the camera
        dxx = q13 * q13 - q11 * q33
        dyy = q23 * q23 - q22 * q33
        if q33 >= 0 or dxx < 0 or dyy < 0:
            continue
        sx = math.sqrt(dxx)
        sy = math.sqrt(dyy)
        iq = 1.0 / q33
        ul = (q13 + sx) * iq
        uh = (q13 - sx) * iq
        vl = (q23 + sy) * iq
        vh = (q23 - sy) * iq
        # rounding margin: the reference tests every pixel against every splat
        ul -= 1e-3
        vl -= 1e-3
        uh += 1e-3
        vh += 1e-3
        if prefilter > 0:
            ul = min(ul, uc - prefilter)
            uh = max(uh, uc + prefilter)
            vl = min(vl, vc - prefilter)
            vh = max(vh, vc + prefilter)
        # clamp before converting: far-off boxes must not overflow int32
        i0 = int(math.ceil(max(vl, -1.0)))
        i1 = int(math.floor(min(vh, height)))
        j0 = int(math.ceil(max(ul, -1.0)))
        j1 = int(math.floor(min(uh, width)))
        i0 = max(i0, 0)
        j0 = max(j0, 0)
        i1 = min(i1, height - 1)
        j1 = min(j1, width - 1)
        if i0 > i1 or j0 > j1:
            continue
        g = geom[s]
        g[_G_PX], g[_G_PY], g[_G_PZ] = x, y, z
        g[_G_NX], g[_G_NY], g[_G_NZ] = nx, ny, nz
        g[_G_NP] = npd
        g[_G_UC], g[_G_VC] = uc, vc
        g[_G_TOL] = tol * r
        g[_G_R] = r
        g[_G_AX], g[_G_AY], g[_G_AZ] = dux, duy, duz
        g[_G_BX], g[_G_BY], g[_G_BZ] = dvx, dvy, dvz
        g[_G_PA] = dux * x + duy * y + duz * z
        g[_G_PB] = dvx * x + dvy * y + dvz * z
        g[_G_W] = abs(ia)
        box[s, 0], box[s, 1], box[s, 2], box[s, 3] = i0, i1, j0, j1


@kernel
def bin_rows(box, band_rows, n_bands):
    """Bucket surfels by the bands of ``band_rows`` image rows their boxes touch.

    Returns
    -------
    offsets : (n_bands + 1,) int64; items : (M,) int32 — surfel indices of band b are
    ``items[offsets[b]:offsets[b + 1]]``, in increasing order.
    """
    n = box.shape[0]
    counts = np.zeros(n_bands + 1, np.int64)
    bands = np.empty((n, 2), np.int32)
    for s in range(n):
        if box[s, 0] <= box[s, 1]:
            b0 = np.uint32(box[s, 0]) // np.uint32(band_rows)
            b1 = np.uint32(box[s, 1]) // np.uint32(band_rows)
            bands[s, 0] = b0
            bands[s, 1] = b1
            counts[b0 + 1] += 1
            if b1 != b0:
                for b in range(b0 + 1, b1 + 1):
                    counts[b + 1] += 1
        else:
            bands[s, 0] = 1
            bands[s, 1] = 0
    for b in range(n_bands):
        counts[b + 1] += counts[b]
    fill = counts[:-1].copy()
    items = np.empty(counts[n_bands], np.int32)
    for s in range(n):
        for b in range(bands[s, 0], bands[s, 1] + 1):
            items[fill[b]] = s
            fill[b] += 1
    return counts, items


@kernel(inline="always", fastmath=_FM)
def _plane_hit(g, dx, dy):
    """Ray (dx, dy, 1) against the surfel plane, division-free.

    Returns ``den = n . ray`` (< 0 for a hit from the front, else 0) and ``e2 = rho^2 den^2``,
    ``rho^2 = (e . u / r_a)^2 + (e . v / r_b)^2`` of the hit's offset ``e`` from the centre
    (1 on the support ellipse's outline). With ``t = n.p / den`` the hit's depth,
    ``den e = n.p ray - den p``, so each term is ``n.p (ray . A) - den (p . A)``.
    """
    den = g[_G_NX] * dx + g[_G_NY] * dy + g[_G_NZ]
    if den > -1e-6:
        return np.float32(0.0), np.float32(np.inf)
    npd = g[_G_NP]
    ea = npd * (g[_G_AX] * dx + g[_G_AY] * dy + g[_G_AZ]) - den * g[_G_PA]
    eb = npd * (g[_G_BX] * dx + g[_G_BY] * dy + g[_G_BZ]) - den * g[_G_PB]
    return den, ea * ea + eb * eb


@kernel(parallel=True, fastmath=_FM)
def raster_disc(geom, box, offsets, items, band_rows, kinv, zbuf, rbuf, tbuf, ids):
    """Flat opaque discs (no blending): per-pixel ray-disc intersection, the front one wins.

    A disc whose hit is nearer than the current one by more than the depth tolerance wins;
    within it (the same surface: on a curved surface a neighbour's tangent plane lies in
    front of the pixel's own), the disc whose centre is nearer the hit (in metres) wins, so
    each pixel shows the surfel it is nearest to, however large its neighbours are. The
    tolerance is the larger of the two discs' (each a multiple of its radius), so the outcome
    does not depend on the order: a large grazing disc reaching in front of small ones is
    within its own tolerance.

    ``zbuf`` (H, W) float32 (set to inf), ``rbuf`` and ``tbuf`` (H, W) float32 (any) and
    ``ids`` (H, W) int32 (set to -1) are written: depth, squared distance to the centre,
    tolerance and index of the winner.
    """
    h, w = zbuf.shape
    n_bands = offsets.shape[0] - 1
    k00, k01, k02 = np.float32(kinv[0, 0]), np.float32(kinv[0, 1]), np.float32(kinv[0, 2])
    k11, k12 = np.float32(kinv[1, 1]), np.float32(kinv[1, 2])
    for b in prange(n_bands):
        r0 = b * band_rows
        r1 = min(r0 + band_rows, h) - 1
        for q in range(offsets[b], offsets[b + 1]):
            s = items[q]
            g = geom[s]
            npd = g[_G_NP]
            tol = g[_G_TOL]
            for i in range(max(box[s, 0], r0), min(box[s, 1], r1) + 1):
                dy = k11 * i + k12
                for j in range(box[s, 2], box[s, 3] + 1):
                    dx = k00 * j + k01 * i + k02
                    den, e2 = _plane_hit(g, dx, dy)
                    # inside the ellipse: rho^2 = e2 / den^2 <= 1 (den < 0 where there is a hit)
                    if e2 <= den * den:
                        iden = np.float32(1.0) / den
                        tt = npd * iden
                        z = zbuf[i, j]
                        # squared distance of the hit from the centre: (n.p ray - den p) / den
                        ex = npd * dx - den * g[_G_PX]
                        ey = npd * dy - den * g[_G_PY]
                        ez = npd - den * g[_G_PZ]
                        rho2 = (ex * ex + ey * ey + ez * ez) * iden * iden
                        if z == np.float32(np.inf):
                            win = True
                        else:
                            t2 = max(tol, tbuf[i, j])
                            win = tt < z - t2 or (tt <= z + t2 and rho2 < rbuf[i, j])
                        if win:
                            zbuf[i, j] = tt
                            rbuf[i, j] = rho2
                            tbuf[i, j] = tol
                            ids[i, j] = s


@kernel(inline="always", fastmath=_FM)
def _ewa_sample(g, dx, dy, i, j, pf2i, cov2):
    """(rho^2, depth, covered) of a pixel for an EWA splat: rho^2 the smaller of the
    object-space one (ray-ellipse hit over the support ellipse) and the screen-space one
    (distance to the projected centre over the prefilter radius), > 1 where neither reaches
    the pixel; ``covered`` where the surfel itself (``rho^2 <= cov2``, the support's part
    that is the surfel) or the prefilter (screen-space ``rho^2 <= 1``) reaches it."""
    den, e2 = _plane_hit(g, dx, dy)
    if den < 0:
        iden = np.float32(1.0) / den
        tt = g[_G_NP] * iden
        ro = e2 * iden * iden
    else:
        tt = g[_G_PZ]
        ro = np.float32(np.inf)
    if pf2i > 0:
        du = j - g[_G_UC]
        dv = i - g[_G_VC]
        rs = (du * du + dv * dv) * pf2i
        cov = rs <= 1.0 or ro <= cov2
        if rs < ro:
            # prefilter-only pixel: depth from the plane, kept within the disc's extent
            r = g[_G_R]
            tt = min(max(tt, g[_G_PZ] - r), g[_G_PZ] + r)
            return rs, tt, cov
        return ro, tt, cov
    return ro, tt, ro <= cov2


@kernel(parallel=True, fastmath=_FM)
def raster_ewa(
    geom, box, offsets, items, band_rows, kinv, prefilter, cov2, wtab, albedo, zbuf, tbuf, acc
):
    """Two passes per band (Botsch et al. 2005): visibility, then blending.

    Pass 1 writes the nearest depth of a splat that covers the pixel (the surfel itself or
    its prefilter, :func:`_ewa_sample`) into ``zbuf``, and that splat's tolerance into
    ``tbuf``; pass 2 adds, at the covered pixels, every splat within the depth tolerance of
    that front (the larger of its own and the front's) with the Gaussian weight
    ``wtab(rho^2)``, ``rho <= 1``. So the support beyond the surfel blends neighbours without
    growing the silhouette.

    Parameters
    ----------
    prefilter : float — screen-space low-pass radius, pixels (0: none)
    cov2 : float — ``1 / support^2``: the surfel's own ellipse in support units
    wtab : (T,) float32 — the weight at ``rho^2 = k / (T - 1)``, linearly interpolated
    albedo : (N, 3) float32 — splat colours
    zbuf : (H, W) float32 — set to inf, written; tbuf : (H, W) float32 — any, written
    acc : (H, W, 8) float32 — set to 0, written: sum w, sum w*albedo (3), sum w*normal (3),
        sum w*depth
    """
    h, w = zbuf.shape
    n_bands = offsets.shape[0] - 1
    k00, k01, k02 = np.float32(kinv[0, 0]), np.float32(kinv[0, 1]), np.float32(kinv[0, 2])
    k11, k12 = np.float32(kinv[1, 1]), np.float32(kinv[1, 2])
    pf2i = np.float32(1.0 / (prefilter * prefilter)) if prefilter > 0 else np.float32(0.0)
    c2 = np.float32(cov2)
    tscale = np.float32(wtab.shape[0] - 1)
    inf = np.float32(np.inf)
    for b in prange(n_bands):
        r0 = b * band_rows
        r1 = min(r0 + band_rows, h) - 1
        for q in range(offsets[b], offsets[b + 1]):
            s = items[q]
            g = geom[s]
            for i in range(max(box[s, 0], r0), min(box[s, 1], r1) + 1):
                dy = k11 * i + k12
                for j in range(box[s, 2], box[s, 3] + 1):
                    dx = k00 * j + k01 * i + k02
                    rho2, tt, cov = _ewa_sample(g, dx, dy, i, j, pf2i, c2)
                    if cov and tt < zbuf[i, j]:
                        zbuf[i, j] = tt
                        tbuf[i, j] = g[_G_TOL]
        for q in range(offsets[b], offsets[b + 1]):
            s = items[q]
            g = geom[s]
            a0, a1, a2 = albedo[s, 0], albedo[s, 1], albedo[s, 2]
            nx, ny, nz = g[_G_NX], g[_G_NY], g[_G_NZ]
            tol = g[_G_TOL]
            wsc = g[_G_W]
            for i in range(max(box[s, 0], r0), min(box[s, 1], r1) + 1):
                dy = k11 * i + k12
                for j in range(box[s, 2], box[s, 3] + 1):
                    z = zbuf[i, j]
                    if z == inf:
                        continue
                    dx = k00 * j + k01 * i + k02
                    rho2, tt, cov = _ewa_sample(g, dx, dy, i, j, pf2i, c2)
                    if rho2 <= 1.0 and tt <= z + max(tol, tbuf[i, j]):
                        x = rho2 * tscale
                        k = min(int(x), wtab.shape[0] - 2)
                        f = x - k
                        wt = (wtab[k] + f * (wtab[k + 1] - wtab[k])) * wsc
                        a = acc[i, j]
                        a[0] += wt
                        a[1] += wt * a0
                        a[2] += wt * a1
                        a[3] += wt * a2
                        a[4] += wt * nx
                        a[5] += wt * ny
                        a[6] += wt * nz
                        a[7] += wt * tt


@kernel
def row_offsets_ids(ids):
    """(H + 1,) int64 — start of each row's pixels with ``ids >= 0``, row-major."""
    h, w = ids.shape
    counts = np.zeros(h + 1, np.int64)
    for i in range(h):
        c = 0
        for j in range(w):
            if ids[i, j] >= 0:
                c += 1
        counts[i + 1] = counts[i] + c
    return counts


@kernel(parallel=True, fastmath=_FM)
def resolve_disc(ids, zbuf, geom, albedo, kinv, offsets, g_n, g_v, g_a, g_d, g_i):
    """The front disc's attributes at the covered pixels, compact, in row-major order:
    normals ``g_n``, view directions ``g_v`` (unit, toward the camera), albedo ``g_a`` (all
    (M, 3) float32), depth ``g_d`` (M,) float32 and pixel indices ``g_i`` (M,) int64.
    ``offsets`` from :func:`row_offsets_ids`. The shaded colours go into the image later
    (:func:`scatter_shaded`); whole-view maps are made from these arrays on request
    (:class:`splat.render.RenderResult`).
    """
    h, w = ids.shape
    k00, k01, k02 = np.float32(kinv[0, 0]), np.float32(kinv[0, 1]), np.float32(kinv[0, 2])
    k11, k12 = np.float32(kinv[1, 1]), np.float32(kinv[1, 2])
    for i in prange(h):
        m = offsets[i]
        if offsets[i + 1] == m:
            continue  # nothing covers this row
        dy = k11 * i + k12
        for j in range(w):
            s = ids[i, j]
            if s < 0:
                continue
            g_d[m] = zbuf[i, j]
            dx = k00 * j + k01 * i + k02
            il = np.float32(1.0) / math.sqrt(dx * dx + dy * dy + np.float32(1.0))
            a0, a1, a2 = albedo[s, 0], albedo[s, 1], albedo[s, 2]
            n0, n1, n2 = geom[s, _G_NX], geom[s, _G_NY], geom[s, _G_NZ]
            g_a[m, 0] = a0
            g_a[m, 1] = a1
            g_a[m, 2] = a2
            g_n[m, 0] = n0
            g_n[m, 1] = n1
            g_n[m, 2] = n2
            g_v[m, 0] = -dx * il
            g_v[m, 1] = -dy * il
            g_v[m, 2] = -il
            g_i[m] = i * w + j
            m += 1


@kernel(parallel=True, fastmath=_FM)
def row_offsets_acc(acc):
    """(H + 1,) int64 — start of each row's pixels with a positive weight sum, row-major."""
    h, w = acc.shape[0], acc.shape[1]
    counts = np.zeros(h + 1, np.int64)
    for i in prange(h):
        c = 0
        for j in range(w):
            if acc[i, j, 0] > 0.0:
                c += 1
        counts[i + 1] = c
    for i in range(h):
        counts[i + 1] += counts[i]
    return counts


@kernel(parallel=True)
def resolve_ewa(acc, kinv, offsets, g_n, g_v, g_a, g_d, g_i):
    """Normalise the blended sums (see :func:`resolve_disc` for the compact outputs).

    Strict IEEE arithmetic (no fastmath): with approximate reciprocals and square roots
    the result depended on how LLVM vectorised the row, which differs between the
    parallel and the serial (one-thread, :mod:`hullsplat.jit`) compilation by about 1e-6.
    """
    h, w = acc.shape[0], acc.shape[1]
    k00, k01, k02 = kinv[0, 0], kinv[0, 1], kinv[0, 2]
    k11, k12 = kinv[1, 1], kinv[1, 2]
    for i in prange(h):
        m = offsets[i]
        if offsets[i + 1] == m:
            continue  # nothing covers this row
        for j in range(w):
            a = acc[i, j]
            if not a[0] > 0.0:
                continue
            iw = 1.0 / a[0]
            nx, ny, nz = a[4], a[5], a[6]
            ln = math.sqrt(nx * nx + ny * ny + nz * nz)
            if ln > 0:
                nx, ny, nz = nx / ln, ny / ln, nz / ln
            else:
                nx, ny, nz = 0.0, 0.0, -1.0
            dx = k00 * j + k01 * i + k02
            dy = k11 * i + k12
            il = 1.0 / math.sqrt(dx * dx + dy * dy + 1.0)
            g_d[m] = a[7] * iw
            for c in range(3):
                g_a[m, c] = a[1 + c] * iw
            g_n[m, 0] = nx
            g_n[m, 1] = ny
            g_n[m, 2] = nz
            g_v[m, 0] = -dx * il
            g_v[m, 1] = -dy * il
            g_v[m, 2] = -il
            g_i[m] = i * w + j
            m += 1


@kernel
def fill_uncovered(image, background):
    """Give every pixel of ``image`` (H, W, 3) the ``background`` before the shaded colours
    of the covered ones are scattered in (:func:`scatter_shaded`)."""
    b0, b1, b2 = background[0], background[1], background[2]
    img = image.reshape(-1, 3)
    for p in range(img.shape[0]):
        img[p, 0] = b0
        img[p, 1] = b1
        img[p, 2] = b2


@kernel
def fade_outline(image, inside, alpha, y0, x0, background):
    """``image[y0 + i, x0 + j] = bg + max(alpha, 0) (image - bg)`` at the pixels of the box
    where ``inside`` holds and ``alpha < 1`` (in place; the others stay as they are).

    image : (H, W, 3) float32; inside : (h, w) bool; alpha : (h, w) float32, the box's
    coverage; y0, x0 : int, its corner in ``image``; background : (3,) float32
    """
    h, w = inside.shape
    zero = np.float32(0.0)
    for i in range(h):
        for j in range(w):
            a = alpha[i, j]
            if inside[i, j] and a < 1.0:
                a = max(a, zero)
                for c in range(3):
                    b = background[c]
                    image[y0 + i, x0 + j, c] = b + a * (image[y0 + i, x0 + j, c] - b)


@kernel(parallel=True)
def scatter_shaded(shaded, g_i, image):
    """Write ``shaded`` (M, 3) into ``image`` (H, W, 3) at the row-major pixel indices ``g_i``."""
    w = image.shape[1]
    for m in prange(g_i.shape[0]):
        p = g_i[m]
        i = p // w
        j = p - i * w
        for c in range(3):
            image[i, j, c] = shaded[m, c]
