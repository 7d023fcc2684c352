"""The bounding polyhedron: clipped from a box, its outline in an image, tested on silhouettes.

:func:`clip_polyhedron` cuts a box by half-spaces; :func:`convex_hull_2d` gives the outline
of projected vertices and :func:`polygon_spans` the columns it covers per image row (the rays
worth tracing); :func:`silhouette_cut` says whether the polyhedron leaves out part of a
silhouette.
"""

from __future__ import annotations

import numpy as np

from hullsplat.jit import kernel


@kernel(error_model="numpy", nogil=True)
def argsort_lex(major, minor):
    """Indices that sort by ``major``, then ``minor``, equal keys in their given order.

    A bottom-up merge sort (stable, as ``np.lexsort((minor, major))``); numba's own
    ``argsort`` compiles its generic sorts for each array type (2 s for the two here).

    Parameters
    ----------
    major, minor : (n,) float64

    Returns
    -------
    (n,) int64
    """
    n = major.shape[0]
    a = np.arange(n)
    b = np.empty(n, np.int64)
    width = 1
    while width < n:
        for lo in range(0, n, 2 * width):
            mid = min(lo + width, n)
            hi = min(lo + 2 * width, n)
            i = lo
            j = mid
            for k in range(lo, hi):
                take_right = False
                if i >= mid:
                    take_right = True
                elif j < hi:
                    p = a[i]
                    q = a[j]
                    # right first only when strictly smaller: equal keys keep their order
                    take_right = major[q] < major[p] or (
                        major[q] == major[p] and minor[q] < minor[p]
                    )
                if take_right:
                    b[k] = a[j]
                    j += 1
                else:
                    b[k] = a[i]
                    i += 1
        a, b = b, a
        width *= 2
    return a


@kernel(error_model="numpy", nogil=True)
def clip_polyhedron(box, planes):
    """Vertices of ``box`` cut by half-spaces ``planes[k] . (x, y, z, 1) >= 0``.

    The polyhedron is kept as a list of faces (convex polygons); each plane clips every face
    (Sutherland-Hodgman) and closes the cut with a cap face, its points ordered by angle
    about their centroid. Scalar arithmetic only: no array is made inside the loops.

    Parameters
    ----------
    box : (6,) float64 (xmin, xmax, ymin, ymax, zmin, zmax)
    planes : (P, 4) float64

    Returns
    -------
    (V, 3) float64, the vertices of the clipped convex polyhedron (V = 0 when empty);
    duplicates within a relative 1e-12 of the box size removed.
    """
    P = planes.shape[0]
    FM = 6 + P
    VM = 4 + P + 4
    fv = np.zeros((FM, VM, 3))
    fn = np.zeros(FM, np.int64)
    # the six faces of the box, each as a 4-gon
    quads = ((0, 2, 6, 4), (1, 5, 7, 3), (0, 4, 5, 1), (2, 3, 7, 6), (0, 1, 3, 2), (4, 6, 7, 5))
    for f in range(6):
        for c in range(4):
            corner = quads[f][c]
            fv[f, c, 0] = box[corner & 1]
            fv[f, c, 1] = box[2 + ((corner >> 1) & 1)]
            fv[f, c, 2] = box[4 + ((corner >> 2) & 1)]
        fn[f] = 4
    nf = 6
    size = max(box[1] - box[0], box[3] - box[2], box[5] - box[4])
    tol = 1e-12 * size
    tmp = np.empty((VM, 3))
    cap = np.empty((2 * FM, 3))
    ang = np.empty(2 * FM)
    for k in range(P):
        nrm = np.sqrt(planes[k, 0] ** 2 + planes[k, 1] ** 2 + planes[k, 2] ** 2)
        if nrm == 0.0:
            continue
        a = planes[k, 0] / nrm
        b = planes[k, 1] / nrm
        c3 = planes[k, 2] / nrm
        d = planes[k, 3] / nrm
        ncap = 0
        nf2 = 0
        for f in range(nf):
            n = fn[f]
            nt = 0
            d1 = a * fv[f, 0, 0] + b * fv[f, 0, 1] + c3 * fv[f, 0, 2] + d
            for c in range(n):
                c1 = c + 1 if c + 1 < n else 0
                d0 = d1
                d1 = a * fv[f, c1, 0] + b * fv[f, c1, 1] + c3 * fv[f, c1, 2] + d
                if d0 >= 0.0 and nt < VM:
                    for ax in range(3):
                        tmp[nt, ax] = fv[f, c, ax]
                    nt += 1
                if (d0 >= 0.0) != (d1 >= 0.0):
                    t = d0 / (d0 - d1)
                    if nt < VM:
                        for ax in range(3):
                            tmp[nt, ax] = fv[f, c, ax] + t * (fv[f, c1, ax] - fv[f, c, ax])
                        if ncap < cap.shape[0]:
                            for ax in range(3):
                                cap[ncap, ax] = tmp[nt, ax]
                            ncap += 1
                        nt += 1
            if nt >= 3:
                for c in range(nt):
                    for ax in range(3):
                        fv[nf2, c, ax] = tmp[c, ax]
                fn[nf2] = nt
                nf2 += 1
        nf = nf2
        if ncap >= 3 and nf < FM:
            # order the cap's points by angle about their centroid, in the plane's (u, v)
            cx = 0.0
            cy = 0.0
            cz = 0.0
            for c in range(ncap):
                cx += cap[c, 0]
                cy += cap[c, 1]
                cz += cap[c, 2]
            cx /= ncap
            cy /= ncap
            cz /= ncap
            ux, uy, uz = (0.0, 1.0, 0.0) if abs(a) > 0.9 else (1.0, 0.0, 0.0)
            dot = ux * a + uy * b + uz * c3
            ux -= dot * a
            uy -= dot * b
            uz -= dot * c3
            un = np.sqrt(ux * ux + uy * uy + uz * uz)
            ux /= un
            uy /= un
            uz /= un
            vx = b * uz - c3 * uy
            vy = c3 * ux - a * uz
            vz = a * uy - b * ux
            for c in range(ncap):
                dx = cap[c, 0] - cx
                dy = cap[c, 1] - cy
                dz = cap[c, 2] - cz
                ang[c] = np.arctan2(dx * vx + dy * vy + dz * vz, dx * ux + dy * uy + dz * uz)
            key = ang[:ncap].copy()
            order = argsort_lex(key, key)
            m = 0
            for c in range(ncap):
                o = order[c]
                if m > 0:
                    dx = cap[o, 0] - fv[nf, m - 1, 0]
                    dy = cap[o, 1] - fv[nf, m - 1, 1]
                    dz = cap[o, 2] - fv[nf, m - 1, 2]
                    if np.sqrt(dx * dx + dy * dy + dz * dz) <= tol:
                        continue
                if m < VM:
                    for ax in range(3):
                        fv[nf, m, ax] = cap[o, ax]
                    m += 1
            if m >= 3:
                fn[nf] = m
                nf += 1
        if nf == 0:
            return np.zeros((0, 3))
    # collect unique vertices
    out = np.empty((nf * VM, 3))
    no = 0
    for f in range(nf):
        for c in range(fn[f]):
            dup = False
            for o in range(no):
                if (
                    abs(out[o, 0] - fv[f, c, 0]) <= tol
                    and abs(out[o, 1] - fv[f, c, 1]) <= tol
                    and abs(out[o, 2] - fv[f, c, 2]) <= tol
                ):
                    dup = True
                    break
            if not dup:
                for ax in range(3):
                    out[no, ax] = fv[f, c, ax]
                no += 1
    return out[:no].copy()


