"""Slow, obviously-correct numpy versions of lighting's kernels; the tests compare against them."""

from __future__ import annotations

import numpy as np


def sh_basis_reference(n: np.ndarray) -> np.ndarray:
    """(N, 9) float64 real SH basis, bands 0-2, of unit vectors n (N, 3)."""
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    return np.stack(
        [
            0.282095 * np.ones_like(x),
            0.488603 * y,
            0.488603 * z,
            0.488603 * x,
            1.092548 * x * y,
            1.092548 * y * z,
            0.315392 * (3 * z * z - 1),
            1.092548 * x * z,
            0.546274 * (x * x - y * y),
        ],
        axis=1,
    )


def shade_reference(
    normals, view_dirs, albedo, light_dirs, light_colors, sh, ambient, material
) -> np.ndarray:
    """The paper's eq. 3, one point at a time (see ``lighting.shading.shade`` for the model).

    Parameters
    ----------
    normals, view_dirs : (N, 3) float
        Unit normals and unit directions toward the viewer.
    albedo : (N, 3) float
        Linear RGB surface colour.
    light_dirs, light_colors : (K, 3) float
    sh : (9, 3) float or None
    ambient : (3,) float
        Ambient radiance I_a.
    material : Material

    Returns
    -------
    (N, 3) float64 linear RGB radiance.
    """
    normals = np.asarray(normals, np.float64)
    view_dirs = np.asarray(view_dirs, np.float64)
    albedo = np.asarray(albedo, np.float64)
    out = np.zeros_like(albedo)
    spec_norm = (material.shininess + 2) / (2 * np.pi)
    for i in range(len(normals)):
        n, v = normals[i], view_dirs[i]
        irr = np.zeros(3)
        spec = np.zeros(3)
        for l, L in zip(
            np.asarray(light_dirs, np.float64), np.asarray(light_colors, np.float64), strict=True
        ):
            ndl = n @ l
            if ndl <= 0:
                continue
            irr += ndl * L
            r = 2 * ndl * n - l
            spec += max(0.0, r @ v) ** material.shininess * L
        if sh is not None:
            irr += np.maximum(sh_basis_reference(n[None])[0] @ np.asarray(sh, np.float64), 0.0)
        out[i] = (
            material.ambient * np.asarray(ambient, np.float64) * albedo[i]
            + material.diffuse * albedo[i] / np.pi * irr
            + material.specular * spec_norm * spec
        )
    return out
