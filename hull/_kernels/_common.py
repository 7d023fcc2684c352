"""Small kernels and constants that several stages of :mod:`hull._kernels` share.

The float32 threshold of a mask (:func:`_f32_threshold`), the bounding box of a silhouette
(:func:`mask_bbox` and its row helper :func:`_grow_box`), used by the mask preparation
(:mod:`.masks`) and the contour tracing (:mod:`.contours`); the bilinear colour read
(:func:`_bilinear_rgb`) and the ray-angle penalty (:func:`_ray_penalty`) that the texture
blending (:mod:`.texture`) and the photo-consistency carving (:mod:`.photo`) both use.
"""

from __future__ import annotations

import numpy as np

from hullsplat.jit import kernel

_INF = np.inf


@kernel(error_model="numpy")
def _f32_threshold(thr):
    """The float32 ``t`` with ``v >= t`` exactly when ``v >= thr``, for every float32 ``v``
    (so the tests on float32 masks need no conversion to float64)."""
    t = np.float32(thr)
    if t < thr:
        t = np.nextafter(t, np.float32(np.inf))
    return t


@kernel(error_model="numpy", nogil=True)
def _grow_box(row, t, i, i0, i1, j0, j1):
    """The box (i0, i1, j0, j1) grown by row ``i``'s values ``>= t`` (the row has at least
    one; rows come in ascending order)."""
    lo = 0
    while not row[lo] >= t:  # NaN fails the test too
        lo += 1
    hi = row.shape[0] - 1
    while not row[hi] >= t:
        hi -= 1
    return min(i0, i), i, min(j0, lo), max(j1, hi)


@kernel(error_model="numpy", nogil=True)
def mask_bbox(mask, thr):
    """Inclusive bounding box (i0, i1, j0, j1) of ``mask >= thr``; i0 > i1 when empty."""
    H, W = mask.shape
    t = _f32_threshold(thr)
    i0, i1, j0, j1 = H, np.int64(-1), W, np.int64(-1)  # typed: one compile of _grow_box
    for i in range(H):
        row = mask[i]
        cnt = np.int32(0)
        for j in range(W):  # a plain count: vectorised
            cnt += np.int32(row[j] >= t)
        if cnt == 0:
            continue
        i0, i1, j0, j1 = _grow_box(row, t, i, i0, i1, j0, j1)
    return i0, i1, j0, j1


@kernel(error_model="numpy", inline="always")
def _bilinear_rgb(img, off, h, w, u, v, out):
    """Bilinear sample of image rows ``img[off : off + h * w]`` (clamped at the border)."""
    uu = min(max(u, 0.0), w - 1.0)
    vv = min(max(v, 0.0), h - 1.0)
    j0 = min(int(uu), w - 2) if w > 1 else 0
    i0 = min(int(vv), h - 2) if h > 1 else 0
    fx = uu - j0
    fy = vv - i0
    j1 = j0 + 1 if w > 1 else 0
    i1 = i0 + 1 if h > 1 else 0
    for c in range(3):
        a = img[off + i0 * w + j0, c] * (1 - fx) + img[off + i0 * w + j1, c] * fx
        b = img[off + i1 * w + j0, c] * (1 - fx) + img[off + i1 * w + j1, c] * fx
        out[c] = a * (1 - fy) + b * fy


@kernel(error_model="numpy", inline="always")
def _ray_penalty(cam_c, i, X0, X1, X2, rx, ry, rz, rn):
    """1 - cos of the angle between camera i's ray to X and the virtual ray (rx, ry, rz) of
    length rn: the unstructured-lumigraph penalty, clamped at 0."""
    cx = X0 - cam_c[i, 0]
    cy = X1 - cam_c[i, 1]
    cz = X2 - cam_c[i, 2]
    cn = np.sqrt(cx * cx + cy * cy + cz * cz)
    return max(1.0 - (cx * rx + cy * ry + cz * rz) / (cn * rn), 0.0)
