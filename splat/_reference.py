"""Slow, obviously-correct versions of splat's kernels (and of its masked cv2 filters).

Pixel loops in plain Python and float64 arithmetic; for tiny images in the tests only.
Each function states which kernel (or function) it mirrors.
"""

from __future__ import annotations

import math

import numpy as np

# ----------------------------------------------------------------------------------- low-pass


def masked_median_reference(depth, mask, radius):
    """Twin of the ``median`` low-pass: median of the in-mask window values at every mask pixel."""
    h, w = depth.shape
    out = np.full((h, w), np.nan, np.float64)
    for i in range(h):
        for j in range(w):
            if not mask[i, j]:
                continue
            win = depth[max(i - radius, 0) : i + radius + 1, max(j - radius, 0) : j + radius + 1]
            wm = mask[max(i - radius, 0) : i + radius + 1, max(j - radius, 0) : j + radius + 1]
            out[i, j] = np.median(win[wm].astype(np.float64))
    return out


def masked_bilateral_reference(depth, mask, radius, sigma_space, sigma_depth):
    """Twin of the ``bilateral`` low-pass: Gaussian space x range weights over in-mask pixels
    of the circular window of ``radius`` (as ``cv2.bilateralFilter`` with d = 2 radius + 1)."""
    h, w = depth.shape
    out = np.full((h, w), np.nan, np.float64)
    for i in range(h):
        for j in range(w):
            if not mask[i, j]:
                continue
            num = 0.0
            den = 0.0
            for di in range(-radius, radius + 1):
                for dj in range(-radius, radius + 1):
                    ii, jj = i + di, j + dj
                    if di * di + dj * dj > radius * radius:
                        continue
                    if not (0 <= ii < h and 0 <= jj < w and mask[ii, jj]):
                        continue
                    dz = float(depth[ii, jj]) - float(depth[i, j])
                    wt = math.exp(-(di * di + dj * dj) / (2 * sigma_space**2)) * math.exp(
                        -dz * dz / (2 * sigma_depth**2)
                    )
                    num += wt * float(depth[ii, jj])
                    den += wt
            out[i, j] = num / den
    return out


def _symmetric_pairs(mask, i, j, radius):
    """Every offset (di, dj) of the window about (i, j), with its pixel ``a`` and the mirror
    pixel ``b``, where both lie in the image and in the mask (each pair met from both ends)."""
    h, w = mask.shape
    for di in range(-radius, radius + 1):
        for dj in range(-radius, radius + 1):
            if (di, dj) == (0, 0):
                continue
            a, b = (i + di, j + dj), (i - di, j - dj)
            if all(0 <= p < h and 0 <= q < w and mask[p, q] for p, q in (a, b)):
                yield di, dj, a, b


def symmetric_bilateral_reference(depth, mask, radius, sigma_space, sigma_depth):
    """Twin of the ``symmetric`` low-pass: every point-symmetric pair of window pixels that
    are both in the mask, weighted by space and by both range terms, with the centre."""
    h, w = depth.shape
    out = np.full((h, w), np.nan, np.float64)
    for i in range(h):
        for j in range(w):
            if not mask[i, j]:
                continue
            z0 = float(depth[i, j])
            num, den = z0, 1.0
            for di, dj, a, b in _symmetric_pairs(mask, i, j, radius):
                za, zb = float(depth[a]), float(depth[b])
                # each pair is met from either end, adding one of its two pixels each time
                wt = math.exp(
                    -(di * di + dj * dj) / (2 * sigma_space**2)
                    - ((za - z0) ** 2 + (zb - z0) ** 2) / (2 * sigma_depth**2)
                )
                num += wt * za
                den += wt
            out[i, j] = num / den
    return out


def masked_guided_reference(depth, mask, radius, eps):
    """Twin of the ``guided`` low-pass: the self-guided filter whose window statistics run
    over in-mask pixels only, averaged over the windows centred at in-mask pixels."""
    h, w = depth.shape
    x = np.where(mask, depth, 0.0).astype(np.float64)
    a = np.zeros((h, w))
    b = np.zeros((h, w))
    for i in range(h):
        for j in range(w):
            if not mask[i, j]:
                continue
            sl = (
                slice(max(i - radius, 0), i + radius + 1),
                slice(max(j - radius, 0), j + radius + 1),
            )
            vals = x[sl][mask[sl]]
            mu = vals.mean()
            var = vals.var()
            a[i, j] = var / (var + eps)
            b[i, j] = (1 - a[i, j]) * mu
    out = np.full((h, w), np.nan)
    for i in range(h):
        for j in range(w):
            if not mask[i, j]:
                continue
            sl = (
                slice(max(i - radius, 0), i + radius + 1),
                slice(max(j - radius, 0), j + radius + 1),
            )
            mm = mask[sl]
            out[i, j] = a[sl][mm].mean() * x[i, j] + b[sl][mm].mean()
    return out


