"""The other layouts ``hullsplat import`` reads: COLMAP text models, nerfstudio
``transforms.json``, P matrices with skew (resampled), OpenCV captures as flat videos or one
folder per frame, and their bad inputs. Small synthetic captures of an analytic sphere
(64x48) or of Gaussian dots (160x120, for sub-pixel geometry), built in tmp_path."""

from __future__ import annotations

import json
import shutil
import warnings

import cv2
import numpy as np
import pytest
from hullsplat.hull.camera import Camera
from hullsplat.hull.colmap import export_dataset_colmap, read_colmap_model, rotation_to_quaternion
from hullsplat.hull.dataset import MANIFEST, Dataset, image_path, mask_path, read_png
from hullsplat.hull.importers import import_dataset, read_nerfstudio, read_opencv, read_pmatrix
from hullsplat.hull.silhouettes import SilhouetteWarning
from hullsplat.tools.cli import main

from tests.hull.test_footage import write_video
from tests.hull.test_importers import (
    H,
    W,
    assert_cameras_close,
    centroid,
    dots_image,
    in_source_world,
    make_pmatrix_flat,
    no_dataset_left,
    ring_cameras,
    sphere_image,
    sphere_mask,
    write_cv_camera,
    write_p,
    write_png,
)

# The sphere's centre in each frame of a capture over time (it moves along +x).
CENTRES = (np.zeros(3), np.array([0.25, 0.0, 0.0]))


# ------------------------------------------------------------------ helpers
def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def seeing(cam: Camera, centre) -> Camera:
    """A camera whose view of the sphere at the origin is ``cam``'s view of the sphere
    moved to ``centre`` (x_cam = R (c + y) + t = R y + (t + R c))."""
    return Camera(cam.K, cam.R, cam.t + cam.R @ np.asarray(centre), cam.width, cam.height)


def mask_png(m: np.ndarray) -> np.ndarray:
    return m.astype(np.uint8) * 255


def write_xml(path, cam: Camera, dist=None):
    path.parent.mkdir(parents=True, exist_ok=True)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    write_cv_camera(fs, cam, dist)
    fs.release()


def dot_grid() -> np.ndarray:
    """(20, 3) float — points on the plane z = 0 that the 160x120 dot cameras see."""
    gx, gy = np.meshgrid(np.linspace(-1.6, 1.6, 5), np.linspace(-1.2, 1.2, 4))
    return np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)


def dot_camera(eye=(0.0, 0.0, 4.0), skew=0.0) -> Camera:
    K = np.array([[120.0, skew, 79.5], [0, 120.0, 59.5], [0, 0, 1]])
    return Camera.look_at(list(eye), [0, 0, 0], width=160, height=120, K=K)


def dot_errors(ds: Dataset, c: int, cam: Camera, pts) -> np.ndarray:
    """Per point, how far the imported image's dot lies from the pinhole projection (px)."""
    got = read_png(ds.root / image_path(0, c))
    uv, _, _ = cam.project(pts)
    return np.array([np.linalg.norm(centroid(got, *p) - p) for p in uv])


# ------------------------------------------------------------------- COLMAP
def write_colmap(folder, cams, names, models):
    """A COLMAP text model: camera i+1 has ``models[i] = (MODEL, params)`` (COLMAP's pixel
    convention already applied to the params), image i+1 is ``names[i]``."""
    folder.mkdir(parents=True, exist_ok=True)
    cam_lines = ["# Camera list with one line of data per camera:"]
    img_lines = ["# Image list with two lines of data per image:"]
    for i, (cam, name, (model, params)) in enumerate(zip(cams, names, models, strict=True), 1):
        cam_lines.append(f"{i} {model} {cam.width} {cam.height} " + " ".join(map(repr, params)))
        q = rotation_to_quaternion(cam.R)
        img_lines += [f"{i} " + " ".join(repr(float(v)) for v in (*q, *cam.t)) + f" {i} {name}", ""]
    (folder / "cameras.txt").write_text("\n".join(cam_lines) + "\n")
    (folder / "images.txt").write_text("\n".join(img_lines) + "\n")
    (folder / "points3D.txt").write_text("")


