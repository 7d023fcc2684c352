"""nerfstudio transforms.json: round trips, the half-pixel shift, missing fields."""

import copy
import json

import numpy as np
import pytest
from hullsplat.hull.camera import Camera
from hullsplat.hull.dataset import image_path, mask_path
from hullsplat.hull.transforms import camera_to_entry, read_transforms, transforms_dict


def random_cameras(n=10, seed=0):
    rng = np.random.default_rng(seed)
    cams = []
    for _ in range(n):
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
                eye / np.linalg.norm(eye) * rng.uniform(2, 6),
                rng.normal(size=3) * 0.1,
                rng.normal(size=3),
                width=640,
                height=480,
                K=K,
            )  # fmt: skip
        )
    return cams


def write(tmp_path, body):
    path = tmp_path / "transforms.json"
    path.write_text(json.dumps(body))
    return path


def test_round_trip_through_json_to_1e9(tmp_path):
    cams = random_cameras()
    body = transforms_dict(cams, 2, image_path, mask_path)
    back = read_transforms(write(tmp_path, body))
    assert len(back.cameras) == len(cams) and len(back.entries) == 2 * len(cams)
    for a, b in zip(back.cameras, cams, strict=True):
        np.testing.assert_allclose(a.K, b.K, atol=1e-9)
        np.testing.assert_allclose(a.R, b.R, atol=1e-9)
        np.testing.assert_allclose(a.t, b.t, atol=1e-9)
        assert (a.width, a.height) == (b.width, b.height)
    e = back.entries[len(cams) + 3]
    assert e == {
        "file_path": image_path(1, 3),
        "mask_path": mask_path(1, 3),
        "camera_index": 3,
        "frame_index": 1,
    }


def test_principal_point_moves_half_a_pixel_and_pose_is_opengl():
    cam = Camera.look_at([0, 0, 5], [0, 0, 0], width=640, height=480, fov_y_deg=50)
    assert (cam.cx, cam.cy) == (319.5, 239.5)  # hullsplat: pixel centres at integers
    entry = camera_to_entry(cam)
    assert (entry["cx"], entry["cy"]) == (320.0, 240.0)  # nerfstudio: the image's middle
    assert entry["fl_x"] == cam.fx and (entry["w"], entry["h"]) == (640, 480)
    c2w = np.array(entry["transform_matrix"])
    np.testing.assert_allclose(c2w[:3, 3], [0, 0, 5], atol=1e-12)
    np.testing.assert_allclose(c2w[:3, 2], [0, 0, 1], atol=1e-12)  # OpenGL looks down -z
    np.testing.assert_allclose(c2w[:3, 1], [0, 1, 0], atol=1e-12)  # and +y is up


def test_shared_intrinsics_at_the_top_level(tmp_path):
    cams = random_cameras(3)
    body = transforms_dict(cams, 1, image_path, mask_path)
    first = body["frames"][0]
    shared = {k: first[k] for k in ("fl_x", "fl_y", "cx", "cy", "w", "h")}
    body = {**shared, "frames": [{**f, **shared} for f in body["frames"]]}
    for f in body["frames"]:
        for k in shared:
            del f[k]
    back = read_transforms(write(tmp_path, body))
    np.testing.assert_allclose(back.cameras[2].K, cams[0].K, atol=1e-12)
    np.testing.assert_allclose(back.cameras[2].R, cams[2].R, atol=1e-12)


@pytest.mark.parametrize("field", ["fl_x", "cy", "w", "transform_matrix"])
def test_a_missing_field_is_named_with_its_entry(tmp_path, field):
    body = transforms_dict(random_cameras(3), 1, image_path, mask_path)
    body = copy.deepcopy(body)
    del body["frames"][1][field]
    path = write(tmp_path, body)
    with pytest.raises(
        ValueError, match=rf"transforms\.json: frames\[1\]: missing field\(s\) {field}$"
    ):
        read_transforms(path)


def test_other_malformed_files(tmp_path):
    body = transforms_dict(random_cameras(2), 1, image_path, mask_path)
    del body["frames"][0]["file_path"]
    with pytest.raises(ValueError, match=r"frames\[0\]: missing field file_path"):
        read_transforms(write(tmp_path, body))
    with pytest.raises(ValueError, match="expected an object with a non-empty 'frames' list"):
        read_transforms(write(tmp_path, {"frames": []}))
    (tmp_path / "transforms.json").write_text("{")
    with pytest.raises(ValueError, match=r"transforms\.json: not valid JSON"):
        read_transforms(tmp_path / "transforms.json")
    with pytest.raises(ValueError, match="file not found"):
        read_transforms(tmp_path / "absent.json")
    body = transforms_dict(random_cameras(2), 1, image_path, mask_path)
    body["frames"][1]["camera_index"] = 5
    with pytest.raises(ValueError, match=r"camera_index values must be 0..N-1, got \[0, 5\]"):
        read_transforms(write(tmp_path, body))
    body = transforms_dict(random_cameras(2), 1, image_path, mask_path)
    body["frames"][0]["transform_matrix"] = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]
    body["frames"][0]["transform_matrix"][0][0] = float("nan")
    with pytest.raises(ValueError, match=r"frames\[0\]: c2w: expected finite values"):
        read_transforms(write(tmp_path, body))


def test_skew_is_refused_on_write():
    cam = random_cameras(1)[0]
    K = cam.K.copy()
    K[0, 1] = 0.5
    with pytest.raises(ValueError, match="nerfstudio has no skew"):
        camera_to_entry(Camera(K, cam.R, cam.t, cam.width, cam.height))
