"""Settings that are not plain values: ``hull.bounds`` (three [min, max] pairs) from the
command line and from TOML, and a group of settings given a value."""

from __future__ import annotations

import pytest
from hullsplat.hull.visual_hull import HullConfig
from hullsplat.tools.modes import PipelineConfig, apply_overrides, preset

BOX = ((-1.0, 1.0), (-2.0, 2.5), (0.0, 3.0))


@pytest.mark.parametrize(
    "text",
    [
        "[[-1, 1], [-2, 2.5], [0, 3]]",
        "[[-1,1],[-2,2.5],[0,3]]",
        "((-1, 1), (-2, 2.5), (0, 3))",
        "-1,1,-2,2.5,0,3",
        "-1, 1, -2, 2.5, 0, 3",
        "(-1, 1, -2, 2.5, 0, 3)",
    ],
)
@pytest.mark.parametrize("mode", ["fast", "quality"])
def test_bounds_from_the_command_line(text, mode):
    cfg = apply_overrides(preset(mode), [f"hull.bounds={text}"])
    assert isinstance(cfg, PipelineConfig) and isinstance(cfg.hull, HullConfig)
    assert cfg.hull.bounds == BOX
    # the other hull settings are the preset's
    assert cfg.hull.ray_step == preset(mode).hull.ray_step
    assert cfg.name == mode


def test_bounds_from_toml(tmp_path):
    toml = tmp_path / "box.toml"
    toml.write_text("[hull]\nbounds = [[-1, 1], [-2, 2.5], [0, 3]]\nmin_views = 3\n")
    cfg = apply_overrides(preset("fast"), [], str(toml))
    assert cfg.hull.bounds == BOX
    assert cfg.hull.min_views == 3
    # TOML's dotted keys and the flat form of six numbers work too
    toml.write_text("hull.bounds = [-1, 1, -2, 2.5, 0, 3]\n")
    assert apply_overrides(preset("fast"), [], str(toml)).hull.bounds == BOX


def test_bounds_none_restores_automatic_bounds(tmp_path):
    boxed = apply_overrides(preset("fast"), ["hull.bounds=-1,1,-1,1,-1,1"])
    assert boxed.hull.bounds is not None
    for text in ("none", "None", "NONE"):
        assert apply_overrides(boxed, [f"hull.bounds={text}"]).hull.bounds is None
    toml = tmp_path / "none.toml"
    toml.write_text('[hull]\nbounds = "none"\n')
    assert apply_overrides(boxed, [], str(toml)).hull.bounds is None


def test_command_line_wins_over_toml(tmp_path):
    toml = tmp_path / "box.toml"
    toml.write_text("[hull]\nbounds = [[-5, 5], [-5, 5], [-5, 5]]\n")
    cfg = apply_overrides(preset("fast"), ["hull.bounds=-1,1,-2,2.5,0,3"], str(toml))
    assert cfg.hull.bounds == BOX


@pytest.mark.parametrize(
    "text",
    [
        "1,2,3",  # too few numbers
        "-1,1,-1,1,-1,1,0",  # too many
        "[[-1, 1], [-1, 1]]",  # two pairs
        "[[-1, 1, 0], [-1, 1, 0], [-1, 1, 0]]",  # triples
        "[[-1, 1], [-1, 1], [-1, x]]",  # not a number
        "[[-1, 1], [-1, 1], [-1, 1]",  # unbalanced
        "a,b,c,d,e,f",
        "",
        "1,-1,0,1,0,1",  # min > max: HullConfig's own check
        "nan,1,0,1,0,1",  # not finite
    ],
)
def test_malformed_bounds_name_the_setting(text):
    with pytest.raises(ValueError, match=r"^hull\.bounds: expected") as info:
        apply_overrides(preset("fast"), [f"hull.bounds={text}"])
    msg = str(info.value)
    assert "\n" not in msg
    assert "bounds: bounds" not in msg  # the config's own name is said once


@pytest.mark.parametrize(
    "body",
    [
        "[hull]\nbounds = [[-1, 1], [-1, 1]]\n",
        "[hull]\nbounds = [[-1, 1], [-1, 1], [-1, 'x']]\n",
        "[hull]\nbounds = 3\n",
        "[hull]\nbounds = [1, 2, 3]\n",
    ],
)
def test_malformed_bounds_in_toml_name_the_file_and_the_setting(tmp_path, body):
    toml = tmp_path / "bad.toml"
    toml.write_text(body)
    with pytest.raises(ValueError, match=r"bad\.toml: hull\.bounds: expected"):
        apply_overrides(preset("fast"), [], str(toml))


@pytest.mark.parametrize(
    "pair, name, optional",
    [
        ("normals=3", "normals", False),
        ("hull=1", "hull", False),
        ("hull=none", "hull", False),  # not optional: it cannot be turned off
        ("render=ewa", "render", False),
        ("photo=3", "photo", True),
        ("simplify=yes", "simplify", True),
    ],
)
def test_a_group_of_settings_given_a_value(pair, name, optional):
    with pytest.raises(ValueError) as info:
        apply_overrides(preset("quality"), [pair])
    msg = str(info.value)
    assert info.type is ValueError  # not a TypeError from deep inside a stage
    assert msg.startswith(f"{name}: is a group of settings")
    assert f"{name}.NAME=VALUE" in msg
    assert ("=none" in msg) == optional
    assert "\n" not in msg


@pytest.mark.parametrize("value", ["3", '"angle"'])
def test_a_group_of_settings_given_a_value_in_toml(tmp_path, value):
    toml = tmp_path / "g.toml"
    toml.write_text(f"normals = {value}\n")
    with pytest.raises(ValueError, match=r"g\.toml: normals: is a group of settings"):
        apply_overrides(preset("fast"), [], str(toml))


def test_optional_groups_still_turn_off_and_on():
    cfg = apply_overrides(preset("quality"), ["photo=none", "simplify=none"])
    assert cfg.photo is None and cfg.simplify is None
    # a field of a group that is off turns it on with its defaults
    cfg = apply_overrides(cfg, ["simplify.target_fraction=0.5"])
    assert cfg.simplify is not None and cfg.simplify.target_fraction == 0.5
    # nested fields of a group are still set one by one
    cfg = apply_overrides(preset("fast"), ["normals.method=angle", "hull.min_views=3"])
    assert (cfg.normals.method, cfg.hull.min_views) == ("angle", 3)


def test_bounds_through_the_run_command_line(tmp_path):
    # argparse hands --set and --config over as they are typed; every scheduled mode gets them
    from hullsplat.tools.cli import build_parser
    from hullsplat.tools.modes import ModeSchedule
    from hullsplat.tools.relight import _configs

    toml = tmp_path / "run.toml"
    toml.write_text("[hull]\nmin_views = 3\n")
    args = build_parser().parse_args(
        ["run", "ds", "--out", "o", "--set", "hull.bounds=[[-1, 1], [-2, 2.5], [0, 3]]"]
        + ["--config", str(toml)]
    )
    configs = _configs(ModeSchedule.parse("0:fast,2:quality"), args.set, args.config)
    assert set(configs) == {"fast", "quality"}
    for cfg in configs.values():
        assert cfg.hull.bounds == BOX and cfg.hull.min_views == 3
