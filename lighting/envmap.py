"""Lat-long environment maps: the one map format every other converts to (DESIGN.md).

A map is H x 2H. Row 0 is +Y (up). A unit direction d maps to
``theta = arccos(d.y)``, ``phi = atan2(d.x, -d.z)``; column ``u = (phi / 2 pi + 0.5) W``,
row ``v = theta / pi * H``, in continuous image coordinates whose pixel *edges* are at
integers (texel ``(i, j)`` covers ``[j, j+1) x [i, i+1)``, so its centre is at ``j + 0.5``).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np


def direction_to_latlong(d: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Continuous map coordinates of unit directions.

    Parameters
    ----------
    d : (..., 3) float
        Unit directions (world).
    width, height : int
        Map size (width = 2 * height).

    Returns
    -------
    u, v : (...,) float64
        Column and row, texel edges at integers: u in [0, W), v in [0, H].
    """
    d = np.asarray(d, dtype=np.float64)
    theta = np.arccos(np.clip(d[..., 1], -1.0, 1.0))
    phi = np.arctan2(d[..., 0], -d[..., 2])
    u = (phi / (2 * np.pi) + 0.5) * width
    v = theta / np.pi * height
    return np.mod(u, width), v


def latlong_to_direction(u: np.ndarray, v: np.ndarray, width: int, height: int) -> np.ndarray:
    """Unit directions (..., 3) float64 of continuous map coordinates (inverse of the above)."""
    phi = (np.asarray(u, dtype=np.float64) / width - 0.5) * 2 * np.pi
    theta = np.asarray(v, dtype=np.float64) / height * np.pi
    st = np.sin(theta)
    return np.stack([st * np.sin(phi), np.cos(theta), -st * np.cos(phi)], axis=-1)


def texel_directions(height: int) -> np.ndarray:
    """(H, 2H, 3) float64 — the direction of every texel centre of an H x 2H map."""
    width = 2 * height
    v, u = np.mgrid[0:height, 0:width].astype(np.float64) + 0.5
    return latlong_to_direction(u, v, width, height)


def texel_solid_angles(height: int) -> np.ndarray:
    """(H, 2H) float64 — solid angle of every texel in steradians; they sum to 4 pi."""
    width = 2 * height
    edges = np.arange(height + 1) * np.pi / height
    band = (np.cos(edges[:-1]) - np.cos(edges[1:])) * (2 * np.pi / width)
    return np.repeat(band[:, None], width, axis=1)


