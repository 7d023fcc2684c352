"""End-to-end generation of the tiny recipe: files, determinism, verification, refusals."""

import json
import shutil

import numpy as np
import pytest
from hullsplat.datasets_synth.generate import (
    GT_FILES,
    generate,
    generate_frame,
    setup,
    virtual_ground_truth,
)
from hullsplat.datasets_synth.recipe import RecipeError, load_recipe
from hullsplat.hull.dataset import (
    MANIFEST,
    Dataset,
    DatasetError,
    env_path,
    gt_path,
    image_path,
    mask_path,
    probe_path,
    probe_preview_path,
    read_manifest,
    read_png,
    verify_dataset,
)
from hullsplat.lighting.hdr_io import read_exr
from hullsplat.lighting.lights import Material
from scipy import ndimage


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny") / "dataset"
    generate(load_recipe("tiny"), root, progress=False)
    return root


def _hashes(root):
    return read_manifest(root)["files"]


def test_every_file_is_listed_and_nothing_else(tiny_root):
    r = load_recipe("tiny")
    files = _hashes(tiny_root)
    expected = {"transforms.json"}
    for f in range(r.num_frames):
        for c in range(r.rig.num_cameras):
            expected |= {image_path(f, c), mask_path(f, c)}
        expected |= {gt_path(f, n) for n in GT_FILES}
        expected |= {env_path(f), probe_path(f), probe_preview_path(f)}
    assert set(files) == expected
    on_disk = {p.relative_to(tiny_root).as_posix() for p in tiny_root.rglob("*") if p.is_file()}
    assert on_disk == expected | {MANIFEST}


def test_manifest_fields(tiny_root):
    m = read_manifest(tiny_root)
    r = load_recipe("tiny")
    assert m["recipe"] == r.to_dict()
    assert (m["seed"], m["num_cameras"], m["num_frames"], m["width"], m["height"]) == (
        7,
        4,
        3,
        128,
        128,
    )
    assert m["environment"]["kind"] == "sky" and len(m["environment"]["lights"]) == 3
    assert m["hullsplat_version"]
    assert m["probe"]["radius"] == r.probe.radius_m
    assert m["probe"]["camera"]["width"] == 160
    text = (tiny_root / MANIFEST).read_text()
    assert str(tiny_root) not in text  # no absolute paths


def test_generate_tiny_twice_gives_identical_files(tiny_root, tmp_path):
    again = tmp_path / "again"
    generate(load_recipe("tiny"), again, progress=False)
    assert _hashes(again) == _hashes(tiny_root)
    for rel in list(_hashes(tiny_root)) + [MANIFEST]:
        assert (again / rel).read_bytes() == (tiny_root / rel).read_bytes(), rel


def test_frames_are_independent_of_order(tiny_root, tmp_path):
    r = load_recipe("tiny")
    written = {}
    for f in reversed(range(r.num_frames)):  # another order, straight into a folder
        written.update(generate_frame(r, f, tmp_path))
    reference = _hashes(tiny_root)
    assert written == {k: v for k, v in reference.items() if k != "transforms.json"}


