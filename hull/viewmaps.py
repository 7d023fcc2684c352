"""The visual hull's maps of a virtual view: depth, mask, texture, and who saw what.

:func:`compute_view_maps` runs the whole front end for one frame and one virtual camera;
for several views of the same frame, make the :class:`~hull.visual_hull.HullFrame` once
with :func:`~hull.visual_hull.prepare_frame` and pass it (its per-camera visibility maps
are cached there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .texture import TextureConfig, texture
from .visual_hull import HullConfig, HullFrame, hull_depth, prepare_frame


@dataclass(frozen=True)
class ViewMaps:
    """Depth and texture maps of a virtual view (DESIGN.md conventions).

    Attributes
    ----------
    depth : (H, W) float32
        Metres along the camera's z; NaN outside ``mask``.
    mask : (H, W) bool
        True where the pixel's ray meets the visual hull.
    color : (H, W, 3) float32
        Linear RGB texture; 0 outside ``mask``.
    camera : Camera
        The virtual camera.
    seen_by : (H, W) uint64
        Bit i set where reference camera i saw the surface point.
    """

    depth: np.ndarray
    mask: np.ndarray
    color: np.ndarray
    camera: object
    seen_by: np.ndarray

    def seen_by_camera(self, i: int) -> np.ndarray:
        """(H, W) bool — where reference camera ``i`` saw the surface."""
        return (self.seen_by >> np.uint64(i)) & np.uint64(1) == 1

    @property
    def n_seen(self) -> np.ndarray:
        """(H, W) int — how many reference cameras saw each pixel's surface point."""
        bits = self.seen_by.copy()
        count = np.zeros(bits.shape, np.int64)
        while bits.any():
            count += (bits & np.uint64(1)).astype(np.int64)
            bits >>= np.uint64(1)
        return count


def compute_view_maps(
    cameras,
    masks,
    images,
    virtual,
    cfg: HullConfig | None = None,
    texture_cfg: TextureConfig | None = None,
    *,
    frame: HullFrame | None = None,
) -> ViewMaps:
    """Depth, mask and texture of a virtual view from N calibrated silhouettes and images.

    Parameters
    ----------
    cameras : sequence of N Camera
    masks : sequence of N (H_i, W_i) arrays (1 on the object), or (N, H, W)
    images : sequence of N (H_i, W_i, 3) float32 linear RGB, or (N, H, W, 3)
    virtual : Camera
    cfg : HullConfig, optional (default ``HullConfig()``)
    texture_cfg : TextureConfig, optional (default ``TextureConfig()``)
    frame : HullFrame, optional
        The frame already prepared from these cameras and masks (then ``cameras``, ``masks``
        and ``cfg`` are not read again).

    Returns
    -------
    ViewMaps
    """
    if frame is None:
        frame = prepare_frame(cameras, masks, cfg if cfg is not None else HullConfig())
    hd = hull_depth(frame, virtual)
    tex = texture(frame, images, hd, texture_cfg if texture_cfg is not None else TextureConfig())
    return ViewMaps(
        depth=hd.depth, mask=hd.mask, color=tex.color, camera=virtual, seen_by=tex.seen_by
    )
