"""Files: why a path is not one to read, and names the C libraries cannot take.

OpenCV and OpenEXR take a path as UTF-8 text. A name that is not (bytes a file system
allows, which Python holds as surrogate escapes, e.g. a folder copied from an old Latin-1
disk) makes them fail with a message about their own API. :func:`native` and
:func:`imread` hand such files to the libraries as bytes instead.
"""

from __future__ import annotations

import errno
import os
import stat

import numpy as np


def native(path: str | os.PathLike) -> str | None:
    """``path`` as text a C library takes (UTF-8), or None where its name is not UTF-8."""
    text = os.fspath(path)
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return None
    return text


def imread(path: str | os.PathLike, flags: int) -> np.ndarray | None:
    """``cv2.imread(path, flags)`` for any file name (None where it cannot decode the file)."""
    import cv2

    text = native(path)
    if text is not None:
        return cv2.imread(text, flags)
    data = np.fromfile(os.fspath(path), dtype=np.uint8)
    return cv2.imdecode(data, flags) if data.size else None


def why_not_a_file(path: str | os.PathLike, what: str = "file") -> str:
    """Why ``path`` cannot be read as a ``what``, in words for an error after its name:
    "file not found", "expected a file, got a folder", "a loop of symbolic links ...",
    "a symbolic link to X, which does not exist", or "" where it is a regular file."""
    try:
        info = os.stat(path)
    except OSError as e:
        if e.errno == errno.ELOOP:
            return f"a loop of symbolic links, not a {what}"
        if os.path.islink(path):
            return (
                f"a symbolic link to {os.readlink(path)}, which does not exist ({what} not found)"
            )
        if e.errno in (errno.ENOENT, errno.ENOTDIR):
            return f"{what} not found"
        return f"cannot be read ({e.strerror})"
    if stat.S_ISDIR(info.st_mode):
        return f"expected a {what}, got a folder"
    if not stat.S_ISREG(info.st_mode):
        return f"expected a {what}, got a special file"
    return ""


__all__ = ["imread", "native", "why_not_a_file"]