@dataclass(frozen=True, eq=False)
class EnvironmentMap:
    """An HDR lat-long environment map.

    Attributes
    ----------
    data : (H, 2H, 3) float32
        Linear RGB radiance.
    """

    data: np.ndarray

    def __post_init__(self):
        data = np.asarray(self.data, dtype=np.float32)
        if (
            data.ndim != 3
            or data.shape[2] != 3
            or data.shape[1] != 2 * data.shape[0]
            or data.shape[0] < 1
        ):
            raise ValueError(f"data: expected a lat-long map of shape (H, 2H, 3), got {data.shape}")
        if not np.all(np.isfinite(data)):
            raise ValueError("data: expected finite radiance, got NaN or Inf")
        if data.min() < 0:
            raise ValueError(f"data: expected non-negative radiance, got a minimum of {data.min()}")
        data = np.ascontiguousarray(data)
        data.setflags(write=False)
        object.__setattr__(self, "data", data)

    @property
    def height(self) -> int:
        return self.data.shape[0]

    @property
    def width(self) -> int:
        return self.data.shape[1]

    def solid_angles(self) -> np.ndarray:
        """(H, W) float64 steradians per texel."""
        return texel_solid_angles(self.height)

    def directions(self) -> np.ndarray:
        """(H, W, 3) float64 texel-centre directions."""
        return texel_directions(self.height)

    def lookup(self, d: np.ndarray) -> np.ndarray:
        """Bilinear radiance in directions ``d``: (..., 3) unit float -> (..., 3) float32.

        Wraps around in longitude and clamps at the poles.
        """
        u, v = direction_to_latlong(d, self.width, self.height)
        x = u - 0.5
        y = np.clip(v - 0.5, 0.0, self.height - 1.0)
        x0 = np.floor(x).astype(np.int64)
        y0 = (
            np.minimum(np.floor(y).astype(np.int64), self.height - 2)
            if self.height > 1
            else np.zeros_like(x0)
        )
        fx = (x - x0)[..., None]
        fy = (y - y0)[..., None] if self.height > 1 else np.zeros_like(fx)
        y1 = np.minimum(y0 + 1, self.height - 1)
        xa = np.mod(x0, self.width)
        xb = np.mod(x0 + 1, self.width)
        m = self.data
        top = m[y0, xa] * (1 - fx) + m[y0, xb] * fx
        bot = m[y1, xa] * (1 - fx) + m[y1, xb] * fx
        return (top * (1 - fy) + bot * fy).astype(np.float32)

    def rotated_y(self, angle_rad: float) -> EnvironmentMap:
        """The map turned about +Y by ``angle_rad``, right-handed (bilinear resampling).

        A light at longitude phi = atan2(x, -z) moves to phi - angle (the rotation takes
        +X toward -Z); the same as ``rotated(R_y(angle))``.
        """
        d = self.directions()
        c, s = np.cos(-angle_rad), np.sin(-angle_rad)
        # Sample the source at the direction rotated back.
        rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        return EnvironmentMap(self.lookup(d @ rot.T))

    def turned_y(self, angle_rad: float) -> EnvironmentMap:
        """The map turned about +Y by ``angle_rad``, right-handed: as :meth:`rotated_y`, by
        shifting whole columns.

        A turn about +Y moves every texel along its row only, by ``angle / 2 pi x W``
        columns: a whole number of columns is an exact, lossless shift (``np.roll``),
        anything else is linear interpolation between the two nearest shifts (what the
        bilinear lookup of :meth:`rotated_y` gives too, up to rounding). Positive angles
        are counter-clockwise seen from above (+Y): a light at longitude phi moves to
        phi - angle. About 0.6 ms for a 512 x 1024 map (:meth:`rotated_y`: ~180 ms).
        """
        angle = float(angle_rad)
        if not np.isfinite(angle):
            raise ValueError(f"angle_rad: expected a finite angle, got {angle_rad!r}")
        shift = (angle / (2 * np.pi) * self.width) % self.width  # new[:, j] = old[:, j + shift]
        whole = int(np.floor(shift))
        frac = shift - whole
        if abs(frac - round(frac)) < 1e-9:  # a whole number of columns (to rounding)
            return EnvironmentMap(np.roll(self.data, -(whole + round(frac)), axis=1))
        lo = np.roll(self.data, -whole, axis=1)
        hi = np.roll(self.data, -whole - 1, axis=1)
        return EnvironmentMap(lo * np.float32(1 - frac) + hi * np.float32(frac))

    def rotated(self, rotation: np.ndarray) -> EnvironmentMap:
        """The environment turned by the rotation matrix ``rotation`` (bilinear resampling).

        A light seen in direction d is seen in direction ``rotation @ d`` afterwards:
        ``new(d) = old(rotation.T @ d)``.

        Parameters
        ----------
        rotation : (3, 3) float
            Proper rotation (orthonormal, determinant +1).
        """
        rot = _check_rotation(rotation, "rotation")
        return EnvironmentMap(self.lookup(self.directions() @ rot))

    def downsampled(self, height: int) -> EnvironmentMap:
        """The map averaged down to ``height`` x 2 ``height``, weighted by solid angle.

        Each coarse texel is the solid-angle-weighted mean of the fine texels it overlaps
        (fractional overlaps counted exactly), so the integral of radiance over any coarse
        texel, and over the sphere, is kept.
        """
        return EnvironmentMap(resample_latlong(self.data, height))

    def total_power(self) -> np.ndarray:
        """(3,) float64: the integral of radiance over the sphere (W m^-2 sr^0, RGB)."""
        return np.einsum("hw,hwc->c", self.solid_angles(), self.data.astype(np.float64))


def _check_rotation(rotation, name: str) -> np.ndarray:
    rot = np.asarray(rotation, dtype=np.float64)
    if rot.shape != (3, 3) or not np.all(np.isfinite(rot)):
        raise ValueError(f"{name}: expected a finite (3, 3) rotation matrix, got shape {rot.shape}")
    if np.abs(rot @ rot.T - np.eye(3)).max() > 1e-5 or np.linalg.det(rot) < 0:
        raise ValueError(f"{name}: expected an orthonormal matrix with determinant +1")
    return rot


