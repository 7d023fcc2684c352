"""tools/viewpoint.py: the virtual camera chosen from the capture rig (by name, between two
cameras, from a JSON file, or by default the camera nearest the rig's mean axis, reframed).

The data set is the tiny Dynamic-3D-Gaussians layout of tests/hull/d3dgs_layout.py,
imported: five cameras with masks on a symmetric arc (ids 1, 2, 5, 7, 8 at -50 ... 50
degrees), a sphere moving along +x over three frames.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from hullsplat.hull import _reference as ref
from hullsplat.hull.camera import Camera
from hullsplat.hull.dataset import MANIFEST, Dataset
from hullsplat.hull.importers import import_dataset
from hullsplat.tools.viewpoint import (
    DEFAULT_SIZE,
    FILL,
    between,
    camera_names,
    default_view,
    framed,
    resolve_view,
    rig_view,
)

from tests.hull import d3dgs_layout as d3

NAMES = ["cam_01", "cam_02", "cam_05", "cam_07", "cam_08"]


@pytest.fixture(scope="module")
def ds(tmp_path_factory) -> Dataset:
    root = tmp_path_factory.mktemp("viewpoint")
    layout = d3.build(root / "capture")
    return Dataset(import_dataset(layout.root, "d3dgs", root / "ds"))


def _same_camera(a: Camera, b: Camera, tol=1e-12):
    # 1e-12: float rounding of a rotation product and a centre (measured ~1e-16)
    np.testing.assert_allclose(a.R, b.R, atol=tol)
    np.testing.assert_allclose(a.center, b.center, atol=tol)
    np.testing.assert_allclose(a.K, b.K, atol=tol)
    assert (a.width, a.height) == (b.width, b.height)


def _angle_deg(Ra, Rb) -> float:
    return float(np.degrees(np.linalg.norm(cv2.Rodrigues(Rb @ Ra.T)[0])))


# ------------------------------------------------------------------------------ rig_view
def test_camera_names_are_the_importers(ds):
    assert camera_names(ds) == NAMES


def test_rig_view_picks_the_camera_on_the_mean_axis(ds):
    index, cam = rig_view(ds)
    # the arc is symmetric about camera id 5 (the third): it looks along the mean axis
    assert index == 2 and cam == ds.cameras[2]
    axes = np.array([c.R[2] for c in ds.cameras])
    mean = axes.mean(axis=0) / np.linalg.norm(axes.mean(axis=0))
    angles = np.degrees(np.arccos(axes @ mean))
    assert angles[2] < 10.0 and np.sort(angles)[1] > 20.0  # a clear winner


def test_rig_view_of_an_asymmetric_rig():
    # three cameras at 0, 60 and 80 degrees: the mean axis is near 47 degrees, nearest 60
    cams = []
    for az in (0.0, 60.0, 80.0):
        a = np.radians(az)
        eye = [3 * np.sin(a), 0.0, 3 * np.cos(a)]
        cams.append(Camera.look_at(eye, [0, 0, 0], width=32, height=24, fov_y_deg=40))

    class Rig:  # rig_view only reads the cameras
        cameras = cams

    index, cam = rig_view(Rig())
    assert index == 1 and cam is cams[1]


# ------------------------------------------------------------------------------- framed
def _project_pixels(src: Camera, dst: Camera, uv: np.ndarray, depth=3.0) -> np.ndarray:
    """Pixels ``uv`` of ``src`` seen by ``dst`` (points on their rays at ``depth``)."""
    o, d = src.pixel_rays(np.asarray(uv, np.float64))
    pts = o + d * (depth / (d @ src.R[2]))[:, None]
    out, _, valid = dst.project(pts)
    assert valid.all()
    return out


@pytest.mark.parametrize(
    "box, size",
    [
        ((10.0, 12.0, 29.0, 31.0), DEFAULT_SIZE),  # square box, square view
        ((5.0, 20.0, 60.0, 27.0), (640, 360)),  # wide box, wide view: the width limits
        ((30.0, 2.0, 37.0, 45.0), (640, 360)),  # tall box in a wide view: the height limits
        ((0.0, 0.0, 63.0, 47.0), (200, 300)),  # the whole image
    ],
)
def test_framed_centres_the_box_and_fills_the_longer_side(ds, box, size):
    cam = ds.cameras[0]
    new = framed(cam, box, size)
    W, H = size
    assert (new.width, new.height) == (W, H)
    np.testing.assert_array_equal(new.R, cam.R)  # the pose is kept
    np.testing.assert_array_equal(new.t, cam.t)
    x0, y0, x1, y1 = box
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    uv = _project_pixels(cam, new, corners)
    centre = uv.mean(axis=0)
    # 1e-9 px: float rounding through a ray and a projection
    np.testing.assert_allclose(centre, [(W - 1) / 2, (H - 1) / 2], atol=1e-9)
    # the box spans (x1 - x0 + 1) pixels: its corner pixels' centres and half a pixel each
    # side, at the new camera's scale
    s = new.fx / cam.fx
    assert new.fy / cam.fy == pytest.approx(s, rel=1e-12)
    span = np.array([np.ptp(uv[:, 0]) + s, np.ptp(uv[:, 1]) + s]) / [W, H]
    assert span.max() == pytest.approx(FILL, rel=1e-9)
    assert span.min() <= FILL + 1e-9
    # the box lies inside the view
    assert np.all(uv >= 0) and np.all(uv <= [W - 1, H - 1])


# ------------------------------------------------------------------------------ between
def test_between_ends_are_the_cameras(ds):
    a, b = ds.cameras[1], ds.cameras[3]
    _same_camera(between(a, b, 0.0), a)
    _same_camera(between(a, b, 1.0), b)


def test_between_midway(ds):
    a, b = ds.cameras[0], ds.cameras[4]
    m = between(a, b, 0.5)
    # 1e-12 m: float rounding
    np.testing.assert_allclose(m.center, 0.5 * (a.center + b.center), atol=1e-12)
    total = _angle_deg(a.R, b.R)
    assert total > 60.0  # the arc's ends: 100 degrees apart in azimuth
    # on the shortest arc, half way: 1e-9 degrees of float rounding
    assert _angle_deg(a.R, m.R) == pytest.approx(total / 2, abs=1e-9)
    assert _angle_deg(m.R, b.R) == pytest.approx(total / 2, abs=1e-9)
    np.testing.assert_allclose(m.K, 0.5 * (a.K + b.K), atol=1e-12)
    assert (m.width, m.height) == (a.width, a.height)


def test_between_a_quarter_of_the_way(ds):
    a, b = ds.cameras[1], ds.cameras[2]
    q = between(a, b, 0.25)
    np.testing.assert_allclose(q.center, 0.75 * a.center + 0.25 * b.center, atol=1e-12)
    assert _angle_deg(a.R, q.R) == pytest.approx(0.25 * _angle_deg(a.R, b.R), abs=1e-9)


# -------------------------------------------------------------------------- resolve_view
def test_resolve_a_name(ds):
    for i in (2, 3, 4):  # names that are not also file positions (cam_00 .. cam_04)
        cam, line = resolve_view(ds, NAMES[i])
        assert cam == ds.cameras[i]
        assert line == f"virtual camera: capture camera {NAMES[i]}"


def test_resolve_a_name_that_is_also_a_file_position(ds):
    cam, _ = resolve_view(ds, "cam_02")
    assert cam == ds.cameras[NAMES.index("cam_02")]


@pytest.mark.parametrize("spec", ["cam_99", "left", "between:cam_01,cam_99:0.5"])
def test_resolve_an_unknown_name_lists_the_cameras(ds, spec):
    bad = spec.split(",")[-1].split(":")[0]
    with pytest.raises(ValueError) as info:
        resolve_view(ds, spec)
    msg = str(info.value)
    assert msg.startswith(f"--virtual-camera: no capture camera named {bad!r}")
    assert "cameras: cam_01, cam_02, cam_05, cam_07, cam_08" in msg
    assert "\n" not in msg


def test_resolve_names_the_option_it_is_given(ds):
    with pytest.raises(ValueError, match=r"^--view: no capture camera named 'nope'"):
        resolve_view(ds, "nope", option="--view")


def test_resolve_between(ds):
    cam, line = resolve_view(ds, "between:cam_07,cam_08:0.25")
    _same_camera(cam, between(ds.cameras[3], ds.cameras[4], 0.25))
    assert line == "virtual camera: 0.25 of the way from cam_07 to cam_08"
    ends, _ = resolve_view(ds, "between:cam_07,cam_08:1")
    _same_camera(ends, ds.cameras[4])


@pytest.mark.parametrize(
    "spec",
    [
        "between:",
        "between:cam_01",
        "between:cam_01,cam_08",
        "between:cam_01:0.5",
        "between:cam_01,cam_08:",
        "between:cam_01,cam_08:half",
        "between:cam_01,cam_08:1.5",
        "between:cam_01,cam_08:-0.1",
        "between:cam_01,cam_08:nan",
        "between:,cam_08:0.5",
        "between:cam_01,:0.5",
    ],
)
def test_resolve_malformed_between(ds, spec):
    with pytest.raises(ValueError) as info:
        resolve_view(ds, spec)
    msg = str(info.value)
    assert msg == (f"--virtual-camera: expected between:CAM_A,CAM_B:W with W in 0..1, got {spec!r}")


def test_resolve_a_json_file(ds, tmp_path):
    want = Camera.look_at([1.0, 0.5, 3.0], [0, 0, 0], width=80, height=60, fov_y_deg=35)
    path = tmp_path / "view.json"
    path.write_text(json.dumps(want.to_dict()))
    cam, line = resolve_view(ds, str(path))
    _same_camera(cam, want)
    assert line == f"virtual camera: {path}"
    # a data set's manifest: its virtual_camera
    manifest = tmp_path / "other.json"
    manifest.write_text(json.dumps({"num_frames": 1, "virtual_camera": want.to_dict()}))
    _same_camera(resolve_view(ds, str(manifest))[0], want)


def test_resolve_a_missing_or_bad_json_file(ds, tmp_path):
    with pytest.raises(ValueError, match=r"^--virtual-camera: .*nothere\.json: file not found"):
        resolve_view(ds, str(tmp_path / "nothere.json"))
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match=r"^--virtual-camera: .*bad\.json: not valid JSON"):
        resolve_view(ds, str(bad))
    bad.write_text(json.dumps({"K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}))
    with pytest.raises(ValueError, match=r"bad\.json: missing field\(s\) R, t, width, height"):
        resolve_view(ds, str(bad))


# -------------------------------------------------------------------------- default view
def test_default_view_frames_the_silhouettes_of_the_rig_view(ds):
    cam, line = resolve_view(ds, None)  # the data set has no virtual camera of its own
    assert ds.virtual_camera is None
    assert line.startswith("virtual camera: cam_05 (nearest the rig's mean viewing direction)")
    assert f"{FILL:.0%}" in line
    # the union of camera id 5's silhouette boxes over the frames, framed
    index = NAMES.index("cam_05")
    ys, xs = np.nonzero(np.any([ds.masks(f)[index] for f in range(ds.num_frames)], axis=0))
    want = framed(ds.cameras[index], (xs.min(), ys.min(), xs.max(), ys.max()))
    _same_camera(cam, want)
    assert default_view(ds)[0] == cam
    # seen from it, the sphere's outline over the frames fills FILL of the view, centred.
    # Tolerance: the boxes come from whole pixels of a 64x48 image, so each side may be off
    # by up to one source pixel, s = fx_new / fx_old = 13.7 view pixels (measured: the span
    # 0.4 px and the centre 5 px off)
    s = cam.fx / ds.cameras[index].fx
    union = np.zeros(cam.shape, bool)
    for t in range(ds.num_frames):
        hit = ref.ellipsoid_hits(cam, [d3.sphere_centre(t)], [[d3.SPHERE_R] * 3])
        union |= np.isfinite(hit)
    ys, xs = np.nonzero(union)
    W, H = DEFAULT_SIZE
    span = max(np.ptp(xs) + 1, np.ptp(ys) + 1)
    assert abs(span - FILL * max(W, H)) <= 2 * s
    assert abs(0.5 * (xs.min() + xs.max()) - (W - 1) / 2) <= s
    assert abs(0.5 * (ys.min() + ys.max()) - (H - 1) / 2) <= s


def test_a_data_set_with_its_own_virtual_camera_keeps_it(ds, tmp_path):
    import shutil

    copy = tmp_path / "own"
    shutil.copytree(ds.root, copy)
    manifest = json.loads((copy / MANIFEST).read_text())
    own = Camera.look_at([0.0, 1.0, 3.0], [0, 0, 0], width=96, height=64, fov_y_deg=40)
    manifest["virtual_camera"] = own.to_dict()
    (copy / MANIFEST).write_text(json.dumps(manifest))
    with_own = Dataset(copy)
    assert with_own.virtual_camera == own
    assert resolve_view(with_own, None) == (None, None)
    # a named camera still wins over it
    assert resolve_view(with_own, "cam_08")[0] == with_own.cameras[4]