def test_colmap_round_trip_of_an_exported_data_set(tmp_path):
    cams = ring_cameras(4)
    ds = Dataset(
        import_dataset(make_pmatrix_flat(tmp_path / "flat", cams), "pmatrix", tmp_path / "a")
    )
    src = tmp_path / "colmap"
    export_dataset_colmap(ds.root, src / "sparse" / "0")
    for c in range(ds.num_cameras):
        rel = image_path(0, c)
        (src / "images" / rel).parent.mkdir(parents=True, exist_ok=True)
        (src / "masks" / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ds.root / rel, src / "images" / rel)
        shutil.copy(ds.root / mask_path(0, c), src / "masks" / f"{rel}.png")  # NAME.ext.png
    back = Dataset(import_dataset(src, "colmap", tmp_path / "b"))
    # The data set is already in metres with +Y up: the world found is the identity, and
    # export (17 digits, a quaternion) and import leave a few ulps.
    assert back.manifest["world"]["units"] == "m" and back.manifest["world"]["up"] == "+y"
    assert_cameras_close(back.cameras, ds.cameras, tol=1e-12)
    assert_cameras_close(in_source_world(back), ds.cameras, tol=1e-12)
    for c in range(4):
        assert np.array_equal(back.masks(0)[c], ds.masks(0)[c])
        assert (back.root / image_path(0, c)).read_bytes() == (
            ds.root / image_path(0, c)
        ).read_bytes()
    assert back.manifest["source"]["views"][1]["name"] == "frames/000000/cam_01"
    assert back.manifest["source"]["format"] == "colmap" and not back.manifest["undistorted"]


# COLMAP's models against OpenCV's coefficients (k1, k2, p1, p2[, k3, k4, k5, k6]).
COLMAP_LENSES = {
    "SIMPLE_RADIAL": ([-0.3], [-0.3, 0, 0, 0]),
    "RADIAL": ([-0.25, 0.08], [-0.25, 0.08, 0, 0]),
    "OPENCV": ([-0.25, 0.08, 0.002, -0.001], [-0.25, 0.08, 0.002, -0.001]),
    "FULL_OPENCV": (
        [-0.25, 0.08, 0.002, -0.001, 0.01, 0.05, 0.0, 0.01],
        [-0.25, 0.08, 0.002, -0.001, 0.01, 0.05, 0.0, 0.01],
    ),
}


@pytest.mark.parametrize("model", list(COLMAP_LENSES))
@pytest.mark.parametrize("model_dir", [".", "sparse"])
def test_colmap_lens_distortion_is_removed_on_import(tmp_path, model, model_dir):
    params, dist = COLMAP_LENSES[model]
    cams = [dot_camera(), dot_camera(eye=(1.0, 0.5, 4.0))]
    pts = dot_grid()
    src = tmp_path / "colmap"
    models, moved = [], []
    for i, cam in enumerate(cams):
        img, uv_dist = dots_image(cam, pts, dist, (120, 160))
        moved.append(np.abs(uv_dist - cam.project(pts)[0]).max())
        write_png(src / "images" / f"cam{i}.png", img)
        write_png(src / "masks" / f"cam{i}.png", mask_png(img[..., 0] > 60))  # NAME.png
        f = [cam.fx] if model.startswith(("SIMPLE", "RADIAL")) else [cam.fx, cam.fy]
        models.append((model, [*f, cam.cx + 0.5, cam.cy + 0.5, *params]))
    write_colmap(src / model_dir, cams, ["cam0.png", "cam1.png"], models)
    read = read_colmap_model(src / model_dir)
    assert read.models == [model, model]
    np.testing.assert_array_equal(read.distortion[0], dist)
    ds = Dataset(import_dataset(src, "colmap", tmp_path / "ds"))
    assert ds.manifest["undistorted"]
    for c, cam in enumerate(cams):
        assert moved[c] > 2  # the lens moves the outer dots by pixels
        # Bilinear resampling of a 1.2 px Gaussian moves its centroid a little: measured
        # 0.04-0.08 px over these models; a lens left in place moves it by > 2 px, COLMAP's
        # half-pixel origin missed by 0.5.
        assert dot_errors(ds, c, cam, pts).max() < 0.12
        mask = ds.masks(0)[c]
        assert all(mask[int(round(v)), int(round(u))] for u, v in cam.project(pts)[0])


