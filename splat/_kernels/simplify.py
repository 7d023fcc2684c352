"""Simplification stage (``splat.simplify``): the statistics of the 2x2 blocks of a depth map
(:func:`simplify_level1`) and of their parents up the quadtree (:func:`simplify_parent`), one
row of ``_NSTAT`` floats per block, and the surfels of the merged blocks
(:func:`simplify_emit`, :func:`compact_segments`, :func:`finite_errors`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from hullsplat.jit import kernel

from ._common import _FM, _any_tangent
from .footprint import _pixel_ellipse, _pixel_radius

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
