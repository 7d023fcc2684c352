"""hullsplat's data-set folder: atomic writes, the sha256 manifest, verification, loading.

Layout (DESIGN.md), frame index ``f`` as six digits, camera index ``c`` as two::

    dataset.json                   manifest: schema, recipe, counts, cameras, sha256 of every file
    transforms.json                the rig, nerfstudio-compatible (see :mod:`hull.transforms`)
    frames/{f}/cam_{c}.png         colour image, 8-bit sRGB
    frames/{f}/cam_{c}_mask.png    silhouette, 8-bit, 255 = object
    probe/{f}.exr                  mirror-ball frame, float32 linear RGB (HDR)
    probe/{f}_preview.png          its 8-bit tone-mapped preview
    probe_side/{f}.exr ...         the same ball filmed at once from the side (optional)
    env/{f}.exr                    the environment that lit the frame, lat-long, float32
    gt/{f}/depth.exr ...           ground truth of the virtual view

Every file goes to a temporary name in its folder first and is renamed when complete, so a
crash never leaves a half-written file under its real name; ``dataset.json`` is written
last, so a folder without it is not a finished data set.
"""

from __future__ import annotations

import errno
import functools
import hashlib
import json
import os
import secrets
import shutil
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .camera import Camera

SCHEMA = "hullsplat.dataset/1"

_UMASK = os.umask(0o022)
os.umask(_UMASK)
FILE_MODE = 0o666 & ~_UMASK  # what open() would give; mkstemp's private 0600 is not wanted
MANIFEST = "dataset.json"


class DatasetError(ValueError):
    """A data set on disk is missing, incomplete or inconsistent (the message names the file)."""


def frame_dir(frame: int) -> str:
    return f"frames/{frame:06d}"


def image_path(frame: int, cam: int) -> str:
    return f"{frame_dir(frame)}/cam_{cam:02d}.png"


def mask_path(frame: int, cam: int) -> str:
    return f"{frame_dir(frame)}/cam_{cam:02d}_mask.png"


def probe_path(frame: int) -> str:
    return f"probe/{frame:06d}.exr"


def probe_preview_path(frame: int) -> str:
    return f"probe/{frame:06d}_preview.png"


def probe_side_path(frame: int) -> str:
    """The frame of the probe's second view (:attr:`Probe.side_camera`)."""
    return f"probe_side/{frame:06d}.exr"


def probe_side_preview_path(frame: int) -> str:
    return f"probe_side/{frame:06d}_preview.png"


def env_path(frame: int) -> str:
    return f"env/{frame:06d}.exr"


def gt_path(frame: int, name: str) -> str:
    """Ground truth of the virtual view: ``name`` is e.g. ``depth.exr``, ``mask.png``."""
    return f"gt/{frame:06d}/{name}"


