"""Light sets and materials: what every sampler returns and every shader takes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class GlossyResidual:
    """A prefiltered glossy term: radiance convolved with the normalised Phong lobe.

    For a residual environment ``L_res`` (radiance the point lights of a :class:`LightSet`
    do not carry) and the Phong exponent ``n_s = shininess``, the stored function of a
    unit direction m is

    ``G(m) = (n_s + 2) / (2 pi) * integral max(0, m . l)^n_s L_res(l) dl``,

    the specular sum of the shading model with every direction of the residual as a
    light, before the horizon test. The shader adds ``k_s * H(n . v) * G(r')`` at the
    mirror direction ``r = 2 (n . v) n - v`` bent to ``r' = r + beta(n . v) n``, where
    ``H(c)`` is the fraction of the lobe ``max(0, r . l)^n_s`` about r that lies above the
    surface (``n . l > 0``) and ``r + beta n`` is the direction of that clipped part's mean;
    since ``n . r = n . v``, both depend on ``n . v`` only
    (``lighting.glossy.horizon_fraction_table``, ``horizon_bend_table``). For a residual of
    uniform radiance this is exact. The term is not shadowed.

    G is sampled at the vertices of an octahedral map (``lighting.glossy``): a direction
    d is projected onto the octahedron ``|x| + |y| + |z| = 1``, the lower half (z < 0)
    folded out to the corners of the square ``[-1, 1]^2``, and G is interpolated
    bilinearly between the four vertices around that point. The vertices sit on the
    square's edges too, so no texel needs wrapping and the interpolant is continuous
    over the whole sphere.

    Attributes
    ----------
    shininess : float
        n_s the map was prefiltered for (> 0); shading with another material exponent is
        an error.
    radiance : (S + 1, S + 1, 3) float32
        G at the octahedral vertices, linear RGB (same units as radiance); row index from
        the square's y = -1 to +1, column index from x = -1 to +1 (S >= 1 cells a side).
    horizon : (M,) float32
        H at ``n . v = c`` for M >= 2 values of c evenly spaced over [-1, 1] (linear
        interpolation between them); derived from ``shininess`` when not given.
    bend : (M,) float32
        beta at the same values of c; derived from ``shininess`` when not given (all
        zeros: look up at r itself).
    """

    shininess: float
    radiance: np.ndarray
    horizon: np.ndarray | None = None
    bend: np.ndarray | None = None

    def __post_init__(self):
        ns = self.shininess
        if isinstance(ns, bool) or not isinstance(ns, int | float | np.integer | np.floating):
            raise TypeError(f"shininess: expected a number, got {type(ns).__name__}")
        if not (np.isfinite(ns) and ns > 0):
            raise ValueError(f"shininess: expected a finite exponent > 0, got {ns}")
        g = np.array(self.radiance, dtype=np.float32, order="C")  # own copy: made read-only
        if g.ndim != 3 or g.shape[0] != g.shape[1] or g.shape[0] < 2 or g.shape[2] != 3:
            raise ValueError(
                f"radiance: expected shape (S + 1, S + 1, 3) with S >= 1, got {g.shape}"
            )
        if not np.all(np.isfinite(g)):
            raise ValueError("radiance: expected finite values, got NaN or Inf")
        from .glossy import horizon_bend_table, horizon_fraction_table

        tables = {}
        for name, derive in (("horizon", horizon_fraction_table), ("bend", horizon_bend_table)):
            value = getattr(self, name)
            if value is None:
                t = np.array(derive(float(ns)), np.float32)
            else:
                t = np.array(value, np.float32)
                if t.ndim != 1 or len(t) < 2:
                    raise ValueError(f"{name}: expected shape (M,) with M >= 2, got {t.shape}")
                if not np.all(np.isfinite(t)):
                    raise ValueError(f"{name}: expected finite values, got NaN or Inf")
            tables[name] = t
        if tables["horizon"].shape != tables["bend"].shape:
            raise ValueError(
                f"bend: expected shape {tables['horizon'].shape} to match horizon, got {tables['bend'].shape}"
            )
        for arr in (g, *tables.values()):
            arr.setflags(write=False)
        object.__setattr__(self, "shininess", float(ns))
        object.__setattr__(self, "radiance", g)
        object.__setattr__(self, "horizon", tables["horizon"])
        object.__setattr__(self, "bend", tables["bend"])

    @property
    def size(self) -> int:
        """S, the octahedral map's cells per side."""
        return self.radiance.shape[0] - 1

    def scaled(self, w: float) -> GlossyResidual:
        """The same term with its radiance multiplied by ``w``."""
        return GlossyResidual(
            self.shininess, self.radiance * np.float32(w), self.horizon, self.bend
        )

    def plus(self, other: GlossyResidual) -> GlossyResidual:
        """The sum of two terms of the same exponent and map size."""
        if other.shininess != self.shininess or other.radiance.shape != self.radiance.shape:
            raise ValueError(
                f"other: expected a glossy term of shininess {self.shininess} and shape {self.radiance.shape}, got {other.shininess} and {other.radiance.shape}"
            )
        return GlossyResidual(
            self.shininess, self.radiance + other.radiance, self.horizon, self.bend
        )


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
    glossy : GlossyResidual or None
        The specular counterpart of ``sh``: the part of the environment that the point
        lights do not carry, prefiltered with the normalised Phong lobe of one exponent
        and looked up by the mirror direction (see :class:`GlossyResidual`). None: the
        specular term comes from the point lights alone (the default).
    """

    directions: np.ndarray
    colors: np.ndarray
    sh: np.ndarray | None = None
    glossy: GlossyResidual | None = None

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
        if self.glossy is not None and not isinstance(self.glossy, GlossyResidual):
            raise TypeError(
                f"glossy: expected a GlossyResidual or None, got {type(self.glossy).__name__}"
            )
        for name, arr in (("directions", d), ("colors", np.ascontiguousarray(c)), ("sh", sh)):
            if arr is not None:
                arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return len(self.directions)

    @classmethod
    def _trusted(cls, directions: np.ndarray, colors: np.ndarray) -> LightSet:
        """Point lights from arrays our own code made from checked inputs, without the
        checks: ``directions`` the (K, 3) float32 of a checked LightSet, ``colors`` finite
        (K, 3) float32, both C-contiguous (a sampler's per-frame lights)."""
        self = object.__new__(cls)
        for name, arr in (("directions", directions), ("colors", colors)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "sh", None)
        object.__setattr__(self, "glossy", None)
        return self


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
        ``k_s * (n_s + 2) / (2 pi) * sum_k [n . l_k > 0] max(0, r_k . v)^n_s L_k``
        (plus ``k_s H(n . v) G(r)`` when the LightSet has a :class:`GlossyResidual`).
    shininess : float
        n_s, the Phong exponent (a LightSet's glossy residual must have been prefiltered
        for the same value).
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
