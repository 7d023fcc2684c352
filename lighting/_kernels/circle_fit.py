"""Refining the ball's circle (``lighting.mirrorball``): sub-pixel edge candidates along radial
probes around a rough circle (:func:`edge_candidates`), and the MSAC consensus over circle
hypotheses followed by least-squares fits to the inliers (:func:`circle_consensus_msac`;
Kasa's algebraic fit, or Gauss-Newton for the centre at a fixed radius).
"""

from __future__ import annotations

import numpy as np

from hullsplat.jit import kernel


@kernel
def _reflect(i, n):
    """Index ``i`` reflected into ``0 .. n - 1`` (OpenCV's BORDER_REFLECT: ``cba|abc|cba``)."""
    while i < 0 or i >= n:
        i = -i - 1 if i < 0 else 2 * n - i - 1
    return i


@kernel
def edge_candidates(gray, cx, cy, r, search, n_rays, x_out, y_out, s_out):
    """Sub-pixel edge candidates along radial probes around a rough circle.

    Probe ``k`` (angle ``2 pi k / n_rays``) samples ``gray`` bilinearly (borders reflected)
    every half pixel at the radii ``r - search .. r + search`` above 1; the radial gradient
    between neighbouring samples is ``|diff|``. Its local maxima (``>=`` the one before,
    ``>`` the one after, zero past the ends) are ranked by value, and the ``n_cand`` largest
    (``x_out.shape[1]``; the earlier sample first among equal values) are placed at the
    vertex of the parabola through the maximum and its two neighbours (moved by at most
    half a step).

    Parameters
    ----------
    gray : (H, W) float32, the blurred gray image
    cx, cy, r, search : float, pixels
    n_rays : int
    x_out, y_out, s_out : (n_rays, n_cand) float64, written: the candidates' positions and
        gradient values (0 where a probe has fewer maxima; the position is then the first
        gradient's)
    """
    H, W = gray.shape
    n_cand = x_out.shape[1]
    step = 0.5
    n_all = int(np.ceil((2.0 * search + step / 2) / step))  # as np.arange counts them
    first = 0
    while first < n_all and not r - search + first * step > 1.0:
        first += 1
    n_r = n_all - first
    r0 = r - search + first * step
    prof = np.empty(max(n_r, 1))
    gp = np.zeros(max(n_r + 1, 2))  # gradients padded with a zero at each end
    for k in range(n_rays):
        a = k * (2.0 * np.pi / n_rays)
        ca = np.cos(a)
        sa = np.sin(a)
        for q in range(n_r):
            rr = r0 + q * step
            u = cx + ca * rr
            v = cy + sa * rr
            j0 = int(np.floor(u))
            i0 = int(np.floor(v))
            fu = u - j0
            fv = v - i0
            ja = _reflect(j0, W)
            jb = _reflect(j0 + 1, W)
            ia = _reflect(i0, H)
            ib = _reflect(i0 + 1, H)
            top = gray[ia, ja] * (1.0 - fu) + gray[ia, jb] * fu
            bot = gray[ib, ja] * (1.0 - fu) + gray[ib, jb] * fu
            prof[q] = top * (1.0 - fv) + bot * fv
        n_g = n_r - 1
        for q in range(n_g):
            gp[q + 1] = abs(prof[q + 1] - prof[q])
        gp[n_g + 1] = 0.0
        for c in range(n_cand):
            x_out[k, c] = cx + ca * (r0 + 0.5 * step)
            y_out[k, c] = cy + sa * (r0 + 0.5 * step)
            s_out[k, c] = 0.0
        # the n_cand largest local maxima, kept sorted (largest first, earlier first on ties)
        n_found = 0
        for q in range(n_g):
            g1 = gp[q + 1]
            if not (g1 >= gp[q] and g1 > gp[q + 2]):
                continue
            pos = min(n_found, n_cand)
            while pos > 0 and s_out[k, pos - 1] < g1:
                pos -= 1
            if pos >= n_cand:
                continue
            for c in range(min(n_found, n_cand - 1), pos, -1):
                x_out[k, c] = x_out[k, c - 1]
                y_out[k, c] = y_out[k, c - 1]
                s_out[k, c] = s_out[k, c - 1]
            den = gp[q] - 2.0 * g1 + gp[q + 2]
            off = 0.5 * (gp[q] - gp[q + 2]) / den if abs(den) > 1e-12 else 0.0
            rr = r0 + (q + 0.5 + min(max(off, -0.5), 0.5)) * step
            x_out[k, pos] = cx + ca * rr
            y_out[k, pos] = cy + sa * rr
            s_out[k, pos] = g1
            n_found += 1


