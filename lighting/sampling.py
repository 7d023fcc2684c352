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

Colours follow the LightSet convention (radiance already multiplied by solid angle), so
``E(n) = sum_k max(0, n . l_k) L_k + E_sh(n)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from . import _kernels
from .envmap import EnvironmentMap, latlong_to_direction, texel_directions, texel_solid_angles
from .lights import LightSet

METHODS = ("ll", "ca", "median_cut", "sh", "hybrid")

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
        region. False: the plain sum of radiance x solid angle (Debevec).
    hybrid_quantiles : tuple of float
        Candidate thresholds of the hybrid, as quantiles of the solid-angle-weighted
        luminance distribution (1.0 = no lights, SH only).
    hybrid_eval_height : int
        Map height at which the hybrid scores its candidates against the exact irradiance.
    glossy_shininess : float or None
        The material's Phong exponent n_s (> 0): the hybrid then adds a glossy residual
        prefiltered for it (``LightSet.glossy``), so that the specular term of the part of
        the map that the lights leave out is kept too, and scores each candidate by
        ``sqrt(e_irr^2 + e_spec^2)``: the relative RMS errors of its irradiance and of its
        unclipped specular lobe sum ``G(m)`` over the same spread of directions. None (the
        default): no glossy term, the irradiance error alone. Other methods ignore it.
    glossy_size : int
        Octahedral cells per side of the glossy residual (0: ``8 sqrt(n_s)`` rounded up
        to a multiple of 8, :func:`lighting.glossy.default_size`).
    """

    work_height: int = 64
    ca_axis: tuple = (0.0, 0.0, 1.0)
    median_cut_by_extent: bool = True
    first_moment: bool = True
    hybrid_quantiles: tuple = (0.5, 0.75, 0.9, 0.95, 0.98, 0.99, 0.995, 0.999)
    hybrid_eval_height: int = 16
    glossy_shininess: float | None = None
    glossy_size: int = 0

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
    method : {"ll", "ca", "median_cut", "sh", "hybrid"}
    cfg : SamplerConfig, optional

    Returns
    -------
    LightSet
    """
    cfg = cfg or SamplerConfig()
    env = _as_env(source)
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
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
    return hybrid(env, k, cfg)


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


