"""Light sampling: an environment (or a mirror-ball frame) and K in, a :class:`LightSet` out.

Samplers (``method``):

- ``"ll"`` — the paper's LL: equal latitude x longitude cells; each cell is one light at the
  cell's centre direction with the cell's mean radiance x its solid angle.
- ``"ca"`` — the paper's CA: concentric rings x equal angles on the (virtual) ball image;
  each cell is one light at its mean direction with its mean radiance x its solid angle.
- ``"median_cut"`` — Debevec's median cut (2005) on a summed-area table of luminance x
  solid angle; one light per region at its energy centroid.
- ``"sh"`` — order-2 spherical harmonics (9 coefficients, Ramamoorthi and Hanrahan 2001):
  no point lights, only the irradiance term (K is ignored).
- ``"hybrid"`` — K lights for the bright sources plus SH for the rest: every texel's
  radiance above a threshold goes to median-cut lights, the remainder (a map clipped at the
  threshold, smooth enough for 9 coefficients) to SH. The threshold is chosen per map from a
  few candidates by the irradiance error they give (see :class:`SamplerConfig`). With
  ``SamplerConfig.glossy_shininess`` set, the remainder also gets a glossy residual (its
  specular part, prefiltered for that Phong exponent: :mod:`lighting.glossy`) and the
  threshold is chosen by the irradiance and specular errors together.
- ``"hybrid_fast"`` — the hybrid's split without its search and fits, for live use
  (:func:`hybrid_fast`): on a coarse grid of cells that keep their energy centroids (from
  the map's texels or the ball's pixels), the radiance above a fixed multiple of the map's
  mean goes to lights, one per region of a *moment cut* (regions split where the energy is
  most spread out, so one compact source is one light at its exact centroid), the rest to
  SH and, with ``SamplerConfig.glossy_shininess`` set, to a small glossy residual. Sampled
  straight from the pixels of a mirror-ball frame by :class:`BallLightSampler`, 64 lights
  in about 0.5 ms on one core.

Colours follow the LightSet convention (radiance already multiplied by solid angle), so
``E(n) = sum_k max(0, n . l_k) L_k + E_sh(n)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from . import _kernels
from .envmap import (
    EnvironmentMap,
    direction_to_latlong,
    latlong_to_direction,
    resample_latlong,
    texel_directions,
    texel_solid_angles,
)
from .lights import GlossyResidual, LightSet

METHODS = ("ll", "ca", "median_cut", "sh", "hybrid", "hybrid_fast")
#: Methods :class:`BallLightSampler` samples straight from a ball frame's pixels (the others
#: go through an unwrapped map).
PIXEL_METHODS = ("ll", "ca", "hybrid_fast")
#: Methods with no state to keep from frame to frame: a frame's lights depend on that frame
#: only (fixed cells, or a partition that follows the sources), so a temporal sampler
#: passes them through.
STATELESS_METHODS = ("ll", "ca", "sh", "hybrid_fast")

_LUMA = np.array([0.2126, 0.7152, 0.0722])
# Clamped-cosine convolution weights per SH band (Ramamoorthi and Hanrahan 2001).
_A_HAT = np.array([np.pi] + [2 * np.pi / 3] * 3 + [np.pi / 4] * 5)


@dataclass(frozen=True)
class SamplerConfig:
    """Settings shared by the samplers.

    Attributes
    ----------
    work_height : int
        Maps are brought to this height (solid-angle-weighted averaging, never upsampled)
        before sampling; 0 keeps the map as is.
    ca_axis : (3,) float
        For CA on a lat-long map: the direction from the (virtual) ball toward its camera.
    median_cut_by_extent : bool
        Median cut splits next the region with the largest energy x angular extent^2
        (the irradiance error of a point light grows with both); False: the largest energy,
        closest to Debevec's equal-energy regions.
    first_moment : bool
        Median-cut lights carry their region's first moment: a light's colour is the
        region's vector sum of radiance x solid angle x direction projected on the light's
        direction, which makes the irradiance exact for every normal that sees the whole
        region. False (the default): the plain sum of radiance x solid angle (Debevec),
        which is the better of the two over the normals that see a region only in part:
        measured on 60 maps of :func:`datasets_synth.environment.hard_environment` and
        the 4 shared real probes at 16 lights, the worst irradiance error is 5.9 % against
        8.8 % with True (lower on 58 of the 64 maps), and the relit sphere at 64 lights the
        same within 0.2 dB.
    hybrid_quantiles : tuple of float
        Candidate thresholds of the hybrid, as quantiles of the solid-angle-weighted
        luminance distribution (1.0 = no lights, SH only).
    hybrid_eval_height : int
        The hybrid fits its colours and SH at the texel centres of a map of this height and
        scores its candidates at 1000 or more other normals. The exact irradiance it fits
        and scores against is that of the whole working map, its texels at their energy
        centroids in the full-resolution map (the brightest texels exactly, the rest from
        a copy of twice this height, clipped where the bright ones begin), not of the
        coarse copy: a sun averaged into a coarse texel is off by up to half a texel,
        which capped the hybrid at 1-4 % on maps with a strong sun.
    glossy_shininess : float or None
        The material's Phong exponent n_s (> 0): the hybrid then adds a glossy residual
        prefiltered for it (``LightSet.glossy``), so that the specular term of the part of
        the map that the lights leave out is kept too, and scores each candidate by
        ``sqrt(e_irr^2 + e_spec^2)``: the relative RMS errors of its irradiance and of its
        unclipped specular lobe sum ``G(m)`` over the same spread of directions. None (the
        default): no glossy term, the irradiance error alone. Other methods ignore it.
    glossy_size : int
        Octahedral cells per side of the glossy residual (0: ``8 sqrt(n_s)`` rounded up
        to a multiple of 8, :func:`lighting.glossy.default_size`). Not used by
        ``hybrid_fast`` (``fast_glossy_size``).
    fast_height : int
        ``hybrid_fast``: height of its grid of cells (width twice), even.
    fast_threshold : float
        ``hybrid_fast``: the luminance above which a cell's radiance goes to the lights, in
        multiples of the map's mean luminance (> 0).
    fast_glossy_height : int
        ``hybrid_fast``: the residual is summed to this height (a divisor of
        ``fast_height``) for its glossy term.
    fast_glossy_size : int
        ``hybrid_fast``: octahedral cells per side of its glossy term.
    """

    work_height: int = 64
    ca_axis: tuple = (0.0, 0.0, 1.0)
    median_cut_by_extent: bool = True
    first_moment: bool = False
    hybrid_quantiles: tuple = (0.5, 0.75, 0.9, 0.95, 0.98, 0.99, 0.995, 0.999)
    hybrid_eval_height: int = 16
    glossy_shininess: float | None = None
    glossy_size: int = 0
    fast_height: int = 32
    fast_threshold: float = 1.25
    fast_glossy_height: int = 16
    fast_glossy_size: int = 16

    def __post_init__(self):
        if self.work_height < 0:
            raise ValueError(f"SamplerConfig.work_height: expected >= 0, got {self.work_height}")
        ns = self.glossy_shininess
        if ns is not None and not (np.isfinite(ns) and ns > 0):
            raise ValueError(
                f"SamplerConfig.glossy_shininess: expected None or a finite exponent > 0, got {ns}"
            )
        if self.glossy_size < 0:
            raise ValueError(f"SamplerConfig.glossy_size: expected >= 0, got {self.glossy_size}")
        if not all(0 < q <= 1 for q in self.hybrid_quantiles) or not self.hybrid_quantiles:
            raise ValueError("SamplerConfig.hybrid_quantiles: expected values in (0, 1]")
        fh, gh = self.fast_height, self.fast_glossy_height
        if not (_is_int(fh) and fh >= 2 and fh % 2 == 0):
            raise ValueError(
                f"SamplerConfig.fast_height: expected an even integer >= 2, got {fh!r}"
            )
        if not (_is_int(gh) and 1 <= gh <= fh and fh % gh == 0):
            raise ValueError(
                f"SamplerConfig.fast_glossy_height: expected a divisor of fast_height ({fh}), got {gh!r}"
            )
        if not (_is_int(self.fast_glossy_size) and self.fast_glossy_size >= 1):
            raise ValueError(
                f"SamplerConfig.fast_glossy_size: expected an integer >= 1, got {self.fast_glossy_size!r}"
            )
        t = self.fast_threshold
        if isinstance(t, bool) or not (isinstance(t, int | float) and np.isfinite(t) and t > 0):
            raise ValueError(f"SamplerConfig.fast_threshold: expected a number > 0, got {t!r}")


def _is_int(v) -> bool:
    return isinstance(v, int | np.integer) and not isinstance(v, bool)


def _check_k(k, n_texels: int, method: str) -> int:
    if isinstance(k, bool) or not isinstance(k, int | np.integer):
        raise TypeError(f"k: expected an integer number of lights, got {type(k).__name__}")
    k = int(k)
    if method == "sh":
        return k
    if k <= 0:
        raise ValueError(f"k: expected a positive number of lights, got {k}")
    if k > n_texels:
        raise ValueError(f"k: expected at most {n_texels} lights (the map's texels), got {k}")
    return k


def _work_map(env: EnvironmentMap, cfg: SamplerConfig) -> EnvironmentMap:
    if cfg.work_height and env.height > cfg.work_height:
        return env.downsampled(cfg.work_height)
    return env


def _as_env(source) -> EnvironmentMap:
    if isinstance(source, EnvironmentMap):
        return source
    env = getattr(source, "env", None)  # UnwrappedBall
    if isinstance(env, EnvironmentMap):
        return env
    raise TypeError(
        f"source: expected an EnvironmentMap or an UnwrappedBall, got {type(source).__name__}"
    )


def sample_lights(source, k: int, method: str = "hybrid", cfg: SamplerConfig | None = None):
    """Sample ``k`` lights (and / or SH) from an environment.

    Parameters
    ----------
    source : EnvironmentMap or UnwrappedBall
        The environment (lat-long). For frames of a mirror ball use
        :class:`BallLightSampler` (which samples LL / CA straight on the ball pixels and
        precomputes everything once per ball geometry).
    k : int
        Number of point lights, 1 <= k <= texels of the working map (ignored by ``"sh"``).
    method : {"ll", "ca", "median_cut", "sh", "hybrid", "hybrid_fast"}
    cfg : SamplerConfig, optional

    Returns
    -------
    LightSet
    """
    cfg = cfg or SamplerConfig()
    env = _as_env(source)
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    if method == "hybrid_fast":
        return hybrid_fast(env, k, cfg)
    fine = env
    env = _work_map(env, cfg)
    k = _check_k(k, env.height * env.width, method)
    if method == "ll":
        return _ll_lights(env, k)
    if method == "ca":
        return _ca_lights(env, k, cfg.ca_axis)
    if method == "median_cut":
        return median_cut(env, k, by_extent=cfg.median_cut_by_extent, first_moment=cfg.first_moment)
    if method == "sh":
        return LightSet(np.zeros((0, 3)), np.zeros((0, 3)), sh=sh_irradiance_coeffs(env))
    return hybrid(env, k, cfg, fine=fine)


# ---------------------------------------------------------------------------------------------
# Cell samplers (LL, CA) on a lat-long map.


def ll_grid(k: int) -> tuple[int, int]:
    """(rows, cols) of the LL grid for k cells: the factor pair of k closest to cols = 2 rows."""
    best = (1, k)
    for r in range(1, k + 1):
        if k % r == 0:
            c = k // r
            if abs(np.log(c / (2 * r))) < abs(np.log(best[1] / (2 * best[0]))):
                best = (r, c)
    return best


def ca_grid(k: int) -> tuple[int, int]:
    """(rings, sectors) of the CA grid for k cells: the factor pair closest to sectors = 4 rings."""
    best = (1, k)
    for r in range(1, k + 1):
        if k % r == 0:
            c = k // r
            if abs(np.log(c / (4 * r))) < abs(np.log(best[1] / (4 * best[0]))):
                best = (r, c)
    return best


def _cells_to_lights(data, omega, dirs, cell, n_cells, centers=None) -> LightSet:
    """Lights from a texel -> cell labelling: colour = sum L Omega, direction = the cell's
    centre (given) or its solid-angle-weighted mean direction."""
    lw = data.reshape(-1, 3).astype(np.float64) * omega.reshape(-1, 1)
    col = np.stack([np.bincount(cell, lw[:, c], n_cells) for c in range(3)], axis=1)
    if centers is None:
        dw = dirs.reshape(-1, 3) * omega.reshape(-1, 1)
        centers = np.stack([np.bincount(cell, dw[:, c], n_cells) for c in range(3)], axis=1)
    centers = centers / np.maximum(np.linalg.norm(centers, axis=1, keepdims=True), 1e-12)
    return LightSet(centers, col)


def ll_cells(height: int, k: int):
    """LL cell of every texel of an H x 2H map, and the cells' centre directions (k, 3)."""
    rows, cols = ll_grid(k)
    w = 2 * height
    i = (np.arange(height) * rows) // height
    j = (np.arange(w) * cols) // w
    cell = (i[:, None] * cols + j[None, :]).reshape(-1)
    vc, uc = np.mgrid[0:rows, 0:cols].astype(np.float64) + 0.5
    centers = latlong_to_direction(uc * w / cols, vc * height / rows, w, height).reshape(-1, 3)
    return cell, centers


