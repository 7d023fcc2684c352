"""Pipeline modes: the ``fast`` and ``quality`` presets, overrides, and per-frame schedules.

A mode is a :class:`PipelineConfig`. Any field can be overridden with a dotted key
(``normals.method=angle``, ``lights=128``) from the command line or from a TOML file whose
tables mirror the config (``[normals] method = "angle"``). A schedule such as
``0:fast,24:quality`` switches modes at given frames without restarting the pipeline.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

from hullsplat.hull.photo import PhotoConfig
from hullsplat.hull.refine import RefineConfig
from hullsplat.hull.texture import TextureConfig
from hullsplat.hull.visual_hull import HullConfig
from hullsplat.lighting.lights import Material
from hullsplat.lighting.sampling import SamplerConfig
from hullsplat.splat.lowpass import LowpassConfig
from hullsplat.splat.normals import NormalConfig
from hullsplat.splat.render import RenderConfig
from hullsplat.splat.simplify import SimplifyConfig
from hullsplat.splat.surfels import SurfelConfig

MODES = ("fast", "quality")
#: The values of :attr:`PipelineConfig.shading`.
SHADINGS = ("lit", "unlit")

#: Tuple settings that are rows of numbers, by (config class, field): their shape. Given as
#: a nested list (``[[-1, 1], [-1, 1], [-1, 1]]``, in TOML or on the command line), as the
#: numbers in a row (``-1,1,-1,1,-1,1``) or ``none``.
_SHAPES: dict[tuple[type, str], tuple[int, int]] = {(HullConfig, "bounds"): (3, 2)}


@dataclass(frozen=True)
class PipelineConfig:
    """Every setting of one relit frame.

    Attributes
    ----------
    name : str
        The mode's name (reported per frame).
    hull, texture, lowpass, normals, surfels : stage configs
    refine : RefineConfig or None
        The photo-consistent depth (:func:`hull.refine.refine_depth`): the hull's surface
        moved to where the cameras agree on its colour, before the low-pass. None (the
        fast preset): the hull's depth as it is.
    photo : PhotoConfig or None
        The photo-consistent outline (:func:`hull.photo.photo_outline`); None: the hull's
        outline as it is. It needs every camera's own view of the hull, which the
        quality mode's texture makes anyway.
    simplify : SimplifyConfig or None
        None: one surfel per pixel.
    lights : int
        Number of point lights sampled from the mirror ball.
    sampler : str
        Light sampling method (``lighting.sampling.sample_lights``).
    sampler_cfg : SamplerConfig
    render : RenderConfig
    material : Material
    shadows : bool
        Embree shadow rays (:class:`lighting.shadows.ShadowScene`, through Open3D).
    feather_px : float
        The relit object's outline fades into the background over this many pixels
        (:func:`splat.render.feather_outline`; default 3, the quality preset 1; 0 for a
        hard edge). The hull's outermost pixels are its least certain: on the demo this
        takes fast mode's PSNR from 27.6 to 28.7 dB, and from 29.5 to 31.3 dB on a sphere
        in the same rig.
    shading : str
        ``"lit"`` (default): the surfels shaded with the lights sampled from the probe.
        ``"unlit"``: pass-through, each pixel is the view-dependent texture colour itself
        (the capture's own colours) through the same splatting and visibility, with no
        lights (none are sampled, and no shadows traced): for judging the geometry and
        texture against a capture camera's own image (``hullsplat bench real``).
    """

    name: str = "fast"
    hull: HullConfig = field(default_factory=HullConfig)
    texture: TextureConfig = field(default_factory=TextureConfig)
    lowpass: LowpassConfig = field(default_factory=LowpassConfig)
    normals: NormalConfig = field(default_factory=NormalConfig)
    surfels: SurfelConfig = field(default_factory=SurfelConfig)
    refine: RefineConfig | None = None
    photo: PhotoConfig | None = None
    simplify: SimplifyConfig | None = field(default_factory=SimplifyConfig)
    lights: int = 64
    sampler: str = "ll"
    sampler_cfg: SamplerConfig = field(default_factory=SamplerConfig)
    render: RenderConfig = field(default_factory=lambda: RenderConfig(mode="disc"))
    material: Material = field(
        default_factory=lambda: Material(diffuse=1.0, specular=0.15, shininess=24.0)
    )
    shadows: bool = False
    feather_px: float = 3.0
    shading: str = "lit"

    def __post_init__(self):
        if not (isinstance(self.lights, int) and self.lights >= 1):
            raise ValueError(f"lights: expected an integer >= 1, got {self.lights!r}")
        if not (isinstance(self.feather_px, int | float) and 0 <= self.feather_px < 1e6):
            raise ValueError(
                f"feather_px: expected a number of pixels >= 0, got {self.feather_px!r}"
            )
        if self.shading not in SHADINGS:
            raise ValueError(
                f"shading: expected one of {', '.join(SHADINGS)}, got {self.shading!r}"
            )


def preset(name: str) -> PipelineConfig:
    """The named mode: ``fast`` (live use) or ``quality`` (shadows, more lights, EWA splats)."""
    if name == "fast":
        # Texture visibility from the view's own hull points (a hull per camera costs far
        # more), in z-buffers at a quarter of the capture size: on the demo 6 ms a frame
        # less than at half size, for 0.04 dB of PSNR (27.70 against 27.74 dB).
        # Every other row and column of the hull's rays traced, the rest filled where the
        # traced ones agree (HullConfig.ray_step): the view's hull 30 % cheaper for the
        # same PSNR on the demo (28.80 against 28.78 dB). With a quarter of the rays,
        # half the epipolar bins pay better (one thread: 29.4 -> 27.5 ms a view).
        # Lights: the hybrid on the ball's pixels (point lights where the light is
        # concentrated, SH and a glossy residual for the rest): 47 dB on the worst of 64
        # hard environments relit at 64 lights, where the paper's LL (--set sampler=ll)
        # gives 19.6; 0.5 ms from a 640x480 ball frame to the lights on one core.
        return PipelineConfig(
            name="fast",
            hull=HullConfig(ray_step=2, bins_per_edge=0.5),
            texture=TextureConfig(visibility="points", visibility_scale=0.25),
            sampler="hybrid_fast",
            sampler_cfg=SamplerConfig(glossy_shininess=24.0),
        )
    if name == "quality":
        return PipelineConfig(
            name="quality",
            normals=NormalConfig(method="fals"),
            # every camera's own hull at a quarter of its size, for the texture's visibility
            # and the photo-consistent outline (one set of maps): on the demo 50-60 ms a
            # frame less than at half size, and 29.31 against 29.26 dB
            texture=TextureConfig(visibility_scale=0.25),
            # the photo-consistent depth (the same maps): on the demo 29.48 against 29.26 dB
            # relit; on the shipped Panoptic capture, its own colours rendered unlit into
            # six held-out cameras (frames 0, 20, 39), 22.16 against 21.60 dB
            refine=RefineConfig(visibility_scale=0.25),
            photo=PhotoConfig(visibility_scale=0.25),
            simplify=None,
            lights=96,
            sampler="median_cut",
            render=RenderConfig(mode="ewa"),
            shadows=True,
            # the photo-consistent outline has removed most of the hull's rim: a 3-pixel
            # fade then takes off more of the object than of the rim (27.70 -> 27.14 dB on
            # the demo), a 1-pixel one still helps a little (27.74 dB)
            feather_px=1.0,
        )
    raise ValueError(f"mode: expected one of {', '.join(MODES)}, got {name!r}")


def _coerce(value, kind, key: str, shape: tuple[int, int] | None = None):
    """``value`` (a TOML value or a command-line string) as the field type ``kind``; a tuple
    field with a ``shape`` (:data:`_SHAPES`) as that many rows of numbers."""
    if typing.get_origin(kind) in (typing.Union, types.UnionType):
        args = typing.get_args(kind)
        if type(None) in args and (value is None or str(value).lower() == "none"):
            return None
        kind = next(a for a in args if a is not type(None))  # X | None: coerce to X
    if kind is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
            return value.lower() in ("true", "1", "yes")
        raise ValueError(f"{key}: expected true or false, got {value!r}")
    if kind is int:
        try:
            if isinstance(value, bool) or float(value) != int(float(value)):
                raise ValueError
            return int(float(value))
        except (TypeError, ValueError):
            raise ValueError(f"{key}: expected an integer, got {value!r}") from None
    if kind is float:
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{key}: expected a number, got {value!r}") from None
    if kind is str:
        return str(value)
    if typing.get_origin(kind) is tuple or kind is tuple:
        if shape is not None:
            return _coerce_pairs(value, shape, key)
        if isinstance(value, str):
            value = [v for v in value.strip("()[] ").split(",") if v.strip()]
        try:
            return tuple(float(v) for v in value)
        except (TypeError, ValueError):
            raise ValueError(f"{key}: expected a list of numbers, got {value!r}") from None
    return value


def _coerce_pairs(value, shape: tuple[int, int], key: str) -> tuple:
    """``value`` as a tuple of ``shape[0]`` tuples of ``shape[1]`` floats: a nested list
    (TOML's ``[[a, b], [c, d]]``, or that text), or the numbers in a row (``a,b,c,d``)."""
    rows, cols = shape
    text = value
    if isinstance(value, str):
        body = value.strip()
        if body.startswith(("[", "(")) and body.count("[") + body.count("(") > 1:
            # nested brackets: read it as a TOML array, (a, b) written like [a, b]
            try:
                value = tomllib.loads("v = " + body.replace("(", "[").replace(")", "]"))["v"]
            except tomllib.TOMLDecodeError:
                value = None
        else:
            value = [v for v in body.strip("()[] ").split(",") if v.strip()]
    try:
        if isinstance(value, list | tuple) and all(isinstance(v, list | tuple) for v in value):
            out = tuple(tuple(float(x) for x in row) for row in value)
        elif isinstance(value, list | tuple) and len(value) == rows * cols:
            flat = [float(v) for v in value]
            out = tuple(tuple(flat[r * cols : (r + 1) * cols]) for r in range(rows))
        else:
            out = None
    except (TypeError, ValueError):
        out = None
    if out is None or len(out) != rows or any(len(row) != cols for row in out):
        raise ValueError(
            f"{key}: expected {rows} lists of {cols} numbers ([[a, b], ...]), {rows * cols} "
            f"numbers in a row (a,b,...) or none, got {text!r}"
        )
    return out


def override(cfg, key: str, value, _prefix: str = ""):
    """``cfg`` with the dotted field ``key`` set to ``value`` (strings are converted to the field's type)."""
    head, _, rest = key.partition(".")
    full = f"{_prefix}{head}"
    fields = {f.name: f for f in dataclasses.fields(cfg)}
    if head not in fields:
        raise ValueError(f"{full}: unknown setting (expected one of {', '.join(sorted(fields))})")
    hints = typing.get_type_hints(type(cfg))
    current = getattr(cfg, head)
    if rest:
        if current is None:
            kinds = [a for a in typing.get_args(hints[head]) if a is not type(None)]
            current = kinds[0]()
        if not dataclasses.is_dataclass(current):
            raise ValueError(f"{full}: is a plain value, it has no field {rest!r}")
        return dataclasses.replace(cfg, **{head: override(current, rest, value, f"{full}.")})
    group = _group_kind(hints[head])
    if group is not None and not isinstance(value, group):
        optional = _is_optional(hints[head])
        if not (optional and (value is None or str(value).strip().lower() == "none")):
            raise ValueError(
                f"{full}: is a group of settings, not a value; set its fields "
                f"({full}.NAME=VALUE)"
                + (f" or turn it off ({full}=none)" if optional else "")
                + f", got {value!r}"
            )
        value = None
    shape = _SHAPES.get((type(cfg), head))
    try:
        return dataclasses.replace(cfg, **{head: _coerce(value, hints[head], full, shape)})
    except (ValueError, TypeError) as e:
        msg = str(e)
        # configs name themselves (``HullConfig.bounds: ...`` or ``bounds: ...``): say it once
        for own in (f"{type(cfg).__name__}.{head}: ", f"{head}: "):
            msg = msg[len(own) :] if msg.startswith(own) else msg
        raise ValueError(msg if msg.startswith(full) else f"{full}: {msg}") from None


def _is_optional(kind) -> bool:
    return typing.get_origin(kind) in (typing.Union, types.UnionType) and type(
        None
    ) in typing.get_args(kind)


def _group_kind(kind):
    """The settings class (a dataclass) a field of type ``kind`` holds, or None for a plain
    value (``X`` or ``X | None``)."""
    if typing.get_origin(kind) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(kind) if a is not type(None)]
        kind = args[0] if len(args) == 1 else None
    return kind if isinstance(kind, type) and dataclasses.is_dataclass(kind) else None


def _flatten(table: dict, prefix: str = "") -> list[tuple[str, object]]:
    out = []
    for k, v in table.items():
        if isinstance(v, dict):
            out.extend(_flatten(v, f"{prefix}{k}."))
        else:
            out.append((f"{prefix}{k}", v))
    return out


def apply_overrides(
    cfg: PipelineConfig, pairs: list[str] = (), toml_path: str | None = None
) -> PipelineConfig:
    """Apply a TOML file's settings, then ``KEY=VALUE`` strings, to ``cfg``."""
    if toml_path:
        path = Path(toml_path)
        if not path.is_file():
            from hullsplat.fsio import why_not_a_file

            raise ValueError(f"{path}: {why_not_a_file(path, 'settings file')}")
        try:
            table = tomllib.loads(path.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"{path}: not valid TOML ({e})") from None
        except UnicodeDecodeError as e:
            raise ValueError(
                f"{path}: not a TOML settings file (not UTF-8 text: byte {e.start})"
            ) from None
        for key, value in _flatten(table):
            try:
                cfg = override(cfg, key, value)
            except ValueError as e:
                raise ValueError(f"{path}: {e}") from None
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set: expected KEY=VALUE, got {pair!r}")
        cfg = override(cfg, key.strip(), value.strip())
    return cfg


@dataclass(frozen=True)
class ModeSchedule:
    """Which mode each frame uses: ``starts`` sorted ascending, ``modes`` the same length."""

    starts: tuple[int, ...]
    modes: tuple[str, ...]

    @classmethod
    def parse(cls, text: str) -> ModeSchedule:
        """``"0:fast,24:quality"`` (or a bare mode name for the whole run)."""
        text = text.strip()
        if ":" not in text:
            preset(text)  # validates the name
            return cls((0,), (text,))
        starts, modes = [], []
        for part in text.split(","):
            frame, sep, mode = part.strip().partition(":")
            try:
                start = int(frame)
            except ValueError:
                raise ValueError(
                    f"--mode-schedule: expected FRAME:MODE, got {part.strip()!r}"
                ) from None
            if start < 0:
                raise ValueError(f"--mode-schedule: frame numbers must be >= 0, got {start}")
            preset(mode.strip())
            starts.append(start)
            modes.append(mode.strip())
        if starts != sorted(set(starts)):
            raise ValueError(f"--mode-schedule: frames must increase, got {starts}")
        if starts[0] != 0:
            starts.insert(0, 0)
            modes.insert(0, "fast")
        return cls(tuple(starts), tuple(modes))

    def mode_at(self, frame: int) -> str:
        mode = self.modes[0]
        for start, m in zip(self.starts, self.modes, strict=True):
            if frame >= start:
                mode = m
        return mode
