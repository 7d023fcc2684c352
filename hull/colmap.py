"""COLMAP text model: export a rig (``cameras.txt``, ``images.txt``, ``points3D.txt``) and read it.

COLMAP's conventions, against hullsplat's :class:`~hull.camera.Camera`:

- The world-to-camera pose is the same (``x_cam = R x + t``), written as a unit quaternion
  ``QW QX QY QZ`` (Hamilton, ``QW >= 0``) and ``TX TY TZ``.
- COLMAP puts the centre of the top-left pixel at (0.5, 0.5); hullsplat puts it at (0, 0).
  So ``cx_colmap = cx + 0.5`` and ``cy_colmap = cy + 0.5``, here and nowhere else.
- ``PINHOLE`` has no skew: a camera with skew is refused.
- Lens distortion (read by :func:`read_colmap_model`, never written): ``SIMPLE_RADIAL``
  (``f cx cy k``), ``RADIAL`` (``f cx cy k1 k2``), ``OPENCV`` (``fx fy cx cy k1 k2 p1 p2``)
  and ``FULL_OPENCV`` (``... k3 k4 k5 k6``) are OpenCV's own model (COLMAP implements it
  the same way), so their coefficients are returned in OpenCV's order ``k1, k2, p1, p2[,
  k3, k4, k5, k6]``. Fisheye and other models are refused, naming the model and the line.

Each image gets its own camera (ids 1..N, in order). ``points3D.txt`` is written empty, as
COLMAP expects for a model of known poses ("triangulate from known poses"). Numbers are
written with 17 significant digits, so a round trip is exact up to the quaternion's own
rounding (~1e-16).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .camera import Camera
from .dataset import atomic_write_bytes


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(4,) float64 unit quaternion ``(w, x, y, z)``, ``w >= 0``, of a (3, 3) rotation.

    Shepperd's method: the largest of the four candidate squares picks the stable formula.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"R: expected shape (3, 3), got {R.shape}")
    tr = np.trace(R)
    cands = [tr, R[0, 0], R[1, 1], R[2, 2]]
    k = int(np.argmax(cands))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def quaternion_to_rotation(q) -> np.ndarray:
    """(3, 3) float64 rotation of a quaternion ``(w, x, y, z)`` (normalised first)."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) == 0:
        raise ValueError(f"q: expected 4 finite numbers, not all 0, got {q.tolist()}")
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _num(x: float) -> str:
    return repr(float(x))


def export_colmap(
    cameras: Sequence[Camera], image_names: Sequence[str], folder: str | os.PathLike
) -> Path:
    """Write a COLMAP text model of a rig into ``folder`` (created if absent).

    Parameters
    ----------
    cameras : sequence of N Camera
        Pinhole cameras without skew.
    image_names : sequence of N str
        Each camera's image file name as COLMAP will look it up (relative to its image
        folder), without whitespace.
    folder : path
        Receives ``cameras.txt``, ``images.txt`` and ``points3D.txt`` (each written
        atomically; existing ones are replaced).

    Returns
    -------
    Path
        ``folder``.
    """
    cameras = list(cameras)
    names = [str(n) for n in image_names]
    if len(cameras) != len(names):
        raise ValueError(
            f"image_names: expected {len(cameras)} names to match {len(cameras)} cameras, "
            f"got {len(names)}"
        )
    if not cameras:
        raise ValueError("cameras: expected at least one camera, got none")
    for i, (cam, name) in enumerate(zip(cameras, names, strict=True)):
        if not isinstance(cam, Camera):
            raise TypeError(f"cameras[{i}]: expected a Camera, got {type(cam).__name__}")
        if abs(cam.K[0, 1]) > 1e-12:
            raise ValueError(
                f"cameras[{i}]: COLMAP's PINHOLE has no skew, got K[0,1]={cam.K[0, 1]}"
            )
        if not name or any(ch.isspace() for ch in name):
            raise ValueError(f"image_names[{i}]: expected a name without whitespace, got {name!r}")
    if len(set(names)) != len(names):
        raise ValueError("image_names: expected distinct names, got duplicates")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    n = len(cameras)
    cam_lines = [
        "# Camera list with one line of data per camera:",
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
        f"# Number of cameras: {n}",
    ]
    img_lines = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
        f"# Number of images: {n}, mean observations per image: 0",
    ]
    for i, (cam, name) in enumerate(zip(cameras, names, strict=True), start=1):
        params = (cam.fx, cam.fy, cam.cx + 0.5, cam.cy + 0.5)
        cam_lines.append(
            f"{i} PINHOLE {cam.width} {cam.height} " + " ".join(_num(p) for p in params)
        )
        q = rotation_to_quaternion(cam.R)
        img_lines.append(f"{i} " + " ".join(_num(v) for v in (*q, *cam.t)) + f" {i} {name}")
        img_lines.append("")
    points = ["# 3D point list with one line of data per point:", "#   (none)"]
    for fname, lines in (
        ("cameras.txt", cam_lines),
        ("images.txt", img_lines),
        ("points3D.txt", points),
    ):
        atomic_write_bytes(folder / fname, ("\n".join(lines) + "\n").encode())
    return folder


