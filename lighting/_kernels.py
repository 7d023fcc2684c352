"""Numba kernels of the lighting package (plain arrays in and out).

Every kernel here has a slow numpy twin in ``lighting/_reference.py``; the tests compare them.

Shading layout (:func:`shade_points`): points are processed in chunks of ``_CHUNK``; each
chunk's normals and mirrored view vectors are transposed into small structure-of-arrays
buffers that stay in L1, then the lights are walked four at a time while the innermost loop
runs over the chunk's points (so the compiler vectorises across points and every light's
numbers are broadcast once per chunk). The Phong power ``max(0, r.v)^n`` of an integer
exponent is a branch-free square-and-multiply ladder; other exponents use ``exp2(n log2 x)``
with polynomial ``exp2``/``log2`` that vectorise (the process has no vector math library).
Denormals are flushed to zero inside the kernel (x86 MXCSR, restored per chunk), because a
ladder that squares small numbers would otherwise run into microcode assists.

The optional glossy residual (``lighting.lights.GlossyResidual``) is one bilinear lookup per
point in an octahedral map at the mirrored view vector (bent toward the normal), times the
horizon fraction, both read from tables by ``n . v``; it costs nothing when absent
(``use_glossy`` False).
"""

from __future__ import annotations

import platform

import numpy as np
from llvmlite import ir
from numba import prange, types
from numba.core import cgutils
from numba.extending import intrinsic

from hullsplat.jit import kernel

_CHUNK = 256
# Row padding of the per-chunk buffers (floats): keeps rows from sitting 4 KiB apart.
_PAD = 24
_X86 = platform.machine().lower() in ("x86_64", "amd64", "i386", "i686", "x86")
# FTZ (bit 15) and DAZ (bit 6) of the x86 MXCSR register.
_FTZ_DAZ = np.uint32(0x8040)
# Largest exponent the square-and-multiply ladder handles (8 levels).
LADDER_MAX = 255

# Fast-math flags without nnan/ninf, so NaN in the input propagates instead of being undefined.
_FM = {"contract", "arcp", "nsz", "afn", "reassoc"}


# ---------------------------------------------------------------------------------------------
# Intrinsics: bit casts and the floating-point control register.


@intrinsic
def _f32_bits(typingctx, x):
    if not (isinstance(x, types.Float) and x.bitwidth == 32):
        return None

    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], ir.IntType(32))

    return types.int32(x), codegen


@intrinsic
def _bits_f32(typingctx, x):
    if not isinstance(x, types.Integer):
        return None

    def codegen(context, builder, sig, args):
        v = args[0]
        if x.bitwidth > 32:
            v = builder.trunc(v, ir.IntType(32))
        elif x.bitwidth < 32:
            v = builder.sext(v, ir.IntType(32))
        return builder.bitcast(v, ir.FloatType())

    return types.float32(x), codegen


@intrinsic
def _get_fpcsr(typingctx):
    """The x86 MXCSR (0 elsewhere)."""

    def codegen(context, builder, sig, args):
        i32 = ir.IntType(32)
        ptr = cgutils.alloca_once(builder, i32)
        builder.store(ir.Constant(i32, 0), ptr)
        if _X86:
            fnty = ir.FunctionType(ir.VoidType(), [ptr.type])
            fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.x86.sse.stmxcsr")
            builder.call(fn, [ptr])
        return builder.load(ptr)

    return types.uint32(), codegen


@intrinsic
def _set_fpcsr(typingctx, value):
    """Load the x86 MXCSR (a no-op elsewhere)."""
    if not isinstance(value, types.Integer):
        return None

    def codegen(context, builder, sig, args):
        i32 = ir.IntType(32)
        v = args[0]
        if value.bitwidth > 32:
            v = builder.trunc(v, i32)
        elif value.bitwidth < 32:
            v = builder.zext(v, i32)
        ptr = cgutils.alloca_once(builder, i32)
        builder.store(v, ptr)
        if _X86:
            fnty = ir.FunctionType(ir.VoidType(), [ptr.type])
            fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.x86.sse.ldmxcsr")
            builder.call(fn, [ptr])
        return context.get_dummy_value()

    return types.none(value), codegen


# ---------------------------------------------------------------------------------------------
# Vectorisable scalar maths.


@kernel(inline="always", fastmath=_FM)
def _log2f(x):
    """log2 of a positive, finite float32 (cephes-style polynomial, ~2e-7 relative)."""
    bits = _f32_bits(x)
    expo = np.float32(bits >> 23) - np.float32(127.0)
    m = _bits_f32((bits & 0x007FFFFF) | 0x3F800000)  # mantissa in [1, 2)
    big = m > np.float32(1.41421356)
    m = np.float32(0.5) * m if big else m
    expo = expo + np.float32(1.0) if big else expo
    t = m - np.float32(1.0)
    z = t * t
    y = np.float32(7.0376836292e-2)
    y = y * t - np.float32(1.1514610310e-1)
    y = y * t + np.float32(1.1676998740e-1)
    y = y * t - np.float32(1.2420140846e-1)
    y = y * t + np.float32(1.4249322787e-1)
    y = y * t - np.float32(1.6668057665e-1)
    y = y * t + np.float32(2.0000714765e-1)
    y = y * t - np.float32(2.4999993993e-1)
    y = y * t + np.float32(3.3333331174e-1)
    ln = t + (y * t * z - np.float32(0.5) * z)
    return expo + ln * np.float32(1.4426950408889634)


@kernel(inline="always", fastmath=_FM)
def _exp2f_neg(x):
    """2**x for x <= 0 (float32, ~2e-7 relative); x below -100 is clamped to -100."""
    x = max(x, np.float32(-100.0))
    ni = np.int32(x - np.float32(0.5))  # x <= 0: truncation is rounding to nearest
    f = x - np.float32(ni)  # in [-0.5, 0.5]
    r = f * np.float32(0.6931471805599453)
    p = np.float32(1.9875691500e-4)
    p = p * r + np.float32(1.3981999507e-3)
    p = p * r + np.float32(8.3334519073e-3)
    p = p * r + np.float32(4.1665795894e-2)
    p = p * r + np.float32(1.6666665459e-1)
    p = p * r + np.float32(5.0000001201e-1)
    p = p * r * r + r + np.float32(1.0)
    return p * _bits_f32((ni + 127) << 23)


@kernel(inline="always", fastmath=_FM)
def _pow_ladder(s, smin, e_int):
    """max(0, s)^e for an integer exponent 0 <= e_int <= LADDER_MAX, by repeated squaring
    (eight levels); s is clamped below at ``smin`` (callers zero results with s <= smin)."""
    x = max(s, smin)
    one = np.float32(1.0)
    r = x if (e_int & 1) else one
    x = x * x
    r = r * x if (e_int & 2) else r
    x = x * x
    r = r * x if (e_int & 4) else r
    x = x * x
    r = r * x if (e_int & 8) else r
    x = x * x
    r = r * x if (e_int & 16) else r
    x = x * x
    r = r * x if (e_int & 32) else r
    x = x * x
    r = r * x if (e_int & 64) else r
    x = x * x
    r = r * x if (e_int & 128) else r
    return r