# ------------------------------------------------------------------------------------ normals


def _pick_reference(z5, zl, okl, zr, okr, thr):
    """Which differences of one axis: 'both', 'left', 'right' or 'none' (see _kernels._pick)."""
    dl = z5 - zl if okl else None
    dr = zr - z5 if okr else None
    if okl and okr:
        if abs(dr - dl) > thr:
            return ("left" if abs(dl) <= abs(dr) else "right"), dl, dr
        return "both", dl, dr
    if okl:
        return "left", dl, dr
    if okr:
        return "right", dl, dr
    return "none", dl, dr


def _difference(mode, minus, centre, plus, none):
    """The neighbour difference of one axis for a choice of :func:`_pick_reference`."""
    if mode == "both":
        return plus - minus
    if mode == "left":
        return centre - minus
    if mode == "right":
        return plus - centre
    return none


def _slope_angle(method, mode, dl, dr, a):
    """The paper's slope angle of one axis: atan of the (central) difference over the
    footprint ``a`` (height), or the mean of the one-sided angles (angle)."""
    if mode == "none":
        return 0.0
    if method == "height":
        d = {"both": lambda: 0.5 * (dl + dr), "left": lambda: dl, "right": lambda: dr}[mode]()
        return math.atan(d / a)
    if mode == "both":
        return 0.5 * (math.atan(dl / a) + math.atan(dr / a))
    return math.atan((dl if mode == "left" else dr) / a)


def normals_reference(
    depth, mask, kinv, method, paper_combine=False, perspective=True, disc=4.0, edge_order=2
) -> np.ndarray:
    """Twin of ``_kernels.normals_grid`` with exact trigonometry (``math.atan``, sin, cos).

    ``method``: "height", "angle" or "cross". ``edge_order`` 2: a one-sided difference
    toward neighbour 1, with neighbour 2 beyond it inside the mask and its chord 1-2 within
    ``disc`` footprints and within ``|z_c - z_1|`` of the chord c-1, is
    ``1.5 (c - 1) - 0.5 (1 - 2)`` (depths, or back-projected points for "cross").
    Returns (H, W, 3) float64, zeros outside.
    """
    h, w = depth.shape
    out = np.zeros((h, w, 3))
    kinv = np.asarray(kinv, np.float64)

    def ray(i, j):
        return np.array(
            [kinv[0, 0] * j + kinv[0, 1] * i + kinv[0, 2], kinv[1, 1] * i + kinv[1, 2], 1.0]
        )

    def ok(i, j):
        return 0 <= i < h and 0 <= j < w and bool(mask[i, j])

    for i in range(h):
        for j in range(w):
            if not mask[i, j]:
                continue
            z5 = float(depth[i, j])
            nb = {}
            for name, (ii, jj) in {
                "l": (i, j - 1),
                "r": (i, j + 1),
                "u": (i - 1, j),
                "d": (i + 1, j),
                "l2": (i, j - 2),
                "r2": (i, j + 2),
                "u2": (i - 2, j),
                "d2": (i + 2, j),
            }.items():
                z = float(depth[ii, jj]) if ok(ii, jj) else z5
                nb[name] = (z, ok(ii, jj), z * ray(ii, jj) if ok(ii, jj) else None)
            ax = z5 * kinv[0, 0]
            ay = z5 * kinv[1, 1]
            mx, dlx, drx = _pick_reference(
                z5, nb["l"][0], nb["l"][1], nb["r"][0], nb["r"][1], disc * ax
            )
            my, dly, dry = _pick_reference(
                z5, nb["u"][0], nb["u"][1], nb["d"][0], nb["d"][1], disc * ay
            )
            r = ray(i, j)
            p5 = z5 * r
            # the second-order difference of one side: (1.5, -0.5) on the centre's chord to
            # neighbour 1 and on neighbour 1's chord to neighbour 2, if 2 continues the slope
            second = {}
            sides = {
                ("x", "left"): "l",
                ("x", "right"): "r",
                ("y", "left"): "u",
                ("y", "right"): "d",
            }
            for axis, mode, a in (("x", mx, ax), ("y", my, ay)):
                side = sides.get((axis, mode))
                if edge_order != 2 or side is None or not nb[side + "2"][1]:
                    continue
                z1, z2 = nb[side][0], nb[side + "2"][0]
                if abs((z1 - z2) - (z5 - z1)) <= min(disc * a, abs(z5 - z1)):
                    sign = 1.0 if mode == "left" else -1.0  # chords point from 1 to c
                    second[axis] = (
                        sign * (1.5 * (z5 - z1) - 0.5 * (z1 - z2)),
                        sign * (1.5 * (p5 - nb[side][2]) - 0.5 * (nb[side][2] - nb[side + "2"][2])),
                    )
            if method == "cross":
                tu = _difference(
                    mx, nb["l"][2], p5, nb["r"][2], z5 * np.array([kinv[0, 0], 0.0, 0.0])
                )
                tv = _difference(
                    my, nb["u"][2], p5, nb["d"][2], z5 * np.array([kinv[0, 1], kinv[1, 1], 0.0])
                )
                tu = second["x"][1] if "x" in second else tu
                tv = second["y"][1] if "y" in second else tv
                n = np.cross(tv, tu)
                if n @ r > 0:
                    n = -n
            else:
                if "x" in second:
                    dlx = drx = second["x"][0]  # the one side in use
                if "y" in second:
                    dly = dry = second["y"][0]
                px = _slope_angle(method, mx, dlx, drx, ax)
                py = _slope_angle(method, my, dly, dry, ay)
                if paper_combine:
                    n = np.array([math.sin(px), math.sin(py), -math.cos(px) * math.cos(py)])
                else:
                    n = np.array(
                        [
                            math.sin(px) * math.cos(py),
                            math.sin(py) * math.cos(px),
                            -math.cos(px) * math.cos(py),
                        ]
                    )
                if perspective:
                    n[2] -= n[0] * r[0] + n[1] * r[1]
            out[i, j] = n / np.linalg.norm(n)
    return out


