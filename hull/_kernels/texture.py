"""Texture: view-dependent blending of the reference colours, and the z-buffers for visibility.

:func:`blend_texture` blends, per hull pixel, the reference colours of the cameras that see
it; visibility is tested against each camera's own depth map pooled by
:func:`pool_visibility`, or against point z-buffers (:func:`zbuffer_points`,
:func:`zbuffer_view`).
"""

from __future__ import annotations

import numpy as np
from numba import prange

from hullsplat.jit import kernel

from ._common import _bilinear_rgb, _ray_penalty


@kernel(error_model="numpy", nogil=True)
def pool_visibility(depth, off, hw, out, out_off):
    """Pool depth maps for the texture's visibility test: one read instead of four.

    ``out`` of map i is (h + 1, w + 1): entry (a, b) is the largest finite depth among the
    taps at rows ``clamp(a - 1), clamp(a)`` and columns ``clamp(b - 1), clamp(b)`` (indices
    clamped to the map), or -1 where all four are NaN. So the 2x2 taps around a point whose
    floored map coordinates are (i0, j0) are ``out[clamp(i0, -1, h - 1) + 1,
    clamp(j0, -1, w - 1) + 1]``.

    Parameters
    ----------
    depth : (sum h_i w_i,) float32, the maps row by row (NaN where empty)
    off : (N,) int64; hw : (N, 2) int64
    out : (sum (h_i + 1) (w_i + 1),) float32, written
    out_off : (N,) int64, where map i starts in ``out``
    """
    for i in range(off.shape[0]):
        h = hw[i, 0]
        w = hw[i, 1]
        # the box of rows and columns that hold a depth: outside it every entry is -1, so
        # a sparse map (a z-buffer of a few points) is pooled only where it has any
        r_lo, r_hi, c_lo, c_hi = h, -1, w, -1
        for r in range(h):
            base = off[i] + r * w
            n = 0
            for c in range(w):
                n += depth[base + c] == depth[base + c]
            if n == 0:
                continue
            r_lo = min(r_lo, r)
            r_hi = r
            c = 0
            while not depth[base + c] == depth[base + c]:
                c += 1
            c_lo = min(c_lo, c)
            c = w - 1
            while not depth[base + c] == depth[base + c]:
                c -= 1
            c_hi = max(c_hi, c)
        o0 = out_off[i]
        for k in range((h + 1) * (w + 1)):
            out[o0 + k] = -1.0
        # entry (a, b) reads rows clamp(a - 1), clamp(a): only a in [r_lo, r_hi + 1] (and
        # likewise b) can read a depth
        for a in range(r_lo, r_hi + 2):
            ra = off[i] + min(max(a - 1, 0), h - 1) * w
            rb = off[i] + min(a, h - 1) * w
            o = o0 + a * (w + 1)
            for b in range(c_lo, c_hi + 2):
                ca = min(max(b - 1, 0), w - 1)
                cb = min(b, w - 1)
                # m = x if x > m else m: NaN never wins, so empty taps are skipped
                m = np.float32(-1.0)
                x = depth[ra + ca]
                m = x if x > m else m
                x = depth[ra + cb]
                m = x if x > m else m
                x = depth[rb + ca]
                m = x if x > m else m
                x = depth[rb + cb]
                m = x if x > m else m
                out[o + b] = m


@kernel(parallel=True, error_model="numpy")
def zbuffer_view(depth, normals, origin, dmat, rot, eyes, projs, hw, off, out):
    """Z-buffers of a view's hull points in several cameras (the texture's "points" test).

    Each valid pixel of the view becomes the point ``origin + depth * dmat @ (x, y, 1)``
    with the world normal ``rot.T @ normal``; camera c draws the points whose normal faces
    it, as :func:`zbuffer_points` does.

    Parameters
    ----------
    depth : (H, W) float32, the view's depth (NaN off the hull)
    normals : (H, W, 3) float32, unit normals in the view's camera space
    origin : (3,) float64; dmat : (3, 3) float64, the view's rays
    rot : (3, 3) float64, the view's world-to-camera rotation
    eyes : (N, 3) float64, camera centres; projs : (N, 3, 4) float64, projections
    hw : (N, 2) int64; off : (N,) int64, where z-buffer c starts in ``out``
    out : (sum h_c w_c,) float32, written: nearest depth per pixel, NaN where none
    """
    H, W = depth.shape
    n = 0
    for y in range(H):
        for x in range(W):
            n += depth[y, x] == depth[y, x]
    pts = np.empty((n, 3))
    nrm = np.empty((n, 3))
    m = 0
    for y in range(H):
        for x in range(W):
            d = np.float64(depth[y, x])
            if not d == d:
                continue
            for ax in range(3):
                pts[m, ax] = origin[ax] + d * (dmat[ax, 0] * x + dmat[ax, 1] * y + dmat[ax, 2])
                nrm[m, ax] = (
                    rot[0, ax] * normals[y, x, 0]
                    + rot[1, ax] * normals[y, x, 1]
                    + rot[2, ax] * normals[y, x, 2]
                )
            m += 1
    for c in prange(eyes.shape[0]):
        h = hw[c, 0]
        w = hw[c, 1]
        zb = out[off[c] : off[c] + h * w].reshape((h, w))
        zb[:] = np.nan
        zbuffer_points(pts, nrm, eyes[c], projs[c], zb)


