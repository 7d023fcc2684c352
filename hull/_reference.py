"""Slow, obviously-correct numpy twins of the kernels in :mod:`hull._kernels`.

For tests only: they sample densely where the kernels are exact, and loop where the kernels
are clever.
"""

from __future__ import annotations

import numpy as np


def inside_silhouette(mask: np.ndarray, u: np.ndarray, v: np.ndarray, model: str, thr: float):
    """Whether image points (u, v) lie inside a silhouette.

    Parameters
    ----------
    mask : (H, W) float, 0..1 values
    u, v : (N,) float, image coordinates (pixel centres at integers)
    model : {"pixel", "linear"}
        "pixel": the value of the pixel the point falls in. "linear": the value interpolated
        over the triangles of each cell (cut along the down-right diagonal). Pixels beyond the
        image count as 0.
    thr : float
    """
    H, W = mask.shape
    u = np.asarray(u, np.float64)
    v = np.asarray(v, np.float64)

    def val(i, j):
        ok = (i >= 0) & (i < H) & (j >= 0) & (j < W)
        out = np.zeros(i.shape)
        out[ok] = mask[i[ok], j[ok]]
        return out

    if model == "pixel":
        return val(np.floor(v + 0.5).astype(np.int64), np.floor(u + 0.5).astype(np.int64)) >= thr
    i0 = np.floor(v).astype(np.int64)
    j0 = np.floor(u).astype(np.int64)
    fy = v - i0
    fx = u - j0
    f00 = val(i0, j0)
    f01 = val(i0, j0 + 1)
    f10 = val(i0 + 1, j0)
    f11 = val(i0 + 1, j0 + 1)
    # upper-right triangle (0,0)-(0,1)-(1,1) where fx >= fy, else (0,0)-(1,1)-(1,0)
    up = f00 + fx * (f01 - f00) + fy * (f11 - f01)
    lo = f00 + fy * (f10 - f00) + fx * (f11 - f10)
    return np.where(fx >= fy, up, lo) >= thr


def point_in_hull(
    points, cameras, masks, *, model="linear", thr=0.5, outside="unknown", min_views=2, box=None
):
    """Whether world points lie in the visual hull.

    A point is in the hull when, for every camera, it is inside the silhouette if it projects
    into the image in front of the camera (outside the image or behind: kept when that
    camera's policy is "unknown", carved when "empty"), it lies inside at least ``min_views``
    silhouettes, and it lies inside ``box`` when one is given.

    Parameters
    ----------
    points : (N, 3) float, world
    cameras : sequence of Camera
    masks : sequence of (H, W) float 0..1
    outside : "unknown", "empty", or a sequence of them, one per camera
    box : (6,) float (xmin, xmax, ymin, ymax, zmin, zmax), optional
    """
    pts = np.asarray(points, np.float64)
    keep = np.ones(len(pts), bool)
    if box is not None:
        b = np.asarray(box, np.float64)
        for ax in range(3):
            keep &= (pts[:, ax] >= b[2 * ax]) & (pts[:, ax] <= b[2 * ax + 1])
    count = np.zeros(len(pts), np.int64)
    policies = [outside] * len(cameras) if isinstance(outside, str) else list(outside)
    for cam, m, pol in zip(cameras, masks, policies, strict=True):
        P = np.asarray(cam.K) @ np.hstack([np.asarray(cam.R), np.asarray(cam.t).reshape(3, 1)])
        h = pts @ P[:, :3].T + P[:, 3]
        front = h[:, 2] > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(front, h[:, 0] / h[:, 2], np.nan)
            v = np.where(front, h[:, 1] / h[:, 2], np.nan)
        H, W = m.shape
        inimg = front & (u >= -0.5) & (u <= W - 0.5) & (v >= -0.5) & (v <= H - 0.5)
        ins = np.zeros(len(pts), bool)
        ins[inimg] = inside_silhouette(m, u[inimg], v[inimg], model, thr)
        count += ins
        if pol == "unknown":
            keep &= ins | ~inimg
        else:
            keep &= ins
    keep &= count >= min_views
    return keep