# ------------------------------------------------------------------ outlines in an image
@kernel(error_model="numpy", nogil=True)
def convex_hull_2d(pts):
    """Convex hull of points (Andrew's monotone chain), counter-clockwise, no repeats.

    Parameters
    ----------
    pts : (n, 2) float64

    Returns
    -------
    (m, 2) float64, the hull's corners in order (collinear points dropped); the unique
    points themselves when there are at most two.
    """
    n = pts.shape[0]
    order = argsort_lex(pts[:, 0].copy(), pts[:, 1].copy())  # by x, then y
    p = np.empty((n, 2))
    m = 0
    for k in range(n):
        q = order[k]
        if m > 0 and pts[q, 0] == p[m - 1, 0] and pts[q, 1] == p[m - 1, 1]:
            continue
        p[m, 0] = pts[q, 0]
        p[m, 1] = pts[q, 1]
        m += 1
    if m <= 2:
        return p[:m].copy()
    out = np.empty((2 * m, 2))
    h = 0
    for sweep in range(2):
        base = h
        for k in range(m):
            q = k if sweep == 0 else m - 1 - k
            while h - base >= 2:
                ax = out[h - 1, 0] - out[h - 2, 0]
                ay = out[h - 1, 1] - out[h - 2, 1]
                bx = p[q, 0] - out[h - 2, 0]
                by = p[q, 1] - out[h - 2, 1]
                if ax * by - ay * bx > 0.0:
                    break
                h -= 1
            out[h, 0] = p[q, 0]
            out[h, 1] = p[q, 1]
            h += 1
        h -= 1  # each chain's last point starts the other
    return out[:h].copy()


