"""Recipes: everything that fixes a synthetic data set, validated with clear errors.

A recipe is a TOML or JSON document whose tables mirror the frozen dataclasses below
(``[scene]``, ``[motion]``, ``[rig]``, ``[virtual]``, ``[capture]``, ``[environment]``,
``[probe]``). Every key is optional and takes the documented default; an unknown key, a
value of the wrong type or out of range raises :class:`RecipeError` naming the field path
(``rig.num_cameras``) and the file. The same recipe and hullsplat version give
byte-identical data sets.

Shipped recipes live in ``datasets_synth/recipes/``: ``tiny`` (for tests), ``demo`` and
``bench``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

SHIPPED = ("tiny", "demo", "bench")
SCENE_KINDS = ("humanoid", "sphere", "torus", "pyvista")
PYVISTA_MESHES = ("ant", "airplane", "nut", "globe")
PATTERNS = ("checks", "stripes")
LAYOUTS = ("ring", "dome")
ENVIRONMENT_KINDS = ("sky", "probe")


class RecipeError(ValueError):
    """A recipe is malformed; the message names the field path and the source."""


# ------------------------------------------------------------------ field specs
def _f(default, kind: str, **check):
    """A dataclass field with its validation rule in the metadata."""
    return field(default=default, metadata={"kind": kind, **check})


def _section(cls):
    return field(default_factory=cls, metadata={"kind": "section", "cls": cls})


@dataclass(frozen=True)
class SceneSpec:
    """What is filmed.

    Attributes
    ----------
    kind : str
        ``humanoid`` (articulated, walks, turns and waves), ``sphere``, ``torus`` or
        ``pyvista`` (a mesh that ships inside the pyvista package). Default ``humanoid``.
    pyvista_mesh : str
        For ``kind = "pyvista"``: ``ant``, ``airplane``, ``nut`` or ``globe``. Default ``ant``.
    height_m : float
        Height of the humanoid, metres. Default 1.75.
    size_m : float
        Largest extent of the other objects (sphere diameter, torus outer diameter), metres.
        Default 1.0.
    position : (3,) float
        Centre of a rigid object (the humanoid walks around this point, feet on its
        height), metres. Default (0, 0, 0).
    detail : int
        Tessellation level, 1 (coarse) to 6 (fine). Default 3.
    pattern : str
        Albedo pattern: ``checks`` or ``stripes`` (the humanoid also colours each body part).
        Default ``checks``.
    pattern_scale_m : float
        Period of the pattern, metres. Default 0.12.
    """

    kind: str = _f("humanoid", "choice", choices=SCENE_KINDS)
    pyvista_mesh: str = _f("ant", "choice", choices=PYVISTA_MESHES)
    height_m: float = _f(1.75, "float", gt=0.0)
    size_m: float = _f(1.0, "float", gt=0.0)
    position: tuple[float, float, float] = _f((0.0, 0.0, 0.0), "vec3")
    detail: int = _f(3, "int", min=1, max=6)
    pattern: str = _f("checks", "choice", choices=PATTERNS)
    pattern_scale_m: float = _f(0.12, "float", gt=0.0)


@dataclass(frozen=True)
class MotionSpec:
    """How the object moves; time is ``frame / fps`` seconds.

    Attributes
    ----------
    spin_deg_per_s : float
        Rigid objects: turn about +Y. Default 30.
    bob_m, bob_hz : float
        Rigid objects: vertical oscillation amplitude (metres) and frequency. Default 0.05, 0.5.
    walk_radius_m : float
        Humanoid: radius of the circle it walks on (0 = walks on the spot, turning). Default 0.3.
    lap_s : float
        Humanoid: seconds per lap of that circle (sets how fast it turns). Default 8.
    step_hz : float
        Humanoid: gait cycles per second (0 = no leg motion). Default 1.
    wave_period_s : float
        Humanoid: period of the right arm's raise-wave-lower cycle. Default 3.
    """

    spin_deg_per_s: float = _f(30.0, "float")
    bob_m: float = _f(0.05, "float", min=0.0)
    bob_hz: float = _f(0.5, "float", min=0.0)
    walk_radius_m: float = _f(0.3, "float", min=0.0)
    lap_s: float = _f(8.0, "float", gt=0.0)
    step_hz: float = _f(1.0, "float", min=0.0)
    wave_period_s: float = _f(3.0, "float", gt=0.0)


@dataclass(frozen=True)
class RigSpec:
    """The capture cameras, all looking at ``target``.

    Attributes
    ----------
    layout : str
        ``ring`` (one elevation, equal azimuth steps) or ``dome`` (a spiral over the cap
        between ``elevation_deg`` and ``max_elevation_deg``). Default ``ring``.
    num_cameras : int
        Default 8.
    width, height : int
        Image size, pixels. Default 512 x 512.
    fov_y_deg : float
        Vertical field of view. Default 40.
    distance_m : float
        Distance from each camera to the target. Default 4.2.
    elevation_deg : float
        Ring elevation (dome: lowest elevation). Default 10.
    max_elevation_deg : float
        Dome only: highest elevation. Default 60.
    azimuth_offset_deg : float
        Azimuth of camera 0; azimuth 0 looks from +Z (the humanoid's front). Default 0.
    target : (3,) float or None
        Look-at point, metres; None (the default) = the centre of the object's bounding box
        over all frames.
    """

    layout: str = _f("ring", "choice", choices=LAYOUTS)
    num_cameras: int = _f(8, "int", min=1, max=256)
    width: int = _f(512, "int", min=1, max=8192)
    height: int = _f(512, "int", min=1, max=8192)
    fov_y_deg: float = _f(40.0, "float", gt=0.0, lt=180.0)
    distance_m: float = _f(4.2, "float", gt=0.0)
    elevation_deg: float = _f(10.0, "float", min=-89.0, max=89.0)
    max_elevation_deg: float = _f(60.0, "float", min=-89.0, max=89.0)
    azimuth_offset_deg: float = _f(0.0, "float")
    target: tuple[float, float, float] | None = _f(None, "vec3", optional=True)


@dataclass(frozen=True)
class VirtualSpec:
    """The virtual view (the one to relight), placed like a rig camera; ground truth is
    rendered for it. Unset fields take the rig's value.

    Attributes
    ----------
    azimuth_deg, elevation_deg : float
        Default 22.5 and 20 (between the default rig's cameras, above them).
    distance_m, fov_y_deg : float or None
        Default: the rig's.
    width, height : int or None
        Default: the rig's.
    """

    azimuth_deg: float = _f(22.5, "float")
    elevation_deg: float = _f(20.0, "float", min=-89.0, max=89.0)
    distance_m: float | None = _f(None, "float", gt=0.0, optional=True)
    fov_y_deg: float | None = _f(None, "float", gt=0.0, lt=180.0, optional=True)
    width: int | None = _f(None, "int", min=1, max=8192, optional=True)
    height: int | None = _f(None, "int", min=1, max=8192, optional=True)


@dataclass(frozen=True)
class CaptureSpec:
    """How capture images are stored.

    Attributes
    ----------
    png_compression : int
        zlib level of the PNG files, 0-9 (1 is fast and small enough). Default 1.
    noise_std : float
        Standard deviation of Gaussian sensor noise added to the 8-bit colour images, in
        8-bit levels, seeded from (seed, frame, camera). Default 0 (noise-free).
    """

    png_compression: int = _f(1, "int", min=0, max=9)
    noise_std: float = _f(0.0, "float", min=0.0)


@dataclass(frozen=True)
class EnvironmentSpec:
    """The light around the object, one HDR lat-long map per frame.

    Attributes
    ----------
    kind : str
        ``sky`` (procedural sky, a sun and coloured lights that move) or ``probe`` (a real
        lat-long light probe turning about +Y). Default ``sky``.
    height : int
        Map height H (the map is H x 2H). Default 128.
    probe_file : str
        ``probe`` only: a lat-long ``.hdr``/``.exr``, relative to ``probes/`` of the real
        data folder (``$HULLSPLAT_REAL_DATA`` or ``../shared/data/real`` beside the project),
        or absolute. Default ``latlong/ennis_256x128.hdr``.
    rotation_deg_per_s : float
        ``probe`` only: turn rate about +Y. Default 15.
    intensity : float
        Scale of the whole map. Default 1.
    sun_intensity, sun_size_deg : float
        Sun radiance and angular diameter. Default 150, 4.
    sun_elevation_deg, sun_azimuth_deg : float
        Sun position at time 0. Default 40, 30.
    sun_speed_deg_per_s : float
        Sun azimuth rate. Default 5.
    num_lights : int
        Coloured lights (hue and start azimuth drawn from the seed). Default 3.
    light_intensity, light_size_deg : float
        Their radiance and angular diameter. Default 60, 8.
    light_elevation_deg : float
        Their mean elevation (each oscillates by 10 degrees about it). Default 15.
    light_speed_deg_per_s : float
        Their azimuth rate (direction and a factor 0.5-1.5 drawn from the seed). Default 30.
    """

    kind: str = _f("sky", "choice", choices=ENVIRONMENT_KINDS)
    height: int = _f(128, "int", min=4, max=4096)
    probe_file: str = _f("latlong/ennis_256x128.hdr", "str")
    rotation_deg_per_s: float = _f(15.0, "float")
    intensity: float = _f(1.0, "float", min=0.0)
    sun_intensity: float = _f(150.0, "float", min=0.0)
    sun_size_deg: float = _f(4.0, "float", gt=0.0, lt=90.0)
    sun_elevation_deg: float = _f(40.0, "float", min=-90.0, max=90.0)
    sun_azimuth_deg: float = _f(30.0, "float")
    sun_speed_deg_per_s: float = _f(5.0, "float")
    num_lights: int = _f(3, "int", min=0, max=16)
    light_intensity: float = _f(60.0, "float", min=0.0)
    light_size_deg: float = _f(8.0, "float", gt=0.0, lt=90.0)
    light_elevation_deg: float = _f(15.0, "float", min=-90.0, max=90.0)
    light_speed_deg_per_s: float = _f(30.0, "float")


@dataclass(frozen=True)
class ProbeSpec:
    """The mirror-ball video: a ball of radius ``radius_m`` at ``center`` filmed by its own
    perspective camera at ``distance_m`` from the ball centre.

    Attributes
    ----------
    width, height : int
        Probe image size. Default 640 x 480.
    fov_y_deg : float
        Probe camera's vertical field of view. Default 16.
    distance_m, radius_m : float
        Camera-to-centre distance and ball radius, metres. Default 1.0, 0.1.
    center : (3,) float
        Ball centre, world, metres. Default (0, 0, 0).
    azimuth_deg, elevation_deg : float
        Direction from the ball to its camera; (0, 0) puts the camera at
        ``center + (0, 0, -distance)`` as in the paper. Default 0, 0.
    occluder_deg : float
        Angular radius of the camera's own reflection (its blind spot). Default 4.
    side_view_deg : float
        0 (default): one camera films the ball. Otherwise a second camera, the same but
        this many degrees round the ball about +Y (azimuth), films it at the same time,
        into ``probe_side/``: the two views show every direction, where one cannot show
        what lies behind the ball or behind its own camera; ``hullsplat run`` then uses
        both (90 is the usual choice).
    supersample : int
        Each pixel is the mean of S x S points spread evenly over it, as a sensor
        integrates its pixel's area (default 2; 1: what the pixel's centre sees). Near the
        ball's outline one pixel spans several degrees of directions: a source smaller
        than that (a 0.5 degree sun) falls between point-sampled pixel centres or fills a
        whole footprint, and the light sampled from the frame with it.
    occluder_color : (3,) float
        Linear RGB of that reflection. Default (0.02, 0.02, 0.02).
    background_top, background_bottom : (3,) float
        Linear RGB of the vertical gradient backdrop around the ball. Default
        (0.30, 0.30, 0.32) and (0.06, 0.06, 0.06).
    preview_exposure : float
        Exposure of the 8-bit tone-mapped preview (Reinhard, then sRGB). Default 1.
    """

    width: int = _f(640, "int", min=1, max=8192)
    height: int = _f(480, "int", min=1, max=8192)
    fov_y_deg: float = _f(16.0, "float", gt=0.0, lt=180.0)
    distance_m: float = _f(1.0, "float", gt=0.0)
    radius_m: float = _f(0.1, "float", gt=0.0)
    center: tuple[float, float, float] = _f((0.0, 0.0, 0.0), "vec3")
    azimuth_deg: float = _f(0.0, "float")
    elevation_deg: float = _f(0.0, "float", min=-89.0, max=89.0)
    occluder_deg: float = _f(4.0, "float", min=0.0, lt=90.0)
    side_view_deg: float = _f(0.0, "float", min=-180.0, max=180.0)
    supersample: int = _f(2, "int", min=1, max=8)
    occluder_color: tuple[float, float, float] = _f((0.02, 0.02, 0.02), "vec3", min=0.0)
    background_top: tuple[float, float, float] = _f((0.30, 0.30, 0.32), "vec3", min=0.0)
    background_bottom: tuple[float, float, float] = _f((0.06, 0.06, 0.06), "vec3", min=0.0)
    preview_exposure: float = _f(1.0, "float", gt=0.0)


@dataclass(frozen=True)
class Recipe:
    """A whole synthetic data set.

    Attributes
    ----------
    name : str
        Letters, digits, ``-`` and ``_``. Default ``custom``.
    seed : int
        Seeds everything random (light placement, sensor noise). Default 0.
    num_frames : int
        Default 24.
    fps : float
        Frames per second (time of frame f is f / fps). Default 24.
    scene, motion, rig, virtual, capture, environment, probe
        The sections above.
    """

    name: str = _f("custom", "str", pattern=r"[A-Za-z0-9_-]+")
    seed: int = _f(0, "int", min=0, max=2**63 - 1)
    num_frames: int = _f(24, "int", min=1, max=1_000_000)
    fps: float = _f(24.0, "float", gt=0.0)
    scene: SceneSpec = _section(SceneSpec)
    motion: MotionSpec = _section(MotionSpec)
    rig: RigSpec = _section(RigSpec)
    virtual: VirtualSpec = _section(VirtualSpec)
    capture: CaptureSpec = _section(CaptureSpec)
    environment: EnvironmentSpec = _section(EnvironmentSpec)
    probe: ProbeSpec = _section(ProbeSpec)

    def to_dict(self) -> dict:
        """The full normalised recipe: every field, defaults filled in, JSON-ready."""
        return _to_plain(dataclasses.asdict(self))

    def with_overrides(self, overrides: dict, source: str = "overrides") -> Recipe:
        """A new recipe with dotted-path overrides, e.g. ``{"rig.num_cameras": 4}``, validated."""
        data = self.to_dict()
        for key, value in overrides.items():
            parts = key.split(".")
            node = data
            for p in parts[:-1]:
                if not isinstance(node.get(p), dict):
                    raise RecipeError(f"{source}: unknown key {key!r}")
                node = node[p]
            node[parts[-1]] = value
        return recipe_from_dict(data, source)

    # ------------------------------------------------------ derived settings
    @property
    def virtual_width(self) -> int:
        return self.virtual.width if self.virtual.width is not None else self.rig.width

    @property
    def virtual_height(self) -> int:
        return self.virtual.height if self.virtual.height is not None else self.rig.height

    @property
    def virtual_distance_m(self) -> float:
        v = self.virtual.distance_m
        return v if v is not None else self.rig.distance_m

    @property
    def virtual_fov_y_deg(self) -> float:
        v = self.virtual.fov_y_deg
        return v if v is not None else self.rig.fov_y_deg


def _to_plain(obj):
    if isinstance(obj, dict):
        return {k: _to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_to_plain(v) for v in obj]
    return obj


# ------------------------------------------------------------------ validation
def _type_name(value) -> str:
    return "a table" if isinstance(value, dict) else type(value).__name__


def _describe_range(meta: dict) -> str:
    parts = []
    if "min" in meta:
        parts.append(f">= {meta['min']:g}")
    if "gt" in meta:
        parts.append(f"> {meta['gt']:g}")
    if "max" in meta:
        parts.append(f"<= {meta['max']:g}")
    if "lt" in meta:
        parts.append(f"< {meta['lt']:g}")
    return " and ".join(parts)


def _in_range(x: float, meta: dict) -> bool:
    return (
        ("min" not in meta or x >= meta["min"])
        and ("gt" not in meta or x > meta["gt"])
        and ("max" not in meta or x <= meta["max"])
        and ("lt" not in meta or x < meta["lt"])
    )


def _check_value(path: str, value, meta: dict, source: str):
    """Validate one leaf value against its field's metadata; return the normalised value."""
    kind = meta["kind"]

    def fail(expected: str):
        raise RecipeError(f"{path}: expected {expected}, got {value!r} (in {source})")

    if value is None:
        if meta.get("optional"):
            return None
        fail({"int": "an integer", "float": "a number", "vec3": "3 numbers"}.get(kind, "a value"))
    rng = _describe_range(meta)
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            fail(f"an integer {rng}".rstrip())
        if not _in_range(value, meta):
            fail(f"an integer {rng}")
        return int(value)
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            fail(f"a number {rng}".rstrip())
        if not math.isfinite(value):
            fail(f"a finite number {rng}".rstrip())
        if not _in_range(value, meta):
            fail(f"a number {rng}")
        return float(value)
    if kind == "str":
        if not isinstance(value, str):
            fail("a string")
        if "pattern" in meta and not re.fullmatch(meta["pattern"], value):
            fail(f"a string matching {meta['pattern']}")
        return value
    if kind == "choice":
        if not isinstance(value, str) or value not in meta["choices"]:
            fail("one of " + ", ".join(repr(c) for c in meta["choices"]))
        return value
    if kind == "vec3":
        ok = (
            isinstance(value, (list, tuple))
            and len(value) == 3
            and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in value
            )
        )
        if not ok or not all(_in_range(float(v), meta) for v in value):
            fail(f"3 finite numbers {rng}".rstrip())
        return tuple(float(v) for v in value)
    raise AssertionError(f"unknown field kind {kind}")  # pragma: no cover - programming error


