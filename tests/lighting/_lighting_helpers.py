"""Small scenes shared by the lighting tests (not a test module)."""

from __future__ import annotations

import numpy as np
from hullsplat.lighting.envmap import EnvironmentMap, texel_directions


class ProbeCamera:
    """A camera-like object (K, R, t, width, height) at ``eye`` looking along +Z, y down."""

    def __init__(self, eye=(0.0, 0.0, -3.0), width=160, height=160, f=400.0):
        self.K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
        self.R = np.eye(3)
        self.t = -np.asarray(eye, np.float64)
        self.width, self.height = width, height


def smooth_env(height=32) -> EnvironmentMap:
    """A smooth, colourful, everywhere-positive map (no features finer than ~20 deg)."""
    d = texel_directions(height)
    data = 0.5 + 0.4 * np.stack([d[..., 0], d[..., 1] ** 2, np.sin(3 * d[..., 2])], axis=-1)
    blob = np.exp(6 * (d @ np.array([0.6, 0.6, -0.52]) - 1))[..., None]
    return EnvironmentMap((data + 0.5 * blob).astype(np.float32))


def sun_sky_env(height=32, sun_dir=(0.5, 0.7, -0.51), sun_sharpness=300.0, sun_peak=100.0):
    """A sky gradient plus a small bright sun."""
    d = texel_directions(height)
    s = np.asarray(sun_dir, np.float64)
    s = s / np.linalg.norm(s)
    sky = 0.3 + 0.7 * np.clip(d[..., 1], 0, 1)[..., None] * np.array([0.6, 0.8, 1.0])
    ground = 0.1 + 0.1 * np.clip(-d[..., 1], 0, 1)[..., None] * np.array([0.5, 0.4, 0.3])
    sun = sun_peak * np.exp(sun_sharpness * (d @ s - 1))[..., None]
    return EnvironmentMap((sky + ground + sun).astype(np.float32))


def to_srgb8(img):
    x = np.clip(img, 0, 1)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.clip(s * 255 + 0.5, 0, 255).astype(np.uint8)


def two_source_env(height=64) -> EnvironmentMap:
    """A dim room with a small bright lamp and a larger, softer window."""
    d = texel_directions(height)

    def source(v, sharpness, peak):
        v = np.asarray(v, np.float64)
        v = v / np.linalg.norm(v)
        return peak * np.exp(sharpness * (d @ v - 1))[..., None]

    data = (
        0.05
        + 0.05 * np.clip(d[..., 1], 0, 1)[..., None]
        + source([0.5, 0.7, -0.5], 300, 50) * np.array([1, 0.9, 0.8])
        + source([-0.6, 0.3, 0.4], 60, 3) * np.array([0.6, 0.7, 1.0])
    )
    return EnvironmentMap(data.astype(np.float32))