def symmetric_normal_mean_reference(normals, depth, mask, step):
    """Twin of ``_kernels.symmetric_normal_mean``: the centre's normal plus, for every
    offset of the 3x3 window, the normal there if it and its mirror image are inside and
    their depths' second difference about the centre is within ``step``, weighted
    ``exp(-|offset|^2 / 2)``; then unit length. (H, W, 3) float64, zeros outside."""
    h, w = depth.shape
    out = np.zeros((h, w, 3))
    for i in range(h):
        for j in range(w):
            if not mask[i, j]:
                continue
            z0 = float(depth[i, j])
            acc = np.asarray(normals[i, j], np.float64).copy()
            for di, dj, a, b in _symmetric_pairs(mask, i, j, 1):
                if abs(float(depth[a]) + float(depth[b]) - 2 * z0) <= step:
                    acc += math.exp(-(di * di + dj * dj) / 2) * np.asarray(normals[a], np.float64)
            out[i, j] = acc / np.linalg.norm(acc)
    return out


# ------------------------------------------------------------------------------------ surfels


def pixel_radius_reference(z, ray, n, kinv, min_cos):
    """Twin of ``_kernels._pixel_radius``: half the longer diagonal of the pixel's footprint
    parallelogram on the tangent plane. Its edges are the derivatives of the point where the
    ray meets the plane through ``z * ray`` of normal ``n``, as the ray moves by one column /
    one row: ``z (dr - (n . dr) / (n . r) r)``."""
    ray = np.asarray(ray, np.float64)
    n = np.asarray(n, np.float64)
    nr = n @ ray
    lim = min_cos * np.linalg.norm(ray)
    if abs(nr) < lim:
        nr = -lim if nr <= 0 else lim

    def edge(dr):
        return z * (dr - (n @ dr) / nr * ray)

    a = edge(np.array([kinv[0, 0], 0.0, 0.0]))
    b = edge(np.array([kinv[0, 1], kinv[1, 1], 0.0]))
    return 0.5 * max(np.linalg.norm(a + b), np.linalg.norm(a - b))