@kernel(inline="always", fastmath=_FM)
def _pow_float(s, smin, e_flt):
    """max(0, s)^e for any exponent e >= 0 as ``exp2(e log2 s)``; s clamped as in
    :func:`_pow_ladder`."""
    return _exp2f_neg(e_flt * _log2f(max(s, smin)))


# ---------------------------------------------------------------------------------------------
# Octahedral maps (the glossy residual).


@kernel(inline="always", fastmath=_FM)
def _unit_index(t, n):
    """(i, f) with i = floor(t) in [0, n - 1] and f = t - i, for t in [0, n]; NaN and
    values outside are clamped first, so the index is always in bounds."""
    if not (t >= np.float32(0.0)):
        t = np.float32(0.0)
    if t > np.float32(n):
        t = np.float32(n)
    i = min(np.int64(t), n - 1)
    return i, t - np.float32(i)


@kernel(inline="always", fastmath=_FM)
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


@kernel(inline="always", fastmath=_FM)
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


@kernel(inline="always", fastmath=_FM)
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


# ---------------------------------------------------------------------------------------------
# Shading.


@kernel(inline="always", fastmath=_FM)
def _lights4(ld, lc, k, m, buf, smin, e_int):
    """Accumulate lights k..k+3 into the chunk's irradiance and specular sums (integer
    exponent ``e_int``)."""
    zero = np.float32(0.0)
    ax, ay, az = ld[k, 0], ld[k, 1], ld[k, 2]
    bx, by, bz = ld[k + 1, 0], ld[k + 1, 1], ld[k + 1, 2]
    cx, cy, cz = ld[k + 2, 0], ld[k + 2, 1], ld[k + 2, 2]
    dx, dy, dz = ld[k + 3, 0], ld[k + 3, 1], ld[k + 3, 2]
    ar, ag, ab = lc[k, 0], lc[k, 1], lc[k, 2]
    br, bg, bb = lc[k + 1, 0], lc[k + 1, 1], lc[k + 1, 2]
    cr, cg, cb = lc[k + 2, 0], lc[k + 2, 1], lc[k + 2, 2]
    dr, dg, db = lc[k + 3, 0], lc[k + 3, 1], lc[k + 3, 2]
    nx, ny, nz, mx, my, mz = buf[0], buf[1], buf[2], buf[3], buf[4], buf[5]
    er, eg, eb, sr, sg, sb = buf[6], buf[7], buf[8], buf[9], buf[10], buf[11]
    for j in range(m):
        px, py, pz = nx[j], ny[j], nz[j]
        qx, qy, qz = mx[j], my[j], mz[j]
        d1 = ax * px + ay * py + az * pz
        d2 = bx * px + by * py + bz * pz
        d3 = cx * px + cy * py + cz * pz
        d4 = dx * px + dy * py + dz * pz
        s1 = ax * qx + ay * qy + az * qz
        s2 = bx * qx + by * qy + bz * qz
        s3 = cx * qx + cy * qy + cz * qz
        s4 = dx * qx + dy * qy + dz * qz
        e1, e2, e3, e4 = max(d1, zero), max(d2, zero), max(d3, zero), max(d4, zero)
        er[j] += e1 * ar + e2 * br + e3 * cr + e4 * dr
        eg[j] += e1 * ag + e2 * bg + e3 * cg + e4 * dg
        eb[j] += e1 * ab + e2 * bb + e3 * cb + e4 * db
        p1 = _pow_ladder(s1, smin, e_int)
        p2 = _pow_ladder(s2, smin, e_int)
        p3 = _pow_ladder(s3, smin, e_int)
        p4 = _pow_ladder(s4, smin, e_int)
        p1 = p1 if (d1 > zero and s1 > smin) else zero
        p2 = p2 if (d2 > zero and s2 > smin) else zero
        p3 = p3 if (d3 > zero and s3 > smin) else zero
        p4 = p4 if (d4 > zero and s4 > smin) else zero
        sr[j] += p1 * ar + p2 * br + p3 * cr + p4 * dr
        sg[j] += p1 * ag + p2 * bg + p3 * cg + p4 * dg
        sb[j] += p1 * ab + p2 * bb + p3 * cb + p4 * db


@kernel(inline="always", fastmath=_FM)
def _light1(ld, lc, k, m, buf, smin, e_flt):
    """Accumulate light k alone, any exponent ``e_flt``."""
    zero = np.float32(0.0)
    ax, ay, az = ld[k, 0], ld[k, 1], ld[k, 2]
    ar, ag, ab = lc[k, 0], lc[k, 1], lc[k, 2]
    nx, ny, nz, mx, my, mz = buf[0], buf[1], buf[2], buf[3], buf[4], buf[5]
    er, eg, eb, sr, sg, sb = buf[6], buf[7], buf[8], buf[9], buf[10], buf[11]
    for j in range(m):
        d1 = ax * nx[j] + ay * ny[j] + az * nz[j]
        s1 = ax * mx[j] + ay * my[j] + az * mz[j]
        e1 = max(d1, zero)
        er[j] += e1 * ar
        eg[j] += e1 * ag
        eb[j] += e1 * ab
        p1 = _pow_float(s1, smin, e_flt)
        p1 = p1 if (d1 > zero and s1 > smin) else zero
        sr[j] += p1 * ar
        sg[j] += p1 * ag
        sb[j] += p1 * ab


def pad_lights(light_dirs, light_colors):
    """Lights padded with zero-colour lights to a multiple of four (C-contiguous float32)."""
    k = light_dirs.shape[0]
    pad = (-k) % 4
    d = np.array(light_dirs, np.float32, order="C")  # a writeable copy
    c = np.array(light_colors, np.float32, order="C")
    if pad:
        extra = np.zeros((pad, 3), np.float32)
        extra[:, 2] = 1.0
        d = np.concatenate([d, extra])
        c = np.concatenate([c, np.zeros((pad, 3), np.float32)])
    return d, c


