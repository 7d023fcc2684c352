"""The reflection model of the paper (eq. 3), one shading code for pixels and surfels."""

from __future__ import annotations

import numpy as np

from . import _kernels
from .lights import LightSet, Material

_NO_SH = np.zeros((9, 3), np.float32)
_NO_GLOSSY = np.zeros((2, 2, 3), np.float32)
_NO_TABLES = np.zeros((2, 2), np.float32)


def _writable(a: np.ndarray) -> np.ndarray:
    """``a`` itself if writeable, else a copy: numba compiles read-only arrays as a type of
    their own, and each extra signature of the shading kernels costs a long compilation."""
    return a if a.flags.writeable else a.copy()


def _check_rows(name: str, arr, n: int | None) -> np.ndarray:
    a = np.asarray(arr)
    if a.ndim != 2 or a.shape[1] != 3 or (n is not None and a.shape[0] != n):
        want = f"({n}, 3)" if n is not None else "(N, 3)"
        raise ValueError(f"{name}: expected shape {want}, got {a.shape}")
    return _writable(np.ascontiguousarray(a, dtype=np.float32))


def shade(
    normals: np.ndarray,
    view_dirs: np.ndarray,
    albedo: np.ndarray,
    lights: LightSet,
    material: Material,
    ambient: np.ndarray | None = None,
    *,
    out: np.ndarray | None = None,
    visibility: np.ndarray | None = None,
) -> np.ndarray:
    """Shade points with the paper's eq. 3: ambient + Lambertian diffuse + normalised Phong.

    ``I = k_a I_a albedo + k_d albedo / pi * E(n) + k_s (n_s + 2) / (2 pi) sum_k max(0, r_k . v)^n_s L_k``
    where ``E(n) = sum_k max(0, n . l_k) L_k (+ SH term)``, ``r_k = 2 (n . l_k) n - l_k``, and
    the specular sum runs over lights above the surface only. Diffuse takes the surface's
    colour, specular the light's (dichromatic). The 1/pi makes a white Lambertian surface
    under a uniform environment of radiance L return L; the (n_s + 2) / (2 pi) makes the
    Phong lobe's cosine-weighted integral one (energy-normalised). The SH term, when
    ``lights.sh`` is set, adds ``max(0, sum_i sh_i Y_i(n))`` to ``E(n)``. The glossy term,
    when ``lights.glossy`` is set, adds ``k_s H(n . v) G(r + beta(n . v) n)`` with
    ``r = 2 (n . v) n - v``: the residual environment already convolved with the same
    normalised lobe, read from an octahedral map, times the share H of the lobe above the
    surface, looked up where that share points (:class:`lighting.lights.GlossyResidual`);
    its exponent must be the material's.
    LightSets without SH or glossy terms shade exactly as before these terms existed.

    Runs the parallel float32 kernel ``lighting._kernels.shading.shade_points`` (numpy twin:
    ``lighting._reference.shade_reference``). Non-finite inputs propagate to the output.

    Parameters
    ----------
    normals : (N, 3) float32
        Unit surface normals (world or camera space, the same as the lights').
    view_dirs : (N, 3) float32
        Unit directions from each point toward the viewer.
    albedo : (N, 3) float32
        Linear RGB diffuse colour.
    lights : LightSet
    material : Material
    ambient : (3,) float32, optional
        Ambient radiance I_a (default zero).
    out : (N, 3) float32, C-contiguous, optional
        Preallocated result buffer, written in place and returned (for renderers that
        shade every frame into the same array).
    visibility : (N, K) bool, optional
        Shadows: False where light k does not reach point i (from
        :meth:`lighting.shadows.ShadowScene.light_visibility`). The SH, glossy and
        ambient terms are not shadowed.

    Returns
    -------
    (N, 3) float32 linear RGB radiance (``out`` when given).
    """
    normals = _check_rows("normals", normals, None)
    n = len(normals)
    view_dirs = _check_rows("view_dirs", view_dirs, n)
    albedo = _check_rows("albedo", albedo, n)
    if not isinstance(lights, LightSet):
        raise TypeError(f"lights: expected a LightSet, got {type(lights).__name__}")
    if not isinstance(material, Material):
        raise TypeError(f"material: expected a Material, got {type(material).__name__}")
    if ambient is None:
        amb = np.zeros(3, np.float32)
    else:
        amb = np.asarray(ambient, np.float32)
        if amb.size != 3:
            raise ValueError(f"ambient: expected 3 values (RGB), got shape {amb.shape}")
        amb = _writable(np.ascontiguousarray(amb.reshape(3)))
    if out is None:
        out = np.empty((n, 3), np.float32)
    elif not (
        isinstance(out, np.ndarray)
        and out.dtype == np.float32
        and out.shape == (n, 3)
        and out.flags.c_contiguous
        and out.flags.writeable
    ):
        got = f"{out.dtype} {out.shape}" if isinstance(out, np.ndarray) else type(out).__name__
        raise ValueError(
            f"out: expected a writeable C-contiguous float32 array ({n}, 3), got {got}"
        )
    glossy, tables = _NO_GLOSSY, _NO_TABLES
    if lights.glossy is not None:
        if lights.glossy.shininess != float(material.shininess):
            raise ValueError(
                f"lights.glossy: prefiltered for shininess {lights.glossy.shininess}, but "
                f"material.shininess is {material.shininess} (sample with "
                "SamplerConfig(glossy_shininess=material.shininess))"
            )
        glossy = lights.glossy.radiance.copy()
        tables = np.stack([lights.glossy.horizon, lights.glossy.bend])
    if n == 0:
        return out
    sh = None if lights.sh is None else lights.sh.copy()
    if visibility is not None:
        vis = np.asarray(visibility)
        if vis.shape != (n, len(lights)):
            raise ValueError(
                f"visibility: expected shape ({n}, {len(lights)}) (points, lights), got {vis.shape}"
            )
        _kernels.shade_points_visible(
            normals,
            view_dirs,
            albedo,
            lights.directions.copy(),
            lights.colors.copy(),
            np.ascontiguousarray(vis.T, dtype=np.uint8),
            _NO_SH if sh is None else sh,
            sh is not None,
            glossy,
            tables,
            lights.glossy is not None,
            amb,
            float(material.ambient),
            float(material.diffuse),
            float(material.specular),
            float(material.shininess),
            out,
        )
        return out
    light_dirs, light_colors = _kernels.pad_lights(lights.directions, lights.colors)
    _kernels.shade_points(
        normals,
        view_dirs,
        albedo,
        light_dirs,
        light_colors,
        _NO_SH if sh is None else sh,
        sh is not None,
        glossy,
        tables,
        lights.glossy is not None,
        amb,
        float(material.ambient),
        float(material.diffuse),
        float(material.specular),
        float(material.shininess),
        out,
    )
    return out


def shade_into(
    out: np.ndarray,
    normals: np.ndarray,
    view_dirs: np.ndarray,
    albedo: np.ndarray,
    lights: LightSet,
    material: Material,
    ambient: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`shade` writing into the preallocated ``out`` ((N, 3) float32, C-contiguous)."""
    return shade(normals, view_dirs, albedo, lights, material, ambient, out=out)
