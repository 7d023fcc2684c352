"""The image-based visual hull: the ray kernel :func:`ibvh_depth` and its helpers.

Each pixel ray of the virtual camera is cut by every silhouette cone into a list of depth
intervals (at most :data:`MAX_INTERVALS`; :func:`_intersect`, :func:`_push`), a point's
silhouette value read by :func:`_mask_value` in either model (:data:`MODEL_PIXEL`,
:data:`MODEL_LINEAR`). Around it: :func:`coincident_lookup` applies a camera whose centre is
the virtual camera's, and :func:`fill_between_rays` fills a depth map traced at every other
row and column.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from hullsplat.jit import kernel

from ._common import _INF

MODEL_PIXEL = 0
MODEL_LINEAR = 1

# Capacity of a ray's interval list. A ray whose list would grow past it keeps its nearest
# intervals: the first surface is what is asked for, and a farther interval matters only if
# every nearer one is carved later.
MAX_INTERVALS = 16


# ------------------------------------------------------------------------ interval lists
@kernel(error_model="numpy", inline="always")
def _intersect(alo, ahi, x, na, blo, bhi, nb, olo, ohi):
    """Intersection of two sorted, disjoint interval lists, row ``x`` of ``alo, ahi`` and
    ``blo, bhi``; returns the count written to ``olo, ohi``."""
    i = 0
    j = 0
    n = 0
    while i < na and j < nb:
        lo = alo[x, i] if alo[x, i] > blo[j] else blo[j]
        hi = ahi[x, i] if ahi[x, i] < bhi[j] else bhi[j]
        if lo < hi:
            if n < olo.shape[0]:
                olo[n] = lo
                ohi[n] = hi
                n += 1
        if ahi[x, i] < bhi[j]:
            i += 1
        else:
            j += 1
    return n


@kernel(error_model="numpy", inline="always")
def _push(Klo, Khi, nK, lo, hi):
    """Append [lo, hi) to a sorted keep-list, merging with its last entry when they touch."""
    if not lo < hi:
        return nK
    if nK > 0 and lo <= Khi[nK - 1]:
        if hi > Khi[nK - 1]:
            Khi[nK - 1] = hi
        return nK
    if nK < Klo.shape[0]:
        Klo[nK] = lo
        Khi[nK] = hi
        return nK + 1
    return nK


# ------------------------------------------------------------------------------ the hull
# (fused multiply-adds: 3-4 % of the view's time, the same float32 depths on the benchmarks)
# Its helpers are inlined by numba (inline="always"): left to LLVM, the Panoptic capture's
# 27 cameras took 46 against 40 ms a view on one thread. One-thread processes compile it
# serially (hullsplat.jit): with each chunk's scratch arrays allocated once (numba's parallel
# passes hoist them; a serial build allocated 20 arrays a row) and helpers that take whole
# arrays and an index rather than views (``Llo[x]``), that build runs as fast as the parallel
# one on one thread (the demo 0.97x, Panoptic 1.03x) and compiles in 5 s against 14.
@kernel(parallel=True, error_model="numpy", fastmath={"contract"})
def ibvh_depth(
    H,
    W,
    origin,
    dmat,
    row_order,
    spans,
    box,
    use_box,
    near,
    far,
    cam_h,
    cam_e,
    cam_ref,
    cam_rect,
    cam_full,
    cam_unknown,
    cam_pmin,
    cam_scale,
    cam_nbins,
    cam_bin_off,
    bin_start,
    bin_items,
    bin_dir,
    item_r,
    recs,
    max_items,
    masks,
    cells,
    mask_off,
    mask_hw,
    model,
    thr,
    lazy_ok,
    extra_cov,
    pre_ok,
    min_views,
    depth_out,
    start_inside,
    n_chunks,
):
    """Image-based visual hull: first entry depth along every pixel ray of a virtual camera.

    The ray of pixel (x, y) is ``X(s) = origin + s * dmat @ (x, y, 1)``, s the depth along the
    virtual camera's z. For reference camera k, ``m = cam_h[k] @ (x, y, 1)`` and
    ``e = cam_e[k]`` give its image ``e + s m`` (homogeneous; third component proportional to
    camera k's depth).

    A row is done camera by camera: every live pixel of the row intersects its interval list
    with camera k's, then the pixels left empty drop out. Along a row the epipolar lines of
    camera k turn steadily, so its bins are read in order.

    Lazy order (``lazy_ok``, where every camera sees the whole box, ``cam_full``): only the
    start of a ray's first interval can be its depth, and a camera whose silhouette holds
    that point strictly inside would leave it where it is. So camera 0 cuts every ray, and a later camera k cuts a ray only where the
    candidate does not lie in one of its cells wholly inside the silhouette (``cells``,
    :func:`inside_cells`: one byte read, where a full cut costs the epipolar line's bin of
    edges). A cut moves the candidate, so the cameras that passed it before are asked
    again in another pass; a ray that no camera cuts in a whole pass is done. The depths
    are those of cutting every ray by every camera, but for rays that graze a cone, whose
    crossings come out a little apart when cut in another order.

    Parameters
    ----------
    H, W : int, output size
    origin : (3,) float64; dmat : (3, 3) float64
    row_order : (H,) int64, the order rows are handed to threads (load balance)
    spans : (H, 2) int64, per row the inclusive column range that can meet the bounding volume
    box : (6,) float64 world AABB (xmin, xmax, ymin, ymax, zmin, zmax); use_box : bool
    near, far : float, ray depth range
    cam_h (n, 3, 3), cam_e (n, 3), cam_ref (n, 2) : per reference camera, in processing order
    cam_rect : (n, 4) image rectangle (xlo, xhi, ylo, yhi) in the cameras' image coordinates
    cam_full : (n,) bool, the bounding box lies in front of camera k and inside its image
    cam_unknown : (n,) bool, outside camera k's image (or behind it) does not carve
    cam_pmin, cam_scale, cam_nbins, cam_bin_off : the bins of each camera (see build_bins)
    bin_start, bin_items, bin_dir, item_r : concatenated bins (see build_bins)
    recs : (S, 10) float32 edge records; max_items : int, the largest bin
    masks : (sum H_k W_k,) float32 silhouettes (0..1), in processing order; mask_off (n,)
        int64; mask_hw (n, 2) int64; model : int (MODEL_PIXEL or MODEL_LINEAR); thr : float
    cells : (sum H_k W_k,) uint8, the masks' :func:`inside_cells` in the same layout (read
        only in the lazy order)
    lazy_ok : bool, the lazy order may be used (MODEL_LINEAR only)
    extra_cov : (H, W) int32, silhouettes that hold a pixel's whole ray (cameras whose
        centre is the virtual one's), or shape (0, 0) for none
    pre_ok : (H, W) bool, False where such a camera empties the whole ray; or (0, 0)
    min_views : int, a kept point must lie inside at least this many silhouettes
    depth_out : (H, W) float32, written: first entry depth, NaN where the ray misses
    start_inside : (H, W) bool, written: True where the ray starts inside the hull at ``near``
    n_chunks : int, the rows are done in this many chunks, in parallel (the caller's choice,
        from its number of threads: read inside a kernel, that could not be cached)
    """
    ncam = cam_h.shape[0]
    have_extra = extra_cov.shape[0] > 0
    have_pre = pre_ok.shape[0] > 0
    MI = MAX_INTERVALS
    # lazy order: where every camera sees the whole bounding box (none has an outside that
    # keeps points) and the first point inside all of them is the answer (a camera at the
    # virtual one's centre holds a traced ray whole: it only adds to the views)
    lazy = lazy_ok and min_views <= ncam
    for k in range(ncam):
        lazy = lazy and cam_full[k]
    # chunks of rows, each a contiguous share of row_order, so that their scratch arrays
    # are allocated once, not per row
    n_chunks = max(1, min(n_chunks, H))
    for c in prange(n_chunks):
        Llo = np.empty((W, MI))
        Lhi = np.empty((W, MI))
        nLs = np.empty(W, np.int64)
        live = np.empty(W, np.int64)
        Tlo = np.empty(MI)
        Thi = np.empty(MI)
        Klo = np.empty(max_items // 2 + 3)
        Khi = np.empty(max_items // 2 + 3)
        cs = np.empty(max_items + 1)
        cx = np.empty(max_items + 1, np.bool_)
        qb = np.empty(W, np.int64)
        mxb = np.empty(W)
        myb = np.empty(W)
        mwb = np.empty(W)
        sub = np.empty(W, np.int64)
        fin = np.empty(W, np.int64)
        moved = np.empty(W, np.bool_)
        lim = np.empty(W, np.int64)
        last = np.empty(W, np.int64)
        cut = np.empty((W, ncam), np.bool_)
        for ii in range(c * H // n_chunks, (c + 1) * H // n_chunks):
            y = row_order[ii]
            fy = np.float64(y)
            for x in range(W):
                depth_out[y, x] = np.nan
                nLs[x] = 0
                start_inside[y, x] = False
            # the rays' depth ranges inside the bounding box
            nlive = 0
            for x in range(spans[y, 0], spans[y, 1] + 1):
                if have_pre and not pre_ok[y, x]:
                    continue
                fx = np.float64(x)
                s0 = near
                s1 = far
                if use_box:
                    for ax in range(3):
                        d = dmat[ax, 0] * fx + dmat[ax, 1] * fy + dmat[ax, 2]
                        o = origin[ax]
                        if d == 0.0:
                            if o < box[2 * ax] or o > box[2 * ax + 1]:
                                s0 = 1.0
                                s1 = 0.0
                        else:
                            t0 = (box[2 * ax] - o) / d
                            t1 = (box[2 * ax + 1] - o) / d
                            if t0 > t1:
                                t0, t1 = t1, t0
                            s0 = max(s0, t0)
                            s1 = min(s1, t1)
                if s0 < s1:
                    Llo[x, 0] = s0
                    Lhi[x, 0] = s1
                    nLs[x] = 1
                    live[nlive] = x
                    nlive += 1
            # The cameras cut the rays' interval lists, in passes in the lazy order (see the
            # docstring); a ray no camera cut in a whole pass is done.
            nfin = 0
            if lazy:
                for li in range(nlive):
                    lim[live[li]] = ncam
                    for k in range(ncam):
                        cut[live[li], k] = False
            first = True
            while nlive > 0:
                for li in range(nlive):
                    moved[live[li]] = False
                for k in range(ncam):
                    if nlive == 0:
                        break
                    h00, h01, h02 = cam_h[k, 0, 0], cam_h[k, 0, 1], cam_h[k, 0, 2]
                    h10, h11, h12 = cam_h[k, 1, 0], cam_h[k, 1, 1], cam_h[k, 1, 2]
                    h20, h21, h22 = cam_h[k, 2, 0], cam_h[k, 2, 1], cam_h[k, 2, 2]
                    ex = cam_e[k, 0]
                    ey = cam_e[k, 1]
                    ew = cam_e[k, 2]
                    rfx = cam_ref[k, 0]
                    rfy = cam_ref[k, 1]
                    pmin = cam_pmin[k]
                    pscale = cam_scale[k]
                    nbin = cam_nbins[k]
                    boff = cam_bin_off[k]
                    unknown = cam_unknown[k]
                    full = cam_full[k]
                    xlo, ylo = cam_rect[k, 0], cam_rect[k, 2]
                    # the rays camera k cuts now: all of them, or (lazy) those not cut by it yet
                    # whose candidate, the start of what is left, lies outside its silhouette
                    nsub = 0
                    for li in range(nlive):
                        x = live[li]
                        if lazy and first and k == 0:
                            cut[x, k] = True  # every ray's box entry is cut by camera 0 first
                        elif lazy:
                            # tested at the candidate already: the cameras from lim[x] on,
                            # unless a camera before k moved the candidate in this pass
                            if cut[x, k] or (k >= lim[x] and not moved[x]):
                                continue
                            fx = np.float64(x)
                            sc = Llo[x, 0]
                            mx = h00 * fx + h01 * fy + h02
                            my = h10 * fx + h11 * fy + h12
                            mw = h20 * fx + h21 * fy + h22
                            wc = ew + sc * mw
                            jc = int(np.floor((ex + sc * mx) / wc - xlo - 0.5))
                            ic = int(np.floor((ey + sc * my) / wc - ylo - 0.5))
                            hk = mask_hw[k, 0]
                            wk = mask_hw[k, 1]
                            if ic >= 0 and jc >= 0 and ic < hk - 1 and jc < wk - 1:
                                if cells[mask_off[k] + ic * wk + jc]:
                                    continue  # in a cell wholly inside the silhouette
                            cut[x, k] = True
                            moved[x] = True
                            last[x] = k
                        sub[nsub] = x
                        nsub += 1
                    # first, without branches (so the compiler can vectorise it), each live pixel's
                    # epipolar line: its bin and the image of its extent along the bin's direction
                    for li in range(nsub):
                        x = sub[li]
                        fx = np.float64(x)
                        mx = h00 * fx + h01 * fy + h02
                        my = h10 * fx + h11 * fy + h12
                        mw = h20 * fx + h21 * fy + h22
                        gx = mx * ew - ex * mw
                        gy = my * ew - ey * mw
                        ddx = gx * rfx + gy * rfy
                        ddy = rfx * gy - rfy * gx
                        sg = 1.0 if ddx >= 0.0 else -1.0
                        ddx *= sg
                        ddy *= sg
                        pp = ddy / max(ddx + abs(ddy), 1e-300)
                        qf = min(max(np.floor((pp - pmin) * pscale), -2.0), nbin + 1.0)
                        q = int(qf)
                        q = 0 if q == -1 else (nbin - 1 if q == nbin else q)
                        qb[li] = q
                        mxb[li] = mx
                        myb[li] = my
                        mwb[li] = mw
                    for li in range(nsub):
                        x = sub[li]
                        nL = nLs[x]
                        mx = mxb[li]
                        my = myb[li]
                        mw = mwb[li]
                        # the ray's depth range in front of camera k and inside its image rectangle
                        a = -_INF
                        b = _INF
                        if not full:
                            a, b = _in_image(mx, my, mw, cam_e, cam_rect, k)
                        ext_lo = Llo[x, 0]
                        ext_hi = Lhi[x, nL - 1]
                        if unknown and (b <= ext_lo or a >= ext_hi):
                            continue  # camera k does not see what is left of the ray
                        # crossings of the epipolar line with the contour, in front of camera k and
                        # inside the extent of what is left of the ray
                        nc = 0
                        q = qb[li]  # a line just past either end of the range reads the end bin
                        if q >= 0 and q < nbin:
                            qq = boff + q
                            # the extent's image, as the coordinate along the bin's direction: only
                            # edges whose range meets it can hold a crossing inside the extent
                            r_lo = -_INF
                            r_hi = _INF
                            w0 = ew + ext_lo * mw
                            w1 = ew + ext_hi * mw
                            if w0 > 0.0 and w1 > 0.0 and w1 < _INF:
                                dqx = bin_dir[qq, 0]
                                dqy = bin_dir[qq, 1]
                                ra = ((ex + ext_lo * mx) * dqx + (ey + ext_lo * my) * dqy) / w0
                                rb = ((ex + ext_hi * mx) * dqx + (ey + ext_hi * my) * dqy) / w1
                                slack = 1e-9 * (abs(ra) + abs(rb) + 1.0)
                                r_lo = min(ra, rb) - slack
                                r_hi = max(ra, rb) + slack
                            for it in range(bin_start[qq], bin_start[qq + 1]):
                                if item_r[it, 0] > r_hi:
                                    break
                                if item_r[it, 1] < r_lo:
                                    continue
                                j = bin_items[it]
                                sa = mx * recs[j, 0] + my * recs[j, 1] + mw * recs[j, 2]
                                sb = mx * recs[j, 3] + my * recs[j, 4] + mw * recs[j, 5]
                                den = mx * recs[j, 6] + my * recs[j, 7] + mw * recs[j, 8]
                                s = -recs[j, 9] / den
                                pb = sb >= 0.0
                                # den == 0 cannot cross; pb: the edge ends on the line's left, the
                                # ray leaves the silhouette
                                cs[nc] = s
                                cx[nc] = pb
                                nc += (
                                    ((sa >= 0.0) != pb)
                                    and s > ext_lo
                                    and s < ext_hi
                                    and (ew + s * mw > 0.0)
                                )
                        # the state just after ext_lo: before the first crossing, the opposite of
                        # what that crossing does; with none, the silhouette's value at a point of
                        # the extent inside the image
                        if nc > 0:
                            c0 = 0
                            for w in range(1, nc):
                                if cs[w] < cs[c0]:
                                    c0 = w
                            inside0 = cx[c0]
                        else:
                            lo_ = max(ext_lo, a)
                            hi_ = min(ext_hi, b)
                            inside0 = False
                            if lo_ < hi_:
                                sm = 0.5 * (lo_ + hi_) if hi_ < _INF else 2.0 * lo_ + 1.0
                                wm = ew + sm * mw
                                if wm > 0.0:
                                    um = (ex + sm * mx) / wm - xlo - 0.5
                                    vm = (ey + sm * my) / wm - ylo - 0.5
                                    inside0 = (
                                        _mask_value(
                                            masks,
                                            mask_off[k],
                                            mask_hw[k, 0],
                                            mask_hw[k, 1],
                                            um,
                                            vm,
                                            model,
                                        )
                                        >= thr
                                    )
                        if nc == 0 and a <= ext_lo and b >= ext_hi:
                            if not inside0:
                                nLs[x] = 0  # it holds none of it (else all that is left)
                            continue
                        # insertion sort by depth
                        for w in range(1, nc):
                            sv = cs[w]
                            xv = cx[w]
                            u = w
                            while u > 0 and cs[u - 1] > sv:
                                cs[u] = cs[u - 1]
                                cx[u] = cx[u - 1]
                                u -= 1
                            cs[u] = sv
                            cx[u] = xv
                        # keep-set of camera k over the extent: inside the silhouette within [a, b],
                        # and (unknown policy) everything outside [a, b]
                        nK = np.int64(0)  # typed: one compile of _push
                        if unknown and a > -_INF:
                            nK = _push(Klo, Khi, nK, -_INF, a)
                        inside = inside0
                        start = ext_lo
                        for w in range(nc):
                            if cx[w]:
                                if inside:
                                    nK = _push(Klo, Khi, nK, max(start, a), min(cs[w], b))
                                inside = False
                            else:
                                if not inside:
                                    start = cs[w]
                                inside = True
                        if inside:
                            nK = _push(Klo, Khi, nK, max(start, a), b)
                        if unknown and b < _INF:
                            nK = _push(Klo, Khi, nK, b, _INF)
                        nL = _intersect(Llo, Lhi, x, nL, Klo, Khi, nK, Tlo, Thi)
                        for w in range(nL):
                            Llo[x, w] = Tlo[w]
                            Lhi[x, w] = Thi[w]
                        nLs[x] = nL
                    # the rays left empty drop out
                    kept = 0
                    for li in range(nlive):
                        x = live[li]
                        if nLs[x] > 0:
                            live[kept] = x
                            kept += 1
                    nlive = kept
                # done: every ray (all cameras cut them), or the rays none cut in this pass (the
                # start of what is left lies inside every silhouette not cut by)
                first = False
                kept = 0
                for li in range(nlive):
                    x = live[li]
                    if lazy and moved[x]:
                        lim[x] = last[x]  # the cameras before its last cut see an old candidate
                        live[kept] = x
                        kept += 1
                    else:
                        fin[nfin] = x
                        nfin += 1
                nlive = kept
            # the first depth inside at least min_views silhouettes
            for li in range(nfin):
                x = fin[li]
                fx = np.float64(x)
                extra = extra_cov[y, x] if have_extra else 0
                found = False
                best = 0.0
                for w in range(nLs[x]):
                    lo = Llo[x, w]
                    hi = Lhi[x, w]
                    cand = lo  # then every later start of an in-image range inside (lo, hi)
                    while True:
                        cnt = extra
                        nxt = _INF
                        for k in range(ncam):
                            if cam_full[k]:
                                cnt += 1
                                continue
                            mx = cam_h[k, 0, 0] * fx + cam_h[k, 0, 1] * fy + cam_h[k, 0, 2]
                            my = cam_h[k, 1, 0] * fx + cam_h[k, 1, 1] * fy + cam_h[k, 1, 2]
                            mw = cam_h[k, 2, 0] * fx + cam_h[k, 2, 1] * fy + cam_h[k, 2, 2]
                            a, b = _in_image(mx, my, mw, cam_e, cam_rect, k)
                            if a <= cand and cand <= b:
                                cnt += 1
                            elif a > cand and a < nxt:
                                nxt = a
                        if cnt >= min_views:
                            found = True
                            best = cand
                            break
                        if nxt >= hi:
                            break
                        cand = nxt
                    if found:
                        break
                if found:
                    depth_out[y, x] = best
                    if best <= near:
                        start_inside[y, x] = True


@kernel(error_model="numpy", inline="always")
def _mask_value(masks, off, h, w, u, v, model):
    """A silhouette's value at image point (u, v) in the given model (0 beyond the image)."""
    if model == MODEL_PIXEL:
        j = int(np.floor(u + 0.5))
        i = int(np.floor(v + 0.5))
        if i < 0 or j < 0 or i >= h or j >= w:
            return 0.0
        return np.float64(masks[off + i * w + j])
    j0 = int(np.floor(u))
    i0 = int(np.floor(v))
    fx = u - j0
    fy = v - i0
    r0 = i0 >= 0 and i0 < h
    r1 = i0 + 1 >= 0 and i0 + 1 < h
    c0 = j0 >= 0 and j0 < w
    c1 = j0 + 1 >= 0 and j0 + 1 < w
    f00 = np.float64(masks[off + i0 * w + j0]) if (r0 and c0) else 0.0
    f01 = np.float64(masks[off + i0 * w + j0 + 1]) if (r0 and c1) else 0.0
    f10 = np.float64(masks[off + (i0 + 1) * w + j0]) if (r1 and c0) else 0.0
    f11 = np.float64(masks[off + (i0 + 1) * w + j0 + 1]) if (r1 and c1) else 0.0
    if fx >= fy:
        return f00 + fx * (f01 - f00) + fy * (f11 - f01)
    return f00 + fy * (f10 - f00) + fx * (f11 - f10)