def _parse_section(cls, data, path: str, source: str):
    where = path or "recipe"
    if not isinstance(data, dict):
        raise RecipeError(f"{where}: expected a table, got {_type_name(data)} (in {source})")
    known = {f.name: f for f in fields(cls)}
    for key in data:
        if key not in known:
            full = f"{path}.{key}" if path else key
            raise RecipeError(
                f"{source}: unknown key {full!r} (known in {where}: {', '.join(known)})"
            )
    kwargs = {}
    for name, f in known.items():
        if name not in data:
            continue
        sub = f"{path}.{name}" if path else name
        if f.metadata["kind"] == "section":
            kwargs[name] = _parse_section(f.metadata["cls"], data[name], sub, source)
        else:
            kwargs[name] = _check_value(sub, data[name], f.metadata, source)
    return cls(**kwargs)


def _check_consistency(r: Recipe, source: str) -> None:
    """Rules that span several fields."""
    if r.rig.layout == "dome" and r.rig.max_elevation_deg < r.rig.elevation_deg:
        raise RecipeError(
            f"rig.max_elevation_deg: expected >= rig.elevation_deg ({r.rig.elevation_deg:g}) "
            f"for a dome, got {r.rig.max_elevation_deg:g} (in {source})"
        )
    p = r.probe
    if p.distance_m <= p.radius_m * 1.01:
        raise RecipeError(
            f"probe.distance_m: expected more than the ball radius ({p.radius_m:g} m), "
            f"got {p.distance_m:g} (in {source})"
        )
    ball_half_deg = math.degrees(math.asin(p.radius_m / p.distance_m))
    half_h = p.fov_y_deg / 2
    half_w = math.degrees(math.atan(math.tan(math.radians(p.fov_y_deg) / 2) * p.width / p.height))
    if ball_half_deg >= min(half_h, half_w):
        raise RecipeError(
            f"probe.fov_y_deg: the ball (angular radius {ball_half_deg:.3g} deg) does not fit in "
            f"the {p.width}x{p.height} probe image (half field of view {min(half_h, half_w):.3g} deg); "
            f"widen the field of view or move the camera back (in {source})"
        )
    if r.environment.kind == "probe" and not r.environment.probe_file:
        raise RecipeError(
            f"environment.probe_file: expected a file name for kind 'probe', got '' (in {source})"
        )


