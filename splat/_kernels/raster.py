"""Splat rasterisation, first half of the render stage (``splat.render``): the per-surfel
setup (:func:`splat_setup`, one row of ``_NG`` floats per surfel), the binning of surfels into
bands of rows (:func:`bin_rows`) and the rasterisers into the pixel buffers: opaque discs
(:func:`raster_disc`) or blended EWA splats (:func:`raster_ewa`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from hullsplat.jit import kernel

from ._common import _FM, _any_tangent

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


@kernel(fastmath=_FM)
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


@kernel(inline="always", fastmath=_FM)  # inlined by numba: the EWA raster ran 6-16 % slower without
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
