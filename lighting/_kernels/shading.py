"""Shading: the paper's eq. 3 for N points and K lights (:func:`shade_points`, lights padded to
a multiple of four by :func:`pad_lights`), and :func:`shade_points_visible`, the same with a
per point and light visibility (shadows), both used by ``lighting.shading``; the chunked
structure-of-arrays layout and the flushing of denormals are described in the package's notes.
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
from .glossy import _glossy_at

_CHUNK = 256
# Row padding of the per-chunk buffers (floats): keeps rows from sitting 4 KiB apart.
_PAD = 24


# ---------------------------------------------------------------------------------------------
# Shading.


@kernel(fastmath=_FM)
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


@kernel(fastmath=_FM)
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


@kernel(fastmath=_FM)
def _add_glossy(glossy, tables, ks_g, buf, i0, m, out):
    """out[i0 + j] += ks H G(r) for the chunk's points (normals and mirrors in ``buf``)."""
    for j in range(m):
        gr, gg, gb = _glossy_at(
            glossy, tables, buf[0, j], buf[1, j], buf[2, j], buf[3, j], buf[4, j], buf[5, j]
        )
        out[i0 + j, 0] += ks_g * gr
        out[i0 + j, 1] += ks_g * gg
        out[i0 + j, 2] += ks_g * gb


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
