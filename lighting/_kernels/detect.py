"""Finding the ball (``lighting.mirrorball``): the images its edges are found on, in a window
and only within a ring around the expected outline (the tone-mapped HDR gray of
:func:`detection_gray_hdr`, the Rec. 709 luminance of ``ring_luminance_f32`` / ``_u8``), and
the Hough votes for circle centres along edge gradients (:func:`hough_centre_votes`).
"""

from __future__ import annotations

import numpy as np

from hullsplat.jit import kernel

# ---------------------------------------------------------------------------------------------
# Finding the ball: the luminance the edges are found on, and centre votes.


@kernel
def _luminance(px):
    """Rec. 709 luminance of a float32 RGB pixel; NaN, Inf and negative values as 0."""
    y = np.float32(0.2126) * px[0] + np.float32(0.7152) * px[1] + np.float32(0.0722) * px[2]
    # NaN fails the comparison: it becomes 0 with the negative values
    return y if (y > 0 and y < np.inf) else np.float32(0.0)


@kernel(nogil=True)
def detection_gray_hdr(frame, y0, x0, scale_stride, cx, cy, r_lo, r_hi, out):
    """The gray image edge finding sees in a linear HDR frame, tone-mapped into [0, 1).

    Rec. 709 luminance ``Y`` (NaN, Inf and negative values as 0), ``x = Y / s`` with ``s``
    the median of the positive ``Y`` over every ``scale_stride``-th row and column of the
    window (1 when there are none), then ``x / (1 + x)``; only within the ring
    ``r_lo <= |p - (cx, cy)| <= r_hi`` (window coordinates; at least those pixels), 0
    elsewhere: a tracker's edge probes read a ring, and the rest of the window need not
    be converted (``r_lo < 0``, ``r_hi = inf``: every pixel).

    Parameters
    ----------
    frame : (H, W, 3) float32, C-contiguous, linear RGB
    y0, x0 : int, the top left corner of the window read
    scale_stride : int >= 1
    cx, cy, r_lo, r_hi : float, the ring, pixels
    out : (h, w) float32, written: the window ``frame[y0:y0 + h, x0:x0 + w]``
    """
    h, w = out.shape
    s = scale_stride
    pos = np.empty(((h + s - 1) // s) * ((w + s - 1) // s), np.float32)
    n_pos = 0
    for i in range(0, h, s):
        src = frame[y0 + i]
        for j in range(0, w, s):
            y = _luminance(src[x0 + j])
            pos[n_pos] = y
            n_pos += y > 0
    scale = max(float(np.median(pos[:n_pos])), 1e-12) if n_pos else 1.0
    inv = np.float32(1.0 / scale)
    out[:] = 0.0
    for i in range(h):
        src = frame[y0 + i]
        dst = out[i]
        dy2 = (i - cy) * (i - cy)
        if dy2 > r_hi * r_hi:
            continue
        # the row's columns in the ring: [cx - outer, cx - inner] and [cx + inner, cx + outer]
        # (one span where the row misses the inner disc), widened by a pixel for rounding
        outer = np.sqrt(r_hi * r_hi - dy2) if r_hi < np.inf else np.inf
        inner = np.sqrt(r_lo * r_lo - dy2) if (r_lo > 0 and dy2 < r_lo * r_lo) else 0.0
        a0 = max(int(np.floor(cx - outer)) - 1, 0) if outer < np.inf else 0
        b1 = min(int(np.ceil(cx + outer)) + 1, w - 1) if outer < np.inf else w - 1
        if inner > 1.0:
            spans = (
                (a0, min(int(np.ceil(cx - inner)) + 1, b1)),
                (max(int(np.floor(cx + inner)) - 1, a0), b1),
            )
        else:
            spans = ((a0, b1), (1, 0))
        for lo, hi in spans:
            for j in range(lo, hi + 1):
                x = _luminance(src[x0 + j]) * inv
                dst[j] = x / (np.float32(1.0) + x)
    return out


@kernel
def _ring_spans(i, w, cx, cy, r_lo, r_hi):
    """The columns of row ``i`` of a ``w``-wide window in the ring ``r_lo <= |p - c| <= r_hi``
    (widened by a pixel for rounding): two spans ``(a0, a1), (b0, b1)`` (inclusive; an empty
    one has ``lo > hi``); ``r_lo < 0, r_hi = inf``: the whole row."""
    dy2 = (i - cy) * (i - cy)
    if dy2 > r_hi * r_hi:
        return 1, 0, 1, 0
    outer = np.sqrt(r_hi * r_hi - dy2) if r_hi < np.inf else np.inf
    inner = np.sqrt(r_lo * r_lo - dy2) if (r_lo > 0 and dy2 < r_lo * r_lo) else 0.0
    a0 = max(int(np.floor(cx - outer)) - 1, 0) if outer < np.inf else 0
    b1 = min(int(np.ceil(cx + outer)) + 1, w - 1) if outer < np.inf else w - 1
    if inner > 1.0:
        return a0, min(int(np.ceil(cx - inner)) + 1, b1), max(int(np.floor(cx + inner)) - 1, a0), b1
    return a0, b1, 1, 0


@kernel(nogil=True)
def ring_luminance_f32(frame, y0, x0, cx, cy, r_lo, r_hi, out):
    """Rec. 709 luminance of a linear float32 RGB frame (NaN, Inf and negative values as 0)
    in the window ``frame[y0:y0 + h, x0:x0 + w]`` (``out`` (h, w) float32, written), only
    within the ring ``r_lo <= |p - (cx, cy)| <= r_hi`` (window coordinates; at least those
    pixels), 0 elsewhere (``r_lo < 0``, ``r_hi = inf``: every pixel)."""
    h, w = out.shape
    out[:] = 0.0
    for i in range(h):
        src = frame[y0 + i]
        dst = out[i]
        a0, a1, b0, b1 = _ring_spans(i, w, cx, cy, r_lo, r_hi)
        for j in range(a0, a1 + 1):
            dst[j] = _luminance(src[x0 + j])
        for j in range(b0, b1 + 1):
            dst[j] = _luminance(src[x0 + j])
    return out


@kernel(nogil=True)
def ring_luminance_u8(frame, lut, y0, x0, cx, cy, r_lo, r_hi, out):
    """:func:`ring_luminance_f32` of an 8-bit sRGB frame, decoded by ``lut`` ((256,) float32,
    the linear value of every code)."""
    h, w = out.shape
    out[:] = 0.0
    cr, cg, cb = np.float32(0.2126), np.float32(0.7152), np.float32(0.0722)
    for i in range(h):
        src = frame[y0 + i]
        dst = out[i]
        a0, a1, b0, b1 = _ring_spans(i, w, cx, cy, r_lo, r_hi)
        for j in range(a0, a1 + 1):
            p = src[x0 + j]
            dst[j] = cr * lut[p[0]] + cg * lut[p[1]] + cb * lut[p[2]]
        for j in range(b0, b1 + 1):
            p = src[x0 + j]
            dst[j] = cr * lut[p[0]] + cg * lut[p[1]] + cb * lut[p[2]]
    return out


@kernel
def hough_centre_votes(ex, ey, ux, uy, rmin, rmax, acc):
    """Votes for circle centres: every edge point casts one vote at each whole-pixel
    distance ``rmin, rmin + 1, ... <= rmax`` along its gradient, both ways (the ball may be
    darker or brighter than what surrounds it), into the nearest pixel of ``acc``.

    Parameters
    ----------
    ex, ey : (n,) float64, the edge points (pixels)
    ux, uy : (n,) float64, their unit gradient directions
    rmin, rmax : float, pixels
    acc : (H, W) float64, added to (votes outside it are dropped)
    """
    H, W = acc.shape
    n_r = int(np.floor(rmax - rmin)) + 1 if rmax >= rmin else 0
    for k in range(ex.shape[0]):
        for sgn in (-1.0, 1.0):
            dx = sgn * ux[k]
            dy = sgn * uy[k]
            for q in range(n_r):
                r = rmin + q
                j = int(np.floor(ex[k] + dx * r + 0.5))
                i = int(np.floor(ey[k] + dy * r + 0.5))
                if 0 <= i < H and 0 <= j < W:
                    acc[i, j] += 1.0
    return acc
