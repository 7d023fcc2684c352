"""sRGB encoding: linear values to 8-bit codes (:func:`srgb8_encode`) and display values.

Both kernels read tables of :data:`SRGB_TABLE_STEPS` buckets of [0, 1], made once by
:mod:`hull.dataset`; :func:`srgb_display` interpolates the encoding linearly for display.
"""

from __future__ import annotations

import numpy as np

from hullsplat.jit import kernel

SRGB_TABLE_STEPS = 65536  # buckets of [0, 1] in the sRGB encoding tables


@kernel(nogil=True, error_model="numpy")
def srgb8_encode(x, start_code, thresholds, out):
    """Linear values -> 8-bit sRGB codes, exactly as the formula rounds them.

    Parameters
    ----------
    x : (n,) float32, linear values (any; clipped to [0, 1], NaN gives 0)
    start_code : (SRGB_TABLE_STEPS,) uint8, the code of ``k / SRGB_TABLE_STEPS``
    thresholds : (257,) float32, ``thresholds[c]`` the smallest value whose code is c
        (c = 1..255), with ``-inf`` and ``+inf`` at both ends
    out : (n,) uint8, written

    A value's bucket gives the code at the bucket's start; the thresholds inside the bucket
    (at most one: the encoding's slope is at most 12.92) move it up.
    """
    steps = np.float32(SRGB_TABLE_STEPS)
    for i in range(x.shape[0]):
        v = x[i]
        if not v > np.float32(0.0):  # NaN too
            out[i] = 0
        elif v >= np.float32(1.0):
            out[i] = 255
        else:
            c = np.int64(start_code[np.int64(v * steps)])
            while v >= thresholds[c + 1]:
                c += 1
            out[i] = c


@kernel(nogil=True, error_model="numpy")
def srgb_display(x, table, out):
    """Linear values -> sRGB-encoded values in [0, 1] by a linearly interpolated table.

    Parameters
    ----------
    x : (n,) float32, linear values (clipped to [0, 1]; NaN stays NaN)
    table : (SRGB_TABLE_STEPS + 1,) float64, the power piece ``1.055 x^(1/2.4) - 0.055``
        at ``k / SRGB_TABLE_STEPS`` (the linear piece ``12.92 x`` is computed)
    out : (n,) float64, written
    """
    steps = np.float64(SRGB_TABLE_STEPS)
    for i in range(x.shape[0]):
        v = np.float64(x[i])
        if v != v:
            out[i] = v
            continue
        v = min(max(v, 0.0), 1.0)
        if v <= 0.0031308:
            out[i] = 12.92 * v
            continue
        t = v * steps
        k = min(np.int64(t), SRGB_TABLE_STEPS - 1)
        f = t - k
        out[i] = table[k] + f * (table[k + 1] - table[k])
