"""nerfstudio ``transforms.json``: the capture rig as nerfstudio and its tools read it.

nerfstudio measures pixels from the image corner (the top-left pixel's centre is at
(0.5, 0.5)); hullsplat's :class:`~hull.camera.Camera` puts pixel centres at integers. The
principal point therefore moves by half a pixel at this boundary and nowhere else.

Every image entry carries its own intrinsics (nerfstudio allows per-frame ``fl_x`` ...),
plus two hullsplat keys that nerfstudio ignores: ``camera_index`` and ``frame_index``.

Lens distortion is read (never written: data sets are pinhole) from nerfstudio's ``k1``,
``k2``, ``k3``, ``p1``, ``p2`` (top-level or per entry) of its perspective camera models, and
returned in OpenCV's order ``k1, k2, p1, p2[, k3]``: the same model.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .camera import Camera

_INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h")
_DISTORTION_KEYS = ("k1", "k2", "p1", "p2", "k3", "k4")
#: nerfstudio's perspective models: OpenCV's radial-tangential distortion (or none).
_PERSPECTIVE_MODELS = ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL")


@dataclass(frozen=True)
class Transforms:
    """The contents of a ``transforms.json``.

    Attributes
    ----------
    cameras : list[Camera]
        One per distinct ``camera_index`` (or per entry when the key is absent), in order.
    entries : list[dict]
        Every image entry: ``file_path``, ``mask_path`` (may be None), ``camera_index``,
        ``frame_index``.
    distortion : list[(4,) or (5,) float64 array or None]
        Per camera, OpenCV distortion coefficients ``k1, k2, p1, p2[, k3]`` of the images
        as captured (:func:`entry_distortion`), or None where they are pinhole.
    """

    cameras: list[Camera]
    entries: list[dict]
    distortion: list = field(default_factory=list)


def camera_to_entry(camera: Camera) -> dict:
    """nerfstudio fields of one camera: intrinsics, ``camera_model`` and ``transform_matrix``."""
    if abs(camera.K[0, 1]) > 1e-12:
        raise ValueError(f"camera: nerfstudio has no skew, got K[0,1]={camera.K[0, 1]}")
    return {
        "fl_x": camera.fx,
        "fl_y": camera.fy,
        "cx": camera.cx + 0.5,
        "cy": camera.cy + 0.5,
        "w": camera.width,
        "h": camera.height,
        "camera_model": "OPENCV",
        "transform_matrix": camera.to_opengl_c2w().tolist(),
    }


#: The largest camera centre distance from the origin taken, in the rig's units (metres):
#: past it float32 stages lose centimetres (float32 spacing at 1e6 is 0.06) and a value such
#: as 1e300 is a corrupt file, not a rig.
MAX_TRANSLATION = 1e6


def _number(merged: dict, key: str, where: str) -> float:
    """``merged[key]`` as a finite float; a bool, a string or NaN / Inf raise naming ``key``."""
    v = merged[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
        raise ValueError(f"{where}: {key}: expected a finite number, got {v!r}")
    return float(v)


def entry_to_camera(entry: dict, defaults: dict, where: str) -> Camera:
    """Inverse of :func:`camera_to_entry`; ``defaults`` holds the file's top-level intrinsics.

    Raises ValueError naming ``where`` and the field for a missing field, a value that is not
    a finite number (a bool is not one), a focal length <= 0, a size that is not a positive
    integer, a ``transform_matrix`` that is not a (4, 4) / (3, 4) matrix of finite numbers
    whose rotation is a rotation, or a camera centre farther than :data:`MAX_TRANSLATION`.
    """
    merged = {**{k: defaults[k] for k in _INTRINSIC_KEYS if k in defaults}, **entry}
    missing = [k for k in (*_INTRINSIC_KEYS, "transform_matrix") if k not in merged]
    if missing:
        raise ValueError(f"{where}: missing field(s) {', '.join(missing)}")
    v = {k: _number(merged, k, where) for k in _INTRINSIC_KEYS}
    for k in ("fl_x", "fl_y"):
        if v[k] <= 0:
            raise ValueError(f"{where}: {k}: expected a focal length > 0 pixels, got {merged[k]!r}")
    for k in ("w", "h"):
        if v[k] <= 0 or not v[k].is_integer():
            raise ValueError(
                f"{where}: {k}: expected an integer size > 0 pixels, got {merged[k]!r}"
            )
    K = np.array(
        [[v["fl_x"], 0.0, v["cx"] - 0.5], [0.0, v["fl_y"], v["cy"] - 0.5], [0, 0, 1.0]],
        dtype=np.float64,
    )
    try:
        c2w = np.array(merged["transform_matrix"], dtype=np.float64)
    except (ValueError, TypeError):
        raise ValueError(
            f"{where}: transform_matrix: expected a 4x4 matrix of numbers, "
            f"got {merged['transform_matrix']!r}"
        ) from None
    if c2w.shape in ((4, 4), (3, 4)) and np.abs(c2w[:3, 3]).max() > MAX_TRANSLATION:
        raise ValueError(
            f"{where}: transform_matrix: expected a camera position within {MAX_TRANSLATION:g} "
            f"of the origin, got {c2w[:3, 3].tolist()}"
        )
    try:
        return Camera.from_opengl_c2w(c2w, K, int(v["w"]), int(v["h"]))
    except (ValueError, TypeError) as e:
        raise ValueError(f"{where}: {e}") from None  # c2w: ..., R: ... (the rotation)


def entry_distortion(entry: dict, defaults: dict, where: str) -> np.ndarray | None:
    """OpenCV distortion of one entry: (4,) ``k1, k2, p1, p2`` or (5,) with ``k3``, or None.

    ``defaults`` holds the file's top-level fields (``camera_model``, ``k1`` ...), which an
    entry's own override. Raises ValueError naming ``where`` for a camera model other than
    nerfstudio's perspective ones (fisheye, equirectangular ...), a non-numeric or non-finite
    coefficient, or a nonzero ``k4`` (an r^8 radial term OpenCV's model lacks).
    """
    keys = ("camera_model", *_DISTORTION_KEYS)
    merged = {**{k: defaults[k] for k in keys if k in defaults}, **entry}
    model = merged.get("camera_model", "OPENCV")
    if model not in _PERSPECTIVE_MODELS:
        raise ValueError(
            f"{where}: camera_model {model!r} is not supported (expected one of "
            f"{', '.join(_PERSPECTIVE_MODELS)})"
        )
    values = {}
    for k in _DISTORTION_KEYS:
        v = merged.get(k, 0.0)
        if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
            raise ValueError(f"{where}: {k}: expected a finite number, got {v!r}")
        values[k] = float(v)
    if values["k4"] != 0.0:
        raise ValueError(f"{where}: k4 (a radial r^8 term) is not supported, got {values['k4']}")
    dist = np.array([values[k] for k in ("k1", "k2", "p1", "p2", "k3")])
    if not np.any(dist):
        return None
    return dist if dist[4] != 0.0 else dist[:4]


def transforms_dict(cameras: list[Camera], num_frames: int, image_path, mask_path) -> dict:
    """The ``transforms.json`` body for ``num_frames`` frames of a rig.

    ``image_path(frame, cam)`` and ``mask_path(frame, cam)`` give relative file paths.
    """
    frames = []
    for f in range(num_frames):
        for c, cam in enumerate(cameras):
            frames.append(
                {
                    **camera_to_entry(cam),
                    "file_path": image_path(f, c),
                    "mask_path": mask_path(f, c),
                    "camera_index": c,
                    "frame_index": f,
                }
            )
    return {"camera_model": "OPENCV", "frames": frames}


def read_transforms(path: str | os.PathLike) -> Transforms:
    """Read a nerfstudio ``transforms.json`` (errors name the file and the entry)."""
    path = Path(path)
    if not path.is_file():
        from hullsplat.fsio import why_not_a_file

        raise ValueError(f"{path}: {why_not_a_file(path)}")
    try:
        body = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(body, dict) or not isinstance(body.get("frames"), list) or not body["frames"]:
        raise ValueError(f"{path}: expected an object with a non-empty 'frames' list")
    cameras: dict[int, Camera] = {}
    distortion: dict[int, np.ndarray | None] = {}
    first: dict[int, int] = {}
    entries = []
    for i, entry in enumerate(body["frames"]):
        where = f"{path}: frames[{i}]"
        if not isinstance(entry, dict) or "file_path" not in entry:
            raise ValueError(f"{where}: missing field file_path")
        indices = {}
        for key, default in (("camera_index", i), ("frame_index", 0)):
            value = entry.get(key, default)
            integral = isinstance(value, int) or (isinstance(value, float) and value.is_integer())
            if isinstance(value, bool) or not integral or value < 0:
                raise ValueError(f"{where}: {key}: expected an integer >= 0, got {value!r}")
            indices[key] = int(value)
        cam_index = indices["camera_index"]
        cam = entry_to_camera(entry, body, where)
        dist = entry_distortion(entry, body, where)
        if cam_index not in cameras:
            cameras[cam_index] = cam
            distortion[cam_index] = dist
            first[cam_index] = i
        elif not _same_camera(cameras[cam_index], distortion[cam_index], cam, dist):
            raise ValueError(
                f"{where}: camera_index {cam_index} differs from its first entry "
                f"(frames[{first[cam_index]}]); one camera must not move or change its lens"
            )
        entries.append(
            {
                "file_path": entry["file_path"],
                "mask_path": entry.get("mask_path"),
                "camera_index": cam_index,
                "frame_index": indices["frame_index"],
            }
        )
    if sorted(cameras) != list(range(len(cameras))):
        raise ValueError(f"{path}: camera_index values must be 0..N-1, got {sorted(cameras)}")
    order = range(len(cameras))
    return Transforms([cameras[i] for i in order], entries, [distortion[i] for i in order])


def _same_camera(a: Camera, da, b: Camera, db) -> bool:
    """Whether two entries give one camera (to 1e-9 relative: JSON's own rounding)."""
    if (a.width, a.height) != (b.width, b.height) or (da is None) != (db is None):
        return False
    if da is not None and (da.shape != db.shape or not np.allclose(da, db, rtol=1e-9, atol=0)):
        return False
    scale = max(1.0, float(np.abs(a.t).max()))
    return (
        np.allclose(a.K, b.K, rtol=1e-9, atol=1e-9)
        and np.allclose(a.R, b.R, rtol=0, atol=1e-9)
        and np.allclose(a.t, b.t, rtol=0, atol=1e-9 * scale)
    )
