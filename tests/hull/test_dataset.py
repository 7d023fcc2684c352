"""The data-set folder: atomic writes, the manifest, verification, the writer's refusals, reading."""

import json
import os

import numpy as np
import pytest
from hullsplat.hull.camera import Camera
from hullsplat.hull.dataset import (
    MANIFEST,
    SCHEMA,
    Dataset,
    DatasetError,
    DatasetWriter,
    atomic_write,
    image_path,
    linear_to_srgb8,
    mask_path,
    read_manifest,
    srgb_to_linear,
    verify_dataset,
)
from hullsplat.hull.transforms import transforms_dict


def small_dataset(root, n=2, w=16, h=12, overwrite=False, extra=()):
    """A finished one-frame data set with ``n`` cameras; returns its cameras."""
    cams = [
        Camera.look_at(
            [3 * np.sin(a), 0, 3 * np.cos(a)], [0, 0, 0], width=w, height=h, fov_y_deg=40
        )
        for a in np.linspace(0, np.pi, n)
    ]
    writer = DatasetWriter(root, overwrite=overwrite)
    rng = np.random.default_rng(0)
    for c in range(n):
        writer.write_png(image_path(0, c), rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
        writer.write_png(
            mask_path(0, c), np.where(rng.random((h, w)) > 0.5, 255, 0).astype(np.uint8)
        )
    for rel in extra:
        writer.write_bytes(rel, b"extra")
    writer.write_json("transforms.json", transforms_dict(cams, 1, image_path, mask_path))
    writer.finalize({"num_cameras": n, "num_frames": 1})
    return cams


def temp_files(folder):
    return [p for p in folder.rglob("*") if ".tmp" in p.name]


# ------------------------------------------------------------- atomic writes
def test_atomic_write_leaves_no_temp_file_and_keeps_the_old_file_on_error(tmp_path):
    target = tmp_path / "sub" / "image.exr"
    target.parent.mkdir()
    target.write_bytes(b"old, complete")
    seen = []

    def half_then_fail(tmp):
        seen.append(tmp)
        tmp.write_bytes(b"half of a new fi")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(target, half_then_fail)
    assert target.read_bytes() == b"old, complete"
    assert seen[0].suffix == ".exr" and seen[0].parent == target.parent  # writers pick by suffix
    assert sorted(p.name for p in target.parent.iterdir()) == ["image.exr"]


def test_atomic_write_replaces_only_with_a_complete_file(tmp_path):
    target = tmp_path / "a.json"
    atomic_write(target, lambda p: p.write_text("one"))
    atomic_write(target, lambda p: p.write_text("two"))
    assert target.read_text() == "two" and not temp_files(tmp_path)


# ------------------------------------------------------------- manifest
def test_finalize_writes_the_manifest_last_with_every_hash(tmp_path):
    root = tmp_path / "ds"
    small_dataset(root)
    manifest = read_manifest(root)
    assert manifest["schema"] == SCHEMA and manifest["num_cameras"] == 2
    on_disk = sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())
    assert sorted(manifest["files"]) == [f for f in on_disk if f != MANIFEST]
    assert verify_dataset(root).ok and verify_dataset(root).summary() == "ok"


