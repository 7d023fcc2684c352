"""Values checked where they enter (issue 22): impossible values in ``transforms.json``,
``dataset.json`` and on the command line are refused with the file, the entry and the field
named (one line, exit 2, the output folder as it was); doubtful ones warn, one line each.

Each case corrupts a copy of the tiny data set (conftest.py) and runs ``hullsplat run``
through :func:`tools.cli.main` into an output folder that holds one file of the user's.
"""

import json
import shutil
import warnings

import numpy as np
import pytest
from hullsplat.hull.dataset import MANIFEST, MaskWarning, encode_png, mask_path, sha256_file
from hullsplat.tools.cli import main
from hullsplat.tools.viewpoint import ViewWarning

RUN = ["--quiet", "--workers", "1", "--frames", "1", "--overwrite"]


@pytest.fixture
def ds(tiny, tmp_path):
    """A copy of the tiny data set, to corrupt."""
    return shutil.copytree(tiny, tmp_path / "ds")


@pytest.fixture
def out(tmp_path):
    """An output folder holding a file of the user's (kept by --overwrite)."""
    folder = tmp_path / "out"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine\n")
    return folder


def tree(folder) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): sha256_file(p) for p in folder.rglob("*")}


def refused(ds, out, capsys, *extra) -> str:
    """Run into ``out``: exit 2, one line on stderr (returned), ``out`` and its parent as they
    were (no staging folder or lock left)."""
    before, around = tree(out), sorted(p.name for p in out.parent.iterdir())
    capsys.readouterr()
    rc = main(["run", str(ds), "--out", str(out), *RUN, *extra])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.count("\n") == 1 and err.startswith("hullsplat: error: "), err
    assert tree(out) == before
    assert sorted(p.name for p in out.parent.iterdir()) == around
    return err.strip()


def edit_json(path, change) -> None:
    body = json.loads(path.read_text())
    change(body)
    path.write_text(json.dumps(body))


def edit_entry(ds, **fields) -> None:
    """Set ``fields`` of ``transforms.json``'s first entry."""
    edit_json(ds / "transforms.json", lambda b: b["frames"][0].update(fields))


def edit_manifest(ds, **fields) -> None:
    edit_json(ds / MANIFEST, lambda b: b.update(fields))


# ------------------------------------------------------------ transforms.json
@pytest.mark.parametrize(
    "field, value, expected",
    [
        ("fl_x", True, "fl_x: expected a finite number, got True"),
        ("fl_x", "abc", "fl_x: expected a finite number, got 'abc'"),
        ("fl_y", float("nan"), "fl_y: expected a finite number, got nan"),
        ("cx", float("inf"), "cx: expected a finite number, got inf"),
        ("fl_x", 0, "fl_x: expected a focal length > 0 pixels, got 0"),
        ("fl_y", -100.0, "fl_y: expected a focal length > 0 pixels, got -100.0"),
        ("w", 0, "w: expected an integer size > 0 pixels, got 0"),
        ("h", -128, "h: expected an integer size > 0 pixels, got -128"),
        ("w", 127.5, "w: expected an integer size > 0 pixels, got 127.5"),
        ("h", False, "h: expected a finite number, got False"),
    ],
)
def test_a_bad_intrinsic_is_refused_naming_file_entry_and_field(
    ds, out, capsys, field, value, expected
):
    edit_entry(ds, **{field: value})
    line = refused(ds, out, capsys)
    assert line == f"hullsplat: error: {ds / 'transforms.json'}: frames[0]: {expected}"


def test_a_far_translation_is_refused_naming_the_entry(ds, out, capsys):
    m = json.loads((ds / "transforms.json").read_text())["frames"][0]["transform_matrix"]
    m[0][3] = 1e300
    edit_entry(ds, transform_matrix=m)
    line = refused(ds, out, capsys)
    assert line.startswith(f"hullsplat: error: {ds / 'transforms.json'}: frames[0]: ")
    assert "transform_matrix: expected a camera position within 1e+06 of the origin" in line
    assert "1e+300" in line


def test_a_matrix_that_is_not_a_rotation_is_refused_naming_the_entry(ds, out, capsys):
    m = json.loads((ds / "transforms.json").read_text())["frames"][0]["transform_matrix"]
    m[0][0] *= 2.0  # a scale, not a rotation
    edit_entry(ds, transform_matrix=m)
    line = refused(ds, out, capsys)
    assert line.startswith(f"hullsplat: error: {ds / 'transforms.json'}: frames[0]: ")
    assert "R: expected a proper rotation matrix" in line


# --------------------------------------------------------------- dataset.json
@pytest.mark.parametrize(
    "field, value, expected",
    [
        ("num_frames", "three", "num_frames: expected an integer >= 1, got 'three'"),
        ("num_frames", 0, "num_frames: expected an integer >= 1, got 0"),
        ("num_frames", -2, "num_frames: expected an integer >= 1, got -2"),
        ("num_frames", True, "num_frames: expected an integer >= 1, got True"),
        ("fps", 0, "fps: expected a frame rate > 0, got 0"),
        ("fps", float("nan"), "fps: expected a frame rate > 0, got nan"),
        ("fps", True, "fps: expected a frame rate > 0, got True"),
        ("fps", -5, "fps: expected a frame rate > 0, got -5"),
    ],
)
def test_a_bad_manifest_count_is_refused_naming_the_field(ds, out, capsys, field, value, expected):
    edit_manifest(ds, **{field: value})
    line = refused(ds, out, capsys)
    assert line == f"hullsplat: error: {ds / MANIFEST}: {expected}"
    assert "--frames" not in line