@kernel(parallel=True, fastmath=_FM)
def shade_points(
    normals,
    view_dirs,
    albedo,
    light_dirs,
    light_colors,
    sh,
    use_sh,
    glossy,
    glossy_tables,
    use_glossy,
    ambient,
    ka,
    kd,
    ks,
    ns,
    out,
):
    """The paper's eq. 3 for N points and K lights, written into ``out``.

    Parameters
    ----------
    normals, view_dirs, albedo : (N, 3) float32, C-contiguous
        Unit normals, unit directions toward the viewer, linear RGB albedo.
    light_dirs, light_colors : (K, 3) float32, C-contiguous
        Unit directions toward the lights; RGB radiance x solid angle. K must be a
        multiple of 4 (pad with zero-colour lights: :func:`pad_lights`).
    sh : (9, 3) float32
        Irradiance SH coefficients (used when ``use_sh``).
    use_sh : bool
    glossy : (S + 1, S + 1, 3) float32
        Octahedral vertex values of the prefiltered glossy residual (used when
        ``use_glossy``; ``ks * H(n . v) * G(r + beta(n . v) n)`` is added, see
        ``GlossyResidual``).
    glossy_tables : (2, M) float32
        The horizon fraction H (row 0) and the bend beta (row 1) over n . v in [-1, 1],
        M >= 2.
    use_glossy : bool
    ambient : (3,) float32
        Ambient radiance I_a.
    ka, kd, ks, ns : float
        Material: ambient, diffuse, specular coefficients and the Phong exponent (>= 0).
    out : (N, 3) float32
        Written with linear RGB radiance.
    """
    n = normals.shape[0]
    n_chunks = (n + _CHUNK - 1) // _CHUNK
    inv_pi = np.float32(1.0 / np.pi)
    kd_pi = np.float32(kd) * inv_pi
    ks_n = np.float32(ks * (ns + 2.0) / (2.0 * np.pi))
    ks_g = np.float32(ks)
    ar = np.float32(ka) * ambient[0]
    ag = np.float32(ka) * ambient[1]
    ab = np.float32(ka) * ambient[2]
    e_flt = np.float32(ns)
    is_int = ns == np.floor(ns) and ns <= LADDER_MAX
    e_int = np.int64(ns) if is_int else np.int64(0)
    # Specular terms with max(0, r.v)^n below 2^-100 are dropped (relative 1e-30).
    if ns > 0:
        smin = np.float32(2.0 ** (-100.0 / ns))
    else:
        smin = np.float32(-2.0)  # x^0 = 1 for every light above the surface
    for c in prange(n_chunks):
        csr = _get_fpcsr()
        _set_fpcsr(csr | _FTZ_DAZ)
        i0 = c * _CHUNK
        m = min(n, i0 + _CHUNK) - i0
        buf = np.empty((12, _CHUNK + _PAD), np.float32)
        for j in range(m):
            i = i0 + j
            a, b, cc = normals[i, 0], normals[i, 1], normals[i, 2]
            vx, vy, vz = view_dirs[i, 0], view_dirs[i, 1], view_dirs[i, 2]
            nv2 = np.float32(2.0) * (a * vx + b * vy + cc * vz)
            buf[0, j] = a
            buf[1, j] = b
            buf[2, j] = cc
            # The mirror of v about n: r_k . v = l_k . (2 (n.v) n - v).
            buf[3, j] = nv2 * a - vx
            buf[4, j] = nv2 * b - vy
            buf[5, j] = nv2 * cc - vz
            for q in range(6, 12):
                buf[q, j] = 0.0
        if is_int:  # the caller pads the lights to a multiple of four (zero colours)
            for k in range(0, light_dirs.shape[0], 4):
                _lights4(light_dirs, light_colors, k, m, buf, smin, e_int)
        else:
            for k in range(light_dirs.shape[0]):
                _light1(light_dirs, light_colors, k, m, buf, smin, e_flt)
        for j in range(m):
            i = i0 + j
            er, eg, eb = buf[6, j], buf[7, j], buf[8, j]
            if use_sh:
                x, y, z = buf[0, j], buf[1, j], buf[2, j]
                y0 = np.float32(0.282095)
                y1 = np.float32(0.488603) * y
                y2 = np.float32(0.488603) * z
                y3 = np.float32(0.488603) * x
                y4 = np.float32(1.092548) * x * y
                y5 = np.float32(1.092548) * y * z
                y6 = np.float32(0.315392) * (np.float32(3.0) * z * z - np.float32(1.0))
                y7 = np.float32(1.092548) * x * z
                y8 = np.float32(0.546274) * (x * x - y * y)
                for ch in range(3):
                    v = (
                        sh[0, ch] * y0
                        + sh[1, ch] * y1
                        + sh[2, ch] * y2
                        + sh[3, ch] * y3
                        + sh[4, ch] * y4
                        + sh[5, ch] * y5
                        + sh[6, ch] * y6
                        + sh[7, ch] * y7
                        + sh[8, ch] * y8
                    )
                    v = max(v, np.float32(0.0))
                    if ch == 0:
                        er += v
                    elif ch == 1:
                        eg += v
                    else:
                        eb += v
            out[i, 0] = albedo[i, 0] * (ar + kd_pi * er) + ks_n * buf[9, j]
            out[i, 1] = albedo[i, 1] * (ag + kd_pi * eg) + ks_n * buf[10, j]
            out[i, 2] = albedo[i, 2] * (ab + kd_pi * eb) + ks_n * buf[11, j]
        if use_glossy:
            _add_glossy(glossy, glossy_tables, ks_g, buf, i0, m, out)
        _set_fpcsr(csr)


@kernel(inline="always", fastmath=_FM)
def _add_glossy(glossy, tables, ks_g, buf, i0, m, out):
    """out[i0 + j] += ks H G(r) for the chunk's points (normals and mirrors in ``buf``)."""
    for j in range(m):
        gr, gg, gb = _glossy_at(
            glossy, tables, buf[0, j], buf[1, j], buf[2, j], buf[3, j], buf[4, j], buf[5, j]
        )
        out[i0 + j, 0] += ks_g * gr
        out[i0 + j, 1] += ks_g * gg
        out[i0 + j, 2] += ks_g * gb


# ---------------------------------------------------------------------------------------------
# Median cut (Debevec 2005) on a summed-area table.


@kernel(inline="always")
def _sat_sum(sat, r0, r1, c0, c1):
    """Sum of the cells [r0, r1) x [c0, c1) from an (H+1, W+1) summed-area table."""
    return sat[r1, c1] - sat[r0, c1] - sat[r1, c0] + sat[r0, c0]


@kernel
def _best_cut(sat, r0, r1, c0, c1, along_rows):
    """The cut index that halves the region's energy (rows or columns); -1 if unsplittable."""
    if along_rows:
        lo, hi = r0, r1
    else:
        lo, hi = c0, c1
    if hi - lo < 2:
        return -1
    total = _sat_sum(sat, r0, r1, c0, c1)
    best = lo + 1
    best_err = np.inf
    for s in range(lo + 1, hi):
        if along_rows:
            left = _sat_sum(sat, r0, s, c0, c1)
        else:
            left = _sat_sum(sat, r0, r1, c0, s)
        err = abs(2.0 * left - total)
        if err < best_err:
            best_err = err
            best = s
    return best


