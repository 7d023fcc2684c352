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
from hullsplat.hull.dataset import linear_to_srgb8
from hullsplat.lighting.envmap import EnvironmentMap, direction_to_latlong, texel_directions
from hullsplat.lighting.mirrorball import mirror_ball_directions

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
    from hullsplat.lighting.hdr_io import read_hdr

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
    return _gather_indices(ball_geometry(spec).directions, width, height)


def _gather_indices(directions: np.ndarray, width: int, height: int):
    """Texel indices (four (M,) int64 arrays) and bilinear weights ((M, 1) ``fx``, ``fy``) of
    ``directions`` (M, 3) in a W x H lat-long map, as
    :meth:`lighting.envmap.EnvironmentMap.lookup` computes them."""
    u, v = direction_to_latlong(directions, width, height)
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


def render_probe(
    env: EnvironmentMap, spec: ProbeSpec, *, supersample: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The HDR probe image of the mirror ball reflecting ``env``.

    The result of :func:`lighting.mirrorball.render_mirror_ball` with the spec's gradient
    background and ``occluder_deg``/``occluder_color``; the per-pixel geometry and the
    lookup's texel indices and weights are computed once per process.

    Parameters
    ----------
    env : EnvironmentMap
    spec : ProbeSpec
    supersample : int, optional
        Default ``spec.supersample`` (2: the data sets' frames). 1: each pixel is what its
        centre sees. S > 1: the mean of S x S points evenly spread over the pixel (the
        background where one misses the ball), as a sensor integrates its pixel's area: a
        source smaller than the footprint of a pixel near the ball's outline (several
        degrees there) is then neither missed nor taken for the whole footprint. The
        points' texel indices and weights are computed once per process and map size.

    Returns
    -------
    image : (H, W, 3) float32
        Linear RGB.
    hit : (H, W) bool
        Pixels on the ball (their centres).
    """
    if supersample is None:
        supersample = spec.supersample
    if isinstance(supersample, bool) or not isinstance(supersample, int) or supersample < 1:
        raise ValueError(f"supersample: expected an integer >= 1, got {supersample!r}")
    g = ball_geometry(spec)
    if supersample > 1:
        return _render_probe_area(env, spec, g, supersample), g.hit
    (i00, i01, i10, i11), fx, fy = _ball_gather(spec, env.width, env.height)
    m = env.data.reshape(-1, 3)
    top = m[i00] * (1 - fx) + m[i01] * fx
    bot = m[i10] * (1 - fx) + m[i11] * fx
    seen = (top * (1 - fy) + bot * fy).astype(np.float32)
    seen[g.blocked] = np.asarray(spec.occluder_color, np.float32)
    image = g.background.copy()
    image[g.hit] = seen
    return image, g.hit


def _render_probe_area(env: EnvironmentMap, spec: ProbeSpec, g: BallGeometry, ss: int):
    """:func:`render_probe` with ``ss`` x ``ss`` points a pixel (pixels near the ball)."""
    (y0, y1, x0, x1), points = _area_gather(spec, env.width, env.height, ss)
    m = env.data.reshape(-1, 3)
    bg = g.background[y0:y1, x0:x1]
    occ = np.asarray(spec.occluder_color, np.float32)
    acc = np.zeros(bg.shape, np.float64)
    for hit, (i00, i01, i10, i11), fx, fy, blocked in points:
        top = m[i00] * (1 - fx) + m[i01] * fx
        bot = m[i10] * (1 - fx) + m[i11] * fx
        seen = (top * (1 - fy) + bot * fy).astype(np.float32)
        seen[blocked] = occ
        val = bg.copy()
        val[hit] = seen
        acc += val
    image = g.background.copy()
    image[y0:y1, x0:x1] = (acc / (ss * ss)).astype(np.float32)
    return image


@lru_cache(maxsize=2)
def _area_gather(spec: ProbeSpec, width: int, height: int, ss: int):
    """The window around the ball and, for each of the ``ss`` x ``ss`` points of a pixel,
    which window pixels' point sees the ball, the texel indices and weights of its
    direction in a W x H map, and which of those see the camera's own body."""
    from hullsplat.lighting.mirrorball import reflected_directions_at

    g = ball_geometry(spec)
    cam = g.camera
    centre = np.asarray(spec.center, np.float64)
    rows, cols = np.nonzero(g.hit)
    y0, y1 = max(rows.min() - 1, 0), min(rows.max() + 2, cam.height)
    x0, x1 = max(cols.min() - 1, 0), min(cols.max() + 2, cam.width)
    ys, xs = np.mgrid[y0:y1, x0:x1].astype(np.float64)
    to_cam = cam.center - centre
    to_cam /= np.linalg.norm(to_cam)
    cos_occ = math.cos(math.radians(spec.occluder_deg)) if spec.occluder_deg > 0 else 2.0
    off = (np.arange(ss) + 0.5) / ss - 0.5
    points = []
    for oy in off:
        for ox in off:
            d, hit = reflected_directions_at(cam, centre, spec.radius_m, xs + ox, ys + oy)
            dh = d[hit]
            idx, fx, fy = _gather_indices(dh, width, height)
            idx = tuple(i.astype(np.int32) for i in idx)  # kept per process: half the memory
            fx, fy = fx.astype(np.float32), fy.astype(np.float32)
            points.append((hit, idx, fx, fy, dh @ to_cam > cos_occ))
    return (y0, y1, x0, x1), points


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


# ------------------------------------------------------------- hard environments
#: The kinds of :func:`hard_environment`; a seed's kind is ``HARD_KINDS[seed % 3]``.
HARD_KINDS = ("sun", "interior", "night")
#: The seed stream of :func:`hard_environment` (SeedSequence spawn key).
SEED_HARD = 3
#: Height of the family's maps unless told otherwise (1.4 deg texels).
HARD_HEIGHT = 128
#: The largest max / min texel luminance of a family member (an ambient floor is added
#: where the sources alone would make it larger).
HARD_MAX_DYNAMIC_RANGE = 1e5


@dataclass(frozen=True, eq=False)
class HardEnvironment:
    """One member of the family of hard environments (:func:`hard_environment`).

    Attributes
    ----------
    env : EnvironmentMap
        The map (linear RGB), small sources area-integrated into their texels.
    kind : str
        One of :data:`HARD_KINDS`.
    seed : int
    source_directions : (S, 3) float64
        Unit directions of the small sources (the sun, lamps, street lights, the moon).
    source_diameters_deg : (S,) float64
        Their angular diameters.
    source_power : (S, 3) float64
        Each source's radiance integrated over its disc (what it adds to the map's
        :meth:`~lighting.envmap.EnvironmentMap.total_power`), RGB.
    """

    env: EnvironmentMap
    kind: str
    seed: int
    source_directions: np.ndarray
    source_diameters_deg: np.ndarray
    source_power: np.ndarray

    def source_share(self) -> float:
        """The small sources' share of the map's power (luminance), in [0, 1]."""
        luma = np.array([0.2126, 0.7152, 0.0722])
        total = float(self.env.total_power() @ luma)
        return float(self.source_power.sum(axis=0) @ luma) / total if total > 0 else 0.0

    def dynamic_range(self) -> float:
        """Largest over smallest texel luminance of the map (inf where a texel is black)."""
        lum = self.env.data.astype(np.float64) @ np.array([0.2126, 0.7152, 0.0722])
        lo = float(lum.min())
        return float(lum.max()) / lo if lo > 0 else math.inf


def disc_coverage(height: int, centre, diameter_deg: float) -> np.ndarray:
    """(H, 2H) float64 share of each texel's solid angle that a disc covers, the texels
    supersampled (at least 4 x 4 samples, more when the disc is small against a texel)
    and scaled so that ``sum(coverage * texel_solid_angles(H))`` is the disc's solid
    angle ``2 pi (1 - cos(diameter / 2))`` exactly: a disc far smaller than a texel keeps
    its power."""
    from hullsplat.lighting.envmap import latlong_to_direction, texel_solid_angles

    c = np.asarray(centre, np.float64)
    c = c / np.linalg.norm(c)
    r = math.radians(diameter_deg) / 2
    if not (0 < r < math.pi / 2):
        raise ValueError(f"diameter_deg: expected a value in (0, 180), got {diameter_deg}")
    texel = math.pi / height
    ss = int(np.clip(math.ceil(8 * texel / (2 * r)), 4, 64))
    d = texel_directions(height)
    near = np.nonzero(d @ c > math.cos(min(r + 1.5 * texel, math.pi)))
    off = (np.arange(ss) + 0.5) / ss
    v = np.broadcast_to(near[0][:, None, None] + off[None, :, None], (len(near[0]), ss, ss))
    u = np.broadcast_to(near[1][:, None, None] + off[None, None, :], (len(near[0]), ss, ss))
    sub = latlong_to_direction(u, v, 2 * height, height)
    frac = (sub @ c > math.cos(r)).mean(axis=(1, 2))
    cov = np.zeros((height, 2 * height))
    cov[near] = frac
    omega = texel_solid_angles(height)
    got = float((cov * omega).sum())
    if got <= 0:  # smaller than a supersample: the nearest texel takes it whole
        i, j = np.unravel_index(np.argmax(d @ c), cov.shape)
        cov[i, j], got = 1.0, float(omega[i, j])
    return cov * (2 * math.pi * (1 - math.cos(r)) / got)


def _warm_white(rng, spread: float) -> np.ndarray:
    """A light's linear RGB of luminance 1: white shading to orange by up to ``spread``."""
    t = rng.uniform(0, spread)
    rgb = np.array([1.0, 1.0 - 0.45 * t, 1.0 - 0.85 * t])
    return rgb / (rgb @ np.array([0.2126, 0.7152, 0.0722]))


def hard_environment(seed: int, height: int = HARD_HEIGHT, kind: str | None = None):
    """A member of a procedural family of environments that are hard to sample: most of
    the light in a few small, very bright sources.

    Kinds (``kind=None``: ``HARD_KINDS[seed % 3]``, so any run of seeds mixes them):

    - ``"sun"``: a sky (zenith to horizon gradient, a circumsolar glow, a darker ground)
      with a sun disc of 0.5 deg at an elevation drawn in [2, 88] deg, drawn to carry
      55-92 % of the power.
    - ``"interior"``: a room (floor, ceiling and four walls of their own colours, maybe a
      window) with 2-5 lamps of 1-6 deg, drawn to carry 50-95 % of it.
    - ``"night"``: a dark sky and ground with 3-8 street lights and windows of 0.5-2 deg
      near the horizon and sometimes a moon of 0.5 deg, drawn to carry 70-98 % of it.

    The map's dynamic range (max / min texel luminance) is at most
    :data:`HARD_MAX_DYNAMIC_RANGE`: an ambient floor is added where the sources would make
    it larger, and a share the limit cannot allow is lowered to 95 % of the most it does
    (for a 0.5 deg sun in the 1.4 deg texels of the default height, about 80 %). Seeds
    0-59 at the default height: sources 55-80 % of the power (sun), 50-88 % (interior),
    70-92 % (night); dynamic range 1.6e3 - 1e5. Small sources are area-integrated into
    their texels (:func:`disc_coverage`), so their power is exact at any height.
    Deterministic: the same seed, height and kind give the same map.

    Parameters
    ----------
    seed : int
        >= 0.
    height : int
        Map height (width 2 ``height``), >= 16.
    kind : str, optional

    Returns
    -------
    HardEnvironment
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
    if isinstance(height, bool) or not isinstance(height, int | np.integer) or height < 16:
        raise ValueError(f"height: expected an integer >= 16, got {height!r}")
    if kind is None:
        kind = HARD_KINDS[int(seed) % len(HARD_KINDS)]
    if kind not in HARD_KINDS:
        raise ValueError(f"kind: expected one of {', '.join(HARD_KINDS)} or None, got {kind!r}")
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(SEED_HARD,)))
    height = int(height)
    d = texel_directions(height)
    y = d[..., 1:2]
    luma = np.array([0.2126, 0.7152, 0.0722])
    sources = []  # (direction, diameter_deg, rgb of luminance 1, share of the source power)
    if kind == "sun":
        el = rng.uniform(2.0, 88.0)
        sun = _direction(rng.uniform(0, 360), el)
        zenith = np.array([0.10, 0.22, 0.60]) * rng.uniform(0.6, 1.4)
        horizon = np.array([0.75, 0.80, 0.90]) * rng.uniform(0.6, 1.4)
        ground = np.array([0.25, 0.21, 0.16]) * rng.uniform(0.2, 1.0)
        up = np.clip(y, 0, 1) ** 0.4
        base = np.where(
            y >= 0, horizon + (zenith - horizon) * up, ground + (horizon - ground) * np.exp(20 * y)
        )
        cos_s = d @ sun
        glow = rng.uniform(0.5, 3.0) * np.exp((cos_s - 1.0) / rng.uniform(0.005, 0.05))
        base = base + (glow * (y[..., 0] > -0.02))[..., None] * np.array([1.0, 0.9, 0.75])
        redden = np.clip(1 - el / 30, 0, 1)
        rgb = np.array([1.0, 0.97 - 0.25 * redden, 0.92 - 0.55 * redden])
        sources.append((sun, 0.5, rgb / (rgb @ luma), 1.0))
        share = rng.uniform(0.55, 0.92)
    elif kind == "interior":
        walls = rng.uniform(0.15, 1.0, size=(6, 3)) * rng.uniform(0.05, 0.4)
        walls[3] *= 0.5  # floor (-Y) darker
        walls[2] *= 1.5  # ceiling (+Y)
        axis = np.argmax(np.abs(d), axis=-1)
        sign = np.take_along_axis(d, axis[..., None], -1)[..., 0] > 0
        face = 2 * axis + np.where(sign, 0, 1)  # +X -X +Y -Y +Z -Z
        base = walls[face]
        if rng.random() < 0.5:  # a window on a wall
            az0 = rng.uniform(0, 360)
            w_dir = _direction(az0, rng.uniform(0, 25))
            wx = np.cross([0.0, 1.0, 0.0], w_dir)
            wx /= np.linalg.norm(wx)
            a, b = d @ wx, d[..., 1] - w_dir[1] * (d @ w_dir)
            win = (d @ w_dir > 0) & (np.abs(a) < rng.uniform(0.15, 0.4)) & (np.abs(b) < 0.25)
            base = base + win[..., None] * np.array([0.7, 0.8, 1.0]) * rng.uniform(1.0, 6.0)
        for _ in range(int(rng.integers(2, 6))):
            top = rng.random() < 0.7
            el = rng.uniform(25, 88) if top else rng.uniform(-15, 25)
            sources.append(
                (
                    _direction(rng.uniform(0, 360), el),
                    rng.uniform(1.0, 6.0),
                    _warm_white(rng, 0.7),
                    rng.uniform(0.2, 1.0),
                )
            )
        share = rng.uniform(0.5, 0.95)
    else:  # night
        sky_c = np.array([0.010, 0.014, 0.030]) * rng.uniform(0.3, 3.0)
        ground = np.array([0.012, 0.009, 0.006]) * rng.uniform(0.3, 3.0)
        glow = np.array([0.05, 0.03, 0.012]) * rng.uniform(0.0, 1.0)  # city glow
        base = np.where(y >= 0, sky_c + glow * np.exp(-12 * np.clip(y, 0, 1)), ground)
        for _ in range(int(rng.integers(3, 9))):
            sodium = rng.random() < 0.6
            rgb = np.array([1.0, 0.55, 0.15]) if sodium else _warm_white(rng, 0.4)
            sources.append(
                (
                    _direction(rng.uniform(0, 360), rng.uniform(-5, 40)),
                    rng.uniform(0.5, 2.0),
                    rgb / (rgb @ luma),
                    rng.uniform(0.2, 1.0),
                )
            )
        if rng.random() < 0.5:
            moon = _direction(rng.uniform(0, 360), rng.uniform(10, 70))
            rgb = np.array([0.8, 0.85, 1.0])
            sources.append((moon, 0.5, rgb / (rgb @ luma), rng.uniform(0.05, 0.3)))
        share = rng.uniform(0.7, 0.98)
    from hullsplat.lighting.envmap import texel_solid_angles

    base = np.asarray(base, np.float64)
    omega = texel_solid_angles(height)
    weights = np.array([s[3] for s in sources])
    weights = weights / weights.sum()
    pattern = np.zeros_like(base)  # the sources at a total power (luminance) of 1
    dirs, diams, powers = [], [], []
    for (direction, diam, rgb, _), w in zip(sources, weights, strict=True):
        cov = disc_coverage(height, direction, diam)
        pattern += cov[..., None] * (w / float((cov * omega).sum()) * rgb)
        dirs.append(direction)
        diams.append(diam)
        powers.append(w * rgb)
    base_lum, pat_lum = base @ luma, pattern @ luma
    base_power = float((omega * base_lum).sum())
    limit = HARD_MAX_DYNAMIC_RANGE

    def floor(power: float) -> float:
        """The ambient a with (hi + a) / (lo + a) = limit, or 0 where it is below."""
        lum = base_lum + power * pat_lum
        hi, lo = float(lum.max()), float(lum.min())
        return max(0.0, (hi - limit * lo) / (limit - 1))

    def share_of(power: float) -> float:
        return power / (power + base_power + 4 * math.pi * floor(power))

    # the largest share the floor allows (power -> inf), and the power that gives the
    # drawn share (the share grows with the power: bisection on its logarithm)
    top = 1.0 / (1.0 + 4 * math.pi * float(pat_lum.max()) / (limit - 1))
    share = min(share, 0.95 * top)
    lo_p, hi_p = math.log(1e-9 * base_power), math.log(1e9 * base_power)
    for _ in range(80):
        mid = 0.5 * (lo_p + hi_p)
        lo_p, hi_p = (mid, hi_p) if share_of(math.exp(mid)) < share else (lo_p, mid)
    power = math.exp(0.5 * (lo_p + hi_p))
    data = base + power * pattern + floor(power) * (1 + 1e-6)
    powers = [power * p for p in powers]
    env = EnvironmentMap(data.astype(np.float32))
    return HardEnvironment(
        env, kind, int(seed), np.array(dirs), np.array(diams), np.array(powers, np.float64)
    )


def hard_family(n: int = 60, height: int = HARD_HEIGHT, start: int = 0) -> list:
    """``n`` members of :func:`hard_environment`, seeds ``start`` .. ``start + n - 1``
    (the kinds in turn)."""
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"n: expected an integer >= 1, got {n!r}")
    return [hard_environment(s, height) for s in range(int(start), int(start) + int(n))]