# --------------------------------------------------------------------- files
def sha256_file(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def atomic_write(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """Write a file through ``write(tmp_path)`` and rename it into place.

    The temporary file sits in the same folder and keeps the suffix (writers such as
    OpenEXR and cv2 choose the format by it). On any error it is removed and the error
    propagates; an existing file at ``path`` is replaced only by a complete one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent
    )
    os.close(fd)
    tmp = Path(tmp)
    try:
        write(tmp)
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    return atomic_write(path, lambda p: p.write_bytes(data))


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an 8-bit image: (H, W) grey or (H, W, 3) RGB uint8 (deterministic)."""
    import cv2

    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise ValueError(f"image: expected uint8 (H, W) or (H, W, 3), got {img.dtype} {img.shape}")
    if img.ndim == 3:
        img = img[..., ::-1]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img), [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise ValueError("image: PNG encoding failed")
    return buf.tobytes()


def read_png(path: str | os.PathLike, *, grey: bool = False) -> np.ndarray:
    """Read an 8-bit image: (H, W) uint8 if ``grey`` else (H, W, 3) uint8 RGB.

    Raises :class:`DatasetError` naming the file when it is missing or cannot be decoded.
    """
    import cv2

    from hullsplat.fsio import imread, why_not_a_file

    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: {why_not_a_file(path)}")

    img = imread(path, cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_COLOR)
    if img is None:
        raise DatasetError(f"{path}: not a readable image (corrupt or unknown format)")
    return img if grey else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _srgb_decode(x: np.ndarray) -> np.ndarray:
    """sRGB values in [0, 1] (float32) -> linear float32 (IEC 61966-2-1)."""
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


# (256, 1) float32: the linear value of every 8-bit sRGB code
_SRGB_LUT = _srgb_decode(np.arange(256, dtype=np.float32) / np.float32(255.0)).reshape(256, 1)


def srgb_to_linear(image: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """(..., 3) uint8 sRGB -> float32 linear RGB in [0, 1] (IEC 61966-2-1).

    8-bit input goes through a 256-entry table (``cv2.LUT``: the same numbers as the
    formula, several times faster); ``out`` (float32, the input's shape, C-contiguous)
    receives them when given. Other dtypes are read as codes 0..255 through the formula.
    """
    a = np.asarray(image)
    if a.dtype != np.uint8 or a.size == 0:
        return _srgb_decode(np.asarray(a, dtype=np.float32) / 255.0)
    import cv2

    src = np.ascontiguousarray(a).reshape(-1, 1)
    if out is None:
        return cv2.LUT(src, _SRGB_LUT).reshape(a.shape)
    if out.shape != a.shape or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise ValueError(
            f"out: expected a C-contiguous float32 array of shape {a.shape}, got {out.dtype} {out.shape}"
        )
    cv2.LUT(src, _SRGB_LUT, dst=out.reshape(-1, 1))
    return out


def linear_to_srgb8(image: np.ndarray) -> np.ndarray:
    """(..., 3) float linear RGB -> uint8 sRGB, values clipped to [0, 1] first (NaN -> 0).

    The codes of the IEC 61966-2-1 formula in float32, rounded half to even, found through
    tables (:func:`srgb_tables`) rather than a power per sample: the same numbers, about
    ten times faster.
    """
    from ._kernels import srgb8_encode

    x = np.ascontiguousarray(image, dtype=np.float32)
    out = np.empty(x.shape, np.uint8)
    start, thresholds, _ = srgb_tables()
    srgb8_encode(x.reshape(-1), start, thresholds, out.reshape(-1))
    return out


def _srgb8_formula(x: np.ndarray) -> np.ndarray:
    x = np.clip(np.asarray(x, dtype=np.float32), 0.0, 1.0)
    y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(y * 255.0).astype(np.uint8)


@functools.cache
def srgb_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tables of the sRGB encoding kernels (:mod:`hull._kernels.srgb`), made once.

    Returns
    -------
    start_code : (65536,) uint8
        The 8-bit code of ``k / 65536``.
    thresholds : (257,) float32
        The smallest float32 value of each code 1..255 (the formula is monotonic), found
        by bisection over the float32 bit patterns of [0, 1]; ``-inf`` and ``+inf`` at
        the ends.
    display : (65537,) float64
        The power piece of the encoding, ``1.055 x^(1/2.4) - 0.055`` in float64, at
        ``k / 65536``; linearly interpolated above the linear piece (x > 0.0031308) it is
        within 1e-7 of the formula.
    """
    from ._kernels import SRGB_TABLE_STEPS as n

    grid = np.arange(n + 1, dtype=np.float64) / n
    start = _srgb8_formula(grid[:n].astype(np.float32))
    codes = np.arange(1, 256)
    lo = np.zeros(255, np.int64)  # bits of 0.0: code 0
    hi = np.full(255, np.float32(1.0).view(np.int32), np.int64)  # bits of 1.0: code 255
    while np.any(hi - lo > 1):
        mid = (lo + hi) // 2
        up = _srgb8_formula(mid.astype(np.int32).view(np.float32)) >= codes
        hi = np.where(up, mid, hi)
        lo = np.where(up, lo, mid)
    thresholds = np.concatenate([[-np.inf], hi.astype(np.int32).view(np.float32), [np.inf]]).astype(
        np.float32
    )
    return start, thresholds, 1.055 * grid ** (1 / 2.4) - 0.055


def dumps_json(obj) -> str:
    """Deterministic JSON: sorted keys, two-space indent, trailing newline."""
    return json.dumps(obj, indent=2, sort_keys=True) + "\n"


# ------------------------------------------------------------ staging folders
def outermost_missing(folder: str | os.PathLike) -> Path | None:
    """The outermost ancestor of ``folder`` (itself included) that does not exist, or None."""
    folder = Path(folder)
    missing = None
    for p in (folder, *folder.parents):
        if p.exists():
            break
        missing = p
    return missing


def make_staging_folder(out: str | os.PathLike, tag: str = "staging") -> tuple[Path, Path | None]:
    """A fresh folder ``.NAME.TAG-XXXXXXXX`` beside ``out`` (the same file system, so that
    :func:`swap_into_place` can rename it into place).

    Returns it and the outermost ancestor this call had to create (None if none), so that a
    failed write can remove everything it made. Raises :class:`DatasetError` naming ``out``
    where the folder cannot be made there.
    """
    out = Path(out)
    parent = out.parent
    created = outermost_missing(parent)
    try:
        parent.mkdir(parents=True, exist_ok=True)
        for _ in range(100):
            tmp = parent / f".{out.name}.{tag}-{secrets.token_hex(4)}"
            try:
                tmp.mkdir()  # mode 0o777 less the umask, like any folder the user makes
                return tmp, created
            except FileExistsError:
                continue
        raise FileExistsError(f"{parent}: cannot find a free temporary name")
    except OSError as e:
        if created is not None:
            shutil.rmtree(created, ignore_errors=True)
        raise DatasetError(f"{out}: cannot write there ({e.strerror or e})") from None


@functools.cache
def _renameat2():
    """libc's ``renameat2`` (Linux, glibc >= 2.28) through ctypes, or None."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


def _exchange(a: Path, b: Path) -> bool:
    """Swap the folders ``a`` and ``b`` in one atomic step (``RENAME_EXCHANGE``); False
    where the system or the file system cannot."""
    import ctypes

    fn = _renameat2()
    if fn is None:
        return False
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.EPERM):
        return False
    raise OSError(err, os.strerror(err), str(b))


def swap_into_place(tmp: str | os.PathLike, out: str | os.PathLike) -> None:
    """Move the finished folder ``tmp`` to ``out``, replacing what is there.

    Where ``out`` exists the two are exchanged in one atomic step where the system can
    (Linux's ``renameat2``), then the old one is removed: a process killed at any moment
    leaves ``out`` either the old folder or the new one, whole. Elsewhere the old folder is
    first renamed to ``.NAME.replaced-PID`` (:func:`restore_replaced` puts it back after a
    kill between the two renames).
    """
    tmp, out = Path(tmp), Path(out)
    if not os.path.lexists(out):
        os.rename(tmp, out)
        return
    if out.is_dir() and not out.is_symlink() and _exchange(tmp, out):
        shutil.rmtree(tmp, ignore_errors=True)  # tmp now holds the old folder
        return
    old = out.parent / f".{out.name}.replaced-{os.getpid()}"
    os.rename(out, old)
    try:
        os.rename(tmp, out)
    except OSError:
        os.rename(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)


def restore_replaced(out: str | os.PathLike) -> Path | None:
    """Where ``out`` is missing but a ``.NAME.replaced-PID`` folder of :func:`swap_into_place`
    is there (a process killed between its two renames), rename the newest back to ``out``.

    Only for a caller that knows nobody else is writing ``out`` (e.g. one holding a lock).
    Returns the folder put back, or None.
    """
    import glob

    out = Path(out)
    if os.path.lexists(out):
        return None
    found = [
        p
        for p in out.parent.glob(f".{glob.escape(out.name)}.replaced-*")
        if p.is_dir() and not p.is_symlink()
    ]
    if not found:
        return None
    newest = max(found, key=lambda p: p.stat().st_mtime)
    os.rename(newest, out)
    return newest


def is_temporary(name: str) -> bool:
    """Whether a file name is that of an interrupted atomic write (``.NAME.*.tmp.EXT``)."""
    return name.startswith(".") and ".tmp" in name


def carry_over(old: str | os.PathLike, new: str | os.PathLike, own: set[str]) -> list[str]:
    """Hard-link into the folder ``new`` the files of ``old`` that are not its writer's own.

    Every file under ``old`` is carried, at the same relative path, except those in ``own``
    (relative POSIX paths), those ``new`` already has (the new file wins) and temporary
    files of interrupted writes. Symbolic links are copied as links (not followed), a file
    system without hard links gets copies, and folders are made as needed (empty ones too).
    ``old`` itself is not changed. Returns the relative paths carried, sorted.
    """
    old, new = Path(old), Path(new)
    carried = []
    for dirpath, dirnames, filenames in os.walk(old):
        here = Path(dirpath)
        rel_dir = here.relative_to(old).as_posix()
        links = [d for d in dirnames if (here / d).is_symlink()]
        dirnames[:] = sorted(d for d in dirnames if d not in links)
        if rel_dir != "." and not dirnames and not filenames and not links:
            if not os.path.lexists(new / rel_dir):
                (new / rel_dir).mkdir(parents=True, exist_ok=True)
            continue
        for name in sorted((*filenames, *links)):
            rel = name if rel_dir == "." else f"{rel_dir}/{name}"
            if rel in own or is_temporary(name):
                continue
            src, dst = here / name, new / rel
            if os.path.lexists(dst):
                continue
            try:
                dst.parent.mkdir(parents=True, exist_ok=True)
            except (FileExistsError, NotADirectoryError):
                continue  # the new set has a file where this one's folder was: it wins
            if src.is_symlink():
                os.symlink(os.readlink(src), dst)
            else:
                try:
                    os.link(src, dst)
                except OSError:
                    shutil.copy2(src, dst)
            carried.append(rel)
    return sorted(carried)


# -------------------------------------------------------------------- writer
class DatasetWriter:
    """Writes one data-set folder file by file and the manifest last.

    Parameters
    ----------
    root : path
        The data-set folder. It is created if absent.
    overwrite : bool
        A folder that already holds a data set (has ``dataset.json``) is refused unless
        this is set. With it, the old manifest is removed first (the folder stops
        claiming to be complete) and files the new manifest does not list are deleted
        by :meth:`finalize`.
    staged : bool
        Write into a fresh folder beside ``root`` instead (``.NAME.writing-XXXXXXXX``,
        :attr:`root` while writing) and put it in place only in :meth:`finalize`
        (:func:`swap_into_place`): until then a data set already at ``root`` stays whole
        and valid, whatever happens to this process. Files of that folder which its
        manifest does not list (a user's own) are carried into the new one
        (:func:`carry_over`). :meth:`abort` removes the staging folder.

    Attributes
    ----------
    root : Path
        Where the files are written (the staging folder while ``staged`` and unfinished).
    target : Path
        The data-set folder asked for.
    """

    def __init__(self, root: str | os.PathLike, *, overwrite: bool = False, staged: bool = False):
        self.root = self.target = Path(root)
        self.staged = staged
        self._created = None
        if self.root.exists() and not self.root.is_dir():
            raise DatasetError(f"{self.root}: exists and is not a folder")
        manifest = self.root / MANIFEST
        if manifest.exists() and not overwrite:
            raise DatasetError(
                f"{self.root}: already holds a data set ({MANIFEST}); use --overwrite to replace it"
            )
        self.files: dict[str, str] = {}
        self._replaced: set[str] = set()
        if staged:
            if manifest.exists():
                try:
                    self._replaced = set(read_manifest(self.target)["files"])
                except DatasetError:
                    pass
            self.root, self._created = make_staging_folder(self.target, "writing")
            return
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            probe = self.root / f".write-test-{os.getpid()}"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as e:
            raise DatasetError(f"{self.root}: cannot write there ({e.strerror})") from None
        # Files of the data set being replaced: finalize() removes those the new one lacks.
        # Nothing else in the folder is ever deleted (a user's own files stay).
        if manifest.exists():
            try:
                self._replaced = set(read_manifest(self.root)["files"])
            except DatasetError:
                pass
            manifest.unlink()

    def path(self, relpath: str) -> Path:
        return self.root / relpath

    def write_file(self, relpath: str, write: Callable[[Path], None]) -> str:
        """Write ``relpath`` atomically through ``write(tmp_path)``; returns its sha256."""
        dest = atomic_write(self.root / relpath, write)
        digest = sha256_file(dest)
        self.files[relpath] = digest
        return digest

    def write_bytes(self, relpath: str, data: bytes) -> str:
        atomic_write_bytes(self.root / relpath, data)
        digest = hashlib.sha256(data).hexdigest()
        self.files[relpath] = digest
        return digest

    def write_png(self, relpath: str, image: np.ndarray) -> str:
        """``image``: (H, W) or (H, W, 3) uint8, RGB order."""
        return self.write_bytes(relpath, encode_png(image))

    def write_json(self, relpath: str, obj) -> str:
        return self.write_bytes(relpath, dumps_json(obj).encode())

    def finalize(self, manifest: dict) -> Path:
        """Write ``dataset.json`` (``manifest`` plus schema and file hashes) and prune stale files.

        Stale files are those of a replaced data set that the new one does not list, and
        temporary files of interrupted writes (``.NAME.*.tmp.EXT``); folders left empty go too.
        """
        body = dict(manifest)
        body["schema"] = SCHEMA
        body["files"] = dict(sorted(self.files.items()))
        for rel in sorted(self._replaced - set(self.files)):
            (self.root / rel).unlink(missing_ok=True)
        for path in sorted(self.root.rglob(".*.tmp*")):
            if path.is_file() and path.name.startswith(".") and ".tmp" in path.name:
                path.unlink()
        for path in sorted(self.root.rglob("*"), reverse=True):
            if path.is_dir() and not any(path.iterdir()):
                path.rmdir()
        written = atomic_write_bytes(self.root / MANIFEST, dumps_json(body).encode())
        if not self.staged or self.root == self.target:
            return written
        if self.target.is_dir():  # a user's own files stay; the old data set's go
            carry_over(self.target, self.root, self._replaced | {MANIFEST})
        swap_into_place(self.root, self.target)
        self.root = self.target
        return self.target / MANIFEST

    def abort(self) -> None:
        """Remove what a ``staged`` writer has written (a data set at ``target`` is untouched)."""
        if self.staged and self.root != self.target:
            shutil.rmtree(self._created or self.root, ignore_errors=True)
            self.root = self.target


# ---------------------------------------------------------------- reading
def read_manifest(root: str | os.PathLike) -> dict:
    root = Path(root)
    path = root / MANIFEST
    if not root.is_dir():
        raise DatasetError(f"{root}: no such data-set folder")
    if not path.is_file():
        raise DatasetError(f"{path}: missing (not a finished hullsplat data set)")
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(manifest, dict) or manifest.get("schema") != SCHEMA:
        got = manifest.get("schema") if isinstance(manifest, dict) else type(manifest).__name__
        raise DatasetError(f"{path}: expected schema {SCHEMA!r}, got {got!r}")
    if not isinstance(manifest.get("files"), dict):
        raise DatasetError(f"{path}: field 'files' missing or not a mapping")
    return manifest


@dataclass(frozen=True)
class VerifyReport:
    """What :func:`verify_dataset` found: relative paths, sorted."""

    missing: list[str] = field(default_factory=list)
    changed: list[str] = field(default_factory=list)
    unlisted: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not (self.missing or self.changed)

    def summary(self) -> str:
        parts = []
        if self.missing:
            parts.append(f"missing: {', '.join(self.missing)}")
        if self.changed:
            parts.append(f"changed: {', '.join(self.changed)}")
        return "; ".join(parts) if parts else "ok"


def verify_dataset(root: str | os.PathLike) -> VerifyReport:
    """Re-hash every file the manifest lists and name the missing and changed ones.

    Files present but not listed are reported as ``unlisted`` (they do not fail verification).
    """
    root = Path(root)
    manifest = read_manifest(root)
    missing, changed = [], []
    for rel, digest in sorted(manifest["files"].items()):
        path = root / rel
        if not path.is_file():
            missing.append(rel)
        elif sha256_file(path) != digest:
            changed.append(rel)
    listed = set(manifest["files"]) | {MANIFEST}
    unlisted = sorted(
        p.relative_to(root).as_posix()
        for p in root.rglob("*")
        if p.is_file() and p.relative_to(root).as_posix() not in listed
    )
    return VerifyReport(missing, changed, unlisted)


@dataclass(frozen=True)
class Probe:
    """The mirror-ball rig: the probe camera and the ball it films.

    Attributes
    ----------
    camera : Camera
        The probe camera, in world coordinates (its rotation orients the environment).
    center : (3,) float64
        Ball centre, world coordinates, metres.
    radius : float
        Ball radius, metres.
    side_camera : Camera or None
        A second camera filming the same ball at the same time (``probe_side/``), or None.
    """

    camera: Camera
    center: np.ndarray
    radius: float
    side_camera: Camera | None = None

    def to_dict(self) -> dict:
        out = {
            "camera": self.camera.to_dict(),
            "center": list(map(float, self.center)),
            "radius": float(self.radius),
        }
        if self.side_camera is not None:
            out["side_camera"] = self.side_camera.to_dict()
        return out

    @classmethod
    def from_dict(cls, d: dict, where: str = "probe") -> Probe:
        for key in ("camera", "center", "radius"):
            if key not in d:
                raise DatasetError(f"{where}: missing field {key!r}")
        side = d.get("side_camera")
        return cls(
            Camera.from_dict(d["camera"], f"{where}.camera"),
            np.asarray(d["center"], float),
            float(d["radius"]),
            None if side is None else Camera.from_dict(side, f"{where}.side_camera"),
        )


class MaskWarning(UserWarning):
    """Every camera's mask of a frame is all background or all object."""


def _count(manifest: dict, key: str, where, default: int | None = None) -> int:
    """``manifest[key]`` as an integer >= 1 (an integral float too; not a bool), else
    :class:`DatasetError` naming ``where`` and ``key``."""
    v = manifest.get(key, default)
    integral = isinstance(v, int) or (isinstance(v, float) and v.is_integer())
    if isinstance(v, bool) or not integral or v < 1:
        raise DatasetError(f"{where}: {key}: expected an integer >= 1, got {v!r}")
    return int(v)


def frame_files(ds: Dataset, frame: int) -> list[str]:
    """The files the manifest lists for ``frame`` (relative paths, sorted): its images,
    masks, probe frame (of each view), environment and ground truth."""
    prefixes = (
        f"{frame_dir(frame)}/",
        f"probe/{frame:06d}",
        f"probe_side/{frame:06d}",
        f"env/{frame:06d}",
        f"gt/{frame:06d}/",
    )
    return sorted(rel for rel in ds.manifest["files"] if rel.startswith(prefixes))


def check_frame_files(ds: Dataset, frames) -> None:
    """Re-hash the files of ``frames`` (:func:`frame_files`) against the manifest before
    they are read; a changed or missing one raises :class:`DatasetError` naming it.

    The manifest records hashes, not sizes, so the hash is the check: on the tiny data set
    a frame's 9 files (88 kB) hash in about 0.15 ms against 0.6 ms to decode its images and
    masks (and far more to relight it).
    """
    for f in frames:
        for rel in frame_files(ds, f):
            path = ds.root / rel
            if not path.is_file():
                from hullsplat.fsio import why_not_a_file

                why = why_not_a_file(path)
                why = "missing" if why == "file not found" else why
                raise DatasetError(f"{path}: {why} (listed in {ds.root / MANIFEST})")
            if sha256_file(path) != ds.manifest["files"][rel]:
                raise DatasetError(
                    f"{path}: changed since the data set was written (its sha256 differs from "
                    f"{ds.root / MANIFEST}'s); regenerate or re-import it"
                )


class Dataset:
    """A finished data set, opened for reading (files are read on demand).

    Attributes
    ----------
    root : Path
    manifest : dict
        The parsed ``dataset.json``.
    cameras : list[Camera]
        The capture rig, from ``transforms.json``.
    num_frames : int
    virtual_camera : Camera or None
    probe : Probe or None
    """

    def __init__(self, root: str | os.PathLike):
        from .transforms import read_transforms

        self.root = Path(root)
        self.manifest = read_manifest(self.root)
        self.cameras = read_transforms(self.root / "transforms.json").cameras
        m = self.manifest
        where = self.root / MANIFEST
        self.num_frames = _count(m, "num_frames", where, default=1)
        if "num_cameras" in m and _count(m, "num_cameras", where) != len(self.cameras):
            raise DatasetError(
                f"{where}: num_cameras: {m['num_cameras']} disagrees with the "
                f"{len(self.cameras)} cameras of {self.root / 'transforms.json'}"
            )
        fps = m.get("fps")
        if fps is not None and (
            isinstance(fps, bool) or not isinstance(fps, int | float) or not 0 < fps < 1e6
        ):
            raise DatasetError(f"{where}: fps: expected a frame rate > 0, got {fps!r}")
        self.virtual_camera = (
            Camera.from_dict(m["virtual_camera"], f"{self.root / MANIFEST}: virtual_camera")
            if m.get("virtual_camera")
            else None
        )
        self.probe = (
            Probe.from_dict(m["probe"], f"{self.root / MANIFEST}: probe")
            if m.get("probe")
            else None
        )

    @property
    def num_cameras(self) -> int:
        return len(self.cameras)

    def has(self, relpath: str) -> bool:
        return relpath in self.manifest["files"]

    def _check_frame(self, frame: int) -> None:
        if not 0 <= frame < self.num_frames:
            raise DatasetError(f"{self.root}: frame {frame} out of range 0..{self.num_frames - 1}")

    def images(self, frame: int) -> np.ndarray:
        """(N, H, W, 3) float32 linear RGB of every camera at ``frame``."""
        self._check_frame(frame)
        shapes = {c.shape for c in self.cameras}
        if len(shapes) != 1:
            return np.stack(
                [
                    srgb_to_linear(self._read_sized(image_path(frame, c), c))
                    for c in range(self.num_cameras)
                ]
            )
        out = np.empty((self.num_cameras, *shapes.pop(), 3), np.float32)
        for c in range(self.num_cameras):
            srgb_to_linear(self._read_sized(image_path(frame, c), c), out=out[c])
        return out

    def masks(self, frame: int) -> np.ndarray:
        """(N, H, W) bool silhouettes of every camera at ``frame`` (True = object)."""
        self._check_frame(frame)
        masks = np.stack(
            [
                self._read_sized(mask_path(frame, c), c, grey=True) > 127
                for c in range(self.num_cameras)
            ]
        )
        flat = masks.reshape(len(masks), -1)
        if flat.size and (not flat.any() or flat.all()):
            import warnings

            what = "background (0)" if not flat.any() else "object (255)"
            warnings.warn(
                MaskWarning(
                    f"{self.root / frame_dir(frame)}: the masks of all {len(masks)} cameras "
                    f"are all {what}: no silhouette to carve the object from"
                ),
                stacklevel=2,
            )
        return masks

    def _read_sized(self, rel: str, cam: int, grey: bool = False) -> np.ndarray:
        img = read_png(self.root / rel, grey=grey)
        c = self.cameras[cam]
        if img.shape[:2] != c.shape:
            raise DatasetError(
                f"{self.root / rel}: expected {c.width}x{c.height} to match camera {cam}, "
                f"got {img.shape[1]}x{img.shape[0]}"
            )
        return img