def colmap_capture(root, n=3):
    """A pinhole COLMAP capture of the sphere in the layout ``sparse/0``, images/, masks/."""
    cams = ring_cameras(n)
    names = [f"view{i}.png" for i in range(n)]
    models = [("PINHOLE", [c.fx, c.fy, c.cx + 0.5, c.cy + 0.5]) for c in cams]
    write_colmap(root / "sparse" / "0", cams, names, models)
    for i, cam in enumerate(cams):
        write_png(root / "images" / names[i], sphere_image(cam, i))
        write_png(root / "masks" / f"{names[i]}.png", mask_png(sphere_mask(cam)))
    return cams


def test_colmap_unregistered_images_are_a_note_and_masks_follow(tmp_path):
    cams = colmap_capture(tmp_path / "c")
    write_png(tmp_path / "c" / "images" / "blurry.png", sphere_image(cams[0], 9))
    notes = []
    ds = Dataset(import_dataset(tmp_path / "c", "colmap", tmp_path / "ds", report=notes.append))
    assert any("left out 1 image(s)" in n and "blurry.png" in n for n in notes), notes
    assert_cameras_close(in_source_world(ds), cams, tol=1e-12)
    assert all(np.array_equal(m, sphere_mask(c)) for m, c in zip(ds.masks(0), cams, strict=True))


def test_colmap_bad_input_names_the_line_the_model_or_the_file(tmp_path, capsys):
    src = tmp_path / "c"
    colmap_capture(src)
    cams_txt = src / "sparse" / "0" / "cameras.txt"
    good = cams_txt.read_text()
    lines = good.splitlines()
    lines[2] = "2 OPENCV_FISHEYE 64 48 60 61 32 24 0.1 0 0 0"
    cams_txt.write_text("\n".join(lines) + "\n")
    rc = main(["import", str(src), "--format", "colmap", "--out", str(tmp_path / "out" / "ds")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and err.startswith("hullsplat: error: ")
    assert "cameras.txt: line 3: camera model OPENCV_FISHEYE is not supported" in err
    assert not (tmp_path / "out").exists()
    lines[2] = "2 OPENCV 64 48 60 61 32 24 0.1"
    cams_txt.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"line 3: OPENCV takes 8 parameters .* got 5"):
        import_dataset(src, "colmap", tmp_path / "ds")
    cams_txt.write_text(good)
    (src / "masks" / "view1.png.png").unlink()
    with pytest.raises(ValueError, match=r"masks: no mask for image 'view1\.png' \(expected"):
        import_dataset(src, "colmap", tmp_path / "ds")
    shutil.rmtree(src / "masks")
    (src / "images" / "view2.png").unlink()
    with pytest.raises(ValueError, match=r"images/view2\.png: image not found"):
        import_dataset(src, "colmap", tmp_path / "ds")
    shutil.rmtree(src / "sparse")
    (src / "sparse" / "0").mkdir(parents=True)
    (src / "sparse" / "0" / "cameras.bin").write_bytes(b"\0" * 8)
    with pytest.raises(ValueError, match=r"cameras\.bin: a binary COLMAP model; .*model_converter"):
        import_dataset(src, "colmap", tmp_path / "ds")
    assert no_dataset_left(tmp_path / "ds")


# --------------------------------------------------------------- nerfstudio
def write_json(path, body):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(body))
    return path


