"""The reflection model of the paper (eq. 3), one shading code for pixels and surfels."""

from __future__ import annotations

import numpy as np

from ._reference import shade_reference
from .lights import LightSet, Material


def _check_rows(name: str, arr, n: int | None) -> np.ndarray:
    a = np.asarray(arr, dtype=np.float32)
    if a.ndim != 2 or a.shape[1] != 3 or (n is not None and a.shape[0] != n):
        want = f"({n}, 3)" if n is not None else "(N, 3)"
        raise ValueError(f"{name}: expected shape {want}, got {a.shape}")
    return a


def shade(
    normals: np.ndarray,
    view_dirs: np.ndarray,
    albedo: np.ndarray,
    lights: LightSet,
    material: Material,
    ambient: np.ndarray | None = None,
) -> np.ndarray:
    """Shade points with the paper's eq. 3: ambient + Lambertian diffuse + normalised Phong.

    ``I = k_a I_a albedo + k_d albedo / pi * E(n) + k_s (n_s + 2) / (2 pi) sum_k max(0, r_k . v)^n_s L_k``
    where ``E(n) = sum_k max(0, n . l_k) L_k (+ SH term)``, ``r_k = 2 (n . l_k) n - l_k``, and
    the specular sum runs over lights above the surface only. Diffuse takes the surface's
    colour, specular the light's (dichromatic). The 1/pi makes a white Lambertian surface
    under a uniform environment of radiance L return L.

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

    Returns
    -------
    (N, 3) float32 linear RGB radiance.
    """
    normals = _check_rows("normals", normals, None)
    n = len(normals)
    view_dirs = _check_rows("view_dirs", view_dirs, n)
    albedo = _check_rows("albedo", albedo, n)
    amb = np.zeros(3, np.float32) if ambient is None else np.asarray(ambient, np.float32).reshape(3)
    return shade_reference(
        normals, view_dirs, albedo, lights.directions, lights.colors, lights.sh, amb, material
    ).astype(np.float32)