def test_num_cameras_disagreeing_with_the_rig_is_refused_naming_both(ds, out, capsys):
    edit_manifest(ds, num_cameras=5)
    line = refused(ds, out, capsys)
    assert line == (
        f"hullsplat: error: {ds / MANIFEST}: num_cameras: 5 disagrees with the 4 cameras of "
        f"{ds / 'transforms.json'}"
    )


# ------------------------------------------------------------------- --fps
@pytest.mark.parametrize("value", ["0", "-5", "abc", "2.5"])
def test_fps_zero_is_refused_like_negative(tiny, out, capsys, value):
    line = refused(tiny, out, capsys, "--fps", value)
    assert line == f"hullsplat: error: --fps: expected a positive integer frame rate, got '{value}'"


# --------------------------------------------------- files against the manifest
def test_a_changed_but_readable_frame_is_refused_naming_it(ds, out, capsys):
    rel = mask_path(0, 2)
    (ds / rel).write_bytes(encode_png(np.full((128, 128), 255, np.uint8)))  # a valid PNG
    line = refused(ds, out, capsys)
    assert line.startswith(f"hullsplat: error: {ds / rel}: changed since the data set was written")


def test_a_changed_frame_outside_the_frames_run_is_not_read(ds, out, capsys):
    (ds / mask_path(2, 0)).write_bytes(encode_png(np.zeros((128, 128), np.uint8)))
    capsys.readouterr()
    assert main(["run", str(ds), "--out", str(out), *RUN]) == 0  # --frames 1: frame 0 only


# ------------------------------------------------------------- virtual camera
def test_a_view_too_large_to_hold_is_refused_before_allocating(ds, out, capsys):
    body = json.loads((ds / MANIFEST).read_text())["virtual_camera"]
    body["width"] = body["height"] = 100000
    view = ds.parent / "huge.json"
    view.write_text(json.dumps(body))
    line = refused(ds, out, capsys, "--virtual-camera", str(view))
    assert line.startswith(
        "hullsplat: error: --virtual-camera: a 100000x100000 view would take at least "
        "298.0 GiB for its buffers, more than the "
    )
    assert line.endswith("GiB of memory available")


def one_warning(caught, category) -> str:
    (w,) = [w for w in caught if issubclass(w.category, category)]
    line = warnings.formatwarning(w.message, w.category, w.filename, w.lineno)
    assert line.startswith("hullsplat: warning: ") and line.count("\n") == 1, line
    return line.strip()


def test_a_view_facing_away_from_the_rig_warns_naming_it(ds, out, capsys):
    body = json.loads((ds / MANIFEST).read_text())["virtual_camera"]
    R = np.array(body["R"])
    flip = np.diag([-1.0, 1.0, -1.0])  # half a turn about its own y axis: looks backwards
    centre = -R.T @ np.array(body["t"])
    body["R"] = (flip @ R).tolist()
    body["t"] = (-(flip @ R) @ centre).tolist()
    view = ds.parent / "away.json"
    view.write_text(json.dumps(body))
    with pytest.warns(ViewWarning) as caught:
        assert main(["run", str(ds), "--out", str(out), *RUN, "--virtual-camera", str(view)]) == 0
    line = one_warning(caught, ViewWarning)
    assert line.startswith("hullsplat: warning: --virtual-camera: the view faces away from the rig")
    assert (out / "relit.mp4").is_file() and (out / "notes.txt").is_file()


def test_the_data_sets_own_view_facing_the_rig_does_not_warn(ds, out):
    with warnings.catch_warnings():
        warnings.simplefilter("error", ViewWarning)
        assert main(["run", str(ds), "--out", str(out), *RUN]) == 0


@pytest.mark.filterwarnings("ignore::hull.visual_hull.HullWarning")  # all background: no hull
@pytest.mark.parametrize("value, what", [(0, "background (0)"), (255, "object (255)")])
def test_masks_all_one_value_in_every_camera_warn_naming_the_frame(ds, out, value, what):
    body = json.loads((ds / MANIFEST).read_text())
    for c in range(4):  # a consistent data set: the manifest's hashes follow
        rel = mask_path(0, c)
        (ds / rel).write_bytes(encode_png(np.full((128, 128), value, np.uint8)))
        body["files"][rel] = sha256_file(ds / rel)
    (ds / MANIFEST).write_text(json.dumps(body))
    with pytest.warns(MaskWarning) as caught:
        rc = main(["run", str(ds), "--out", str(out), *RUN])
    line = one_warning(caught, MaskWarning)
    assert line == (
        f"hullsplat: warning: {ds / 'frames/000000'}: the masks of all 4 cameras are all "
        f"{what}: no silhouette to carve the object from"
    )
    assert rc == 0
