"""A synthetic capture written the way real rigs store it: calibrations, videos, plates, truth."""

import json
from fractions import Fraction

import av
import cv2
import numpy as np
import pytest
from hullsplat.datasets_synth.generate import generate_frame
from hullsplat.datasets_synth.recipe import load_recipe
from hullsplat.datasets_synth.rigformat import (
    MASKS_FILE,
    SHADOW_DARKEN,
    TRUTH_FILE,
    UP_ROTATIONS,
    load_rig_truth,
    prepare_rig,
    render_plate_frame,
    render_rig_frame,
    rig_transform,
    write_rig_capture,
)
from hullsplat.hull.dataset import DatasetError, mask_path, read_png, sha256_file
from scipy import ndimage

BORDER = 8  # pixels left out at every image edge ("the interior")


def _psnr(a, b, where=None) -> float:
    d = a.astype(np.float64) - b.astype(np.float64)
    if where is not None:
        d = d[where]
    return float(10 * np.log10(255.0**2 / np.mean(d**2)))


def _interior(h, w):
    inner = np.zeros((h, w), bool)
    inner[BORDER:-BORDER, BORDER:-BORDER] = True
    return inner


def _decode(path):
    """Frames (N, H, W, 3) uint8 RGB and the stream's (average_rate, frames, codec name)."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(stream)]
        return np.stack(frames), (stream.average_rate, stream.frames, stream.codec_context.name)


def _read_calibration(path, style):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened()
    try:
        if style == "snake":
            K = fs.getNode("camera_matrix").mat()
            D = fs.getNode("distortion_coefficients").mat()
            R = cv2.Rodrigues(fs.getNode("rvec").mat())[0]
            t = fs.getNode("tvec").mat()
            size = (fs.getNode("image_width").real(), fs.getNode("image_height").real())
        else:
            K = fs.getNode("CameraMatrix").mat()
            D = fs.getNode("DistortionCoeffs").mat()
            R = fs.getNode("Rotation").mat()
            t = fs.getNode("Translation").mat()
            size = (fs.getNode("ImageWidth").real(), fs.getNode("ImageHeight").real())
    finally:
        fs.release()
    return K, D, R, t, size


@pytest.fixture(scope="module")
def tiny():
    return load_recipe("tiny")


@pytest.fixture(scope="module")
def snake(tiny, tmp_path_factory):
    """The defaults: MJPEG AVI, snake_case nodes, millimetres, -Z up."""
    root = tmp_path_factory.mktemp("rig") / "snake"
    return write_rig_capture(tiny, root)


@pytest.fixture(scope="module")
def camel(tiny, tmp_path_factory):
    """H.264 MP4, CamelCase nodes (3x3 rotation), centimetres, +X up, another seed."""
    root = tmp_path_factory.mktemp("rig") / "camel"
    return write_rig_capture(
        tiny, root, container="mp4", node_style="camel", units="cm", up="+x", seed=11
    )


@pytest.fixture(scope="module")
def reference(tiny):
    """The frames of ``snake`` rendered again, not written (the writer's defaults)."""
    rig = prepare_rig(tiny)
    return rig, [render_rig_frame(rig, f) for f in range(tiny.num_frames)]


@pytest.fixture(scope="module")
def reference_camel(tiny):
    """The frames of ``camel`` rendered again (seed 11)."""
    rig = prepare_rig(tiny, seed=11)
    return rig, [render_rig_frame(rig, f) for f in range(tiny.num_frames)]


# ---------------------------------------------------------------- layout and truth
def test_layout_is_as_documented_and_hashed(snake, tiny):
    root = snake.root
    on_disk = {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()}
    names = [f"cam_{c:02d}" for c in range(tiny.rig.num_cameras)]
    expected = {TRUTH_FILE, MASKS_FILE}
    for n in names:
        expected |= {f"{n}/calibration.xml", f"{n}/video.avi", f"{n}/background.avi"}
    assert on_disk == expected
    assert list(snake.names) == names
    doc = json.loads((root / TRUTH_FILE).read_text())
    assert set(doc["files"]) == expected - {TRUTH_FILE}
    for rel, digest in doc["files"].items():
        assert sha256_file(root / rel) == digest, rel
    assert not list(root.parent.glob(".*tmp*")), "temporary folder left behind"
    assert str(root) not in (root / TRUTH_FILE).read_text()  # no absolute paths


def test_truth_loads_back_equal(snake, camel):
    for truth in (snake, camel):
        back = load_rig_truth(truth.root)
        assert back.names == truth.names
        assert all(a == b for a, b in zip(back.cameras, truth.cameras, strict=True))
        assert np.array_equal(back.masks, truth.masks) and back.masks.dtype == bool
        np.testing.assert_array_equal(back.world_to_hullsplat, truth.world_to_hullsplat)
        np.testing.assert_array_equal(back.distortion, truth.distortion)
        np.testing.assert_array_equal(back.rotation, truth.rotation)
        assert (back.scale, back.units, back.up, back.fps) == (
            truth.scale,
            truth.units,
            truth.up,
            truth.fps,
        )
        assert (back.num_frames, back.plate_frames, back.container, back.node_style) == (
            truth.num_frames,
            truth.plate_frames,
            truth.container,
            truth.node_style,
        )


def test_masks_are_the_generators_silhouettes(snake, tiny, tmp_path):
    # the truth masks are the same rasterisation as a hullsplat data set's masks
    assert snake.masks.shape == (3, 4, 128, 128)
    generate_frame(tiny, 1, tmp_path)
    for c in range(4):
        written = read_png(tmp_path / mask_path(1, c), grey=True) > 127
        assert np.array_equal(written, snake.masks[1, c])
    assert snake.masks.any(axis=(2, 3)).all()
    assert not np.array_equal(snake.masks[0], snake.masks[2])  # it moves


def test_load_rig_truth_names_the_missing_file(tmp_path):
    with pytest.raises(DatasetError, match=r"truth\.json: not found"):
        load_rig_truth(tmp_path)


# ---------------------------------------------------------------- calibration
@pytest.mark.parametrize("which", ["snake", "camel"])
def test_calibration_converts_back_to_the_true_cameras(which, request):
    truth = request.getfixturevalue(which)
    M = truth.world_to_hullsplat
    A, b = M[:3, :3], M[:3, 3]
    scale = float(np.cbrt(np.linalg.det(A)))
    Q = A / scale  # written axes -> hullsplat axes
    np.testing.assert_allclose(Q @ Q.T, np.eye(3), atol=1e-12)
    rng = np.random.default_rng(0)
    points_h = rng.uniform(-1.0, 1.0, (50, 3)) + [0.0, 0.9, 0.0]  # around the figure
    points_w = (points_h - b) @ np.linalg.inv(A).T
    for c, cam in enumerate(truth.cameras):
        K, D, R_w, t_w, size = _read_calibration(truth.calibration_path(c), truth.node_style)
        assert size == (cam.width, cam.height)
        assert D.shape == (1, 5)
        np.testing.assert_array_equal(D.ravel(), truth.distortion[c])
        # x_h = A x_w + b, x_cam [units] = R_w x_w + t_w  =>  in metres: R = R_w Q^T ...
        R = R_w @ Q.T
        t = scale * t_w.ravel() - R @ b
        # FileStorage keeps 17 significant digits; a Rodrigues round trip costs ~1e-15
        np.testing.assert_allclose(K, cam.K, rtol=0, atol=1e-12)
        np.testing.assert_allclose(R, cam.R, rtol=0, atol=1e-12)
        np.testing.assert_allclose(t, cam.t, rtol=0, atol=1e-12)  # metres
        # and the written camera sees the written world's points where hullsplat's sees them
        uv_w, _ = cv2.projectPoints(points_w, cv2.Rodrigues(R_w)[0], t_w, K, None)
        uv_h, _, _ = cam.project(points_h)
        np.testing.assert_allclose(uv_w.reshape(-1, 2), uv_h, atol=1e-7)  # pixels


def test_distortion_is_plausible_and_differs_per_camera(snake, camel):
    for truth in (snake, camel):
        d = truth.distortion
        assert d.shape == (4, 5)
        assert len({tuple(row) for row in d}) == 4
        assert (d[:, 0] < 0).all() and (np.abs(d[:, 0]) < 0.5).all()  # mild barrel
        assert (np.abs(d[:, 2:4]) < 0.01).all()  # tangential: small
        for cam, k in zip(truth.cameras, d, strict=True):
            # the image corner moves in by 3-8 % of its radius (tangential terms: +-0.3 %):
            # a plausible, visible lens
            corner = np.array([[-0.5 - cam.cx, -0.5 - cam.cy]]) / [cam.fx, cam.fy]
            ray = np.array([[corner[0, 0], corner[0, 1], 1.0]])
            uv, _ = cv2.projectPoints(ray, np.zeros(3), np.zeros(3), np.asarray(cam.K), k)
            r_u = np.hypot(-0.5 - cam.cx, -0.5 - cam.cy)
            r_d = np.hypot(*(uv.ravel() - [cam.cx, cam.cy]))
            assert 0.025 < 1 - r_d / r_u < 0.085
    assert not np.allclose(snake.distortion, camel.distortion)  # seeded: seed 11 differs


@pytest.mark.parametrize("up", sorted(UP_ROTATIONS))
@pytest.mark.parametrize("units,per_metre", [("m", 1.0), ("cm", 100.0), ("mm", 1000.0)])
def test_rig_transform_round_trip(units, per_metre, up):
    M = rig_transform(units, up)
    A = M[:3, :3]
    np.testing.assert_allclose(np.linalg.det(A), per_metre**-3, rtol=1e-12)
    axis = {"x": 0, "y": 1, "z": 2}[up[1]]
    expected_up = np.zeros(3)
    expected_up[axis] = per_metre * (1.0 if up[0] == "+" else -1.0)
    # one metre up in hullsplat is `per_metre` units along the named axis, and back
    written = np.linalg.solve(A, [0.0, 1.0, 0.0])
    np.testing.assert_allclose(written, expected_up, atol=1e-12)
    x = np.array([0.3, -1.2, 2.5])
    np.testing.assert_allclose(A @ np.linalg.solve(A, x), x, atol=1e-12)


def test_mm_minus_z_is_the_documented_rotation(snake):
    M = rig_transform("mm", "-z")
    # written (x, y, z) mm -> hullsplat (x, -z, y) / 1000 metres: -90 degrees about X
    np.testing.assert_allclose(M @ [100.0, 200.0, -1000.0, 1.0], [0.1, 1.0, 0.2, 1.0])
    np.testing.assert_array_equal(snake.world_to_hullsplat, M)
    assert snake.scale == pytest.approx(1e-3) and (snake.units, snake.up) == ("mm", "-z")
    np.testing.assert_array_equal(snake.rotation, UP_ROTATIONS["-z"].T)
    # the rig stands on the floor: in the file the cameras' height is along -Z, in mm
    for c, cam in enumerate(snake.cameras):
        _, _, R_w, t_w, _ = _read_calibration(snake.calibration_path(c), "snake")
        centre_w = (-R_w.T @ t_w).ravel()
        assert centre_w[2] == pytest.approx(-1000.0 * cam.center[1], abs=1e-6)
        assert centre_w[1] == pytest.approx(1000.0 * cam.center[2], abs=1e-6)


# ---------------------------------------------------------------- videos
@pytest.mark.parametrize("which,codec", [("snake", "mjpeg"), ("camel", "h264")])
def test_videos_decode_to_the_right_frames_size_and_rate(which, codec, tiny, request):
    truth = request.getfixturevalue(which)
    for c in range(4):
        frames, (rate, count, name) = _decode(truth.video_path(c))
        assert frames.shape == (tiny.num_frames, 128, 128, 3)
        assert name == codec and rate == Fraction(4) and truth.fps == Fraction(4)
        plates, (prate, _, _) = _decode(truth.background_path(c))
        assert plates.shape == (5, 128, 128, 3) and prate == Fraction(4)
    assert truth.video_path(0).suffix == "." + truth.container


def test_fractional_frame_rate_is_kept_exactly(tmp_path):
    recipe = load_recipe("tiny", {"fps": 30000 / 1001, "num_frames": 2})
    for container in ("avi", "mp4"):
        truth = write_rig_capture(
            recipe, tmp_path / container, container=container, frames=1, plate_frames=1
        )
        assert truth.fps == Fraction(30000, 1001)
        assert load_rig_truth(truth.root).fps == Fraction(30000, 1001)
        frames, (rate, _, _) = _decode(truth.video_path(0))
        assert rate == Fraction(30000, 1001) and len(frames) == 1
        assert truth.masks.shape[0] == 1


@pytest.mark.parametrize("which", ["snake", "camel"])
def test_undistorting_a_written_frame_gives_back_the_pinhole_render(which, request):
    """cv2.undistort with the written coefficients recovers the pinhole render.

    Measured on tiny, every camera and frame, PSNR on the interior (8 px border left out):
    undistorted 29.9-32.3 dB (MJPEG), 30.6-34.4 dB (H.264). The codec alone (decoded vs
    its input) costs 31.3-33.7 dB (MJPEG q=5) and 32.2-36.2 dB (H.264 CRF 20) on these
    sharp-edged, noisy 128x128 frames; resampling twice bilinearly about 1 dB more: 29 dB
    is asserted. Without undistortion: 1.5-4.6 dB lower on the interior, and 6.0-11.6 dB
    lower on the pixels the lens moves by a pixel or more (the centre, which the lens
    hardly moves, dilutes the whole interior's difference): >= 1 and >= 4 dB asserted.
    """
    truth = request.getfixturevalue(which)
    rig, frames = request.getfixturevalue("reference" if which == "snake" else "reference_camel")
    inner = _interior(128, 128)
    v, u = np.mgrid[0:128, 0:128].astype(np.float64)
    grid = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    for c in range(4):
        decoded, _ = _decode(truth.video_path(c))
        K, D, _, _, _ = _read_calibration(truth.calibration_path(c), truth.node_style)
        und = cv2.undistortPoints(grid, K, D, P=K).reshape(128, 128, 2)
        moved = inner & (np.hypot(und[..., 0] - u, und[..., 1] - v) >= 1.0)
        assert moved.sum() > 500
        for f in range(3):
            ref = frames[f].pinhole[c]
            fixed = cv2.undistort(decoded[f], K, D)
            good = _psnr(fixed, ref, inner)
            assert good >= 29.0, (c, f, good)
            assert good >= _psnr(decoded[f], ref, inner) + 1.0, (c, f)
            assert _psnr(fixed, ref, moved) >= _psnr(decoded[f], ref, moved) + 4.0, (c, f)
            # what was written is what was rendered, less the codec's loss
            assert _psnr(decoded[f], frames[f].image[c]) >= 30.0


def test_the_lens_warp_itself_is_accurate(tiny):
    """Without noise and codec, undistortion reproduces the pinhole render to 37.8-39.2 dB
    (interior, frame 0; the backdrop alone 41.4-41.9), measured: what is left is the blur
    of resampling twice bilinearly. The geometry is right to well under a pixel: the same
    image a quarter pixel off scores 2.6-4.9 dB lower."""
    rig = prepare_rig(tiny, noise_std=0.0)
    frame = render_rig_frame(rig, 0)
    inner = _interior(128, 128)
    for c, cam in enumerate(rig.cameras):
        K, D = np.asarray(cam.K), rig.distortion[c]
        fixed = cv2.undistort(frame.image[c], K, D)
        good = _psnr(fixed, frame.pinhole[c], inner)
        assert good >= 36.0, (c, good)
        off = K + [[0, 0, 0.25], [0, 0, 0], [0, 0, 0]]
        shifted = cv2.undistort(frame.image[c], K, D, newCameraMatrix=off)
        assert _psnr(shifted, frame.pinhole[c], inner) < good - 2.0
        back = cv2.undistort(rig.backdrops[c], K, D)
        assert _psnr(back, rig.backdrops_pinhole[c], inner) >= 39.0


def test_frames_are_seeded_and_deterministic(tiny, reference):
    rig, frames = reference
    again = render_rig_frame(prepare_rig(tiny), 1)
    assert np.array_equal(again.image, frames[1].image)
    assert np.array_equal(again.pinhole, frames[1].pinhole)
    other = prepare_rig(tiny, seed=99)
    assert not np.allclose(other.distortion, rig.distortion)
    assert not np.array_equal(other.backdrops, rig.backdrops)


# ---------------------------------------------------------------- backdrop, shadow, plates
def test_backdrop_is_textured_not_black(reference):
    rig, _ = reference
    for back in rig.backdrops_pinhole:
        lum = back.astype(np.float64).mean(axis=2)
        assert lum.mean() > 40 and lum.min() >= 5
        # texture: local detail beyond the smooth gradient
        detail = lum - ndimage.gaussian_filter(lum, 6)
        assert detail[BORDER:-BORDER, BORDER:-BORDER].std() > 3.0
    assert len({float(b.mean()) for b in rig.backdrops_pinhole}) == 4  # one per camera


def test_shadow_darkens_the_backdrop_near_the_object_by_at_most_35_percent(reference):
    rig, frames = reference
    for f in (0, 2):
        for c in range(4):
            img = frames[f].pinhole[c].astype(np.float64)
            back = rig.backdrops_pinhole[c].astype(np.float64)
            # off the object (its anti-aliased rim left out: 2 px)
            off = ~ndimage.binary_dilation(frames[f].mask[c], iterations=2)
            ratio = img[off] / back[off]
            # the darkest shadow is 1 - 0.35; 8-bit rounding of both adds < 1/10 (dark levels)
            assert ratio.min() >= 1 - SHADOW_DARKEN - 0.1
            assert ratio.max() <= 1.0 + 0.1
            assert (ratio.mean(axis=1) < 0.85).sum() >= 50  # a visible shadow
            # and only near the object: 20 px covers the offset (<= 7 px) and 3 sigma (10)
            dark = ((back - img).mean(axis=2) > 2.0) & off
            near = ndimage.binary_dilation(frames[f].mask[c], iterations=20)
            assert dark.sum() >= 50 and not (dark & ~near).any()


@pytest.mark.parametrize("which", ["snake", "camel"])
def test_background_plate_has_no_object(which, request):
    """Decoded plates against the noise-free distorted backdrop: 35.2-37.4 dB (MJPEG),
    37.1-42.3 dB (H.264), measured; the noise (std 2 levels) alone allows 42 dB."""
    truth = request.getfixturevalue(which)
    rig, _ = request.getfixturevalue("reference" if which == "snake" else "reference_camel")
    for c in range(4):
        plates, _ = _decode(truth.background_path(c))
        video, _ = _decode(truth.video_path(c))
        for p in plates:
            assert _psnr(p, rig.backdrops[c]) >= 32.0
        # where the object is in the video, the plate still shows the backdrop
        obj = np.abs(video[0].astype(np.float64) - rig.backdrops[c]).max(axis=2) > 60
        assert obj.sum() > 100
        diff = np.abs(plates[0].astype(np.float64) - rig.backdrops[c]).max(axis=2)
        assert diff[obj].mean() < 8.0
        assert not np.array_equal(plates[0], plates[1])  # the noise changes per frame


def test_plate_noise_changes_per_frame_and_is_seeded(reference):
    rig, _ = reference
    a, b = render_plate_frame(rig, 0), render_plate_frame(rig, 1)
    assert not np.array_equal(a, b)
    assert np.array_equal(a, render_plate_frame(rig, 0))
    noise = a.astype(np.float64) - rig.backdrops
    assert 1.5 < noise.std() < 2.5  # noise_std = 2 levels


def test_without_distortion_or_background(tiny, tmp_path):
    truth = write_rig_capture(
        tiny, tmp_path / "plain", distortion=False, background=False, frames=2, units="m", up="y"
    )
    assert not truth.distortion.any() and truth.plate_frames == 0
    assert not truth.background_path(0).exists()
    rig = prepare_rig(tiny, distortion=False, background=False)
    frame = render_rig_frame(rig, 1)
    decoded, _ = _decode(truth.video_path(0))
    assert len(decoded) == 2
    assert _psnr(decoded[1], frame.pinhole[0]) >= 30.0  # no lens: the pinhole render itself
    assert frame.pinhole[0][~ndimage.binary_dilation(frame.mask[0], iterations=2)].max() == 0
    np.testing.assert_array_equal(truth.world_to_hullsplat, np.eye(4))
    K, D, _, _, _ = _read_calibration(truth.calibration_path(0), "snake")
    assert D.shape == (1, 5) and not D.any()


# ---------------------------------------------------------------- refusals
@pytest.mark.parametrize(
    "kwargs,name",
    [
        ({"units": "furlong"}, "units"),
        ({"up": "w"}, "up"),
        ({"up": "+q"}, "up"),
        ({"container": "mkv"}, "container"),
        ({"node_style": "kebab"}, "node_style"),
        ({"frames": 0}, "frames"),
        ({"frames": 4}, "frames"),
        ({"frames": 1.5}, "frames"),
        ({"plate_frames": 0}, "plate_frames"),
        ({"noise_std": -1.0}, "noise_std"),
        ({"noise_std": float("nan")}, "noise_std"),
        ({"seed": -3}, "seed"),
    ],
)
def test_bad_arguments_raise_naming_them(kwargs, name, tiny, tmp_path):
    out = tmp_path / "out"
    with pytest.raises(ValueError, match=rf"^{name}: expected"):
        write_rig_capture(tiny, out, **kwargs)
    assert not out.exists() and not list(tmp_path.iterdir())  # nothing written


def test_rig_transform_refuses_unknown_names():
    with pytest.raises(ValueError, match=r"^units: expected one of 'm', 'cm', 'mm', got 'ft'"):
        rig_transform("ft", "-z")
    with pytest.raises(ValueError, match=r"^up: expected one of"):
        rig_transform("mm", "down")


def test_odd_size_is_refused_for_mp4(tmp_path):
    recipe = load_recipe("tiny", {"rig.width": 127})
    with pytest.raises(ValueError, match=r"^container: 'mp4'.*127x128"):
        write_rig_capture(recipe, tmp_path / "odd", container="mp4")


def test_recipe_must_be_a_recipe(tmp_path):
    with pytest.raises(TypeError, match=r"^recipe: expected"):
        write_rig_capture("tiny", tmp_path / "x")


def test_non_empty_folder_is_refused_unless_overwrite(tiny, tmp_path):
    out = tmp_path / "cap"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(DatasetError, match=r"cap: folder is not empty"):
        write_rig_capture(tiny, out, frames=1, plate_frames=1)
    assert (out / "keep.txt").read_text() == "mine"
    truth = write_rig_capture(tiny, out, frames=1, plate_frames=1, overwrite=True)
    assert not (out / "keep.txt").exists() and (out / TRUTH_FILE).is_file()
    assert truth.num_frames == 1