def frames_layout(root, cams, centres=CENTRES, masks_dir=False):
    """``frames/<frame>/viewI.png`` of the moving sphere, masks beside (``viewI_mask.png``)
    or in ``masks/<frame>/viewI.png``. Returns the true masks, (F, N, H, W)."""
    truth = []
    for f, centre in enumerate(centres):
        row = []
        for i, cam in enumerate(cams):
            view = seeing(cam, centre)
            write_png(root / "frames" / f"{f:06d}" / f"view{i}.png", sphere_image(view, 10 * f + i))
            m = sphere_mask(view)
            where = root / "masks" / f"{f:06d}" / f"view{i}.png" if masks_dir else None
            write_png(where or root / "frames" / f"{f:06d}" / f"view{i}_mask.png", mask_png(m))
            row.append(m)
        truth.append(row)
    return np.array(truth)


def test_pmatrix_one_folder_per_frame_and_its_nerfstudio_round_trip(tmp_path):
    cams = ring_cameras(3)
    src = tmp_path / "pm"
    for i, cam in enumerate(cams):
        (src / "calib").mkdir(parents=True, exist_ok=True)
        write_p(src / "calib" / f"view{i}.txt", cam.P)
    truth = frames_layout(src, cams)
    cap = read_pmatrix(src)
    assert (
        cap.num_frames == 2
        and cap.frame_numbers == (0, 1)
        and cap.names
        == (
            "view0",
            "view1",
            "view2",
        )
    )
    ds = Dataset(import_dataset(src, "pmatrix", tmp_path / "ds"))
    assert ds.num_frames == 2 and ds.manifest["source"]["frames"] == [0, 1]
    for f in range(2):
        assert np.array_equal(ds.masks(f), truth[f])  # given masks are copied
    assert not np.array_equal(truth[0], truth[1])  # the sphere moved
    # A data set's transforms.json is nerfstudio's, with camera_index / frame_index.
    back = Dataset(import_dataset(ds.root, "nerfstudio", tmp_path / "back"))
    assert back.num_frames == 2 and back.manifest["source"]["frames"] == [0, 1]
    assert_cameras_close(back.cameras, ds.cameras, tol=1e-12)
    for f in range(2):
        assert np.array_equal(back.masks(f), truth[f])
    assert back.manifest["source"]["views"][2]["name"] == "cam_02"  # the file stems
    one = Dataset(import_dataset(src, "pmatrix", tmp_path / "one", frames="1"))
    assert one.num_frames == 1 and np.array_equal(one.masks(0), truth[1])


def nerfstudio_capture(root):
    """Two 160x120 dot cameras sharing top-level intrinsics and lens; the second entry
    overrides k1. Returns the cameras, the lenses (OpenCV order) and the JSON body."""
    cams = [dot_camera(), dot_camera(eye=(1.0, 0.5, 4.0))]
    lenses = [[-0.25, 0.08, 0.002, -0.001], [-0.2, 0.08, 0.002, -0.001]]
    body = {
        "camera_model": "OPENCV",
        **{"fl_x": 120.0, "fl_y": 120.0, "cx": 80.0, "cy": 60.0, "w": 160, "h": 120},
        **{"k1": -0.25, "k2": 0.08, "p1": 0.002, "p2": -0.001},
        "frames": [],
    }
    for i, (cam, dist) in enumerate(zip(cams, lenses, strict=True)):
        img, _ = dots_image(cam, dot_grid(), dist, (120, 160))
        write_png(root / "images" / f"left{i}.png", img)
        write_png(root / "masks" / f"left{i}.png", mask_png(img[..., 0] > 60))
        entry = {
            "file_path": f"images/left{i}.png",
            "mask_path": f"masks/left{i}.png",
            "transform_matrix": cam.to_opengl_c2w().tolist(),
        }
        if i == 1:
            entry["k1"] = -0.2
        body["frames"].append(entry)
    write_json(root / "transforms.json", body)
    return cams, lenses, body


