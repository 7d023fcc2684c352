"""Per-frame HDR environments and the mirror-ball video that films them.

An environment is a lat-long :class:`lighting.envmap.EnvironmentMap`: a procedural sky
(gradient, ground, a sun and coloured lights that move with time) or a real light probe
turning about +Y. The probe image is computed exactly per pixel by reflecting each
pixel's ray on the ball (:func:`lighting.mirrorball.mirror_ball_directions`); that geometry
is fixed for a recipe, so it is computed once per process and each frame only looks up
the map.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from hull.dataset import linear_to_srgb8
from lighting.envmap import EnvironmentMap, direction_to_latlong, texel_directions
from lighting.mirrorball import mirror_ball_directions

from .recipe import EnvironmentSpec, ProbeSpec, RecipeError
from .rig import probe_camera

# Streams of the recipe seed (numpy SeedSequence spawn keys), one per random purpose.
SEED_LIGHTS = 1
SEED_NOISE = 2

_PROJECT_ROOT = Path(__file__).resolve().parents[1]


def real_data_dir() -> Path:
    """``$HULLSPLAT_REAL_DATA`` or ``../shared/data/real`` beside the project root."""
    env = os.environ.get("HULLSPLAT_REAL_DATA")
    return Path(env) if env else _PROJECT_ROOT.parent / "shared" / "data" / "real"


def probe_file_path(spec: EnvironmentSpec) -> Path:
    """Where ``environment.probe_file`` points (absolute, or under ``<real data>/probes``)."""
    p = Path(spec.probe_file)
    return p if p.is_absolute() else real_data_dir() / "probes" / p


def check_environment(spec: EnvironmentSpec) -> None:
    """Refuse a recipe whose light probe file is missing or unreadable (before anything is written)."""
    if spec.kind == "probe":
        _load_probe(str(probe_file_path(spec)), spec.height)


@lru_cache(maxsize=4)
def _load_probe(path: str, height: int) -> EnvironmentMap:
    from lighting.hdr_io import read_hdr

    p = Path(path)
    if not p.is_file():
        raise RecipeError(
            f"environment.probe_file: light probe not found at {p} "
            f"(real data is looked for at $HULLSPLAT_REAL_DATA or {real_data_dir()})"
        )
    try:
        data = read_hdr(p)
    except ValueError as e:
        raise RecipeError(f"environment.probe_file: {e}") from None
    if data.ndim != 3 or data.shape[1] != 2 * data.shape[0]:
        raise RecipeError(
            f"environment.probe_file: {p}: expected a lat-long map of shape (H, 2H, 3), got {data.shape}"
        )
    env = EnvironmentMap(np.maximum(np.nan_to_num(data, nan=0.0, posinf=0.0), 0.0))
    if env.height != height:
        env = EnvironmentMap(env.lookup(texel_directions(height)))
    return env


def light_colors(spec: EnvironmentSpec, seed: int) -> list[dict]:
    """The coloured lights of a procedural sky: hue, start azimuth, speed (from the seed only)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SEED_LIGHTS,)))
    lights = []
    for i in range(spec.num_lights):
        hue = (i / max(spec.num_lights, 1) + rng.uniform(0, 0.15)) % 1.0
        lights.append(
            {
                "rgb": _hue_rgb(hue),
                "azimuth_deg": float(rng.uniform(0, 360)),
                "speed": float(rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.5)),
                "phase": float(rng.uniform(0, 2 * math.pi)),
            }
        )
    return lights


def _hue_rgb(h: float) -> tuple[float, float, float]:
    """A saturated linear RGB colour of hue ``h`` in [0, 1) (HSV with s=0.9, v=1)."""
    k = np.mod(np.array([5.0, 3.0, 1.0]) + h * 6, 6)
    rgb = 1 - 0.9 * np.clip(np.minimum(k, 4 - k), 0, 1)
    return tuple(float(x) for x in rgb)