def hull_depth_dense(
    cameras,
    masks,
    virtual,
    pixels,
    near,
    far,
    *,
    n_samples=4000,
    model="linear",
    thr=0.5,
    outside="unknown",
    min_views=2,
    box=None,
):
    """First-inside depth along pixel rays by dense sampling.

    Parameters
    ----------
    pixels : (N, 2) float, (x, y) pixel coordinates of the virtual camera
    near, far : float, depth range along the virtual camera's z
    n_samples : int, samples per ray, evenly spaced over [near, far] (ends included)

    Returns
    -------
    (N,) float64, the depth of the first sample inside the hull, NaN where none is.
    """
    pix = np.asarray(pixels, np.float64)
    Kinv = np.linalg.inv(np.asarray(virtual.K, np.float64))
    R = np.asarray(virtual.R, np.float64)
    c = -R.T @ np.asarray(virtual.t, np.float64).reshape(3)
    d = (np.hstack([pix, np.ones((len(pix), 1))]) @ Kinv.T) @ R  # z = 1 rays in world
    s = np.linspace(near, far, n_samples)
    out = np.full(len(pix), np.nan)
    for k in range(len(pix)):
        pts = c + s[:, None] * d[k]
        ins = point_in_hull(
            pts,
            cameras,
            masks,
            model=model,
            thr=thr,
            outside=outside,
            min_views=min_views,
            box=box,
        )
        idx = np.flatnonzero(ins)
        if len(idx):
            out[k] = s[idx[0]]
    return out


# ------------------------------------------------------------- analytic test scenes
def ellipsoid_hits(camera, centres, radii, rotations=None, uv=None):
    """Exact ray casting of a union of ellipsoids: the nearest hit depth along camera z.

    For tests and benchmarks, where it renders exact silhouettes and ground-truth depth.

    Parameters
    ----------
    camera : Camera
    centres : (M, 3) float, metres
    radii : (M, 3) float, semi-axes along each ellipsoid's own axes
    rotations : (M, 3, 3) float, optional; columns are the ellipsoid's axes in world
    uv : (N, 2) float, optional pixel positions (default every pixel centre)

    Returns
    -------
    (H, W) or (N,) float64, depth along the camera's z of the nearest hit, NaN where none.
    """
    centres = np.asarray(centres, np.float64).reshape(-1, 3)
    radii = np.asarray(radii, np.float64).reshape(-1, 3)
    if rotations is None:
        rotations = np.broadcast_to(np.eye(3), (len(centres), 3, 3))
    o, d = camera.pixel_rays(uv)
    shape = d.shape[:-1]
    d = d.reshape(-1, 3)
    zdir = np.asarray(camera.R)[2]
    best = np.full(len(d), np.inf)
    for c, r, Rm in zip(centres, radii, rotations, strict=True):
        oc = (o - c) @ Rm / r  # ellipsoid frame, scaled to a unit sphere
        dl = (d @ Rm) / r
        a = np.einsum("ij,ij->i", dl, dl)
        b = dl @ oc
        cc = oc @ oc - 1.0
        disc = b * b - a * cc
        ok = disc >= 0
        sq = np.sqrt(np.where(ok, disc, 0.0))
        t0 = (-b - sq) / a
        t1 = (-b + sq) / a
        t = np.where(t0 > 0, t0, t1)
        ok &= t > 0
        best = np.where(ok & (t < best), t, best)
    z = best * (d @ zdir)
    z[~np.isfinite(best)] = np.nan
    return z.reshape(shape)


def supersampled_mask(camera, centres, radii, rotations=None, factor=1):
    """(H, W) float32 coverage of a union of ellipsoids, ``factor`` x ``factor`` samples per
    pixel (1: the exact binary mask at pixel centres)."""
    H, W = camera.height, camera.width
    if factor == 1:
        return np.isfinite(ellipsoid_hits(camera, centres, radii, rotations)).astype(np.float32)
    off = (np.arange(factor) + 0.5) / factor - 0.5
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    acc = np.zeros((H, W))
    for oy in off:
        for ox in off:
            uv = np.stack([(xs + ox).ravel(), (ys + oy).ravel()], axis=1)
            acc += np.isfinite(ellipsoid_hits(camera, centres, radii, rotations, uv)).reshape(H, W)
    return (acc / factor**2).astype(np.float32)