# Constants of the kernels (splat/_kernels/: footprint.py, contour.py, raster.py), restated:
# the reference is written from the rules, not from the kernel's code.
EDGE_RATIO = 3.0  # a chord this many times the other side's crosses a depth edge
STEP_BOUND = 2.0  # a boundary's tangent-plane step is at most this many inner chords
CONTOUR_STEPS = 2.5  # a contour surfel reaches at most this many inner depth steps back
CONTOUR_MARGIN = 4.0  # ... plus up to this many footprints of depth
EDGE_ON = 2e-3  # splats whose plane passes this close to the camera (relative) are dropped


def _ray(kinv, i, j):
    """Camera ray (z = 1) of pixel (row i, column j)."""
    return np.array(
        [kinv[0, 0] * j + kinv[0, 1] * i + kinv[0, 2], kinv[1, 1] * i + kinv[1, 2], 1.0]
    )


def tangent_step_reference(z, ray, n, dr, min_cos):
    """Where the ray, moved by ``dr``, meets the tangent plane through ``z * ray``, less that
    point: ``z (dr - (n . dr) / (n . r) r)``, ``|n . r|`` at least ``min_cos |r|``."""
    nr = n @ ray
    lim = min_cos * np.linalg.norm(ray)
    if abs(nr) < lim:
        nr = -lim if nr <= 0 else lim
    return z * (dr - (n @ dr) / nr * ray)


def pixel_ellipse_reference(depth, mask, i, j, n, kinv, min_cos=0.2, edge_reach=0.75):
    """Twin of ``_kernels._pixel_ellipse``: the semi-axis vectors A, B (camera space) of
    pixel (i, j)'s ellipse ``{P + s A + t B : s^2 + t^2 <= 1}``, its major semi-axis, and
    the outward direction (du, dv) of a contour pixel ((0, 0) for none).

    Per image axis, with the chords ``c-`` = P - P_before and ``c+`` = P_after - P to the
    valid neighbours and the tangent-plane step ``s``:

    - both neighbours, neither chord over ``EDGE_RATIO`` times the other: the longer chord,
      minus its component along the normal;
    - a boundary (one neighbour, or two across a depth edge: then the shorter chord is the
      inner one): ``sqrt(2) edge_reach s``, ``|s|`` at most ``STEP_BOUND`` inner chords;
    - no neighbour: ``max(sqrt(2) edge_reach, 1)`` steps with ``|cos|`` >= ``min_cos``;

    and A, B are those two vectors over sqrt(2). The outward side of an axis: a neighbour in
    the image that is not valid, or a valid one across a depth edge and deeper.
    """
    h, w = depth.shape
    kinv = np.asarray(kinv, np.float64)
    n = np.asarray(n, np.float64)
    z = float(depth[i, j])
    r = _ray(kinv, i, j)
    p = z * r

    def point(ii, jj):
        if 0 <= ii < h and 0 <= jj < w and mask[ii, jj]:
            return float(depth[ii, jj]) * _ray(kinv, ii, jj)
        return None

    reach = math.sqrt(2.0) * edge_reach
    vecs = []
    out = []
    for (di, dj), dr in (((0, 1), np.array([kinv[0, 0], 0.0, 0.0])),
                         ((1, 0), np.array([kinv[0, 1], kinv[1, 1], 0.0]))):  # fmt: skip
        pm, pp = point(i - di, j - dj), point(i + di, j + dj)
        cm = None if pm is None else p - pm
        cp = None if pp is None else pp - p
        inm = 0 <= i - di < h and 0 <= j - dj < w
        inp = 0 <= i + di < h and 0 <= j + dj < w
        if cm is not None and cp is not None:
            lm, lp = np.linalg.norm(cm), np.linalg.norm(cp)
            if max(lm, lp) <= EDGE_RATIO * min(lm, lp):
                c = cm if lm >= lp else cp
                vecs.append(c - (c @ n) * n)
                out.append(0)
                continue
            inner = min(lm, lp)
            # across the edge: the longer side, if the neighbour there is deeper
            out.append(1 if (lp > lm and cp[2] > 0) else (-1 if (lm > lp and cm[2] < 0) else 0))
        elif cm is not None or cp is not None:
            inner = np.linalg.norm(cm if cm is not None else cp)
            out.append(int(inp and cp is None) - int(inm and cm is None))
        else:
            out.append(int(inp) - int(inm))
            vecs.append(max(reach, 1.0) * tangent_step_reference(z, r, n, dr, min_cos))
            continue
        step = tangent_step_reference(z, r, n, dr, 1e-6)
        ls = np.linalg.norm(step)
        vecs.append(reach * step * min(1.0, STEP_BOUND * inner / ls))
    a, b = vecs[0] / math.sqrt(2.0), vecs[1] / math.sqrt(2.0)
    major = np.linalg.svd(np.stack([a, b], 1), compute_uv=False)[0]
    return a, b, major, out[0], out[1]


