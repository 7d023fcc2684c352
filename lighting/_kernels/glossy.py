"""The glossy residual's octahedral maps: the normalised Phong lobe prefiltered over a set of
texels (:func:`glossy_prefilter`, parallel, and :func:`glossy_prefilter_serial`, used by
``lighting.glossy`` and ``lighting.sampling``), and the bilinear lookup of such a map at a
mirror direction (``_glossy_at``) that :mod:`.shading` adds per point.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from hullsplat.jit import kernel

from ._common import (
    _FM,
    _FTZ_DAZ,
    LADDER_MAX,
    _get_fpcsr,
    _pow_float,
    _pow_ladder,
    _set_fpcsr,
)

# ---------------------------------------------------------------------------------------------
# Octahedral maps (the glossy residual).


@kernel(fastmath=_FM)
def _unit_index(t, n):
    """(i, f) with i = floor(t) in [0, n - 1] and f = t - i, for t in [0, n]; NaN and
    values outside are clamped first, so the index is always in bounds."""
    if not (t >= np.float32(0.0)):
        t = np.float32(0.0)
    if t > np.float32(n):
        t = np.float32(n)
    i = min(np.int64(t), n - 1)
    return i, t - np.float32(i)


@kernel(fastmath=_FM)
def _glossy_at(glossy, tables, nx, ny, nz, mx, my, mz):
    """H(c) G(m + beta(c) n), c = n . m, of a glossy residual at the unit mirror direction m
    (RGB, float32).

    ``glossy`` : (S + 1, S + 1, 3) vertex values of the octahedral map; ``tables`` : (2, M)
    H (row 0) and beta (row 1) over c = n . m = n . v in [-1, 1].
    """
    one = np.float32(1.0)
    half = np.float32(0.5)
    size = glossy.shape[0] - 1
    m_tab = tables.shape[1] - 1
    c = nx * mx + ny * my + nz * mz
    k, fh = _unit_index((c + one) * half * np.float32(m_tab), m_tab)
    h = tables[0, k] * (one - fh) + tables[0, k + 1] * fh
    beta = tables[1, k] * (one - fh) + tables[1, k + 1] * fh
    # The octahedral projection divides by the L1 norm: m + beta n needs no normalising.
    mx = mx + beta * nx
    my = my + beta * ny
    mz = mz + beta * nz
    inv = one / (abs(mx) + abs(my) + abs(mz))
    px = mx * inv
    py = my * inv
    if mz < np.float32(0.0):
        sx = one if px >= np.float32(0.0) else -one
        sy = one if py >= np.float32(0.0) else -one
        qx = (one - abs(py)) * sx
        qy = (one - abs(px)) * sy
        px = qx
        py = qy
    i, fu = _unit_index((px + one) * half * np.float32(size), size)
    j, fv = _unit_index((py + one) * half * np.float32(size), size)
    w00 = (one - fu) * (one - fv)
    w01 = fu * (one - fv)
    w10 = (one - fu) * fv
    w11 = fu * fv
    gr = (
        glossy[j, i, 0] * w00
        + glossy[j, i + 1, 0] * w01
        + glossy[j + 1, i, 0] * w10
        + glossy[j + 1, i + 1, 0] * w11
    )
    gg = (
        glossy[j, i, 1] * w00
        + glossy[j, i + 1, 1] * w01
        + glossy[j + 1, i, 1] * w10
        + glossy[j + 1, i + 1, 1] * w11
    )
    gb = (
        glossy[j, i, 2] * w00
        + glossy[j, i + 1, 2] * w01
        + glossy[j + 1, i, 2] * w10
        + glossy[j + 1, i + 1, 2] * w11
    )
    return h * gr, h * gg, h * gb


@kernel(fastmath=_FM)
def _prefilter_one(x, y, z, tex, n_tex, smin, e_int, e_flt, ladder):
    """sum_t max(0, d . l_t)^n C_t over the texels (rows x, y, z, r, g, b of ``tex``);
    ``ladder``: the integer exponent ``e_int`` by :func:`_pow_ladder`, else ``e_flt``."""
    zero = np.float32(0.0)
    ar = zero
    ag = zero
    ab = zero
    tx, ty, tz, tr, tg, tb = tex[0], tex[1], tex[2], tex[3], tex[4], tex[5]
    for t in range(n_tex):
        s = x * tx[t] + y * ty[t] + z * tz[t]
        p = _pow_ladder(s, smin, e_int) if ladder else _pow_float(s, smin, e_flt)
        p = p if s > smin else zero
        ar += p * tr[t]
        ag += p * tg[t]
        ab += p * tb[t]
    return ar, ag, ab


@kernel(fastmath=_FM)
def _prefilter_range(dirs, tex, ns, out, p0, p1):
    """Rows p0..p1-1 of :func:`glossy_prefilter` (denormals flushed meanwhile)."""
    n_tex = tex.shape[1]
    norm = np.float32((ns + 2.0) / (2.0 * np.pi))
    e_flt = np.float32(ns)
    is_int = ns == np.floor(ns) and ns <= LADDER_MAX
    e_int = np.int64(ns) if is_int else np.int64(0)
    smin = np.float32(2.0 ** (-100.0 / ns))
    csr = _get_fpcsr()
    _set_fpcsr(csr | _FTZ_DAZ)
    for p in range(p0, p1):
        x, y, z = dirs[p, 0], dirs[p, 1], dirs[p, 2]
        ar, ag, ab = _prefilter_one(x, y, z, tex, n_tex, smin, e_int, e_flt, is_int)
        out[p, 0] = norm * ar
        out[p, 1] = norm * ag
        out[p, 2] = norm * ab
    _set_fpcsr(csr)


_PREFILTER_BLOCK = 64


@kernel(parallel=True, fastmath=_FM)
def glossy_prefilter(dirs, tex, ns, out):
    """The normalised Phong lobe applied to a set of texels, at P directions.

    ``out[p] = (ns + 2) / (2 pi) * sum_t max(0, dirs[p] . l_t)^ns C_t``; terms with
    ``max(0, d . l)^ns`` below 2^-100 are dropped (as in :func:`shade_points`). Blocks of
    directions run in parallel; :func:`glossy_prefilter_serial` is the same on one core
    (for small calls, where starting the threads would cost more than the work).

    Parameters
    ----------
    dirs : (P, 3) float32, C-contiguous
        Unit directions where the lobe sum is wanted.
    tex : (6, T) float32, C-contiguous
        Rows 0-2: unit texel directions l_t; rows 3-5: RGB radiance x solid angle C_t.
    ns : float
        Phong exponent, > 0.
    out : (P, 3) float32
        Written with the sums (linear RGB radiance).
    """
    n_dirs = dirs.shape[0]
    n_blocks = (n_dirs + _PREFILTER_BLOCK - 1) // _PREFILTER_BLOCK
    for b in prange(n_blocks):
        p0 = b * _PREFILTER_BLOCK
        _prefilter_range(dirs, tex, ns, out, p0, min(n_dirs, p0 + _PREFILTER_BLOCK))


@kernel(fastmath=_FM)
def glossy_prefilter_serial(dirs, tex, ns, out):
    """:func:`glossy_prefilter` on one core."""
    _prefilter_range(dirs, tex, ns, out, 0, dirs.shape[0])
