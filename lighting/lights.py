"""Light sets and materials: what every sampler returns and every shader takes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class LightSet:
    """K distant point lights, plus an optional order-2 spherical-harmonic irradiance term.

    Irradiance at a surface of unit normal n is
    ``E(n) = sum_k max(0, n . l_k) L_k + E_sh(n)``.

    Attributes
    ----------
    directions : (K, 3) float32
        Unit vectors from the surface toward each light (world).
    colors : (K, 3) float32
        Linear RGB radiance of each light already multiplied by its solid angle (W m^-2
        of irradiance for a surface facing the light).
    sh : (9, 3) float32 or None
        Irradiance SH coefficients (real SH, bands 0-2, the usual ``Y_00, Y_1-1, Y_10, Y_11,
        Y_2-2, Y_2-1, Y_20, Y_21, Y_22`` order), already convolved with the clamped cosine,
        so that ``E_sh(n) = sum_i sh[i] Y_i(n)``. None for point lights only.
    """

    directions: np.ndarray
    colors: np.ndarray
    sh: np.ndarray | None = None

    def __post_init__(self):
        d = (
            np.asarray(self.directions, dtype=np.float32).reshape(-1, 3)
            if np.size(self.directions)
            else np.zeros((0, 3), np.float32)
        )
        c = (
            np.asarray(self.colors, dtype=np.float32).reshape(-1, 3)
            if np.size(self.colors)
            else np.zeros((0, 3), np.float32)
        )
        if d.shape != c.shape:
            raise ValueError(f"colors: expected shape {d.shape} to match directions, got {c.shape}")
        if not (np.all(np.isfinite(d)) and np.all(np.isfinite(c))):
            raise ValueError("directions, colors: expected finite values, got NaN or Inf")
        norms = np.linalg.norm(d, axis=1)
        if len(d) and np.abs(norms - 1).max() > 1e-3:
            raise ValueError(
                f"directions: expected unit vectors, got norms from {norms.min():.4g} to {norms.max():.4g}"
            )
        d = np.ascontiguousarray(d / np.maximum(norms, 1e-12)[:, None], dtype=np.float32)
        sh = None
        if self.sh is not None:
            sh = np.ascontiguousarray(self.sh, dtype=np.float32)
            if sh.shape != (9, 3):
                raise ValueError(f"sh: expected shape (9, 3), got {sh.shape}")
        for name, arr in (("directions", d), ("colors", np.ascontiguousarray(c)), ("sh", sh)):
            if arr is not None:
                arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return len(self.directions)


@dataclass(frozen=True)
class Material:
    """The paper's reflection model (eq. 3) coefficients.

    Attributes
    ----------
    ambient : float
        k_a; multiplies the ambient radiance (linear RGB given to the shader).
    diffuse : float
        k_d; the Lambertian term is ``k_d * albedo / pi * E(n)``.
    specular : float
        k_s; the normalised Phong lobe is
        ``k_s * (n_s + 2) / (2 pi) * sum_k [n . l_k > 0] max(0, r_k . v)^n_s L_k``.
    shininess : float
        n_s, the Phong exponent.
    """

    ambient: float = 0.0
    diffuse: float = 1.0
    specular: float = 0.0
    shininess: float = 32.0

    def __post_init__(self):
        for name in ("ambient", "diffuse", "specular", "shininess"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"Material.{name}: expected a finite value >= 0, got {value}")
