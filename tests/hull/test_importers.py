"""Importers: synthetic captures in every format, their bad inputs, and the real data sets."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
from hullsplat.hull.camera import Camera
from hullsplat.hull.colmap import export_colmap, read_colmap
from hullsplat.hull.dataset import (
    MANIFEST,
    Dataset,
    encode_png,
    mask_path,
    read_png,
    verify_dataset,
)
from hullsplat.hull.importers import (
    IMPORTERS,
    import_dataset,
    read_capture,
    read_middlebury,
    read_opencv,
    read_pmatrix,
    read_projection_file,
    read_tum,
)
from hullsplat.hull.silhouettes import SilhouetteConfig

W, H = 64, 48
SPHERE_R = 0.5


# ------------------------------------------------------------------ helpers
def ring_cameras(n=4, width=W, height=H) -> list[Camera]:
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        eye = [3.0 * np.sin(a), 0.8, 3.0 * np.cos(a)]
        K = np.array([[60.0, 0, 31.3 + i], [0, 61.0, 23.6], [0, 0, 1]])
        cams.append(Camera.look_at(eye, [0, 0, 0], width=width, height=height, K=K))
    return cams


def sphere_mask(cam: Camera) -> np.ndarray:
    """(H, W) bool — the exact silhouette of the sphere of radius SPHERE_R at the origin."""
    o, d = cam.pixel_rays()
    # Ray o + s d hits the sphere where |o + s d|^2 = r^2 has a real root.
    b = d @ o
    disc = b * b - (o @ o - SPHERE_R**2)
    return disc >= 0


def sphere_image(cam: Camera, seed: int) -> np.ndarray:
    """(H, W, 3) uint8 — a bright sphere on a dark, slightly noisy backdrop."""
    rng = np.random.default_rng(seed)
    m = sphere_mask(cam)
    img = rng.integers(0, 20, (cam.height, cam.width, 3))
    img[m] = rng.integers(150, 250, (m.sum(), 3))
    return img.astype(np.uint8)


def write_p(path, P, header="CONTOUR"):
    rows = "\n".join(" ".join(repr(float(v)) for v in row) for row in P)
    path.write_text(f"{header}\n{rows}\n")


def write_png(path, img):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(encode_png(img))


def make_tum(root, cams):
    """A TUM-layout folder: calib/, images/ (JPEG), silhouettes/ (0 = object)."""
    for sub in ("calib", "images", "silhouettes"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    for i, cam in enumerate(cams):
        write_p(root / "calib" / f"{i:04d}.txt", cam.P * (1 + i))  # any scale
        ok, buf = cv2.imencode(
            ".jpg", sphere_image(cam, i)[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95]
        )
        (root / "images" / f"{i:04d}.jpg").write_bytes(buf.tobytes())
        write_png(
            root / "silhouettes" / f"{i:04d}.png",
            np.where(sphere_mask(cam), 0, 255).astype(np.uint8),
        )
    return root


def make_pmatrix_flat(root, cams):
    """A flat P-matrix folder: NAME.txt, NAME.png, NAME_mask.png, plus a note."""
    root.mkdir(parents=True, exist_ok=True)
    for i, cam in enumerate(cams):
        write_p(root / f"view{i}.txt", cam.P, header="# any header line")
        write_png(root / f"view{i}.png", sphere_image(cam, i))
        write_png(root / f"view{i}_mask.png", sphere_mask(cam).astype(np.uint8) * 255)
    (root / "notes.txt").write_text("captured on a sunny day\n")
    return root


def assert_cameras_close(a: list[Camera], b: list[Camera], tol=1e-9):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert (x.width, x.height) == (y.width, y.height)
        np.testing.assert_allclose(x.K, y.K, atol=tol * np.abs(y.K).max())
        np.testing.assert_allclose(x.R, y.R, atol=tol)
        np.testing.assert_allclose(x.t, y.t, atol=tol * max(1.0, np.abs(y.t).max()))


def in_source_world(ds: Dataset) -> list[Camera]:
    """The data set's cameras taken back to the source's world through the similarity
    its manifest records (``world.from_source``: x' = s R0 x)."""
    M = np.array(ds.manifest["world"]["from_source"])
    s = float(np.cbrt(np.linalg.det(M[:3, :3])))
    R0 = M[:3, :3] / s
    return [Camera(c.K, c.R @ R0, c.t / s, c.width, c.height) for c in ds.cameras]


def no_dataset_left(out) -> bool:
    siblings = [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]
    return not (out / MANIFEST).exists() and not siblings


# ------------------------------------------------------------- P matrices
def test_tum_layout_round_trips_cameras_and_masks(tmp_path):
    cams = ring_cameras()
    src = make_tum(tmp_path / "rig", cams)
    out = import_dataset(src, "tum", tmp_path / "ds")
    ds = Dataset(out)
    # P was written with 17 digits and decomposed again: ~1e-13 relative error.
    assert_cameras_close(in_source_world(ds), cams, tol=1e-9)
    masks = ds.masks(0)
    for cam, m in zip(cams, masks, strict=True):
        assert np.array_equal(m, sphere_mask(cam))  # 0-is-object read and rewritten as 255
    raw = read_png(out / mask_path(0, 0), grey=True)
    assert set(np.unique(raw).tolist()) <= {0, 255}
    assert verify_dataset(out).ok
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["num_cameras"] == 4 and manifest["num_frames"] == 1
    assert (manifest["width"], manifest["height"]) == (W, H)
    assert manifest["source"]["format"] == "tum" and manifest["source"]["path"] == "rig"
    assert manifest["silhouette"]["method"] == "mask" and manifest["silhouette"]["invert"]
    assert str(tmp_path) not in (out / MANIFEST).read_text()  # no absolute paths


def test_pmatrix_flat_layout_with_masks_and_a_note(tmp_path):
    cams = ring_cameras(3)
    src = make_pmatrix_flat(tmp_path / "flat", cams)
    cap = read_pmatrix(src)
    assert cap.names == ("view0", "view1", "view2")  # notes.txt is no calibration
    assert_cameras_close(list(cap.cameras), cams)
    out = import_dataset(src, "pmatrix", tmp_path / "ds")
    ds = Dataset(out)
    assert np.array_equal(ds.masks(0)[1], sphere_mask(cams[1]))
    # PNG in, PNG out: the colour image is copied bit for bit.
    assert np.array_equal(read_png(out / "frames/000000/cam_02.png"), sphere_image(cams[2], 2))


def test_reimport_is_byte_identical(tmp_path):
    src = make_pmatrix_flat(tmp_path / "flat", ring_cameras(2))
    a = import_dataset(src, "pmatrix", tmp_path / "a")
    b = import_dataset(src, "pmatrix", tmp_path / "b", workers=1)
    assert (a / MANIFEST).read_bytes() == (b / MANIFEST).read_bytes()


def test_projection_file_header_and_layout(tmp_path):
    P = np.arange(12.0).reshape(3, 4) ** 1.5 + np.eye(3, 4)
    p = tmp_path / "p.txt"
    p.write_text("CONTOUR\n" + "\n".join(" ".join(f"{v:.17g}" for v in r) for r in P))
    np.testing.assert_array_equal(read_projection_file(p), P)
    p.write_text("P matrix\n" + " ".join(f"{v:.17g}" for v in P.ravel()))  # one row of 12
    np.testing.assert_array_equal(read_projection_file(p), P)
    p.write_text(
        "# no header at all, commas\n" + "\n".join(", ".join(repr(float(v)) for v in r) for r in P)
    )
    np.testing.assert_array_equal(read_projection_file(p), P)


def test_skew_below_a_hundredth_of_a_pixel_is_dropped_larger_is_resampled(tmp_path):
    cams = ring_cameras(2)
    src = make_pmatrix_flat(tmp_path / "flat", cams)
    K = cams[0].K.copy()
    K[0, 1] = 1e-4  # moves pixels by at most 1e-4 * 24/61 px
    write_p(src / "view0.txt", Camera(K, cams[0].R, cams[0].t, W, H).P)
    cap = read_pmatrix(src)
    assert cap.cameras[0].K[0, 1] == 0.0 and cap.skew is None and not cap.notes
    K[0, 1] = 0.5  # resampled on import (tests/hull/test_import_formats.py)
    write_p(src / "view0.txt", Camera(K, cams[0].R, cams[0].t, W, H).P)
    cap = read_pmatrix(src)
    assert cap.cameras[0].K[0, 1] == 0.0 and cap.skew[0] == pytest.approx(0.5)
    assert cap.notes == ("camera view0: skew 0.5 px removed by resampling",)


# ------------------------------------------------------------- Middlebury
def make_middlebury(root, cams):
    root.mkdir(parents=True, exist_ok=True)
    lines = [str(len(cams))]
    for i, cam in enumerate(cams):
        name = f"toy{i + 1:04d}.png"
        write_png(root / name, sphere_image(cam, i))
        nums = [*cam.K.ravel(), *cam.R.ravel(), *cam.t]
        lines.append(name + " " + " ".join(repr(float(v)) for v in nums))
    (root / "toy_par.txt").write_text("\n".join(lines) + "\n")
    return root


def test_middlebury_par_file_and_threshold_silhouettes(tmp_path):
    cams = ring_cameras(3)
    src = make_middlebury(tmp_path / "toy", cams)
    cap = read_middlebury(src)
    assert cap.names == ("toy0001", "toy0002", "toy0003")
    assert_cameras_close(list(cap.cameras), cams, tol=1e-12)  # K, R, t given directly
    assert read_middlebury(src / "toy_par.txt").cameras == cap.cameras
    out = import_dataset(src / "toy_par.txt", "middlebury", tmp_path / "ds")
    for cam, m in zip(cams, Dataset(out).masks(0), strict=True):
        # Threshold + 3 px safety margin: contains the true silhouette, and the margin is
        # the only excess (a 3 px ring round a ~16 px radius disk: under 2.2x its area).
        truth = sphere_mask(cam)
        assert (m >= truth).all()
        assert m.sum() < 2.2 * truth.sum()
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["source"] == {**manifest["source"], "path": "toy", "file": "toy_par.txt"}
    assert manifest["silhouette"]["method"] == "threshold"


def test_middlebury_count_and_field_errors(tmp_path):
    src = make_middlebury(tmp_path / "toy", ring_cameras(2))
    par = src / "toy_par.txt"
    lines = par.read_text().splitlines()
    par.write_text("\n".join(["3", *lines[1:]]) + "\n")
    with pytest.raises(ValueError, match=r"toy_par\.txt: line 1 says 3 images, found 2 lines"):
        read_middlebury(src)
    par.write_text("\n".join([lines[0], lines[1], lines[2].rsplit(" ", 1)[0]]) + "\n")
    with pytest.raises(
        ValueError, match=r"toy_par\.txt: line 3: expected a name and 21 numbers, got 21"
    ):
        read_middlebury(src)
    par.write_text("\n".join(lines) + "\n")
    (src / "toy0002.png").unlink()
    with pytest.raises(ValueError, match=r"toy0002\.png: image not found"):
        read_middlebury(src)
    (src / "other_par.txt").write_text("0\n")
    with pytest.raises(ValueError, match=r"expected one \*_par\.txt file, found 2"):
        read_middlebury(src)


# ------------------------------------------------------------------ OpenCV
def write_cv_camera(fs, cam: Camera, dist, names=("camera_matrix", "dist_coeffs", "rvec", "tvec")):
    rvec = cv2.Rodrigues(cam.R)[0]
    fs.write(names[0], cam.K)
    if dist is not None:
        fs.write(names[1], np.asarray(dist, float).reshape(1, -1))
    fs.write(names[2], rvec if names[2] != "R" else cam.R)
    fs.write(names[3], cam.t.reshape(3, 1))
    fs.write("image_width", cam.width)
    fs.write("image_height", cam.height)


def dots_image(cam: Camera, points, dist, size=(H, W)):
    """(H, W, 3) uint8 — Gaussian dots (sigma 1.2 px) where the *distorted* camera sees points."""
    rvec = cv2.Rodrigues(cam.R)[0]
    uv = cv2.projectPoints(points, rvec, cam.t, cam.K, np.asarray(dist, float))[0][:, 0]
    ys, xs = np.mgrid[0 : size[0], 0 : size[1]]
    img = np.zeros(size)
    for u, v in uv:
        img += np.exp(-((xs - u) ** 2 + (ys - v) ** 2) / (2 * 1.2**2))
    g = np.clip(img * 230, 0, 255).astype(np.uint8)
    return np.repeat(g[..., None], 3, axis=2), uv


def centroid(img, u, v, r=4):
    g = img[..., 0].astype(float)
    y0, y1, x0, x1 = int(v) - r, int(v) + r + 1, int(u) - r, int(u) + r + 1
    win = g[y0:y1, x0:x1]
    ys, xs = np.mgrid[y0:y1, x0:x1]
    return np.array([(win * xs).sum() / win.sum(), (win * ys).sum() / win.sum()])


def test_opencv_undistorts_images_to_the_pinhole_camera(tmp_path):
    w, h = 160, 120
    K = np.array([[120.0, 0, 79.5], [0, 120.0, 59.5], [0, 0, 1]])
    cam = Camera.look_at([0, 0, 4], [0, 0, 0], width=w, height=h, K=K)
    dist = [-0.25, 0.08, 0.002, -0.001, 0.0]
    gx, gy = np.meshgrid(np.linspace(-1.6, 1.6, 5), np.linspace(-1.2, 1.2, 4))
    pts = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    img, uv_dist = dots_image(cam, pts, dist, (h, w))
    src = tmp_path / "cv"
    src.mkdir()
    write_png(src / "cam0.png", img)
    write_png(src / "cam0_mask.png", (img[..., 0] > 60).astype(np.uint8) * 255)
    fs = cv2.FileStorage(str(src / "cam0.yml"), cv2.FILE_STORAGE_WRITE)
    write_cv_camera(fs, cam, dist)
    fs.release()
    out = import_dataset(src, "opencv", tmp_path / "ds")
    ds = Dataset(out)
    assert_cameras_close(in_source_world(ds), [cam])
    got = read_png(out / "frames/000000/cam_00.png")
    uv_pin, _, _ = cam.project(pts)
    err = np.array([np.linalg.norm(centroid(got, *p) - p) for p in uv_pin])
    moved = np.linalg.norm(uv_dist - uv_pin, axis=1)
    assert moved.max() > 3  # the distortion is strong enough to matter at the corners
    # Dots after undistortion sit where the pinhole camera projects the points: bilinear
    # resampling of a 1.2 px Gaussian shifts its centroid by well under 0.2 px.
    assert err.max() < 0.2
    mask = ds.masks(0)[0]
    assert all(mask[int(round(v)), int(round(u))] for u, v in uv_pin)  # masks follow
    assert json.loads((out / MANIFEST).read_text())["undistorted"] is True


@pytest.mark.parametrize("ext", [".yml", ".xml"])
def test_opencv_one_file_with_several_cameras_and_other_node_names(tmp_path, ext):
    cams = ring_cameras(3)
    src = tmp_path / "rig"
    (src / "images").mkdir(parents=True)
    fs = cv2.FileStorage(str(src / f"rig{ext}"), cv2.FILE_STORAGE_WRITE)
    spellings = [
        ("CameraMatrix", "Distortion", "Rotation", "Translation"),
        ("K", "D", "R", "T"),  # R as a 3x3 matrix
        ("camera_matrix", "distortion_coefficients", "rvec", "tvec"),
    ]
    for i, (cam, names) in enumerate(zip(cams, spellings, strict=True)):
        fs.startWriteStruct(f"cam_{i}", cv2.FileNode_MAP)
        write_cv_camera(fs, cam, None if i == 2 else [0, 0, 0, 0], names)
        fs.endWriteStruct()
        write_png(src / "images" / f"cam_{i}.png", sphere_image(cam, i))
    fs.release()
    cap = read_opencv(src / f"rig{ext}")
    assert cap.names == ("cam_0", "cam_1", "cam_2")
    assert cap.distortion is None  # all-zero coefficients are pinhole
    assert_cameras_close(list(cap.cameras), cams, tol=1e-12)
    out = import_dataset(
        src, "opencv", tmp_path / "ds", silhouette=SilhouetteConfig(method="threshold")
    )
    assert np.array_equal(Dataset(out).masks(0)[0], sphere_mask(cams[0]))


def test_opencv_missing_node_and_unreadable_file(tmp_path):
    src = tmp_path / "cv"
    src.mkdir()
    cam = ring_cameras(1)[0]
    write_png(src / "c.png", sphere_image(cam, 0))
    fs = cv2.FileStorage(str(src / "c.yml"), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", cam.K)
    fs.write("rvec", cv2.Rodrigues(cam.R)[0])
    fs.release()
    with pytest.raises(ValueError, match=r"c\.yml: no translation node \(tried tvec, translation"):
        read_opencv(src)
    (src / "c.yml").write_text("%YAML:1.0\nK: [1, 2\n  :: broken")
    with pytest.raises(ValueError, match=r"c\.yml: not a readable OpenCV FileStorage file"):
        read_opencv(src)


# --------------------------------------------------------------- bad input
@pytest.fixture
def flat(tmp_path):
    return make_pmatrix_flat(tmp_path / "flat", ring_cameras(3))


def test_missing_image_is_named(flat, tmp_path):
    (flat / "view1.png").unlink()
    (flat / "view1_mask.png").unlink()
    with pytest.raises(ValueError, match=r"3 calibrations but 2 images; no image for view1\.txt"):
        import_dataset(flat, "pmatrix", tmp_path / "ds")
    assert no_dataset_left(tmp_path / "ds") and not (tmp_path / "ds").exists()


def test_image_without_calibration_is_named(flat, tmp_path):
    shutil.copy(flat / "view0.png", flat / "view9.png")
    with pytest.raises(
        ValueError, match=r"3 calibrations but 4 images; no calibration for view9\.png"
    ):
        import_dataset(flat, "pmatrix", tmp_path / "ds")


def cut_png(path):
    """Keep a PNG's header (its size still reads) but cut its pixel data short."""
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def test_corrupt_image_is_named_and_nothing_is_left(flat, tmp_path):
    (flat / "view2.png").write_bytes(b"GIF89a" + b"\0" * 40)  # found while reading the capture
    with pytest.raises(ValueError, match=r"view2\.png: not a readable image"):
        import_dataset(flat, "pmatrix", tmp_path / "ds")
    assert not (tmp_path / "ds").exists() and no_dataset_left(tmp_path / "ds")
    write_png(flat / "view2.png", sphere_image(ring_cameras(3)[2], 2))
    cut_png(flat / "view2.png")  # found only when decoded, with other views already written
    with pytest.raises(ValueError, match=r"view2\.png: not a readable image"):
        import_dataset(flat, "pmatrix", tmp_path / "new" / "ds", workers=1)
    assert not (tmp_path / "new").exists()  # nor the folder made to hold it


def test_truncated_jpeg_is_named(tmp_path):
    src = make_tum(tmp_path / "rig", ring_cameras(2))
    jpg = src / "images" / "0001.jpg"
    jpg.write_bytes(jpg.read_bytes()[:-200])  # OpenCV would decode it with a grey tail
    with pytest.raises(ValueError, match=r"0001\.jpg: truncated JPEG"):
        import_dataset(src, "tum", tmp_path / "ds")
    assert not (tmp_path / "ds").exists()


def test_rank_deficient_projection_is_named(flat, tmp_path):
    P = np.loadtxt(flat / "view1.txt", skiprows=1)
    P[2] = P[0] + P[1]  # rank 2
    write_p(flat / "view1.txt", P)
    with pytest.raises(ValueError, match=r"view1\.txt: projection matrix has rank 2, expected 3"):
        import_dataset(flat, "pmatrix", tmp_path / "ds")


def test_malformed_projection_file_is_named(flat, tmp_path):
    (flat / "view0.txt").write_text("CONTOUR\n1 2 3 4\n5 6 7 8\n")
    with pytest.raises(
        ValueError, match=r"view0\.txt: expected a 3x4 projection matrix .* got 8 numbers"
    ):
        read_pmatrix(flat)


def test_mask_of_another_size_is_named(flat, tmp_path):
    write_png(flat / "view1_mask.png", np.zeros((H, W + 2), np.uint8))
    with pytest.raises(
        ValueError, match=rf"view1_mask\.png: mask is {W + 2}x{H}, expected {W}x{H}"
    ):
        import_dataset(flat, "pmatrix", tmp_path / "ds")


def test_missing_masks_need_silhouette_settings(flat, tmp_path):
    for p in flat.glob("*_mask.png"):
        p.unlink()
    with pytest.raises(ValueError, match="no masks found .* give silhouette settings"):
        import_dataset(flat, "pmatrix", tmp_path / "ds")
    cfg = SilhouetteConfig(method="threshold")
    out = import_dataset(flat, "pmatrix", tmp_path / "ds", silhouette=cfg)
    assert Dataset(out).masks(0).any()


def test_mixed_image_sizes_are_refused(flat, tmp_path):
    big = ring_cameras(3, width=W + 8)[2]
    write_p(flat / "view2.txt", big.P)
    write_png(flat / "view2.png", sphere_image(big, 2))
    write_png(flat / "view2_mask.png", sphere_mask(big).astype(np.uint8) * 255)
    with pytest.raises(ValueError, match=rf"view2\.png: image is {W + 8}x{H}, expected {W}x{H}"):
        import_dataset(flat, "pmatrix", tmp_path / "ds")


def test_unknown_format_and_missing_source(tmp_path):
    with pytest.raises(
        ValueError,
        match="format: expected one of tum, middlebury, pmatrix, opencv, d3dgs, colmap, "
        "nerfstudio, got 'nerf'",
    ):
        import_dataset(tmp_path, "nerf", tmp_path / "ds")
    with pytest.raises(ValueError, match="no such file or folder"):
        read_capture(tmp_path / "absent", "tum")
    with pytest.raises(ValueError, match=r"expected a folder calib/ \(TUM layout\)"):
        read_tum(tmp_path)
    assert set(IMPORTERS) == {
        "tum",
        "middlebury",
        "pmatrix",
        "opencv",
        "d3dgs",
        "colmap",
        "nerfstudio",
    }


# ------------------------------------------------------------- the output
def test_existing_data_set_is_refused_unless_overwrite_and_survives_a_failed_import(flat, tmp_path):
    out = import_dataset(flat, "pmatrix", tmp_path / "ds")
    before = (out / MANIFEST).read_bytes()
    with pytest.raises(ValueError, match="already holds a data set .* use --overwrite"):
        import_dataset(flat, "pmatrix", out)
    cut_png(flat / "view2.png")  # fails while writing, after views 0 and 1
    with pytest.raises(ValueError, match=r"view2\.png: not a readable image"):
        import_dataset(flat, "pmatrix", out, overwrite=True, workers=1)
    assert (out / MANIFEST).read_bytes() == before and verify_dataset(out).ok
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".ds.")]
    write_png(flat / "view2.png", sphere_image(ring_cameras(3)[2], 7))
    import_dataset(flat, "pmatrix", out, overwrite=True)
    assert (out / MANIFEST).read_bytes() != before and verify_dataset(out).ok


