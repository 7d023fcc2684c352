"""HDR image files: OpenEXR (through the ``OpenEXR`` package) and Radiance ``.hdr`` (through cv2).

In memory every image is float32 linear RGB, (H, W, 3), or a single channel (H, W).
Writers write exactly to the path given; callers that need atomic files pass a temporary
path and rename (``hull.dataset.atomic_write`` does).
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np


def write_exr(path: str | os.PathLike, image: np.ndarray, *, half: bool = False) -> None:
    """Write an EXR: (H, W, 3) as an RGB image, (H, W) as one channel ``Z``.

    Parameters
    ----------
    path : path
        Destination (written as is, ZIP-compressed, scanline).
    image : (H, W, 3) or (H, W) float
        Linear values; NaN is kept (depth maps use it for "no surface").
    half : bool
        Store 16-bit floats instead of 32-bit.
    """
    import OpenEXR

    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] == 3:
        name = "RGB"
    elif arr.ndim == 2:
        name = "Z"
    else:
        raise ValueError(f"image: expected shape (H, W, 3) or (H, W), got {arr.shape}")
    arr = np.ascontiguousarray(arr, dtype=np.float16 if half else np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    from hullsplat.fsio import native

    text = native(path)
    with OpenEXR.File(header, {name: arr}) as f:
        if text is not None:
            f.write(text)
        else:  # a name OpenEXR cannot take: written through Python's file
            with open(path, "wb") as stream:
                f.write(stream)


def read_exr(path: str | os.PathLike) -> np.ndarray:
    """Read an EXR written by :func:`write_exr` (or any RGB / single-channel EXR).

    Returns
    -------
    (H, W, 3) or (H, W) float32
    """
    import OpenEXR

    from hullsplat.fsio import native, why_not_a_file

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: {why_not_a_file(path)}")
    text = native(path)
    try:
        # a name OpenEXR cannot take: read through Python's file
        with (
            open(path, "rb") if text is None else contextlib.nullcontext(text) as source,
            OpenEXR.File(source) as f,
        ):
            channels = f.channels()
            if "RGB" in channels:
                return np.asarray(channels["RGB"].pixels, dtype=np.float32)
            if "RGBA" in channels:
                return np.asarray(channels["RGBA"].pixels[..., :3], dtype=np.float32)
            if len(channels) == 1:
                return np.asarray(next(iter(channels.values())).pixels, dtype=np.float32)
            names = sorted(channels)
    except (OSError, RuntimeError) as e:
        raise ValueError(f"{path}: not a readable EXR file ({e})") from None
    raise ValueError(f"{path}: expected RGB or one channel, got channels {names}")


def read_hdr(path: str | os.PathLike) -> np.ndarray:
    """Read an HDR image (``.hdr``/``.pic`` via cv2, ``.exr`` via OpenEXR) as float32 linear RGB."""
    path = Path(path)
    if path.suffix.lower() == ".exr":
        img = read_exr(path)
    else:
        import cv2

        if not path.is_file():
            from hullsplat.fsio import why_not_a_file

            raise ValueError(f"{path}: {why_not_a_file(path)}")
        from hullsplat.fsio import imread

        bgr = imread(path, cv2.IMREAD_UNCHANGED)
        if bgr is None or bgr.ndim != 3 or bgr.shape[2] < 3:
            raise ValueError(f"{path}: not a readable RGB HDR image")
        img = np.ascontiguousarray(bgr[..., 2::-1], dtype=np.float32)
    return img


def write_hdr(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write (H, W, 3) float linear RGB as ``.exr`` or Radiance ``.hdr`` by the path's suffix."""
    path = Path(path)
    if path.suffix.lower() == ".exr":
        write_exr(path, image)
        return
    import cv2

    arr = np.asarray(image, dtype=np.float32)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"image: expected shape (H, W, 3), got {arr.shape}")
    if not cv2.imwrite(str(path), np.ascontiguousarray(arr[..., ::-1])):
        raise ValueError(f"{path}: cv2 could not write a Radiance HDR file there")
