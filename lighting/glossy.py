"""The glossy residual: the part of an environment that point lights do not carry,
prefiltered with the normalised Phong lobe and looked up by the mirror direction.

A few point lights represent a bright, compact source well, but the Phong lobe of a
moderately shiny material (exponent 32: about 14 degrees wide) is narrower than the spacing
of 64 lights spread over a broad bright environment, so the highlights of such an
environment become a pattern of spots. The hybrid sampler
(:func:`lighting.sampling.hybrid`) therefore splits the map at a luminance threshold: the
excess above it goes to point lights (sharp highlights, shadows), and the clipped residual,
whose diffuse part is the SH term, gets its specular part from this module: the residual is
convolved once per map with the lobe of the material's exponent (:func:`glossy_residual`),
stored on an octahedral grid (:class:`lighting.lights.GlossyResidual` describes the
parameterisation and how the shader uses it), and the shader reads it at each point's
mirror direction, scaled by the fraction of the lobe above the surface
(:func:`horizon_fraction_table`) and bent toward the normal as the clipped lobe is
(:func:`horizon_bend_table`).

Kernels: ``lighting._kernels.glossy.glossy_prefilter`` (twin:
``lighting._reference.glossy_prefilter_reference``) and the per-point lookup inside the
shading kernels (twin: ``lighting._reference.glossy_lookup_reference``).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from . import _kernels
from .envmap import EnvironmentMap
from .lights import GlossyResidual

# Entries of the horizon table over n . v in [-1, 1] (spacing 1/64: 0.9 deg near grazing).
HORIZON_ENTRIES = 129
# Largest octahedral map (cells per side) chosen automatically.
MAX_SIZE = 128
# Lobe evaluations (directions x texels) below which the prefilter runs on one core: about
# 4 ms of work (1 ns each), about what waking the second thread costs on a busy machine.
_PARALLEL_MIN = 4_000_000


def octahedral_vertex_directions(size: int) -> np.ndarray:
    """(S + 1, S + 1, 3) float64 unit directions of the vertices of an S x S octahedral map.

    Vertex (j, i) sits at ``x = -1 + 2 i / S``, ``y = -1 + 2 j / S`` of the square; inside
    the diamond ``|x| + |y| <= 1`` it is the upper half (z = 1 - |x| - |y| >= 0), outside
    it the lower half unfolded: ``(sign(x) (1 - |y|), sign(y) (1 - |x|), -(|x| + |y| - 1))``
    before normalising. The inverse is what the shading kernel computes per point.
    """
    if isinstance(size, bool) or not isinstance(size, int | np.integer) or size < 1:
        raise ValueError(f"size: expected a positive integer number of cells, got {size!r}")
    g = np.linspace(-1.0, 1.0, int(size) + 1)
    px, py = np.meshgrid(g, g)  # [row j = y, column i = x]
    pz = 1.0 - np.abs(px) - np.abs(py)
    low = pz < 0
    sx = np.where(px >= 0, 1.0, -1.0)
    sy = np.where(py >= 0, 1.0, -1.0)
    x = np.where(low, (1.0 - np.abs(py)) * sx, px)
    y = np.where(low, (1.0 - np.abs(px)) * sy, py)
    d = np.stack([x, y, pz], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


@lru_cache(maxsize=16)
def _horizon_tables(shininess: float, entries: int) -> tuple[np.ndarray, np.ndarray]:
    # Lobe frame: l at angle a from r and azimuth p from t, the unit vector along the part of
    # n orthogonal to r (n = c r + s t, s = sqrt(1 - c^2)). n . l = s sin(a) cos(p) +
    # c cos(a) > 0 holds for |p| < p0 = arccos(clip(-c cos(a) / (s sin(a)), -1, 1)), so the
    # azimuthal integrals are closed-form: 2 p0 (weight), 2 p0 cos(a) (along r) and
    # 2 sin(p0) sin(a) (along t). Midpoint rule in a: 4096 steps (smooth integrands but for
    # one kink per c).
    na = 4096
    a = (np.arange(na) + 0.5) * (0.5 * np.pi / na)
    w = np.cos(a) ** shininess * np.sin(a)
    c = np.linspace(-1.0, 1.0, entries)
    s = np.sqrt(np.maximum(1.0 - c * c, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -c[:, None] * np.cos(a)[None, :] / (s[:, None] * np.sin(a)[None, :])
    p0 = np.arccos(np.clip(np.nan_to_num(t, nan=0.0), -1.0, 1.0))
    weight = (2 * p0 * w).sum(axis=1)
    along_r = (2 * p0 * np.cos(a) * w).sum(axis=1)
    along_t = (2 * np.sin(p0) * np.sin(a) * w).sum(axis=1)
    share = weight / (2 * np.pi * w.sum())
    share[0], share[-1] = 0.0, 1.0  # c = -1: the lobe is all below; c = +1: all above
    # The clipped lobe's mean direction a r + b t is proportional to r + beta n.
    den = s * along_r - along_t * c
    ok = (weight > 0) & (den > 1e-12 * np.maximum(along_r, 1e-300))
    beta = np.where(ok, along_t / np.where(ok, den, 1.0), 0.0)
    out = share.astype(np.float32), beta.astype(np.float32)
    for arr in out:
        arr.setflags(write=False)
    return out


def horizon_fraction_table(shininess: float, entries: int = HORIZON_ENTRIES) -> np.ndarray:
    """H(c): the share of the lobe ``max(0, r . l)^n_s`` about r above the plane n . l = 0.

    With ``c = n . r`` (which equals ``n . v`` for the mirror direction r of v) this is
    ``integral_{n.l>0} max(0, r.l)^n_s dl / integral max(0, r.l)^n_s dl``, computed by a
    one-dimensional quadrature over the angle from r (the azimuthal share above the plane
    is closed-form). It is what multiplies a glossy residual of uniform radiance to give
    the horizon-clipped lobe of the shading model exactly.

    Parameters
    ----------
    shininess : float
        Phong exponent n_s > 0.
    entries : int
        Table size M >= 2, for c evenly spaced over [-1, 1].

    Returns
    -------
    (M,) float32, read-only, rising from 0 at c = -1 to 1 at c = +1 (0.5 at c = 0).
    """
    _check_table_args(shininess, entries)
    return _horizon_tables(float(shininess), int(entries))[0]


def horizon_bend_table(shininess: float, entries: int = HORIZON_ENTRIES) -> np.ndarray:
    """beta(c): where the horizon-clipped lobe points: its mean direction is along
    ``r + beta(c) n`` (c = n . r, as in :func:`horizon_fraction_table`).

    The part of the lobe above the surface leans away from the horizon; the shader looks the
    glossy residual up at ``r + beta n`` instead of r, which follows that lean (for a
    residual of uniform radiance it changes nothing; measured on real probes it halves the
    RMS error of the horizon approximation at grazing views). beta is 0 where nothing is
    clipped (c near 1) and where everything is (c = -1).

    Returns
    -------
    (M,) float32, read-only, >= 0.
    """
    _check_table_args(shininess, entries)
    return _horizon_tables(float(shininess), int(entries))[1]


def _check_table_args(shininess, entries) -> None:
    if not (np.isfinite(shininess) and shininess > 0):
        raise ValueError(f"shininess: expected a finite exponent > 0, got {shininess}")
    if isinstance(entries, bool) or not isinstance(entries, int | np.integer) or entries < 2:
        raise ValueError(f"entries: expected an integer >= 2, got {entries!r}")


def prefilter_lobe(directions, texel_dirs, texel_colors, shininess: float) -> np.ndarray:
    """``(n_s + 2) / (2 pi) * sum_t max(0, d . l_t)^n_s C_t`` at every direction d.

    Runs ``lighting._kernels.glossy.glossy_prefilter`` (float32, both cores; one core for small
    calls). Texels with zero colour are skipped.

    Parameters
    ----------
    directions : (P, 3) float
        Unit directions d.
    texel_dirs : (T, 3) float
        Unit directions l_t of the sources (texels or lights).
    texel_colors : (T, 3) float
        Their RGB radiance x solid angle C_t.
    shininess : float
        n_s > 0.

    Returns
    -------
    (P, 3) float32 linear RGB radiance.
    """
    if not (np.isfinite(shininess) and shininess > 0):
        raise ValueError(f"shininess: expected a finite exponent > 0, got {shininess}")
    d = np.ascontiguousarray(np.asarray(directions, np.float32).reshape(-1, 3))
    ld = np.asarray(texel_dirs, np.float64).reshape(-1, 3)
    lc = np.asarray(texel_colors, np.float64).reshape(-1, 3)
    if ld.shape != lc.shape:
        raise ValueError(
            f"texel_colors: expected shape {ld.shape} to match texel_dirs, got {lc.shape}"
        )
    keep = np.any(lc != 0, axis=1)
    tex = np.ascontiguousarray(np.concatenate([ld[keep], lc[keep]], axis=1).T, np.float32)
    out = np.zeros((len(d), 3), np.float32)
    if len(d) and tex.shape[1]:
        if len(d) * tex.shape[1] < _PARALLEL_MIN:
            _kernels.glossy_prefilter_serial(d, tex, float(shininess), out)
        else:
            _kernels.glossy_prefilter(d, tex, float(shininess), out)
    return out


def default_size(shininess: float) -> int:
    """Octahedral cells per side for exponent n_s: ``8 sqrt(n_s)`` rounded up to a multiple
    of 8 (48 at n_s = 32), from 8 to :data:`MAX_SIZE`. The mean vertex spacing,
    sqrt(4 pi) / S, is then under half the lobe's width 1/sqrt(n_s) rad."""
    s = 8 * int(np.ceil(8 * np.sqrt(shininess) / 8))
    return int(min(max(s, 8), MAX_SIZE))