@kernel
def _nearest_candidate(x, y, good, k, cx, cy, r):
    """Distance from circle (cx, cy, r) to probe k's nearest good candidate, and its index."""
    best = np.inf
    jb = 0
    for j in range(x.shape[1]):
        if good[k, j]:
            d = abs(np.hypot(x[k, j] - cx, y[k, j] - cy) - r)
            if d < best:
                best = d
                jb = j
    return best, jb


@kernel
def _kasa_circle(x, y):
    """Algebraic (Kasa) least-squares circle through points: (cx, cy, r).

    The least-squares solution of ``x^2 + y^2 = a x + b y + c``, solved about the points'
    mean, where ``c`` drops out of the other two normal equations: a 2x2 system in closed
    form (numba's ``lstsq`` cost 2.6 s of compiling). NaN for points on one line.
    """
    m = x.shape[0]
    mx = 0.0
    my = 0.0
    for i in range(m):
        mx += x[i]
        my += y[i]
    mx /= m
    my /= m
    suu = 0.0
    suv = 0.0
    svv = 0.0
    ru = 0.0  # sum of u (u^2 + v^2)
    rv = 0.0  # sum of v (u^2 + v^2)
    for i in range(m):
        u = x[i] - mx
        v = y[i] - my
        w = u * u + v * v
        suu += u * u
        suv += u * v
        svv += v * v
        ru += u * w
        rv += v * w
    det = suu * svv - suv * suv
    if not det > 1e-12 * suu * svv:
        return np.nan, np.nan, np.nan
    uc = 0.5 * (svv * ru - suv * rv) / det
    vc = 0.5 * (suu * rv - suv * ru) / det
    return mx + uc, my + vc, np.sqrt(uc * uc + vc * vc + (suu + svv) / m)


@kernel
def _min_norm_2x2(a, b, c, gx, gy):
    """The minimum-norm least-squares solution of ``[[a, b], [b, c]] s = (gx, gy)`` for a
    symmetric positive semi-definite matrix (the normal equations of a Gauss-Newton step):
    its eigenvalues below ``1e-24`` of the largest count as zero, as ``lstsq`` drops
    singular values of the Jacobian below ``1e-12`` of the largest."""
    half = 0.5 * (a + c)
    rad = np.hypot(0.5 * (a - c), b)
    l1 = half + rad
    l2 = half - rad
    if not l1 > 0.0:
        return 0.0, 0.0
    # the eigenvector of l1, from the better conditioned of the two rows of (M - l1 I)
    if a >= c:
        ex, ey = l1 - c, b
    else:
        ex, ey = b, l1 - a
    en = np.hypot(ex, ey)
    if en == 0.0:
        ex, ey = 1.0, 0.0
    else:
        ex /= en
        ey /= en
    p1 = (ex * gx + ey * gy) / l1
    sx = p1 * ex
    sy = p1 * ey
    if l2 > 1e-24 * l1:
        p2 = (-ey * gx + ex * gy) / l2
        sx -= p2 * ey
        sy += p2 * ex
    return sx, sy


@kernel
def _centre_fixed_radius(x, y, cx, cy, r):
    """Gauss-Newton (5 steps at most) for the centre of a circle of radius r through points."""
    m = x.shape[0]
    for _ in range(5):
        a = 0.0
        b = 0.0
        c = 0.0
        gx = 0.0
        gy = 0.0
        for i in range(m):
            dx = x[i] - cx
            dy = y[i] - cy
            dist = max(np.hypot(dx, dy), 1e-9)
            res = dist - r
            vx = dx / dist
            vy = dy / dist
            a += vx * vx
            b += vx * vy
            c += vy * vy
            gx += vx * res
            gy += vy * res
        det = a * c - b * b
        if det > 1e-9 * a * c:
            sx = (c * gx - b * gy) / det
            sy = (a * gy - b * gx) / det
        else:
            sx, sy = _min_norm_2x2(a, b, c, gx, gy)
        cx += sx
        cy += sy
        if max(abs(sx), abs(sy)) < 1e-4:
            break
    return cx, cy


