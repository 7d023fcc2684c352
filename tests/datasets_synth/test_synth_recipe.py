import json

import pytest
from hullsplat.datasets_synth.recipe import (
    SHIPPED,
    Recipe,
    RecipeError,
    load_recipe,
    recipe_from_dict,
)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_recipes_load_and_round_trip(name):
    recipe = load_recipe(name)
    assert recipe.name == name
    again = recipe_from_dict(recipe.to_dict(), "to_dict")
    assert again == recipe
    json.dumps(recipe.to_dict())  # JSON-ready


def test_shipped_sizes_are_as_documented():
    tiny, demo = load_recipe("tiny"), load_recipe("demo")
    assert (tiny.rig.num_cameras, tiny.num_frames, tiny.rig.width, tiny.rig.height) == (
        4,
        3,
        128,
        128,
    )
    assert (demo.rig.num_cameras, demo.num_frames, demo.rig.width, demo.rig.height) == (
        8,
        48,
        512,
        512,
    )
    assert (demo.probe.width, demo.probe.height) == (640, 480)
    assert demo.scene.kind == "humanoid"


def test_defaults_fill_every_field():
    d = Recipe().to_dict()
    assert d["rig"]["num_cameras"] == 8 and d["rig"]["width"] == 512
    assert d["rig"]["target"] is None  # None = centre of the object's bounding box
    assert set(d) == {
        *("name", "seed", "num_frames", "fps"),
        *("scene", "motion", "rig", "virtual", "capture", "environment", "probe"),
    }


def test_toml_and_json_files_load(tmp_path):
    toml = tmp_path / "small one.toml"
    toml.write_text("seed = 3\n[rig]\nnum_cameras = 2\nwidth = 64\nheight = 48\n")
    r = load_recipe(str(toml))
    assert r.name == "small_one"  # named after the file
    assert (r.seed, r.rig.num_cameras, r.rig.width, r.rig.height) == (3, 2, 64, 48)
    js = tmp_path / "r.json"
    js.write_text(json.dumps(r.to_dict()))
    assert load_recipe(str(js)) == r


def _write(tmp_path, text, name="r.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_unknown_key_names_the_key_and_the_file(tmp_path):
    path = _write(tmp_path, "[rig]\nnum_cameras = 4\ncamera_count = 4\n")
    with pytest.raises(RecipeError, match=r"unknown key 'rig\.camera_count'") as e:
        load_recipe(path)
    assert path in str(e.value)
    with pytest.raises(RecipeError, match=r"unknown key 'frames'"):
        load_recipe(_write(tmp_path, "frames = 3\n", "top.toml"))


def test_unknown_section_is_refused(tmp_path):
    with pytest.raises(RecipeError, match=r"unknown key 'lights'"):
        load_recipe(_write(tmp_path, "[lights]\nn = 3\n"))


@pytest.mark.parametrize(
    ("text", "field", "expected"),
    [
        ('[rig]\nwidth = "512"\n', "rig.width", "an integer"),
        ("[rig]\nwidth = 512.5\n", "rig.width", "an integer"),
        ("[rig]\nnum_cameras = true\n", "rig.num_cameras", "an integer"),
        ('fps = "fast"\n', "fps", "a number"),
        ("[scene]\nkind = 3\n", "scene.kind", "one of"),
        ('[scene]\nkind = "teapot"\n', "scene.kind", "one of"),
        ("[probe]\ncenter = [0, 1]\n", "probe.center", "3 finite numbers"),
        ("rig = 3\n", "rig", "a table"),
    ],
)
def test_wrong_type_names_the_field(tmp_path, text, field, expected):
    with pytest.raises(RecipeError) as e:
        load_recipe(_write(tmp_path, text))
    msg = str(e.value)
    assert msg.startswith(f"{field}: expected {expected}"), msg


@pytest.mark.parametrize(
    "field",
    [
        "num_frames",
        "fps",
        "rig.num_cameras",
        "rig.width",
        "rig.height",
        "rig.distance_m",
        "rig.fov_y_deg",
        "virtual.width",
        "virtual.distance_m",
        "probe.width",
        "probe.height",
        "probe.radius_m",
        "probe.distance_m",
        "environment.height",
        "scene.size_m",
        "scene.height_m",
        "scene.detail",
        "scene.pattern_scale_m",
        "motion.lap_s",
    ],
)
@pytest.mark.parametrize("value", [0, -2])
def test_zero_or_negative_sizes_and_counts_name_the_field(field, value):
    with pytest.raises(RecipeError) as e:
        Recipe().with_overrides({field: value})
    assert str(e.value).startswith(f"{field}: expected "), str(e.value)
    assert f"got {value}" in str(e.value)


def test_error_message_reads_as_documented():
    with pytest.raises(RecipeError) as e:
        load_recipe("tiny", {"rig.num_cameras": 0})
    assert str(e.value).startswith("rig.num_cameras: expected an integer >= 1")
    assert "got 0" in str(e.value) and "tiny" in str(e.value)


def test_probe_ball_must_fit_its_image():
    with pytest.raises(RecipeError, match=r"^probe\.fov_y_deg: the ball"):
        Recipe().with_overrides({"probe.fov_y_deg": 5.0})
    with pytest.raises(RecipeError, match=r"^probe\.distance_m"):
        Recipe().with_overrides({"probe.distance_m": 0.1, "probe.radius_m": 0.1})


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(RecipeError, match="recipe file not found"):
        load_recipe(str(tmp_path / "absent.toml"))
    with pytest.raises(RecipeError, match="shipped recipe"):
        load_recipe("huge")
    with pytest.raises(RecipeError, match="not a valid TOML"):
        load_recipe(_write(tmp_path, "[rig\n"))
    with pytest.raises(RecipeError, match="expected a table at the top level"):
        load_recipe(_write(tmp_path, "[1, 2]", "list.json"))


def test_overrides_with_unknown_path_are_refused():
    with pytest.raises(RecipeError, match="unknown key"):
        Recipe().with_overrides({"rig.lens.focal": 3})
    with pytest.raises(RecipeError, match=r"unknown key 'rig\.lens'"):
        Recipe().with_overrides({"rig.lens": 3})
