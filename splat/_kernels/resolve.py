"""Resolve and composite, second half of the render stage (``splat.render``): the covered
pixels' attributes from the raster buffers, compact in row-major order (:func:`resolve_disc`,
:func:`resolve_ewa` and their row offsets), and the image: background
(:func:`fill_uncovered`), shaded colours (:func:`scatter_shaded`) and the faded outline
(:func:`fade_outline`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from hullsplat.jit import kernel

from ._common import _FM
from .raster import _G_NX, _G_NY, _G_NZ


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