def test_verify_passes_then_names_a_changed_byte(tiny_root, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(tiny_root, copy)
    assert verify_dataset(copy).ok
    victim = copy / image_path(1, 2)
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0x01
    victim.write_bytes(bytes(data))
    report = verify_dataset(copy)
    assert not report.ok
    assert report.changed == [image_path(1, 2)]
    assert image_path(1, 2) in report.summary()


def test_dataset_reader_reads_what_is_written(tiny_root):
    ds = Dataset(tiny_root)
    s = setup(load_recipe("tiny"))
    assert ds.num_cameras == 4 and ds.num_frames == 3
    for a, b in zip(ds.cameras, s.cameras, strict=True):
        # transforms.json goes through nerfstudio's OpenGL pose: equal to rounding only.
        np.testing.assert_allclose(a.P, b.P, atol=1e-9)
    assert ds.virtual_camera == s.virtual
    assert ds.probe is not None and ds.probe.camera == s.probe.camera
    images, masks = ds.images(0), ds.masks(0)
    assert images.shape == (4, 128, 128, 3) and images.dtype == np.float32
    assert masks.shape == (4, 128, 128) and masks.dtype == bool
    # The object is seen by every camera, and the background is black.
    assert all(100 < m.sum() < 0.5 * m.size for m in masks)
    outside = ~ndimage.binary_dilation(masks, iterations=1, structure=np.ones((1, 3, 3)))
    assert images[outside].max() == 0.0


def test_ground_truth_files(tiny_root):
    depth = read_exr(tiny_root / gt_path(0, "depth.exr"))
    normal = read_exr(tiny_root / gt_path(0, "normal.exr"))
    albedo = read_exr(tiny_root / gt_path(0, "albedo.exr"))
    mask = read_png(tiny_root / gt_path(0, "mask.png"), grey=True) > 127
    assert depth.shape == mask.shape == (128, 128) and normal.shape == albedo.shape == (128, 128, 3)
    assert np.array_equal(np.isfinite(depth), mask)
    assert np.array_equal(np.isfinite(normal).all(axis=2), mask)
    # Unit normals, written as float32: 1e-6 is float32 rounding of a normalised vector.
    np.testing.assert_allclose(np.linalg.norm(normal[mask], axis=1), 1.0, atol=1e-6)
    # Depth: the virtual camera is rig.distance_m = 4.2 m from the target; the figure is
    # within about a metre of it.
    assert 3.0 < depth[mask].min() < depth[mask].max() < 5.4
    assert albedo[mask].max() <= 1.0 and albedo[mask].min() >= 0.0
    env = read_exr(tiny_root / env_path(0))
    assert env.shape == (32, 64, 3)
    probe = read_exr(tiny_root / probe_path(0))
    assert probe.shape == (120, 160, 3)
    assert read_png(tiny_root / probe_preview_path(0)).shape == (120, 160, 3)


def test_transforms_json_lists_every_image(tiny_root):
    body = json.loads((tiny_root / "transforms.json").read_text())
    assert len(body["frames"]) == 4 * 3
    assert body["frames"][5]["file_path"] == image_path(1, 1)
    assert body["frames"][5]["mask_path"] == mask_path(1, 1)


def test_folder_with_a_data_set_is_refused_unless_overwrite(tmp_path):
    r = load_recipe("tiny", {"num_frames": 1})
    root = tmp_path / "ds"
    generate(r, root, progress=False)
    before = _hashes(root)
    with pytest.raises(DatasetError, match="already holds a data set"):
        generate(r, root, progress=False)
    assert _hashes(root) == before and verify_dataset(root).ok
    foreign = root / "frames" / "old.png"  # not listed by the old manifest: the user's file
    foreign.write_bytes(b"x")
    generate(r, root, overwrite=True, progress=False)
    report = verify_dataset(root)
    assert report.ok and foreign.exists() and report.unlisted == ["frames/old.png"]


def test_camera_that_does_not_see_the_object_is_refused_before_writing(tmp_path):
    r = load_recipe("tiny", {"rig.distance_m": 1.2})
    with pytest.raises(
        RecipeError, match=r"rig camera 0 \(frame 0\): does not see the whole object"
    ):
        generate(r, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()
    r = load_recipe("tiny", {"rig.target": [0.0, 5.0, 0.0]})  # looking over its head
    with pytest.raises(RecipeError, match="rig camera 0"):
        setup(r)
    r = load_recipe("tiny", {"virtual.distance_m": 1.0})
    with pytest.raises(RecipeError, match="virtual camera"):
        setup(r)


def test_missing_probe_file_is_refused_before_writing(tmp_path):
    r = load_recipe(
        "tiny", {"environment.kind": "probe", "environment.probe_file": str(tmp_path / "no.hdr")}
    )
    with pytest.raises(RecipeError, match=r"^environment\.probe_file: light probe not found"):
        generate(r, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_cli_bad_recipe_exits_2_with_one_line(tmp_path, capsys):
    from hullsplat.tools.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text("[rig]\nnum_cameras = 0\n")
    assert main(["generate", str(bad), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rig.num_cameras" in err[0]
    assert not (tmp_path / "out").exists()


def test_gt_mask_equals_the_capture_silhouette_on_a_capture_camera(tmp_path):
    # Camera 1 of the tiny ring sits at azimuth 90, at the rig's elevation and distance.
    r = load_recipe(
        "tiny",
        {
            "num_frames": 2,
            "virtual.azimuth_deg": 90.0,
            "virtual.elevation_deg": 10.0,
            "scene.pattern_scale_m": 0.6,  # broad pattern: most pixels away from its edges
        },
    )
    s = setup(r)
    assert s.virtual == s.cameras[1]
    root = tmp_path / "ds"
    generate(r, root, progress=False)
    ds = Dataset(root)
    for f in range(2):
        gt = read_png(root / gt_path(f, "mask.png"), grey=True)
        cam = read_png(root / mask_path(f, 1), grey=True)
        assert np.array_equal(gt, cam)
        assert set(np.unique(gt)) == {0, 255}
        # The albedo ground truth (one point per pixel centre) is the colour the camera
        # recorded (linear), up to 8-bit rounding and the colour pass's 4-sample
        # anti-aliasing where the colour changes within a pixel (part outlines, pattern
        # edges). Measured: median 0.000, 75th percentile 0.013; camera 0's image differs
        # from it by a median of 0.4-0.6.
        mask = gt > 127
        inner = ndimage.binary_erosion(mask, iterations=1)
        albedo = read_exr(root / gt_path(f, "albedo.exr"))
        diff = np.abs(albedo - ds.images(f)[1]).max(axis=2)[inner]
        assert np.median(diff) < 0.005
        assert np.percentile(diff, 75) < 0.03
        other = np.abs(albedo - ds.images(f)[0]).max(axis=2)[inner]
        assert np.median(other) > 0.1


def test_sensor_noise_is_seeded_by_recipe_and_frame(tmp_path):
    noisy = load_recipe("tiny", {"capture.noise_std": 2.0})
    a = generate_frame(noisy, 1, tmp_path / "a")
    b = generate_frame(noisy, 1, tmp_path / "b")
    clean = generate_frame(load_recipe("tiny"), 1, tmp_path / "c")
    assert a == b
    assert a[image_path(1, 0)] != clean[image_path(1, 0)]
    assert a[mask_path(1, 0)] == clean[mask_path(1, 0)]  # masks carry no noise
    clean_img = read_png(tmp_path / "c" / image_path(1, 0)).astype(int)
    diff = read_png(tmp_path / "a" / image_path(1, 0)).astype(int) - clean_img
    unclipped = (clean_img > 10) & (clean_img < 245)  # the black background clips noise
    # The requested 2 levels; 0.3 allows for sampling (about 1000 values) and rounding.
    assert abs(diff[unclipped].std() - 2.0) < 0.3
    with pytest.raises(ValueError, match="frame_index"):
        generate_frame(noisy, 3, tmp_path / "d")


def test_virtual_ground_truth_is_what_the_data_set_holds(tiny_root):
    """The in-memory ground truth of a frame equals the one written to ``gt/<frame>/``."""
    from hullsplat.datasets_synth.evaluate import read_ground_truth

    ds = Dataset(tiny_root)
    camera, gt = virtual_ground_truth(load_recipe("tiny"), 1)
    stored = read_ground_truth(ds, 1)
    np.testing.assert_array_equal(camera.K, ds.virtual_camera.K)
    np.testing.assert_array_equal(gt.mask, stored.mask)
    np.testing.assert_array_equal(gt.depth, stored.depth)  # EXR float32: bit for bit
    np.testing.assert_array_equal(gt.normal, stored.normal)
    with pytest.raises(ValueError, match="frame_index"):
        virtual_ground_truth(load_recipe("tiny"), 99)


def test_true_mesh_is_the_frames_object(tiny_root):
    """Rays of the virtual view meet the rebuilt mesh at the ground-truth depth."""
    from hullsplat.datasets_synth.evaluate import read_ground_truth, true_mesh
    from hullsplat.lighting._optional import import_open3d

    o3d = import_open3d()
    ds = Dataset(tiny_root)
    cam = ds.virtual_camera
    for frame in (0, ds.num_frames - 1):
        gt = read_ground_truth(ds, frame)
        vertices, faces = true_mesh(ds, frame)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32))
        )
        ys, xs = np.nonzero(gt.mask)
        origin, dirs = cam.pixel_rays(np.stack([xs, ys], axis=1).astype(np.float64))
        rays = np.concatenate([np.broadcast_to(origin, dirs.shape), dirs], axis=1)
        t = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy()
        z = t * (dirs @ np.asarray(cam.R)[2])
        err = np.abs(z - gt.depth[ys, xs])
        # float32 rays and depths of a ~4 m view: 1e-4 m; a few mask pixels whose rays graze
        # past the mesh got their depth from a neighbour (ground_truth's fill)
        assert np.mean(err < 1e-4) > 0.99


def test_shadowed_reference_only_darkens(tiny_root):
    from hullsplat.datasets_synth.evaluate import reference_relit

    ds = Dataset(tiny_root)
    mat = Material(diffuse=1.0, specular=0.15, shininess=24.0)
    lit = reference_relit(ds, 1, mat, env_height=16)
    shadowed = reference_relit(ds, 1, mat, env_height=16, shadows=True)
    # float32 sums of the same lights, some dropped: never brighter beyond rounding
    assert np.all(shadowed <= lit * (1 + 1e-5) + 1e-7)
    on = lit.max(axis=-1) > 0
    darker = (lit - shadowed).max(axis=-1) > 0.05 * lit.max(axis=-1)
    # the humanoid shades itself (arms, legs) from part of the sky: some pixels lose 5 %
    assert 0.1 < darker[on].mean() < 0.6  # 25-29 % on the three frames