def limb_depth_reference(depth, mask, z, inner1, inner2):
    """Twin of ``_kernels._limb_depth``: how far behind a contour pixel (depth ``z``) its
    limb lies, from the parabola ``x(s)`` through (s, x) = (0, 0), (e1, -1), (e2, -2) with
    ``e1``, ``e2`` the depths of the pixels ``inner1``, ``inner2`` (one and two steps inward)
    less ``z``: the smallest s > 0 with x(s) = 1 or x'(s) = 0, at most ``CONTOUR_STEPS |e1|``.
    ``|e1|`` without a valid ``inner2``; 0 without ``inner1`` or where x decreases at 0."""
    h, w = depth.shape

    def ok(q):
        return 0 <= q[0] < h and 0 <= q[1] < w and bool(mask[q])

    if not ok(inner1):
        return 0.0
    e1 = float(depth[inner1]) - z
    if not ok(inner2):
        return abs(e1)
    e2 = float(depth[inner2]) - z
    if abs(e1 * e2 * (e2 - e1)) <= 1e-30:
        return abs(e1)
    b, c = np.linalg.solve([[e1, e1 * e1], [e2, e2 * e2]], [-1.0, -2.0])
    if b <= 0:
        return 0.0
    cands = []
    roots = np.roots([c, b, -1.0]) if abs(c) > 0 else np.array([1.0 / b])
    cands += [float(x.real) for x in np.atleast_1d(roots) if abs(x.imag) < 1e-12 and x.real > 0]
    if c < 0:
        cands.append(-b / (2 * c))
    return min(min(cands), CONTOUR_STEPS * abs(e1))


def contour_surfel_reference(depth, mask, i, j, du, dv, kinv):
    """Twin of ``_kernels._contour_surfel``: (centre, normal, A, B) in camera space of the
    contour surfel of pixel (i, j) with outward direction (du, dv). The plane holds the
    pixel's ray; its normal is the outward image direction made perpendicular to the ray,
    tilted by 1e-3 away from the camera; the ellipse runs from the pixel's point back along
    the ray by the limb depth ``d`` (the larger of the axes' :func:`limb_depth_reference`,
    plus ``min(CONTOUR_MARGIN footprints, d)``), plus a footprint either end, and is a
    footprint ``z max(kinv00, kinv11)`` wide."""
    kinv = np.asarray(kinv, np.float64)
    z = float(depth[i, j])
    r = _ray(kinv, i, j)
    rh = r / np.linalg.norm(r)
    d = 0.0
    if du:
        d = max(d, limb_depth_reference(depth, mask, z, (i, j - du), (i, j - 2 * du)))
    if dv:
        d = max(d, limb_depth_reference(depth, mask, z, (i - dv, j), (i - 2 * dv, j)))
    foot = z * max(kinv[0, 0], kinv[1, 1])
    d += min(CONTOUR_MARGIN * foot, d)
    lat = np.array([du * kinv[0, 0] + dv * kinv[0, 1], dv * kinv[1, 1], 0.0])
    nl = lat - (lat @ rh) * rh
    n = nl / np.linalg.norm(nl) + 1e-3 * rh
    n /= np.linalg.norm(n)
    t = rh - (rh @ n) * n
    t /= np.linalg.norm(t)
    a_long = 0.5 * d * np.linalg.norm(r) + foot
    return z * r + 0.5 * d * r, n, a_long * t, foot * np.cross(n, t)