@kernel
def median_cut_regions(energy, k, row_sin, by_extent):
    """Partition a lat-long energy map into ``k`` rectangles by median cuts.

    Parameters
    ----------
    energy : (H, W) float64
        Luminance x solid angle per texel (>= 0).
    k : int
        Number of regions wanted (1 <= k <= H W).
    row_sin : (H,) float64
        sin(theta) of each row's centre (a region's width in radians is scaled by it).
    by_extent : bool
        Split next the region with the largest energy x (angular extent)^2 (what a point
        light's irradiance error grows with); False: the largest energy.

    Returns
    -------
    regions : (k, 4) int64
        Rows [r0, r1) and columns [c0, c1) of every region; fewer rows when a map cannot
        be split further (all regions single texels).

    Each split cuts the region across its longer side (height in radians against width in
    radians times sin(theta) at its middle row) where the energy on both sides is closest
    to equal, as in Debevec's median cut.
    """
    h, w = energy.shape
    sat = np.zeros((h + 1, w + 1))
    for i in range(h):
        run = 0.0
        for j in range(w):
            run += energy[i, j]
            sat[i + 1, j + 1] = sat[i, j + 1] + run
    regions = np.zeros((k, 4), np.int64)
    prio = np.zeros(k)
    regions[0, 0] = 0
    regions[0, 1] = h
    regions[0, 2] = 0
    regions[0, 3] = w
    dtheta = np.pi / h
    dphi = 2 * np.pi / w
    n = 1
    prio[0] = _region_priority(sat, 0, h, 0, w, row_sin, dtheta, dphi, by_extent)
    while n < k:
        best = -1
        best_p = -1.0
        for q in range(n):
            if prio[q] > best_p:
                best_p = prio[q]
                best = q
        if best < 0:
            break
        r0, r1, c0, c1 = regions[best, 0], regions[best, 1], regions[best, 2], regions[best, 3]
        height = (r1 - r0) * dtheta
        width = (c1 - c0) * dphi * row_sin[(r0 + r1 - 1) // 2]
        along_rows = height >= width
        s = _best_cut(sat, r0, r1, c0, c1, along_rows)
        if s < 0:
            along_rows = not along_rows
            s = _best_cut(sat, r0, r1, c0, c1, along_rows)
        if s < 0:
            prio[best] = -1.0  # a single texel
            continue
        if along_rows:
            regions[best, 1] = s
            regions[n, 0] = s
            regions[n, 1] = r1
            regions[n, 2] = c0
            regions[n, 3] = c1
        else:
            regions[best, 3] = s
            regions[n, 0] = r0
            regions[n, 1] = r1
            regions[n, 2] = s
            regions[n, 3] = c1
        for q in (best, n):
            prio[q] = _region_priority(
                sat,
                regions[q, 0],
                regions[q, 1],
                regions[q, 2],
                regions[q, 3],
                row_sin,
                dtheta,
                dphi,
                by_extent,
            )
        n += 1
    return regions[:n]


@kernel
def _region_priority(sat, r0, r1, c0, c1, row_sin, dtheta, dphi, by_extent):
    if r1 - r0 < 2 and c1 - c0 < 2:
        return -1.0
    e = _sat_sum(sat, r0, r1, c0, c1)
    if not by_extent:
        return e
    height = (r1 - r0) * dtheta
    width = (c1 - c0) * dphi * row_sin[(r0 + r1 - 1) // 2]
    return e * (height * height + width * width) + 1e-300


# ---------------------------------------------------------------------------------------------
# Ball frames: per-pixel cell sums (LL / CA sampling straight from the probe image).


@kernel(parallel=True)
def accumulate_cells_u8(frame, pix, start, weight, lut, clip_level):
    """Weighted sums of linear radiance per cell from an 8-bit sRGB frame.

    Parameters
    ----------
    frame : (H, W, 3) uint8
    pix : (P,) int64
        Flat pixel indices (row * W + col), grouped by cell: cell ``c`` holds
        ``pix[start[c]:start[c + 1]]``.
    start : (n_cells + 1,) int64
        Where each cell's pixels begin in ``pix`` (and ``weight``).
    weight : (P,) float32
        Weight of each pixel (its solid angle).
    lut : (256,) float32
        sRGB code -> linear value.
    clip_level : int
        Codes at or above it count as clipped.

    Returns
    -------
    sums : (n_cells, 3) float64
        Each cell's sum runs over its pixels in the order given (a cell's sum does not
        depend on the number of threads).
    n_clipped : int
        Pixels with a clipped channel.
    """
    flat = frame.reshape(-1, 3)
    n_cells = start.shape[0] - 1
    out = np.empty((n_cells, 3))
    clipped = np.zeros(n_cells, np.int64)
    for c in prange(n_cells):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        n = 0
        for p in range(start[c], start[c + 1]):
            q = pix[p]
            wgt = weight[p]
            a, b, d = flat[q, 0], flat[q, 1], flat[q, 2]
            n += (a >= clip_level) | (b >= clip_level) | (d >= clip_level)
            s0 += wgt * lut[a]
            s1 += wgt * lut[b]
            s2 += wgt * lut[d]
        out[c, 0] = s0
        out[c, 1] = s1
        out[c, 2] = s2
        clipped[c] = n
    return out, clipped.sum()


@kernel(parallel=True)
def accumulate_cells_f32(frame, pix, start, weight):
    """As :func:`accumulate_cells_u8` for a linear float32 frame (H, W, 3).

    Returns the sums and the number of pixels with a negative or non-finite channel.
    """
    flat = frame.reshape(-1, 3)
    n_cells = start.shape[0] - 1
    out = np.empty((n_cells, 3))
    bad = np.zeros(n_cells, np.int64)
    for c in prange(n_cells):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        n = 0
        for p in range(start[c], start[c + 1]):
            q = pix[p]
            wgt = weight[p]
            a, b, d = flat[q, 0], flat[q, 1], flat[q, 2]
            # Written so that NaN fails every comparison: a pixel is good only if all hold.
            if not (a >= 0 and b >= 0 and d >= 0 and a < np.inf and b < np.inf and d < np.inf):
                n += 1
            s0 += wgt * a
            s1 += wgt * b
            s2 += wgt * d
        out[c, 0] = s0
        out[c, 1] = s1
        out[c, 2] = s2
        bad[c] = n
    return out, bad.sum()


@kernel(nogil=True)
def accumulate_pixels_u8(frame, pix, cell, weight, n_cells, lut, clip_level):
    """:func:`accumulate_cells_u8` on one thread, the pixels in image order.

    The same sums, bit for bit (each cell's pixels in the same order), in 0.6 - 0.7 times
    the time of :func:`accumulate_cells_u8` on one thread (the frame is read front to
    back); on two threads that one is faster.

    Parameters
    ----------
    frame : (H, W, 3) uint8
    pix : (P,) int64
        Flat pixel indices (row * W + col), in image order (ascending).
    cell : (P,) int32
        The cell of each pixel, in ``0 .. n_cells - 1``.
    weight : (P,) float32
        Weight of each pixel (its solid angle).
    n_cells : int
    lut : (256,) float32
        sRGB code -> linear value.
    clip_level : int
        Codes at or above it count as clipped.

    Returns
    -------
    sums : (n_cells, 3) float64
        Each cell's sum runs over its pixels in the order given; ``weight * value`` is
        taken in float32, the sum in float64.
    n_clipped : int
        Pixels with a clipped channel.
    """
    flat = frame.reshape(-1, 3)
    out = np.zeros((n_cells, 3))
    n = 0
    for p in range(pix.shape[0]):
        q = pix[p]
        c = cell[p]
        wgt = weight[p]
        a, b, d = flat[q, 0], flat[q, 1], flat[q, 2]
        n += (a >= clip_level) | (b >= clip_level) | (d >= clip_level)
        out[c, 0] += wgt * lut[a]
        out[c, 1] += wgt * lut[b]
        out[c, 2] += wgt * lut[d]
    return out, n


@kernel(nogil=True)
def accumulate_pixels_f32(frame, pix, cell, weight, n_cells):
    """As :func:`accumulate_pixels_u8` for a linear float32 frame (H, W, 3).

    Returns the sums and the number of pixels with a negative or non-finite channel.
    """
    flat = frame.reshape(-1, 3)
    out = np.zeros((n_cells, 3))
    n = 0
    for p in range(pix.shape[0]):
        q = pix[p]
        c = cell[p]
        wgt = weight[p]
        a, b, d = flat[q, 0], flat[q, 1], flat[q, 2]
        # Written so that NaN fails every comparison: a pixel is good only if all hold.
        if not (a >= 0 and b >= 0 and d >= 0 and a < np.inf and b < np.inf and d < np.inf):
            n += 1
        out[c, 0] += wgt * a
        out[c, 1] += wgt * b
        out[c, 2] += wgt * d
    return out, n


@kernel(inline="always")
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


@kernel(inline="always")
def _reflect(i, n):
    """Index ``i`` reflected into ``0 .. n - 1`` (OpenCV's BORDER_REFLECT: ``cba|abc|cba``)."""
    while i < 0 or i >= n:
        i = -i - 1 if i < 0 else 2 * n - i - 1
    return i


@kernel
def edge_candidates(gray, cx, cy, r, search, n_rays, x_out, y_out, s_out):
    """Sub-pixel edge candidates along radial probes around a rough circle.

    Probe ``k`` (angle ``2 pi k / n_rays``) samples ``gray`` bilinearly (borders reflected)
    every half pixel at the radii ``r - search .. r + search`` above 1; the radial gradient
    between neighbouring samples is ``|diff|``. Its local maxima (``>=`` the one before,
    ``>`` the one after, zero past the ends) are ranked by value, and the ``n_cand`` largest
    (``x_out.shape[1]``; the earlier sample first among equal values) are placed at the
    vertex of the parabola through the maximum and its two neighbours (moved by at most
    half a step).

    Parameters
    ----------
    gray : (H, W) float32, the blurred gray image
    cx, cy, r, search : float, pixels
    n_rays : int
    x_out, y_out, s_out : (n_rays, n_cand) float64, written: the candidates' positions and
        gradient values (0 where a probe has fewer maxima; the position is then the first
        gradient's)
    """
    H, W = gray.shape
    n_cand = x_out.shape[1]
    step = 0.5
    n_all = int(np.ceil((2.0 * search + step / 2) / step))  # as np.arange counts them
    first = 0
    while first < n_all and not r - search + first * step > 1.0:
        first += 1
    n_r = n_all - first
    r0 = r - search + first * step
    prof = np.empty(max(n_r, 1))
    gp = np.zeros(max(n_r + 1, 2))  # gradients padded with a zero at each end
    for k in range(n_rays):
        a = k * (2.0 * np.pi / n_rays)
        ca = np.cos(a)
        sa = np.sin(a)
        for q in range(n_r):
            rr = r0 + q * step
            u = cx + ca * rr
            v = cy + sa * rr
            j0 = int(np.floor(u))
            i0 = int(np.floor(v))
            fu = u - j0
            fv = v - i0
            ja = _reflect(j0, W)
            jb = _reflect(j0 + 1, W)
            ia = _reflect(i0, H)
            ib = _reflect(i0 + 1, H)
            top = gray[ia, ja] * (1.0 - fu) + gray[ia, jb] * fu
            bot = gray[ib, ja] * (1.0 - fu) + gray[ib, jb] * fu
            prof[q] = top * (1.0 - fv) + bot * fv
        n_g = n_r - 1
        for q in range(n_g):
            gp[q + 1] = abs(prof[q + 1] - prof[q])
        gp[n_g + 1] = 0.0
        for c in range(n_cand):
            x_out[k, c] = cx + ca * (r0 + 0.5 * step)
            y_out[k, c] = cy + sa * (r0 + 0.5 * step)
            s_out[k, c] = 0.0
        # the n_cand largest local maxima, kept sorted (largest first, earlier first on ties)
        n_found = 0
        for q in range(n_g):
            g1 = gp[q + 1]
            if not (g1 >= gp[q] and g1 > gp[q + 2]):
                continue
            pos = min(n_found, n_cand)
            while pos > 0 and s_out[k, pos - 1] < g1:
                pos -= 1
            if pos >= n_cand:
                continue
            for c in range(min(n_found, n_cand - 1), pos, -1):
                x_out[k, c] = x_out[k, c - 1]
                y_out[k, c] = y_out[k, c - 1]
                s_out[k, c] = s_out[k, c - 1]
            den = gp[q] - 2.0 * g1 + gp[q + 2]
            off = 0.5 * (gp[q] - gp[q + 2]) / den if abs(den) > 1e-12 else 0.0
            rr = r0 + (q + 0.5 + min(max(off, -0.5), 0.5)) * step
            x_out[k, pos] = cx + ca * rr
            y_out[k, pos] = cy + sa * rr
            s_out[k, pos] = g1
            n_found += 1


@kernel(inline="always")
def _nearest_candidate(x, y, good, k, cx, cy, r):
    """Distance from circle (cx, cy, r) to probe k's nearest good candidate, and its index."""
    best = np.inf
    jb = 0
    for j in range(x.shape[1]):
        if good[k, j]:
            d = abs(np.hypot(x[k, j] - cx, y[k, j] - cy) - r)
            if d < best:
                best = d
                jb = j
    return best, jb


@kernel
def _kasa_circle(x, y):
    """Algebraic (Kasa) least-squares circle through points: (cx, cy, r)."""
    m = x.shape[0]
    a = np.empty((m, 3))
    b = np.empty(m)
    for i in range(m):
        a[i, 0] = x[i]
        a[i, 1] = y[i]
        a[i, 2] = 1.0
        b[i] = x[i] * x[i] + y[i] * y[i]
    sol = np.linalg.lstsq(a, b)[0]
    cx = sol[0] / 2.0
    cy = sol[1] / 2.0
    return cx, cy, np.sqrt(max(sol[2] + cx * cx + cy * cy, 0.0))


@kernel
def _centre_fixed_radius(x, y, cx, cy, r):
    """Gauss-Newton (5 steps at most) for the centre of a circle of radius r through points."""
    m = x.shape[0]
    for _ in range(5):
        a = 0.0
        b = 0.0
        c = 0.0
        gx = 0.0
        gy = 0.0
        for i in range(m):
            dx = x[i] - cx
            dy = y[i] - cy
            dist = max(np.hypot(dx, dy), 1e-9)
            res = dist - r
            vx = dx / dist
            vy = dy / dist
            a += vx * vx
            b += vx * vy
            c += vy * vy
            gx += vx * res
            gy += vy * res
        det = a * c - b * b
        if det > 1e-9 * a * c:
            sx = (c * gx - b * gy) / det
            sy = (a * gy - b * gx) / det
        else:
            jac = np.empty((m, 2))
            res_v = np.empty(m)
            for i in range(m):
                dx = x[i] - cx
                dy = y[i] - cy
                dist = max(np.hypot(dx, dy), 1e-9)
                jac[i, 0] = -dx / dist
                jac[i, 1] = -dy / dist
                res_v[i] = -(dist - r)
            st = np.linalg.lstsq(jac, res_v)[0]
            sx = st[0]
            sy = st[1]
        cx += sx
        cy += sy
        if max(abs(sx), abs(sy)) < 1e-4:
            break
    return cx, cy


@kernel(parallel=True, fastmath=_FM)
def shade_points_visible(
    normals,
    view_dirs,
    albedo,
    light_dirs,
    light_colors,
    visible,
    sh,
    use_sh,
    glossy,
    glossy_tables,
    use_glossy,
    ambient,
    ka,
    kd,
    ks,
    ns,
    out,
):
    """:func:`shade_points` with a per point and light visibility (shadows).

    ``visible`` : (K, N) uint8 — 1 where light k reaches point i. The SH, glossy and
    ambient terms are not shadowed. One light at a time (the quality mode's kernel).
    """
    n = normals.shape[0]
    n_lights = light_dirs.shape[0]
    inv_pi = np.float32(1.0 / np.pi)
    kd_pi = np.float32(kd) * inv_pi
    ks_n = np.float32(ks * (ns + 2.0) / (2.0 * np.pi))
    ks_g = np.float32(ks)
    e_flt = np.float32(ns)
    is_int = ns == np.floor(ns) and ns <= LADDER_MAX
    e_int = np.int64(ns) if is_int else np.int64(0)
    if ns > 0:
        smin = np.float32(2.0 ** (-100.0 / ns))
    else:
        smin = np.float32(-2.0)
    zero = np.float32(0.0)
    n_chunks = (n + _CHUNK - 1) // _CHUNK
    for c in prange(n_chunks):
        csr = _get_fpcsr()
        _set_fpcsr(csr | _FTZ_DAZ)
        i0 = c * _CHUNK
        m = min(n, i0 + _CHUNK) - i0
        buf = np.empty((12, _CHUNK + _PAD), np.float32)
        for j in range(m):
            i = i0 + j
            a, b, cc = normals[i, 0], normals[i, 1], normals[i, 2]
            vx, vy, vz = view_dirs[i, 0], view_dirs[i, 1], view_dirs[i, 2]
            nv2 = np.float32(2.0) * (a * vx + b * vy + cc * vz)
            buf[0, j] = a
            buf[1, j] = b
            buf[2, j] = cc
            buf[3, j] = nv2 * a - vx
            buf[4, j] = nv2 * b - vy
            buf[5, j] = nv2 * cc - vz
            for q in range(6, 12):
                buf[q, j] = 0.0
        for k in range(n_lights):
            lx, ly, lz = light_dirs[k, 0], light_dirs[k, 1], light_dirs[k, 2]
            lr, lg, lb = light_colors[k, 0], light_colors[k, 1], light_colors[k, 2]
            for j in range(m):
                vis = np.float32(visible[k, i0 + j])
                d1 = lx * buf[0, j] + ly * buf[1, j] + lz * buf[2, j]
                s1 = lx * buf[3, j] + ly * buf[4, j] + lz * buf[5, j]
                e1 = max(d1, zero) * vis
                buf[6, j] += e1 * lr
                buf[7, j] += e1 * lg
                buf[8, j] += e1 * lb
                if is_int:
                    p1 = _pow_ladder(s1, smin, e_int)
                else:
                    p1 = _pow_float(s1, smin, e_flt)
                p1 = p1 * vis if (d1 > zero and s1 > smin) else zero
                buf[9, j] += p1 * lr
                buf[10, j] += p1 * lg
                buf[11, j] += p1 * lb
        ar = np.float32(ka) * ambient[0]
        ag = np.float32(ka) * ambient[1]
        ab = np.float32(ka) * ambient[2]
        for j in range(m):
            i = i0 + j
            er, eg, eb = buf[6, j], buf[7, j], buf[8, j]
            if use_sh:
                x, y, z = buf[0, j], buf[1, j], buf[2, j]
                basis = (
                    np.float32(0.282095),
                    np.float32(0.488603) * y,
                    np.float32(0.488603) * z,
                    np.float32(0.488603) * x,
                    np.float32(1.092548) * x * y,
                    np.float32(1.092548) * y * z,
                    np.float32(0.315392) * (np.float32(3.0) * z * z - np.float32(1.0)),
                    np.float32(1.092548) * x * z,
                    np.float32(0.546274) * (x * x - y * y),
                )
                vr = zero
                vg = zero
                vb = zero
                for q in range(9):
                    vr += sh[q, 0] * basis[q]
                    vg += sh[q, 1] * basis[q]
                    vb += sh[q, 2] * basis[q]
                er += max(vr, zero)
                eg += max(vg, zero)
                eb += max(vb, zero)
            out[i, 0] = albedo[i, 0] * (ar + kd_pi * er) + ks_n * buf[9, j]
            out[i, 1] = albedo[i, 1] * (ag + kd_pi * eg) + ks_n * buf[10, j]
            out[i, 2] = albedo[i, 2] * (ab + kd_pi * eb) + ks_n * buf[11, j]
        if use_glossy:
            _add_glossy(glossy, glossy_tables, ks_g, buf, i0, m, out)
        _set_fpcsr(csr)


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


# ---------------------------------------------------------------------------------------------
# Finding the ball: the luminance the edges are found on, and centre votes.


@kernel(inline="always")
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


@kernel
def circle_consensus_msac(x, y, good, hx, hy, cx0, cy0, r0, fixed_radius, search, tol):
    """The ball's circle from edge candidates: hypotheses (the circle through each row of
    ``hx, hy``, and the rough circle) within ``search`` of the rough circle's centre and
    radius, scored by MSAC, then a least-squares fit to the inliers.

    A probe's nearest good candidate at distance ``d < 2 tol`` adds ``1 - (d / 2 tol)^2``
    (a tight outline outscores a loose one that touches as many probes), and the largest
    radius among the hypotheses scoring at least 85 % of the best is taken only among those
    concentric with the best (centres within ``2 tol``: the annulus the region behind the
    ball reflects into is concentric with the outline; another circle touching the
    outline's arc is not). Then three refits (Kasa's algebraic fit, or with
    ``fixed_radius > 0`` Gauss-Newton for the centre alone) to each probe's nearest good
    candidate within ``2 tol``, and three within ``tol``.

    Parameters
    ----------
    x, y : (n_rays, n_cand) float64; good : (n_rays, n_cand) bool, the clear edges
    hx, hy : (n_hyp, 3) float64, the hypotheses' three points
    cx0, cy0, r0 : float, the rough circle; fixed_radius : float, <= 0 for none
    search, tol : float, pixels

    Returns
    -------
    (cx, cy, r, confidence, rms, ok) : the circle, the fraction of all ``n_rays`` probes
    with a good candidate within ``tol``, their RMS distance, and False where no circle
    was found
    """
    n_rays = x.shape[0]
    n_hyp = hx.shape[0]
    ux = np.empty(n_hyp + 1)
    uy = np.empty(n_hyp + 1)
    ur = np.empty(n_hyp + 1)
    for h in range(n_hyp):
        ax, ay = hx[h, 0], hy[h, 0]
        bx, by = hx[h, 1], hy[h, 1]
        qx, qy = hx[h, 2], hy[h, 2]
        d = 2.0 * (ax * (by - qy) + bx * (qy - ay) + qx * (ay - by))
        if abs(d) < 1e-9:
            ux[h] = np.nan
            uy[h] = np.nan
            ur[h] = np.nan
            continue
        a2 = ax * ax + ay * ay
        b2 = bx * bx + by * by
        q2 = qx * qx + qy * qy
        ux[h] = (a2 * (by - qy) + b2 * (qy - ay) + q2 * (ay - by)) / d
        uy[h] = (a2 * (qx - bx) + b2 * (ax - qx) + q2 * (bx - ax)) / d
        ur[h] = np.hypot(ax - ux[h], ay - uy[h])
    ux[n_hyp] = cx0
    uy[n_hyp] = cy0
    ur[n_hyp] = r0
    t2 = 2.0 * tol
    score = np.full(n_hyp + 1, -1.0)
    best = -1.0
    hb = -1
    for h in range(n_hyp + 1):
        rh = fixed_radius if fixed_radius > 0 else ur[h]
        ur[h] = rh
        if not (
            np.isfinite(rh)
            and abs(rh - r0) < search
            and np.hypot(ux[h] - cx0, uy[h] - cy0) < search
        ):
            continue
        s = 0.0
        for k in range(n_rays):
            d, _ = _nearest_candidate(x, y, good, k, ux[h], uy[h], rh)
            if d < t2:
                q = d / t2
                s += 1.0 - q * q
        score[h] = s
        if s > best:
            best = s
            hb = h
    if hb < 0:
        return cx0, cy0, r0, 0.0, np.inf, False
    pick = hb
    for h in range(n_hyp + 1):
        if (
            score[h] >= 0.85 * best
            and np.hypot(ux[h] - ux[hb], uy[h] - uy[hb]) < t2
            and ur[h] > ur[pick]
        ):
            pick = h
    cx, cy, r = ux[pick], uy[pick], ur[pick]
    px = np.empty(n_rays)
    py = np.empty(n_rays)
    for it in range(6):
        thr = t2 if it < 3 else tol
        m = 0
        for k in range(n_rays):
            d, j = _nearest_candidate(x, y, good, k, cx, cy, r)
            if d < thr:
                px[m] = x[k, j]
                py[m] = y[k, j]
                m += 1
        if m < 5:
            return cx, cy, r, 0.0, np.inf, False
        if fixed_radius > 0:
            cx, cy = _centre_fixed_radius(px[:m], py[:m], cx, cy, fixed_radius)
        else:
            cx, cy, r = _kasa_circle(px[:m], py[:m])
    n_in = 0
    ss = 0.0
    for k in range(n_rays):
        d, _ = _nearest_candidate(x, y, good, k, cx, cy, r)
        if d < tol:
            n_in += 1
            ss += d * d
    if not (np.isfinite(cx) and np.isfinite(cy) and r > 0) or n_in == 0:
        return cx, cy, r, 0.0, np.inf, False
    return cx, cy, r, n_in / n_rays, np.sqrt(ss / n_in), True


# ---------------------------------------------------------------------------------------------
# The fast hybrid (``lighting.sampling.hybrid_fast``): per-cell sums and moments of ball
# pixels, the split at a threshold, and the moment cut of the excess.


@kernel
def _sat2(a):
    """(H+1, W+1) summed-area table of an (H, W) array."""
    h, w = a.shape
    s = np.zeros((h + 1, w + 1))
    for i in range(h):
        run = 0.0
        for j in range(w):
            run += a[i, j]
            s[i + 1, j + 1] = s[i, j + 1] + run
    return s


@kernel(inline="always")
def _spread(se, sx, sy, sz, r0, r1, c0, c1):
    """A rectangle's energy less the length of its moment (>= 0): what a point light at the
    energy centroid misses of the region's angular spread. Below 1e-12 of the energy (the
    rounding of one texel's own direction) it is 0."""
    e = se[r1, c1] - se[r0, c1] - se[r1, c0] + se[r0, c0]
    x = sx[r1, c1] - sx[r0, c1] - sx[r1, c0] + sx[r0, c0]
    y = sy[r1, c1] - sy[r0, c1] - sy[r1, c0] + sy[r0, c0]
    z = sz[r1, c1] - sz[r0, c1] - sz[r1, c0] + sz[r0, c0]
    v = e - np.sqrt(x * x + y * y + z * z)
    return v if v > 1e-12 * e else 0.0


@kernel
def _best_moment_cut(se, sx, sy, sz, r0, r1, c0, c1):
    """(cut, children's spread): the cut of [r0, r1) x [c0, c1) whose two halves have the
    least spread in all; cut > 0 is a row, < 0 minus a column, 0 none (a single texel).
    Rows are tried first and the first minimum kept."""
    best = np.inf
    cut = 0
    for s in range(r0 + 1, r1):
        v = _spread(se, sx, sy, sz, r0, s, c0, c1) + _spread(se, sx, sy, sz, s, r1, c0, c1)
        if v < best:
            best = v
            cut = s
    for s in range(c0 + 1, c1):
        v = _spread(se, sx, sy, sz, r0, r1, c0, s) + _spread(se, sx, sy, sz, r0, r1, s, c1)
        if v < best:
            best = v
            cut = -s
    return cut, best


@kernel
def moment_cut_regions(energy, moment, k):
    """Partition a lat-long map into at most ``k`` rectangles, splitting where the energy is
    most spread out.

    A region's *spread* is its energy less the length of its moment, ``E - |M|`` with
    ``E = sum e_t`` and ``M = sum m_t`` (``m_t = e_t d_t``, d_t the texel's direction): zero
    for energy in one direction, and what a point light at the region's energy centroid
    misses of it. The region of largest spread is split next, by the cut (across rows or
    columns, anywhere) that leaves the least spread in its two halves; splitting stops at
    ``k`` regions or when no region has any spread left (a region that holds one point
    source is not split again, however large; spreads below 1e-12 of the energy count as
    none).

    Parameters
    ----------
    energy : (H, W) float64
        Energy (luminance x solid angle) per texel, >= 0.
    moment : (H, W, 3) float64
        Its moment per texel: ``energy`` x the unit direction of the energy (or a sum of
        such vectors over sub-texel samples).
    k : int
        Most regions wanted, >= 1.

    Returns
    -------
    regions : (n, 4) int64
        Rows [r0, r1) and columns [c0, c1) of each region, 1 <= n <= k.
    """
    h, w = energy.shape
    se = _sat2(energy)
    sx = _sat2(moment[:, :, 0])
    sy = _sat2(moment[:, :, 1])
    sz = _sat2(moment[:, :, 2])
    regions = np.zeros((k, 4), np.int64)
    prio = np.zeros(k)
    cuts = np.zeros(k, np.int64)
    regions[0, 1] = h
    regions[0, 3] = w
    n = 1
    a, b = 0, 0
    while True:
        for q in (a, b):
            r0, r1, c0, c1 = regions[q, 0], regions[q, 1], regions[q, 2], regions[q, 3]
            cut, _ = _best_moment_cut(se, sx, sy, sz, r0, r1, c0, c1)
            cuts[q] = cut
            prio[q] = _spread(se, sx, sy, sz, r0, r1, c0, c1) if cut != 0 else -1.0
        if n >= k:
            break
        best = -1
        best_p = 0.0
        for q in range(n):
            if prio[q] > best_p:
                best_p = prio[q]
                best = q
        if best < 0:
            break
        r0, r1, c0, c1 = regions[best, 0], regions[best, 1], regions[best, 2], regions[best, 3]
        s = cuts[best]
        regions[n, 0], regions[n, 1], regions[n, 2], regions[n, 3] = r0, r1, c0, c1
        if s > 0:
            regions[best, 1] = s
            regions[n, 0] = s
        else:
            regions[best, 3] = -s
            regions[n, 2] = -s
        a, b = best, n
        n += 1
    return regions[:n]


@kernel(nogil=True, inline="always")
def _add_moments(out, c, wa, wb, wd, dirs, p):
    """Add one pixel's weighted RGB and its luminance times its direction to cell ``c``."""
    y = np.float32(0.2126) * wa + np.float32(0.7152) * wb + np.float32(0.0722) * wd
    out[c, 0] += wa
    out[c, 1] += wb
    out[c, 2] += wd
    out[c, 3] += y * dirs[p, 0]
    out[c, 4] += y * dirs[p, 1]
    out[c, 5] += y * dirs[p, 2]


@kernel(nogil=True)
def accumulate_moments_f32(frame, pix, cell, weight, dirs, n_cells):
    """Per-cell sums of radiance x weight and of its luminance moment, pixels in order.

    ``sums[c, :3] = sum_p w_p L_p`` and ``sums[c, 3:] = sum_p w_p Y(L_p) d_p`` over the
    pixels p of cell c (Y the Rec. 709 luminance), in float64.

    Parameters
    ----------
    frame : (H, W, 3) float32
        Linear RGB (a probe frame, or a lat-long map whose texels are the "pixels").
    pix : (P,) int64
        Flat pixel indices (row * W + col), ascending (the frame is read front to back).
    cell : (P,) int32
        The cell of each pixel.
    weight : (P,) float32
        Each pixel's solid angle.
    dirs : (P, 3) float32
        Each pixel's unit direction.
    n_cells : int

    Returns
    -------
    sums : (n_cells, 6) float64
    n_bad : int
        Pixels with a negative or non-finite channel.
    """
    flat = frame.reshape(-1, 3)
    out = np.zeros((n_cells, 6))
    n = 0
    for p in range(pix.shape[0]):
        q = pix[p]
        c = cell[p]
        wgt = weight[p]
        a, b, d = flat[q, 0], flat[q, 1], flat[q, 2]
        if not (a >= 0 and b >= 0 and d >= 0 and a < np.inf and b < np.inf and d < np.inf):
            n += 1
        wa, wb, wd = wgt * a, wgt * b, wgt * d
        _add_moments(out, c, wa, wb, wd, dirs, p)
    return out, n


@kernel(nogil=True)
def accumulate_moments_u8(frame, pix, cell, weight, dirs, n_cells, lut, clip_level):
    """:func:`accumulate_moments_f32` for an 8-bit sRGB frame decoded through ``lut``
    ((256,) float32); returns the sums and the number of pixels with a channel at or
    above ``clip_level``."""
    flat = frame.reshape(-1, 3)
    out = np.zeros((n_cells, 6))
    n = 0
    for p in range(pix.shape[0]):
        q = pix[p]
        c = cell[p]
        wgt = weight[p]
        ia, ib, idd = flat[q, 0], flat[q, 1], flat[q, 2]
        n += (ia >= clip_level) | (ib >= clip_level) | (idd >= clip_level)
        wa, wb, wd = wgt * lut[ia], wgt * lut[ib], wgt * lut[idd]
        _add_moments(out, c, wa, wb, wd, dirs, p)
    return out, n


@kernel(nogil=True)
def split_region_sums(power, moment, omega, tau, k):
    """The fast hybrid's split and its lights, on an H x W grid of cells.

    Every cell's luminance radiance ``Y = lum(power) / omega`` above ``tau`` goes to the
    excess (``power x (1 - tau / Y)``, its moment scaled alike), the rest to the residual;
    the excess is partitioned by :func:`moment_cut_regions` and each region's excess summed.

    Parameters
    ----------
    power : (H, W, 3) float64
        Radiance x solid angle per cell, RGB.
    moment : (H, W, 3) float64
        Luminance x solid angle x direction per cell.
    omega : (H, W) float64
        Solid angle of each cell.
    tau : float
        Threshold (luminance radiance), > 0.
    k : int

    Returns
    -------
    colors : (n, 3) float64
        Each region's excess power.
    moments : (n, 3) float64
        Each region's excess moment (its light points along it).
    residual : (H, W, 3) float64
        Power left in each cell.
    """
    h, w = omega.shape
    e = np.zeros((h, w))
    m = np.zeros((h, w, 3))
    xs = np.zeros((h, w, 3))
    residual = power.copy()
    for i in range(h):
        for j in range(w):
            y = 0.2126 * power[i, j, 0] + 0.7152 * power[i, j, 1] + 0.0722 * power[i, j, 2]
            if y > tau * omega[i, j]:
                s = 1.0 - tau * omega[i, j] / y
                for c in range(3):
                    xs[i, j, c] = s * power[i, j, c]
                    residual[i, j, c] -= xs[i, j, c]
                    m[i, j, c] = s * moment[i, j, c]
                e[i, j] = s * y
    regions = moment_cut_regions(e, m, k)
    n = regions.shape[0]
    colors = np.zeros((n, 3))
    moments = np.zeros((n, 3))
    for q in range(n):
        for i in range(regions[q, 0], regions[q, 1]):
            for j in range(regions[q, 2], regions[q, 3]):
                for c in range(3):
                    colors[q, c] += xs[i, j, c]
                    moments[q, c] += m[i, j, c]
    return colors, moments, residual
