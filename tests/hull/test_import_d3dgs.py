"""The Dynamic-3D-Gaussians importer (``read_d3dgs``, ``import_dataset(fmt="d3dgs")``): a
tiny synthetic layout in -Y-up metres, its bad inputs, and the Panoptic capture."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from hullsplat.hull.dataset import Dataset
from hullsplat.hull.importers import import_dataset, read_d3dgs
from hullsplat.hull.rig import look_at_point, rig_scale
from hullsplat.tools.cli import main

from tests.hull import d3dgs_layout as d3


@pytest.fixture
def layout(tmp_path) -> d3.Layout:
    return d3.build(tmp_path / "capture")


def _rel_dist(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a) - b) / np.linalg.norm(b))


# ------------------------------------------------------------------------------ reading
def test_read_finds_the_cameras_with_masks_and_every_time_step(layout):
    cap = read_d3dgs(layout.root)
    assert cap.format == "d3dgs"
    assert cap.num_frames == d3.FRAMES
    assert cap.names == tuple(f"cam_{c:02d}" for c in layout.ids)  # id 11 (no seg/) left out
    assert len(cap.cameras) == 5 and cap.frame_numbers == (0, 1, 2)
    assert cap.fps is None  # the layout does not say it
    # the cameras as the file has them: the -Y-up world, K untouched
    for cam, c in zip(cap.cameras, layout.ids, strict=True):
        want = d3.to_minus_y_up(layout.cameras[c])
        np.testing.assert_allclose(cam.R, want[:3, :3], atol=1e-12)
        np.testing.assert_allclose(cam.t, want[:3, 3], atol=1e-12)
        np.testing.assert_array_equal(cam.K, layout.cameras[c].K)
        assert (cam.width, cam.height) == (d3.W, d3.H)
    assert cap.image(2, 1) == layout.root / "ims" / "2" / "000002.jpg"
    assert cap.mask(2, 1) == layout.root / "seg" / "2" / "000002.png"


def test_import_gives_metres_with_y_up_and_the_masks(layout, tmp_path):
    notes = []
    out = import_dataset(layout.root, "d3dgs", tmp_path / "ds", report=notes.append)
    ds = Dataset(out)
    m = ds.manifest
    assert (ds.num_frames, ds.num_cameras) == (3, 5)
    assert (m["num_frames"], m["num_cameras"], m["width"], m["height"]) == (3, 5, d3.W, d3.H)
    world = m["world"]
    assert (world["units"], world["up"], world["scale"]) == ("m", "-y", 1.0)
    assert world["found"] == {"units": True, "up": True}
    M = np.array(world["from_source"])
    np.testing.assert_allclose(M[:3, :3], d3.FLIP_Y, atol=1e-12)
    assert len(notes) == 1 and "units m (found" in notes[0] and "up -y (found" in notes[0]
    src = read_d3dgs(layout.root)
    for cam, s, c in zip(ds.cameras, src.cameras, layout.ids, strict=True):
        truth = layout.cameras[c]
        # 1e-9 relative: float rounding through JSON and transforms.json (measured 4e-16)
        assert _rel_dist(cam.center, truth.center) <= 1e-9
        assert _rel_dist(M[:3, :3] @ s.center + M[:3, 3], cam.center) <= 1e-9
        np.testing.assert_allclose(cam.R, truth.R, atol=1e-9)
        np.testing.assert_allclose(cam.K, truth.K, atol=1e-9)
        assert cam.center[1] * truth.center[1] > 0  # the cameras above the sphere stay above
    for t in range(3):
        masks = ds.masks(t)
        for i, c in enumerate(layout.ids):
            np.testing.assert_array_equal(masks[i], layout.masks[(t, c)])
    # the sphere moves along +x: its masks do too (the frames are not one frame repeated)
    assert not np.array_equal(ds.masks(0), ds.masks(2))
    assert m["fps"] == 30.0
    src_info = m["source"]
    assert src_info["format"] == "d3dgs" and src_info["frames"] == [0, 1, 2]
    assert [v["name"] for v in src_info["views"]] == [f"cam_{c:02d}" for c in layout.ids]
    assert src_info["views"][2]["mask"] == "seg/5/000000.png"
    assert str(tmp_path) not in json.dumps(src_info)  # no absolute path
    assert m["mask_coverage"]["max"] > 0.05


def test_frames_select_and_are_recorded(layout, tmp_path):
    ds = Dataset(import_dataset(layout.root, "d3dgs", tmp_path / "ds", frames="1:3"))
    assert ds.num_frames == 2 and ds.manifest["num_frames"] == 2
    assert ds.manifest["source"]["frames"] == [1, 2]
    for f, t in enumerate((1, 2)):  # the data set's frame f is the source's step t
        for i, c in enumerate(layout.ids):
            np.testing.assert_array_equal(ds.masks(f)[i], layout.masks[(t, c)])
    one = Dataset(import_dataset(layout.root, "d3dgs", tmp_path / "one", frames="::2"))
    assert one.manifest["source"]["frames"] == [0, 2]


def test_fps_is_kept_as_given(layout, tmp_path):
    ds = Dataset(import_dataset(layout.root, "d3dgs", tmp_path / "ds", fps=2.5))
    assert ds.manifest["fps"] == 2.5
    with pytest.raises(ValueError, match="--fps: expected a positive frame rate"):
        import_dataset(layout.root, "d3dgs", tmp_path / "bad", fps=0)
    assert not (tmp_path / "bad").exists()


def test_given_units_and_up_are_recorded(layout, tmp_path):
    ds = Dataset(import_dataset(layout.root, "d3dgs", tmp_path / "ds", units="cm", up="-y"))
    world = ds.manifest["world"]
    assert (world["units"], world["scale"], world["found"]) == (
        "cm",
        0.01,
        {"units": False, "up": False},
    )
    c = layout.cameras[layout.ids[0]]
    assert _rel_dist(ds.cameras[0].center, 0.01 * c.center) <= 1e-9


def test_a_camera_in_test_meta_is_imported(layout, tmp_path):
    # the layout's test_meta.json lists held-out cameras in the same form: they count too
    meta = layout.meta
    keep = [i for i, c in enumerate(meta["cam_id"][0]) if c != 8]
    train = {
        k: v if k in ("w", "h") else [[row[i] for i in keep] for row in v] for k, v in meta.items()
    }
    test = {k: v if k in ("w", "h") else [[row[4]] for row in v] for k, v in meta.items()}
    assert test["cam_id"][0] == [8]
    layout.write_meta(train)
    (layout.root / "test_meta.json").write_text(json.dumps(test))
    cap = read_d3dgs(layout.root)
    assert cap.names == tuple(f"cam_{c:02d}" for c in layout.ids)  # sorted by id, 08 included


# ---------------------------------------------------------------------------- bad input
def _import_fails(layout, tmp_path, match):
    out = tmp_path / "ds"
    with pytest.raises(ValueError, match=match) as info:
        import_dataset(layout.root, "d3dgs", out)
    assert "\n" not in str(info.value)
    assert not out.exists()  # nothing half-written
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".ds")]
    return str(info.value)


def test_missing_train_meta(layout, tmp_path):
    (layout.root / "train_meta.json").unlink()
    msg = _import_fails(layout, tmp_path, r"expected train_meta\.json")
    assert str(layout.root) in msg


def test_train_meta_not_json(layout, tmp_path):
    (layout.root / "train_meta.json").write_text("{'w': 64,")
    _import_fails(layout, tmp_path, r"train_meta\.json: not valid JSON")


def test_a_camera_that_moves_between_time_steps(layout, tmp_path):
    meta = layout.meta
    meta["w2c"][2][3][0][3] += 0.05  # camera id 7 slides 5 cm at step 2
    layout.write_meta(meta)
    msg = _import_fails(layout, tmp_path, r"train_meta\.json: camera 7: the camera moves")
    assert "one rig for all frames" in msg


def test_intrinsics_that_change_between_time_steps(layout, tmp_path):
    meta = layout.meta
    meta["k"][1][0][0][0] *= 1.1  # camera id 1 zooms at step 1
    layout.write_meta(meta)
    _import_fails(layout, tmp_path, r"camera 1: the camera moves between time steps")


@pytest.mark.parametrize(
    "cut", ["steps", "cameras"], ids=["one time step short", "one camera short"]
)
def test_a_k_table_of_the_wrong_length(layout, tmp_path, cut):
    meta = layout.meta
    if cut == "steps":
        meta["k"] = meta["k"][:2]
    else:
        meta["k"][1] = meta["k"][1][:-1]
    layout.write_meta(meta)
    _import_fails(
        layout,
        tmp_path,
        r"train_meta\.json: 'k': expected one list of 6 entries per time step \(3\)",
    )


def test_k_that_is_not_a_matrix(layout, tmp_path):
    meta = layout.meta
    for row in meta["k"]:
        row[2] = [1.0, 2.0]
    layout.write_meta(meta)
    _import_fails(layout, tmp_path, r"camera 5: 'k' / 'w2c' are not 3x3 / 4x4 matrices")


def test_no_camera_with_seg(layout, tmp_path):
    shutil.rmtree(layout.root / "seg")
    _import_fails(layout, tmp_path, r"no camera has masks \(seg/<cam>/\)")


def test_a_missing_seg_png_is_named(layout, tmp_path):
    missing = layout.root / "seg" / "5" / "000001.png"
    missing.unlink()
    msg = _import_fails(layout, tmp_path, r"seg/5/000001\.png: image not found$")
    assert msg.startswith(str(missing))


def test_command_line_error_is_one_line_and_exit_2(layout, tmp_path, capsys):
    (layout.root / "train_meta.json").unlink()
    out = tmp_path / "ds"
    argv = ["import", str(layout.root), "--format", "d3dgs", "--out", str(out), "--quiet"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("hullsplat: error: ") and "train_meta.json" in err[0]
    assert not out.exists()


def test_command_line_import_with_frames_and_fps(layout, tmp_path, capsys):
    out = tmp_path / "ds"
    argv = ["import", str(layout.root), "--format", "d3dgs", "--out", str(out), "--quiet"]
    assert main(argv + ["--frames", "1:3", "--fps", "2.5"]) == 0
    printed = capsys.readouterr().out
    assert "up -y (found)" in printed
    m = Dataset(out).manifest
    assert (m["num_frames"], m["fps"], m["source"]["frames"]) == (2, 2.5, [1, 2])


# ---------------------------------------------------------------------------- real data
def test_panoptic_basketball(real_data, tmp_path):
    src = real_data / "multiview_video" / "panoptic_basketball"
    if not (src / "train_meta.json").is_file():
        pytest.skip(f"{src} not found")
    # measured 1.1 s on 2 cores: 27 cameras x 2 frames of 640x360
    ds = Dataset(import_dataset(src, "d3dgs", tmp_path / "ds", frames="0:2"))
    world = ds.manifest["world"]
    assert (world["units"], world["up"]) == ("m", "-y")
    assert world["found"] == {"units": True, "up": True}
    assert ds.num_cameras == 27 and ds.num_frames == 2
    assert ds.manifest["source"]["frames"] == [0, 1]
    # upright cameras in metres with +Y up: their image-down axes point down (measured: the
    # mean's y is -0.87) and they stand a few metres from the players (measured: a median
    # 2.77 m from the look-at point, which is 1.30 m above the world's origin)
    downs = np.array([c.R[1] for c in ds.cameras])
    assert downs.mean(axis=0)[1] < -0.7
    assert 2.0 < rig_scale(ds.cameras) < 4.0
    assert 0.5 < look_at_point(ds.cameras)[1] < 2.0