@kernel
def circle_consensus_msac(x, y, good, hx, hy, cx0, cy0, r0, fixed_radius, search, tol):
    """The ball's circle from edge candidates: hypotheses (the circle through each row of
    ``hx, hy``, and the rough circle) within ``search`` of the rough circle's centre and
    radius, scored by MSAC, then a least-squares fit to the inliers.

    A probe's nearest good candidate at distance ``d < 2 tol`` adds ``1 - (d / 2 tol)^2``
    (a tight outline outscores a loose one that touches as many probes), and the largest
    radius among the hypotheses scoring at least 85 % of the best is taken only among those
    concentric with the best (centres within ``2 tol``: the annulus the region behind the
    ball reflects into is concentric with the outline; another circle touching the
    outline's arc is not). Then three refits (Kasa's algebraic fit, or with
    ``fixed_radius > 0`` Gauss-Newton for the centre alone) to each probe's nearest good
    candidate within ``2 tol``, and three within ``tol``.

    Parameters
    ----------
    x, y : (n_rays, n_cand) float64; good : (n_rays, n_cand) bool, the clear edges
    hx, hy : (n_hyp, 3) float64, the hypotheses' three points
    cx0, cy0, r0 : float, the rough circle; fixed_radius : float, <= 0 for none
    search, tol : float, pixels

    Returns
    -------
    (cx, cy, r, confidence, rms, ok) : the circle, the fraction of all ``n_rays`` probes
    with a good candidate within ``tol``, their RMS distance, and False where no circle
    was found
    """
    n_rays = x.shape[0]
    n_hyp = hx.shape[0]
    ux = np.empty(n_hyp + 1)
    uy = np.empty(n_hyp + 1)
    ur = np.empty(n_hyp + 1)
    for h in range(n_hyp):
        ax, ay = hx[h, 0], hy[h, 0]
        bx, by = hx[h, 1], hy[h, 1]
        qx, qy = hx[h, 2], hy[h, 2]
        d = 2.0 * (ax * (by - qy) + bx * (qy - ay) + qx * (ay - by))
        if abs(d) < 1e-9:
            ux[h] = np.nan
            uy[h] = np.nan
            ur[h] = np.nan
            continue
        a2 = ax * ax + ay * ay
        b2 = bx * bx + by * by
        q2 = qx * qx + qy * qy
        ux[h] = (a2 * (by - qy) + b2 * (qy - ay) + q2 * (ay - by)) / d
        uy[h] = (a2 * (qx - bx) + b2 * (ax - qx) + q2 * (bx - ax)) / d
        ur[h] = np.hypot(ax - ux[h], ay - uy[h])
    ux[n_hyp] = cx0
    uy[n_hyp] = cy0
    ur[n_hyp] = r0
    t2 = 2.0 * tol
    score = np.full(n_hyp + 1, -1.0)
    best = -1.0
    hb = -1
    for h in range(n_hyp + 1):
        rh = fixed_radius if fixed_radius > 0 else ur[h]
        ur[h] = rh
        if not (
            np.isfinite(rh)
            and abs(rh - r0) < search
            and np.hypot(ux[h] - cx0, uy[h] - cy0) < search
        ):
            continue
        s = 0.0
        for k in range(n_rays):
            d, _ = _nearest_candidate(x, y, good, k, ux[h], uy[h], rh)
            if d < t2:
                q = d / t2
                s += 1.0 - q * q
        score[h] = s
        if s > best:
            best = s
            hb = h
    if hb < 0:
        return cx0, cy0, r0, 0.0, np.inf, False
    pick = hb
    for h in range(n_hyp + 1):
        if (
            score[h] >= 0.85 * best
            and np.hypot(ux[h] - ux[hb], uy[h] - uy[hb]) < t2
            and ur[h] > ur[pick]
        ):
            pick = h
    cx, cy, r = ux[pick], uy[pick], ur[pick]
    px = np.empty(n_rays)
    py = np.empty(n_rays)
    for it in range(6):
        thr = t2 if it < 3 else tol
        m = 0
        for k in range(n_rays):
            d, j = _nearest_candidate(x, y, good, k, cx, cy, r)
            if d < thr:
                px[m] = x[k, j]
                py[m] = y[k, j]
                m += 1
        if m < 5:
            return cx, cy, r, 0.0, np.inf, False
        if fixed_radius > 0:
            cx, cy = _centre_fixed_radius(px[:m], py[:m], cx, cy, fixed_radius)
        else:
            cx, cy, r = _kasa_circle(px[:m], py[:m])
    n_in = 0
    ss = 0.0
    for k in range(n_rays):
        d, _ = _nearest_candidate(x, y, good, k, cx, cy, r)
        if d < tol:
            n_in += 1
            ss += d * d
    if not (np.isfinite(cx) and np.isfinite(cy) and r > 0) or n_in == 0:
        return cx, cy, r, 0.0, np.inf, False
    return cx, cy, r, n_in / n_rays, np.sqrt(ss / n_in), True
