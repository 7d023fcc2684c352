"""Epipolar bins: a reference camera's contour edges sorted by the epipolar lines they cross.

:func:`build_bins` sorts one contour's edges into bins of the pencil of epipolar lines
through the epipole (pseudo-angle :func:`_pencil`), so that the ray kernel reads only the
edges an epipolar line can meet; :func:`build_all_bins` does it for several cameras in
parallel, into the concatenated records :func:`.ibvh.ibvh_depth` reads.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from hullsplat.jit import kernel


@kernel(error_model="numpy")
def _pencil(gx, gy, rx, ry):
    """Pseudo-angle in [-1, 1] of the line with direction (gx, gy), relative to (rx, ry).

    Monotonic in the line's angle in (-pi/2, pi/2] about the reference direction; a line
    and its reverse get the same value.
    """
    dx = gx * rx + gy * ry
    dy = rx * gy - ry * gx
    if dx < 0.0:
        dx = -dx
        dy = -dy
    den = dx + abs(dy)
    if den == 0.0:
        return 0.0
    return dy / den


@kernel(error_model="numpy", nogil=True)
def _bin_ranges(slots, is_edge, lines, e, ref_dir, nbins, rec_out, b_lo, b_hi):
    """First half of :func:`build_bins`: edge records and each edge's bin range.

    Writes ``rec_out`` (S, 10) and ``b_lo``, ``b_hi`` (S,) int64 (an edge covers bins
    ``b_lo .. b_hi``, or ``b_lo .. nbins - 1`` and ``0 .. b_hi`` when ``b_lo > b_hi``;
    nothing when it is no edge). Returns ``(p_min, scale, n_items)``.
    """
    ns = slots.shape[0]
    ex, ey, ew = e[0], e[1], e[2]
    rx, ry = ref_dir[0], ref_dir[1]
    dxs = np.empty(ns)
    pv = np.empty(ns)
    for k in range(ns):
        x = slots[k, 0]
        y = slots[k, 1]
        gx = x * ew - ex
        gy = y * ew - ey
        dxs[k] = gx * rx + gy * ry
        pv[k] = _pencil(gx, gy, rx, ry)
    for k in range(ns):
        if is_edge[k]:
            # g_v = [v, 1] x e for both end points, the edge's line and line . e
            rec_out[k, 0] = slots[k, 1] * ew - ey
            rec_out[k, 1] = ex - slots[k, 0] * ew
            rec_out[k, 2] = slots[k, 0] * ey - slots[k, 1] * ex
            rec_out[k, 3] = slots[k + 1, 1] * ew - ey
            rec_out[k, 4] = ex - slots[k + 1, 0] * ew
            rec_out[k, 5] = slots[k + 1, 0] * ey - slots[k + 1, 1] * ex
            for c in range(3):
                rec_out[k, 6 + c] = lines[k, c]
            rec_out[k, 9] = lines[k, 0] * ex + lines[k, 1] * ey + lines[k, 2] * ew
        else:
            for c in range(10):
                rec_out[k, c] = 0.0
    wrap = np.zeros(ns, np.bool_)
    lo = np.empty(ns)
    hi = np.empty(ns)
    p_min = 1.0
    p_max = -1.0
    any_edge = False
    for k in range(ns):
        b_lo[k] = 0
        b_hi[k] = -1
        if not is_edge[k]:
            continue
        any_edge = True
        pa = pv[k]
        pb = pv[k + 1]
        lo[k] = min(pa, pb)
        hi[k] = max(pa, pb)
        if dxs[k] * dxs[k + 1] <= 0.0:
            # the edge's sweep about e crosses the fold at +-pi/2: it covers [hi, 1] and
            # [-1, lo]
            wrap[k] = True
            p_min = -1.0
            p_max = 1.0
        else:
            if lo[k] < p_min:
                p_min = lo[k]
            if hi[k] > p_max:
                p_max = hi[k]
    if not any_edge:
        return 0.0, 0.0, 0
    span = p_max - p_min
    scale = nbins / span if span > 0.0 else 0.0
    # a line through an edge's end point has the end point's pseudo-angle up to rounding
    # (~1e-16); EPS keeps such a line in the edge's bins
    eps = 1e-9
    n_items = 0
    for k in range(ns):
        if not is_edge[k]:
            continue
        if wrap[k]:
            q1 = min(max(int(np.floor((hi[k] - eps - p_min) * scale)), 0), nbins - 1)
            q2 = min(max(int(np.floor((lo[k] + eps - p_min) * scale)), 0), nbins - 1)
            if q1 <= q2 + 1:
                q1 = 0
                q2 = nbins - 1
            b_lo[k] = q1  # covers [q1, nbins) and [0, q2] when q1 > q2
            b_hi[k] = q2
        else:
            b_lo[k] = min(max(int(np.floor((lo[k] - eps - p_min) * scale)), 0), nbins - 1)
            b_hi[k] = min(max(int(np.floor((hi[k] + eps - p_min) * scale)), 0), nbins - 1)
        if b_lo[k] <= b_hi[k]:
            n_items += b_hi[k] - b_lo[k] + 1
        else:
            n_items += nbins - b_lo[k] + b_hi[k] + 1
    return p_min, scale, n_items


@kernel(error_model="numpy", nogil=True)
def _bin_fill(
    slots, ref_dir, nbins, p_min, scale, b_lo, b_hi, slot_base, counts, items, bin_dir, item_r
):
    """Second half of :func:`build_bins`: fill the bins from the edges' ranges.

    Writes ``counts`` (nbins + 1,) int64 (bin q holds ``items[counts[q]:counts[q + 1]]``),
    ``items`` (M,) int32, ``bin_dir`` (nbins, 2) and ``item_r`` (M, 2).
    """
    ns = slots.shape[0]
    rx, ry = ref_dir[0], ref_dir[1]
    for q in range(nbins + 1):
        counts[q] = 0
    for k in range(ns):
        if b_lo[k] <= b_hi[k]:
            for q in range(b_lo[k], b_hi[k] + 1):
                counts[q + 1] += 1
        elif b_hi[k] >= 0:
            for q in range(b_lo[k], nbins):
                counts[q + 1] += 1
            for q in range(0, b_hi[k] + 1):
                counts[q + 1] += 1
    for q in range(nbins):
        counts[q + 1] += counts[q]
    fill = counts[:nbins].copy()
    for k in range(ns):
        if b_lo[k] <= b_hi[k]:
            for q in range(b_lo[k], b_hi[k] + 1):
                items[fill[q]] = k + slot_base
                fill[q] += 1
        elif b_hi[k] >= 0:
            for q in range(b_lo[k], nbins):
                items[fill[q]] = k + slot_base
                fill[q] += 1
            for q in range(0, b_hi[k] + 1):
                items[fill[q]] = k + slot_base
                fill[q] += 1
    # each bin's central line direction, and each item's range of the coordinate along
    # it (a crossing on the edge lies in that range); items sorted by its lower end
    perp_x = -ry
    perp_y = rx
    for q in range(nbins):
        pc = p_min + (q + 0.5) / scale if scale > 0.0 else p_min
        pc = min(max(pc, -1.0), 1.0)
        dx = (1.0 - abs(pc)) * rx + pc * perp_x
        dy = (1.0 - abs(pc)) * ry + pc * perp_y
        nn = np.sqrt(dx * dx + dy * dy)
        bin_dir[q, 0] = dx / nn
        bin_dir[q, 1] = dy / nn
    for q in range(nbins):
        dqx = bin_dir[q, 0]
        dqy = bin_dir[q, 1]
        for it in range(counts[q], counts[q + 1]):
            k = items[it] - slot_base
            ra = slots[k, 0] * dqx + slots[k, 1] * dqy
            rb = slots[k + 1, 0] * dqx + slots[k + 1, 1] * dqy
            item_r[it, 0] = min(ra, rb)
            item_r[it, 1] = max(ra, rb)
        # insertion sort of the bin by the range's lower end
        for it in range(counts[q] + 1, counts[q + 1]):
            r0 = item_r[it, 0]
            r1 = item_r[it, 1]
            kk = items[it]
            u = it
            while u > counts[q] and item_r[u - 1, 0] > r0:
                item_r[u, 0] = item_r[u - 1, 0]
                item_r[u, 1] = item_r[u - 1, 1]
                items[u] = items[u - 1]
                u -= 1
            item_r[u, 0] = r0
            item_r[u, 1] = r1
            items[u] = kk


@kernel(error_model="numpy", nogil=True)
def build_bins(slots, is_edge, lines, e, ref_dir, nbins, slot_base, rec_out):
    """Sort a contour's edges into bins of the pencil of epipolar lines through ``e``.

    Parameters
    ----------
    slots : (S, 2) float64 and is_edge : (S,) bool, from :func:`chain_loops`
    lines : (S, 3) float64, the homogeneous line of each edge (``[a, 1] x [b, 1]``)
    e : (3,) float64, the epipole (homogeneous image point)
    ref_dir : (2,) float64, unit reference direction of the pencil parameter
    nbins : int
    slot_base : int, added to the edge indices written to the bins
    rec_out : (S, 10) float32, written: per edge j (from slot j to j + 1) the record
        ``(g_a, g_b, line, line . e)`` with ``g_v = [v, 1] x e``: the side of v from the line
        through e and m is ``m . g_v``, and the line meets the edge's line at depth
        ``-(line . e) / (line . m)``

    Returns
    -------
    p_min, scale : float, bin index = floor((p - p_min) * scale)
    bin_start : (nbins + 1,) int64
    items : (M,) int32, edge indices (plus ``slot_base``) of each bin
    bin_dir : (nbins, 2) float64, unit direction of each bin's central epipolar line
    item_r : (M, 2) float64, each item's range of ``x . bin_dir`` over its edge; a bin's
        items are sorted by the range's lower end
    """
    ns = slots.shape[0]
    b_lo = np.empty(ns, np.int64)
    b_hi = np.empty(ns, np.int64)
    p_min, scale, m = _bin_ranges(slots, is_edge, lines, e, ref_dir, nbins, rec_out, b_lo, b_hi)
    counts = np.zeros(nbins + 1, np.int64)
    items = np.empty(m, np.int32)
    bin_dir = np.empty((nbins, 2))
    item_r = np.empty((m, 2))
    if m == 0:
        bin_dir[:, 0] = 1.0
        bin_dir[:, 1] = 0.0
        return p_min, scale, counts, items, bin_dir, item_r
    _bin_fill(
        slots, ref_dir, nbins, p_min, scale, b_lo, b_hi, slot_base, counts, items, bin_dir, item_r
    )
    return p_min, scale, counts, items, bin_dir, item_r


@kernel(parallel=True, error_model="numpy")
def build_all_bins(slots, is_edge, lines, slot_off, order, cam_e, cam_ref, cam_nbins, recs):
    """:func:`build_bins` for several cameras at once, in parallel, into concatenated arrays.

    Parameters
    ----------
    slots, is_edge, lines : (S, 2), (S,), (S, 3), every camera's contour, concatenated
    slot_off : (C + 1,) int64, camera c's slots are ``slot_off[c]:slot_off[c + 1]``
    order : (n,) int64, the cameras to bin, in processing order
    cam_e, cam_ref : (n, 3), (n, 2) float64, epipole and reference direction per camera
    cam_nbins : (n,) int64, bins per camera (>= 1)
    recs : (S, 10) float32, written: the edge records of the cameras in ``order``; item
        indices refer to rows of it

    Returns
    -------
    cam_pmin, cam_scale : (n,) float64
    bin_off : (n,) int64, camera k's bins are ``bin_off[k] : bin_off[k] + cam_nbins[k]``
    bin_start : (sum nbins + 1,) int64, into the concatenated items
    items : (M,) int32; bin_dir : (sum nbins, 2); item_r : (M, 2) (as :func:`build_bins`)
    max_items : int, the largest bin (at least 1)
    """
    n = order.shape[0]
    S = slots.shape[0]
    b_lo = np.empty(S, np.int64)
    b_hi = np.empty(S, np.int64)
    cam_pmin = np.zeros(n)
    cam_scale = np.zeros(n)
    cam_items = np.zeros(n, np.int64)
    for k in prange(n):
        c = order[k]
        a0 = slot_off[c]
        a1 = slot_off[c + 1]
        pm, sc, m = _bin_ranges(
            slots[a0:a1],
            is_edge[a0:a1],
            lines[a0:a1],
            cam_e[k],
            cam_ref[k],
            cam_nbins[k],
            recs[a0:a1],
            b_lo[a0:a1],
            b_hi[a0:a1],
        )
        cam_pmin[k] = pm
        cam_scale[k] = sc
        cam_items[k] = m
    bin_off = np.zeros(n, np.int64)
    item_off = np.zeros(n + 1, np.int64)
    nb_tot = 0
    for k in range(n):
        bin_off[k] = nb_tot
        nb_tot += cam_nbins[k]
        item_off[k + 1] = item_off[k] + cam_items[k]
    counts = np.zeros(nb_tot + n, np.int64)  # per camera nbins + 1 entries
    items = np.empty(item_off[n], np.int32)
    bin_dir = np.empty((nb_tot, 2))
    item_r = np.empty((item_off[n], 2))
    for k in prange(n):
        c = order[k]
        a0 = slot_off[c]
        a1 = slot_off[c + 1]
        nb = cam_nbins[k]
        b0 = bin_off[k]
        if cam_items[k] == 0:
            for q in range(nb):
                bin_dir[b0 + q, 0] = 1.0
                bin_dir[b0 + q, 1] = 0.0
            continue
        _bin_fill(
            slots[a0:a1],
            cam_ref[k],
            nb,
            cam_pmin[k],
            cam_scale[k],
            b_lo[a0:a1],
            b_hi[a0:a1],
            a0,
            counts[b0 + k : b0 + k + nb + 1],
            items[item_off[k] : item_off[k + 1]],
            bin_dir[b0 : b0 + nb],
            item_r[item_off[k] : item_off[k + 1]],
        )
    bin_start = np.empty(nb_tot + 1, np.int64)
    max_items = 1
    for k in range(n):
        b0 = bin_off[k]
        for q in range(cam_nbins[k]):
            bin_start[b0 + q] = counts[b0 + k + q] + item_off[k]
            max_items = max(max_items, counts[b0 + k + q + 1] - counts[b0 + k + q])
    bin_start[nb_tot] = item_off[n]
    return cam_pmin, cam_scale, bin_off, bin_start, items, bin_dir, item_r, max_items
