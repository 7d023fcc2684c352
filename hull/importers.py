"""Importers: real multi-view captures on disk -> a hullsplat data set.

Every import is written in metres with +Y up (:mod:`hull.world`: units and up axis given
or found from the rig, the similarity recorded in ``dataset.json``), undistorted, with one
silhouette per camera and frame.

Formats (the ``fmt`` of :func:`import_dataset`, ``hullsplat import SRC --format FMT``):

``d3dgs``
    The Dynamic-3D-Gaussians layout, a capture over time: ``train_meta.json`` /
    ``test_meta.json`` (``w``, ``h``; per time step and camera ``k``, ``w2c`` in OpenCV's
    convention, ``fn``, ``cam_id``), ``ims/<cam>/<t>.jpg``, ``seg/<cam>/<t>.png`` (255 =
    object). Cameras without ``seg/`` are left out. Cameras must not move.

``tum``
    The TUM/Bonn layout (Kolev and Cremers' bunny): ``calib/NAME.txt`` (a header line, then
    the three rows of a 3x4 projection matrix P with ``P X = d u``), ``images/NAME.*`` and
    ``silhouettes/NAME.*`` where **0 (black) is the object**. Grey edge values are split at
    128.
``middlebury``
    A Middlebury multi-view stereo set: one ``*_par.txt`` (first line N, then per image
    ``name k11..k33 r11..r33 t1 t2 t3`` with ``P = K [R | t]``) beside the images. SRC is the
    folder or the ``*_par.txt`` itself. No silhouettes are given: they are made by a
    threshold with clean-up (:func:`hull.silhouettes.dark_backdrop_config`).
``pmatrix``
    A generic folder of 3x4 P-matrix text files (any non-numeric header lines; the twelve
    numbers row by row) with images, in one of two layouts: ``calib/NAME.txt`` +
    ``images/NAME.*`` [+ ``masks/NAME.*``], or flat ``NAME.txt`` + ``NAME.*`` [+
    ``NAME_mask.*``]. Masks: white (above 127) is the object. Over time: one folder per
    frame, ``frames/<frame>/NAME.*`` [+ ``NAME_mask.*`` beside it, or
    ``masks/<frame>/NAME.*``], with the calibrations in ``calib/`` or SRC.
``opencv``
    OpenCV FileStorage calibration (YAML, XML or JSON, read with ``cv2.FileStorage``). SRC is
    one file or a folder of files (``calib/`` is used when present). A file holds one camera
    (its nodes at the top level, camera named by the file's stem) or several (one map per
    camera at the top level, named by its key, or a sequence ``cameras`` of maps). Node names
    are matched ignoring case and underscores: camera matrix ``camera_matrix`` /
    ``CameraMatrix`` / ``K`` / ``intrinsics``; distortion ``dist_coeffs`` /
    ``distortion_coefficients`` / ``Distortion`` / ``D``; rotation ``rvec`` / ``Rotation`` /
    ``R`` (a Rodrigues 3-vector or a 3x3 matrix); translation ``tvec`` / ``Translation`` /
    ``T``; optional ``image_width`` + ``image_height`` or ``image_size``, and ``image`` /
    ``image_name`` / ``file_name`` (path relative to the calibration file). Rotation and
    translation map world to camera (``x_cam = R x + t``, as ``cv2.solvePnP`` and
    ``cv2.calibrateCamera`` give them). Images are found by the camera's name in ``images/``
    or beside the calibration, masks in ``masks/`` or as ``NAME_mask.*`` (white = object).
    **Lens distortion is removed on import**: images (bilinear) and masks (nearest) are
    resampled to the pinhole camera with the same K, so the data set is pure pinhole. The
    silhouette is made before undistortion, on the image as captured. A capture over
    time: one folder per camera (named by it) holding one calibration file, its footage
    ``video.*`` (anything PyAV decodes) or ``frames/`` (images), and optionally a plate
    ``background.*`` (image, or video whose median is the plate); a folder with footage
    but no calibration is an error naming it. Or flat: the calibration files in SRC or
    ``calib/``, each camera's footage ``NAME.mp4`` / ``.avi`` / ... or a frame folder
    ``NAME/``, in SRC or ``videos/``, plates ``backgrounds/NAME.*`` (or ``--background``).
    Or one folder of images per frame: ``frames/<frame>/NAME.*``, masks ``NAME_mask.*``
    beside them or ``masks/<frame>/NAME.*`` (a calibration's ``image`` node is then not
    used). Files that hold no calibration are skipped with a note.
``colmap``
    A COLMAP text model, ``cameras.txt`` + ``images.txt`` in SRC, ``sparse/0/`` or
    ``sparse/`` (:func:`hull.colmap.read_colmap_model`; a binary model is refused with the
    command that converts it), images ``images/NAME`` (``NAME`` as ``images.txt`` has it),
    masks ``masks/NAME.png`` with the image's suffix replaced, or ``masks/NAME.ext.png``
    (COLMAP's own convention), white = object. Camera models ``SIMPLE_PINHOLE``,
    ``PINHOLE``, and with lens distortion (removed on import, as for ``opencv``)
    ``SIMPLE_RADIAL``, ``RADIAL``, ``OPENCV``, ``FULL_OPENCV``; others are an error naming
    the model and the line. Cameras are named by ``NAME`` without its suffix; images of
    ``images/`` that the model does not hold (not registered) are left out with a note.
``nerfstudio``
    A ``transforms.json`` (SRC is the file or its folder; read by
    :func:`hull.transforms.read_transforms`): ``fl_x``, ``fl_y``, ``cx``, ``cy``, ``w``,
    ``h`` and the distortion ``k1``, ``k2``, ``k3``, ``p1``, ``p2`` at the top level or per
    entry (an entry's own win), per entry ``file_path``, ``mask_path`` (nerfstudio's masks:
    255 = keep = the object) and ``transform_matrix`` (OpenGL camera-to-world). Without
    hullsplat's ``camera_index`` / ``frame_index`` every entry is one camera of a single
    frame; with them, one entry per camera and frame (a hullsplat data set's own
    ``transforms.json`` reads back so), and a camera must not move. A missing field is an
    error naming the entry (``frames[3]``).

**Skew.** Data sets hold no skew (``transforms.json`` has none). A calibration whose K has
one (a decomposed P matrix, most often) keeps K's skew-free part, and its images (bilinear)
and masks (nearest) are resampled from the skewed camera to the skew-free one, which
shares R and t: the pixel map ``K_new K_old^-1`` is the affine ``x' = x - s (y - cy) /
fy``, applied through the same per-camera map as the undistortion (composed where both
apply), with the note ``camera NAME: skew S px removed by resampling``. A skew moving no
pixel by more than :data:`SKEW_TOLERANCE_PX` is dropped without resampling.

Every error is a :class:`ValueError` (a :class:`~hull.dataset.DatasetError` for files) with
one line naming the file and what was wrong. The data set is written into a temporary folder
beside ``out`` and moved into place only when complete, so a failed import leaves neither a
partial data set nor a damaged old one.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
import warnings
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .camera import Camera
from .dataset import (
    MANIFEST,
    DatasetError,
    DatasetWriter,
    image_path,
    make_staging_folder,
    mask_path,
    swap_into_place,
)
from .silhouettes import (
    SilhouetteConfig,
    SilhouetteWarning,
    dark_backdrop_config,
    make_silhouette,
)
from .transforms import transforms_dict

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".pnm", ".bmp", ".tif", ".tiff")
OPENCV_SUFFIXES = (".yml", ".yaml", ".xml", ".json")

#: Skew left after decomposing a P matrix is dropped when its effect on any pixel of the
#: image stays below this many pixels (nerfstudio's transforms.json and COLMAP's PINHOLE
#: have no skew). TUM's six-digit matrices leave skews of ~5e-4 px: ~2e-4 px of effect.
#: A larger skew is removed by resampling the images (:func:`_without_skew`).
SKEW_TOLERANCE_PX = 0.01

#: Names at the top of a data-set folder (an output folder holding only these, without a
#: manifest, is an interrupted write and may be replaced with ``overwrite``).
_DATASET_ENTRIES = {"dataset.json", "transforms.json", "frames", "probe", "env", "gt"}


@dataclass(frozen=True)
class Capture:
    """A calibrated multi-view capture as an importer found it (one frame).

    Attributes
    ----------
    format : str
        The importer's name (``"tum"``, ...).
    source : Path
        The folder or file it was read from.
    names : tuple[str, ...]
        One name per camera (the source's file stems), in camera order.
    cameras : tuple[Camera, ...]
        Pinhole cameras, in the source's own world frame and units.
    images : tuple[Path, ...]
        The colour image of each camera.
    masks : tuple[Path, ...] or None
        The given silhouette of each camera, or None when silhouettes are made from images.
    silhouette : SilhouetteConfig
        How the masks are read (``method="mask"``) or made.
    distortion : tuple[(K,) float64 array or None, ...] or None
        OpenCV distortion coefficients per camera (k1, k2, p1, p2[, k3...]); images and
        masks are undistorted to ``cameras`` on import. None when every camera is pinhole.
    frame_images : tuple[tuple[Path, ...], ...] or None
        A capture over time: per frame, the image of each camera (F x N); ``images`` is
        then its first frame. None for a capture of one frame.
    frame_masks : tuple[tuple[Path, ...], ...] or None
        Per frame, the given silhouette of each camera (F x N), or None.
    frame_numbers : tuple[int, ...] or None
        The source's number of each frame (for messages and the manifest).
    fps : float or None
        The capture's frame rate where the source says it.
    sequences : tuple[Path, ...] or None
        Per camera, a video file or a folder of frames (:func:`hull.footage.open_sequence`)
        holding the capture over time; ``images`` then names them too. None where the
        frames are single image files.
    plates : tuple[Path or None, ...] or None
        Per camera, a background plate (an image, or a video whose median is the plate).
    frame_range : range or None
        With ``sequences``: the frames of each sequence to import.
    notes : tuple[str, ...]
        What the importer skipped and why (files that are no calibration ...), and what it
        changed (a skew removed by resampling).
    skew : tuple[float, ...] or None
        Per camera, the skew ``K[0, 1]`` (pixels) of the images as captured, which
        ``cameras`` no longer have (:func:`_without_skew`): images (bilinear) and masks
        (nearest) are resampled from the skewed camera to the skew-free one on import,
        through the same per-camera map as the undistortion (composed where both apply).
        None where no camera needs it.
    """

    format: str
    source: Path
    names: tuple[str, ...]
    cameras: tuple[Camera, ...]
    images: tuple[Path, ...]
    masks: tuple[Path, ...] | None
    silhouette: SilhouetteConfig
    distortion: tuple[np.ndarray | None, ...] | None = None
    frame_images: tuple[tuple[Path, ...], ...] | None = None
    frame_masks: tuple[tuple[Path, ...], ...] | None = None
    frame_numbers: tuple[int, ...] | None = None
    fps: float | None = None
    sequences: tuple[Path, ...] | None = None
    plates: tuple[Path | None, ...] | None = None
    frame_range: range | None = None
    notes: tuple[str, ...] = ()
    skew: tuple[float, ...] | None = None

    @property
    def num_frames(self) -> int:
        if self.frame_range is not None:
            return len(self.frame_range)
        return 1 if self.frame_images is None else len(self.frame_images)

    def image(self, frame: int, cam: int) -> Path:
        """The colour image of camera ``cam`` at ``frame`` (0 .. num_frames - 1)."""
        return self.images[cam] if self.frame_images is None else self.frame_images[frame][cam]

    def mask(self, frame: int, cam: int) -> Path | None:
        """The given silhouette of camera ``cam`` at ``frame``, or None."""
        if self.frame_masks is not None:
            return self.frame_masks[frame][cam]
        return None if self.masks is None else self.masks[cam]

    def __post_init__(self):
        n = len(self.cameras)
        for name, seq in (("names", self.names), ("images", self.images)):
            if len(seq) != n:
                raise ValueError(f"{self.source}: {n} cameras but {len(seq)} {name}")
        if self.masks is not None and len(self.masks) != n:
            raise ValueError(f"{self.source}: {n} cameras but {len(self.masks)} masks")
        if self.distortion is not None and len(self.distortion) != n:
            raise ValueError(
                f"{self.source}: {n} cameras but {len(self.distortion)} distortion entries"
            )
        if self.skew is not None and len(self.skew) != n:
            raise ValueError(f"{self.source}: {n} cameras but {len(self.skew)} skew entries")
        if n == 0:
            raise ValueError(f"{self.source}: no cameras found")


# ---------------------------------------------------------------- file helpers
def _read_bytes(path: Path) -> np.ndarray:
    if not path.is_file():
        from hullsplat.fsio import why_not_a_file

        raise DatasetError(f"{path}: {why_not_a_file(path, 'image')}")
    data = np.fromfile(path, dtype=np.uint8)
    if data.size == 0:
        raise DatasetError(f"{path}: empty file, expected an image")
    if data[:2].tobytes() == b"\xff\xd8" and b"\xff\xd9" not in data[-4096:].tobytes():
        raise DatasetError(f"{path}: truncated JPEG (no end-of-image marker)")
    return data


def read_image(path: str | os.PathLike, *, grey: bool = False) -> np.ndarray:
    """Decode an 8-bit image: (H, W, 3) uint8 RGB, or (H, W) uint8 with ``grey``.

    The pixels are taken as stored (an EXIF orientation tag is ignored: calibrations refer
    to the sensor's layout). Raises :class:`DatasetError` naming the file when it is
    missing, empty, not an image, or a JPEG cut short (OpenCV decodes those with a grey
    tail and only a warning).
    """
    import cv2

    path = Path(path)
    data = _read_bytes(path)
    flags = (cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_COLOR) | cv2.IMREAD_IGNORE_ORIENTATION
    img = cv2.imdecode(data, flags)
    if img is None:
        raise DatasetError(f"{path}: not a readable image (corrupt or unknown format)")
    return img if grey else np.ascontiguousarray(img[..., ::-1])


_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _header_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG or JPEG header, or None for other files."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR" and len(data) >= 24:
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:  # markers without a length
            i += 2
            continue
        if marker in _JPEG_SOF:
            h = int.from_bytes(data[i + 5 : i + 7], "big")
            w = int.from_bytes(data[i + 7 : i + 9], "big")
            return (w, h) if w and h else None
        i += 2 + int.from_bytes(data[i + 2 : i + 4], "big")
    return None


def image_size(path: str | os.PathLike) -> tuple[int, int]:
    """(width, height) of an image file: from the header for PNG and JPEG, else by decoding.

    Raises :class:`DatasetError` naming the file when it is missing, empty, truncated
    (JPEG) or unreadable. A corrupt PNG or JPEG body is found later, when it is decoded.
    """
    path = Path(path)
    data = _read_bytes(path)
    size = _header_size(data.tobytes())
    if size is None:
        img = read_image(path, grey=True)
        size = (img.shape[1], img.shape[0])
    return size


def _files_by_stem(folder: Path, suffixes: tuple[str, ...], what: str) -> dict[str, Path]:
    """Files of ``folder`` with one of ``suffixes``, keyed by stem; two per stem is an error."""
    found: dict[str, Path] = {}
    if not folder.is_dir():
        return found
    for p in sorted(folder.iterdir()):
        if p.is_file() and p.suffix.lower() in suffixes and not p.name.startswith("."):
            if p.stem in found:
                raise DatasetError(
                    f"{folder}: two {what} files for {p.stem!r} ({found[p.stem].name}, {p.name})"
                )
            found[p.stem] = p
    return found


def _rel(path: Path, root: Path) -> str:
    """``path`` relative to ``root`` (for messages and the manifest; never absolute)."""
    return Path(os.path.relpath(path, root)).as_posix()


def _match(
    source: Path,
    calibs: dict[str, object],
    calib_desc: Callable[[str], str],
    images: dict[str, Path],
) -> list[str]:
    """Names present both as calibration and image; any left over is an error naming it."""
    no_image = [n for n in calibs if n not in images]
    no_calib = [n for n in images if n not in calibs]
    if no_image or no_calib:
        parts = [f"{len(calibs)} calibrations but {len(images)} images"]
        if no_image:
            parts.append(f"no image for {calib_desc(no_image[0])}")
        if no_calib:
            parts.append(f"no calibration for {_rel(images[no_calib[0]], source)}")
        raise DatasetError(f"{source}: {'; '.join(parts)}")
    return sorted(calibs)


# ---------------------------------------------------------------- P matrices
_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def read_projection_file(path: str | os.PathLike) -> np.ndarray:
    """(3, 4) float64 — the P matrix of a text file: non-numeric lines skipped, 12 numbers.

    Raises :class:`DatasetError` naming the file when it does not hold exactly 12 numbers
    on its numeric lines, or the matrix has rank below 3.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: cannot read the projection matrix ({e})") from None
    values: list[float] = []
    for line in text.splitlines():
        tokens = line.replace(",", " ").split()
        if tokens and all(_NUMBER.match(t) for t in tokens):
            values.extend(float(t) for t in tokens)
    if len(values) != 12:
        raise DatasetError(
            f"{path}: expected a 3x4 projection matrix (12 numbers after an optional header "
            f"line), got {len(values)} numbers"
        )
    P = np.array(values, dtype=np.float64).reshape(3, 4)
    if not np.all(np.isfinite(P)):
        raise DatasetError(f"{path}: projection matrix holds NaN or Inf")
    rank = int(np.linalg.matrix_rank(P))
    if rank < 3:
        raise DatasetError(f"{path}: projection matrix has rank {rank}, expected 3")
    return P


def _without_skew(camera: Camera) -> tuple[Camera, float]:
    """The skew-free camera (``K[0, 1] = 0``, all else kept) and the skew to resample away.

    Data sets (transforms.json) hold no skew. The two cameras share R and t and differ only
    in K, so a pixel of the skewed image maps to the skew-free one through ``K_new
    K_old^-1``, an affine map: ``x_new = x_old - s (y - cy) / fy``, ``y_new = y_old``. Its
    largest effect on the image, ``|s| max|y - cy| / fy``, decides: at most
    :data:`SKEW_TOLERANCE_PX` and the skew is dropped (returned skew 0.0); above it the
    images must be resampled (returned skew ``s``, pixels; see :func:`_resample_maps`).
    """
    s = float(camera.K[0, 1])
    if s == 0.0:
        return camera, 0.0
    K = camera.K.copy()
    K[0, 1] = 0.0
    cam = Camera(K, camera.R, camera.t, camera.width, camera.height)
    reach = max(camera.cy, camera.height - 1 - camera.cy) / camera.fy  # max |y / z| in view
    return cam, (s if abs(s) * reach > SKEW_TOLERANCE_PX else 0.0)


def _skew_fields(names, skews) -> tuple[tuple[float, ...] | None, tuple[str, ...]]:
    """:attr:`Capture.skew` and its notes (``camera NAME: skew S px removed by resampling``)
    from the per-camera skews :func:`_without_skew` returned."""
    if not any(skews):
        return None, ()
    notes = tuple(
        f"camera {name}: skew {s:.4g} px removed by resampling"
        for name, s in zip(names, skews, strict=True)
        if s
    )
    return tuple(float(s) for s in skews), notes


def _camera_from_p_file(calib: Path, image: Path) -> tuple[Camera, float]:
    """The camera of a P-matrix file (sized by its image) and its skew to resample away."""
    P = read_projection_file(calib)
    w, h = image_size(image)
    try:
        cam = Camera.from_projection(P, w, h)
    except ValueError as e:
        raise DatasetError(f"{calib}: {e}") from None
    return _without_skew(cam)


# ---------------------------------------------------------------- one folder per frame
def _frame_folders(frames_dir: Path) -> list[Path]:
    """The frame folders of ``frames_dir`` (``frames/000000/`` ...), in natural order."""
    from .footage import natural_key

    folders = [p for p in frames_dir.iterdir() if p.is_dir() and not p.name.startswith(".")]
    if not folders:
        raise DatasetError(
            f"{frames_dir}: no frame folders (expected one folder per frame: "
            f"{frames_dir.name}/000000/NAME.*)"
        )
    return sorted(folders, key=lambda p: natural_key(p.name))


def _frame_images(folder: Path) -> dict[str, Path]:
    """The images of one frame folder by camera name (``NAME_mask.*`` left out)."""
    files = _files_by_stem(folder, IMAGE_SUFFIXES, "image")
    return {k: v for k, v in files.items() if not k.endswith("_mask")}


def _per_frame(source: Path, frames_dir: Path, names: list[str]) -> dict:
    """The per-frame layout's :class:`Capture` fields (``frame_images``, ``frame_masks``,
    ``frame_numbers``, ``images``, ``masks``): ``frames/<frame>/NAME.*`` for each camera of
    ``names``, masks ``NAME_mask.*`` beside them or ``masks/<frame>/NAME.*`` (in every frame
    or in none). A frame folder missing a camera, or holding an image of no camera, is an
    error naming it."""
    folders = _frame_folders(frames_dir)
    mask_root = source / "masks" if (source / "masks").is_dir() else None
    frame_images, frame_masks = [], []
    for folder in folders:
        images = _frame_images(folder)
        missing = [n for n in names if n not in images]
        if missing:
            raise DatasetError(
                f"{folder}: no image for camera {missing[0]!r} (expected {missing[0]}.*; "
                f"every frame folder holds one image per camera)"
            )
        extra = [n for n in images if n not in names]
        if extra:
            raise DatasetError(f"{images[extra[0]]}: no camera of that name is calibrated")
        mask_dir, suffix = (mask_root / folder.name, "") if mask_root else (folder, "_mask")
        found = _files_by_stem(mask_dir, IMAGE_SUFFIXES, "mask")
        if suffix:
            found = {k[: -len(suffix)]: v for k, v in found.items() if k.endswith(suffix)}
        if found or frame_masks:
            if frame_images and not frame_masks:
                raise DatasetError(
                    f"{mask_dir}: masks for this frame but none for {folders[0].name} "
                    "(masks in every frame or in none)"
                )
            _check_masks(names, found, source, mask_dir)
            frame_masks.append(tuple(found[n] for n in names))
        frame_images.append(tuple(images[n] for n in names))
    numbers = [int(f.name) if f.name.isdigit() else k for k, f in enumerate(folders)]
    if len(set(numbers)) != len(numbers):
        numbers = list(range(len(folders)))
    fm = tuple(frame_masks) if frame_masks else None
    return {
        "images": frame_images[0],
        "masks": None if fm is None else fm[0],
        "frame_images": tuple(frame_images),
        "frame_masks": fm,
        "frame_numbers": tuple(numbers),
    }


def _check_masks(names: list[str], masks: dict[str, Path], source: Path, folder: Path) -> None:
    missing = [n for n in names if n not in masks]
    extra = [n for n in masks if n not in names]
    if missing:
        raise DatasetError(
            f"{folder}: {len(masks)} masks for {len(names)} images; no mask for {missing[0]!r}"
        )
    if extra:
        raise DatasetError(
            f"{folder}: {len(masks)} masks for {len(names)} images; "
            f"{_rel(masks[extra[0]], source)} matches no image"
        )


def _p_matrix_capture(
    fmt: str,
    source: Path,
    calib_dir: Path,
    image_dir: Path,
    mask_dir: Path | None,
    mask_suffix: str,
    silhouette: SilhouetteConfig,
    *,
    lenient_calibs: bool,
    frames_dir: Path | None = None,
) -> Capture:
    """Calibrations ``calib_dir/NAME.txt`` with images ``image_dir/NAME.*`` and masks
    ``mask_dir/NAME{mask_suffix}.*``, or, with ``frames_dir``, one folder of images per
    frame (:func:`_per_frame`)."""
    calibs = _files_by_stem(calib_dir, (".txt",), "calibration")
    if frames_dir is not None:
        image_dir = _frame_folders(frames_dir)[0]
    images = _files_by_stem(image_dir, IMAGE_SUFFIXES, "image")
    images = {k: v for k, v in images.items() if not k.endswith("_mask")}
    if lenient_calibs:
        # Flat layout: a .txt without an image is a note unless it holds a P matrix.
        for name in [n for n in calibs if n not in images]:
            try:
                read_projection_file(calibs[name])
            except DatasetError:
                del calibs[name]
    if not calibs:
        raise DatasetError(f"{calib_dir}: no calibration files (*.txt) found")
    names = _match(source, calibs, lambda n: _rel(calibs[n], source), images)
    fields = {} if frames_dir is None else _per_frame(source, frames_dir, names)
    mask_paths = fields.get("masks")
    if mask_dir is not None and frames_dir is None:
        found = _files_by_stem(mask_dir, IMAGE_SUFFIXES, "mask")
        if mask_suffix:
            found = {k[: -len(mask_suffix)]: v for k, v in found.items() if k.endswith(mask_suffix)}
        if found:
            _check_masks(names, found, source, mask_dir)
            mask_paths = tuple(found[n] for n in names)
    cameras, skews = zip(*(_camera_from_p_file(calibs[n], images[n]) for n in names), strict=True)
    if mask_paths is not None:
        _check_mask_sizes(cameras, mask_paths)
    skew, notes = _skew_fields(names, skews)
    fields = {"images": tuple(images[n] for n in names), "masks": mask_paths, **fields}
    return Capture(
        fmt,
        source,
        tuple(names),
        tuple(cameras),
        silhouette=silhouette,
        skew=skew,
        notes=notes,
        **fields,
    )


def _check_mask_sizes(cameras, masks) -> None:
    for cam, mask in zip(cameras, masks, strict=True):
        w, h = image_size(mask)
        if (w, h) != (cam.width, cam.height):
            raise DatasetError(
                f"{mask}: mask is {w}x{h}, expected {cam.width}x{cam.height} like its image"
            )


def _source_dir(src) -> Path:
    source = Path(src)
    if not source.exists():
        raise DatasetError(f"{source}: no such file or folder")
    if not source.is_dir():
        raise DatasetError(f"{source}: expected a folder")
    return source


def read_tum(src) -> Capture:
    """The TUM layout: ``calib/``, ``images/``, ``silhouettes/`` (0 = object)."""
    source = _source_dir(src)
    for sub in ("calib", "images", "silhouettes"):
        if not (source / sub).is_dir():
            raise DatasetError(f"{source}: expected a folder {sub}/ (TUM layout)")
    return _p_matrix_capture(
        "tum",
        source,
        source / "calib",
        source / "images",
        source / "silhouettes",
        "",
        SilhouetteConfig(method="mask", invert=True),
        lenient_calibs=False,
    )


def read_pmatrix(src) -> Capture:
    """A folder of P-matrix text files with images (layouts in the module docstring)."""
    source = _source_dir(src)
    cfg = SilhouetteConfig(method="mask")
    frames_dir = source / "frames" if (source / "frames").is_dir() else None
    if frames_dir is not None:
        calib_dir = source / "calib" if (source / "calib").is_dir() else source
        return _p_matrix_capture(
            "pmatrix",
            source,
            calib_dir,
            source,
            None,
            "",
            cfg,
            lenient_calibs=calib_dir == source,
            frames_dir=frames_dir,
        )
    if not (source / "calib").is_dir():
        return _p_matrix_capture(
            "pmatrix", source, source, source, source, "_mask", cfg, lenient_calibs=True
        )
    image_dir = source / "images" if (source / "images").is_dir() else source
    mask_dir, suffix = image_dir, "_mask"
    if (source / "masks").is_dir():
        mask_dir, suffix = source / "masks", ""
    return _p_matrix_capture(
        "pmatrix", source, source / "calib", image_dir, mask_dir, suffix, cfg, lenient_calibs=False
    )


# ---------------------------------------------------------------- Middlebury
def _nearest_rotation(R: np.ndarray, where: str) -> np.ndarray:
    """The rotation closest to ``R`` (SVD); a matrix far from any rotation is an error."""
    U, s, Vt = np.linalg.svd(R)
    Q = U @ Vt
    if np.linalg.det(Q) < 0 or np.abs(s - 1).max() > 1e-4:
        raise DatasetError(
            f"{where}: expected a rotation matrix, got singular values {np.round(s, 6).tolist()} "
            f"and determinant {np.linalg.det(R):.6g}"
        )
    return Q


def read_middlebury(src) -> Capture:
    """A Middlebury ``*_par.txt`` beside its images; silhouettes by threshold."""
    source = Path(src)
    if source.is_dir():
        pars = sorted(source.glob("*_par.txt"))
        if len(pars) != 1:
            raise DatasetError(
                f"{source}: expected one *_par.txt file, found {len(pars)}"
                + (f" ({', '.join(p.name for p in pars)})" if pars else "")
            )
        par = pars[0]
    elif source.is_file():
        par = source
    else:
        raise DatasetError(f"{source}: no such file or folder")
    try:
        lines = [ln.split() for ln in par.read_text().splitlines() if ln.strip()]
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(f"{par}: cannot read ({e})") from None
    if not lines or len(lines[0]) != 1 or not lines[0][0].isdigit():
        raise DatasetError(f"{par}: line 1: expected the number of images")
    n = int(lines[0][0])
    rows = lines[1:]
    if len(rows) != n:
        raise DatasetError(f"{par}: line 1 says {n} images, found {len(rows)} lines")
    folder = par.parent
    names, cameras, images, skews = [], [], [], []
    for i, row in enumerate(rows):
        where = f"{par}: line {i + 2}"
        if len(row) != 22:
            raise DatasetError(f"{where}: expected a name and 21 numbers, got {len(row)} fields")
        try:
            nums = np.array([float(x) for x in row[1:]], dtype=np.float64)
        except ValueError:
            raise DatasetError(f"{where}: expected 21 numbers after the name") from None
        K = nums[:9].reshape(3, 3)
        R = _nearest_rotation(nums[9:18].reshape(3, 3), where)
        image = folder / row[0]
        w, h = image_size(image)
        try:
            cam = Camera(K, R, nums[18:], w, h)
        except ValueError as e:
            raise DatasetError(f"{where}: {e}") from None
        names.append(Path(row[0]).stem)
        cam, s = _without_skew(cam)
        cameras.append(cam)
        skews.append(s)
        images.append(image)
    if len(set(names)) != len(names):
        raise DatasetError(f"{par}: an image is listed twice")
    skew, notes = _skew_fields(names, skews)
    return Capture(
        "middlebury",
        par,
        tuple(names),
        tuple(cameras),
        tuple(images),
        None,
        dark_backdrop_config(),
        notes=notes,
        skew=skew,
    )


# ---------------------------------------------------------------- OpenCV
_K_NAMES = ("cameramatrix", "k", "intrinsics", "intrinsic", "intrinsicmatrix", "cameraintrinsics")
_DIST_NAMES = (
    "distcoeffs",
    "distcoeff",
    "distortion",
    "distortioncoefficients",
    "distortioncoeffs",
    "d",
    "dist",
)
_ROT_NAMES = ("rvec", "rotation", "r", "rotationvector", "rotationmatrix", "rmat")
_TRANS_NAMES = ("tvec", "translation", "t", "translationvector")
_WIDTH_NAMES = ("imagewidth", "width")
_HEIGHT_NAMES = ("imageheight", "height")
_SIZE_NAMES = ("imagesize", "size", "resolution")
_IMAGE_NAMES = ("image", "imagename", "imagefile", "imagepath", "filename", "file")
_NAME_NAMES = ("name", "cameraname", "id")


def _norm(key: str) -> str:
    return key.replace("_", "").replace("-", "").lower()


def _fs_value(node):
    """A FileNode as a Python value: matrix -> ndarray, sequence -> ndarray or list, scalar."""
    if node is None or node.empty() or node.isNone():
        return None
    if node.isMap():
        keys = set(node.keys())
        if {"rows", "cols", "data"} <= keys:
            return node.mat()
        return None
    if node.isSeq():
        items = [_fs_value(node.at(i)) for i in range(node.size())]
        if all(isinstance(v, float) for v in items):
            return np.array(items, dtype=np.float64)
        return items
    if node.isString():
        return node.string()
    if node.isInt() or node.isReal():
        return float(node.real())
    return None


class _Node:
    """A FileStorage map with keys looked up by normalised name."""

    def __init__(self, get: Callable[[str], object], keys, where: str):
        self._get = get
        self.keys = {_norm(k): k for k in keys}
        self.where = where

    def find(self, names: tuple[str, ...]):
        for n in names:
            if n in self.keys:
                return self.keys[n], _fs_value(self._get(self.keys[n]))
        return None, None

    def has(self, names) -> bool:
        return any(n in self.keys for n in names)


def _matrix(value, key: str, where: str, shapes: tuple[tuple[int, ...], ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64) if value is not None else None
    if arr is None or arr.dtype == object:
        raise DatasetError(f"{where}: node {key!r} is not a numeric matrix")
    for shape in shapes:
        if arr.size == int(np.prod(shape)) and (arr.shape == shape or arr.squeeze().ndim <= 1):
            arr = arr.reshape(shape)
            break
    else:
        raise DatasetError(
            f"{where}: node {key!r}: expected shape {' or '.join(map(str, shapes))}, got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise DatasetError(f"{where}: node {key!r} holds NaN or Inf")
    return arr


def _require(node: _Node, names: tuple[str, ...], what: str):
    key, value = node.find(names)
    if key is None:
        raise DatasetError(f"{node.where}: no {what} node (tried {', '.join(names)})")
    return key, value


@dataclass(frozen=True)
class _CvCamera:
    name: str
    file: Path
    where: str
    K: np.ndarray
    dist: np.ndarray | None
    R: np.ndarray
    t: np.ndarray
    size: tuple[int, int] | None
    image: str | None


def _parse_cv_camera(node: _Node, name: str, file: Path) -> _CvCamera:
    where = node.where
    kkey, kval = _require(node, _K_NAMES, "camera matrix")
    K = _matrix(kval, kkey, where, ((3, 3),))
    rkey, rval = _require(node, _ROT_NAMES, "rotation")
    rot = _matrix(rval, rkey, where, ((3,), (3, 3)))
    if rot.shape == (3,):
        import cv2

        R = cv2.Rodrigues(rot.reshape(3, 1))[0]
    else:
        R = _nearest_rotation(rot, f"{where}: node {rkey!r}")
    tkey, tval = _require(node, _TRANS_NAMES, "translation")
    t = _matrix(tval, tkey, where, ((3,),))
    dkey, dval = node.find(_DIST_NAMES)
    dist = None
    if dkey is not None and dval is not None and np.asarray(dval).size:
        dist = np.asarray(dval, dtype=np.float64).reshape(-1)
        if dist.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(dist)):
            raise DatasetError(
                f"{where}: node {dkey!r}: expected 4, 5, 8, 12 or 14 finite distortion "
                f"coefficients, got {dist.size}"
            )
        if not np.any(dist):
            dist = None
    size = None
    wkey, wval = node.find(_WIDTH_NAMES)
    hkey, hval = node.find(_HEIGHT_NAMES)
    skey, sval = node.find(_SIZE_NAMES)
    if wkey is not None and hkey is not None:
        size = (wval, hval)
    elif skey is not None:
        arr = np.asarray(sval, dtype=np.float64).reshape(-1)
        if arr.size != 2:
            raise DatasetError(f"{where}: node {skey!r}: expected [width, height]")
        size = tuple(arr)
    if size is not None:
        if not all(isinstance(v, float) and v > 0 and v == int(v) for v in size):
            raise DatasetError(f"{where}: image size: expected two positive integers, got {size}")
        size = (int(size[0]), int(size[1]))
    ikey, ival = node.find(_IMAGE_NAMES)
    if ikey is not None and not isinstance(ival, str):
        raise DatasetError(f"{where}: node {ikey!r}: expected an image file name")
    nkey, nval = node.find(_NAME_NAMES)
    if isinstance(nval, str) and nval:
        name = nval
    return _CvCamera(name, file, where, K, dist, R, t, size, ival)


class _NoCalibration(DatasetError):
    """A file that is not an OpenCV calibration at all (skipped where others are)."""


def _read_cv_file(path: Path) -> list[_CvCamera]:
    import cv2

    if not path.is_file():
        from hullsplat.fsio import why_not_a_file

        raise DatasetError(f"{path}: {why_not_a_file(path, 'calibration file')}")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        opened = fs.isOpened()
    except (cv2.error, SystemError) as e:
        msg = str(e).strip().splitlines()
        detail = next((m for m in reversed(msg) if m.strip()), "parse error")
        raise _NoCalibration(f"{path}: not a readable OpenCV FileStorage file ({detail})") from None
    if not opened:
        raise _NoCalibration(f"{path}: not a readable OpenCV FileStorage file")
    try:
        top = _Node(fs.getNode, fs.root().keys(), str(path))
        if top.has(_K_NAMES):
            return [_parse_cv_camera(top, path.stem, path)]
        cams = []
        for key in fs.root().keys():
            node = fs.getNode(key)
            if node.isMap() and not {"rows", "cols", "data"} <= set(node.keys()):
                sub = _Node(node.getNode, node.keys(), f"{path}: {key}")
                if sub.has(_K_NAMES):
                    cams.append(_parse_cv_camera(sub, key, path))
            elif node.isSeq():
                for i in range(node.size()):
                    item = node.at(i)
                    if item.isMap():
                        sub = _Node(item.getNode, item.keys(), f"{path}: {key}[{i}]")
                        if sub.has(_K_NAMES):
                            cams.append(_parse_cv_camera(sub, f"{key}_{i}", path))
        if not cams:
            raise _NoCalibration(
                f"{path}: no camera found (a camera matrix node such as camera_matrix, "
                f"CameraMatrix or K, at the top level or in one map per camera)"
            )
        return cams
    finally:
        fs.release()


VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg", ".wmv")


def _media_in(folder: Path, stems: tuple[str, ...]) -> Path | None:
    """The first video, image or frame folder in ``folder`` whose stem is one of ``stems``."""
    for stem in stems:
        for p in sorted(folder.glob(f"{stem}.*")):
            if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES + IMAGE_SUFFIXES:
                return p
        if (folder / stem).is_dir():
            return folder / stem
    return None


def _calibrations(files: list[Path], lone: bool = True) -> tuple[list[_CvCamera], list[str]]:
    """The cameras of every file that holds one; files that are no calibration (not
    FileStorage, or without a camera matrix) skipped with a note. A calibration with a
    broken node is an error; so is a lone file that is no calibration (its own message),
    with ``lone``."""
    cams, notes = [], []
    for f in files:
        try:
            cams.extend(_read_cv_file(f))
        except _NoCalibration as e:
            if lone and len(files) == 1:
                raise
            notes.append(f"skipped {f.name}: no calibration ({str(e).removeprefix(f'{f}: ')})")
    return cams, notes


#: Sub-folders of an OpenCV capture's flat layouts: never one camera's folder.
_LAYOUT_FOLDERS = ("calib", "images", "masks", "frames", "videos", "backgrounds")


def _has_footage(folder: Path) -> bool:
    """Whether ``folder`` holds a camera's footage as the per-camera layout has it
    (``video.*``, ``frames/`` or any video file)."""
    if _media_in(folder, ("video", "frames")) is not None:
        return True
    return any(p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES for p in folder.iterdir())


def _footage_in(folders: tuple[Path, ...], name: str) -> Path | None:
    """Camera ``name``'s footage in the flat layout: ``NAME.<video>`` or a frame folder
    ``NAME/``, from the first of ``folders`` that holds one."""
    import glob

    for folder in folders:
        if not folder.is_dir():
            continue
        for p in sorted(folder.glob(f"{glob.escape(name)}.*")):
            if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES:
                return p
        if (folder / name).is_dir():
            return folder / name
    return None


def _no_calibration(folder: Path) -> DatasetError:
    return DatasetError(
        f"{folder}: camera footage but no calibration file (*.xml, *.yml, *.yaml, *.json) "
        "in the folder"
    )


def _read_opencv_folders(source: Path, folders: list[Path]) -> Capture:
    """One folder per camera (named by it): a calibration file, ``video.*`` (or any one
    video, or a ``frames/`` folder of images) and optionally ``background.*``."""
    names, cams, seqs, plates, notes = [], [], [], [], []
    for folder in folders:
        files = [
            p
            for p in sorted(folder.iterdir())
            if p.is_file() and p.suffix.lower() in OPENCV_SUFFIXES and not p.name.startswith(".")
        ]
        found, skipped = _calibrations(files)
        notes.extend(f"{folder.name}/: {n}" for n in skipped)
        if len(found) != 1:
            raise DatasetError(
                f"{folder}: expected one camera calibration (*.xml, *.yml, *.yaml, *.json), "
                f"found {len(found)}"
            )
        video = _media_in(folder, ("video", "frames", "images"))
        if video is None:
            vids = [
                p
                for p in sorted(folder.iterdir())
                if p.is_file()
                and p.suffix.lower() in VIDEO_SUFFIXES
                and not p.stem.lower().startswith(("background", "plate"))
            ]
            if len(vids) != 1:
                raise DatasetError(
                    f"{folder}: expected the camera's footage as video.* (a video file), or "
                    f"a frames/ folder of images; found {len(vids)} other videos"
                )
            video = vids[0]
        names.append(folder.name)
        cams.append(found[0])
        seqs.append(video)
        plates.append(_media_in(folder, ("background", "plate")))
    return _cv_capture(source, names, cams, seqs, plates, notes, "background.* in its folder")


def _all_or_no_plates(source: Path, names, plates, hint: str) -> tuple[Path, ...] | None:
    """The plates when every camera has one, None when none has; some is an error."""
    if not any(p is not None for p in plates):
        return None
    if not all(p is not None for p in plates):
        missing = names[next(i for i, p in enumerate(plates) if p is None)]
        raise DatasetError(
            f"{source}: background plates for some cameras but none for {missing!r} ({hint})"
        )
    return tuple(plates)


def _cv_camera(c: _CvCamera, size: tuple[int, int], where, what: str) -> tuple[Camera, float]:
    """The camera of a calibration for images of ``size`` (checked against the
    calibration's own), and its skew to resample away."""
    w, h = size
    if c.size is not None and c.size != (w, h):
        raise DatasetError(
            f"{where}: {what} {w}x{h}, the calibration ({c.where}) says {c.size[0]}x{c.size[1]}"
        )
    try:
        cam = Camera(c.K, c.R, c.t, w, h)
    except ValueError as e:
        raise DatasetError(f"{c.where}: {e}") from None
    return _without_skew(cam)


def _cv_capture(source, names, cams, seqs, plates, notes, plate_hint: str) -> Capture:
    """A capture over time from OpenCV calibrations and per-camera footage."""
    from .footage import open_sequence

    sequences = [open_sequence(p) for p in seqs]
    try:
        frames = range(min(len(seq) for seq in sequences))  # checked on import
        cameras, dists, skews = [], [], []
        for c, seq in zip(cams, sequences, strict=True):
            cam, s = _cv_camera(c, seq.size, seq.path, "frames are")
            cameras.append(cam)
            skews.append(s)
            dists.append(c.dist)
        rates = {seq.fps for seq in sequences if seq.fps is not None}
    finally:
        for seq in sequences:
            seq.close()
    plates = _all_or_no_plates(source, names, plates, plate_hint)
    skew, skew_notes = _skew_fields(names, skews)
    return Capture(
        "opencv",
        source,
        tuple(names),
        tuple(cameras),
        tuple(Path(p) for p in seqs),
        None,
        SilhouetteConfig(method="background" if plates else "mask"),
        tuple(dists) if any(d is not None for d in dists) else None,
        fps=float(rates.pop()) if rates else None,
        sequences=tuple(Path(p) for p in seqs),
        plates=plates,
        frame_range=frames,
        frame_numbers=tuple(frames),
        notes=(*notes, *skew_notes),
        skew=skew,
    )


def read_opencv(src) -> Capture:
    """OpenCV FileStorage calibration (module docstring); images undistorted on import."""
    source = Path(src)
    if source.is_dir():
        subdirs = [
            p
            for p in sorted(source.iterdir())
            if p.is_dir() and not p.name.startswith(".") and p.name not in _LAYOUT_FOLDERS
        ]
        folders = [
            p
            for p in subdirs
            if any(q.suffix.lower() in OPENCV_SUFFIXES for q in p.iterdir() if q.is_file())
        ]
        top = [
            p
            for p in sorted(source.iterdir())
            if p.is_file() and p.suffix.lower() in OPENCV_SUFFIXES and not p.name.startswith(".")
        ]
        if folders:
            found, skipped = _calibrations(top, lone=False)
            if not found:  # one folder per camera; files beside them are no calibration
                uncalibrated = [p for p in subdirs if p not in folders and _has_footage(p)]
                if uncalibrated:
                    raise _no_calibration(uncalibrated[0])
                capture = _read_opencv_folders(source, folders)
                return dataclasses.replace(capture, notes=(*skipped, *capture.notes))
        elif not top and not (source / "calib").is_dir():
            uncalibrated = [p for p in subdirs if _has_footage(p)]
            if uncalibrated:
                raise _no_calibration(uncalibrated[0])
    if source.is_file():
        files = [source]
        base = source.parent
    elif source.is_dir():
        base = source
        calib_dir = source / "calib" if (source / "calib").is_dir() else source
        files = [
            p
            for p in sorted(calib_dir.iterdir())
            if p.is_file() and p.suffix.lower() in OPENCV_SUFFIXES and not p.name.startswith(".")
        ]
        if not files:
            raise DatasetError(f"{calib_dir}: no calibration files (*.yml, *.yaml, *.xml, *.json)")
    else:
        raise DatasetError(f"{source}: no such file or folder")
    cams, notes = _calibrations(files)
    if not cams:
        raise DatasetError(
            f"{source}: no camera calibration found in {len(files)} file(s) ("
            + "; ".join(notes)[:300]
            + ")"
        )
    names = [c.name for c in cams]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise DatasetError(f"{source}: two cameras named {dup!r}")
    plate_dir = base / "backgrounds"
    plates = [_media_in(plate_dir, (n,)) if plate_dir.is_dir() else None for n in names]
    frames_dir = base / "frames"
    if not frames_dir.is_dir():
        footage = [_footage_in((base / "videos", base), n) for n in names]
        if any(p is not None for p in footage):
            if None in footage:
                n = names[footage.index(None)]
                raise DatasetError(
                    f"{base}: no footage for camera {n!r} (expected {n}.mp4, {n}.avi, ... or "
                    f"a frame folder {n}/, in {base.name}/ or videos/), though other cameras "
                    "have theirs"
                )
            return _cv_capture(base, names, cams, footage, plates, notes, "backgrounds/NAME.*")
    fields = {}
    if frames_dir.is_dir():
        fields = _per_frame(base, frames_dir, names)
        images, masks = list(fields.pop("images")), fields.pop("masks")
    else:
        images, masks = _cv_images(source, base, cams)
    cameras, dists, skews = [], [], []
    for c, img in zip(cams, images, strict=True):
        cam, s = _cv_camera(c, image_size(img), img, "image is")
        cameras.append(cam)
        skews.append(s)
        dists.append(c.dist)
    if masks is not None:
        _check_mask_sizes(cameras, masks)
    plates = _all_or_no_plates(base, names, plates, "backgrounds/NAME.*")
    skew, skew_notes = _skew_fields(names, skews)
    return Capture(
        "opencv",
        source,
        tuple(names),
        tuple(cameras),
        tuple(images),
        masks,
        SilhouetteConfig(method="background" if plates and masks is None else "mask"),
        tuple(dists) if any(d is not None for d in dists) else None,
        plates=plates,
        notes=(*notes, *skew_notes),
        skew=skew,
        **fields,
    )


def _cv_images(source: Path, base: Path, cams: list[_CvCamera]):
    """The single-frame layout's image of each camera (its ``image`` node, or ``NAME.*`` in
    ``images/`` or beside the calibration) and masks (``masks/NAME.*`` or ``NAME_mask.*``
    beside the image; None when there are none)."""
    image_dir = base / "images" if (base / "images").is_dir() else base
    by_stem = _files_by_stem(image_dir, IMAGE_SUFFIXES, "image")
    by_stem = {k: v for k, v in by_stem.items() if not k.endswith("_mask")}
    names = [c.name for c in cams]
    images = []
    for c in cams:
        if c.image is not None:
            path = c.file.parent / c.image
            if not path.is_file() and (image_dir / c.image).is_file():
                path = image_dir / c.image
        elif c.name in by_stem:
            path = by_stem[c.name]
        else:
            raise DatasetError(
                f"{c.where}: no image for camera {c.name!r} (looked for {c.name}.* in "
                f"{image_dir}; or give an 'image' node)"
            )
        images.append(path)
    used = {p.resolve() for p in images}
    extra = [p for p in by_stem.values() if p.resolve() not in used]
    if extra:
        raise DatasetError(
            f"{source}: {len(cams)} calibrations but {len(by_stem)} images; "
            f"no calibration for {_rel(extra[0], base)}"
        )
    mask_dir = base / "masks"
    masks = None
    if mask_dir.is_dir():
        found = _files_by_stem(mask_dir, IMAGE_SUFFIXES, "mask")
        _check_masks(names, found, base, mask_dir)
        masks = tuple(found[n] for n in names)
    else:
        found = {}
        for n, img in zip(names, images, strict=True):
            cand = _files_by_stem(img.parent, IMAGE_SUFFIXES, "mask").get(f"{n}_mask")
            if cand is not None:
                found[n] = cand
        if found:
            _check_masks(names, found, base, image_dir)
            masks = tuple(found[n] for n in names)
    return images, masks


# ---------------------------------------------------------------- Dynamic 3D Gaussians
def _read_json(path: Path):
    import json

    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, IsADirectoryError):
        from hullsplat.fsio import why_not_a_file

        raise DatasetError(f"{path}: {why_not_a_file(path)}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path}: not valid JSON ({e})") from None


def _meta_table(meta: dict, key: str, path: Path, frames: int, cams: int) -> list:
    table = meta.get(key)
    if (
        not isinstance(table, list)
        or len(table) != frames
        or any(not isinstance(row, list) or len(row) != cams for row in table)
    ):
        raise DatasetError(
            f"{path}: {key!r}: expected one list of {cams} entries per time step ({frames}), "
            f"like 'fn'"
        )
    return table


def read_d3dgs(src) -> Capture:
    """The Dynamic-3D-Gaussians layout (``train_meta.json``, ``test_meta.json``, ``ims/``,
    ``seg/``): a capture over time of static cameras.

    The cameras are those of both meta files that have masks (``seg/<cam>/``): the others
    have no silhouette to carve with. ``w2c`` is world-to-camera in OpenCV's convention.
    """
    source = _source_dir(src)
    metas = [p for p in (source / "train_meta.json", source / "test_meta.json") if p.is_file()]
    if not metas:
        raise DatasetError(f"{source}: expected train_meta.json (Dynamic 3D Gaussians layout)")
    per_cam: dict[int, dict] = {}
    num_steps = None
    for path in metas:
        meta = _read_json(path)
        if not isinstance(meta, dict) or not isinstance(meta.get("fn"), list) or not meta["fn"]:
            raise DatasetError(f"{path}: expected an object with a non-empty 'fn' list")
        fn = meta["fn"]
        steps = len(fn)
        if num_steps is not None and steps != num_steps:
            raise DatasetError(f"{path}: {steps} time steps, but {metas[0].name} has {num_steps}")
        num_steps = steps
        if not isinstance(fn[0], list) or not fn[0]:
            raise DatasetError(f"{path}: 'fn'[0]: expected a list of image paths")
        ncam = len(fn[0])
        tables = {k: _meta_table(meta, k, path, steps, ncam) for k in ("fn", "k", "w2c", "cam_id")}
        try:
            w, h = int(meta["w"]), int(meta["h"])
        except (KeyError, TypeError, ValueError):
            raise DatasetError(f"{path}: expected integer fields 'w' and 'h'") from None
        for i in range(ncam):
            cid = tables["cam_id"][0][i]
            where = f"{path}: camera {cid}"
            try:
                K = np.array(tables["k"][0][i], np.float64).reshape(3, 3)
                w2c = np.array(tables["w2c"][0][i], np.float64).reshape(4, 4)
                Ks = np.array([tables["k"][t][i] for t in range(steps)], np.float64)
                w2cs = np.array([tables["w2c"][t][i] for t in range(steps)], np.float64)
            except (TypeError, ValueError):
                raise DatasetError(f"{where}: 'k' / 'w2c' are not 3x3 / 4x4 matrices") from None
            if not (np.allclose(Ks, K) and np.allclose(w2cs, w2c, atol=1e-9)):
                raise DatasetError(
                    f"{where}: the camera moves between time steps; hullsplat's data sets "
                    "hold one rig for all frames"
                )
            if any(tables["cam_id"][t][i] != cid for t in range(steps)):
                raise DatasetError(f"{where}: 'cam_id' changes between time steps")
            R = _nearest_rotation(w2c[:3, :3], f"{where}: w2c")
            try:
                cam = Camera(K, R, w2c[:3, 3], w, h)
            except ValueError as e:
                raise DatasetError(f"{where}: {e}") from None
            cam, skew = _without_skew(cam)
            per_cam[int(cid)] = {
                "camera": cam,
                "skew": skew,
                "images": [source / "ims" / tables["fn"][t][i] for t in range(steps)],
            }
    with_masks = sorted(c for c in per_cam if (source / "seg" / str(c)).is_dir())
    if not with_masks:
        raise DatasetError(
            f"{source}: no camera has masks (seg/<cam>/); give silhouette settings to make them"
        )
    names = tuple(f"cam_{c:02d}" for c in with_masks)

    def seg(path: Path) -> Path:
        rel = path.relative_to(source / "ims")
        stem = source / "seg" / rel.with_suffix("")
        for suffix in (".png", ".jpg", ".jpeg"):
            if stem.with_suffix(suffix).is_file():
                return stem.with_suffix(suffix)
        return stem.with_suffix(".png")  # missing: named when read

    frame_images = tuple(
        tuple(per_cam[c]["images"][t] for c in with_masks) for t in range(num_steps)
    )
    frame_masks = tuple(tuple(seg(p) for p in row) for row in frame_images)
    skew, notes = _skew_fields(names, [per_cam[c]["skew"] for c in with_masks])
    return Capture(
        "d3dgs",
        source,
        names,
        tuple(per_cam[c]["camera"] for c in with_masks),
        frame_images[0],
        frame_masks[0],
        SilhouetteConfig(method="mask"),
        frame_images=frame_images,
        frame_masks=frame_masks,
        frame_numbers=tuple(range(num_steps)),
        notes=notes,
        skew=skew,
    )


# ---------------------------------------------------------------- COLMAP
_COLMAP_MODEL_DIRS = (".", "sparse/0", "sparse")


def _colmap_model_dir(source: Path) -> Path:
    """The folder of ``source``'s COLMAP text model: SRC, ``sparse/0/`` or ``sparse/``."""
    dirs = [source / d for d in _COLMAP_MODEL_DIRS]
    for folder in dirs:
        if (folder / "cameras.txt").is_file() and (folder / "images.txt").is_file():
            return folder
    for folder in dirs:
        if (folder / "cameras.bin").is_file():
            raise DatasetError(
                f"{folder / 'cameras.bin'}: a binary COLMAP model; expected the text model "
                f"(colmap model_converter --input_path {folder} --output_path {folder} "
                "--output_type TXT)"
            )
    raise DatasetError(
        f"{source}: no COLMAP text model (expected cameras.txt and images.txt in the folder, "
        "in sparse/0/ or in sparse/)"
    )


def _colmap_mask(mask_dir: Path, name: str) -> Path | None:
    """The mask of image ``name``: ``masks/NAME.ext.png`` (COLMAP's own convention) or
    ``masks/NAME.*`` (the image's name with another image suffix)."""
    colmap_own = mask_dir / f"{name}.png"
    if colmap_own.is_file():
        return colmap_own
    stem = mask_dir / Path(name).with_suffix("")
    for suffix in IMAGE_SUFFIXES:
        for cand in (stem.with_suffix(suffix), stem.with_suffix(suffix.upper())):
            if cand.is_file():
                return cand
    return None


def read_colmap_capture(src) -> Capture:
    """A COLMAP text model (``cameras.txt``, ``images.txt`` in SRC, ``sparse/0/`` or
    ``sparse/``) with ``images/`` and optionally ``masks/``; distortion removed on import.

    One camera per registered image (images sharing a COLMAP camera share its intrinsics),
    named by the image's ``NAME`` without its suffix. Images in ``images/`` that the model
    does not hold (COLMAP did not register them) are left out with a note.
    """
    from .colmap import read_colmap_model

    source = _source_dir(src)
    model_dir = _colmap_model_dir(source)
    try:
        model = read_colmap_model(model_dir)
    except ValueError as e:
        raise DatasetError(str(e)) from None
    if not model.cameras:
        raise DatasetError(f"{model_dir / 'images.txt'}: no images in the model")
    image_dir = source / "images"
    if not image_dir.is_dir():
        raise DatasetError(f"{source}: expected the images in a folder images/ (COLMAP layout)")
    mask_dir = source / "masks"
    names, images, masks = [], [], []
    for cam, rel, model_name in zip(model.cameras, model.image_names, model.models, strict=True):
        image = image_dir / rel
        w, h = image_size(image)
        if (w, h) != (cam.width, cam.height):
            raise DatasetError(
                f"{image}: image is {w}x{h}, expected {cam.width}x{cam.height} as its "
                f"{model_name} camera in {_rel(model_dir / 'cameras.txt', source)} says"
            )
        names.append(Path(rel).with_suffix("").as_posix())
        images.append(image)
        if mask_dir.is_dir():
            mask = _colmap_mask(mask_dir, rel)
            if mask is None:
                raise DatasetError(
                    f"{mask_dir}: no mask for image {rel!r} (expected {rel}.png or "
                    f"{Path(rel).with_suffix('.png').as_posix()})"
                )
            masks.append(mask)
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise DatasetError(
            f"{model_dir / 'images.txt'}: two images named {dup!r} (suffix aside): one "
            "camera name per image"
        )
    if masks:
        _check_mask_sizes(model.cameras, masks)
    listed = {p.resolve() for p in images}
    unregistered = [
        p
        for p in image_dir.rglob("*")
        if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and p.resolve() not in listed
    ]
    notes = ()
    if unregistered:
        notes = (
            f"left out {len(unregistered)} image(s) of images/ that the model does not hold "
            f"(not registered), e.g. {_rel(sorted(unregistered)[0], image_dir)}",
        )
    dists = tuple(model.distortion)
    return Capture(
        "colmap",
        source,
        tuple(names),
        tuple(model.cameras),
        tuple(images),
        tuple(masks) if masks else None,
        SilhouetteConfig(method="mask"),
        dists if any(d is not None for d in dists) else None,
        notes=notes,
    )


# ---------------------------------------------------------------- nerfstudio
def read_nerfstudio(src) -> Capture:
    """A nerfstudio ``transforms.json`` (SRC is the file or its folder) with per-entry
    ``file_path`` and ``mask_path`` (255 = object), read by
    :func:`hull.transforms.read_transforms`; distortion removed on import.

    Entries with hullsplat's ``camera_index`` / ``frame_index`` make a capture over time
    (one entry per camera and frame; a camera must not move); without them every entry is
    one camera of a single frame. Cameras are named by their first frame's file stems where
    these differ, else ``cam_XX``.
    """
    from .transforms import read_transforms

    source = Path(src)
    if not source.exists():
        raise DatasetError(f"{source}: no such file or folder")
    path = source / "transforms.json" if source.is_dir() else source
    try:
        tr = read_transforms(path)
    except ValueError as e:
        raise DatasetError(str(e)) from None
    root = path.parent
    n = len(tr.cameras)
    grid: dict[tuple[int, int], int] = {}
    for i, e in enumerate(tr.entries):
        key = (e["frame_index"], e["camera_index"])
        if key in grid:
            raise DatasetError(
                f"{path}: frames[{i}]: camera_index {key[1]} at frame_index {key[0]} again "
                f"(also frames[{grid[key]}])"
            )
        grid[key] = i
    frames = sorted({f for f, _ in grid})
    for f in frames:
        for c in range(n):
            if (f, c) not in grid:
                raise DatasetError(
                    f"{path}: frame_index {f} has no entry for camera_index {c} (every frame "
                    "needs one entry per camera)"
                )
    masked = [e["mask_path"] is not None for e in tr.entries]
    if any(masked) and not all(masked):
        i = masked.index(False)
        raise DatasetError(
            f"{path}: frames[{i}]: no mask_path, though frames[{masked.index(True)}] has one "
            "(a mask for every entry or for none)"
        )

    def file(f: int, c: int, key: str) -> Path:
        i = grid[f, c]
        value = tr.entries[i][key]
        if not isinstance(value, str) or not value:
            raise DatasetError(f"{path}: frames[{i}]: {key}: expected a file path, got {value!r}")
        return root / value

    frame_images = tuple(tuple(file(f, c, "file_path") for c in range(n)) for f in frames)
    frame_masks = None
    if all(masked):
        frame_masks = tuple(tuple(file(f, c, "mask_path") for c in range(n)) for f in frames)
    for c, cam in enumerate(tr.cameras):
        image = frame_images[0][c]
        w, h = image_size(image)
        if (w, h) != (cam.width, cam.height):
            raise DatasetError(
                f"{image}: image is {w}x{h}, expected {cam.width}x{cam.height} as "
                f"{path.name} frames[{grid[frames[0], c]}] says (w, h)"
            )
    if frame_masks is not None:
        _check_mask_sizes(tr.cameras, frame_masks[0])
    stems = [p.stem for p in frame_images[0]]
    names = stems if len(set(stems)) == n else [f"cam_{c:02d}" for c in range(n)]
    dists = tuple(tr.distortion)
    return Capture(
        "nerfstudio",
        source,
        tuple(names),
        tuple(tr.cameras),
        frame_images[0],
        None if frame_masks is None else frame_masks[0],
        SilhouetteConfig(method="mask"),
        dists if any(d is not None for d in dists) else None,
        frame_images=frame_images,
        frame_masks=frame_masks,
        frame_numbers=tuple(frames),
    )


def select_frames(capture: Capture, frames: range) -> Capture:
    """The capture restricted to the frames ``frames`` (indices into its frames)."""
    import dataclasses

    if capture.sequences is not None:
        return dataclasses.replace(capture, frame_range=frames, frame_numbers=tuple(frames))
    if capture.frame_images is None:
        if list(frames) != [0]:
            raise ValueError(f"--frames: {capture.source} holds one frame, got {frames}")
        return capture
    numbers = capture.frame_numbers or tuple(range(capture.num_frames))
    fi = tuple(capture.frame_images[f] for f in frames)
    fm = None if capture.frame_masks is None else tuple(capture.frame_masks[f] for f in frames)
    return dataclasses.replace(
        capture,
        images=fi[0],
        masks=None if fm is None else fm[0],
        frame_images=fi,
        frame_masks=fm,
        frame_numbers=tuple(numbers[f] for f in frames),
    )


# ---------------------------------------------------------------- entry point
IMPORTERS: dict[str, Callable[[str | os.PathLike], Capture]] = {
    "tum": read_tum,
    "middlebury": read_middlebury,
    "pmatrix": read_pmatrix,
    "opencv": read_opencv,
    "d3dgs": read_d3dgs,
    "colmap": read_colmap_capture,
    "nerfstudio": read_nerfstudio,
}


def read_capture(src: str | os.PathLike, fmt: str) -> Capture:
    """Read a capture with the importer named ``fmt`` (a key of :data:`IMPORTERS`)."""
    if fmt not in IMPORTERS:
        raise ValueError(f"format: expected one of {', '.join(IMPORTERS)}, got {fmt!r}")
    return IMPORTERS[fmt](src)


def _check_output(out: Path, overwrite: bool) -> None:
    """Refuse an output that is a file, another data set (unless ``overwrite``) or a
    folder holding anything else."""
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out}: exists and is not a folder")
    if not out.is_dir():
        return
    if (out / MANIFEST).exists():
        if not overwrite:
            raise DatasetError(
                f"{out}: already holds a data set ({MANIFEST}); use --overwrite to replace it"
            )
        return
    entries = sorted(p.name for p in out.iterdir())
    foreign = [e for e in entries if e not in _DATASET_ENTRIES and not e.startswith(".")]
    if foreign:
        raise DatasetError(
            f"{out}: folder is not empty and holds no data set (e.g. {foreign[0]!r}); "
            f"refusing to write there"
        )
    if entries and not overwrite:
        raise DatasetError(
            f"{out}: holds an unfinished data set (no {MANIFEST}); use --overwrite to replace it"
        )


def _resample_maps(
    camera: Camera, dist: np.ndarray | None, skew: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """Per pixel of the pinhole, skew-free ``camera``, where to read the image as captured.

    The image as captured saw a point at normalised coordinates ``x`` at ``K_old
    d(x)``, with ``d`` the lens distortion and ``K_old`` the camera's K with ``K[0, 1] =
    skew``. ``K_old = A K`` with ``A = K_old K^-1 = [[1, s/fy, -s cy/fy], [0, 1, 0], [0, 0,
    1]]`` (the cameras share R, t, fx, fy, cx, cy), so the undistortion map of the
    skew-free camera (OpenCV's, which ignores a skew) is followed by ``x += s (y - cy) /
    fy``: one map for both.

    Returns
    -------
    (map_x, map_y) : two (H, W) float32 arrays, or None
        Source pixel coordinates for ``cv2.remap``; None when there is nothing to resample
        (no distortion, no skew).
    """
    import cv2

    if dist is None and not skew:
        return None
    w, h = camera.width, camera.height
    if dist is not None:
        mx, my = cv2.initUndistortRectifyMap(camera.K, dist, None, camera.K, (w, h), cv2.CV_32FC1)
    else:
        my, mx = np.mgrid[0:h, 0:w].astype(np.float32)
    if skew:
        mx = (mx + skew * (my.astype(np.float64) - camera.cy) / camera.fy).astype(np.float32)
    return mx, my


def _write_frame(
    writer: DatasetWriter,
    capture: Capture,
    cfg: SilhouetteConfig,
    f: int,
    c: int,
    img: np.ndarray,
    mask: np.ndarray | None,
    plate: np.ndarray | None,
    maps: dict,
    where: Path | str,
) -> float:
    """Write frame ``f`` of camera ``c``: the silhouette made (on the image as captured),
    both resampled through ``maps[c]`` (:func:`_resample_maps`) where the camera has
    distortion or skew. Returns the share of the image the silhouette covers."""
    import cv2

    cam = capture.cameras[c]
    if img.shape[:2] != cam.shape:
        raise DatasetError(
            f"{where}: image is {img.shape[1]}x{img.shape[0]}, expected {cam.width}x{cam.height}"
        )
    if cfg.method == "mask" and mask is None:
        raise DatasetError(f"{where}: no mask for this image, and the silhouette method is 'mask'")
    if cfg.method == "background" and plate is None:
        raise DatasetError(
            f"{where}: the silhouette method is 'background' but the camera has no background "
            "plate (--background FOLDER, or background.* beside its footage)"
        )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SilhouetteWarning)  # checked per camera after
            sil = make_silhouette(cfg, image=img, mask=mask, background=plate, name=str(where))
    except ValueError as e:
        raise DatasetError(f"{where}: {e}") from None
    sil = sil.astype(np.uint8) * np.uint8(255)
    if c in maps:
        mx, my = maps[c]
        img = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        sil = cv2.remap(sil, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
    writer.write_png(image_path(f, c), img)
    writer.write_png(mask_path(f, c), sil)
    return float(np.count_nonzero(sil)) / sil.size


def _write_view(writer, capture: Capture, cfg, f: int, c: int, maps: dict, plates) -> float:
    """Frame ``f`` of camera ``c`` from its image file (and mask file)."""
    image_file = capture.image(f, c)
    img = read_image(image_file)
    mask = None
    mask_file = capture.mask(f, c)
    if mask_file is not None:
        mask = read_image(mask_file, grey=True)
        if mask.shape != img.shape[:2]:
            raise DatasetError(
                f"{mask_file}: mask is {mask.shape[1]}x{mask.shape[0]}, "
                f"expected {img.shape[1]}x{img.shape[0]} like its image"
            )
    plate = None if plates is None else plates[c]
    return _write_frame(writer, capture, cfg, f, c, img, mask, plate, maps, image_file)


def _write_sequence(writer, capture: Capture, cfg, c: int, maps: dict, plates, tick) -> list:
    """Every chosen frame of camera ``c``'s footage, decoded once front to back."""
    from .footage import open_sequence

    shares = []
    plate = None if plates is None else plates[c]
    with open_sequence(capture.sequences[c]) as seq:
        for k, (i, img) in enumerate(seq.frames(capture.frame_range)):
            where = f"{seq.path}: frame {i}"
            shares.append(_write_frame(writer, capture, cfg, k, c, img, None, plate, maps, where))
            tick()
    return shares


def import_dataset(
    src: str | os.PathLike,
    fmt: str,
    out: str | os.PathLike,
    *,
    overwrite: bool = False,
    silhouette: SilhouetteConfig | dict | None = None,
    workers: int | None = None,
    frames: str | range | None = None,
    units: str | float = "auto",
    up: str = "auto",
    fps: float | None = None,
    progress: bool = False,
    report: Callable[[str], None] | None = None,
    background: str | os.PathLike | None = None,
    strict: bool = False,
) -> Path:
    """Import a real capture as a hullsplat data set, in metres with +Y up.

    Writes ``frames/NNNNNN/cam_XX.png`` (8-bit sRGB RGB, undistorted when the calibration
    has distortion), ``cam_XX_mask.png`` (0/255, 255 = object), ``transforms.json`` and, last,
    ``dataset.json`` with the counts, the image size, the frame rate, the source (format and
    folder name, never an absolute path), the silhouette settings and the world transform
    applied (:class:`hull.world.WorldTransform`).

    Parameters
    ----------
    src : path
        Source folder (or file: a ``*_par.txt``, an OpenCV calibration file).
    fmt : str
        A key of :data:`IMPORTERS` (module docstring).
    out : path
        The data-set folder to create. One holding a data set is replaced only with
        ``overwrite``; a folder holding other files is never written into.
    overwrite : bool
        Replace a data set already at ``out``.
    silhouette : SilhouetteConfig, dict or callable, optional
        A whole config, or settings (``{"threshold": 0.1}``, or a function of the default
        config returning the config) applied over the format's own default (given masks for most formats; a dark-backdrop threshold for
        ``middlebury``, whose masks are inverted for ``tum``).
    workers : int, optional
        Threads decoding and encoding images (default: the CPU count, at most 4).
    frames : str or range, optional
        ``START:STOP:STEP`` of the source's frames (default: all).
    units : {"auto", "m", "cm", "mm"} or float
        The calibration's unit (:func:`hull.world.find_world`).
    up : {"auto", "+x", "-x", "+y", "-y", "+z", "-z"}
        The calibration's up axis.
    fps : float, optional
        The frame rate, where the source does not say it (default 30).
    progress : bool
        A progress bar on stderr.
    report : callable, optional
        Called with one-line notes (the world found, skipped files); default: none.
    background : path, optional
        A folder of background plates, ``NAME.*`` per camera (an image, or a video whose
        per-pixel median is the plate); silhouettes are then made by background
        subtraction unless ``silhouette`` says otherwise. Plates beside per-camera footage
        (``background.*``) are found without it.
    strict : bool
        A silhouette covering more than 60 % or less than 0.05 % of its image is an error
        rather than a :class:`~hull.silhouettes.SilhouetteWarning`.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    ValueError
        (:class:`~hull.dataset.DatasetError` for files) with one line naming the file or
        field: unknown format, missing or corrupt image, P of rank below 3, a mask whose
        size differs from its image, counts of images and calibrations that differ, an
        output that may not be written. Nothing is left at ``out`` on error.
    """
    from .world import find_world

    if not isinstance(fmt, str) or fmt not in IMPORTERS:
        raise ValueError(f"format: expected one of {', '.join(IMPORTERS)}, got {fmt!r}")
    if silhouette is not None and not (
        isinstance(silhouette, SilhouetteConfig | dict) or callable(silhouette)
    ):
        raise TypeError(
            f"silhouette: expected a SilhouetteConfig or a dict, got {type(silhouette).__name__}"
        )
    if fps is not None and not (
        isinstance(fps, int | float) and not isinstance(fps, bool) and np.isfinite(fps) and fps > 0
    ):
        raise ValueError(f"--fps: expected a positive frame rate, got {fps!r}")
    note = report or (lambda line: None)
    given_out = Path(out)
    out = given_out.absolute()
    _check_output(out, overwrite)
    capture = read_capture(src, fmt)
    if frames is not None:
        from .footage import parse_frame_range

        chosen = (
            frames if isinstance(frames, range) else parse_frame_range(frames, capture.num_frames)
        )
        capture = select_frames(capture, chosen)
    default = capture.silhouette
    if background is not None and default.method == "mask" and capture.masks is None:
        default = SilhouetteConfig(method="background")
    cfg = _silhouette_config(default, silhouette)
    sizes = {c.shape for c in capture.cameras}
    if len(sizes) > 1:
        first = capture.cameras[0]
        odd = next(i for i, c in enumerate(capture.cameras) if c.shape != first.shape)
        raise DatasetError(
            f"{capture.images[odd]}: image is {capture.cameras[odd].width}x"
            f"{capture.cameras[odd].height}, expected {first.width}x{first.height} like "
            f"{capture.images[0].name} (one image size per data set)"
        )
    if cfg.method == "mask" and capture.masks is None and capture.frame_masks is None:
        where = {
            "pmatrix": "masks/NAME.* or NAME_mask.*",
            "opencv": "masks/NAME.* or NAME_mask.*, or plates backgrounds/NAME.*",
            "d3dgs": "seg/<cam>/",
            "colmap": "masks/NAME.png or masks/NAME.ext.png",
            "nerfstudio": "a mask_path in every entry",
        }.get(fmt, "silhouettes/NAME.*")
        raise DatasetError(
            f"{capture.source}: no masks found (for {fmt}: {where}); give silhouette "
            "settings to make them from the images"
        )
    for line in capture.notes:
        note(line)
    if capture.sequences is not None:
        from .footage import check_sequences, open_sequence

        seqs = [open_sequence(p) for p in capture.sequences]
        try:
            check_sequences(seqs, list(capture.names), capture.frame_range if frames else None)
        finally:
            for seq in seqs:
                seq.close()
    plates = _plates(capture, background, cfg)
    world = find_world(capture.cameras, units, up)
    note(world.summary())
    cameras = [world.apply(c) for c in capture.cameras]
    rate = capture.fps if capture.fps is not None else (fps if fps is not None else 30.0)

    tmp, created = make_staging_folder(out, "importing")
    try:
        writer = DatasetWriter(tmp)
        n, nf = len(cameras), capture.num_frames
        maps = {}
        for c, cam in enumerate(capture.cameras):
            dist = None if capture.distortion is None else capture.distortion[c]
            skew = 0.0 if capture.skew is None else capture.skew[c]
            m = _resample_maps(cam, dist, skew)
            if m is not None:
                maps[c] = m
        threads = workers if workers is not None else min(4, os.cpu_count() or 1)
        bar = None
        if progress and nf * n > 1:
            from tqdm import tqdm

            bar = tqdm(total=nf * n, desc="importing images", unit="image", leave=False)

        def tick():
            if bar is not None:
                bar.update(1)

        def write(job):
            share = _write_view(writer, capture, cfg, *job, maps, plates)
            tick()
            return share

        def write_camera(c):
            return _write_sequence(writer, capture, cfg, c, maps, plates, tick)

        try:
            with ThreadPoolExecutor(max_workers=max(1, threads)) as pool:
                if capture.sequences is not None:
                    shares = np.array(list(pool.map(write_camera, range(n)))).T
                else:
                    jobs = [(f, c) for f in range(nf) for c in range(n)]
                    shares = list(pool.map(write, jobs))
        finally:
            if bar is not None:
                bar.close()
        coverage = np.array(shares).reshape(nf, n)
        _check_coverage(coverage, capture.names, strict, note)
        writer.write_json("transforms.json", transforms_dict(cameras, nf, image_path, mask_path))
        root = capture.source if capture.source.is_dir() else capture.source.parent
        views = []
        for c in range(n):
            view = {"name": capture.names[c], "image": _rel(capture.image(0, c), root)}
            if capture.mask(0, c) is not None:
                view["mask"] = _rel(capture.mask(0, c), root)
            views.append(view)
        source = {"format": fmt, "path": root.resolve().name, "views": views}
        if capture.frame_numbers is not None:
            source["frames"] = list(capture.frame_numbers)
        if capture.source.is_file():
            source["file"] = capture.source.name
        first = cameras[0]
        writer.finalize(
            {
                "num_cameras": n,
                "num_frames": nf,
                "fps": float(rate),
                "width": first.width,
                "height": first.height,
                "source": source,
                "silhouette": cfg.to_dict(),
                "undistorted": capture.distortion is not None,
                **(
                    {}
                    if capture.skew is None
                    else {
                        "skew_removed_px": {
                            name: s
                            for name, s in zip(capture.names, capture.skew, strict=True)
                            if s
                        }
                    }
                ),
                "world": world.to_dict(),
                "mask_coverage": {
                    "min": float(coverage.min()),
                    "max": float(coverage.max()),
                    "per_camera_mean": [float(v) for v in coverage.mean(axis=0)],
                },
            }
        )
        swap_into_place(tmp, out)
    except BaseException:
        shutil.rmtree(created if created is not None else tmp, ignore_errors=True)
        raise
    return given_out


def _plates(capture: Capture, background, cfg: SilhouetteConfig):
    """Per camera the background plate as (H, W, 3) uint8 RGB, or None where the
    silhouettes are not made by background subtraction."""
    from .footage import median_plate

    if cfg.method != "background":
        return None
    if background is not None:
        folder = Path(background)
        if not folder.is_dir():
            raise DatasetError(f"--background: {folder}: expected a folder of plates (NAME.*)")
        paths = []
        for name in capture.names:
            found = _media_in(folder, (name,))
            if found is None:
                raise DatasetError(
                    f"--background: {folder}: no plate for camera {name!r} (expected {name}.*)"
                )
            paths.append(found)
    elif capture.plates is not None:
        paths = list(capture.plates)
    else:
        raise DatasetError(
            f"{capture.source}: the silhouette method is 'background' but no plates were "
            "given (--background FOLDER)"
        )
    plates = []
    for name, cam, path in zip(capture.names, capture.cameras, paths, strict=True):
        plate = median_plate(path)
        if plate.shape[:2] != cam.shape:
            raise DatasetError(
                f"{path}: plate is {plate.shape[1]}x{plate.shape[0]}, expected "
                f"{cam.width}x{cam.height} like camera {name!r}'s footage"
            )
        plates.append(plate)
    return plates


def _check_coverage(coverage: np.ndarray, names, strict: bool, note) -> None:
    """Warn (raise with ``strict``) for each camera whose silhouettes cover more than
    60 % or less than 0.05 % of the image in some frame: a mask inverted, keyed on the
    wrong colour, or a camera that sees nothing of the object."""
    for c, name in enumerate(names):
        hi, lo = float(coverage[:, c].max()), float(coverage[:, c].min())
        what = None
        if hi > 0.60:
            what = f"covers up to {hi:.1%} of the image (inverted? wrong key colour?)"
        elif lo < 0.0005:
            what = f"covers as little as {lo:.3%} of the image (object out of view? plate wrong?)"
        if what is not None:
            line = f"camera {name!r}: its silhouette {what}"
            if strict:
                raise DatasetError(f"{line} (--strict)")
            warnings.warn(line, SilhouetteWarning, stacklevel=3)


def _silhouette_config(default: SilhouetteConfig, given) -> SilhouetteConfig:
    """The format's silhouette config with ``given`` applied: a whole config replaces it,
    a dict of settings changes it (so ``threshold=`` on a ``tum`` import keeps its
    inverted masks)."""
    import dataclasses

    if given is None:
        return default
    if isinstance(given, SilhouetteConfig):
        return given
    if callable(given):
        return given(default)
    names = {f.name for f in dataclasses.fields(SilhouetteConfig)}
    unknown = sorted(set(given) - names)
    if unknown:
        raise ValueError(
            f"--silhouette: unknown setting {unknown[0]!r}; expected one of {', '.join(sorted(names))}"
        )
    return dataclasses.replace(default, **given)
