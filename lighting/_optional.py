"""Optional heavy imports, done on first use so that ``import lighting`` stays light.

Open3D serves the shadow rays here and the normals of ``splat``; it lives in ``lighting``
because ``splat`` may import ``lighting`` and ``lighting`` imports no other package of ours.
"""

from __future__ import annotations

import ctypes
import functools


@functools.cache
def import_open3d():
    """Import open3d, loading libusb first (open3d's wheel links it; a bare machine lacks it).

    The PyPI package ``libusb-package`` carries the library; loading it globally before
    the import lets the dynamic linker resolve open3d's dependency without a system package.
    """
    try:
        import libusb_package

        path = libusb_package.get_library_path()
        if path is not None:
            ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
    except (ImportError, OSError):
        pass  # a system libusb may still satisfy open3d
    import open3d

    return open3d