def test_a_folder_with_other_files_is_never_written_into(flat, tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    (home / "thesis.tex").write_text("precious")
    for overwrite in (False, True):
        with pytest.raises(ValueError, match="not empty and holds no data set .*'thesis.tex'"):
            import_dataset(flat, "pmatrix", home, overwrite=overwrite)
    assert (home / "thesis.tex").read_text() == "precious"
    with pytest.raises(ValueError, match="not empty and holds no data set"):
        import_dataset(flat, "pmatrix", flat, overwrite=True)  # the source itself


def test_unwritable_output_is_a_clear_error(flat, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(ValueError, match="cannot write there"):
        import_dataset(flat, "pmatrix", blocker / "ds")
    with pytest.raises(ValueError, match="exists and is not a folder"):
        import_dataset(flat, "pmatrix", blocker)


def _break_missing(flat):
    (flat / "view1.png").unlink()
    return "no image for view1.txt"


def _break_corrupt(flat):
    cut_png(flat / "view1.png")
    return "view1.png: not a readable image"


def _break_rank(flat):
    P = np.loadtxt(flat / "view1.txt", skiprows=1)
    P[1] = 2 * P[0]
    write_p(flat / "view1.txt", P)
    return "view1.txt: projection matrix has rank 2, expected 3"


def _break_mask(flat):
    write_png(flat / "view1_mask.png", np.zeros((H + 1, W), np.uint8))
    return f"view1_mask.png: mask is {W}x{H + 1}, expected {W}x{H}"


@pytest.mark.parametrize("breaker", [_break_missing, _break_corrupt, _break_rank, _break_mask])
def test_cli_import_bad_input_exits_2_with_one_line(flat, tmp_path, capsys, breaker):
    from hullsplat.tools.cli import main

    expected = breaker(flat)
    rc = main(["import", str(flat), "--format", "pmatrix", "--out", str(tmp_path / "out" / "ds")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("hullsplat: error: ") and expected in err
    assert not (tmp_path / "out").exists()  # nothing half-written, not even the folder


def test_cli_import_error_is_one_line_and_exit_status_2(flat, tmp_path, capsys):
    from hullsplat.tools.cli import main

    (flat / "view1.png").write_bytes(b"not an image at all")
    rc = main(["import", str(flat), "--format", "pmatrix", "--out", str(tmp_path / "ds")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("hullsplat: error: ")
    assert "view1.png" in err and "not a readable image" in err
    assert not (tmp_path / "ds").exists()
    rc = main(["import", str(flat), "--format", "bundler", "--out", str(tmp_path / "ds")])
    assert rc == 2 and "format: expected one of" in capsys.readouterr().err
    write_png(flat / "view1.png", sphere_image(ring_cameras(3)[1], 1))
    rc = main(["import", str(flat), "--format", "pmatrix", "--out", str(tmp_path / "ds")])
    assert rc == 0 and verify_dataset(tmp_path / "ds").ok
    rc = main(["import", str(flat), "--format", "pmatrix", "--out", str(tmp_path / "ds")])
    err = capsys.readouterr().err
    assert rc == 2 and err.endswith(
        "already holds a data set (dataset.json); use --overwrite to replace it\n"
    )


# ------------------------------------------------------------------- COLMAP
def test_colmap_export_round_trip_and_half_pixel(tmp_path):
    rng = np.random.default_rng(4)
    cams = []
    for _ in range(6):
        eye = rng.normal(size=3)
        K = np.array(
            [
                [rng.uniform(300, 900), 0, rng.uniform(200, 400)],
                [0, rng.uniform(300, 900), rng.uniform(150, 300)],
                [0, 0, 1],
            ]
        )
        cams.append(
            Camera.look_at(
                eye * 4 / np.linalg.norm(eye),
                rng.normal(size=3) * 0.1,
                rng.normal(size=3),
                width=640,
                height=480,
                K=K,
            )
        )
    names = [f"frames/000000/cam_{i:02d}.png" for i in range(6)]
    folder = export_colmap(cams, names, tmp_path / "sparse")
    back, back_names = read_colmap(folder)
    assert back_names == names
    # Quaternion round trip: a few ulps of rounding in R and t.
    assert_cameras_close(back, cams, tol=1e-12)
    line = next(
        ln for ln in (folder / "cameras.txt").read_text().splitlines() if not ln.startswith("#")
    )
    fields = line.split()
    assert fields[1] == "PINHOLE" and fields[2:4] == ["640", "480"]
    assert float(fields[6]) == cams[0].cx + 0.5 and float(fields[7]) == cams[0].cy + 0.5
    img_line = next(
        ln for ln in (folder / "images.txt").read_text().splitlines() if not ln.startswith("#")
    )
    q = np.array([float(x) for x in img_line.split()[1:5]])
    assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-15
    assert (folder / "points3D.txt").is_file()


def test_colmap_export_of_an_imported_data_set(flat, tmp_path):
    from hullsplat.hull.colmap import export_dataset_colmap

    ds = Dataset(import_dataset(flat, "pmatrix", tmp_path / "ds"))
    cams, names = read_colmap(export_dataset_colmap(ds.root, tmp_path / "sparse"))
    assert names == [f"frames/000000/cam_{i:02d}.png" for i in range(3)]
    assert all((ds.root / n).is_file() for n in names)
    assert_cameras_close(cams, ds.cameras, tol=1e-12)


def test_colmap_export_bad_input(tmp_path):
    cams = ring_cameras(2)
    with pytest.raises(ValueError, match="image_names: expected 2 names to match 2 cameras, got 1"):
        export_colmap(cams, ["a.png"], tmp_path)
    with pytest.raises(ValueError, match=r"image_names\[1\]: expected a name without whitespace"):
        export_colmap(cams, ["a.png", "b c.png"], tmp_path)
    K = cams[0].K.copy()
    K[0, 1] = 0.3
    skewed = Camera(K, cams[0].R, cams[0].t, W, H)
    with pytest.raises(ValueError, match=r"cameras\[0\]: COLMAP's PINHOLE has no skew"):
        export_colmap([skewed], ["a.png"], tmp_path)
    (tmp_path / "cameras.txt").write_text("1 OPENCV 64 48 1 1 1 1 0 0 0 0\n")
    (tmp_path / "images.txt").write_text("")
    with pytest.raises(ValueError, match="expected PINHOLE .* got OPENCV"):
        read_colmap(tmp_path)


# -------------------------------------------------------------- real data
TUM_BOX_CENTRE = np.array([[0.0, 0.0, 3.75]])  # box x [-7.5, 7.5], y [-10, 10], z [-7.5, 15]
DINO_BOX = np.array([[-0.061897, -0.018874, -0.057845], [0.010897, 0.068227, 0.015495]])


def test_tum_bunny_cameras_project_the_box_centre_inside_every_silhouette(real_data):
    cap = read_tum(real_data / "multiview" / "tum_bunny")
    assert len(cap.cameras) == 36
    for cam, mpath in zip(cap.cameras, cap.masks, strict=True):
        sil = cv2.imread(str(mpath), cv2.IMREAD_GRAYSCALE) < 128  # 0 = object
        ys, xs = np.nonzero(sil)
        uv, depth, valid = cam.project(TUM_BOX_CENTRE)
        assert valid[0] and depth[0] > 0
        u, v = uv[0]
        assert xs.min() <= u <= xs.max() and ys.min() <= v <= ys.max(), mpath.name


@pytest.fixture(scope="module")
def tum(real_data, tmp_path_factory):
    src = real_data / "multiview" / "tum_bunny"
    out = import_dataset(src, "tum", tmp_path_factory.mktemp("tum") / "ds")
    return read_tum(src), Dataset(out)


@pytest.fixture(scope="module")
def dino(real_data, tmp_path_factory):
    src = real_data / "multiview" / "middlebury_dinoSparseRing"
    out = import_dataset(src, "middlebury", tmp_path_factory.mktemp("dino") / "ds")
    return read_middlebury(src), Dataset(out)


def test_tum_import_reads_back(tum):
    cap, ds = tum
    assert ds.num_cameras == 36 and ds.num_frames == 1
    assert_cameras_close(in_source_world(ds), list(cap.cameras), tol=1e-9)
    assert verify_dataset(ds.root).ok
    masks = ds.masks(0)
    frac = masks.mean(axis=(1, 2))
    assert 0.03 < frac.min() and frac.max() < 0.2  # observed 0.062 .. 0.103
    src = cv2.imread(str(cap.masks[7]), cv2.IMREAD_GRAYSCALE) < 128
    assert np.array_equal(masks[7], src)  # given silhouettes pass through unchanged
    jpeg = cv2.imread(str(cap.images[3]))[..., ::-1]
    assert np.array_equal(read_png(ds.root / "frames/000000/cam_03.png"), jpeg)
    manifest = ds.manifest
    assert manifest["source"]["path"] == "tum_bunny" and manifest["width"] == 1024


def test_dino_import_threshold_silhouettes(dino):
    cap, ds = dino
    assert ds.num_cameras == 16 and (ds.cameras[0].width, ds.cameras[0].height) == (640, 480)
    assert_cameras_close(in_source_world(ds), list(cap.cameras), tol=1e-9)
    masks = ds.masks(0)
    frac = masks.mean(axis=(1, 2))
    assert 0.15 < frac.min() and frac.max() < 0.6  # observed 0.25 .. 0.50
    corners = np.array(np.meshgrid(*DINO_BOX.T)).reshape(3, -1).T
    centre = DINO_BOX.mean(axis=0, keepdims=True)
    for i, (cam, m) in enumerate(zip(in_source_world(ds), masks, strict=True)):
        ((u, v),) = cam.project(centre)[0]
        assert m[int(round(v)), int(round(u))], f"view {i}: box centre outside the silhouette"
        # The silhouette lies inside the projected (tight) bounding box: background leaking
        # in would show outside it. Allowance: the 3 px margin plus 2 px of calibration.
        hull = cv2.convexHull(cam.project(corners)[0].astype(np.float32))
        box = np.zeros_like(m, np.uint8)
        cv2.fillConvexPoly(box, np.round(hull).astype(np.int32), 1)
        box = cv2.dilate(box, np.ones((11, 11), np.uint8)).astype(bool)
        assert (m & ~box).sum() <= 0.002 * m.sum(), f"view {i}: silhouette leaks"
        # ... and covers a good part of it: observed 32-63% of the box's outline per view;
        # a silhouette eaten by its dark shadows would fall far below.
        assert m.sum() > 0.25 * box.sum(), f"view {i}: silhouette too small"