@kernel(error_model="numpy", inline="always")
def _in_image(mx, my, mw, e, rect, k):
    """The ray's depth range [a, b] in front of camera ``k`` and inside its image rectangle
    (``e``: (n, 3), ``rect``: (n, 4), as in :func:`ibvh_depth`)."""
    ex, ey, ew = e[k, 0], e[k, 1], e[k, 2]
    a = -_INF
    b = _INF
    for c in range(5):
        if c == 0:
            al = ew
            be = mw
        elif c == 1:
            al = ex - rect[k, 0] * ew
            be = mx - rect[k, 0] * mw
        elif c == 2:
            al = rect[k, 1] * ew - ex
            be = rect[k, 1] * mw - mx
        elif c == 3:
            al = ey - rect[k, 2] * ew
            be = my - rect[k, 2] * mw
        else:
            al = rect[k, 3] * ew - ey
            be = rect[k, 3] * mw - my
        if be > 0.0:
            a = max(a, -al / be)
        elif be < 0.0:
            b = min(b, -al / be)
        elif al < 0.0 or (c == 0 and al <= 0.0):
            a = _INF
            b = -_INF
    return a, b


# ----------------------------------------------------------------- around the ray kernel
@kernel(error_model="numpy", nogil=True)
def fill_between_rays(depth, starts, rel_tol, exact):
    """Fill a hull depth map traced at every other row and column, or mark pixels to trace.

    ``depth`` and ``starts`` hold traced values at the grid pixels (even row and even
    column) and NaN / False elsewhere, as :func:`ibvh_depth` leaves the rays it skips.
    Every other pixel is written from its two (along a grid row or column) or four
    (between grid rows and columns) grid neighbours:

    - all of them miss: a miss (left NaN);
    - all of them hit, their depths agree (``max - min <= rel_tol * min``) and they all start
      inside the hull or none does: the harmonic mean of their depths (exact on a plane,
      whose 1 / z is affine in the image) and their ``starts``;
    - otherwise (and next to a hit where a neighbour would lie past the image's last row or
      column): marked in ``exact``, to be traced.

    Parameters
    ----------
    depth : (H, W) float32, metres; written off the grid
    starts : (H, W) bool; written off the grid
    rel_tol : float, the neighbours' depth spread allowed, relative to the nearest
    exact : (H, W) bool, written: True where the pixel must be traced

    Returns
    -------
    int, the number of pixels marked
    """
    H, W = depth.shape
    exact[:, :] = False
    # only pixels next to a traced hit can be anything but a miss
    i0, i1, j0, j1 = H, -1, W, -1
    for y in range(0, H, 2):
        for x in range(0, W, 2):
            if depth[y, x] == depth[y, x]:
                i0 = min(i0, y)
                i1 = max(i1, y)
                j0 = min(j0, x)
                j1 = max(j1, x)
    n_exact = 0
    for y in range(max(i0 - 1, 0), min(i1 + 2, H)):
        ya = y - (y & 1)
        yb = y + (y & 1)
        for x in range(max(j0 - 1, 0), min(j1 + 2, W)):
            xa = x - (x & 1)
            xb = x + (x & 1)
            if ya == yb and xa == xb:
                continue  # a traced pixel
            edge = yb >= H or xb >= W  # past the last row or column: none to fill from
            yc = min(yb, H - 1 - ((H - 1) & 1))
            xc = min(xb, W - 1 - ((W - 1) & 1))
            a = np.float64(depth[ya, xa])
            b = np.float64(depth[ya, xc])
            c = np.float64(depth[yc, xa])
            d = np.float64(depth[yc, xc])
            hits = (a == a) + (b == b) + (c == c) + (d == d)
            if hits == 0:
                continue
            inside = starts[ya, xa] + starts[ya, xc] + starts[yc, xa] + starts[yc, xc]
            lo = min(min(a, b), min(c, d))
            hi = max(max(a, b), max(c, d))
            if not edge and hits == 4 and hi - lo <= rel_tol * lo and (inside == 0 or inside == 4):
                depth[y, x] = 4.0 / (1.0 / a + 1.0 / b + 1.0 / c + 1.0 / d)
                starts[y, x] = inside == 4
            else:
                exact[y, x] = True
                n_exact += 1
    return n_exact


