"""What several stages share: the fast-math flags, bit casts and the x86 control register.

``_FM`` (the fast-math flags every float32 kernel is compiled with), the llvmlite intrinsics
for float32 <-> int32 bit casts and for reading and loading the MXCSR register (a no-op off
x86, decided by ``platform`` at import), and the vectorisable scalar maths built on them: the
polynomial ``log2``/``exp2`` and the Phong powers ``max(0, s)^n`` (square-and-multiply ladder
up to ``LADDER_MAX``, else ``exp2(n log2 s)``), used by :mod:`.glossy` and :mod:`.shading`.
"""

from __future__ import annotations

import platform

import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from hullsplat.jit import kernel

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


@kernel(fastmath=_FM)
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


@kernel(fastmath=_FM)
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


@kernel(fastmath=_FM)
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


@kernel(fastmath=_FM)
def _pow_float(s, smin, e_flt):
    """max(0, s)^e for any exponent e >= 0 as ``exp2(e log2 s)``; s clamped as in
    :func:`_pow_ladder`."""
    return _exp2f_neg(e_flt * _log2f(max(s, smin)))
