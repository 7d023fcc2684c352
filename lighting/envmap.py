"""Lat-long environment maps: the one map format every other converts to (DESIGN.md).

A map is H x 2H. Row 0 is +Y (up). A unit direction d maps to
``theta = arccos(d.y)``, ``phi = atan2(d.x, -d.z)``; column ``u = (phi / 2 pi + 0.5) W``,
row ``v = theta / pi * H``, in continuous image coordinates whose pixel *edges* are at
integers (texel ``(i, j)`` covers ``[j, j+1) x [i, i+1)``, so its centre is at ``j + 0.5``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def direction_to_latlong(d: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Continuous map coordinates of unit directions.

    Parameters
    ----------
    d : (..., 3) float
        Unit directions (world).
    width, height : int
        Map size (width = 2 * height).

    Returns
    -------
    u, v : (...,) float64
        Column and row, texel edges at integers: u in [0, W), v in [0, H].
    """
    d = np.asarray(d, dtype=np.float64)
    theta = np.arccos(np.clip(d[..., 1], -1.0, 1.0))
    phi = np.arctan2(d[..., 0], -d[..., 2])
    u = (phi / (2 * np.pi) + 0.5) * width
    v = theta / np.pi * height
    return np.mod(u, width), v


def latlong_to_direction(u: np.ndarray, v: np.ndarray, width: int, height: int) -> np.ndarray:
    """Unit directions (..., 3) float64 of continuous map coordinates (inverse of the above)."""
    phi = (np.asarray(u, dtype=np.float64) / width - 0.5) * 2 * np.pi
    theta = np.asarray(v, dtype=np.float64) / height * np.pi
    st = np.sin(theta)
    return np.stack([st * np.sin(phi), np.cos(theta), -st * np.cos(phi)], axis=-1)


def texel_directions(height: int) -> np.ndarray:
    """(H, 2H, 3) float64 — the direction of every texel centre of an H x 2H map."""
    width = 2 * height
    v, u = np.mgrid[0:height, 0:width].astype(np.float64) + 0.5
    return latlong_to_direction(u, v, width, height)


def texel_solid_angles(height: int) -> np.ndarray:
    """(H, 2H) float64 — solid angle of every texel in steradians; they sum to 4 pi."""
    width = 2 * height
    edges = np.arange(height + 1) * np.pi / height
    band = (np.cos(edges[:-1]) - np.cos(edges[1:])) * (2 * np.pi / width)
    return np.repeat(band[:, None], width, axis=1)


@dataclass(frozen=True, eq=False)
class EnvironmentMap:
    """An HDR lat-long environment map.

    Attributes
    ----------
    data : (H, 2H, 3) float32
        Linear RGB radiance.
    """

    data: np.ndarray

    def __post_init__(self):
        data = np.asarray(self.data, dtype=np.float32)
        if (
            data.ndim != 3
            or data.shape[2] != 3
            or data.shape[1] != 2 * data.shape[0]
            or data.shape[0] < 1
        ):
            raise ValueError(f"data: expected a lat-long map of shape (H, 2H, 3), got {data.shape}")
        if not np.all(np.isfinite(data)):
            raise ValueError("data: expected finite radiance, got NaN or Inf")
        if data.min() < 0:
            raise ValueError(f"data: expected non-negative radiance, got a minimum of {data.min()}")
        data = np.ascontiguousarray(data)
        data.setflags(write=False)
        object.__setattr__(self, "data", data)

    @property
    def height(self) -> int:
        return self.data.shape[0]

    @property
    def width(self) -> int:
        return self.data.shape[1]

    def solid_angles(self) -> np.ndarray:
        """(H, W) float64 steradians per texel."""
        return texel_solid_angles(self.height)

    def directions(self) -> np.ndarray:
        """(H, W, 3) float64 texel-centre directions."""
        return texel_directions(self.height)

    def lookup(self, d: np.ndarray) -> np.ndarray:
        """Bilinear radiance in directions ``d``: (..., 3) unit float -> (..., 3) float32.

        Wraps around in longitude and clamps at the poles.
        """
        u, v = direction_to_latlong(d, self.width, self.height)
        x = u - 0.5
        y = np.clip(v - 0.5, 0.0, self.height - 1.0)
        x0 = np.floor(x).astype(np.int64)
        y0 = (
            np.minimum(np.floor(y).astype(np.int64), self.height - 2)
            if self.height > 1
            else np.zeros_like(x0)
        )
        fx = (x - x0)[..., None]
        fy = (y - y0)[..., None] if self.height > 1 else np.zeros_like(fx)
        y1 = np.minimum(y0 + 1, self.height - 1)
        xa = np.mod(x0, self.width)
        xb = np.mod(x0 + 1, self.width)
        m = self.data
        top = m[y0, xa] * (1 - fx) + m[y0, xb] * fx
        bot = m[y1, xa] * (1 - fx) + m[y1, xb] * fx
        return (top * (1 - fy) + bot * fy).astype(np.float32)

    def rotated_y(self, angle_rad: float) -> EnvironmentMap:
        """The map turned about +Y by ``angle_rad`` (a light at phi moves to phi + angle)."""
        d = self.directions()
        c, s = np.cos(-angle_rad), np.sin(-angle_rad)
        # Sample the source at the direction rotated back.
        rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        return EnvironmentMap(self.lookup(d @ rot.T))