@kernel(error_model="numpy")
def coincident_lookup(hm, masks, off, h, w, model, thr, rect, unknown, pre_ok, extra_cov):
    """Apply a camera whose centre is the virtual camera's: each ray is wholly in or out.

    Parameters
    ----------
    hm : (3, 3) float64, pixel (x, y, 1) -> the ray's direction in the camera's centred image
    masks, off, h, w, model, thr : the camera's silhouette (as in ibvh_depth)
    rect : (4,) float64, its image rectangle in centred coordinates
    unknown : bool, outside its image does not carve
    pre_ok : (H, W) bool, and-ed: False where the ray is outside the silhouette
    extra_cov : (H, W) int32, incremented where the ray is inside it
    """
    H, W = pre_ok.shape
    for y in range(H):  # light work: a parallel launch would cost more than it saves
        fy = np.float64(y)
        for x in range(W):
            fx = np.float64(x)
            mw = hm[2, 0] * fx + hm[2, 1] * fy + hm[2, 2]
            inimg = False
            ins = False
            if mw > 0.0:
                u = (hm[0, 0] * fx + hm[0, 1] * fy + hm[0, 2]) / mw
                v = (hm[1, 0] * fx + hm[1, 1] * fy + hm[1, 2]) / mw
                inimg = u >= rect[0] and u <= rect[1] and v >= rect[2] and v <= rect[3]
                if inimg:
                    ui = u - rect[0] - 0.5
                    vi = v - rect[2] - 0.5
                    ins = _mask_value(masks, off, h, w, ui, vi, model) >= thr
            if ins:
                extra_cov[y, x] += 1
            elif inimg or not unknown:
                pre_ok[y, x] = False
