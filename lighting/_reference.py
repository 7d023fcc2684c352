"""Slow, obviously-correct numpy versions of lighting's kernels; the tests compare against them."""

from __future__ import annotations

import numpy as np


def sh_basis_reference(n: np.ndarray) -> np.ndarray:
    """(N, 9) float64 real SH basis, bands 0-2, of unit vectors n (N, 3)."""
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    return np.stack(
        [
            0.282095 * np.ones_like(x),
            0.488603 * y,
            0.488603 * z,
            0.488603 * x,
            1.092548 * x * y,
            1.092548 * y * z,
            0.315392 * (3 * z * z - 1),
            1.092548 * x * z,
            0.546274 * (x * x - y * y),
        ],
        axis=1,
    )


def shade_reference(
    normals, view_dirs, albedo, light_dirs, light_colors, sh, ambient, material, glossy=None
) -> np.ndarray:
    """The paper's eq. 3, one point at a time (see ``lighting.shading.shade`` for the model).

    Parameters
    ----------
    normals, view_dirs : (N, 3) float
        Unit normals and unit directions toward the viewer.
    albedo : (N, 3) float
        Linear RGB surface colour.
    light_dirs, light_colors : (K, 3) float
    sh : (9, 3) float or None
    ambient : (3,) float
        Ambient radiance I_a.
    material : Material
    glossy : GlossyResidual, optional
        Adds ``k_s H(n . v) G(r + beta(n . v) n)`` (:func:`glossy_lookup_reference`).

    Returns
    -------
    (N, 3) float64 linear RGB radiance.
    """
    normals = np.asarray(normals, np.float64)
    view_dirs = np.asarray(view_dirs, np.float64)
    albedo = np.asarray(albedo, np.float64)
    out = np.zeros_like(albedo)
    spec_norm = (material.shininess + 2) / (2 * np.pi)
    for i in range(len(normals)):
        n, v = normals[i], view_dirs[i]
        irr = np.zeros(3)
        spec = np.zeros(3)
        for l, L in zip(
            np.asarray(light_dirs, np.float64), np.asarray(light_colors, np.float64), strict=True
        ):
            ndl = n @ l
            if ndl <= 0:
                continue
            irr += ndl * L
            r = 2 * ndl * n - l
            spec += max(0.0, r @ v) ** material.shininess * L
        if sh is not None:
            irr += np.maximum(sh_basis_reference(n[None])[0] @ np.asarray(sh, np.float64), 0.0)
        out[i] = (
            material.ambient * np.asarray(ambient, np.float64) * albedo[i]
            + material.diffuse * albedo[i] / np.pi * irr
            + material.specular * spec_norm * spec
        )
        if glossy is not None:
            r = 2 * (n @ v) * n - v
            out[i] += material.specular * glossy_lookup_reference(glossy, n, r)
    return out


def octahedral_point_reference(d) -> tuple[float, float]:
    """(x, y) in [-1, 1]^2 of a unit direction on the octahedral map (lower half folded
    out to the corners), one direction."""
    d = np.asarray(d, np.float64)
    p = d / np.abs(d).sum()
    if p[2] >= 0:
        return float(p[0]), float(p[1])
    sx = 1.0 if p[0] >= 0 else -1.0
    sy = 1.0 if p[1] >= 0 else -1.0
    return (1 - abs(p[1])) * sx, (1 - abs(p[0])) * sy


def glossy_lookup_reference(glossy, normal, mirror) -> np.ndarray:
    """(3,) float64 ``H(c) G(r + beta(c) n)``, c = n . r, of a ``GlossyResidual`` at one unit
    mirror direction r (twin of the lookup in ``lighting._kernels.glossy``): H and beta linear in
    their tables, G bilinear between the four octahedral vertices around the bent r."""
    g = np.asarray(glossy.radiance, np.float64)
    size = g.shape[0] - 1
    n = np.asarray(normal, np.float64)
    r = np.asarray(mirror, np.float64)
    c = float(np.clip(n @ r, -1, 1))
    grid = np.linspace(-1, 1, len(glossy.horizon))
    h = np.interp(c, grid, np.asarray(glossy.horizon, np.float64))
    beta = np.interp(c, grid, np.asarray(glossy.bend, np.float64))
    bent = r + beta * n
    x, y = octahedral_point_reference(bent / np.linalg.norm(bent))
    u = np.clip((x + 1) / 2 * size, 0, size)
    v = np.clip((y + 1) / 2 * size, 0, size)
    i, j = min(int(np.floor(u)), size - 1), min(int(np.floor(v)), size - 1)
    fu, fv = u - i, v - j
    val = (
        g[j, i] * (1 - fu) * (1 - fv)
        + g[j, i + 1] * fu * (1 - fv)
        + g[j + 1, i] * (1 - fu) * fv
        + g[j + 1, i + 1] * fu * fv
    )
    return h * val