def surfels_reference(
    depth, mask, normals, albedo, K, R, t, radius_scale=1.0, min_cos=0.2, edge_reach=0.75,
    contours=True,
):  # fmt: skip
    """Twin of ``_kernels.surfels_grid``: (positions, normals, radii, albedo, axes) in world
    space: the valid pixels' ellipses (:func:`pixel_ellipse_reference`) in row-major order,
    then (``contours``) the contour pixels' surfels (:func:`contour_surfel_reference`)."""
    kinv = np.linalg.inv(K)
    R = np.asarray(R, np.float64)
    t = np.asarray(t, np.float64)
    rows = {"pos": [], "nrm": [], "rad": [], "alb": [], "axes": []}
    tail = {k: [] for k in rows}

    def add(to, p, n, a, b, major, alb):
        to["pos"].append(R.T @ (p - t))
        to["nrm"].append(R.T @ n)
        to["axes"].append(radius_scale * np.stack([R.T @ a, R.T @ b]))
        to["rad"].append(radius_scale * major)
        to["alb"].append(np.asarray(alb, np.float64))

    for i, j in zip(*np.nonzero(mask), strict=True):
        z = float(depth[i, j])
        n = normals[i, j].astype(np.float64)
        a, b, major, du, dv = pixel_ellipse_reference(
            depth, mask, i, j, n, kinv, min_cos, edge_reach
        )
        add(rows, z * _ray(kinv, i, j), n, a, b, major, albedo[i, j])
        if contours and (du or dv):
            c, cn, ca, cb = contour_surfel_reference(depth, mask, i, j, du, dv, kinv)
            add(tail, c, cn, ca, cb, max(np.linalg.norm(ca), np.linalg.norm(cb)), albedo[i, j])
    out = [np.array(rows[k] + tail[k]) for k in ("pos", "nrm", "rad", "alb", "axes")]
    if not len(out[0]):
        return (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)),
                np.zeros((0, 2, 3)))  # fmt: skip
    return tuple(out)


# ----------------------------------------------------------------------------------- simplify


def _angle(c):
    return math.degrees(math.acos(min(max(c, -1.0), 1.0)))