def _data_lines(path: Path) -> list[tuple[int, str]]:
    if not path.is_file():
        from hullsplat.fsio import why_not_a_file

        raise ValueError(f"{path}: {why_not_a_file(path)}")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: cannot read as COLMAP text ({e})") from None
    out = []
    for i, line in enumerate(text.splitlines(), start=1):
        if not line.startswith("#"):
            out.append((i, line))
    return out


#: The camera models :func:`read_colmap_model` reads: their parameters, in file order.
COLMAP_MODELS: dict[str, tuple[str, ...]] = {
    "SIMPLE_PINHOLE": ("f", "cx", "cy"),
    "PINHOLE": ("fx", "fy", "cx", "cy"),
    "SIMPLE_RADIAL": ("f", "cx", "cy", "k"),
    "RADIAL": ("f", "cx", "cy", "k1", "k2"),
    "OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
    "FULL_OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
}


@dataclass(frozen=True)
class ColmapModel:
    """A COLMAP text model as :func:`read_colmap_model` reads it, in image-id order.

    Attributes
    ----------
    cameras : list[Camera]
        One pinhole camera per image (hullsplat's pixel convention: centres at integers).
    image_names : list[str]
        Each image's ``NAME`` field (relative to COLMAP's image folder).
    distortion : list[(4,) or (8,) float64 array or None]
        Per image, its camera's OpenCV distortion coefficients ``k1, k2, p1, p2[, k3, k4,
        k5, k6]`` (dimensionless, on normalised image coordinates), or None where the
        model is a pinhole or every coefficient is 0.
    models : list[str]
        Per image, its camera's model name (``"OPENCV"`` ...).
    """

    cameras: list[Camera]
    image_names: list[str]
    distortion: list[np.ndarray | None]
    models: list[str]


def _intrinsics(model: str, params: list[float]) -> tuple[np.ndarray, np.ndarray | None]:
    """K (hullsplat's convention) and OpenCV distortion (or None) of one COLMAP camera."""
    p = dict(zip(COLMAP_MODELS[model], params, strict=True))
    fx = p.get("fx", p.get("f"))
    fy = p.get("fy", p.get("f"))
    K = np.array([[fx, 0.0, p["cx"] - 0.5], [0.0, fy, p["cy"] - 0.5], [0.0, 0.0, 1.0]])
    if model == "SIMPLE_RADIAL":
        dist = [p["k"], 0.0, 0.0, 0.0]
    elif model == "RADIAL":
        dist = [p["k1"], p["k2"], 0.0, 0.0]
    elif model in ("OPENCV", "FULL_OPENCV"):
        dist = params[4:]
    else:
        dist = []
    dist = np.array(dist, dtype=np.float64)
    return K, (dist if np.any(dist) else None)