def recipe_from_dict(data: dict, source: str = "<dict>") -> Recipe:
    """Validate a parsed recipe document.

    Parameters
    ----------
    data : dict
        Nested tables as TOML/JSON give them.
    source : str
        Names the document in error messages (a file path).

    Raises
    ------
    RecipeError
        Naming the field path and ``source``.
    """
    recipe = _parse_section(Recipe, data, "", source)
    _check_consistency(recipe, source)
    return recipe


def shipped_recipe_path(name: str) -> Path:
    """Path of a shipped recipe (``tiny``, ``demo``, ``bench``)."""
    return Path(__file__).resolve().parent / "recipes" / f"{name}.toml"


def load_recipe(name_or_path: str, overrides: dict | None = None) -> Recipe:
    """Load a shipped recipe by name or a ``.toml``/``.json`` file, validated.

    Parameters
    ----------
    name_or_path : str
        ``tiny``, ``demo``, ``bench``, or a path to a recipe file.
    overrides : dict, optional
        Dotted-path values applied on top, e.g. ``{"num_frames": 2}``.

    Returns
    -------
    Recipe
        A file without a ``name`` key is named after its stem.
    """
    text = str(name_or_path)
    if text in SHIPPED:
        path = shipped_recipe_path(text)
    else:
        path = Path(text)
        if path.suffix.lower() not in (".toml", ".json"):
            raise RecipeError(
                f"{text}: expected a shipped recipe ({', '.join(SHIPPED)}) or a .toml/.json file"
            )
        if not path.is_file():
            from hullsplat.fsio import why_not_a_file

            raise RecipeError(f"{path}: {why_not_a_file(path, 'recipe file')}")
    raw = path.read_bytes()
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(raw.decode())
        else:
            data = tomllib.loads(raw.decode())
    except (json.JSONDecodeError, tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise RecipeError(f"{path}: not a valid {path.suffix[1:].upper()} document ({e})") from None
    if not isinstance(data, dict):
        raise RecipeError(f"{path}: expected a table at the top level, got {_type_name(data)}")
    if "name" not in data:
        stem = re.sub(r"[^A-Za-z0-9_-]", "_", path.stem) or "custom"
        data = {"name": stem, **data}
    source = text if text in SHIPPED else str(path)
    recipe = recipe_from_dict(data, source)
    if overrides:
        recipe = recipe.with_overrides(overrides, source=f"{source} (overrides)")
    return recipe