@kernel(error_model="numpy")
def polygon_spans(poly, H, W, spans):
    """Per image row, the columns a convex polygon can cover (one pixel of margin).

    Parameters
    ----------
    poly : (n, 2) float64, the polygon's corners (x, y) in order
    H, W : int
    spans : (H, 2) int64, written: inclusive column range per row, (0, -1) for none
    """
    n = poly.shape[0]
    for y in range(H):
        xl = np.inf
        xr = -np.inf
        fy = np.float64(y)
        for k in range(n):
            x0 = poly[k, 0]
            y0 = poly[k, 1]
            x1 = poly[(k + 1) % n, 0]
            y1 = poly[(k + 1) % n, 1]
            if fy < min(y0, y1) - 1.0 or fy > max(y0, y1) + 1.0:
                continue
            if abs(y1 - y0) < 1e-12:
                xa = min(x0, x1)
                xb = max(x0, x1)
            else:
                t = min(max((fy - y0) / (y1 - y0), 0.0), 1.0)
                xa = x0 + t * (x1 - x0)
                xb = xa
            xl = min(xl, xa)
            xr = max(xr, xb)
        lo = np.floor(xl - 1.0)
        hi = np.ceil(xr + 1.0)
        if not lo <= hi or hi < 0 or lo > W - 1:
            spans[y, 0] = 0
            spans[y, 1] = -1
        else:
            spans[y, 0] = int(max(lo, 0.0))
            spans[y, 1] = int(min(hi, W - 1.0))


# ------------------------------------------------------------ bounds against silhouettes
@kernel(error_model="numpy", nogil=True)
def silhouette_cut(poly, P, slots, off, nonempty, eps_scale, tol, share, max_points):
    """True where the convex polyhedron ``poly`` leaves out part of a silhouette.

    For each camera i with ``nonempty[i]``: the outline of the part of ``poly`` in front of
    it (``z > eps``, ``eps = eps_scale * |P[i, 2, :3]|``; where the polyhedron reaches
    behind, the vertices in front and the points where each segment to a vertex behind
    crosses ``z = eps``) is the convex hull of their images; the contour points
    ``slots[off[i]:off[i + 1]]`` (centred image coordinates; non-finite ones skipped),
    every ``max(1, n // max_points)``-th of the n finite ones, are tested against it. More
    than ``share`` of them farther than ``tol`` pixels outside: True.

    Parameters
    ----------
    poly : (V, 3) float64 vertices, world
    P : (N, 3, 4) float64 projections to centred image coordinates
    slots : (S, 2) float64 every camera's contour points, concatenated
    off : (N + 1,) int64 each camera's first slot
    nonempty : (N,) bool
    eps_scale, tol, share : float
    max_points : int

    Returns
    -------
    bool
    """
    V = poly.shape[0]
    for i in range(P.shape[0]):
        if not nonempty[i]:
            continue
        h = np.empty((V, 3))
        n_front = 0
        eps = eps_scale * np.sqrt(P[i, 2, 0] ** 2 + P[i, 2, 1] ** 2 + P[i, 2, 2] ** 2)
        for v in range(V):
            for r in range(3):
                h[v, r] = (
                    P[i, r, 0] * poly[v, 0]
                    + P[i, r, 1] * poly[v, 1]
                    + P[i, r, 2] * poly[v, 2]
                    + P[i, r, 3]
                )
            if h[v, 2] > eps:
                n_front += 1
        if n_front == 0:
            continue
        n_back = V - n_front
        uv = np.empty((n_front + n_front * n_back, 2))
        k = 0
        for a in range(V):
            if h[a, 2] > eps:
                uv[k, 0] = h[a, 0] / h[a, 2]
                uv[k, 1] = h[a, 1] / h[a, 2]
                k += 1
        for a in range(V):
            if not h[a, 2] > eps:
                continue
            for b in range(V):
                if h[b, 2] > eps:
                    continue
                w = (eps - h[a, 2]) / (h[b, 2] - h[a, 2])
                x = h[a, 0] + w * (h[b, 0] - h[a, 0])
                y = h[a, 1] + w * (h[b, 1] - h[a, 1])
                z = h[a, 2] + w * (h[b, 2] - h[a, 2])
                uv[k, 0] = x / z
                uv[k, 1] = y / z
                k += 1
        corners = convex_hull_2d(uv)
        m = corners.shape[0]
        if m < 3:
            continue
        nx = np.empty(m)
        ny = np.empty(m)
        c0 = np.empty(m)
        for e in range(m):
            ex = corners[(e + 1) % m, 0] - corners[e, 0]
            ey = corners[(e + 1) % m, 1] - corners[e, 1]
            norm = np.sqrt(ex * ex + ey * ey)
            nx[e] = ey / norm  # counter-clockwise corners: the outward normal
            ny[e] = -ex / norm
            c0[e] = nx[e] * corners[e, 0] + ny[e] * corners[e, 1]
        n = 0
        for s in range(off[i], off[i + 1]):
            if np.isfinite(slots[s, 0]) and np.isfinite(slots[s, 1]):
                n += 1
        if n == 0:
            continue
        stride = max(1, n // max_points)
        tested = 0
        outside = 0
        j = 0
        for s in range(off[i], off[i + 1]):
            if not (np.isfinite(slots[s, 0]) and np.isfinite(slots[s, 1])):
                continue
            if j % stride == 0:
                tested += 1
                far = -np.inf
                for e in range(m):
                    d = nx[e] * slots[s, 0] + ny[e] * slots[s, 1] - c0[e]
                    if d > far:
                        far = d
                if far > tol:
                    outside += 1
            j += 1
        if outside > share * tested:
            return True
    return False