def _read_model(folder: str | os.PathLike, pinhole_only: bool) -> ColmapModel:
    folder = Path(folder)
    cams_path, imgs_path = folder / "cameras.txt", folder / "images.txt"
    intrinsics: dict[int, tuple[np.ndarray, np.ndarray | None, int, int, str]] = {}
    for lineno, line in _data_lines(cams_path):
        if not line.strip():
            continue
        f = line.split()
        where = f"{cams_path}: line {lineno}"
        try:
            cam_id, model, w, h = int(f[0]), f[1], int(f[2]), int(f[3])
            params = [float(x) for x in f[4:]]
        except (ValueError, IndexError):
            raise ValueError(f"{where}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS") from None
        if pinhole_only:
            if not (
                (model == "PINHOLE" and len(params) == 4)
                or (model == "SIMPLE_PINHOLE" and len(params) == 3)
            ):
                raise ValueError(
                    f"{where}: expected PINHOLE (4 parameters) or SIMPLE_PINHOLE (3), "
                    f"got {model} with {len(params)} (read_colmap_model reads lens distortion)"
                )
        elif model not in COLMAP_MODELS:
            raise ValueError(
                f"{where}: camera model {model} is not supported (expected one of "
                f"{', '.join(COLMAP_MODELS)})"
            )
        elif len(params) != len(COLMAP_MODELS[model]):
            raise ValueError(
                f"{where}: {model} takes {len(COLMAP_MODELS[model])} parameters "
                f"({' '.join(COLMAP_MODELS[model])}), got {len(params)}"
            )
        if not all(np.isfinite(params)):
            raise ValueError(f"{where}: parameters hold NaN or Inf")
        if cam_id in intrinsics:
            raise ValueError(f"{where}: camera {cam_id} is listed twice")
        K, dist = _intrinsics(model, params)
        intrinsics[cam_id] = (K, dist, w, h, model)
    lines = _data_lines(imgs_path)
    entries = []
    i = 0
    while i < len(lines):
        lineno, line = lines[i]
        if not line.strip():
            i += 1
            continue
        f = line.split()
        where = f"{imgs_path}: line {lineno}"
        if len(f) != 10:
            raise ValueError(
                f"{where}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, got {len(f)} fields"
            )
        try:
            image_id = int(f[0])
            q = [float(x) for x in f[1:5]]
            t = np.array([float(x) for x in f[5:8]])
            cam_id = int(f[8])
        except ValueError:
            raise ValueError(f"{where}: expected numbers in IMAGE_ID .. CAMERA_ID") from None
        if cam_id not in intrinsics:
            raise ValueError(f"{where}: camera {cam_id} is not in {cams_path.name}")
        K, dist, w, h, model = intrinsics[cam_id]
        try:
            cam = Camera(K, quaternion_to_rotation(q), t, w, h)
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None
        entries.append((image_id, cam, f[9], dist, model))
        i += 2  # the POINTS2D line follows every image line
    entries.sort(key=lambda e: e[0])
    return ColmapModel(
        [e[1] for e in entries],
        [e[2] for e in entries],
        [e[3] for e in entries],
        [e[4] for e in entries],
    )


def read_colmap_model(folder: str | os.PathLike) -> ColmapModel:
    """Read a COLMAP text model with its lens distortion (models: :data:`COLMAP_MODELS`).

    Parameters
    ----------
    folder : path
        Holds ``cameras.txt`` and ``images.txt`` (``points3D.txt`` is not read).

    Returns
    -------
    ColmapModel
        Cameras, image names, OpenCV distortion and model names, in image-id order.

    Raises
    ------
    ValueError
        Naming the file and line: a missing file, a malformed line, a camera model not in
        :data:`COLMAP_MODELS` (named), a parameter count that does not fit the model, an
        image whose camera is not listed.
    """
    return _read_model(folder, pinhole_only=False)


def read_colmap(folder: str | os.PathLike) -> tuple[list[Camera], list[str]]:
    """Read a COLMAP text model: cameras in image-id order and their image names.

    Supports the ``PINHOLE`` and ``SIMPLE_PINHOLE`` models (others carry distortion, which
    a bare :class:`Camera` cannot hold: they are refused with the model's name; read them
    with :func:`read_colmap_model`).

    Returns
    -------
    cameras : list[Camera]
    image_names : list[str]
    """
    model = _read_model(folder, pinhole_only=True)
    return model.cameras, model.image_names


def export_dataset_colmap(dataset_root: str | os.PathLike, folder: str | os.PathLike) -> Path:
    """Export the rig of a hullsplat data set; image names are frame 0's files, relative
    to the data-set folder (point COLMAP's image path at the data set)."""
    from .dataset import Dataset, image_path

    ds = Dataset(dataset_root)
    names = [image_path(0, c) for c in range(ds.num_cameras)]
    return export_colmap(ds.cameras, names, folder)