def test_verify_names_a_changed_and_a_missing_file(tmp_path):
    root = tmp_path / "ds"
    small_dataset(root)
    changed = root / image_path(0, 1)
    data = bytearray(changed.read_bytes())
    data[len(data) // 2] ^= 0x01  # one bit of one byte
    changed.write_bytes(bytes(data))
    (root / mask_path(0, 0)).unlink()
    (root / "notes.txt").write_text("not listed")
    report = verify_dataset(root)
    assert not report.ok
    assert report.changed == [image_path(0, 1)]
    assert report.missing == [mask_path(0, 0)]
    assert report.unlisted == ["notes.txt"]  # reported, but does not fail verification
    assert report.summary() == f"missing: {mask_path(0, 0)}; changed: {image_path(0, 1)}"


def test_manifest_errors_name_the_file(tmp_path):
    with pytest.raises(DatasetError, match="no such data-set folder"):
        read_manifest(tmp_path / "absent")
    with pytest.raises(DatasetError, match=r"dataset\.json: missing \(not a finished"):
        read_manifest(tmp_path)
    (tmp_path / MANIFEST).write_text("{not json")
    with pytest.raises(DatasetError, match=r"dataset\.json: not valid JSON"):
        read_manifest(tmp_path)
    (tmp_path / MANIFEST).write_text(json.dumps({"schema": "other/9", "files": {}}))
    with pytest.raises(DatasetError, match="expected schema 'hullsplat.dataset/1', got 'other/9'"):
        read_manifest(tmp_path)


# ------------------------------------------------------------- the writer
def test_a_folder_with_a_data_set_is_refused_unless_overwrite(tmp_path):
    root = tmp_path / "ds"
    small_dataset(root)
    with pytest.raises(
        DatasetError, match=r"already holds a data set \(dataset\.json\); use --overwrite"
    ):
        DatasetWriter(root)
    assert verify_dataset(root).ok  # the refusal touched nothing
    DatasetWriter(root, overwrite=True)
    assert not (root / MANIFEST).exists()  # no longer claims to be complete


def test_an_unwritable_output_root_is_a_clear_error(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(DatasetError, match="a_file: exists and is not a folder"):
        DatasetWriter(blocker)
    with pytest.raises(DatasetError, match=r"a_file/ds: cannot write there \(Not a directory\)"):
        DatasetWriter(blocker / "ds")


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root ignores permissions")
def test_a_read_only_output_root_is_a_clear_error(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(DatasetError, match=r"cannot write there \(Permission denied\)"):
            DatasetWriter(ro / "ds")
    finally:
        ro.chmod(0o700)


def test_finalize_prunes_stale_files_and_empty_folders(tmp_path):
    root = tmp_path / "ds"
    small_dataset(root, n=3, extra=("probe/000000.exr", "gt/000000/depth.exr"))
    stray = root / "frames" / "000000" / ".cam_00.abc.tmp.png"  # an interrupted write
    stray.write_bytes(b"x")
    small_dataset(root, n=2, overwrite=True)
    files = sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())
    assert image_path(0, 2) not in files and mask_path(0, 2) not in files
    assert not (root / "probe").exists() and not (root / "gt").exists()
    assert not stray.exists()
    assert verify_dataset(root).ok and verify_dataset(root).unlisted == []


# ------------------------------------------------------------- the reader
def test_dataset_reads_cameras_images_and_masks(tmp_path):
    root = tmp_path / "ds"
    cams = small_dataset(root, n=2, w=16, h=12)
    ds = Dataset(root)
    assert ds.num_cameras == 2 and ds.num_frames == 1
    assert all(
        a == b or np.allclose(a.P, b.P, atol=1e-12) for a, b in zip(ds.cameras, cams, strict=True)
    )
    images, masks = ds.images(0), ds.masks(0)
    assert images.shape == (2, 12, 16, 3) and images.dtype == np.float32
    assert 0 <= images.min() and images.max() <= 1
    assert masks.shape == (2, 12, 16) and masks.dtype == np.bool_
    with pytest.raises(DatasetError, match="frame 1 out of range 0..0"):
        ds.images(1)


def test_dataset_names_a_mask_of_the_wrong_size(tmp_path):
    root = tmp_path / "ds"
    small_dataset(root, n=2, w=16, h=12)
    from hullsplat.hull.dataset import encode_png

    (root / mask_path(0, 1)).write_bytes(encode_png(np.zeros((12, 20), np.uint8)))
    with pytest.raises(
        DatasetError, match=r"cam_01_mask\.png: expected 16x12 to match camera 1, got 20x12"
    ):
        Dataset(root).masks(0)


def test_srgb_round_trip_is_exact_for_every_8_bit_value():
    v = np.arange(256, dtype=np.uint8).reshape(-1, 1, 1).repeat(3, axis=2)
    lin = srgb_to_linear(v)
    assert lin.dtype == np.float32 and lin[0, 0, 0] == 0 and lin[-1, 0, 0] == 1
    assert np.array_equal(linear_to_srgb8(lin), v)
    assert np.all(np.diff(lin[:, 0, 0]) > 0)  # strictly increasing


def test_srgb_table_gives_the_formulas_numbers():
    """The 8-bit table (cv2.LUT) against IEC 61966-2-1 evaluated in float64: within one
    float32 rounding of the float32 formula, which it reproduces exactly."""
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    x = img.astype(np.float32) / np.float32(255.0)
    formula = np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)
    np.testing.assert_array_equal(srgb_to_linear(img), formula)
    x64 = img / 255.0
    exact = np.where(x64 <= 0.04045, x64 / 12.92, ((x64 + 0.055) / 1.055) ** 2.4)
    assert np.abs(srgb_to_linear(img) - exact).max() <= 2e-7  # a few float32 ulps below 1
    out = np.full(img.shape, -1.0, np.float32)
    assert srgb_to_linear(img, out=out) is out
    np.testing.assert_array_equal(out, formula)
    with pytest.raises(ValueError, match=r"out: expected a C-contiguous float32 array of shape"):
        srgb_to_linear(img, out=np.empty(img.shape, np.float64))
    # other dtypes are read as codes through the formula
    np.testing.assert_array_equal(srgb_to_linear(img.astype(np.float64)), formula)


def test_srgb8_tables_give_the_formulas_codes():
    """linear_to_srgb8 (tables) against its twin (the float32 formula, rounded) on random
    values and on every code's threshold and the float32 values around it."""
    from hullsplat.hull._reference import srgb8_encode_reference
    from hullsplat.hull.dataset import srgb_tables

    rng = np.random.default_rng(1)
    _, thresholds, _ = srgb_tables()
    around = thresholds[1:-1].view(np.int32)[:, None] + np.arange(-4, 5)[None]
    x = np.concatenate(
        [
            rng.uniform(-0.1, 1.1, 200_000).astype(np.float32),
            around.ravel().view(np.float32),
            np.float32([0.0, 1.0, np.inf, -np.inf, 1e-30, 0.0031308]),
        ]
    )
    np.testing.assert_array_equal(linear_to_srgb8(x), srgb8_encode_reference(x))
    assert linear_to_srgb8(np.float32([np.nan]))[0] == 0
    img = rng.random((5, 7, 3)).astype(np.float64)  # any float dtype and shape
    np.testing.assert_array_equal(linear_to_srgb8(img), srgb8_encode_reference(img))


def test_display_encoding_table_is_within_1e7_of_the_formula():
    from hullsplat.datasets_synth.evaluate import _display
    from hullsplat.hull._reference import srgb_display_reference

    rng = np.random.default_rng(2)
    x = np.concatenate(
        [
            rng.uniform(-0.1, 1.1, 200_000).astype(np.float32),
            # around the junction of the linear and power pieces
            np.linspace(0.003, 0.0032, 5000, dtype=np.float32),
        ]
    )
    got = _display(x)
    assert got.dtype == np.float64
    # linear interpolation of 65536 buckets: (h^2 / 8) max|f''| above the junction, 7e-8
    assert np.abs(got - srgb_display_reference(x)).max() <= 1e-7
    assert np.isnan(_display(np.float32([np.nan]))[0])