def check_radiance(data, name: str) -> np.ndarray:
    """``data`` as float32, or ValueError naming ``name`` if it holds NaN, Inf or negatives."""
    arr = np.asarray(data, dtype=np.float32)
    bad_nan = int(np.isnan(arr).sum())
    bad_inf = int(np.isinf(arr).sum())
    if bad_nan or bad_inf:
        raise ValueError(
            f"{name}: expected finite radiance, got {bad_nan} NaN and {bad_inf} Inf values"
        )
    neg = int((arr < 0).sum())
    if neg:
        raise ValueError(
            f"{name}: expected non-negative radiance, got {neg} negative values (minimum {arr.min():.4g})"
        )
    return arr


def _overlap_matrix(src_edges: np.ndarray, dst_edges: np.ndarray) -> np.ndarray:
    """(n_dst, n_src) lengths of the overlaps of 1-D intervals given by their edges."""
    lo = np.maximum(dst_edges[:-1, None], src_edges[None, :-1])
    hi = np.minimum(dst_edges[1:, None], src_edges[None, 1:])
    return np.maximum(hi - lo, 0.0)


def resample_latlong(data: np.ndarray, height: int) -> np.ndarray:
    """Area-weighted resampling of a lat-long map (H, 2H, C) to (height, 2 height, C).

    Separable: rows are weighted by their overlap in cos(theta) (the exact solid angle of a
    latitude band), columns by their overlap in longitude. Works for any pair of sizes
    (coarser: averaging; finer: piecewise-constant, power kept).

    Returns
    -------
    (height, 2 height, C) float32
    """
    data = np.asarray(data)
    if data.ndim != 3 or data.shape[1] != 2 * data.shape[0]:
        raise ValueError(f"data: expected a lat-long map of shape (H, 2H, C), got {data.shape}")
    height = int(height)
    if height < 1:
        raise ValueError(f"height: expected a positive integer, got {height}")
    h = data.shape[0]
    if height == h:
        return np.asarray(data, np.float32).copy()
    # Rows: weights are the overlaps of [cos(theta_lo), cos(theta_hi)] intervals (sign flipped
    # so edges increase), columns the overlaps of longitude intervals.
    src_r = -np.cos(np.arange(h + 1) * np.pi / h)
    dst_r = -np.cos(np.arange(height + 1) * np.pi / height)
    wr = _overlap_matrix(src_r, dst_r)
    wr /= wr.sum(axis=1, keepdims=True)
    src_c = np.arange(2 * h + 1) / (2 * h)
    dst_c = np.arange(2 * height + 1) / (2 * height)
    wc = _overlap_matrix(src_c, dst_c)
    wc /= wc.sum(axis=1, keepdims=True)
    d64 = data.astype(np.float64)
    out = np.einsum("ri,ijc->rjc", wr, d64)
    out = np.einsum("cj,rjk->rck", wc, out)
    return out.astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Other map formats.
#
# The probe frame of angular and mirror-ball maps (Debevec's light-probe convention): +Z points
# from the probe toward the camera that photographed it, +X to the camera's right and +Y up.
# The image centre shows +Z (the camera's own reflection), the rim shows -Z.


