"""nerfstudio ``transforms.json``: the capture rig as nerfstudio and its tools read it.

nerfstudio measures pixels from the image corner (the top-left pixel's centre is at
(0.5, 0.5)); hullsplat's :class:`~hull.camera.Camera` puts pixel centres at integers. The
principal point therefore moves by half a pixel at this boundary and nowhere else.

Every image entry carries its own intrinsics (nerfstudio allows per-frame ``fl_x`` ...),
plus two hullsplat keys that nerfstudio ignores: ``camera_index`` and ``frame_index``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .camera import Camera

_INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h")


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
    """

    cameras: list[Camera]
    entries: list[dict]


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


def entry_to_camera(entry: dict, defaults: dict, where: str) -> Camera:
    """Inverse of :func:`camera_to_entry`; ``defaults`` holds the file's top-level intrinsics."""
    merged = {**{k: defaults[k] for k in _INTRINSIC_KEYS if k in defaults}, **entry}
    missing = [k for k in (*_INTRINSIC_KEYS, "transform_matrix") if k not in merged]
    if missing:
        raise ValueError(f"{where}: missing field(s) {', '.join(missing)}")
    K = np.array(
        [
            [merged["fl_x"], 0.0, merged["cx"] - 0.5],
            [0.0, merged["fl_y"], merged["cy"] - 0.5],
            [0, 0, 1.0],
        ],
        dtype=np.float64,
    )
    try:
        return Camera.from_opengl_c2w(
            np.array(merged["transform_matrix"], dtype=np.float64), K, merged["w"], merged["h"]
        )
    except (ValueError, TypeError) as e:
        raise ValueError(f"{where}: {e}") from None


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
        raise ValueError(f"{path}: file not found")
    try:
        body = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(body, dict) or not isinstance(body.get("frames"), list) or not body["frames"]:
        raise ValueError(f"{path}: expected an object with a non-empty 'frames' list")
    cameras: dict[int, Camera] = {}
    entries = []
    for i, entry in enumerate(body["frames"]):
        where = f"{path}: frames[{i}]"
        if not isinstance(entry, dict) or "file_path" not in entry:
            raise ValueError(f"{where}: missing field file_path")
        cam_index = int(entry.get("camera_index", i))
        cam = entry_to_camera(entry, body, where)
        if cam_index not in cameras:
            cameras[cam_index] = cam
        entries.append(
            {
                "file_path": entry["file_path"],
                "mask_path": entry.get("mask_path"),
                "camera_index": cam_index,
                "frame_index": int(entry.get("frame_index", 0)),
            }
        )
    if sorted(cameras) != list(range(len(cameras))):
        raise ValueError(f"{path}: camera_index values must be 0..N-1, got {sorted(cameras)}")
    return Transforms([cameras[i] for i in range(len(cameras))], entries)