def simplify_reference(depth, mask, normals, albedo, K, levels, tau, max_plane_px, max_albedo):
    """Twin of the quadtree simplification: the list of emitted blocks.

    Angles use ``math.acos``; the kernel's polynomial acos differs by at most 0.004 deg, so
    compare with thresholds no block error lies that close to.

    Returns
    -------
    list of (level, block_row, block_col, stats) with stats a dict (mean normal ``n``, mean
    position ``p``, mean albedo ``a``, bound ``ext``) for level >= 1, None for pixels. Order:
    row-major over top blocks, then depth-first in the kernel's order (children pushed
    0, 1, 2, 3 and popped in reverse).
    """
    h, w = depth.shape
    kinv = np.linalg.inv(K)

    def point(i, j):
        return float(depth[i, j]) * np.array(
            [kinv[0, 0] * j + kinv[0, 1] * i + kinv[0, 2], kinv[1, 1] * i + kinv[1, 2], 1.0]
        )

    stats = {}  # (level, bi, bj) -> dict or None (not mergeable / not full)
    for bi in range(h // 2):
        for bj in range(w // 2):
            pix = [(2 * bi + a, 2 * bj + b) for a in range(2) for b in range(2)]
            if not all(mask[p] for p in pix):
                stats[(1, bi, bj)] = None
                continue
            ns = np.array([normals[p] for p in pix], np.float64)
            ps = np.array([point(*p) for p in pix])
            al = np.array([albedo[p] for p in pix], np.float64)
            mn = ns.sum(0) / np.linalg.norm(ns.sum(0))
            mp, ma = ps.mean(0), al.mean(0)
            ang = max(_angle(n @ mn) for n in ns)
            plane = max(abs((p - mp) @ mn) for p in ps)
            ext = max(np.linalg.norm(p - mp) for p in ps)
            adev = np.abs(al - ma).max()
            ok = plane <= max_plane_px * mp[2] * kinv[0, 0] and adev <= max_albedo
            stats[(1, bi, bj)] = dict(
                n=mn, p=mp, a=ma, ang=ang, plane=plane, ext=ext, alb=adev, err=ang if ok else np.inf
            )
    for lv in range(2, levels + 1):
        hb, wb = (h >> lv), (w >> lv)
        for bi in range(hb):
            for bj in range(wb):
                ch = [
                    stats.get((lv - 1, 2 * bi + a, 2 * bj + b)) for a in range(2) for b in range(2)
                ]
                if any(c is None or not np.isfinite(c["err"]) for c in ch):
                    stats[(lv, bi, bj)] = None
                    continue
                sn = sum(c["n"] for c in ch)
                mn = sn / np.linalg.norm(sn)
                mp = sum(c["p"] for c in ch) / 4
                ma = sum(c["a"] for c in ch) / 4
                ang = max(c["ang"] + _angle(c["n"] @ mn) for c in ch)
                plane = max(
                    c["plane"] + c["ext"] * np.linalg.norm(c["n"] - mn) + abs((c["p"] - mp) @ mn)
                    for c in ch
                )
                ext = max(c["ext"] + np.linalg.norm(c["p"] - mp) for c in ch)
                adev = max(c["alb"] + np.abs(c["a"] - ma).max() for c in ch)
                err = max(c["err"] for c in ch)
                ok = plane <= max_plane_px * mp[2] * kinv[0, 0] and adev <= max_albedo
                stats[(lv, bi, bj)] = dict(
                    n=mn, p=mp, a=ma, ang=ang, plane=plane, ext=ext, alb=adev,
                    err=max(err, ang) if ok else np.inf,
                )  # fmt: skip
    out = []
    size = 1 << levels
    for ti in range((h + size - 1) // size):
        for tj in range((w + size - 1) // size):
            stack = [(levels, ti, tj)]
            while stack:
                lv, bi, bj = stack.pop()
                if lv == 0:
                    if bi < h and bj < w and mask[bi, bj]:
                        out.append((0, bi, bj, None))
                    continue
                bs = 1 << lv
                st = stats.get((lv, bi, bj))
                inside = (bi + 1) * bs <= h and (bj + 1) * bs <= w
                if inside and st is not None and st["err"] <= tau:
                    out.append((lv, bi, bj, st))
                    continue
                if bi * bs >= h or bj * bs >= w:
                    continue
                for q in range(4):
                    stack.append((lv - 1, 2 * bi + (q >> 1), 2 * bj + (q & 1)))
    return out


# ----------------------------------------------------------------------------------- renderer


def render_reference(
    positions,
    normals,
    radii,
    albedo,
    K,
    R,
    t,
    width,
    height,
    mode="disc",
    near=1e-3,
    cull_backfaces=True,
    support=1.0,
    prefilter=1.0,
    sharpness=2.0,
    tolerance=1.0,
    axes=None,
):
    """Twin of the rasteriser (``splat_setup`` + ``raster_disc`` / ``raster_ewa`` + resolve).

    Every surfel is tested against **every** pixel (no bounding boxes), so the kernel's boxes
    are checked for being conservative. ``axes`` (N, 2, 3) or None: ellipses
    ``{p + s a + t b : s^2 + t^2 <= 1}`` or discs of ``radii``; a pixel's ``rho^2`` is
    ``s^2 + t^2`` of its ray's hit over the support (``support`` times the surfel). EWA
    covers a pixel where some surfel itself (``rho <= 1 / support``) or its prefilter does,
    and blends there every splat with ``rho <= 1`` within the tolerance of the front (the
    larger of the splat's and the front's), weighted ``exp(-sharpness rho^2)`` over the
    support ellipse's area. Disc mode's tie-break within the tolerance: the hit nearest the
    centre in metres.
    Returns (albedo, normal, depth, mask) images, the normal in camera space.
    """
    K = np.asarray(K, np.float64)
    R = np.asarray(R, np.float64)
    kinv = np.linalg.inv(K)
    h, w = height, width
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    dx = kinv[0, 0] * xs + kinv[0, 1] * ys + kinv[0, 2]
    dy = kinv[1, 1] * ys + kinv[1, 2]
    setups = []
    for s in range(len(positions)):
        p = R @ np.asarray(positions[s], np.float64) + t
        n = R @ np.asarray(normals[s], np.float64)
        if np.linalg.norm(n) < 1e-12:
            setups.append(None)
            continue
        n = n / np.linalg.norm(n)
        if abs(n @ p) <= EDGE_ON * np.linalg.norm(p):
            setups.append(None)  # edge-on
            continue
        if n @ p >= 0:
            if cull_backfaces:
                setups.append(None)
                continue
            n = -n
        r = support * float(radii[s])
        if axes is None:
            u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
            u /= np.linalg.norm(u)
            uv = r * np.stack([u, np.cross(n, u)], 1)  # (3, 2)
        else:
            uv = support * (R @ np.asarray(axes[s], np.float64).T)
        ez = np.linalg.norm(uv[2])
        if p[2] - ez <= near:
            setups.append(None)
            continue
        uc = K[0, 0] * p[0] / p[2] + K[0, 1] * p[1] / p[2] + K[0, 2]
        vc = K[1, 1] * p[1] / p[2] + K[1, 2]
        area = np.linalg.norm(np.cross(uv[:, 0], uv[:, 1]))  # of the support ellipse, / pi
        setups.append((p, n, r, uc, vc, np.linalg.pinv(uv), area))

    def hits(st):
        """(depth, rho^2, object-space rho^2) of every pixel for one splat."""
        p, n, r, uc, vc, inv, _ = st
        den = n[0] * dx + n[1] * dy + n[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            tt = np.where(den < -1e-6, (n @ p) / den, p[2])
            e = np.stack([tt * dx - p[0], tt * dy - p[1], tt - p[2]], -1)
            st_ = e @ inv.T  # (H, W, 2): the hit's (s, t)
            q2 = (st_**2).sum(-1)
        q2 = np.where(den < -1e-6, q2, np.inf)
        rho2 = q2
        if mode == "disc":  # the tie-break's distance of the hit from the centre, metres^2
            return tt, rho2, np.where(den < -1e-6, (e**2).sum(-1), np.inf)
        if mode == "ewa" and prefilter > 0:
            rs = ((xs - uc) ** 2 + (ys - vc) ** 2) / prefilter**2
            pre = rs < rho2
            tt = np.where(pre, np.clip(tt, p[2] - r, p[2] + r), tt)
            rho2 = np.where(pre, rs, rho2)
            return tt, rho2, (q2 <= 1.0 / support**2) | (rs <= 1.0)
        return tt, rho2, q2 <= 1.0 / support**2

    zbuf = np.full((h, w), np.inf)
    tbuf = np.zeros((h, w))  # the tolerance of the splat in zbuf
    alb = np.zeros((h, w, 3))
    nrm = np.zeros((h, w, 3))
    if mode == "disc":
        rbuf = np.full((h, w), np.inf)
        for s, st in enumerate(setups):
            if st is None:
                continue
            tt, rho2, d2 = hits(st)
            tol = np.maximum(tolerance * st[2], tbuf)
            cov = rho2 <= 1.0
            win = cov & ((tt < zbuf - tol) | ((tt <= zbuf + tol) & (d2 < rbuf)))
            zbuf[win] = tt[win]
            rbuf[win] = d2[win]
            tbuf[win] = tolerance * st[2]
            alb[win] = albedo[s]
            nrm[win] = st[1]
        mask = np.isfinite(zbuf)
        depth = np.where(mask, zbuf, np.nan)
        return alb, nrm, depth, mask
    for st in setups:
        if st is None:
            continue
        tt, _, cov = hits(st)
        front = cov & (tt < zbuf)
        zbuf[front] = tt[front]
        tbuf[front] = tolerance * st[2]
    covered = np.isfinite(zbuf)
    wsum = np.zeros((h, w))
    zsum = np.zeros((h, w))
    for s, st in enumerate(setups):
        if st is None:
            continue
        tt, rho2, _ = hits(st)
        ok = covered & (rho2 <= 1.0) & (tt <= zbuf + np.maximum(tolerance * st[2], tbuf))
        wt = np.where(ok, np.exp(-sharpness * np.where(ok, rho2, 0.0)), 0.0) / st[6]
        wsum += wt
        zsum += wt * np.where(ok, tt, 0.0)
        alb += wt[..., None] * np.asarray(albedo[s], np.float64)
        nrm += wt[..., None] * st[1]
    mask = wsum > 0
    alb[mask] /= wsum[mask][:, None]
    ln = np.linalg.norm(nrm, axis=2)
    nrm[mask] /= ln[mask][:, None]
    depth = np.where(mask, zsum / np.where(mask, wsum, 1.0), np.nan)
    return alb, nrm, depth, mask


def fade_outline_reference(image, inside, alpha, y0, x0, background):
    """Twin of :func:`splat._kernels.resolve.fade_outline`: a faded copy of ``image``."""
    out = np.array(image, dtype=np.float32)
    ys, xs = np.nonzero(inside & (alpha < 1.0))
    a = np.maximum(alpha[ys, xs], 0.0)[:, None]
    bg = np.asarray(background, np.float32)
    out[ys + y0, xs + x0] = bg + a * (out[ys + y0, xs + x0] - bg)
    return out