def _direction(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit world direction; azimuth 0 is +Z, growing toward +X (as the rig's)."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    return np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])


def _disc(dirs: np.ndarray, centre: np.ndarray, diameter_deg: float) -> np.ndarray:
    """(H, W) weight of a disc light: 1 inside 80 % of its radius, falling to 0 at its edge."""
    c = dirs @ centre
    cos_out = math.cos(math.radians(diameter_deg / 2))
    cos_in = math.cos(math.radians(0.8 * diameter_deg / 2))
    return np.clip((c - cos_out) / (cos_in - cos_out), 0.0, 1.0)


def sky(spec: EnvironmentSpec, seed: int, t: float) -> EnvironmentMap:
    """The procedural sky at time ``t`` seconds."""
    dirs = texel_directions(spec.height)
    y = dirs[..., 1:2]
    zenith = np.array([0.20, 0.40, 0.90])
    horizon = np.array([0.85, 0.88, 0.95])
    ground = np.array([0.22, 0.18, 0.14])
    up = np.clip(y, 0, 1) ** 0.5
    img = np.where(
        y >= 0, horizon + (zenith - horizon) * up, ground + (horizon - ground) * np.exp(8 * y)
    )
    sun_dir = _direction(
        spec.sun_azimuth_deg + spec.sun_speed_deg_per_s * t, spec.sun_elevation_deg
    )
    sun = _disc(dirs, sun_dir, spec.sun_size_deg)
    glow = np.exp((dirs @ sun_dir - 1.0) / 0.02)
    img = img + (spec.sun_intensity * sun + 0.02 * spec.sun_intensity * glow)[..., None] * np.array(
        [1.0, 0.95, 0.85]
    )
    for light in light_colors(spec, seed):
        az = light["azimuth_deg"] + light["speed"] * spec.light_speed_deg_per_s * t
        el = spec.light_elevation_deg + 10.0 * math.sin(light["phase"] + 0.5 * t)
        w = _disc(dirs, _direction(az, el), spec.light_size_deg)
        img = img + spec.light_intensity * w[..., None] * np.asarray(light["rgb"])
    return EnvironmentMap((spec.intensity * img).astype(np.float32))


def environment_at(spec: EnvironmentSpec, seed: int, t: float) -> EnvironmentMap:
    """The environment of the frame at time ``t`` seconds."""
    if spec.kind == "sky":
        return sky(spec, seed, t)
    env = _load_probe(str(probe_file_path(spec)), spec.height)
    if spec.intensity != 1.0:
        env = EnvironmentMap(env.data * np.float32(spec.intensity))
    angle = math.radians(spec.rotation_deg_per_s * t)
    return env.rotated_y(angle) if angle else env


def describe(spec: EnvironmentSpec, seed: int) -> dict:
    """A JSON-ready description of the environment for the manifest."""
    out = {"kind": spec.kind, "width": 2 * spec.height, "height": spec.height}
    if spec.kind == "probe":
        out["probe_file"] = spec.probe_file
        out["rotation_deg_per_s"] = spec.rotation_deg_per_s
    else:
        out["sun"] = {
            "azimuth_deg_at_t0": spec.sun_azimuth_deg,
            "elevation_deg": spec.sun_elevation_deg,
            "speed_deg_per_s": spec.sun_speed_deg_per_s,
        }
        out["lights"] = light_colors(spec, seed)
    return out


# ------------------------------------------------------------- mirror ball
@dataclass(frozen=True, eq=False)
class BallGeometry:
    """What each probe pixel sees, fixed for a probe spec.

    Attributes
    ----------
    camera : Camera
        The probe camera.
    hit : (H, W) bool
        Pixels on the ball.
    directions : (M, 3) float32
        Reflected world direction of each ball pixel (row-major order of ``hit``).
    blocked : (M,) bool
        Ball pixels that see the probe camera's own body (within ``occluder_deg``).
    background : (H, W, 3) float32
        Linear RGB backdrop (a vertical gradient).
    """

    camera: object
    hit: np.ndarray
    directions: np.ndarray
    blocked: np.ndarray
    background: np.ndarray


@lru_cache(maxsize=4)
def ball_geometry(spec: ProbeSpec) -> BallGeometry:
    """The probe geometry of ``spec`` (computed once per process)."""
    cam = probe_camera(spec)
    dirs, hit = mirror_ball_directions(cam, np.asarray(spec.center), spec.radius_m)
    d = dirs[hit]
    blocked = np.zeros(len(d), bool)
    if spec.occluder_deg > 0:
        to_cam = cam.center - np.asarray(spec.center)
        to_cam /= np.linalg.norm(to_cam)
        blocked = d @ to_cam > math.cos(math.radians(spec.occluder_deg))
    s = np.linspace(0.0, 1.0, spec.height, dtype=np.float64)[:, None, None]
    top, bottom = np.asarray(spec.background_top), np.asarray(spec.background_bottom)
    bg = np.broadcast_to(top + s * (bottom - top), (spec.height, spec.width, 3)).astype(np.float32)
    for a in (hit, d, blocked, bg):
        a.setflags(write=False)
    return BallGeometry(cam, hit, d, blocked, bg)


@lru_cache(maxsize=4)
def _ball_gather(spec: ProbeSpec, width: int, height: int):
    """Texel indices and bilinear weights of every ball pixel's direction in a W x H map,
    the arithmetic of :meth:`lighting.envmap.EnvironmentMap.lookup` done once."""
    u, v = direction_to_latlong(ball_geometry(spec).directions, width, height)
    x = u - 0.5
    y = np.clip(v - 0.5, 0.0, height - 1.0)
    x0 = np.floor(x).astype(np.int64)
    if height > 1:
        y0 = np.minimum(np.floor(y).astype(np.int64), height - 2)
        fy = (y - y0)[:, None]
    else:
        y0 = np.zeros_like(x0)
        fy = np.zeros((len(x), 1))
    fx = (x - x0)[:, None]
    y1 = np.minimum(y0 + 1, height - 1)
    xa, xb = np.mod(x0, width), np.mod(x0 + 1, width)
    idx = tuple(a * width + b for a, b in ((y0, xa), (y0, xb), (y1, xa), (y1, xb)))
    return idx, fx, fy


def render_probe(env: EnvironmentMap, spec: ProbeSpec) -> tuple[np.ndarray, np.ndarray]:
    """The HDR probe image of the mirror ball reflecting ``env``.

    The result of :func:`lighting.mirrorball.render_mirror_ball` with the spec's gradient
    background and ``occluder_deg``/``occluder_color``; the per-pixel geometry and the
    lookup's texel indices and weights are computed once per process.

    Returns
    -------
    image : (H, W, 3) float32
        Linear RGB.
    hit : (H, W) bool
        Pixels on the ball.
    """
    g = ball_geometry(spec)
    (i00, i01, i10, i11), fx, fy = _ball_gather(spec, env.width, env.height)
    m = env.data.reshape(-1, 3)
    top = m[i00] * (1 - fx) + m[i01] * fx
    bot = m[i10] * (1 - fx) + m[i11] * fx
    seen = (top * (1 - fy) + bot * fy).astype(np.float32)
    seen[g.blocked] = np.asarray(spec.occluder_color, np.float32)
    image = g.background.copy()
    image[g.hit] = seen
    return image, g.hit


@lru_cache(maxsize=1)
def _srgb_lut() -> np.ndarray:
    """(65536,) uint8: sRGB of linear values k / 65535."""
    return linear_to_srgb8(np.linspace(0.0, 1.0, 65536, dtype=np.float32)[:, None])[:, 0]


def tone_map(image: np.ndarray, exposure: float) -> np.ndarray:
    """(H, W, 3) uint8 sRGB preview of an HDR image.

    Reinhard on luminance after ``exposure``: ``rgb / (1 + L)`` (keeps the hue of bright
    coloured lights), clipped to 1, then sRGB.
    """
    x = np.asarray(image, np.float32) * np.float32(exposure)
    lum = x @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    y = np.clip(x / (1.0 + lum[..., None]), 0.0, 1.0)
    return _srgb_lut()[(y * 65535.0 + 0.5).astype(np.uint16)]
