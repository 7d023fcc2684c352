"""Photo-consistency costs along the view's rays inside the hull (:func:`sweep_costs`).

Each hull pixel's ray is stepped from the hull's surface into the hull; at every step the
cameras chosen at the surface (nearest by ray angle among those that see it,
:func:`hull._kernels.photo._insert_by_penalty`) are read and their disagreement is the
step's cost. :func:`hull.refine.refine_depth` aggregates the costs over a window and picks
a depth per pixel.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from hullsplat.jit import kernel

from ._common import _bilinear_rgb, _ray_penalty
from .photo import _insert_by_penalty, _project


@kernel(parallel=True, error_model="numpy")
def sweep_costs(
    depth,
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
    step,
    row_order,
    cost_out,
    valid_out,
):
    """Colour disagreement of the cameras at points stepped into the hull along each ray.

    For each pixel with a finite ``depth`` the cameras that see its hull point (its depth
    in the camera at most ``1 + tol`` times the camera's own hull depth, the largest of
    the 2x2 taps of its pooled map), nearest in ray angle first, are ranked once, and the
    first ``n_cams`` of them are the pixel's cameras. Step ``s`` (0, 1, ...) is the point
    at depth ``depth + s * step`` on the pixel's ray; its cost is the variance of those
    cameras' colours there, as the square root of linear RGB (close to the display's
    encoding), averaged over the three channels. A step is valid while the point stays in
    the hull: the walk stops at the first point that a silhouette has no pixel of within
    one pixel of its image (outside an image does not count). With fewer than 2 cameras
    only step 0 is valid, at cost 0 (nothing to compare: the hull's depth stays).

    Parameters
    ----------
    depth : (H, W) float32, the virtual view's hull depth (NaN off the hull)
    origin : (3,) float64; dmat : (3, 3) float64, rays ``origin + depth * dmat @ (x, y, 1)``
    cam_p : (N, 3, 4) float64; cam_c : (N, 3) float64, projections and centres
    img : (sum H_i W_i, 3) float32, linear RGB rows; img_off (N,) int64; img_hw (N, 2) int64
    near : (sum H_i W_i,) float32, each silhouette (0..1) dilated by one pixel (the largest
        value of the 3x3 pixels about each, within the image), with the images' offsets and
        sizes: a point is in a silhouette when ``near`` at its nearest pixel (clamped to
        the image) is at or above ``mask_thr``
    mask_thr : float, the silhouette level
    vis_p, vis_depth, vis_off, vis_hw : the pooled visibility maps (as :func:`blend_texture`)
    tol : float; n_cams : int, >= 2; step : float, metres
    row_order : (H,) int64, the order rows are handed to threads
    cost_out : (H, W, S) float32, written: the cost of each step (0 where not valid)
    valid_out : (H, W, S) bool, written: whether the step is a point of the hull
    """
    S = cost_out.shape[2]
    H, W = depth.shape
    N = cam_p.shape[0]
    for yi in prange(H):
        y = row_order[yi]
        pen = np.empty(N)
        idx = np.empty(N, np.int64)
        us = np.empty(N)
        vs = np.empty(N)
        col = np.empty(3)
        total = np.empty(3)
        total2 = np.empty(3)
        for x in range(W):
            for s in range(S):
                cost_out[y, x, s] = 0.0
                valid_out[y, x, s] = False
            d = depth[y, x]
            if not d == d:
                continue
            fx = np.float64(x)
            fy = np.float64(y)
            rx = dmat[0, 0] * fx + dmat[0, 1] * fy + dmat[0, 2]
            ry = dmat[1, 0] * fx + dmat[1, 1] * fy + dmat[1, 2]
            rz = dmat[2, 0] * fx + dmat[2, 1] * fy + dmat[2, 2]
            rn = np.sqrt(rx * rx + ry * ry + rz * rz)
            X0 = origin[0] + d * rx
            X1 = origin[1] + d * ry
            X2 = origin[2] + d * rz
            n_vis = np.int64(0)  # typed: one compile of _insert_by_penalty
            for i in range(N):
                u, v, hz = _project(cam_p, i, X0, X1, X2)
                if not hz > 0.0:
                    continue
                if u < -0.5 or v < -0.5 or u > img_hw[i, 1] - 0.5 or v > img_hw[i, 0] - 0.5:
                    continue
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
            m = min(n_vis, n_cams)
            if m < 2:
                valid_out[y, x, 0] = True
                continue
            for s in range(S):
                t = d + s * step
                X0 = origin[0] + t * rx
                X1 = origin[1] + t * ry
                X2 = origin[2] + t * rz
                inside = True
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
                if not inside:
                    break  # the walk left the hull
                for c in range(3):
                    total[c] = 0.0
                    total2[c] = 0.0
                for q in range(m):
                    i = idx[q]
                    u, v, _ = _project(cam_p, i, X0, X1, X2)
                    _bilinear_rgb(img, img_off[i], img_hw[i, 0], img_hw[i, 1], u, v, col)
                    for c in range(3):
                        g = np.sqrt(max(col[c], 0.0))
                        total[c] += g
                        total2[c] += g * g
                var = 0.0
                for c in range(3):
                    mean = total[c] / m
                    var += max(total2[c] / m - mean * mean, 0.0)
                cost_out[y, x, s] = var / 3.0
                valid_out[y, x, s] = True
