"""Shadow geometry for ``lighting.shadows``: the shadow rays of every point toward every light
above its surface (:func:`shadow_rays`), and oriented discs as triangulated regular polygons
(:func:`disc_polygons`) for the ray tracer's scene.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from hullsplat.jit import kernel


@kernel(parallel=True)
def shadow_rays(origins, normals, light_dirs, start):
    """The shadow rays of every point toward every light above its surface.

    Parameters
    ----------
    origins, normals : (N, 3) float32
        Ray origins (world, metres; already pushed off the surface) and unit normals.
    light_dirs : (K, 3) float32
        Unit directions toward the lights.
    start : float32
        Each ray starts this far along its direction from its point (metres).

    Returns
    -------
    rays : (M, 6) float32
        ``[origin + start * direction, direction]`` of each pair with ``n . l > 0`` (the
        dot product summed x, y, z in float32), points in order and, per point, lights in
        order.
    pairs : (M,) int64
        ``i * K + k`` of each ray: its place in a flat (N, K) visibility map.
    """
    n, k = origins.shape[0], light_dirs.shape[0]
    counts = np.zeros(n + 1, np.int64)
    for i in prange(n):
        c = 0
        for j in range(k):
            d = normals[i, 0] * light_dirs[j, 0] + normals[i, 1] * light_dirs[j, 1]
            d = d + normals[i, 2] * light_dirs[j, 2]
            c += d > 0
        counts[i + 1] = c
    for i in range(n):
        counts[i + 1] += counts[i]
    rays = np.empty((counts[n], 6), np.float32)
    pairs = np.empty(counts[n], np.int64)
    for i in prange(n):
        r = counts[i]
        for j in range(k):
            d = normals[i, 0] * light_dirs[j, 0] + normals[i, 1] * light_dirs[j, 1]
            d = d + normals[i, 2] * light_dirs[j, 2]
            if d > 0:
                for q in range(3):
                    rays[r, q] = origins[i, q] + start * light_dirs[j, q]
                    rays[r, 3 + q] = light_dirs[j, q]
                pairs[r] = i * k + j
                r += 1
    return rays, pairs


@kernel(parallel=True)
def disc_polygons(centers, normals, radii, segments, out):
    """Oriented discs as regular polygons of the same area, each cut into ``segments - 2``
    triangles that share its first corner.

    Parameters
    ----------
    centers, normals : (N, 3) float64
        Disc centres (metres) and unit normals.
    radii : (N,) float64
        Disc radii (metres).
    segments : int
        Corners of each polygon (>= 3).
    out : (N * (segments - 2), 3, 3) float32
        Written: the triangles' corners, disc by disc.

    The polygon's first edge direction is ``n x (1, 0, 0)`` (``n x (0, 1, 0)`` where
    ``|n_x| >= 0.9``); its circumradius ``r sqrt(2 pi / (s sin(2 pi / s)))``.
    """
    s = segments
    scale = np.sqrt(2.0 * np.pi / (s * np.sin(2.0 * np.pi / s)))
    cos_a = np.empty(s)
    sin_a = np.empty(s)
    for j in range(s):
        cos_a[j] = np.cos(j * (2.0 * np.pi / s))
        sin_a[j] = np.sin(j * (2.0 * np.pi / s))
    for i in prange(centers.shape[0]):
        nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
        nn = max(np.sqrt(nx * nx + ny * ny + nz * nz), 1e-12)
        nx, ny, nz = nx / nn, ny / nn, nz / nn
        # e1 = n x helper, helper (1, 0, 0) or (0, 1, 0)
        if abs(nx) < 0.9:
            ax, ay, az = 0.0, nz, -ny
        else:
            ax, ay, az = -nz, 0.0, nx
        an = np.sqrt(ax * ax + ay * ay + az * az)
        ax, ay, az = ax / an, ay / an, az / an
        bx = ny * az - nz * ay
        by = nz * ax - nx * az
        bz = nx * ay - ny * ax
        rp = radii[i] * scale
        t0 = i * (s - 2)
        for j in range(s - 2):
            for v in range(3):
                k = 0 if v == 0 else j + v
                c, sn = cos_a[k], sin_a[k]
                out[t0 + j, v, 0] = centers[i, 0] + rp * (c * ax + sn * bx)
                out[t0 + j, v, 1] = centers[i, 1] + rp * (c * ay + sn * by)
                out[t0 + j, v, 2] = centers[i, 2] + rp * (c * az + sn * bz)