def humanoid_ellipsoids():
    """A humanoid-ish union of ellipsoids, 1.8 m tall, feet at y = 0, facing +z.

    Returns
    -------
    centres (M, 3), radii (M, 3), rotations (M, 3, 3)
    """

    def rot_z(deg):
        a = np.radians(deg)
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])

    parts = [
        ((0.0, 1.68, 0.0), (0.10, 0.12, 0.11), 0),  # head
        ((0.0, 1.52, 0.0), (0.05, 0.06, 0.05), 0),  # neck
        ((0.0, 1.22, 0.0), (0.20, 0.30, 0.12), 0),  # torso
        ((0.0, 0.92, 0.0), (0.17, 0.12, 0.11), 0),  # hips
        ((-0.30, 1.20, 0.02), (0.05, 0.28, 0.05), -20),  # arms
        ((0.30, 1.20, 0.02), (0.05, 0.28, 0.05), 20),
        ((-0.10, 0.45, 0.0), (0.075, 0.42, 0.08), -3),  # legs
        ((0.10, 0.45, 0.0), (0.075, 0.42, 0.08), 3),
        ((-0.11, 0.04, 0.06), (0.05, 0.04, 0.11), 0),  # feet
        ((0.11, 0.04, 0.06), (0.05, 0.04, 0.11), 0),
    ]
    centres = np.array([p[0] for p in parts])
    radii = np.array([p[1] for p in parts])
    rots = np.array([rot_z(p[2]) for p in parts])
    return centres, radii, rots


# ------------------------------------------------------------------------- texture
def _bilinear(img, u, v):
    h, w = img.shape[:2]
    uu = min(max(u, 0.0), w - 1.0)
    vv = min(max(v, 0.0), h - 1.0)
    j0 = min(int(np.floor(uu)), max(w - 2, 0))
    i0 = min(int(np.floor(vv)), max(h - 2, 0))
    j1 = min(j0 + 1, w - 1)
    i1 = min(i0 + 1, h - 1)
    fx = uu - j0
    fy = vv - i0
    top = img[i0, j0] * (1 - fx) + img[i0, j1] * fx
    bot = img[i1, j0] * (1 - fx) + img[i1, j1] * fx
    return top * (1 - fy) + bot * fy


def texture_loop(depth, virtual, cameras, images, vis_maps, k_blend=3, tol=0.02):
    """Per-pixel loop twin of :func:`hull._kernels.texture.blend_texture`.

    Parameters
    ----------
    depth : (H, W) float, the virtual view's hull depth (NaN off the hull)
    virtual : Camera
    cameras : sequence of N Camera; images : sequence of N (H_i, W_i, 3) float
    vis_maps : sequence of N (depth (h_i, w_i), camera) pairs, each camera's own hull depth
    k_blend, tol : as in :class:`hull.texture.TextureConfig`

    Returns
    -------
    color (H, W, 3) float64, seen_by (H, W) uint64
    """
    H, W = depth.shape
    color = np.zeros((H, W, 3))
    seen = np.zeros((H, W), np.uint64)
    o = -np.asarray(virtual.R).T @ np.asarray(virtual.t)
    Kinv = np.linalg.inv(np.asarray(virtual.K))
    for y in range(H):
        for x in range(W):
            d = depth[y, x]
            if not np.isfinite(d):
                continue
            ray = np.asarray(virtual.R).T @ (Kinv @ np.array([x, y, 1.0]))
            X = o + d * ray
            cands = []  # (penalty, i, u, v, visible)
            for i, cam in enumerate(cameras):
                pc = np.asarray(cam.R) @ X + np.asarray(cam.t)
                if not pc[2] > 0:
                    continue
                uvw = np.asarray(cam.K) @ pc
                u, v = uvw[0] / uvw[2], uvw[1] / uvw[2]
                if u < -0.5 or v < -0.5 or u > cam.width - 0.5 or v > cam.height - 0.5:
                    continue
                vd, vc = vis_maps[i]
                q = np.asarray(vc.K) @ (np.asarray(vc.R) @ X + np.asarray(vc.t))
                qu, qv = q[0] / q[2], q[1] / q[2]
                taps = []
                for di in (0, 1):
                    for dj in (0, 1):
                        ii = int(np.clip(np.floor(qv) + di, 0, vd.shape[0] - 1))
                        jj = int(np.clip(np.floor(qu) + dj, 0, vd.shape[1] - 1))
                        if np.isfinite(vd[ii, jj]):
                            taps.append(vd[ii, jj])
                visible = bool(taps) and pc[2] <= max(taps) * (1 + tol)
                c = -np.asarray(cam.R).T @ np.asarray(cam.t)
                a = X - c
                cosang = a @ ray / (np.linalg.norm(a) * np.linalg.norm(ray))
                cands.append((max(1.0 - cosang, 0.0), i, u, v, visible))
            if not cands:
                continue
            cands.sort(key=lambda t: t[0])
            vis = [cd for cd in cands if cd[4]]
            seen[y, x] = sum(np.uint64(1) << np.uint64(cd[1]) for cd in vis) if vis else 0
            if not vis:
                _, i, u, v, _ = cands[0]
                color[y, x] = _bilinear(images[i], u, v)
                continue
            thr = vis[k_blend][0] if len(vis) > k_blend else 2.0 * vis[-1][0] + 1e-6
            acc = np.zeros(3)
            wsum = 0.0
            for pen, i, u, v, _ in vis[:k_blend]:
                pc_ = max(pen, 1e-12)
                w = (1.0 - pc_ / thr) / pc_
                if w <= 0:
                    continue
                acc += w * _bilinear(images[i], u, v)
                wsum += w
            if wsum > 0:
                color[y, x] = acc / wsum
            else:
                _, i, u, v, _ = vis[0]
                color[y, x] = _bilinear(images[i], u, v)
    return color, seen