def _ll_lights(env: EnvironmentMap, k: int) -> LightSet:
    rows, cols = ll_grid(k)
    if rows > env.height or cols > env.width:
        raise ValueError(
            f"k: an LL grid of {rows}x{cols} cells does not fit a {env.height}x{env.width} map"
        )
    cell, centers = ll_cells(env.height, k)
    return _cells_to_lights(env.data, env.solid_angles(), None, cell, k, centers)


def _axis_frame(axis) -> np.ndarray:
    a = np.asarray(axis, np.float64).reshape(3)
    if not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-9:
        raise ValueError(f"ca_axis: expected a non-zero direction, got {axis!r}")
    a = a / np.linalg.norm(a)
    helper = np.array([0.0, 1.0, 0.0]) if abs(a[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(helper, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    return np.stack([e1, e2, a])


def ca_cells_from_directions(dirs: np.ndarray, k: int, axis) -> np.ndarray:
    """CA cell of world directions (..., 3) for a ball whose camera lies along ``axis``:
    ring from the ball-image radius sin(angle(N, axis)) of the reflecting normal, sector
    from the angle about the image centre."""
    rings, sectors = ca_grid(k)
    frame = _axis_frame(axis)
    d = np.asarray(dirs, np.float64).reshape(-1, 3)
    n = d + frame[2]
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    loc = n @ frame.T
    rho = np.hypot(loc[:, 0], loc[:, 1])
    psi = np.mod(np.arctan2(loc[:, 1], loc[:, 0]), 2 * np.pi)
    ring = np.minimum((rho * rings).astype(np.int64), rings - 1)
    sector = np.minimum((psi / (2 * np.pi) * sectors).astype(np.int64), sectors - 1)
    return ring * sectors + sector


def _ca_lights(env: EnvironmentMap, k: int, axis) -> LightSet:
    cell = ca_cells_from_directions(env.directions(), k, axis)
    return _cells_to_lights(env.data, env.solid_angles(), env.directions(), cell, k)


# ---------------------------------------------------------------------------------------------
# Median cut.


def _luminance(data: np.ndarray) -> np.ndarray:
    return np.asarray(data, np.float64) @ _LUMA


def median_cut_regions(env: EnvironmentMap, k: int, *, by_extent: bool = True) -> np.ndarray:
    """(k, 4) int64 rectangles [r0, r1) x [c0, c1) of the median-cut partition of ``env``."""
    energy = _luminance(env.data) * env.solid_angles()
    theta = (np.arange(env.height) + 0.5) * np.pi / env.height
    return _kernels.median_cut_regions(
        np.ascontiguousarray(energy), int(k), np.sin(theta), by_extent
    )


def _regions_to_lights(data, omega, dirs, regions, first_moment: bool) -> LightSet:
    """One light per region at its energy centroid (luminance-weighted mean direction)."""
    h, w = omega.shape
    label = np.empty((h, w), np.int64)
    for q, (r0, r1, c0, c1) in enumerate(regions):
        label[r0:r1, c0:c1] = q
    label = label.reshape(-1)
    n = len(regions)
    lw = data.reshape(-1, 3).astype(np.float64) * omega.reshape(-1, 1)
    lum = lw @ _LUMA
    d = dirs.reshape(-1, 3)
    centroid = np.stack([np.bincount(label, lum * d[:, c], n) for c in range(3)], axis=1)
    norm = np.linalg.norm(centroid, axis=1, keepdims=True)
    # Dark regions: the solid-angle-weighted mean direction.
    geo = np.stack([np.bincount(label, omega.reshape(-1) * d[:, c], n) for c in range(3)], axis=1)
    use_geo = norm[:, 0] <= 1e-300
    centroid[use_geo] = geo[use_geo]
    u = centroid / np.maximum(np.linalg.norm(centroid, axis=1, keepdims=True), 1e-300)
    if first_moment:
        # Per channel: (sum L Omega d) . u.
        proj = d @ np.eye(3)  # (T, 3)
        col = np.zeros((n, 3))
        for c in range(3):
            m = np.stack([np.bincount(label, lw[:, c] * proj[:, a], n) for a in range(3)], axis=1)
            col[:, c] = np.sum(m * u, axis=1)
        col = np.maximum(col, 0)
    else:
        col = np.stack([np.bincount(label, lw[:, c], n) for c in range(3)], axis=1)
    return LightSet(u, col)


def median_cut(
    env: EnvironmentMap, k: int, *, by_extent: bool = True, first_moment: bool = True
) -> LightSet:
    """Median-cut lights of a lat-long map (see :class:`SamplerConfig` for the options)."""
    k = _check_k(k, env.height * env.width, "median_cut")
    regions = median_cut_regions(env, k, by_extent=by_extent)
    return _regions_to_lights(env.data, env.solid_angles(), env.directions(), regions, first_moment)


# ---------------------------------------------------------------------------------------------
# Spherical harmonics.


def sh_basis(n: np.ndarray) -> np.ndarray:
    """(N, 9) real SH basis of unit vectors (N, 3) (same constants and order as
    ``lighting._reference.sh_basis_reference``, which the tests compare against)."""
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    out = np.empty((len(n), 9))
    out[:, 0] = 0.282095
    out[:, 1] = 0.488603 * y
    out[:, 2] = 0.488603 * z
    out[:, 3] = 0.488603 * x
    out[:, 4] = 1.092548 * x * y
    out[:, 5] = 1.092548 * y * z
    out[:, 6] = 0.315392 * (3 * z * z - 1)
    out[:, 7] = 1.092548 * x * z
    out[:, 8] = 0.546274 * (x * x - y * y)
    return out


def sh_project(env: EnvironmentMap) -> np.ndarray:
    """(9, 3) float64 radiance SH coefficients L_lm = sum_t L_t Y_lm(d_t) Omega_t."""
    y = sh_basis(env.directions().reshape(-1, 3))
    lw = env.data.reshape(-1, 3).astype(np.float64) * env.solid_angles().reshape(-1, 1)
    return y.T @ lw


def sh_irradiance_coeffs(env: EnvironmentMap) -> np.ndarray:
    """(9, 3) float32 irradiance SH coefficients (radiance convolved with the clamped
    cosine: E_lm = A_l L_lm), as ``LightSet.sh`` wants them."""
    return (_A_HAT[:, None] * sh_project(env)).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Hybrid: bright sources as lights, the rest as SH.


def split_at_threshold(env: EnvironmentMap, threshold: float):
    """(residual, excess) maps: every texel's colour scaled so its luminance is at most
    ``threshold`` (residual), and what is above (excess = data - residual)."""
    lum = _luminance(env.data)
    scale = np.where(lum > threshold, threshold / np.maximum(lum, 1e-300), 1.0)
    residual = (env.data * scale[..., None]).astype(np.float32)
    excess = np.maximum(env.data - residual, 0)
    return EnvironmentMap(residual), EnvironmentMap(excess)


def fit_lights_and_sh(
    directions: np.ndarray, normals: np.ndarray, target: np.ndarray, *, with_sh: bool = True
):
    """Colours >= 0 of fixed light directions (and 9 free SH coefficients) that best fit a
    target irradiance in the least-squares sense.

    ``E(n) = sum_k max(0, n . l_k) C_k + sum_i s_i Y_i(n)`` is linear in C and s; the SH
    columns are projected out, the colours solved by non-negative least squares on the
    rest, then the SH by ordinary least squares.

    Parameters
    ----------
    directions : (K, 3) float
        Unit light directions.
    normals : (N, 3) float
        Unit normals where the target is known (N well above K + 9).
    target : (N, 3) float
        Irradiance to fit, RGB.

    Returns
    -------
    colors : (K, 3) float64
    sh : (9, 3) float64 or None
    residual : float
        Relative RMS of the fit.
    """
    from scipy.optimize import nnls

    normals = np.asarray(normals, np.float64)
    target = np.asarray(target, np.float64)
    a_l = np.maximum(normals @ np.asarray(directions, np.float64).T, 0)
    colors = np.zeros((a_l.shape[1], 3))
    sh = None
    if with_sh:
        a_s = sh_basis(normals)
        q, _ = np.linalg.qr(a_s)
        a_lp = a_l - q @ (q.T @ a_l)
        t_p = target - q @ (q.T @ target)
    else:
        a_lp, t_p = a_l, target
    for c in range(3):
        if a_l.shape[1]:
            colors[:, c], _ = nnls(a_lp, t_p[:, c], maxiter=50 * a_l.shape[1])
    if with_sh:
        sh, *_ = np.linalg.lstsq(a_s, target - a_l @ colors, rcond=None)
    est = a_l @ colors + (sh_basis(normals) @ sh if with_sh else 0)
    return colors, sh, relative_rms(est, target)


def fit_sh_to(lights: LightSet, normals: np.ndarray, target: np.ndarray) -> LightSet:
    """``lights`` with its SH term replaced by the least-squares fit of 9 coefficients to
    ``target - (the point lights' irradiance)`` at ``normals`` ((N, 3) unit; target (N, 3)
    irradiance, N well above 9). Directions, colours and any glossy term are kept."""
    from dataclasses import replace

    normals = np.asarray(normals, np.float64)
    point = np.maximum(normals @ lights.directions.T.astype(np.float64), 0)
    rest = np.asarray(target, np.float64) - point @ lights.colors.astype(np.float64)
    sh, *_ = np.linalg.lstsq(sh_basis(normals), rest, rcond=None)
    return replace(lights, sh=sh.astype(np.float32))


def hybrid_thresholds(env: EnvironmentMap, quantiles) -> np.ndarray:
    """Luminance thresholds at the given quantiles of the solid-angle-weighted luminance."""
    lum = _luminance(env.data).reshape(-1)
    w = env.solid_angles().reshape(-1)
    order = np.argsort(lum)
    cw = np.cumsum(w[order])
    cw /= cw[-1]
    idx = np.searchsorted(cw, np.asarray(quantiles, np.float64), side="left")
    return lum[order][np.minimum(idx, len(lum) - 1)]


class GlossyScore:
    """The specular half of the hybrid's score when a glossy residual is wanted.

    The unclipped lobe sum ``G(m) = (n_s + 2) / (2 pi) sum_t max(0, m . l_t)^n_s L_t
    Omega_t`` of the whole map is computed once at ``directions``; a candidate (lights for
    the excess above a threshold, glossy residual for the rest) reproduces it exactly but
    for the difference between its lights' lobe sum and the excess's, so its specular error
    is ``rms(G_lights - G_excess) / rms(G_map)``.

    Parameters
    ----------
    env : EnvironmentMap
        The working map.
    shininess : float
        n_s > 0.
    directions : (P, 3) float
        Unit mirror directions to score at.
    """

    def __init__(self, env: EnvironmentMap, shininess: float, directions: np.ndarray):
        from .glossy import prefilter_lobe

        self._prefilter = prefilter_lobe
        self.shininess = float(shininess)
        self.directions = np.asarray(directions, np.float64).reshape(-1, 3)
        self._dirs = env.directions().reshape(-1, 3)
        self.full = prefilter_lobe(self.directions, self._dirs, _texel_power(env), shininess)
        self._den = float(np.sqrt(np.mean(self.full.astype(np.float64) ** 2)))

    def excess_sum(self, excess: EnvironmentMap) -> np.ndarray:
        """(P, 3) float32 lobe sum of an excess map (same grid as the working map)."""
        return self._prefilter(self.directions, self._dirs, _texel_power(excess), self.shininess)

    def error(self, lights: LightSet, excess_sum: np.ndarray) -> float:
        """Relative RMS specular error of ``lights`` standing for an excess map."""
        if self._den <= 0:
            return 0.0
        g = self._prefilter(self.directions, lights.directions, lights.colors, self.shininess)
        diff = g.astype(np.float64) - excess_sum
        return float(np.sqrt(np.mean(diff**2)) / self._den)


def _texel_power(env: EnvironmentMap) -> np.ndarray:
    """(H W, 3) float64 radiance x solid angle of every texel."""
    return env.data.reshape(-1, 3).astype(np.float64) * env.solid_angles().reshape(-1, 1)


def _centroid_directions(env: EnvironmentMap, fine: EnvironmentMap | None) -> np.ndarray:
    """(H, W, 3) float64 unit direction of each texel's energy (luminance) centroid in
    ``fine``, the full-resolution map ``env`` was averaged down from (area-weighted, as
    :meth:`EnvironmentMap.downsampled`); the texel centre where ``fine`` is None or dark."""
    d = env.directions()
    if fine is None or fine is env or fine.height <= env.height:
        return d
    lum = _luminance(fine.data)
    m = resample_latlong(lum[..., None] * fine.directions(), env.height).astype(np.float64)
    norm = np.linalg.norm(m, axis=-1, keepdims=True)
    return np.where(norm > 1e-30, m / np.maximum(norm, 1e-300), d)


def _split_exact_irradiance(
    env: EnvironmentMap, dirs: np.ndarray, normals: np.ndarray, coarse_height: int
) -> np.ndarray:
    """(N, 3) exact irradiance of ``env`` (texels at ``dirs``) at ``normals``, in two parts:
    the radiance above the 0.98 quantile of the luminance exactly, texel by texel, and the
    rest (the map clipped there: bounded, so averaging it loses little) from a copy of
    ``coarse_height``."""
    t = float(hybrid_thresholds(env, [0.98])[0])
    residual, excess = split_at_threshold(env, t)
    lw = _texel_power(excess)
    on = lw.max(axis=1) > 0
    out = np.maximum(normals @ dirs.reshape(-1, 3)[on].T, 0) @ lw[on]
    return out + exact_irradiance(residual.downsampled(min(env.height, coarse_height)), normals)


def hybrid(env: EnvironmentMap, k: int, cfg: SamplerConfig | None = None, *, fine=None) -> LightSet:
    """K lights for the bright part of ``env`` plus SH (and optionally glossy) for the rest.

    For each candidate threshold (``cfg.hybrid_quantiles`` of the solid-angle-weighted
    luminance) the map splits into an excess above the threshold and a clipped residual;
    the light directions are the energy centroids of a median cut of the excess (the bright
    sources). Two colourings are tried for each: (a) first-moment colours of the excess with
    the SH of the residual, and (b) colours (>= 0) and 9 SH coefficients fitted jointly to the
    exact irradiance of the map over the texel normals of a coarse map
    (``cfg.hybrid_eval_height``; :func:`fit_lights_and_sh`). The candidate with the smallest
    irradiance error on a second, held-out set of normals wins. ``fine``: the
    full-resolution map ``env`` was averaged down from (as :func:`sample_lights` passes
    it): each texel's light and its share of the exact irradiance sit at its energy
    centroid there rather than at its centre.

    With ``cfg.glossy_shininess`` set, each candidate's score also counts its specular error
    (:class:`GlossyScore`, over the same held-out directions taken as mirror directions),
    ``sqrt(e_irr^2 + e_spec^2)``, and the winner carries the glossy residual of its clipped
    residual map (:func:`lighting.glossy.glossy_residual`). Fitted colours (b) move energy
    between lights and SH to fit the irradiance, which the specular term does not follow,
    so a third colouring is tried: (c) the first-moment colours of (a) with the 9 SH
    coefficients fitted to the rest of the irradiance (:func:`fit_sh_to`; the SH term has
    no specular part, so this corrects the diffuse alone).
    """
    cfg = cfg or SamplerConfig()
    k = _check_k(k, env.height * env.width, "hybrid")
    # At least 4 fitted normals per unknown (K colours + 9 SH) against over-fitting.
    h_need = int(np.ceil(np.sqrt(4 * (k + 9) / 2)))
    h_eval = max(4, min(max(cfg.hybrid_eval_height, h_need), env.height))
    centroids = _centroid_directions(env, fine)
    fit_normals = texel_directions(h_eval).reshape(-1, 3)
    fit_target = _split_exact_irradiance(env, centroids, fit_normals, 2 * h_eval)
    check_normals = fibonacci_sphere(max(1000, 4 * (k + 9)))
    check_target = _split_exact_irradiance(env, centroids, check_normals, 2 * h_eval)
    thresholds = np.unique(hybrid_thresholds(env, cfg.hybrid_quantiles))
    spec = None
    if cfg.glossy_shininess is not None:
        spec = GlossyScore(env, cfg.glossy_shininess, check_normals)
    best, best_err, best_residual = None, np.inf, None
    for t in thresholds:
        residual, excess = split_at_threshold(env, float(t))
        sh_res = sh_irradiance_coeffs(residual)
        if excess.data.max() <= 0:
            cands = [LightSet(np.zeros((0, 3)), np.zeros((0, 3)), sh=sh_res)]
        else:
            regions = median_cut_regions(excess, k, by_extent=cfg.median_cut_by_extent)
            moment = _regions_to_lights(
                excess.data, excess.solid_angles(), centroids, regions, True
            )
            keep = moment.colors.max(axis=1) > 0
            cands = [LightSet(moment.directions[keep], moment.colors[keep], sh=sh_res)]
            dirs = moment.directions[keep]
            colors, sh, _ = fit_lights_and_sh(dirs, fit_normals, fit_target)
            on = colors.max(axis=1) > 0
            cands.append(LightSet(dirs[on], colors[on], sh=sh))
        if spec is not None:
            # (c) first-moment colours, SH fitted to the rest of the irradiance.
            cands.append(fit_sh_to(cands[0], fit_normals, fit_target))
        excess_spec = None if spec is None else spec.excess_sum(excess)
        for ls in cands:
            err = relative_rms(light_irradiance(ls, check_normals), check_target)
            if spec is not None:
                err = float(np.hypot(err, spec.error(ls, excess_spec)))
            if err < best_err:
                best, best_err, best_residual = ls, err, residual
    if spec is not None:
        from dataclasses import replace

        from .glossy import glossy_residual

        g = glossy_residual(best_residual, cfg.glossy_shininess, size=cfg.glossy_size)
        best = replace(best, glossy=g)
    return best


# ---------------------------------------------------------------------------------------------
# The fast hybrid: one split, a moment cut, SH and a small glossy term, no fitting.


class _FastGrid:
    """The tables of ``hybrid_fast`` for one grid (everything but the frame's values).

    Attributes
    ----------
    height : int
        Grid rows H (2H columns).
    omega : (H, 2H) float64
        Solid angle of each cell.
    directions : (C, 3) float64
        Cell centres, C = 2 H^2, row-major.
    sh_rows : (9, C) float64
        ``A_l Y_lm`` at the cell centres: ``sh_rows @ power`` is the irradiance SH of a
        grid of per-cell powers.
    vertices : (V, 3) float32
        Octahedral vertices of the glossy term (``fast_glossy_size`` cells a side).
    glossy_dirs : (G, 3) float32
        Centres of the coarser grid the residual is summed to for the glossy term.
    """

    def __init__(self, height: int, glossy_height: int, glossy_size: int):
        from .glossy import octahedral_vertex_directions

        self.height, self.glossy_height, self.glossy_size = height, glossy_height, glossy_size
        self.omega = texel_solid_angles(height)
        self.directions = texel_directions(height).reshape(-1, 3)
        self.sh_rows = np.ascontiguousarray(_A_HAT[:, None] * sh_basis(self.directions).T)
        self.vertices = np.ascontiguousarray(
            octahedral_vertex_directions(glossy_size).reshape(-1, 3), np.float32
        )
        self.glossy_dirs = np.ascontiguousarray(
            texel_directions(glossy_height).reshape(-1, 3), np.float32
        )

    def cells_of(self, dirs: np.ndarray) -> np.ndarray:
        """(N,) int32 cell of each unit direction (N, 3)."""
        h = self.height
        u, v = direction_to_latlong(dirs, 2 * h, h)
        row = np.minimum(v.astype(np.int64), h - 1)
        col = np.minimum(u.astype(np.int64), 2 * h - 1)
        return (row * 2 * h + col).astype(np.int32)

    def lights(self, power, moment, k: int, cfg: SamplerConfig) -> LightSet:
        """The light set of a grid of per-cell powers (C, 3) and luminance moments (C, 3)."""
        h = self.height
        mean = float(np.sum(power @ _LUMA)) / (4 * np.pi)
        colors, moments, residual = _kernels.split_region_sums(
            np.ascontiguousarray(power.reshape(h, 2 * h, 3)),
            np.ascontiguousarray(moment.reshape(h, 2 * h, 3)),
            self.omega,
            cfg.fast_threshold * mean,
            int(k),
        )
        norm = np.sqrt(np.sum(moments * moments, axis=1))
        keep = (norm > 0) & (colors.max(axis=1) > 0)
        dirs = moments[keep] / norm[keep, None]
        sh = (self.sh_rows @ residual.reshape(-1, 3)).astype(np.float32)
        glossy = None
        if cfg.glossy_shininess is not None:
            g, f = self.glossy_height, h // self.glossy_height
            coarse = residual.reshape(g, f, 2 * g, f, 3).sum(axis=(1, 3)).reshape(-1, 3)
            tex = np.ascontiguousarray(
                np.concatenate([self.glossy_dirs, coarse.astype(np.float32)], axis=1).T
            )
            out = np.zeros((len(self.vertices), 3), np.float32)
            _kernels.glossy_prefilter_serial(self.vertices, tex, float(cfg.glossy_shininess), out)
            s = self.glossy_size + 1
            glossy = GlossyResidual(float(cfg.glossy_shininess), out.reshape(s, s, 3))
        return LightSet(dirs, colors[keep], sh=sh, glossy=glossy)


_FAST_GRIDS: dict = {}


def _fast_grid(cfg: SamplerConfig) -> _FastGrid:
    key = (cfg.fast_height, cfg.fast_glossy_height, cfg.fast_glossy_size)
    if key not in _FAST_GRIDS:
        _FAST_GRIDS[key] = _FastGrid(*key)
    return _FAST_GRIDS[key]


def hybrid_fast(source, k: int, cfg: SamplerConfig | None = None) -> LightSet:
    """At most ``k`` lights for the bright part of a map, SH (and a glossy term) for the rest:
    the hybrid's split at one threshold, with no search and no fitting.

    1. The map's power (radiance x solid angle) is summed into the cells of a
       ``cfg.fast_height`` x 2 ``fast_height`` grid, each with its luminance moment (the sum
       of luminance x solid angle x direction over its texels), which puts a light at a
       source's energy centroid, not at its cell's centre.
    2. Each cell's radiance above ``cfg.fast_threshold`` times the map's mean luminance is
       its excess, the rest its residual (as :func:`split_at_threshold`).
    3. The excess is partitioned by a *moment cut*
       (:func:`lighting._kernels.hybrid.moment_cut_regions`): the region whose energy is most spread
       out (``energy - |moment|``) is split next, where its halves are least spread, so a
       compact source ends up alone in its region whatever its size, and the lights go where
       the excess is broad. Each region is one light: its excess power (RGB) at its energy
       centroid; fewer than ``k`` when the excess is that compact.
    4. The residual's irradiance is its 9 SH coefficients; with ``cfg.glossy_shininess`` its
       specular term is prefiltered too (summed to ``cfg.fast_glossy_height`` rows, on an
       octahedral map of ``cfg.fast_glossy_size`` cells a side: about 0.1 ms).

    Measured on 60 maps of :func:`datasets_synth.environment.hard_environment` and the 4
    shared real probes (``hullsplat bench lighting``): the worst irradiance error at 16
    lights is 0.68 % (the hybrid's 0.72 %), and a diffuse + Phong-32 sphere relit by 64
    lights and the glossy term is 47 dB or more from every texel of the map as a light
    (LL: 19.6 dB, median cut 30.3 dB, the hybrid with its glossy residual 41.9 dB).

    Parameters
    ----------
    source : EnvironmentMap or UnwrappedBall
        The map, at any height (a height that is not a multiple of ``fast_height`` is
        averaged down to the nearest that is, or the grid is made as small as the map).
    k : int
        Most point lights, 1 <= k <= cells of the grid.
    cfg : SamplerConfig, optional

    Returns
    -------
    LightSet
    """
    cfg = cfg or SamplerConfig()
    env = _as_env(source)
    if env.height < cfg.fast_height:
        from dataclasses import replace

        h = max(2, env.height - env.height % 2)
        g = max(d for d in range(1, h + 1) if h % d == 0 and d <= cfg.fast_glossy_height)
        cfg = replace(cfg, fast_height=h, fast_glossy_height=g)
        if env.height != h:
            env = env.downsampled(h)
    grid = _fast_grid(cfg)
    h = grid.height
    k = _check_k(k, 2 * h * h, "hybrid_fast")
    if env.height % h:
        env = env.downsampled(h * (env.height // h))
    f = env.height // h
    lw = env.data.astype(np.float64) * env.solid_angles()[..., None]
    lum = lw @ _LUMA
    m = lum[..., None] * env.directions()
    power = lw.reshape(h, f, 2 * h, f, 3).sum(axis=(1, 3)).reshape(-1, 3)
    moment = m.reshape(h, f, 2 * h, f, 3).sum(axis=(1, 3)).reshape(-1, 3)
    return grid.lights(power, moment, k, cfg)


# ---------------------------------------------------------------------------------------------
# Irradiance: exact and from a light set.


def exact_irradiance(
    env: EnvironmentMap, normals: np.ndarray, *, chunk_elements: int = 1 << 21
) -> np.ndarray:
    """E(n) = sum over every texel of max(0, n . d) L Omega (the brute-force reference).

    Parameters
    ----------
    env : EnvironmentMap
    normals : (N, 3) float
        Unit normals.
    chunk_elements : int
        Normals are taken in chunks whose (normals x texels) cosine table has at most this
        many float64 entries (the default, 16 MB, keeps a 2000-normal check of a 64 x 128
        map from holding 260 MB at once).

    Returns
    -------
    (N, 3) float64
    """
    d = env.directions().reshape(-1, 3)
    lw = env.data.reshape(-1, 3).astype(np.float64) * env.solid_angles().reshape(-1, 1)
    normals = np.asarray(normals, np.float64).reshape(-1, 3)
    out = np.empty((len(normals), 3))
    chunk = max(1, chunk_elements // len(d))
    for i in range(0, len(normals), chunk):
        cos = normals[i : i + chunk] @ d.T
        out[i : i + chunk] = np.maximum(cos, 0, out=cos) @ lw
    return out


def light_irradiance(lights: LightSet, normals: np.ndarray) -> np.ndarray:
    """(N, 3) float64 irradiance of a LightSet (point lights + clamped SH term)."""
    normals = np.asarray(normals, np.float64).reshape(-1, 3)
    e = np.maximum(normals @ lights.directions.T.astype(np.float64), 0) @ lights.colors.astype(
        np.float64
    )
    if lights.sh is not None:
        e = e + np.maximum(sh_basis(normals) @ lights.sh.astype(np.float64), 0)
    return e


def relative_rms(estimate: np.ndarray, truth: np.ndarray) -> float:
    """sqrt(mean (estimate - truth)^2) / sqrt(mean truth^2) over every element."""
    truth = np.asarray(truth, np.float64)
    den = np.sqrt(np.mean(truth**2))
    if den <= 0:
        return 0.0 if np.allclose(estimate, 0) else np.inf
    return float(np.sqrt(np.mean((np.asarray(estimate, np.float64) - truth) ** 2)) / den)


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) float64 nearly uniform unit vectors (Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    y = 1 - 2 * i / n
    r = np.sqrt(np.maximum(1 - y * y, 0))
    phi = i * np.pi * (3 - np.sqrt(5))
    return np.stack([r * np.cos(phi), y, r * np.sin(phi)], axis=1)


def irradiance_error(
    env: EnvironmentMap, lights: LightSet, n_normals: int = 2000, *, exact: np.ndarray | None = None
) -> float:
    """Relative RMS of a light set's irradiance against the exact irradiance of ``env``
    over ``n_normals`` normals spread evenly on the sphere (:func:`fibonacci_sphere`).

    ``exact``: that exact irradiance, (n_normals, 3) float64, where the caller has it from
    :func:`exact_irradiance` already (when it scores several light sets on one map)."""
    normals = fibonacci_sphere(n_normals)
    if exact is None:
        exact = exact_irradiance(env, normals)
    elif exact.shape != (n_normals, 3):
        raise ValueError(f"exact: expected shape ({n_normals}, 3), got {exact.shape}")
    return relative_rms(light_irradiance(lights, normals), exact)


def brute_force_lights(env: EnvironmentMap, height: int | None = None) -> LightSet:
    """Every texel of ``env`` (downsampled to ``height`` with solid-angle weighting) as one
    light: the reference the sampled lights approximate (shade with it for the truth)."""
    if height is not None and height < env.height:
        env = env.downsampled(height)
    lw = env.data.reshape(-1, 3).astype(np.float64) * env.solid_angles().reshape(-1, 1)
    keep = lw.max(axis=1) > 0
    return LightSet(texel_directions(env.height).reshape(-1, 3)[keep], lw[keep])


__all__ = [
    "METHODS",
    "BallLightSampler",
    "SamplerConfig",
    "sample_lights",
    "median_cut",
    "median_cut_regions",
    "hybrid",
    "hybrid_fast",
    "PIXEL_METHODS",
    "STATELESS_METHODS",
    "fit_sh_to",
    "GlossyScore",
    "sh_basis",
    "sh_project",
    "sh_irradiance_coeffs",
    "exact_irradiance",
    "light_irradiance",
    "relative_rms",
    "irradiance_error",
    "fibonacci_sphere",
    "brute_force_lights",
    "texel_solid_angles",
]


# ---------------------------------------------------------------------------------------------
# Mirror-ball frames.


#: Views of one ball are compared where each shows at least this share of a cell
#: (:meth:`BallLightSampler._check_brightness`), on at least this many cells.
VIEWS_OVERLAP_SHARE = 0.2
VIEWS_MIN_OVERLAP_CELLS = 8
#: Views whose median brightness over the cells both show differs by more than this
#: factor are warned about (a third of a stop).
VIEWS_MAX_GAIN = 1.25


class BallLightSampler:
    """Lights from frames of a mirror ball (one photograph of it, or several from different
    sides), everything that depends only on the geometry precomputed once.

    For ``"ll"`` and ``"ca"`` (the paper's samplers) every usable ball pixel gets its cell
    and its solid angle up front; a frame then costs one weighted pass over the ball's
    pixels (8-bit sRGB decoded through a table on the way). A cell's light has the cell's
    mean radiance over its usable pixels times the cell's full solid angle, at the cell's
    centre direction (LL) or mean direction (CA). ``"hybrid_fast"`` makes the same pass
    into the cells of its grid (``cfg.fast_height``), summing each pixel's luminance moment
    too (so a light sits at its source's centroid on the ball, not at a cell centre), and a
    cell's power is its pixels' sum; the part of a cell they do not show (all of it in the
    blind spots, a share of it at their edges) takes the mean radiance of the cells around
    it, clipped at the frame's threshold (a source is not spread into the unseen); then
    :func:`hybrid_fast` goes on from its step 2 (about 0.5 ms for 64 lights from a
    640x480 frame on one core). For the other methods the frame is unwrapped
    (:class:`lighting.mirrorball.BallUnwrapper`, at ``cfg.work_height``) and the map
    sampled with :func:`sample_lights`.

    Usable pixels: on the ball with all four pixel corners on it (not the rim), outside the
    camera's reflection (``unwrap.occluder_deg``) and the blind spot behind the ball
    (``unwrap.blind_deg``).

    **Several views** of the same ball (``geom`` a sequence; each frame then a sequence of
    one image per view, taken at the same time) fill each other's blind spots: one
    photograph cannot show what lies behind the ball or behind its own camera, two taken
    90 degrees apart show every direction. Each view's pixels are weighted by its share of
    their directions (:func:`lighting.mirrorball.view_shares`: the view that resolves a
    direction better gets more of it, and the shares add up to one), so the pixels of all
    views sum every direction's light once; unwrapped maps are merged with the same shares.
    ``"ca"`` (rings and sectors of one ball's image) takes one view.

    Parameters
    ----------
    geom : BallGeometry or sequence of BallGeometry
        The ball as each view sees it, all in one world.
    k : int
    method : str
    cfg : SamplerConfig, optional
    unwrap : UnwrapConfig, optional
        Masks, clip level and saturation limit (its ``height`` is replaced by
        ``cfg.work_height``); angles it leaves to the geometry are computed for each view
        (``UnwrapConfig.resolved``, where the config has it).
    """

    def __init__(self, geom, k: int, method: str = "ll", cfg=None, unwrap=None):
        from dataclasses import replace

        from .mirrorball import BallUnwrapper, UnwrapConfig, check_ball_views

        if method not in METHODS:
            raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
        geoms = list(geom) if isinstance(geom, (list, tuple)) else [geom]
        if not geoms:
            raise ValueError("geom: expected a ball geometry or a sequence of them, got none")
        if method == "ca" and len(geoms) > 1:
            raise ValueError(
                f"method: 'ca' cells are rings and sectors of one ball image, got {len(geoms)} "
                "views; use 'll', 'hybrid_fast' or an unwrapping method for several"
            )
        check_ball_views(geoms, "geom")  # a ball in one world, or the merge is wrong
        self.cfg = cfg or SamplerConfig()
        base = unwrap or UnwrapConfig()
        # blind spots sized from each view's geometry
        self.unwrap_cfgs = [base.resolved(g) if hasattr(base, "resolved") else base for g in geoms]
        self.unwrap_cfg = self.unwrap_cfgs[0]
        self.geoms = geoms
        self.geom = geoms[0]
        self.method = method
        self.shapes = [(int(g.camera.height), int(g.camera.width)) for g in geoms]
        self.shape = self.shapes[0]
        self._lut = None
        if method not in PIXEL_METHODS:
            h = self.cfg.work_height or self.unwrap_cfg.height
            self.k = _check_k(k, 2 * h * h, method)
            several = len(geoms) > 1  # each view unwrapped unfilled, the merge filled
            self._unwrappers = [
                BallUnwrapper(g, replace(c, height=h, fill=c.fill and not several))
                for g, c in zip(geoms, self.unwrap_cfgs, strict=True)
            ]
            self._texel_shares = None
            if several:
                self._texel_shares = self._shares(
                    texel_directions(h).reshape(-1, 3),
                    [u.valid.reshape(-1) for u in self._unwrappers],
                ).reshape(len(geoms), h, 2 * h)
                # the texels as the cells the views' brightness is compared on
                self._texel_omega = texel_solid_angles(h).reshape(-1)
                self._view_omega = [s.reshape(-1) * self._texel_omega for s in self._texel_shares]
            return
        self._usable_images = []
        views = [self._usable_pixels(v) for v in range(len(geoms))]
        if len(geoms) > 1:
            for v, (d, omega, pix) in enumerate(views):
                usable = [
                    np.ones(len(d), bool) if u == v else self._usable(u, d)
                    for u in range(len(geoms))
                ]
                share = self._shares(d, usable)[v]
                keep = share > 0
                views[v] = (d[keep], (omega * share)[keep], pix[keep])
        if method == "hybrid_fast":
            self._init_fast(k, views)
            return
        # Cells over directions (a fine map partitions the sphere: solid angle and mean
        # direction of every cell) and over pixels.
        fine_h = 128
        fd = texel_directions(fine_h).reshape(-1, 3)
        fo = texel_solid_angles(fine_h).reshape(-1)
        self.k = _check_k(k, 2 * fine_h * fine_h, method)
        if method == "ll":
            rows, cols = ll_grid(self.k)
            fine_cell, centers = ll_cells(fine_h, self.k)

            def pixel_cells(d, pix):
                th = np.arccos(np.clip(d[:, 1], -1, 1))
                ph = np.mod(np.arctan2(d[:, 0], -d[:, 2]) / (2 * np.pi) + 0.5, 1.0)
                cell = np.minimum((th / np.pi * rows).astype(np.int64), rows - 1) * cols
                return cell + np.minimum((ph * cols).astype(np.int64), cols - 1)
        else:
            from .mirrorball import reflection_points

            rings, sectors = ca_grid(self.k)
            circle = self.geom.image_circle()
            w = self.shape[1]

            def ca_cell(px, py):
                rho = np.hypot(px - circle.cx, py - circle.cy) / circle.radius
                psi = np.mod(np.arctan2(py - circle.cy, px - circle.cx), 2 * np.pi)
                ring = np.clip((rho * rings).astype(np.int64), 0, rings - 1)
                sector = np.minimum((psi / (2 * np.pi) * sectors).astype(np.int64), sectors - 1)
                return ring * sectors + sector

            def pixel_cells(d, pix):
                return ca_cell((pix % w).astype(np.float64), (pix // w).astype(np.float64))

            fpix, _, _ = reflection_points(self.geom, fd)
            fine_cell = ca_cell(fpix[:, 0], fpix[:, 1])
            cen = np.stack(
                [np.bincount(fine_cell, fo * fd[:, c], self.k) for c in range(3)], axis=1
            )
            centers = cen / np.maximum(np.linalg.norm(cen, axis=1, keepdims=True), 1e-12)
        self.cell_solid_angle = np.bincount(fine_cell, fo, self.k)
        self.directions = centers.astype(np.float64)
        # Per view: its pixels in image order (one thread reads the frame front to back),
        # and grouped by cell in that order (threads sum whole cells): the same sums either
        # way.
        self._views = []
        self._wsum = np.zeros(self.k)
        self._view_omega = []
        for d, omega, pix in views:
            cell = np.ascontiguousarray(pixel_cells(d, pix), np.int32)
            weight = np.ascontiguousarray(omega, np.float32)
            pix = np.ascontiguousarray(pix, np.int64)
            order = np.argsort(cell, kind="stable")
            by_cell = (
                np.ascontiguousarray(pix[order]),
                np.searchsorted(cell[order], np.arange(self.k + 1)).astype(np.int64),
                np.ascontiguousarray(weight[order]),
            )
            self._views.append((pix, cell, weight, by_cell))
            self._view_omega.append(np.bincount(cell, weight.astype(np.float64), self.k))
            self._wsum += self._view_omega[-1]
        # the lights' directions, checked once (every frame's lights share them)
        self._unit_dirs = LightSet(self.directions, np.zeros((self.k, 3))).directions

    def _usable_pixels(self, v: int):
        """View ``v``'s usable pixels: (M, 3) directions, (M,) solid angles (steradians)
        and (M,) flat indices into its frame, in image order."""
        from .mirrorball import reflected_directions_at

        geom, unwrap = self.geoms[v], self.unwrap_cfgs[v]
        cam = geom.camera
        h, w = self.shapes[v]
        circle = geom.image_circle()
        m = circle.radius + 2
        x0, x1 = max(int(circle.cx - m), 0), min(int(np.ceil(circle.cx + m)) + 1, w)
        y0, y1 = max(int(circle.cy - m), 0), min(int(np.ceil(circle.cy + m)) + 1, h)
        if x1 <= x0 or y1 <= y0:
            which = "" if len(self.geoms) == 1 else f"[{v}]"
            raise ValueError(f"geom{which}: the ball is not inside the probe camera's image")
        ys, xs = np.mgrid[y0:y1, x0:x1].astype(np.float64)
        d, hit = reflected_directions_at(cam, geom.center, geom.radius, xs, ys)
        cy, cx = np.mgrid[y0 : y1 + 1, x0 : x1 + 1].astype(np.float64) - 0.5
        dc, hc = reflected_directions_at(cam, geom.center, geom.radius, cx, cy)
        corners_hit = hc[:-1, :-1] & hc[1:, :-1] & hc[:-1, 1:] & hc[1:, 1:]
        # Solid angle of each pixel: the spherical quad of its corner directions (two
        # triangles, Van Oosterom and Strackee).
        omega = _tri_solid_angle(dc[:-1, :-1], dc[1:, :-1], dc[1:, 1:]) + _tri_solid_angle(
            dc[:-1, :-1], dc[1:, 1:], dc[:-1, 1:]
        )
        to_cam = geom.to_camera()
        ok = hit & corners_hit
        ok &= d @ to_cam < np.cos(np.radians(unwrap.occluder_deg))
        ok &= d @ (-to_cam) < np.cos(np.radians(unwrap.blind_deg))
        pix = ys.astype(np.int64) * w + xs.astype(np.int64)
        usable = np.zeros((h, w), bool)
        usable[y0:y1, x0:x1] = ok
        self._usable_images.append(usable)
        return d[ok], omega[ok], pix[ok]

    def _usable(self, v: int, directions) -> np.ndarray:
        """Whether view ``v`` shows each of ``directions`` (..., 3) in one of its usable
        pixels (the pixel its reflection falls in), so that every view's pixels are
        weighted by the same test that chose them."""
        from .mirrorball import reflection_points

        pix, _, ok = reflection_points(self.geoms[v], directions)
        usable = self._usable_images[v]
        h, w = usable.shape
        x = np.rint(pix[..., 0])
        y = np.rint(pix[..., 1])
        ok &= (x >= 0) & (x < w) & (y >= 0) & (y < h)
        out = np.zeros(ok.shape, bool)
        out[ok] = usable[y[ok].astype(np.int64), x[ok].astype(np.int64)]
        return out

    def _shares(self, directions, usable) -> np.ndarray:
        """(V, N) each view's share of ``directions`` (:func:`~lighting.mirrorball.view_shares`)."""
        from .mirrorball import view_shares

        masks = [(c.occluder_deg, c.blind_deg) for c in self.unwrap_cfgs]
        return view_shares(self.geoms, masks, directions, np.stack(usable))

    def _init_fast(self, k, views) -> None:
        """The tables of ``hybrid_fast``: per view its usable pixels (image order) with
        their cell, solid angle (times the view's share) and direction; the fill of what
        no view shows."""
        grid = _fast_grid(self.cfg)
        self._grid = grid
        n_cells = len(grid.directions)
        self.k = _check_k(k, n_cells, "hybrid_fast")
        self._views = []
        self._view_omega = []
        for dirs, omega, pix in views:
            cell = np.ascontiguousarray(grid.cells_of(dirs), np.int32)
            weight = np.ascontiguousarray(omega, np.float32)
            self._views.append(
                (
                    np.ascontiguousarray(pix, np.int64),
                    cell,
                    weight,
                    np.ascontiguousarray(dirs, np.float32),
                )
            )
            self._view_omega.append(np.bincount(cell, weight.astype(np.float64), n_cells))
        pix_omega = np.sum(self._view_omega, axis=0)
        has = pix_omega > 0
        frac = np.where(has, self._seen_fraction(grid), 0.0)
        cell_omega = grid.omega.reshape(-1)
        # A cell's power is the sum of its pixels' radiance x solid angle (the pixels'
        # corner quads tile what the ball shows, so the sums add up whatever pixels straddle
        # a cell's edge; scaling a cell's mean radiance to the cell's area, as LL does, made
        # a small source up to 10 % too bright or too dim by where it fell, and spread one
        # seen at a blind spot's edge over the blind part of its cell), plus the fill.
        # The rest of a cell: the mean radiance of the cells around it (its own seen share
        # too), each clipped at the frame's threshold (a compact source is not spread into
        # what the ball does not show), over the 16 nearest cells with pixels, weighted by
        # their seen share over (angle^2 + (half a cell)^2).
        self._part = np.nonzero(frac < 0.999)[0]
        self._fill = None
        src = np.nonzero(has)[0]
        if len(self._part) and len(src):
            cos = grid.directions[self._part] @ grid.directions[src].T
            near = np.argsort(-cos, axis=1, kind="stable")[:, :16]
            ang = np.arccos(np.clip(np.take_along_axis(cos, near, axis=1), -1.0, 1.0))
            src = src[near]
            wt = frac[src] / (ang**2 + (0.5 * np.pi / grid.height) ** 2)
            wt /= wt.sum(axis=1, keepdims=True)
            # what the pixels leave of the cell (by their own solid angles: what they sum)
            rest = np.maximum(cell_omega[self._part] - pix_omega[self._part], 0.0)
            self._fill = (src, wt * rest[:, None])
        self._seen_omega = np.maximum(pix_omega, 1e-300)

    def _seen_fraction(self, grid, sub: int = 4) -> np.ndarray:
        """(C,) share of each cell's solid angle that some view's usable pixels show: ``sub``
        x ``sub`` directions a cell (weighted by solid angle), each looked up in the usable
        pixels (:meth:`_usable`)."""
        h = grid.height
        off = (np.arange(sub) + 0.5) / sub
        v = (np.arange(h)[:, None] + off[None, :]).reshape(-1)
        u = (np.arange(2 * h)[:, None] + off[None, :]).reshape(-1)
        vv, uu = np.meshgrid(v, u, indexing="ij")
        d = latlong_to_direction(uu, vv, 2 * h, h)
        ok = np.zeros(vv.shape, bool)
        for view in range(len(self.geoms)):
            ok |= self._usable(view, d)
        wt = np.sin(np.pi * vv / h)
        seen = (ok * wt).reshape(h, sub, 2 * h, sub).sum(axis=(1, 3))
        return (seen / wt.reshape(h, sub, 2 * h, sub).sum(axis=(1, 3))).reshape(-1)

    def _call_fast(self, frames, names) -> LightSet:
        """``hybrid_fast`` lights of checked frames (one per view)."""
        from .mirrorball import srgb8_to_linear_lut

        n_cells = len(self._grid.directions)
        per_view = []
        for arr, name, (pix, cell, weight, dirs) in zip(frames, names, self._views, strict=True):
            if arr.dtype == np.uint8:
                if self._lut is None:
                    self._lut = np.ascontiguousarray(srgb8_to_linear_lut())
                s, n_clip = _kernels.accumulate_moments_u8(
                    np.ascontiguousarray(arr),
                    pix,
                    cell,
                    weight,
                    dirs,
                    n_cells,
                    self._lut,
                    self.unwrap_cfg.clip_level,
                )
                self._check_clipped(n_clip, len(pix), name)
            else:
                arr32 = self._float_frame(arr, name)
                s, n_bad = _kernels.accumulate_moments_f32(arr32, pix, cell, weight, dirs, n_cells)
                if n_bad:
                    from .envmap import check_radiance

                    check_radiance(arr32.reshape(-1, 3)[pix], name)
            per_view.append(s)
        sums = per_view[0] if len(per_view) == 1 else np.sum(per_view, axis=0)
        if len(per_view) > 1:
            cell_omega = self._grid.omega.reshape(-1)
            self._check_brightness(
                [v[:, :3] for v in per_view], self._view_omega, cell_omega, names
            )
        power = sums[:, :3]
        moment = sums[:, 3:]
        if self._fill is not None:
            src, wt = self._fill
            rad = power / self._seen_omega[:, None]  # mean radiance of each cell's seen share
            lum = rad @ _LUMA
            seen = self._seen_omega > 1e-300
            tau = (
                self.cfg.fast_threshold
                * float(np.sum(power @ _LUMA))
                / float(np.sum(self._seen_omega[seen]))
            )
            rad *= np.minimum(1.0, tau / np.maximum(lum, 1e-300))[:, None]
            rest = np.einsum("uj,ujc->uc", wt, rad[src])
            power[self._part] += rest
            moment[self._part] += (rest @ _LUMA)[:, None] * self._grid.directions[self._part]
        return self._grid.lights(power, moment, self.k, self.cfg)

    def _check_brightness(self, sums, view_omega, cell_omega, names) -> None:
        """Warn (once) when the views' radiance disagrees where they show the same cells.

        ``sums``: each view's (C, 3) radiance x solid angle (times its shares) per cell;
        ``view_omega`` each view's (C,) solid angle of them (times its shares);
        ``cell_omega`` (C,) the cells' solid angles. The cells that every view shows over
        at least :data:`VIEWS_OVERLAP_SHARE` of their solid angle are compared: each
        view's mean luminance there over the first view's, the median over those cells.
        Frames of different exposures (a camera's automatic exposure) merge into light
        that is too bright in one view's directions and too dim in another's.
        """
        if getattr(self, "_brightness_warned", False):
            return
        omega = np.asarray(view_omega)
        both = np.all(omega >= VIEWS_OVERLAP_SHARE * cell_omega[None], axis=0)
        lum = np.stack([s @ _LUMA for s in sums]) / np.maximum(omega, 1e-300)
        both &= np.all(lum > 0, axis=0)
        if np.count_nonzero(both) < VIEWS_MIN_OVERLAP_CELLS:
            return
        for v in range(1, len(sums)):
            ratio = float(np.median(lum[v, both] / lum[0, both]))
            if not 1 / VIEWS_MAX_GAIN <= ratio <= VIEWS_MAX_GAIN:
                import warnings

                from .mirrorball import ProbeViewsWarning

                self._brightness_warned = True
                warnings.warn(
                    f"{names[v]}: the ball views differ in brightness where both show the same "
                    f"directions: view {v} is {ratio:.2f} times as bright as view 0 (median "
                    f"over {np.count_nonzero(both)} cells); the views are merged as they are, "
                    "so the light is off: give them frames of the same exposure",
                    ProbeViewsWarning,
                    stacklevel=4,
                )
                return

    @staticmethod
    def _float_frame(arr, name: str) -> np.ndarray:
        if not np.issubdtype(arr.dtype, np.floating):
            raise TypeError(f"{name}: expected uint8 (sRGB) or float (linear HDR), got {arr.dtype}")
        return np.ascontiguousarray(arr, np.float32)

    def _check_clipped(self, n_clip: int, n_pixels: int, name: str) -> None:
        frac = n_clip / max(n_pixels, 1)
        if frac > self.unwrap_cfg.max_clipped_fraction:
            raise ValueError(
                f"{name}: the mirror ball is saturated ({100 * frac:.0f}% of its pixels clipped at 8-bit level {self.unwrap_cfg.clip_level}, more than {100 * self.unwrap_cfg.max_clipped_fraction:.0f}%); lower the exposure or use HDR frames"
            )

    @property
    def n_pixels(self) -> int:
        """Ball pixels used per frame, over every view (LL / CA / hybrid_fast)."""
        return sum(len(view[0]) for view in getattr(self, "_views", ()))

    def _checked_frames(self, frame, name):
        """The frame of each view, checked against its camera, and their names (``name``
        a string, or with several views one per view)."""
        n = len(self.geoms)
        if n == 1:
            frames, names = [np.asarray(frame)], [name]
        else:
            if isinstance(frame, np.ndarray) or len(frame) != n:
                got = f"shape {np.shape(frame)}" if isinstance(frame, np.ndarray) else len(frame)
                raise ValueError(f"{name}: expected {n} frames, one per ball view, got {got}")
            frames = [np.asarray(f) for f in frame]
            names = (
                [f"{name} (view {v})" for v in range(n)] if isinstance(name, str) else list(name)
            )
        for arr, shape, nm in zip(frames, self.shapes, names, strict=True):
            if arr.ndim != 3 or arr.shape[:2] != shape or arr.shape[2] != 3:
                raise ValueError(
                    f"{nm}: expected a {shape[1]}x{shape[0]} RGB frame to match the probe camera, got shape {arr.shape}"
                )
        return frames, names

    def unwrap(self, frame, *, name: str = "frame"):
        """The lat-long map of one frame (a sequence of one image per view for several
        views: their maps merged by the views' shares, then filled where none shows a
        direction): a :class:`lighting.mirrorball.UnwrappedBall`. Unwrapping methods only."""
        from .envmap import EnvironmentMap
        from .mirrorball import UnwrappedBall, fill_masked

        if self.method in PIXEL_METHODS:
            raise ValueError(f"unwrap: method {self.method!r} samples the pixels, not a map")
        frames, names = self._checked_frames(frame, name)
        maps = [u(f, name=n) for u, f, n in zip(self._unwrappers, frames, names, strict=True)]
        if len(maps) == 1:
            return maps[0]
        shares = self._texel_shares
        self._check_brightness(
            [
                m.env.data.reshape(-1, 3) * w[:, None]
                for w, m in zip(self._view_omega, maps, strict=True)
            ],
            self._view_omega,
            self._texel_omega,
            names,
        )
        data = sum(s[..., None] * m.env.data for s, m in zip(shares, maps, strict=True))
        valid = shares.sum(axis=0) > 0
        clipped = np.any([m.clipped & (s > 0) for s, m in zip(shares, maps, strict=True)], axis=0)
        if self.unwrap_cfg.fill:
            data = fill_masked(data, valid)
        return UnwrappedBall(
            EnvironmentMap(np.maximum(data, 0)),
            valid,
            clipped,
            max(m.clipped_fraction for m in maps),
        )

    def __call__(self, frame, *, name: str = "frame") -> LightSet:
        """Lights of one probe frame ((H, W, 3) uint8 sRGB or float linear RGB; with several
        views, a sequence of one such image per view; ``name``, what errors call it, then a
        string or one per view)."""
        from .mirrorball import srgb8_to_linear_lut

        if self.method not in PIXEL_METHODS:
            return sample_lights(self.unwrap(frame, name=name).env, self.k, self.method, self.cfg)
        frames, names = self._checked_frames(frame, name)
        if self.method == "hybrid_fast":
            return self._call_fast(frames, names)
        per_view = []
        for arr, nm, (pix, cell, weight, by_cell) in zip(frames, names, self._views, strict=True):
            if arr.dtype == np.uint8:
                if self._lut is None:
                    self._lut = np.ascontiguousarray(srgb8_to_linear_lut())
                level = self.unwrap_cfg.clip_level
                if numba.get_num_threads() > 1:
                    s, n_clip = _kernels.accumulate_cells_u8(
                        np.ascontiguousarray(arr), *by_cell, self._lut, level
                    )
                else:
                    s, n_clip = _kernels.accumulate_pixels_u8(
                        np.ascontiguousarray(arr), pix, cell, weight, self.k, self._lut, level
                    )
                self._check_clipped(n_clip, len(pix), nm)
            else:
                arr32 = self._float_frame(arr, nm)
                s, n_bad = (
                    _kernels.accumulate_cells_f32(arr32, *by_cell)
                    if numba.get_num_threads() > 1
                    else _kernels.accumulate_pixels_f32(arr32, pix, cell, weight, self.k)
                )
                if n_bad:
                    from .envmap import check_radiance

                    check_radiance(arr32.reshape(-1, 3)[pix], nm)
            per_view.append(s)
        sums = per_view[0] if len(per_view) == 1 else np.sum(per_view, axis=0)
        if len(per_view) > 1:
            self._check_brightness(per_view, self._view_omega, self.cell_solid_angle, names)
        seen = self._wsum > 0
        mean = np.zeros((self.k, 3))
        mean[seen] = sums[seen] / self._wsum[seen, None]
        if not seen.all():
            mean[~seen] = sums.sum(axis=0) / max(self._wsum.sum(), 1e-300)
        colors = np.ascontiguousarray(mean * self.cell_solid_angle[:, None], dtype=np.float32)
        return LightSet._trusted(self._unit_dirs, colors)


def _tri_solid_angle(a, b, c):
    """Solid angle of spherical triangles with unit vertex directions (..., 3)."""
    num = np.abs(np.sum(a * np.cross(b, c), axis=-1))
    den = 1 + np.sum(a * b, axis=-1) + np.sum(b * c, axis=-1) + np.sum(c * a, axis=-1)
    return 2 * np.arctan2(num, den)