def default_height(shininess: float) -> int:
    """Map height the residual is brought to before prefiltering: texels no wider than a
    quarter of the lobe's width 1/sqrt(n_s) rad (72 rows at n_s = 32, so a 64-row working
    map is used as it is), at least 8. At half the width (36 rows) the texel sum of a
    uniform map's lobe is 1% off the integral; at 64 rows 0.3%."""
    return int(max(8, np.ceil(4 * np.pi * np.sqrt(shininess))))


def glossy_residual(
    env: EnvironmentMap, shininess: float, *, size: int = 0, height: int = 0
) -> GlossyResidual:
    """The glossy residual of a map: every texel as a source, prefiltered with the lobe.

    Parameters
    ----------
    env : EnvironmentMap
        The residual environment (what the point lights do not carry).
    shininess : float
        The material's Phong exponent n_s > 0.
    size : int
        Octahedral cells per side (0: :func:`default_size`).
    height : int
        The map is averaged down to this height first (0: :func:`default_height`); it is
        never upsampled.

    Returns
    -------
    GlossyResidual
    """
    if not isinstance(env, EnvironmentMap):
        raise TypeError(f"env: expected an EnvironmentMap, got {type(env).__name__}")
    if not (np.isfinite(shininess) and shininess > 0):
        raise ValueError(f"shininess: expected a finite exponent > 0, got {shininess}")
    size = int(size) or default_size(shininess)
    height = int(height) or default_height(shininess)
    if size < 1 or height < 1:
        raise ValueError(f"size, height: expected >= 0 (0 = automatic), got {size}, {height}")
    if env.height > height:
        env = env.downsampled(height)
    verts = octahedral_vertex_directions(size)
    lw = env.data.reshape(-1, 3).astype(np.float64) * env.solid_angles().reshape(-1, 1)
    g = prefilter_lobe(verts.reshape(-1, 3), env.directions().reshape(-1, 3), lw, shininess)
    return GlossyResidual(float(shininess), g.reshape(size + 1, size + 1, 3))


__all__ = [
    "default_height",
    "default_size",
    "glossy_residual",
    "horizon_bend_table",
    "horizon_fraction_table",
    "octahedral_vertex_directions",
    "prefilter_lobe",
]
