"""Voxel grid (mesh, baseline): carving a grid of points, and marching rays through it.

:func:`carve_grid` gives the hull's occupancy (or a smooth field, which
:func:`hull.visual_hull.hull_mesh` contours into a mesh) at the points of a regular grid by
voxel carving; :func:`march_grid` finds the first occupied voxel along each pixel ray of a
view (3-D DDA): the renderer of the carving baseline.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from hullsplat.jit import kernel


@kernel(parallel=True, error_model="numpy")
def carve_grid(
    lo, step, shape, cam_p, masks, mask_off, mask_hw, carve_outside, thr, min_views, soft, out
):
    """Voxel carving: the hull's occupancy (or a smooth field) at grid points.

    Parameters
    ----------
    lo : (3,) float64, world position of grid point (0, 0, 0); step : (3,) float64 spacing
    shape : (3,) int64, grid points along x, y, z
    cam_p : (N, 3, 4) float64 projections; masks : (sum H_i W_i,) float32 0..1 values
    mask_off : (N,) int64; mask_hw : (N, 2) int64
    carve_outside : (N,) bool, True where outside camera i's image carves
    thr : float; min_views : int
    soft : bool
        False: ``out`` is 1 where every camera that sees the point has it inside its
        silhouette (nearest pixel) and at least ``min_views`` do, else 0. True: ``out`` is the
        smallest over those cameras of (bilinear mask value - thr), -0.5 where the point is
        carved for being outside an image or seen by too few: its zero level is the hull's
        surface, with the silhouettes' sub-pixel boundary.
    out : (nx, ny, nz) float32, written
    """
    nx, ny, nz = shape[0], shape[1], shape[2]
    N = cam_p.shape[0]
    for ix in prange(nx):
        X0 = lo[0] + ix * step[0]
        for iy in range(ny):
            X1 = lo[1] + iy * step[1]
            for iz in range(nz):
                X2 = lo[2] + iz * step[2]
                val = 0.5
                cnt = 0
                carved = False
                for i in range(N):
                    P = cam_p[i]
                    hz = P[2, 0] * X0 + P[2, 1] * X1 + P[2, 2] * X2 + P[2, 3]
                    h = mask_hw[i, 0]
                    w = mask_hw[i, 1]
                    inimg = False
                    u = 0.0
                    v = 0.0
                    if hz > 0.0:
                        u = (P[0, 0] * X0 + P[0, 1] * X1 + P[0, 2] * X2 + P[0, 3]) / hz
                        v = (P[1, 0] * X0 + P[1, 1] * X1 + P[1, 2] * X2 + P[1, 3]) / hz
                        inimg = u >= -0.5 and v >= -0.5 and u <= w - 0.5 and v <= h - 0.5
                    if not inimg:
                        if carve_outside[i]:
                            carved = True
                            break
                        continue
                    off = mask_off[i]
                    if soft:
                        uu = min(max(u, 0.0), w - 1.0)
                        vv = min(max(v, 0.0), h - 1.0)
                        j0 = min(int(uu), w - 2) if w > 1 else 0
                        i0 = min(int(vv), h - 2) if h > 1 else 0
                        fx = uu - j0
                        fy = vv - i0
                        j1 = j0 + 1 if w > 1 else 0
                        i1 = i0 + 1 if h > 1 else 0
                        a = masks[off + i0 * w + j0] * (1 - fx) + masks[off + i0 * w + j1] * fx
                        b = masks[off + i1 * w + j0] * (1 - fx) + masks[off + i1 * w + j1] * fx
                        m = a * (1 - fy) + b * fy - thr
                        if m < val:
                            val = m
                        if m >= 0.0:
                            cnt += 1
                    else:
                        jj = min(max(int(np.floor(u + 0.5)), 0), w - 1)
                        ii = min(max(int(np.floor(v + 0.5)), 0), h - 1)
                        if masks[off + ii * w + jj] < thr:
                            carved = True
                            break
                        cnt += 1
                if soft:
                    if carved or cnt < min_views:
                        val = min(val, -0.5)
                    out[ix, iy, iz] = val
                else:
                    out[ix, iy, iz] = 0.0 if (carved or cnt < min_views) else 1.0


@kernel(parallel=True, error_model="numpy")
def march_grid(H, W, origin, dmat, lo, step, occ, depth_out):
    """First occupied voxel along each pixel ray (3-D DDA through the grid's cells).

    Parameters
    ----------
    origin, dmat : the virtual camera's rays ``origin + s * dmat @ (x, y, 1)``
    lo, step : (3,) float64, the cells: cell (i, j, k) spans lo + [i, i + 1) * step
    occ : (nx, ny, nz) float32, occupied where > 0
    depth_out : (H, W) float32, written: depth along the camera's z of the entry into the
        first occupied cell, NaN where none
    """
    nx, ny, nz = occ.shape
    hi0 = lo[0] + nx * step[0]
    hi1 = lo[1] + ny * step[1]
    hi2 = lo[2] + nz * step[2]
    for y in prange(H):
        for x in range(W):
            depth_out[y, x] = np.nan
            d0 = dmat[0, 0] * x + dmat[0, 1] * y + dmat[0, 2]
            d1 = dmat[1, 0] * x + dmat[1, 1] * y + dmat[1, 2]
            d2 = dmat[2, 0] * x + dmat[2, 1] * y + dmat[2, 2]
            t0 = 0.0
            t1 = np.inf
            for ax in range(3):
                o = origin[ax]
                d = d0 if ax == 0 else (d1 if ax == 1 else d2)
                a = lo[ax]
                b = hi0 if ax == 0 else (hi1 if ax == 1 else hi2)
                if d == 0.0:
                    if o < a or o > b:
                        t1 = -1.0
                else:
                    ta = (a - o) / d
                    tb = (b - o) / d
                    if ta > tb:
                        ta, tb = tb, ta
                    t0 = max(t0, ta)
                    t1 = min(t1, tb)
            if not t0 < t1:
                continue
            # cell of the entry point and the DDA increments
            t = t0
            p0 = origin[0] + t * d0
            p1 = origin[1] + t * d1
            p2 = origin[2] + t * d2
            i = min(max(int((p0 - lo[0]) / step[0]), 0), nx - 1)
            j = min(max(int((p1 - lo[1]) / step[1]), 0), ny - 1)
            k = min(max(int((p2 - lo[2]) / step[2]), 0), nz - 1)
            si = 1 if d0 > 0 else -1
            sj = 1 if d1 > 0 else -1
            sk = 1 if d2 > 0 else -1
            tdx = abs(step[0] / d0) if d0 != 0 else np.inf
            tdy = abs(step[1] / d1) if d1 != 0 else np.inf
            tdz = abs(step[2] / d2) if d2 != 0 else np.inf
            nbx = lo[0] + (i + (1 if si > 0 else 0)) * step[0]
            nby = lo[1] + (j + (1 if sj > 0 else 0)) * step[1]
            nbz = lo[2] + (k + (1 if sk > 0 else 0)) * step[2]
            tmx = (nbx - origin[0]) / d0 if d0 != 0 else np.inf
            tmy = (nby - origin[1]) / d1 if d1 != 0 else np.inf
            tmz = (nbz - origin[2]) / d2 if d2 != 0 else np.inf
            while True:
                if occ[i, j, k] > 0.0:
                    depth_out[y, x] = t
                    break
                if tmx <= tmy and tmx <= tmz:
                    t = tmx
                    tmx += tdx
                    i += si
                    if i < 0 or i >= nx:
                        break
                elif tmy <= tmz:
                    t = tmy
                    tmy += tdy
                    j += sj
                    if j < 0 or j >= ny:
                        break
                else:
                    t = tmz
                    tmz += tdz
                    k += sk
                    if k < 0 or k >= nz:
                        break
                if t > t1:
                    break