def glossy_prefilter_reference(dirs, texel_dirs, texel_colors, shininess) -> np.ndarray:
    """Twin of ``lighting._kernels.glossy.glossy_prefilter``: (P, 3) float64
    ``(n + 2) / (2 pi) sum_t max(0, d . l_t)^n C_t``, one direction at a time."""
    ld = np.asarray(texel_dirs, np.float64).reshape(-1, 3)
    lc = np.asarray(texel_colors, np.float64).reshape(-1, 3)
    out = []
    for d in np.asarray(dirs, np.float64).reshape(-1, 3):
        out.append(np.maximum(ld @ d, 0) ** shininess @ lc)
    return (shininess + 2) / (2 * np.pi) * np.array(out).reshape(-1, 3)


def median_cut_regions_reference(energy, k, row_sin, by_extent):
    """Plain-numpy twin of ``lighting._kernels.sampling.median_cut_regions`` (direct sums, no SAT)."""
    energy = np.asarray(energy, np.float64)
    h, w = energy.shape
    dtheta, dphi = np.pi / h, 2 * np.pi / w

    def extent(r0, r1, c0, c1):
        return (r1 - r0) * dtheta, (c1 - c0) * dphi * row_sin[(r0 + r1 - 1) // 2]

    def priority(reg):
        r0, r1, c0, c1 = reg
        if r1 - r0 < 2 and c1 - c0 < 2:
            return -1.0
        e = energy[r0:r1, c0:c1].sum()
        if not by_extent:
            return e
        hh, ww = extent(r0, r1, c0, c1)
        return e * (hh * hh + ww * ww) + 1e-300

    def cut(reg, along_rows):
        r0, r1, c0, c1 = reg
        lo, hi = (r0, r1) if along_rows else (c0, c1)
        if hi - lo < 2:
            return -1
        sub = energy[r0:r1, c0:c1]
        sums = sub.sum(axis=1) if along_rows else sub.sum(axis=0)
        total = sums.sum()
        left = np.cumsum(sums)[:-1]  # energy before each cut lo+1 .. hi-1
        return lo + 1 + int(np.argmin(np.abs(2 * left - total)))

    regions = [[0, h, 0, w]]
    prio = [priority(regions[0])]
    while len(regions) < k:
        best = int(np.argmax(prio))
        if prio[best] < 0:
            break
        reg = regions[best]
        hh, ww = extent(*reg)
        along_rows = hh >= ww
        s = cut(reg, along_rows)
        if s < 0:
            along_rows = not along_rows
            s = cut(reg, along_rows)
        if s < 0:
            prio[best] = -1.0
            continue
        r0, r1, c0, c1 = reg
        if along_rows:
            a, b = [r0, s, c0, c1], [s, r1, c0, c1]
        else:
            a, b = [r0, r1, c0, s], [r0, r1, s, c1]
        regions[best] = a
        prio[best] = priority(a)
        regions.append(b)
        prio.append(priority(b))
    return np.array(regions, np.int64).reshape(-1, 4)


def irradiance_reference(normals, directions, radiance_times_solid_angle):
    """E(n) = sum_t max(0, n . d_t) L_t Omega_t, one normal at a time (float64)."""
    normals = np.asarray(normals, np.float64)
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    lw = np.asarray(radiance_times_solid_angle, np.float64).reshape(-1, 3)
    out = np.zeros((len(normals), 3))
    for i, n in enumerate(normals):
        out[i] = np.maximum(d @ n, 0) @ lw
    return out


def shade_visible_reference(
    normals,
    view_dirs,
    albedo,
    light_dirs,
    light_colors,
    visible,
    sh,
    ambient,
    material,
    glossy=None,
) -> np.ndarray:
    """``shade_reference`` with light k's terms dropped where ``visible[i, k]`` is False
    (the SH, glossy and ambient terms are not shadowed)."""
    out = np.zeros((len(normals), 3))
    base = shade_reference(
        normals,
        view_dirs,
        albedo,
        np.zeros((0, 3)),
        np.zeros((0, 3)),
        sh,
        ambient,
        material,
        glossy,
    )
    for i in range(len(normals)):
        on = np.asarray(visible[i], bool)
        out[i] = shade_reference(
            normals[i : i + 1],
            view_dirs[i : i + 1],
            albedo[i : i + 1],
            np.asarray(light_dirs)[on],
            np.asarray(light_colors)[on],
            None,
            np.zeros(3),
            type(material)(0.0, material.diffuse, material.specular, material.shininess),
        )[0]
    return out + base


def accumulate_cells_reference(linear_pixels, cell, weight, n_cells):
    """Twin of ``lighting._kernels.sampling.accumulate_cells_*``: (n_cells, 3) weighted sums, given
    the linear radiance (P, 3) of the listed pixels."""
    lin = np.asarray(linear_pixels, np.float64)
    w = np.asarray(weight, np.float64)
    return np.stack([np.bincount(cell, w * lin[:, c], n_cells) for c in range(3)], axis=1)


def detection_gray_hdr_reference(frame, scale_stride):
    """(H, W) float32: :func:`lighting._kernels.detect.detection_gray_hdr`, in numpy."""
    f = np.asarray(frame, np.float64)
    y = 0.2126 * f[..., 0] + 0.7152 * f[..., 1] + 0.0722 * f[..., 2]
    y = np.where(np.isfinite(y) & (y > 0), y, 0.0)
    sub = y[::scale_stride, ::scale_stride]
    scale = max(float(np.median(sub[sub > 0])), 1e-12) if np.any(sub > 0) else 1.0
    x = y / scale
    return (x / (1.0 + x)).astype(np.float32)


def shadow_rays_reference(origins, normals, light_dirs, start=0.0):
    """Twin of :func:`lighting._kernels.shadows.shadow_rays`: ``(rays (M, 6) float32, pairs (M,))``."""
    o = np.asarray(origins, np.float32)
    n = np.asarray(normals, np.float32)
    ld = np.asarray(light_dirs, np.float32)
    up = np.zeros((len(n), len(ld)), bool)
    for i in range(len(n)):
        for j in range(len(ld)):
            d = np.float32(n[i, 0] * ld[j, 0]) + np.float32(n[i, 1] * ld[j, 1])
            up[i, j] = np.float32(d + np.float32(n[i, 2] * ld[j, 2])) > 0
    pi, li = np.nonzero(up)
    s = np.float32(start)
    rays = np.concatenate([o[pi] + s * ld[li], ld[li]], axis=1).astype(np.float32)
    return rays, (pi * len(ld) + li).astype(np.int64)


def disc_triangles_reference(centers, normals, radii, segments: int) -> np.ndarray:
    """Twin of :func:`lighting._kernels.shadows.disc_polygons`: (N * (segments - 2), 3, 3) float32."""
    c = np.asarray(centers, np.float64)
    n = np.asarray(normals, np.float64)
    r = np.broadcast_to(np.asarray(radii, np.float64), (len(c),))
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(n, e1)
    # polygon with the disc's area: (s / 2) R^2 sin(2 pi / s) = pi r^2.
    rp = r * np.sqrt(2 * np.pi / (segments * np.sin(2 * np.pi / segments)))
    ang = np.arange(segments) * (2 * np.pi / segments)
    ring = c[:, None, :] + rp[:, None, None] * (
        np.cos(ang)[None, :, None] * e1[:, None, :] + np.sin(ang)[None, :, None] * e2[:, None, :]
    )
    tri = np.empty((len(c), segments - 2, 3, 3))
    tri[:, :, 0] = ring[:, :1]
    tri[:, :, 1] = ring[:, 1:-1]
    tri[:, :, 2] = ring[:, 2:]
    return tri.reshape(-1, 3, 3).astype(np.float32)


def _bilinear_reflect(gray, u, v):
    """Bilinear samples of ``gray`` at (u, v), borders reflected (OpenCV's BORDER_REFLECT)."""
    H, W = gray.shape

    def reflect(i, n):
        i = np.where(i < 0, -i - 1, i)
        return np.where(i >= n, 2 * n - i - 1, i)

    j0 = np.floor(u).astype(np.int64)
    i0 = np.floor(v).astype(np.int64)
    fu, fv = u - j0, v - i0
    g = gray.astype(np.float64)
    ja, jb, ia, ib = reflect(j0, W), reflect(j0 + 1, W), reflect(i0, H), reflect(i0 + 1, H)
    top = g[ia, ja] * (1 - fu) + g[ia, jb] * fu
    bot = g[ib, ja] * (1 - fu) + g[ib, jb] * fu
    return top * (1 - fv) + bot * fv


def edge_candidates_reference(gray, cx, cy, r, search, n_rays, n_cand=3):
    """Twin of :func:`lighting._kernels.circle_fit.edge_candidates`: ``(x, y, strength)``, each
    (n_rays, n_cand), in numpy (a stable sort ranks the maxima)."""
    step = 0.5
    radii = r + np.arange(-search, search + step / 2, step)
    radii = radii[radii > 1.0]
    ang = np.arange(n_rays) * (2 * np.pi / n_rays)
    ca, sa = np.cos(ang)[:, None], np.sin(ang)[:, None]
    prof = _bilinear_reflect(gray, cx + ca * radii[None, :], cy + sa * radii[None, :])
    g = np.abs(np.diff(prof, axis=1))  # between radii[i] and radii[i + 1]
    gp = np.pad(g, ((0, 0), (1, 1)))
    peak = (gp[:, 1:-1] >= gp[:, :-2]) & (gp[:, 1:-1] > gp[:, 2:])
    score = np.where(peak, g, 0.0)
    idx = np.argsort(-score, axis=1, kind="stable")[:, :n_cand]
    rows = np.arange(n_rays)[:, None]
    g0, g1, g2 = gp[rows, idx], gp[rows, idx + 1], gp[rows, idx + 2]
    den = g0 - 2 * g1 + g2
    off = np.where(np.abs(den) > 1e-12, 0.5 * (g0 - g2) / np.where(den == 0, 1, den), 0.0)
    rr = radii[0] + (idx + 0.5 + np.clip(off, -0.5, 0.5)) * step
    strength = score[rows, idx]
    return cx + ca * rr, cy + sa * rr, strength


def _fit_center_fixed_radius(x, y, cx, cy, r, iters: int = 5):
    """Gauss-Newton for the centre of a circle of known radius through points."""
    for _ in range(iters):
        dx, dy = x - cx, y - cy
        dist = np.maximum(np.hypot(dx, dy), 1e-9)
        res = dist - r
        ux, uy = dx / dist, dy / dist
        a, b, c = ux @ ux, ux @ uy, uy @ uy
        gx, gy = ux @ res, uy @ res
        det = a * c - b * b
        if det > 1e-9 * a * c:
            step = ((c * gx - b * gy) / det, (a * gy - b * gx) / det)
        else:
            step, *_ = np.linalg.lstsq(-np.stack([ux, uy], axis=1), -res, rcond=None)
        cx, cy = cx + step[0], cy + step[1]
        if max(abs(step[0]), abs(step[1])) < 1e-4:
            break
    return float(cx), float(cy)


def ring_luminance_reference(frame, lut=None):
    """(H, W) float32: :func:`lighting._kernels.detect.ring_luminance_f32` / ``_u8`` over every
    pixel, in numpy (8-bit frames decoded through ``lut``)."""
    f = np.asarray(frame)
    if f.dtype == np.uint8:
        f = np.asarray(lut, np.float64)[f]
    f = f.astype(np.float64)
    y = 0.2126 * f[..., 0] + 0.7152 * f[..., 1] + 0.0722 * f[..., 2]
    return np.where(np.isfinite(y) & (y > 0), y, 0.0).astype(np.float32)


def hough_centre_votes_reference(ex, ey, ux, uy, rmin, rmax, shape):
    """(H, W) float64: :func:`lighting._kernels.detect.hough_centre_votes` into zeros, in numpy."""
    acc = np.zeros(shape, np.float64)
    radii = rmin + np.arange(int(np.floor(rmax - rmin)) + 1 if rmax >= rmin else 0)
    for sgn in (-1.0, 1.0):
        x = np.asarray(ex, np.float64)[:, None] + sgn * np.asarray(ux)[:, None] * radii[None, :]
        y = np.asarray(ey, np.float64)[:, None] + sgn * np.asarray(uy)[:, None] * radii[None, :]
        j, i = np.floor(x + 0.5).astype(np.int64), np.floor(y + 0.5).astype(np.int64)
        ok = (i >= 0) & (i < shape[0]) & (j >= 0) & (j < shape[1])
        np.add.at(acc, (i[ok], j[ok]), 1.0)
    return acc


def circle_consensus_msac_reference(x, y, good, hx, hy, cx0, cy0, r0, fixed_radius, search, tol):
    """Twin of :func:`lighting._kernels.circle_fit.circle_consensus_msac`, in numpy: the same tuple."""
    from .mirrorball import _fit_circle  # the algebraic (Kasa) fit, in numpy

    ax, ay, bx, by, qx, qy = hx[:, 0], hy[:, 0], hx[:, 1], hy[:, 1], hx[:, 2], hy[:, 2]
    d = 2 * (ax * (by - qy) + bx * (qy - ay) + qx * (ay - by))
    d = np.where(np.abs(d) < 1e-9, np.nan, d)
    a2, b2, q2 = ax * ax + ay * ay, bx * bx + by * by, qx * qx + qy * qy
    ux = (a2 * (by - qy) + b2 * (qy - ay) + q2 * (ay - by)) / d
    uy = (a2 * (qx - bx) + b2 * (ax - qx) + q2 * (bx - ax)) / d
    ur = np.hypot(ax - ux, ay - uy)
    ux, uy, ur = np.append(ux, cx0), np.append(uy, cy0), np.append(ur, r0)
    if fixed_radius > 0:
        ur = np.full_like(ur, fixed_radius)
    with np.errstate(invalid="ignore"):
        sane = (
            np.isfinite(ur) & (np.abs(ur - r0) < search) & (np.hypot(ux - cx0, uy - cy0) < search)
        )
    if not sane.any():
        return cx0, cy0, r0, 0.0, np.inf, False
    ux, uy, ur = ux[sane], uy[sane], ur[sane]
    t2 = 2 * tol

    def nearest(cx, cy, r):
        dist = np.abs(
            np.hypot(x - np.asarray(cx)[..., None, None], y - np.asarray(cy)[..., None, None])
            - np.asarray(r)[..., None, None]
        )
        dist = np.where(good, dist, np.inf)
        return dist.min(axis=-1), dist.argmin(axis=-1)

    dmin = nearest(ux, uy, ur)[0]
    score = np.where(dmin < t2, 1 - (dmin / t2) ** 2, 0.0).sum(axis=1)
    hb = int(np.argmax(score))
    near = (score >= 0.85 * score[hb]) & (np.hypot(ux - ux[hb], uy - uy[hb]) < t2)
    h = hb if ur[hb] >= ur[near].max() else int(np.flatnonzero(near)[np.argmax(ur[near])])
    cx, cy, r = ux[h], uy[h], ur[h]
    rows = np.arange(len(x))
    for it in range(6):
        dmin, j = nearest(cx, cy, r)
        inl = dmin < (t2 if it < 3 else tol)
        if inl.sum() < 5:
            return cx, cy, r, 0.0, np.inf, False
        px, py = x[rows, j][inl], y[rows, j][inl]
        if fixed_radius > 0:
            r = fixed_radius
            cx, cy = _fit_center_fixed_radius(px, py, cx, cy, r)
        else:
            cx, cy, r = _fit_circle(px, py)
    dmin, _ = nearest(cx, cy, r)
    inl = dmin < tol
    if not (np.isfinite(cx) and np.isfinite(cy) and r > 0) or not inl.any():
        return cx, cy, r, 0.0, np.inf, False
    return cx, cy, r, float(inl.mean()), float(np.sqrt(np.mean(dmin[inl] ** 2))), True


def moment_cut_regions_reference(energy, moment, k):
    """Plain-numpy twin of ``lighting._kernels.hybrid.moment_cut_regions`` (direct sums, no SAT).

    A region's spread is ``sum e - |sum m|``; the region of largest spread is split by the
    cut (rows tried before columns, the first minimum kept) whose halves have the least
    spread in all, until ``k`` regions or no region with spread left that can be cut."""
    energy = np.asarray(energy, np.float64)
    moment = np.asarray(moment, np.float64)
    h, w = energy.shape

    def spread(r0, r1, c0, c1):
        e = energy[r0:r1, c0:c1].sum()
        m = moment[r0:r1, c0:c1].reshape(-1, 3).sum(axis=0)
        v = e - float(np.sqrt(m @ m))
        return v if v > 1e-12 * e else 0.0

    def best_cut(reg):
        r0, r1, c0, c1 = reg
        best, cut = np.inf, 0
        for s in range(r0 + 1, r1):
            v = spread(r0, s, c0, c1) + spread(s, r1, c0, c1)
            if v < best:
                best, cut = v, s
        for s in range(c0 + 1, c1):
            v = spread(r0, r1, c0, s) + spread(r0, r1, s, c1)
            if v < best:
                best, cut = v, -s
        return cut

    regions = [[0, h, 0, w]]
    while len(regions) < k:
        prio = []
        for reg in regions:
            prio.append(spread(*reg) if best_cut(reg) != 0 else -1.0)
        best = int(np.argmax(prio))
        if prio[best] <= 0:
            break
        r0, r1, c0, c1 = regions[best]
        s = best_cut(regions[best])
        if s > 0:
            regions[best], new = [r0, s, c0, c1], [s, r1, c0, c1]
        else:
            regions[best], new = [r0, r1, c0, -s], [r0, r1, -s, c1]
        regions.append(new)
    return np.array(regions, np.int64).reshape(-1, 4)


def accumulate_moments_reference(linear_pixels, cell, weight, dirs, n_cells):
    """Twin of ``lighting._kernels.hybrid.accumulate_moments_*``: (n_cells, 6) float64 per-cell sums
    of ``w L`` (RGB) and of ``w Y(L) d`` (Y the Rec. 709 luminance), given the linear
    radiance (P, 3) of the listed pixels."""
    lin = np.asarray(linear_pixels, np.float64)
    w = np.asarray(weight, np.float64)
    d = np.asarray(dirs, np.float64)
    y = w * (lin @ np.array([0.2126, 0.7152, 0.0722]))
    cols = [w * lin[:, c] for c in range(3)] + [y * d[:, c] for c in range(3)]
    return np.stack([np.bincount(cell, v, n_cells) for v in cols], axis=1)


def split_region_sums_reference(power, moment, omega, tau, k):
    """Twin of ``lighting._kernels.hybrid.split_region_sums``: (colors, moments, residual) of the
    excess above ``tau`` (luminance radiance) cut by :func:`moment_cut_regions_reference`."""
    power = np.asarray(power, np.float64)
    moment = np.asarray(moment, np.float64)
    omega = np.asarray(omega, np.float64)
    y = power @ np.array([0.2126, 0.7152, 0.0722])
    over = y > tau * omega
    s = np.where(over, 1.0 - tau * omega / np.where(over, y, 1.0), 0.0)
    excess = power * s[..., None]
    m = moment * s[..., None]
    regions = moment_cut_regions_reference(s * y, m, k)
    colors = np.array(
        [excess[r0:r1, c0:c1].reshape(-1, 3).sum(axis=0) for r0, r1, c0, c1 in regions]
    )
    moments = np.array([m[r0:r1, c0:c1].reshape(-1, 3).sum(axis=0) for r0, r1, c0, c1 in regions])
    return colors.reshape(-1, 3), moments.reshape(-1, 3), power - excess
