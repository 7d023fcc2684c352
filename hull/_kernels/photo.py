"""Photo-consistency carving of the hull's outline (:func:`photo_carve`).

The rays of the pixels near the outline walk into the hull and are carved where no point
along them is photo-consistent in the cameras that see it (nearest by ray angle,
:func:`_insert_by_penalty`; projection :func:`_project`; the silhouette test one read of
each silhouette grown by a pixel).
"""

from __future__ import annotations

import numpy as np
from numba import prange

from hullsplat.jit import kernel

from ._common import _bilinear_rgb, _ray_penalty


@kernel(error_model="numpy")
def _insert_by_penalty(pen, idx, us, vs, n, p, i, u, v):
    """Insert camera i (penalty p, image point (u, v)) into the first ``n`` slots, which stay
    sorted by penalty (ties in insertion order)."""
    pos = n
    while pos > 0 and pen[pos - 1] > p:
        pen[pos] = pen[pos - 1]
        idx[pos] = idx[pos - 1]
        us[pos] = us[pos - 1]
        vs[pos] = vs[pos - 1]
        pos -= 1
    pen[pos] = p
    idx[pos] = i
    us[pos] = u
    vs[pos] = v


@kernel(error_model="numpy")
def _project(P, i, X0, X1, X2):
    """(u, v, z): the image of world point X in camera ``P[i]`` (3, 4) and its depth there
    (u, v are meaningless where z <= 0)."""
    z = P[i, 2, 0] * X0 + P[i, 2, 1] * X1 + P[i, 2, 2] * X2 + P[i, 2, 3]
    u = (P[i, 0, 0] * X0 + P[i, 0, 1] * X1 + P[i, 0, 2] * X2 + P[i, 0, 3]) / z
    v = (P[i, 1, 0] * X0 + P[i, 1, 1] * X1 + P[i, 1, 2] * X2 + P[i, 1, 3]) / z
    return u, v, z


@kernel(parallel=True, error_model="numpy")
def photo_carve(
    depth,
    band,
    origin,
    dmat,
    cam_p,
    cam_c,
    img,
    img_off,
    img_hw,
    near,
    mask_thr,
    vis_p,
    vis_depth,
    vis_off,
    vis_hw,
    tol,
    n_cams,
    min_cams,
    threshold,
    step,
    n_steps,
    row_order,
    carved_out,
):
    """Carve the outline pixels whose ray finds no photo-consistent point in the hull.

    From the hull's first surface the ray of each ``band`` pixel is walked in steps of
    ``step`` metres (``n_steps`` points at most). At each point the ``n_cams`` cameras
    nearest in ray angle among those that see it (its depth in the camera at most
    ``1 + tol`` times the camera's own hull depth, the largest of the 2x2 taps of its pooled
    map) give a colour each; the point is consistent when fewer than ``min_cams`` see it
    (nothing to compare) or when those colours, compared as the square root of linear RGB,
    differ by at most ``threshold`` in every channel. The pixel is kept at the first
    consistent point, and carved when the walk leaves the hull (a silhouette with no pixel
    within one pixel of the point's image; outside an image does not count) or ends first.

    Parameters
    ----------
    depth : (H, W) float32, the virtual view's hull depth (NaN off the hull)
    band : (H, W) bool, the pixels to test (inside the hull)
    origin : (3,) float64; dmat : (3, 3) float64, rays ``origin + depth * dmat @ (x, y, 1)``
    cam_p : (N, 3, 4) float64; cam_c : (N, 3) float64, projections and centres
    img : (sum H_i W_i, 3) float32, linear RGB rows; img_off (N,) int64; img_hw (N, 2) int64
    near : (sum H_i W_i,) float32, each silhouette (0..1) grown by one pixel (the largest
        value of the 3x3 pixels about each, within the image), with the images' offsets and
        sizes: a point is in a silhouette when ``near`` at its nearest pixel (clamped to
        the image) is at or above ``mask_thr`` (a silhouette pixel lies within one pixel)
    mask_thr : float, the silhouette level
    vis_p, vis_depth, vis_off, vis_hw : the pooled visibility maps (as :func:`blend_texture`)
    tol : float; n_cams, min_cams : int; threshold : float; step : float; n_steps : int
    row_order : (H,) int64, the order rows are handed to threads
    carved_out : (H, W) bool, written: True where the pixel is carved
    """
    H, W = depth.shape
    N = cam_p.shape[0]
    for yi in prange(H):
        y = row_order[yi]
        pen = np.empty(N)
        idx = np.empty(N, np.int64)
        us = np.empty(N)
        vs = np.empty(N)
        col = np.empty(3)
        lo = np.empty(3)
        hi = np.empty(3)
        for x in range(W):
            carved_out[y, x] = False
            d = depth[y, x]
            if not band[y, x] or not d == d:
                continue
            fx = np.float64(x)
            fy = np.float64(y)
            rx = dmat[0, 0] * fx + dmat[0, 1] * fy + dmat[0, 2]
            ry = dmat[1, 0] * fx + dmat[1, 1] * fy + dmat[1, 2]
            rz = dmat[2, 0] * fx + dmat[2, 1] * fy + dmat[2, 2]
            rn = np.sqrt(rx * rx + ry * ry + rz * rz)
            keep = False
            for k in range(n_steps):
                s = d + k * step
                X0 = origin[0] + s * rx
                X1 = origin[1] + s * ry
                X2 = origin[2] + s * rz
                inside = True
                n_vis = np.int64(0)  # typed: one compile of _insert_by_penalty
                for i in range(N):
                    u, v, hz = _project(cam_p, i, X0, X1, X2)
                    if not hz > 0.0:
                        continue
                    hi_ = img_hw[i, 0]
                    wi = img_hw[i, 1]
                    if u < -0.5 or v < -0.5 or u > wi - 0.5 or v > hi_ - 0.5:
                        continue
                    j = min(max(int(np.floor(u + 0.5)), 0), wi - 1)
                    r = min(max(int(np.floor(v + 0.5)), 0), hi_ - 1)
                    if not near[img_off[i] + r * wi + j] >= mask_thr:
                        inside = False
                        break
                    qu, qv, _ = _project(vis_p, i, X0, X1, X2)
                    vh = vis_hw[i, 0]
                    vw = vis_hw[i, 1]
                    a = min(max(int(np.floor(qv)), -1), vh - 1) + 1
                    b = min(max(int(np.floor(qu)), -1), vw - 1) + 1
                    dmax = vis_depth[vis_off[i] + a * (vw + 1) + b]
                    if not (dmax >= 0.0 and hz <= dmax * (1.0 + tol)):
                        continue
                    p = _ray_penalty(cam_c, i, X0, X1, X2, rx, ry, rz, rn)
                    _insert_by_penalty(pen, idx, us, vs, n_vis, p, i, u, v)
                    n_vis += 1
                if not inside:
                    break  # the walk left the hull
                m = min(n_vis, n_cams)
                if m < min_cams:
                    keep = True
                    break
                for c in range(3):
                    lo[c] = np.inf
                    hi[c] = -np.inf
                for q in range(m):
                    i = idx[q]
                    _bilinear_rgb(img, img_off[i], img_hw[i, 0], img_hw[i, 1], us[q], vs[q], col)
                    for c in range(3):
                        g = np.sqrt(max(col[c], 0.0))
                        lo[c] = min(lo[c], g)
                        hi[c] = max(hi[c], g)
                spread = max(hi[0] - lo[0], max(hi[1] - lo[1], hi[2] - lo[2]))
                if spread <= threshold:
                    keep = True
                    break
            carved_out[y, x] = not keep