def ellipsoid_outline_masks(camera, centres, radii, rotations=None, factor=1):
    """(H, W) float32 coverage of a union of ellipsoids from their projected outlines.

    Each ellipsoid's outline is the conic ``C = (P Q* P^T)^-1`` of its dual quadric Q*, so a
    sample is inside when ``x^T C x`` has the sign it has at the projected centre. Exact and
    fast; every ellipsoid must lie wholly in front of the camera. ``factor`` x ``factor``
    samples per pixel (1: the binary mask at pixel centres).
    """
    centres = np.asarray(centres, np.float64).reshape(-1, 3)
    radii = np.asarray(radii, np.float64).reshape(-1, 3)
    if rotations is None:
        rotations = np.broadcast_to(np.eye(3), (len(centres), 3, 3))
    P = np.asarray(camera.K) @ np.hstack([np.asarray(camera.R), np.asarray(camera.t).reshape(3, 1)])
    H, W = camera.height, camera.width
    off = (np.arange(factor) + 0.5) / factor - 0.5
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    acc = np.zeros((H, W))
    conics = []
    for c, r, Rm in zip(centres, radii, rotations, strict=True):
        A = Rm @ np.diag(1.0 / r**2) @ Rm.T
        Q = np.zeros((4, 4))
        Q[:3, :3] = A
        Q[:3, 3] = -A @ c
        Q[3, :3] = -A @ c
        Q[3, 3] = c @ A @ c - 1.0
        Cs = P @ np.linalg.inv(Q) @ P.T
        Cm = np.linalg.inv(Cs)
        ch = P @ np.append(c, 1.0)
        sign = np.sign(ch @ Cm @ ch)
        conics.append(Cm * sign)  # positive inside
    for oy in off:
        for ox in off:
            x = xs + ox
            y = ys + oy
            inside = np.zeros((H, W), bool)
            for Cm in conics:
                val = (
                    Cm[0, 0] * x * x
                    + 2 * Cm[0, 1] * x * y
                    + Cm[1, 1] * y * y
                    + 2 * Cm[0, 2] * x
                    + 2 * Cm[1, 2] * y
                    + Cm[2, 2]
                )
                inside |= val > 0
            acc += inside
    return (acc / factor**2).astype(np.float32)