def angular_directions(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Probe-frame direction of every pixel centre of a ``size`` x ``size`` angular map.

    Debevec's angular map: with u, v in [-1, 1] (u right, v up) and r = sqrt(u^2 + v^2),
    the pixel shows the direction at angle pi r from +Z, at azimuth atan2(v, u).

    Returns
    -------
    directions : (size, size, 3) float64
        Unit vectors (probe frame); zero outside the disc.
    inside : (size, size) bool
        r <= 1.
    """
    c = (np.arange(size) + 0.5) / size * 2 - 1
    u = c[None, :].repeat(size, 0)
    v = -c[:, None].repeat(size, 1)
    r = np.hypot(u, v)
    inside = r <= 1
    theta = np.pi * np.minimum(r, 1)
    s = np.where(r > 1e-12, np.sin(theta) / np.maximum(r, 1e-12), np.pi)
    d = np.stack([u * s, v * s, np.cos(theta)], axis=-1)
    d[~inside] = 0
    return d, inside


def direction_to_angular(d: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Continuous pixel coordinates (x, y), edges at integers, of probe-frame directions."""
    d = np.asarray(d, np.float64)
    rxy = np.hypot(d[..., 0], d[..., 1])
    r = np.arccos(np.clip(d[..., 2], -1, 1)) / np.pi
    scale = np.where(rxy > 1e-12, r / np.maximum(rxy, 1e-12), 0.0)
    u, v = d[..., 0] * scale, d[..., 1] * scale
    return (u + 1) / 2 * size, (1 - v) / 2 * size


def _bilinear(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``image`` (H, W, C) at continuous coordinates (edges at integers),
    clamped at the borders. Returns (..., C) float32."""
    import cv2

    shape = np.shape(x)
    n = int(np.prod(shape))
    cols = 4096  # cv2.remap wants maps with fewer than 32767 rows and columns
    rows = max(1, -(-n // cols))
    mx = np.zeros(rows * cols, np.float32)
    my = np.zeros(rows * cols, np.float32)
    mx[:n] = np.ravel(x) - 0.5
    my[:n] = np.ravel(y) - 0.5
    img = np.ascontiguousarray(image, np.float32)
    out = cv2.remap(
        img,
        mx.reshape(rows, cols),
        my.reshape(rows, cols),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    return out.reshape(rows * cols, img.shape[2])[:n].reshape(*shape, img.shape[2])


def angular_to_latlong(
    image: np.ndarray, height: int, *, rotation: np.ndarray | None = None, supersample: int = 2
) -> EnvironmentMap:
    """Convert a Debevec angular map to a lat-long map.

    Parameters
    ----------
    image : (S, S, 3) float32
        Angular map, linear RGB (pixels outside the disc are ignored).
    height : int
        Output map height (width 2 ``height``).
    rotation : (3, 3) float, optional
        World-from-probe rotation (default identity: the probe frame is the world frame).
    supersample : int
        Samples per output texel along each axis (box filter), against aliasing where the
        output is coarser than the input.

    Returns
    -------
    EnvironmentMap
    """
    image = _check_image(image, "image", square=True)
    rot = np.eye(3) if rotation is None else _check_rotation(rotation, "rotation")
    size = image.shape[0]
    ss = max(1, int(supersample))
    w = 2 * height
    off = (np.arange(ss) + 0.5) / ss
    v = (np.arange(height)[:, None] + off[None, :]).reshape(-1)
    u = (np.arange(w)[:, None] + off[None, :]).reshape(-1)
    vv, uu = np.meshgrid(v, u, indexing="ij")
    d_world = latlong_to_direction(uu, vv, w, height)
    d_probe = d_world @ rot  # rot.T @ d for each d
    x, y = direction_to_angular(d_probe, size)
    samples = _bilinear(image, x, y)
    out = samples.reshape(height, ss, w, ss, 3).mean(axis=(1, 3))
    return EnvironmentMap(np.maximum(out, 0))


def latlong_to_angular(env: EnvironmentMap, size: int, *, rotation=None) -> np.ndarray:
    """The angular map (size, size, 3) float32 of ``env`` (zero outside the disc)."""
    rot = np.eye(3) if rotation is None else _check_rotation(rotation, "rotation")
    d, inside = angular_directions(size)
    out = np.zeros((size, size, 3), np.float32)
    out[inside] = env.lookup(d[inside] @ rot.T)
    return out


def mirrorball_to_latlong(
    image: np.ndarray, height: int, *, rotation: np.ndarray | None = None, supersample: int = 2
) -> EnvironmentMap:
    """Convert an orthographic mirror-ball image, cropped to the ball, to a lat-long map.

    The orthographic shortcut (camera infinitely far): the pixel at normalised position
    (u, v), r = |(u, v)| <= 1, sees the direction at angle 2 arcsin(r) from +Z. For a ball
    photographed from a finite distance use :func:`lighting.mirrorball.unwrap_ball`, which
    uses the true perspective.
    """
    image = _check_image(image, "image", square=True)
    rot = np.eye(3) if rotation is None else _check_rotation(rotation, "rotation")
    size = image.shape[0]
    ss = max(1, int(supersample))
    w = 2 * height
    off = (np.arange(ss) + 0.5) / ss
    v = (np.arange(height)[:, None] + off[None, :]).reshape(-1)
    u = (np.arange(w)[:, None] + off[None, :]).reshape(-1)
    vv, uu = np.meshgrid(v, u, indexing="ij")
    d = latlong_to_direction(uu, vv, w, height) @ rot
    # Ball normal halfway between the direction and +Z: n = (d + z) / |d + z|.
    nvec = d + np.array([0.0, 0.0, 1.0])
    nn = np.linalg.norm(nvec, axis=-1, keepdims=True)
    nvec = np.where(nn > 1e-9, nvec / np.maximum(nn, 1e-9), np.array([1.0, 0.0, 0.0]))
    x = (nvec[..., 0] + 1) / 2 * size
    y = (1 - nvec[..., 1]) / 2 * size
    samples = _bilinear(image, x, y)
    out = samples.reshape(height, ss, w, ss, 3).mean(axis=(1, 3))
    return EnvironmentMap(np.maximum(out, 0))


def _check_image(image, name: str, *, square: bool = False) -> np.ndarray:
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.shape[0] < 2:
        raise ValueError(f"{name}: expected an RGB image of shape (H, W, 3), got {arr.shape}")
    if square and arr.shape[0] != arr.shape[1]:
        raise ValueError(f"{name}: expected a square image (S, S, 3), got {arr.shape}")
    return check_radiance(arr, name)


MAP_FORMATS = ("latlong", "angular", "mirrorball")


def map_format(width: int, height: int) -> str | None:
    """The map format an image's shape says: ``"latlong"`` for 2:1 (W = 2 H), ``"angular"``
    for a square (Debevec's light-probe format), None for any other shape."""
    if width == 2 * height:
        return "latlong"
    if width == height:
        return "angular"
    return None


def environment_from_image(
    image: np.ndarray, format: str, *, height: int | None = None, name: str = "image"
) -> EnvironmentMap:
    """An environment image in ``format`` as a lat-long map.

    Parameters
    ----------
    image : (h, w, 3) float32
        Linear RGB radiance: a lat-long map (w = 2 h), or a square angular / mirror-ball map.
    format : {"latlong", "angular", "mirrorball"}
    height : int, optional
        Output height (default: the image's height for lat-long, half its size for others).
    name : str
        What to call the image in error messages (e.g. its file).

    Raises
    ------
    ValueError
        The shape does not fit the format, an unknown format, or NaN / Inf / negative values
        (naming ``name``).
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"{name}: expected an RGB image, got shape {img.shape}")
    img = check_radiance(img, name)
    h, w = img.shape[:2]
    if format == "latlong":
        if w != 2 * h:
            raise ValueError(f"{name}: expected a lat-long map of shape (H, 2H), got {w}x{h}")
        env = EnvironmentMap(img)
        return env.downsampled(height) if height is not None and height != h else env
    if format in ("angular", "mirrorball"):
        if w != h:
            raise ValueError(f"{name}: expected a square {format} map, got {w}x{h}")
        conv = angular_to_latlong if format == "angular" else mirrorball_to_latlong
        return conv(img, height or h // 2)
    raise ValueError(
        f"format: expected 'auto', 'latlong', 'angular' or 'mirrorball', got {format!r}"
    )


@contextlib.contextmanager
def _quiet_cv2():
    """OpenCV's own log (it prints a decoder's errors on stderr) silenced for a while."""
    import cv2

    log = getattr(getattr(cv2, "utils", None), "logging", None)
    if log is None:
        yield
        return
    level = log.getLogLevel()
    log.setLogLevel(log.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        log.setLogLevel(level)


@contextlib.contextmanager
def _stderr_kept():
    """What C code writes on file descriptor 2 meanwhile, kept instead of shown.

    Yields a function that returns the first line kept (read it inside the block).
    Written out again on the way out when the block ends without an error.
    """
    import os
    import sys
    import tempfile

    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)

        def said() -> str:
            tmp.seek(0)
            lines = tmp.read().decode(errors="replace").strip().splitlines()
            return lines[0].strip() if lines else ""

        ok = False
        try:
            yield said
            ok = True
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            if ok:
                tmp.seek(0)
                text = tmp.read()
                if text:
                    os.write(2, text)


def _read_with_pillow(path) -> np.ndarray | None:
    """An image OpenCV cannot read, by Pillow, in OpenCV's layout (BGR / BGRA, or grey), 8 or
    16 bits; None where Pillow cannot read it either."""
    try:
        from PIL import Image
    except ImportError:  # Pillow is a dependency; without it, such files stay unreadable
        return None
    try:
        with Image.open(path) as im:
            im.load()
            if im.mode in ("I;16", "I;16B", "I;16L", "I"):
                arr = np.asarray(im).astype(np.uint16)
            elif im.mode in ("L", "RGB", "RGBA"):
                arr = np.asarray(im)
            else:
                arr = np.asarray(im.convert("RGBA" if "A" in im.mode else "RGB"))
    except (OSError, ValueError, SyntaxError):
        return None
    if arr.ndim == 3 and arr.shape[2] >= 3:
        arr = np.concatenate([arr[..., 2::-1], arr[..., 3:]], axis=2)  # RGB(A) -> BGR(A)
    return np.ascontiguousarray(arr)


def read_map_image(path) -> tuple[np.ndarray, bool]:
    """Read an environment image file as linear RGB.

    HDR files (``.hdr``, ``.pic``, ``.exr``) are read as they are; other images (8- or
    16-bit PNG, JPEG, TIFF, BMP, WebP by OpenCV; TGA and what else OpenCV cannot read by
    Pillow) are decoded from sRGB to linear (a float TIFF is taken as linear already), grey
    ones made RGB, alpha dropped.

    Parameters
    ----------
    path : path

    Returns
    -------
    image : (h, w, 3) float32
        Linear RGB.
    clipped : bool
        True for an 8- or 16-bit file: its highlights (the sun, lamps) are clipped at
        white, so its light is dimmer than the scene's was.

    Raises
    ------
    ValueError
        The file is missing or not a readable image (naming it).
    """
    from pathlib import Path

    from .hdr_io import read_hdr

    path = Path(path)
    if path.suffix.lower() in (".hdr", ".pic", ".exr"):
        # A corrupt file gives one error naming it: not also the decoders' own lines on
        # stderr (OpenCV's log; OpenEXR's C library prints its errors there itself).
        with _quiet_cv2(), _stderr_kept() as said:
            try:
                return read_hdr(path), False
            except ValueError as e:
                if str(path) in str(e):
                    raise
                detail = "; ".join(x for x in (str(e), said()) if x)
                raise ValueError(f"{path}: not a readable HDR image ({detail})") from None
    import cv2

    if not path.is_file():
        from hullsplat.fsio import why_not_a_file

        raise ValueError(f"{path}: {why_not_a_file(path)}")
    with _quiet_cv2():
        from hullsplat.fsio import imread

        raw = imread(path, cv2.IMREAD_UNCHANGED)
    if raw is None:
        # formats OpenCV does not read (TGA, some TIFF and BMP flavours): Pillow, as RGB(A)
        raw = _read_with_pillow(path)
    if raw is None or raw.ndim not in (2, 3) or raw.size == 0:
        raise ValueError(f"{path}: not a readable image")
    if raw.ndim == 2:
        raw = raw[..., None].repeat(3, axis=2)
    raw = np.ascontiguousarray(raw[..., 2::-1] if raw.shape[2] >= 3 else raw[..., :1].repeat(3, 2))
    if raw.dtype == np.uint8:
        from .mirrorball import srgb8_to_linear_lut

        return srgb8_to_linear_lut()[raw], True
    if raw.dtype == np.uint16:
        c = raw.astype(np.float32) / np.float32(65535)
        linear = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
        return linear.astype(np.float32), True
    if np.issubdtype(raw.dtype, np.floating):
        return raw.astype(np.float32), False
    raise ValueError(f"{path}: expected an 8-bit, 16-bit or float image, got {raw.dtype}")


def load_environment(
    path,
    *,
    format: str = "auto",
    height: int | None = None,
    rotation: np.ndarray | None = None,
) -> EnvironmentMap:
    """Read an HDR environment file (.hdr or .exr) as a lat-long map.

    Parameters
    ----------
    path : path
    format : {"auto", "latlong", "angular", "mirrorball"}
        ``auto``: a 2:1 image is lat-long, a square one an angular map (Debevec's probe
        format); other shapes are an error (:func:`map_format`).
    height : int, optional
        Output height (default: the file's height for lat-long, half the size for others).
    rotation : (3, 3) float, optional
        World-from-map rotation applied after conversion.

    Raises
    ------
    ValueError
        Unreadable file, wrong shape for the format, or NaN / Inf / negative values (the
        message names the file).
    """
    from .hdr_io import read_hdr

    img = read_hdr(path)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"{path}: expected an RGB image, got shape {img.shape}")
    img = check_radiance(img, str(path))
    h, w = img.shape[:2]
    if format == "auto":
        format = map_format(w, h)
        if format is None:
            raise ValueError(
                f"{path}: expected a 2:1 lat-long or a square angular map, got {w}x{h}; pass format="
            )
    env = environment_from_image(img, format, height=height, name=str(path))
    return env.rotated(rotation) if rotation is not None else env