def test_nerfstudio_one_frame_with_top_level_intrinsics_and_lens(tmp_path):
    cams, lenses, _ = nerfstudio_capture(tmp_path / "ns")
    cap = read_nerfstudio(tmp_path / "ns" / "transforms.json")
    assert cap.names == ("left0", "left1") and cap.num_frames == 1
    np.testing.assert_array_equal(cap.distortion[0], lenses[0])
    np.testing.assert_array_equal(cap.distortion[1], lenses[1])  # the entry's own k1
    assert_cameras_close(list(cap.cameras), cams, tol=1e-12)
    ds = Dataset(import_dataset(tmp_path / "ns", "nerfstudio", tmp_path / "ds"))
    for c, cam in enumerate(cams):
        assert dot_errors(ds, c, cam, dot_grid()).max() < 0.12  # measured 0.054, as COLMAP's
        assert ds.masks(0)[c].any()


def test_nerfstudio_bad_entries_are_named(tmp_path, capsys):
    root = tmp_path / "ns"
    _, _, body = nerfstudio_capture(root)
    bad = json.loads(json.dumps(body))
    del bad["frames"][1]["transform_matrix"]
    write_json(root / "transforms.json", bad)
    rc = main(["import", str(root), "--format", "nerfstudio", "--out", str(tmp_path / "o" / "d")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1
    assert err.rstrip().endswith("transforms.json: frames[1]: missing field(s) transform_matrix")
    assert not (tmp_path / "o").exists()

    cases = []
    b = json.loads(json.dumps(body))
    del b["fl_x"]
    cases.append((b, r"frames\[0\]: missing field\(s\) fl_x"))
    b = json.loads(json.dumps(body))
    del b["frames"][1]["mask_path"]
    cases.append((b, r"frames\[1\]: no mask_path, though frames\[0\] has one"))
    b = json.loads(json.dumps(body))
    b["camera_model"] = "OPENCV_FISHEYE"
    cases.append((b, r"frames\[0\]: camera_model 'OPENCV_FISHEYE' is not supported"))
    b = json.loads(json.dumps(body))
    b["frames"][0]["k4"] = 0.01
    cases.append((b, r"frames\[0\]: k4 \(a radial r\^8 term\) is not supported"))
    b = json.loads(json.dumps(body))  # two frames of two cameras, the second one moving
    b["frames"] = [
        json.loads(json.dumps({**e, "camera_index": c, "frame_index": f}))
        for f in (0, 1)
        for c, e in enumerate(b["frames"])
    ]
    b["frames"][3]["transform_matrix"][0][3] += 0.01
    cases.append((b, r"frames\[3\]: camera_index 1 differs from its first entry \(frames\[1\]\)"))
    b = json.loads(json.dumps(b))
    del b["frames"][3]
    cases.append((b, r"frame_index 1 has no entry for camera_index 1"))
    b = json.loads(json.dumps(body))
    b["frames"][1]["file_path"] = "images/absent.png"
    cases.append((b, r"images/absent\.png: image not found"))
    for b, match in cases:
        write_json(root / "transforms.json", b)
        with pytest.raises(ValueError, match=match):
            import_dataset(root, "nerfstudio", tmp_path / "ds")
    assert no_dataset_left(tmp_path / "ds")


# ------------------------------------------------------------------ skew
def pattern(cam: Camera) -> np.ndarray:
    """(H, W, 3) uint8 — a smooth pattern fixed to the scene's directions: the view of
    ``cam`` (with or without skew) of one far-away texture, so any two cameras sharing R
    and t see it at the same normalised image coordinates."""
    ys, xs = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float64)
    Ki = np.linalg.inv(cam.K)
    x = Ki[0, 0] * xs + Ki[0, 1] * ys + Ki[0, 2]
    y = Ki[1, 1] * ys + Ki[1, 2]
    g = 128 + 90 * np.sin(9 * x + 1) * np.cos(7 * y)
    return np.repeat(np.round(g)[..., None], 3, axis=2).astype(np.uint8)


def skewed_flat(root, skew=5.0):
    """A flat P-matrix capture of 3 cameras whose first has K[0, 1] = ``skew`` and sees
    the sphere below its image centre (where a skew shears it most). Returns the
    skew-free cameras and the skewed one."""
    cams = [
        Camera.look_at(c.center, [0, 0.5, 0], width=W, height=H, K=c.K) for c in ring_cameras(3)
    ]
    make_pmatrix_flat(root, cams)
    K = cams[0].K.copy()
    K[0, 1] = skew
    skewed = Camera(K, cams[0].R, cams[0].t, W, H)
    write_p(root / "view0.txt", skewed.P)
    write_png(root / "view0_mask.png", mask_png(sphere_mask(skewed)))
    return cams, skewed


def test_skewed_p_matrix_is_resampled_to_the_skew_free_camera(tmp_path):
    from scipy.ndimage import binary_dilation, binary_erosion

    cams, skewed = skewed_flat(tmp_path / "flat")
    write_png(tmp_path / "flat" / "view0.png", pattern(skewed))
    cap = read_pmatrix(tmp_path / "flat")
    assert cap.cameras[0].K[0, 1] == 0.0 and cap.skew[0] == pytest.approx(5.0, abs=1e-9)
    assert cap.skew[1:] == (0.0, 0.0)
    notes = []
    ds = Dataset(import_dataset(tmp_path / "flat", "pmatrix", tmp_path / "ds", report=notes.append))
    assert "camera view0: skew 5 px removed by resampling" in notes
    assert ds.manifest["skew_removed_px"].keys() == {"view0"}
    assert_cameras_close(in_source_world(ds), cams, tol=1e-9)
    truth, got, naive = sphere_mask(cams[0]), ds.masks(0)[0], sphere_mask(skewed)
    # Nearest-neighbour resampling moves each boundary crossing by up to 0.5 px: measured
    # 11 pixels of 318 differ (IoU 0.966; 1 - 1/(pi r) = 0.968 for the r = 10 px disc).
    # The skew left in place shears the sphere by 0.2-1.8 px here: IoU 0.907.
    assert iou(got, truth) >= 0.95 and iou(naive, truth) < 0.92
    # ... and every pixel that differs lies on the true outline (within one pixel of it),
    # which the unresampled mask does not.
    assert not (got & ~binary_dilation(truth)).any() and not (binary_erosion(truth) & ~got).any()
    assert (naive & ~binary_dilation(truth)).any() or (binary_erosion(truth) & ~naive).any()
    # The image: the skew-free camera's own view of the pattern, to bilinear accuracy
    # (measured 1 level of 255 at most, away from the 2 columns at each side where the
    # shear, up to 5 * 24 / 61 = 2 px, reads outside the captured image; the skew left in
    # place: 24 levels).
    img = read_png(ds.root / image_path(0, 0)).astype(int)
    want = pattern(cams[0]).astype(int)
    inner = np.s_[:, 2:-2]
    assert np.abs(img - want)[inner].max() <= 2
    assert np.abs(pattern(skewed).astype(int) - want)[inner].max() > 15


def test_skew_and_lens_distortion_share_one_map(tmp_path):
    # An OpenCV calibration with both: the image as captured is K_skewed d(x).
    cam = dot_camera(skew=6.0)
    pinhole = dot_camera()
    dist = [-0.25, 0.08, 0.002, -0.001, 0.0]
    pts = dot_grid()
    _, uv = dots_image(pinhole, pts, dist, (120, 160))  # OpenCV's projection has no skew
    uv[:, 0] += 6.0 * (uv[:, 1] - cam.cy) / cam.fy  # ... the skew acts after the lens
    ys, xs = np.mgrid[0:120, 0:160]
    g = sum(np.exp(-((xs - u) ** 2 + (ys - v) ** 2) / (2 * 1.2**2)) for u, v in uv)
    img = np.repeat(np.clip(g * 230, 0, 255).astype(np.uint8)[..., None], 3, axis=2)
    src = tmp_path / "cv"
    write_png(src / "c.png", img)
    write_png(src / "c_mask.png", mask_png(img[..., 0] > 60))
    write_xml(src / "c.xml", cam, dist)
    notes = []
    ds = Dataset(import_dataset(src, "opencv", tmp_path / "ds", report=notes.append))
    assert notes[0] == "camera c: skew 6 px removed by resampling"
    # Measured 0.046 px; the skew applied to the undistorted rows instead (the wrong order
    # of the two maps) gives 0.14 px, the skew left in place up to 3 px.
    assert dot_errors(ds, 0, pinhole, pts).max() < 0.08


def test_cli_prints_the_skew_note(tmp_path, capsys):
    skewed_flat(tmp_path / "flat")
    assert (
        main(
            ["import", str(tmp_path / "flat"), "--format", "pmatrix", "--out", str(tmp_path / "ds")]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "camera view0: skew 5 px removed by resampling\n" in out


# -------------------------------------------------------- OpenCV layouts
def test_opencv_flat_videos_frame_folders_and_plates(tmp_path):
    cams = ring_cameras(3)
    src = tmp_path / "cv"
    rng = np.random.default_rng(3)
    truth = np.array([[sphere_mask(seeing(c, p)) for c in cams] for p in CENTRES])
    for i, cam in enumerate(cams):
        write_xml(src / "calib" / f"cam{i}.xml", cam)
        backdrop = rng.integers(0, 20, (H, W, 3)).astype(np.uint8)
        write_png(src / "backgrounds" / f"cam{i}.png", backdrop)
        frames = []
        for f, centre in enumerate(CENTRES):
            img = sphere_image(seeing(cam, centre), 10 * f + i)
            img[~truth[f, i]] = backdrop[~truth[f, i]]
            frames.append(img)
        if i == 0:  # a video in videos/, frame folders NAME/ in SRC for the others
            (src / "videos").mkdir()
            write_video(src / "videos" / "cam0.avi", np.array(frames), codec="mjpeg")
        else:
            for f, img in enumerate(frames):
                write_png(src / f"cam{i}" / f"{f:04d}.png", img)
    cap = read_opencv(src)
    assert cap.sequences is not None and cap.num_frames == 2 and cap.plates is not None
    assert cap.silhouette.method == "background"
    ds = Dataset(import_dataset(src, "opencv", tmp_path / "ds"))
    assert ds.num_frames == 2 and ds.manifest["fps"] == 2.5  # the video's rate
    for f in range(2):
        for c in range(3):
            made = ds.masks(f)[c]
            # PNG frames: exact. The MJPEG video (4 Mbit/s): measured exact too, a bright
            # sphere on a dark backdrop; 0.95 leaves a few edge pixels to other encoders.
            # The mask of the other frame scores 0.51.
            assert iou(made, truth[f, c]) >= (0.95 if c == 0 else 1.0), (f, c)
    assert iou(truth[0, 0], truth[1, 0]) < 0.6


def test_opencv_one_folder_per_frame(tmp_path):
    cams = ring_cameras(3)
    src = tmp_path / "cv"
    for i, cam in enumerate(cams):
        write_xml(src / f"view{i}.yml", cam)
    truth = frames_layout(src, cams, masks_dir=True)
    cap = read_opencv(src)
    assert cap.num_frames == 2 and cap.frame_masks[1][2] == src / "masks" / "000001" / "view2.png"
    ds = Dataset(import_dataset(src, "opencv", tmp_path / "ds"))
    assert ds.num_frames == 2
    for f in range(2):
        assert np.array_equal(ds.masks(f), truth[f])
    # a frame folder without one of the cameras
    (src / "frames" / "000001" / "view1.png").unlink()
    with pytest.raises(ValueError, match=r"frames/000001: no image for camera 'view1'"):
        read_opencv(src)
    # a camera's masks missing in one frame
    shutil.copy(src / "frames" / "000000" / "view1.png", src / "frames" / "000001" / "view1.png")
    (src / "masks" / "000001" / "view0.png").unlink()
    with pytest.raises(
        ValueError, match=r"masks/000001: 2 masks for 3 images; no mask for 'view0'"
    ):
        read_opencv(src)


# ---------------------------------------------------------------- bad input
def per_camera_folders(root, cams):
    for i, cam in enumerate(cams):
        write_xml(root / f"cam_{i:02d}" / "calibration.xml", cam)
        write_png(root / f"cam_{i:02d}" / "frames" / "0000.png", sphere_image(cam, i))
        write_png(root / f"cam_{i:02d}" / "background.png", np.zeros((H, W, 3), np.uint8))


def test_a_camera_folder_without_calibration_is_named(tmp_path):
    per_camera_folders(tmp_path / "rig", ring_cameras(3))
    assert read_opencv(tmp_path / "rig").names == ("cam_00", "cam_01", "cam_02")
    (tmp_path / "rig" / "cam_01" / "calibration.xml").unlink()
    with pytest.raises(ValueError, match=r"rig/cam_01: camera footage but no calibration file"):
        import_dataset(tmp_path / "rig", "opencv", tmp_path / "ds")
    for i in (0, 2):
        (tmp_path / "rig" / f"cam_{i:02d}" / "calibration.xml").unlink()
    with pytest.raises(ValueError, match=r"rig/cam_00: camera footage but no calibration file"):
        import_dataset(tmp_path / "rig", "opencv", tmp_path / "ds")
    assert no_dataset_left(tmp_path / "ds")


def test_a_flat_camera_without_footage_is_named(tmp_path):
    src = tmp_path / "cv"
    cams = ring_cameras(2)
    for i, cam in enumerate(cams):
        write_xml(src / f"cam{i}.xml", cam)
    write_png(src / "cam0" / "0000.png", sphere_image(cams[0], 0))
    with pytest.raises(ValueError, match=r"cv: no footage for camera 'cam1' \(expected cam1\.mp4"):
        read_opencv(src)


def test_a_mask_covering_the_whole_image_warns_naming_the_camera(tmp_path, capsys):
    flat = make_pmatrix_flat(tmp_path / "flat", ring_cameras(3))
    write_png(flat / "view1_mask.png", np.full((H, W), 255, np.uint8))
    argv = ["import", str(flat), "--format", "pmatrix", "--out", str(tmp_path / "ds")]
    with pytest.warns(SilhouetteWarning) as caught:
        assert main(argv) == 0
    (w,) = [w for w in caught if "view1" in str(w.message)]
    line = warnings.formatwarning(w.message, w.category, w.filename, w.lineno)
    assert line == (
        "hullsplat: warning: camera 'view1': its silhouette covers up to 100.0% of the image "
        "(inverted? wrong key colour?)\n"
    )
    capsys.readouterr()
    rc = main([*argv[:-1], str(tmp_path / "strict" / "ds"), "--strict"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1
    assert err.startswith("hullsplat: error: camera 'view1': its silhouette covers up to 100.0%")
    assert err.rstrip().endswith("(--strict)")
    assert not (tmp_path / "strict").exists()
    assert (tmp_path / "ds" / MANIFEST).is_file()  # the warned import was written


def test_opencv_calib_folder_beside_images_is_no_camera_folder(tmp_path):
    # calib/ holds calibration files, but is the flat layout's, not one camera's folder
    cams = ring_cameras(2)
    for i, cam in enumerate(cams):
        write_xml(tmp_path / "cv" / "calib" / f"cam{i}.xml", cam)
        write_png(tmp_path / "cv" / "images" / f"cam{i}.png", sphere_image(cam, i))
    cap = read_opencv(tmp_path / "cv")
    assert cap.names == ("cam0", "cam1") and cap.num_frames == 1
    assert_cameras_close(list(cap.cameras), cams, tol=1e-12)