def zbuffer_points_reference(points, normals, eye, P, shape: tuple[int, int]) -> np.ndarray:
    """Twin of ``_kernels.texture.zbuffer_points``: (h, w) float32 nearest depth per pixel,
    NaN where empty."""
    h, w = shape
    points = np.asarray(points, np.float64)
    points = points[np.sum(np.asarray(normals) * (np.asarray(eye) - points), axis=1) > 0]
    hom = points @ P[:, :3].T + P[:, 3]
    d = hom[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        j = np.floor(hom[:, 0] / d + 0.5)
        i = np.floor(hom[:, 1] / d + 0.5)
    ok = (d > 0) & (i >= 0) & (i < h) & (j >= 0) & (j < w)
    zb = np.full(h * w, np.inf)
    np.minimum.at(zb, (i[ok] * w + j[ok]).astype(np.int64), d[ok])
    zb[np.isinf(zb)] = np.nan
    return zb.reshape(h, w).astype(np.float32)


def inside_cells_reference(mask: np.ndarray, thr: float) -> np.ndarray:
    """Twin of :func:`hull._kernels.masks.inside_cells`: (H, W) uint8, 1 where the cell between
    pixel centres (i, j) and (i + 1, j + 1) has all four corners strictly above ``thr``."""
    m = np.asarray(mask, np.float64) > thr
    out = np.zeros(m.shape, np.uint8)
    out[:-1, :-1] = m[:-1, :-1] & m[:-1, 1:] & m[1:, :-1] & m[1:, 1:]
    return out


def convex_hull_2d_reference(pts: np.ndarray) -> np.ndarray:
    """Convex hull of (n, 2) points: Andrew's monotone chain over Python lists.

    Counter-clockwise (in x right, y up terms; clockwise on screen with y down), collinear
    points dropped, the unique points themselves when there are at most two.
    """
    p = np.unique(np.asarray(pts, np.float64), axis=0)
    if len(p) <= 2:
        return p
    p = p[np.lexsort((p[:, 1], p[:, 0]))]

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    chains = []
    for seq in (p, p[::-1]):
        chain: list = []
        for q in seq:
            while len(chain) >= 2 and cross(chain[-2], chain[-1], q) <= 0:
                chain.pop()
            chain.append(q)
        chains.append(chain[:-1])
    return np.array(chains[0] + chains[1])


def pool_visibility_reference(depth: np.ndarray) -> np.ndarray:
    """(h + 1, w + 1) float32: the largest finite depth among the 2x2 taps, clamped to the
    map, whose floored coordinates are (a - 1, b - 1); -1 where all four are NaN."""
    h, w = depth.shape
    out = np.empty((h + 1, w + 1), np.float32)
    for a in range(h + 1):
        for b in range(w + 1):
            rows = {min(max(a - 1, 0), h - 1), min(a, h - 1)}
            cols = {min(max(b - 1, 0), w - 1), min(b, w - 1)}
            taps = [depth[r, c] for r in rows for c in cols if np.isfinite(depth[r, c])]
            out[a, b] = max(taps) if taps else -1.0
    return out


def photo_carve_reference(
    depth,
    band,
    virtual,
    cameras,
    images,
    masks,
    mask_thr,
    vis_maps,
    tol,
    n_cams,
    min_cams,
    threshold,
    step,
    n_steps,
):
    """Twin of :func:`hull._kernels.photo.photo_carve`, one point at a time.

    ``images`` (N, H, W, 3) linear RGB, ``masks`` (N, H, W) float, ``vis_maps`` the cameras'
    own hull depths (:class:`hull.visual_hull.HullDepth`, any resolution). Returns the
    (H, W) bool carved mask.
    """
    R = np.asarray(virtual.R, np.float64)
    origin = -R.T @ np.asarray(virtual.t, np.float64).reshape(3)
    Kinv = np.linalg.inv(np.asarray(virtual.K, np.float64))
    Ps = [
        np.asarray(c.K) @ np.hstack([np.asarray(c.R), np.asarray(c.t).reshape(3, 1)])
        for c in cameras
    ]
    Vs = [
        np.asarray(m.camera.K)
        @ np.hstack([np.asarray(m.camera.R), np.asarray(m.camera.t).reshape(3, 1)])
        for m in vis_maps
    ]
    centres = [-np.asarray(c.R).T @ np.asarray(c.t).reshape(3) for c in cameras]
    carved = np.zeros(depth.shape, bool)
    for y, x in zip(*np.nonzero(band & np.isfinite(depth)), strict=True):
        ray = R.T @ (Kinv @ np.array([x, y, 1.0]))
        keep = False
        for k in range(n_steps):
            X = origin + (float(depth[y, x]) + k * step) * ray
            seen, left = [], False
            for i in range(len(cameras)):
                h = Ps[i] @ np.append(X, 1.0)
                if not h[2] > 0:
                    continue
                u, v = h[0] / h[2], h[1] / h[2]
                hh, ww = masks[i].shape
                if u < -0.5 or v < -0.5 or u > ww - 0.5 or v > hh - 0.5:
                    continue
                i0, j0 = int(np.floor(v + 0.5)), int(np.floor(u + 0.5))
                near = masks[i][max(i0 - 1, 0) : i0 + 2, max(j0 - 1, 0) : j0 + 2]
                if not (near >= mask_thr).any():
                    left = True
                    break
                q = Vs[i] @ np.append(X, 1.0)
                vd = vis_maps[i].depth
                r0, c0 = int(np.floor(q[1] / q[2])), int(np.floor(q[0] / q[2]))
                taps = [
                    vd[min(max(r, 0), vd.shape[0] - 1), min(max(c, 0), vd.shape[1] - 1)]
                    for r in (r0, r0 + 1)
                    for c in (c0, c0 + 1)
                ]
                taps = [t for t in taps if np.isfinite(t)]
                if not taps or not h[2] <= max(taps) * (1.0 + tol):
                    continue
                to_x = X - centres[i]
                pen = max(1.0 - to_x @ ray / (np.linalg.norm(to_x) * np.linalg.norm(ray)), 0.0)
                seen.append((pen, i, u, v))
            if left:
                break
            seen.sort(key=lambda s: s[0])  # stable: ties keep camera order
            seen = seen[:n_cams]
            if len(seen) < min_cams:
                keep = True
                break
            cols = []
            for _, i, u, v in seen:
                hh, ww = images[i].shape[:2]
                uu, vv = min(max(u, 0.0), ww - 1.0), min(max(v, 0.0), hh - 1.0)
                j0, i0 = min(int(uu), ww - 2), min(int(vv), hh - 2)
                fx, fy = uu - j0, vv - i0
                im = images[i].astype(np.float64)
                c = (im[i0, j0] * (1 - fx) + im[i0, j0 + 1] * fx) * (1 - fy) + (
                    im[i0 + 1, j0] * (1 - fx) + im[i0 + 1, j0 + 1] * fx
                ) * fy
                cols.append(np.sqrt(np.maximum(c, 0.0)))
            cols = np.array(cols)
            if (cols.max(axis=0) - cols.min(axis=0)).max() <= threshold:
                keep = True
                break
        carved[y, x] = not keep
    return carved


def sweep_costs_reference(
    depth, virtual, cameras, images, masks, mask_thr, vis_maps, tol, n_cams, step, n_steps
):
    """Twin of :func:`hull._kernels.refine.sweep_costs`, one point at a time.

    ``images`` (N, H, W, 3) linear RGB, ``masks`` (N, H, W) float, ``vis_maps`` the cameras'
    own hull depths (:class:`hull.visual_hull.HullDepth`, any resolution). Returns the
    (H, W, n_steps) float costs and bool validity.
    """
    R = np.asarray(virtual.R, np.float64)
    origin = -R.T @ np.asarray(virtual.t, np.float64).reshape(3)
    Kinv = np.linalg.inv(np.asarray(virtual.K, np.float64))
    Ps = [
        np.asarray(c.K) @ np.hstack([np.asarray(c.R), np.asarray(c.t).reshape(3, 1)])
        for c in cameras
    ]
    Vs = [
        np.asarray(m.camera.K)
        @ np.hstack([np.asarray(m.camera.R), np.asarray(m.camera.t).reshape(3, 1)])
        for m in vis_maps
    ]
    centres = [-np.asarray(c.R).T @ np.asarray(c.t).reshape(3) for c in cameras]

    def image_point(i, X):
        h = Ps[i] @ np.append(X, 1.0)
        if not h[2] > 0:
            return None
        u, v = h[0] / h[2], h[1] / h[2]
        hh, ww = masks[i].shape
        if u < -0.5 or v < -0.5 or u > ww - 0.5 or v > hh - 0.5:
            return None
        return u, v, h[2]

    def bilinear(i, u, v):
        hh, ww = images[i].shape[:2]
        uu, vv = min(max(u, 0.0), ww - 1.0), min(max(v, 0.0), hh - 1.0)
        j0, i0 = min(int(uu), ww - 2), min(int(vv), hh - 2)
        fx, fy = uu - j0, vv - i0
        im = images[i].astype(np.float64)
        return (im[i0, j0] * (1 - fx) + im[i0, j0 + 1] * fx) * (1 - fy) + (
            im[i0 + 1, j0] * (1 - fx) + im[i0 + 1, j0 + 1] * fx
        ) * fy

    H, W = depth.shape
    cost = np.zeros((H, W, n_steps))
    valid = np.zeros((H, W, n_steps), bool)
    for y, x in zip(*np.nonzero(np.isfinite(depth)), strict=True):
        ray = R.T @ (Kinv @ np.array([x, y, 1.0]))
        X = origin + float(depth[y, x]) * ray
        seen = []
        for i in range(len(cameras)):
            p = image_point(i, X)
            if p is None:
                continue
            q = Vs[i] @ np.append(X, 1.0)
            vd = vis_maps[i].depth
            r0, c0 = int(np.floor(q[1] / q[2])), int(np.floor(q[0] / q[2]))
            taps = [
                vd[min(max(r, 0), vd.shape[0] - 1), min(max(c, 0), vd.shape[1] - 1)]
                for r in (r0, r0 + 1)
                for c in (c0, c0 + 1)
            ]
            taps = [t for t in taps if np.isfinite(t)]
            if not taps or not p[2] <= max(taps) * (1.0 + tol):
                continue
            to_x = X - centres[i]
            pen = max(1.0 - to_x @ ray / (np.linalg.norm(to_x) * np.linalg.norm(ray)), 0.0)
            seen.append((pen, i))
        seen.sort(key=lambda s: s[0])  # stable: ties keep camera order
        chosen = [i for _, i in seen[:n_cams]]
        if len(chosen) < 2:
            valid[y, x, 0] = True
            continue
        for k in range(n_steps):
            X = origin + (float(depth[y, x]) + k * step) * ray
            left = False
            for i in range(len(cameras)):
                p = image_point(i, X)
                if p is None:
                    continue
                hh, ww = masks[i].shape
                i0 = min(max(int(np.floor(p[1] + 0.5)), 0), hh - 1)
                j0 = min(max(int(np.floor(p[0] + 0.5)), 0), ww - 1)
                if not (
                    masks[i][max(i0 - 1, 0) : i0 + 2, max(j0 - 1, 0) : j0 + 2] >= mask_thr
                ).any():
                    left = True
                    break
            if left:
                break
            cols = []
            for i in chosen:
                h = Ps[i] @ np.append(X, 1.0)
                cols.append(np.sqrt(np.maximum(bilinear(i, h[0] / h[2], h[1] / h[2]), 0.0)))
            cost[y, x, k] = np.array(cols).var(axis=0).mean()
            valid[y, x, k] = True
    return cost, valid


def srgb8_encode_reference(x: np.ndarray) -> np.ndarray:
    """Twin of :func:`hull._kernels.srgb.srgb8_encode`: the IEC 61966-2-1 formula in float32,
    rounded to 8 bits (NaN as 0)."""
    x = np.clip(np.nan_to_num(np.asarray(x, np.float32), nan=0.0), 0.0, 1.0)
    y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(y * 255.0).astype(np.uint8)


def srgb_display_reference(x: np.ndarray) -> np.ndarray:
    """Twin of :func:`hull._kernels.srgb.srgb_display`: the formula in float64 (NaN kept)."""
    x = np.clip(np.asarray(x, np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def unit_mask_reference(src: np.ndarray, scale: float, thr: float):
    """Twin of :func:`hull._kernels.masks.unit_mask`: ``(out, (i0, i1, j0, j1), n_bad)`` with
    ``out = float32(src) * float32(scale)``, the box of ``out >= thr`` ((H, -1, W, -1)
    when empty) and the count of NaN or infinite values."""
    a = np.asarray(src)
    out = a.astype(np.float32) * np.float32(scale)
    H, W = a.shape
    with np.errstate(invalid="ignore"):
        on = out.astype(np.float64) >= thr
    rows, cols = np.flatnonzero(on.any(axis=1)), np.flatnonzero(on.any(axis=0))
    box = (
        (int(rows[0]), int(rows[-1]), int(cols[0]), int(cols[-1])) if len(rows) else (H, -1, W, -1)
    )
    return out, box, int((~np.isfinite(out)).sum())


def fill_between_rays_reference(depth: np.ndarray, starts: np.ndarray, rel_tol: float):
    """Loop twin of :func:`hull._kernels.ibvh.fill_between_rays`: (depth, starts, exact), new
    arrays, from a map traced at the even rows' even columns (NaN / False elsewhere)."""
    depth = depth.astype(np.float32).copy()
    starts = starts.astype(bool).copy()
    H, W = depth.shape
    exact = np.zeros((H, W), bool)
    for y in range(H):
        for x in range(W):
            if y % 2 == 0 and x % 2 == 0:
                continue
            rows = sorted({y - y % 2, y + y % 2})
            cols = sorted({x - x % 2, x + x % 2})
            inside = [(r, c) for r in rows for c in cols if r < H and c < W]
            d = np.array([depth[r, c] for r, c in inside], np.float64)
            s = np.array([starts[r, c] for r, c in inside])
            hit = np.isfinite(d)
            if not hit.any():
                continue  # a miss (a neighbour past the image counts only next to a hit)
            if len(inside) < len(rows) * len(cols):
                exact[y, x] = True
            elif hit.all() and d.max() - d.min() <= rel_tol * d.min() and s.all() == s.any():
                depth[y, x] = len(d) / np.sum(1.0 / d)
                starts[y, x] = s.all()
            else:
                exact[y, x] = True
    return depth, starts, exact


def merge_collinear_reference(slots: np.ndarray, is_edge: np.ndarray):
    """Loop twin of :func:`hull._kernels.contours.merge_collinear`: (slots, is_edge), new arrays.

    Each loop is cut out as its list of vertices; a vertex goes where the edges before and
    after it (cyclically) are parallel and point the same way; the loop restarts at its
    first vertex kept (as it was where none or fewer than three are)."""
    out, out_edge = [], []
    ends = np.flatnonzero(~np.asarray(is_edge, bool))
    start = 0
    for end in ends:
        loop = [np.asarray(p, np.float64) for p in slots[start:end]]
        m = len(loop)
        keep = []
        for k in range(m):
            u = loop[k] - loop[k - 1]
            v = loop[(k + 1) % m] - loop[k]
            straight = u[0] * v[1] - u[1] * v[0] == 0.0 and float(u @ v) > 0.0
            keep.append(not straight)
        if m < 3 or not any(keep):
            keep = [True] * m
        first = keep.index(True)
        kept = [loop[(first + r) % m] for r in range(m) if keep[(first + r) % m]]
        out.extend(kept + [loop[first]])
        out_edge.extend([True] * len(kept) + [False])
        start = end + 1
    return np.array(out, np.float64).reshape(-1, 2), np.array(out_edge, bool)


def silhouette_cut_reference(poly, P, slots, nonempty, eps_scale, tol, share, max_points) -> bool:
    """:func:`hull._kernels.polyhedra.silhouette_cut` in whole-array numpy, one camera at a time
    (``slots``: a list of each camera's (S_i, 2) contour points)."""
    for i in np.flatnonzero(nonempty):
        h = poly @ P[i, :, :3].T + P[i, :, 3]
        eps = eps_scale * float(np.linalg.norm(P[i, 2, :3]))
        front = h[:, 2] > eps
        if not front.any():
            continue
        if not front.all():
            a, b = h[front][:, None, :], h[~front][None, :, :]
            w = (eps - a[..., 2:]) / (b[..., 2:] - a[..., 2:])
            h = np.concatenate([h[front], (a + w * (b - a)).reshape(-1, 3)])
        corners = convex_hull_2d_reference(h[:, :2] / h[:, 2:])
        if len(corners) < 3:
            continue
        pts = np.asarray(slots[i], np.float64).reshape(-1, 2)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if not len(pts):
            continue
        pts = pts[:: max(1, len(pts) // max_points)]
        edge = np.roll(corners, -1, axis=0) - corners
        normal = np.stack([edge[:, 1], -edge[:, 0]], axis=1)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        dist = pts @ normal.T - np.einsum("ek,ek->e", corners, normal)
        if (dist.max(axis=1) > tol).sum() > share * len(pts):
            return True
    return False