def hybrid(env: EnvironmentMap, k: int, cfg: SamplerConfig | None = None) -> LightSet:
    """K lights for the bright part of ``env`` plus SH (and optionally glossy) for the rest.

    For each candidate threshold (``cfg.hybrid_quantiles`` of the solid-angle-weighted
    luminance) the map splits into an excess above the threshold and a clipped residual;
    the light directions are the energy centroids of a median cut of the excess (the bright
    sources). Two colourings are tried for each: (a) first-moment colours of the excess with
    the SH of the residual, and (b) colours (>= 0) and 9 SH coefficients fitted jointly to the
    exact irradiance of a coarse copy of the map (``cfg.hybrid_eval_height``) over that copy's
    texel normals (:func:`fit_lights_and_sh`). The candidate with the smallest irradiance
    error on a second, held-out set of normals wins.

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
    coarse = env.downsampled(min(env.height, 2 * h_eval))
    fit_normals = texel_directions(h_eval).reshape(-1, 3)
    fit_target = exact_irradiance(coarse, fit_normals)
    check_normals = fibonacci_sphere(max(1000, 4 * (k + 9)))
    check_target = exact_irradiance(coarse, check_normals)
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
                excess.data, excess.solid_angles(), excess.directions(), regions, True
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


class BallLightSampler:
    """Lights from frames of one mirror ball, everything that depends only on the geometry
    precomputed once.

    For ``"ll"`` and ``"ca"`` (the paper's samplers) every usable ball pixel gets its cell
    and its solid angle up front; a frame then costs one weighted pass over the ball's
    pixels (8-bit sRGB decoded through a table on the way). A cell's light has the cell's
    mean radiance over its usable pixels times the cell's full solid angle, at the cell's
    centre direction (LL) or mean direction (CA). For the other methods the frame is
    unwrapped (:class:`lighting.mirrorball.BallUnwrapper`, at ``cfg.work_height``) and the
    map sampled with :func:`sample_lights`.

    Usable pixels: on the ball with all four pixel corners on it (not the rim), outside the
    camera's reflection (``unwrap.occluder_deg``) and the blind spot behind the ball
    (``unwrap.blind_deg``).

    Parameters
    ----------
    geom : BallGeometry
    k : int
    method : str
    cfg : SamplerConfig, optional
    unwrap : UnwrapConfig, optional
        Masks, clip level and saturation limit (its ``height`` is replaced by
        ``cfg.work_height``).
    """

    def __init__(self, geom, k: int, method: str = "ll", cfg=None, unwrap=None):
        from dataclasses import replace

        from .mirrorball import BallUnwrapper, UnwrapConfig, reflected_directions_at

        if method not in METHODS:
            raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
        self.cfg = cfg or SamplerConfig()
        self.unwrap_cfg = unwrap or UnwrapConfig()
        self.geom = geom
        self.method = method
        cam = geom.camera
        self.shape = (int(cam.height), int(cam.width))
        if method not in ("ll", "ca"):
            h = self.cfg.work_height or self.unwrap_cfg.height
            self.k = _check_k(k, 2 * h * h, method)
            self._unwrapper = BallUnwrapper(geom, replace(self.unwrap_cfg, height=h))
            return
        h, w = self.shape
        circle = geom.image_circle()
        m = circle.radius + 2
        x0, x1 = max(int(circle.cx - m), 0), min(int(np.ceil(circle.cx + m)) + 1, w)
        y0, y1 = max(int(circle.cy - m), 0), min(int(np.ceil(circle.cy + m)) + 1, h)
        if x1 <= x0 or y1 <= y0:
            raise ValueError("geom: the ball is not inside the probe camera's image")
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
        ok &= d @ to_cam < np.cos(np.radians(self.unwrap_cfg.occluder_deg))
        ok &= d @ (-to_cam) < np.cos(np.radians(self.unwrap_cfg.blind_deg))
        # Cells over directions (a fine map partitions the sphere: solid angle and mean
        # direction of every cell) and over pixels.
        fine_h = 128
        fd = texel_directions(fine_h).reshape(-1, 3)
        fo = texel_solid_angles(fine_h).reshape(-1)
        if method == "ll":
            self.k = _check_k(k, 2 * fine_h * fine_h, method)
            rows, cols = ll_grid(self.k)
            fine_cell, centers = ll_cells(fine_h, self.k)
            th = np.arccos(np.clip(d[..., 1], -1, 1))
            ph = np.mod(np.arctan2(d[..., 0], -d[..., 2]) / (2 * np.pi) + 0.5, 1.0)
            pix_cell = np.minimum((th / np.pi * rows).astype(np.int64), rows - 1) * cols
            pix_cell += np.minimum((ph * cols).astype(np.int64), cols - 1)
        else:
            from .mirrorball import reflection_points

            self.k = _check_k(k, 2 * fine_h * fine_h, method)
            rings, sectors = ca_grid(self.k)

            def ca_cell(px, py):
                rho = np.hypot(px - circle.cx, py - circle.cy) / circle.radius
                psi = np.mod(np.arctan2(py - circle.cy, px - circle.cx), 2 * np.pi)
                ring = np.clip((rho * rings).astype(np.int64), 0, rings - 1)
                sector = np.minimum((psi / (2 * np.pi) * sectors).astype(np.int64), sectors - 1)
                return ring * sectors + sector

            fpix, _, _ = reflection_points(geom, fd)
            fine_cell = ca_cell(fpix[:, 0], fpix[:, 1])
            pix_cell = ca_cell(xs, ys)
            cen = np.stack(
                [np.bincount(fine_cell, fo * fd[:, c], self.k) for c in range(3)], axis=1
            )
            centers = cen / np.maximum(np.linalg.norm(cen, axis=1, keepdims=True), 1e-12)
        self.cell_solid_angle = np.bincount(fine_cell, fo, self.k)
        self.directions = centers.astype(np.float64)
        # the ball's pixels in image order (one thread reads the frame front to back), and
        # grouped by cell in that order (threads sum whole cells): the same sums either way
        self._pix = np.ascontiguousarray((ys.astype(np.int64) * w + xs.astype(np.int64))[ok])
        self._cell = np.ascontiguousarray(pix_cell[ok], np.int32)
        self._w = np.ascontiguousarray(omega[ok], np.float32)
        order = np.argsort(self._cell, kind="stable")
        self._by_cell = (
            np.ascontiguousarray(self._pix[order]),
            np.searchsorted(self._cell[order], np.arange(self.k + 1)).astype(np.int64),
            np.ascontiguousarray(self._w[order]),
        )
        self._wsum = np.bincount(self._cell, self._w.astype(np.float64), self.k)
        self._lut = None
        # the lights' directions, checked once (every frame's lights share them)
        self._unit_dirs = LightSet(self.directions, np.zeros((self.k, 3))).directions

    @property
    def n_pixels(self) -> int:
        """Ball pixels used per frame (LL / CA)."""
        return len(getattr(self, "_pix", ()))

    def __call__(self, frame, *, name: str = "frame") -> LightSet:
        """Lights of one probe frame ((H, W, 3) uint8 sRGB or float linear RGB)."""
        from .mirrorball import srgb8_to_linear_lut

        arr = np.asarray(frame)
        if arr.ndim != 3 or arr.shape[:2] != self.shape or arr.shape[2] != 3:
            raise ValueError(
                f"{name}: expected a {self.shape[1]}x{self.shape[0]} RGB frame to match the probe camera, got shape {arr.shape}"
            )
        if self.method not in ("ll", "ca"):
            un = self._unwrapper(arr, name=name)
            return sample_lights(un.env, self.k, self.method, self.cfg)
        if arr.dtype == np.uint8:
            if self._lut is None:
                self._lut = np.ascontiguousarray(srgb8_to_linear_lut())
            level = self.unwrap_cfg.clip_level
            if numba.get_num_threads() > 1:
                sums, n_clip = _kernels.accumulate_cells_u8(
                    np.ascontiguousarray(arr), *self._by_cell, self._lut, level
                )
            else:
                sums, n_clip = _kernels.accumulate_pixels_u8(
                    np.ascontiguousarray(arr),
                    self._pix,
                    self._cell,
                    self._w,
                    self.k,
                    self._lut,
                    level,
                )
            frac = n_clip / max(len(self._pix), 1)
            if frac > self.unwrap_cfg.max_clipped_fraction:
                raise ValueError(
                    f"{name}: the mirror ball is saturated ({100 * frac:.0f}% of its pixels clipped at 8-bit level {self.unwrap_cfg.clip_level}, more than {100 * self.unwrap_cfg.max_clipped_fraction:.0f}%); lower the exposure or use HDR frames"
                )
        else:
            if not np.issubdtype(arr.dtype, np.floating):
                raise TypeError(
                    f"{name}: expected uint8 (sRGB) or float (linear HDR), got {arr.dtype}"
                )
            arr32 = np.ascontiguousarray(arr, np.float32)
            sums, n_bad = (
                _kernels.accumulate_cells_f32(arr32, *self._by_cell)
                if numba.get_num_threads() > 1
                else _kernels.accumulate_pixels_f32(arr32, self._pix, self._cell, self._w, self.k)
            )
            if n_bad:
                from .envmap import check_radiance

                check_radiance(arr32.reshape(-1, 3)[self._pix], name)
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