@kernel(parallel=True, error_model="numpy")
def blend_texture(
    depth,
    origin,
    dmat,
    cam_p,
    cam_c,
    img,
    img_off,
    img_hw,
    vis_p,
    vis_depth,
    vis_off,
    vis_hw,
    k_blend,
    tol,
    row_order,
    all_seen,
    color_out,
    seen_out,
):
    """View-dependent texture: blend the reference colours that see each surface point.

    Parameters
    ----------
    depth : (H, W) float32, the virtual view's hull depth (NaN off the hull)
    origin : (3,) float64; dmat : (3, 3) float64, rays ``origin + depth * dmat @ (x, y, 1)``
    cam_p : (N, 3, 4) float64, projection matrices of the reference images
    cam_c : (N, 3) float64, camera centres
    img : (sum H_i W_i, 3) float32, the reference images' pixels, row by row
    img_off : (N,) int64, first row of image i in ``img``; img_hw : (N, 2) int64
    vis_p : (N, 3, 4) float64, projection matrices of the visibility depth maps
    vis_depth : (sum (h_i + 1) (w_i + 1),) float32, each reference camera's own hull depth
        pooled by :func:`pool_visibility` (the largest of each 2x2 block of taps, -1 where
        there is none); vis_off : (N,) int64 into it; vis_hw : (N, 2) int64, the (h_i, w_i)
        of the unpooled maps
    k_blend : int, how many of the nearest (by ray angle) cameras that see a point are blended
    tol : float, relative depth tolerance of the visibility test
    row_order : (H,) int64, the order rows are handed to threads (load balance)
    all_seen : bool, test every camera's visibility for ``seen_out``; False: the cameras
        are taken nearest in ray angle first and the walk stops once ``k_blend + 1`` see
        the point (the colour is the same; ``seen_out`` then holds only those tested)
    color_out : (H, W, 3) float32, written; black where no camera's image holds the point
    seen_out : (H, W) uint64, written: bit i set where camera i sees the point

    Notes
    -----
    Weights follow the unstructured-lumigraph rule: with penalties ``p_i = 1 - cos(angle)``
    between the virtual and the reference rays, sorted, and ``t`` the penalty of the first
    camera not blended, ``w_i = (1 - p_i / t) / p_i``: a camera's weight falls to zero as it
    leaves the k nearest, so seams between camera sets are soft. A point no camera sees
    (occluded everywhere) takes the colour of the camera nearest in angle whose image holds it.
    """
    H, W = depth.shape
    N = cam_p.shape[0]
    for yi in prange(H):
        y = row_order[yi]
        pen = np.empty(N)
        idx = np.empty(N, np.int64)
        us = np.empty(N)
        vs = np.empty(N)
        vis_cam = np.empty(N, np.bool_)  # by camera index
        pen_all = np.empty(N)
        order = np.empty(N, np.int64)
        col = np.empty(3)
        acc = np.empty(3)
        for x in range(W):
            d = depth[y, x]
            color_out[y, x, 0] = 0.0
            color_out[y, x, 1] = 0.0
            color_out[y, x, 2] = 0.0
            seen_out[y, x] = 0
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
            # the cameras nearest in ray angle first (ties in camera order)
            for i in range(N):
                p = _ray_penalty(cam_c, i, X0, X1, X2, rx, ry, rz, rn)
                pen_all[i] = p
                pos = i
                while pos > 0 and pen_all[order[pos - 1]] > p:
                    order[pos] = order[pos - 1]
                    pos -= 1
                order[pos] = i
            n_in = 0
            n_seen = 0
            bits = np.uint64(0)
            for oi in range(N):
                if not all_seen and n_seen > k_blend:
                    break  # the k nearest that see it and the next one decide the colour
                i = order[oi]
                hz = (
                    cam_p[i, 2, 0] * X0 + cam_p[i, 2, 1] * X1 + cam_p[i, 2, 2] * X2 + cam_p[i, 2, 3]
                )
                if not hz > 0.0:
                    continue
                ihz = 1.0 / hz
                u = (
                    cam_p[i, 0, 0] * X0 + cam_p[i, 0, 1] * X1 + cam_p[i, 0, 2] * X2 + cam_p[i, 0, 3]
                ) * ihz
                v = (
                    cam_p[i, 1, 0] * X0 + cam_p[i, 1, 1] * X1 + cam_p[i, 1, 2] * X2 + cam_p[i, 1, 3]
                ) * ihz
                hi = img_hw[i, 0]
                wi = img_hw[i, 1]
                if u < -0.5 or v < -0.5 or u > wi - 0.5 or v > hi - 0.5:
                    continue
                # visibility against camera i's own hull depth (largest of the 2x2 taps)
                iqz = 1.0 / (
                    vis_p[i, 2, 0] * X0 + vis_p[i, 2, 1] * X1 + vis_p[i, 2, 2] * X2 + vis_p[i, 2, 3]
                )
                qu = (
                    vis_p[i, 0, 0] * X0 + vis_p[i, 0, 1] * X1 + vis_p[i, 0, 2] * X2 + vis_p[i, 0, 3]
                ) * iqz
                qv = (
                    vis_p[i, 1, 0] * X0 + vis_p[i, 1, 1] * X1 + vis_p[i, 1, 2] * X2 + vis_p[i, 1, 3]
                ) * iqz
                vh = vis_hw[i, 0]
                vw = vis_hw[i, 1]
                # the largest of the 2x2 taps around (qu, qv), read from the pooled map
                a = min(max(int(np.floor(qv)), -1), vh - 1) + 1
                b = min(max(int(np.floor(qu)), -1), vw - 1) + 1
                dmax = vis_depth[vis_off[i] + a * (vw + 1) + b]
                pen[n_in] = pen_all[i]
                idx[n_in] = i
                us[n_in] = u
                vs[n_in] = v
                vis_cam[i] = dmax >= 0.0 and hz <= dmax * (1.0 + tol)
                n_seen += vis_cam[i]
                n_in += 1
            if n_in == 0:
                continue
            n_vis = 0
            for c in range(n_in):
                if vis_cam[idx[c]]:
                    bits |= np.uint64(1) << np.uint64(idx[c])
                    n_vis += 1
            seen_out[y, x] = bits
            if n_vis == 0:
                # nearest camera whose image holds the point
                i = idx[0]
                _bilinear_rgb(img, img_off[i], img_hw[i, 0], img_hw[i, 1], us[0], vs[0], col)
                for c in range(3):
                    color_out[y, x, c] = col[c]
                continue
            # threshold: the penalty of the first visible camera past the k nearest
            thr = -1.0
            m = 0
            pmax = 0.0
            for c in range(n_in):
                if vis_cam[idx[c]]:
                    if m == k_blend:
                        thr = pen[c]
                        break
                    pmax = pen[c]
                    m += 1
            if thr < 0.0:
                thr = 2.0 * pmax + 1e-6
            acc[0] = 0.0
            acc[1] = 0.0
            acc[2] = 0.0
            wsum = 0.0
            m = 0
            for c in range(n_in):
                if not vis_cam[idx[c]]:
                    continue
                if m == k_blend:
                    break
                m += 1
                pc = max(pen[c], 1e-12)
                w = (1.0 - pc / thr) / pc
                if w <= 0.0:
                    continue
                i = idx[c]
                _bilinear_rgb(img, img_off[i], img_hw[i, 0], img_hw[i, 1], us[c], vs[c], col)
                for ch in range(3):
                    acc[ch] += w * col[ch]
                wsum += w
            if wsum > 0.0:
                for ch in range(3):
                    color_out[y, x, ch] = acc[ch] / wsum
            else:
                # every blended weight vanished (tied penalties): the nearest visible camera
                c = 0
                while not vis_cam[idx[c]]:
                    c += 1
                i = idx[c]
                _bilinear_rgb(img, img_off[i], img_hw[i, 0], img_hw[i, 1], us[c], vs[c], col)
                for ch in range(3):
                    color_out[y, x, ch] = col[ch]


@kernel
def zbuffer_points(points, normals, eye, P, out):
    """Nearest depth of points per pixel: a point z-buffer (serial: pixels are shared).

    points, normals : (M, 3) float64, world; only points whose normal faces ``eye``
    (``n . (eye - p) > 0``) are drawn. eye : (3,) float64, the camera centre.
    P : (3, 4) float64, the camera's projection K [R | t].
    out : (h, w) float32, filled with NaN by the caller; each point lands in the pixel whose
    centre is nearest its projection and keeps the smallest depth there (NaN: no point).
    """
    h, w = out.shape
    for m in range(points.shape[0]):
        x, y, z = points[m, 0], points[m, 1], points[m, 2]
        facing = (
            normals[m, 0] * (eye[0] - x)
            + normals[m, 1] * (eye[1] - y)
            + normals[m, 2] * (eye[2] - z)
        )
        if not facing > 0.0:
            continue
        d = P[2, 0] * x + P[2, 1] * y + P[2, 2] * z + P[2, 3]
        if not d > 0.0:
            continue
        u = (P[0, 0] * x + P[0, 1] * y + P[0, 2] * z + P[0, 3]) / d
        v = (P[1, 0] * x + P[1, 1] * y + P[1, 2] * z + P[1, 3]) / d
        j = int(np.floor(u + 0.5))
        i = int(np.floor(v + 0.5))
        if 0 <= i < h and 0 <= j < w:
            cur = out[i, j]
            if not (cur <= d):  # NaN (empty) or farther
                out[i, j] = d
