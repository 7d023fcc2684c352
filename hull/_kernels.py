"""numba kernels of the visual hull and its texture (plain arrays in and out).

Every kernel here has a slow, obviously-correct twin in :mod:`hull._reference`; the tests
compare the two. Nothing here validates input, logs, or knows about dataclasses: the stage
functions in :mod:`hull.visual_hull` and :mod:`hull.texture` do that.

Silhouette models (``model`` argument)
--------------------------------------
0 ``pixel``
    A point (u, v) is inside when the pixel it falls in, ``mask[floor(v + .5), floor(u + .5)]``,
    is at or above the threshold: the silhouette is a union of pixel squares.
1 ``linear``
    The mask is interpolated linearly over triangles (each cell between four pixel centres is
    cut along its down-right diagonal) and a point is inside where the interpolated value is
    at or above the threshold: the boundary is a polygon through sub-pixel crossing positions.

Both models treat the pixels beyond the image as outside (value 0), so every silhouette is
bounded by closed contours inside the rectangle ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``.

Contours are sets of oriented edges with the inside on the left: for an edge a -> b and an
inside point x, ``cross(b - a, x - a) > 0`` with ``cross(p, q) = p_x q_y - p_y q_x`` in image
coordinates (x right, y down).
"""

from __future__ import annotations

import numpy as np
from numba import prange
from numba.typed import List

from hullsplat.jit import kernel

MODEL_PIXEL = 0
MODEL_LINEAR = 1

# Capacity of a ray's interval list. A ray whose list would grow past it keeps its nearest
# intervals: the first surface is what is asked for, and a farther interval matters only if
# every nearer one is carved later.
MAX_INTERVALS = 16

_INF = np.inf


# ----------------------------------------------------------------------------- contours
@kernel(error_model="numpy", inline="always")
def _f32_threshold(thr):
    """The float32 ``t`` with ``v >= t`` exactly when ``v >= thr``, for every float32 ``v``
    (so the tests on float32 masks need no conversion to float64)."""
    t = np.float32(thr)
    if t < thr:
        t = np.nextafter(t, np.float32(np.inf))
    return t


@kernel(error_model="numpy", nogil=True, inline="always")
def _grow_box(row, t, i, i0, i1, j0, j1):
    """The box (i0, i1, j0, j1) grown by row ``i``'s values ``>= t`` (the row has at least
    one; rows come in ascending order)."""
    lo = 0
    while not row[lo] >= t:  # NaN fails the test too
        lo += 1
    hi = row.shape[0] - 1
    while not row[hi] >= t:
        hi -= 1
    return min(i0, i), i, min(j0, lo), max(j1, hi)


@kernel(error_model="numpy", nogil=True)
def mask_bbox(mask, thr):
    """Inclusive bounding box (i0, i1, j0, j1) of ``mask >= thr``; i0 > i1 when empty."""
    H, W = mask.shape
    t = _f32_threshold(thr)
    i0, i1, j0, j1 = H, -1, W, -1
    for i in range(H):
        row = mask[i]
        cnt = np.int32(0)
        for j in range(W):  # a plain count: vectorised
            cnt += np.int32(row[j] >= t)
        if cnt == 0:
            continue
        i0, i1, j0, j1 = _grow_box(row, t, i, i0, i1, j0, j1)
    return i0, i1, j0, j1


@kernel(error_model="numpy", nogil=True)
def unit_mask(src, scale, thr, out):
    """A silhouette as 0..1 float32 values, its box and its bad values, in one pass.

    Parameters
    ----------
    src : (H, W) bool, integer or float array
    scale : float, multiplies every value in float32 (1 / 255 for uint8, 1 / 65535 for
        uint16, 1 otherwise): ``out = float32(src) * float32(scale)``
    thr : float, the silhouette's level
    out : (H, W) float32, written

    Returns
    -------
    i0, i1, j0, j1 : int, the inclusive box of ``out >= thr`` (i0 > i1 when empty), as
        :func:`mask_bbox` finds it
    n_bad : int, values of ``out`` that are NaN or infinite
    """
    H, W = src.shape
    t = _f32_threshold(thr)
    sc = np.float32(scale)
    inf = np.float32(np.inf)
    i0, i1, j0, j1 = H, -1, W, -1
    n_bad = 0
    for i in range(H):
        s_row = src[i]
        row = out[i]
        for j in range(W):  # no branch: vectorised
            row[j] = np.float32(s_row[j]) * sc
        cnt = np.int32(0)
        bad = np.int32(0)
        for j in range(W):
            v = row[j]
            cnt += np.int32(v >= t)
            bad += np.int32(not (abs(v) < inf))
        n_bad += bad
        if cnt == 0:
            continue
        i0, i1, j0, j1 = _grow_box(row, t, i, i0, i1, j0, j1)
    return i0, i1, j0, j1, n_bad


@kernel(error_model="numpy", nogil=True)
def inside_cells(mask, thr, bbox, out):
    """Which cells of a silhouette lie wholly inside it, for the hull's lazy point tests.

    Cell (i, j) is the square between pixel centres (i, j) and (i + 1, j + 1); it is inside
    where all four of its corners are above ``thr`` (strictly): the linear model's contour
    then comes nowhere near the cell, whichever way its diagonal is cut.

    Parameters
    ----------
    mask : (H, W) float32, 0..1
    thr : float
    bbox : (4,) int64, the box (i0, i1, j0, j1) of ``mask >= thr`` (:func:`unit_mask`)
    out : (H, W) uint8, written: 1 for an inside cell, 0 elsewhere (the last row and
        column, which start no cell, are 0)
    """
    out[:] = 0
    i0, i1, j0, j1 = bbox[0], bbox[1], bbox[2], bbox[3]
    # v > thr exactly when v > t for every float32 v: t the largest float32 <= thr
    t = np.float32(thr)
    if np.float64(t) > thr:
        t = np.nextafter(t, np.float32(-np.inf))
    for i in range(i0, i1):  # a cell's four corners lie in the box
        a = mask[i]
        b = mask[i + 1]
        o = out[i]
        for j in range(j0, j1):
            o[j] = np.uint8(min(min(a[j], a[j + 1]), min(b[j], b[j + 1])) > t)


@kernel(error_model="numpy", nogil=True)
def unit_mask_bool(src, out):
    """:func:`unit_mask` of a bool silhouette whose width is a multiple of 8 (its level in
    (0, 1]): the same values and box, without a pass per pixel.

    The rows are read as uint64 words (eight pixels each): a row holds the object where
    its words OR to non-zero, and the columns that do are those of the bytes set in the
    OR of every row's words. Only the box is converted; the rest of ``out`` is 0 (a bool
    mask has no other value there).

    Parameters
    ----------
    src : (H, W) uint8 or bool, C-contiguous, 0 or 1 (a bool array's bytes), W % 8 == 0
    out : (H, W) float32, written

    Returns
    -------
    i0, i1, j0, j1 : int, the inclusive box of ``src != 0`` (i0 > i1 when empty)
    """
    H, W = src.shape
    nw = W // 8
    words = src.reshape(-1).view(np.uint64)
    cols = np.zeros(nw, np.uint64)
    i0, i1 = H, -1
    for i in range(H):
        acc = np.uint64(0)
        for k in range(nw):  # no branch: vectorised
            wd = words[i * nw + k]
            cols[k] |= wd
            acc |= wd
        if acc != 0:
            i0 = min(i0, i)
            i1 = i
    out[:] = 0.0
    if i1 < 0:
        return H, -1, W, -1
    # the first and last set bytes of the columns' OR (bytes in memory order)
    any_col = cols.view(np.uint8)
    j0 = 0
    while any_col[j0] == 0:
        j0 += 1
    j1 = W - 1
    while any_col[j1] == 0:
        j1 -= 1
    for i in range(i0, i1 + 1):
        s_row = src[i]
        o_row = out[i]
        for j in range(j0, j1 + 1):
            o_row[j] = np.float32(s_row[j])
    return i0, i1, j0, j1


@kernel(error_model="numpy", inline="always")
def _val(mask, i, j):
    H, W = mask.shape
    if i < 0 or j < 0 or i >= H or j >= W:
        return 0.0
    return np.float64(mask[i, j])


@kernel(error_model="numpy", nogil=True)
def contour_pixel(mask, thr):
    """Oriented boundary edges of the pixel-square silhouette.

    Returns
    -------
    verts : (V, 2) float64, image coordinates (x, y) of the pixel corners used
    edges : (E, 2) int32, vertex indices (a, b) of each oriented edge
    bbox : (4,) int64, (i0, i1, j0, j1) inclusive box of the pixels at or above ``thr``
    """
    i0, i1, j0, j1 = mask_bbox(mask, thr)
    return contour_pixel_in(mask, thr, np.array([i0, i1, j0, j1], np.int64))


@kernel(error_model="numpy", nogil=True)
def contour_pixel_in(mask, thr, bbox):
    """:func:`contour_pixel` given the box ``bbox`` (4,) int64 of ``mask >= thr``."""
    i0, i1, j0, j1 = bbox[0], bbox[1], bbox[2], bbox[3]
    if i0 > i1:
        return np.zeros((0, 2)), np.zeros((0, 2), np.int32), bbox
    # corner (i + .5, j + .5) for i in [i0 - 1, i1], j in [j0 - 1, j1]
    ch = i1 - i0 + 2
    cw = j1 - j0 + 2
    cid = np.full((ch, cw), -1, np.int32)
    cap = 4 * (ch + cw) + 16
    verts = np.empty((cap, 2))
    edges = np.empty((cap, 2), np.int32)
    nv = 0
    ne = 0
    for i in range(i0 - 1, i1 + 1):
        for j in range(j0 - 1, j1 + 1):
            a = _val(mask, i, j) >= thr
            right = _val(mask, i, j + 1) >= thr
            down = _val(mask, i + 1, j) >= thr
            for kind in range(2):
                if kind == 0:
                    if a == right:
                        continue
                    # vertical edge at x = j + .5 between corners (i - 1, j) and (i, j)
                    ca_i, ca_j, cb_i, cb_j = i - 1, j, i, j
                    if not a:  # inside on the +x side: run upward
                        ca_i, cb_i = cb_i, ca_i
                else:
                    if a == down:
                        continue
                    # horizontal edge at y = i + .5 between corners (i, j - 1) and (i, j)
                    ca_i, ca_j, cb_i, cb_j = i, j, i, j - 1
                    if not a:  # inside on the +y side: run rightward
                        ca_j, cb_j = cb_j, ca_j
                ids = np.empty(2, np.int32)
                for q in range(2):
                    ci = ca_i if q == 0 else cb_i
                    cj = ca_j if q == 0 else cb_j
                    k = cid[ci - i0 + 1, cj - j0 + 1]
                    if k < 0:
                        if nv == verts.shape[0]:
                            verts = _grow2(verts)
                        k = nv
                        verts[nv, 0] = cj + 0.5
                        verts[nv, 1] = ci + 0.5
                        nv += 1
                        cid[ci - i0 + 1, cj - j0 + 1] = k
                    ids[q] = k
                if ne == edges.shape[0]:
                    edges = _grow2i(edges)
                edges[ne, 0] = ids[0]
                edges[ne, 1] = ids[1]
                ne += 1
    return verts[:nv].copy(), edges[:ne].copy(), bbox


@kernel(error_model="numpy")
def _grow2(a):
    b = np.empty((2 * a.shape[0], a.shape[1]), a.dtype)
    b[: a.shape[0]] = a
    return b


@kernel(error_model="numpy")
def _grow2i(a):
    b = np.empty((2 * a.shape[0], a.shape[1]), a.dtype)
    b[: a.shape[0]] = a
    return b


@kernel(error_model="numpy", nogil=True, inline="always")
def _row_classes(mask, t, ii, j0, out):
    """out[b] = 1 where pixel (ii, j0 - 1 + b) is at or above the float32 threshold ``t``
    (0 beyond the image)."""
    H, W = mask.shape
    n = out.shape[0]
    for b in range(n):
        out[b] = 0
    if ii < 0 or ii >= H:
        return
    row = mask[ii]
    b_lo = max(0, 1 - j0)
    b_hi = min(n, W - j0 + 1)
    for b in range(b_lo, b_hi):  # no branch: vectorised
        out[b] = row[j0 - 1 + b] >= t


def _marching_table() -> np.ndarray:
    """(16, 2, 2, 2) int64: per cell case and triangle, the two crossed grid edges in winding
    order, each as (grid edge code, 1 if the triangle is inside at the edge's start).

    Cell corners (di, dj): case bit 0 (0, 0), bit 1 (0, 1), bit 2 (1, 0), bit 3 (1, 1).
    Grid edge codes: 0 top, 1 bottom (horizontal), 2 left, 3 right (vertical), 4 the
    diagonal (0, 0)-(1, 1). Triangle 0 is (0, 0), (0, 1), (1, 1) (edges top, right,
    diagonal), triangle 1 is (0, 0), (1, 1), (1, 0) (edges diagonal, bottom, left), both in
    positive winding order. Code -1: the triangle is not crossed.
    """
    bit = {(0, 0): 0, (0, 1): 1, (1, 0): 2, (1, 1): 3}
    tris = (((0, 0), (0, 1), (1, 1)), ((0, 0), (1, 1), (1, 0)))
    codes = ((0, 3, 4), (4, 1, 2))
    table = np.full((16, 2, 2, 2), -1, np.int64)
    for case in range(16):
        for t in range(2):
            ins = [bool(case >> bit[c] & 1) for c in tris[t]]
            n = 0
            for c in range(3):
                if ins[c] != ins[(c + 1) % 3]:
                    table[case, t, n] = (codes[t][c], int(ins[c]))
                    n += 1
    return table


_MARCHING = _marching_table()


@kernel(error_model="numpy", nogil=True)
def contour_linear(mask, thr):
    """Oriented isoline edges of the linearly interpolated silhouette (marching triangles).

    Each cell between pixel centres (i, j), (i, j+1), (i+1, j), (i+1, j+1) is cut along the
    diagonal (i, j)-(i+1, j+1). Vertices lie on the grid edges (horizontal, vertical,
    diagonal) where the interpolated value crosses ``thr``; the grid edges of one row of
    cells are numbered in rolling buffers, so a vertex shared by two cells is made once.

    Returns
    -------
    verts : (V, 2) float64, image coordinates (x, y)
    edges : (E, 2) int32, vertex indices of each oriented edge (inside on the left)
    bbox : (4,) int64, (i0, i1, j0, j1) inclusive box of the pixels at or above ``thr``
        (i0 > i1 when there is none)
    """
    i0, i1, j0, j1 = mask_bbox(mask, thr)
    return contour_linear_in(mask, thr, np.array([i0, i1, j0, j1], np.int64))


@kernel(error_model="numpy", nogil=True)
def contour_linear_in(mask, thr, bbox):
    """:func:`contour_linear` given the box ``bbox`` (4,) int64 of ``mask >= thr``."""
    i0, i1, j0, j1 = bbox[0], bbox[1], bbox[2], bbox[3]
    if i0 > i1:
        return np.zeros((0, 2)), np.zeros((0, 2), np.int32), bbox
    # a contour's length is about its box's perimeter; in the rare case it is longer, again
    # with room for more (the arrays are never grown inside the loop: that costs a third)
    cap = 8 * (i1 - i0 + j1 - j0 + 3) + 16
    while True:
        verts = np.empty((cap, 2))
        edges = np.empty((cap, 2), np.int32)
        nv, ne = _marching_rows(mask, thr, i0, i1, j0, j1, verts, edges)
        if nv >= 0:
            return verts[:nv].copy(), edges[:ne].copy(), bbox
        cap *= 4


@kernel(error_model="numpy", nogil=True)
def _marching_rows(mask, thr, i0, i1, j0, j1, verts, edges):
    """The marching triangles of :func:`contour_linear` over the box (i0, i1, j0, j1),
    into ``verts`` and ``edges``: returns their counts, or (-1, -1) when they do not fit."""
    table = _MARCHING
    t32 = _f32_threshold(thr)
    cap_v = verts.shape[0]
    cap_e = edges.shape[0]
    # grid nodes: rows i0 - 1 .. i1 + 1, columns j0 - 1 .. j1 + 1 (b = column - j0 + 1);
    # the rows of pixel classes and of horizontal grid edges alternate between two buffers
    gw = j1 - j0 + 3
    nv = 0
    ne = 0
    classes = np.empty((2, gw), np.uint8)
    h_ids = np.full((2, gw), -1, np.int64)  # horizontal grid edges of the cells' top, bottom
    v_row = np.empty(gw, np.int64)  # vertical grid edges of this row of cells
    nw = (gw + 6) // 8  # the crossed flags of the gw - 1 cells, read 8 at a time
    crossed = np.zeros(8 * nw, np.uint8)
    words = crossed.view(np.uint64)
    _row_classes(mask, t32, i0 - 1, j0, classes[0])
    cur = 0
    for ia in range(i0 - 1, i1 + 1):
        top = classes[cur]
        bot = classes[1 - cur]
        h_top = h_ids[cur]
        h_bot = h_ids[1 - cur]
        _row_classes(mask, t32, ia + 1, j0, bot)
        for b in range(gw):
            h_bot[b] = -1
            v_row[b] = -1
        for b in range(gw - 1):  # no branch: vectorised
            crossed[b] = (top[b] ^ top[b + 1]) | (top[b] ^ bot[b]) | (bot[b] ^ bot[b + 1])
        b = 0
        while b < gw - 1:
            if b & 7 == 0 and words[b >> 3] == 0:
                b += 8
                continue
            if crossed[b] == 0:
                b += 1
                continue
            case = top[b] | (top[b + 1] << 1) | (bot[b] << 2) | (bot[b + 1] << 3)
            d_id = -1
            jb = j0 - 1 + b
            for t in range(2):
                if table[case, t, 0, 0] < 0:
                    continue
                p_exit = -1
                p_entry = -1
                for n in range(2):
                    code = table[case, t, n, 0]
                    if code == 0:
                        k = h_top[b]
                    elif code == 1:
                        k = h_bot[b]
                    elif code == 2:
                        k = v_row[b]
                    elif code == 3:
                        k = v_row[b + 1]
                    else:
                        k = d_id
                    if k < 0:
                        # along the grid edge's canonical direction: from node (gi, gj) to
                        # (gi, gj + 1), (gi + 1, gj) or (gi + 1, gj + 1)
                        gi = ia + (1 if code == 1 else 0)
                        gj = jb + (1 if code == 3 else 0)
                        fa = _val(mask, gi, gj)
                        ddi = 0.0 if code <= 1 else 1.0
                        ddj = 0.0 if (code == 2 or code == 3) else 1.0
                        fb = _val(mask, gi + int(ddi), gj + int(ddj))
                        tt = (thr - fa) / (fb - fa)
                        if nv == cap_v:
                            return -1, -1
                        k = nv
                        verts[nv, 0] = gj + tt * ddj
                        verts[nv, 1] = gi + tt * ddi
                        nv += 1
                        if code == 0:
                            h_top[b] = k
                        elif code == 1:
                            h_bot[b] = k
                        elif code == 2:
                            v_row[b] = k
                        elif code == 3:
                            v_row[b + 1] = k
                        else:
                            d_id = k
                    if table[case, t, n, 1] == 1:
                        p_exit = k
                    else:
                        p_entry = k
                if ne == cap_e:
                    return -1, -1
                edges[ne, 0] = p_exit
                edges[ne, 1] = p_entry
                ne += 1
            b += 1
        cur = 1 - cur
    return nv, ne


# ------------------------------------------------------------------------- contour loops
@kernel(error_model="numpy", nogil=True)
def chain_loops(verts, edges):
    """Order a contour's oriented edges into closed loops.

    Parameters
    ----------
    verts : (V, 2) float64
    edges : (E, 2) int32, every vertex with as many incoming as outgoing edges

    Returns
    -------
    slots : (S, 2) float64
        Vertex positions in loop order; each loop lists its first vertex again at its end.
    is_edge : (S,) bool
        True where slot j starts an edge (from slot j to slot j + 1); False at each loop's
        closing slot.
    """
    nv = verts.shape[0]
    ne = edges.shape[0]
    out_cnt = np.zeros(nv + 1, np.int64)
    for k in range(ne):
        out_cnt[edges[k, 0] + 1] += 1
    for v in range(nv):
        out_cnt[v + 1] += out_cnt[v]
    out_list = np.empty(ne, np.int64)
    fill = out_cnt[:nv].copy()
    for k in range(ne):
        a = edges[k, 0]
        out_list[fill[a]] = k
        fill[a] += 1
    used = np.zeros(ne, np.bool_)
    nxt = out_cnt[:nv].copy()  # next unused outgoing edge of each vertex
    # one slot per edge and one closing slot per loop, a loop having at least one edge:
    # never more than 2 ne slots (the arrays are not grown inside the loop, which is slow)
    slots = np.empty((2 * ne + 2, 2))
    is_edge = np.zeros(2 * ne + 2, np.bool_)
    ns = 0
    for k0 in range(ne):
        if used[k0]:
            continue
        k = k0
        while True:
            used[k] = True
            a = edges[k, 0]
            slots[ns, 0] = verts[a, 0]
            slots[ns, 1] = verts[a, 1]
            is_edge[ns] = True
            ns += 1
            b = edges[k, 1]
            k = -1
            while nxt[b] < out_cnt[b + 1]:
                cand = out_list[nxt[b]]
                nxt[b] += 1
                if not used[cand]:
                    k = cand
                    break
            if k < 0:
                # closed (b is the loop's start) or, for a malformed contour, open: either way
                # the loop ends at b
                slots[ns, 0] = verts[b, 0]
                slots[ns, 1] = verts[b, 1]
                is_edge[ns] = False
                ns += 1
                break
    return slots[:ns].copy(), is_edge[:ns].copy()


@kernel(error_model="numpy", nogil=True)
def merge_collinear(slots, is_edge):
    """Loops of :func:`chain_loops` without the vertices that sit inside a straight run.

    A vertex goes where its two edges are collinear and point the same way (their cross
    product exactly 0, their dot product positive): the outline is the same point set,
    with fewer edges. A binary silhouette's contour runs straight for many pixels (rows,
    columns and diagonals), so most of its vertices go. A loop may start at another of its
    vertices than before; a loop with no vertex left to keep is kept as it was.

    Parameters
    ----------
    slots : (S, 2) float64 and is_edge : (S,) bool, as :func:`chain_loops` returns them

    Returns
    -------
    slots : (S', 2) float64 and is_edge : (S',) bool, in the same form, S' <= S
    """
    ns = slots.shape[0]
    out = np.empty((ns, 2))
    out_edge = np.zeros(ns, np.bool_)
    keep = np.empty(ns, np.bool_)
    no = 0
    a = 0
    while a < ns:
        b = a  # the loop is slots a .. b, slot b closing it (a copy of slot a)
        while b < ns and is_edge[b]:
            b += 1
        m = b - a  # vertices (and edges) of the loop
        if b == ns:  # an open end (never from chain_loops): as it is
            for k in range(a, ns):
                out[no, 0] = slots[k, 0]
                out[no, 1] = slots[k, 1]
                out_edge[no] = is_edge[k]
                no += 1
            break
        first = -1
        for k in range(m):
            kp = a + (k - 1 if k > 0 else m - 1)
            kk = a + k
            kn = a + k + 1  # slot b when k = m - 1: the loop's first vertex again
            ux = slots[kk, 0] - slots[kp, 0]
            uy = slots[kk, 1] - slots[kp, 1]
            vx = slots[kn, 0] - slots[kk, 0]
            vy = slots[kn, 1] - slots[kk, 1]
            keep[k] = not (ux * vy - uy * vx == 0.0 and ux * vx + uy * vy > 0.0)
            if keep[k] and first < 0:
                first = k
        if first < 0 or m < 3:
            first = 0
            for k in range(m):
                keep[k] = True
        for r in range(m):
            k = (first + r) % m
            if keep[k]:
                out[no, 0] = slots[a + k, 0]
                out[no, 1] = slots[a + k, 1]
                out_edge[no] = True
                no += 1
        out[no, 0] = slots[a + first, 0]
        out[no, 1] = slots[a + first, 1]
        out_edge[no] = False
        no += 1
        a = b + 1
    return out[:no].copy(), out_edge[:no].copy()


@kernel(error_model="numpy", nogil=True)
def contour_loops(mask, thr, subpixel, bbox, merge=True):
    """A silhouette's contour as closed loops, ready for the epipolar bins.

    :func:`contour_linear` (or :func:`contour_pixel`), :func:`chain_loops`,
    :func:`merge_collinear` (unless ``merge`` is False), then per edge its homogeneous line
    and the contour's extents, in one call that holds no GIL.

    Parameters
    ----------
    mask : (H, W) float32, 0..1
    thr : float, the silhouette's level
    subpixel : bool, the interpolated isoline (True) or the pixel squares' outline
    bbox : (4,) int64, the box (i0, i1, j0, j1) of ``mask >= thr`` (:func:`unit_mask`)
    merge : bool, join the edges of straight runs (the same outline, fewer edges)

    Returns
    -------
    slots : (S, 2) float64, loop vertices (x, y) relative to the image centre
        ((W - 1) / 2, (H - 1) / 2); each loop repeats its first vertex at its end
    is_edge : (S,) bool, True where slot j starts an edge (slot j to j + 1)
    lines : (S, 3) float64, each edge's line ``[slot_j, 1] x [slot_j+1, 1]`` (zero at loop ends)
    bbox : (4,) int64, (i0, i1, j0, j1) inclusive box of the pixels at or above ``thr``
    extents : (4, 2) float64, [min, max] of x, y, x + y and x - y over the slots, in
        uncentred image coordinates (+inf, -inf when the contour is empty)
    """
    if subpixel:
        verts, edges, bbox = contour_linear_in(mask, thr, bbox)
    else:
        verts, edges, bbox = contour_pixel_in(mask, thr, bbox)
    slots, is_edge = chain_loops(verts, edges)
    if merge:
        slots, is_edge = merge_collinear(slots, is_edge)
    H, W = mask.shape
    cx = (W - 1) / 2.0
    cy = (H - 1) / 2.0
    ns = slots.shape[0]
    extents = np.empty((4, 2))
    for r in range(4):
        extents[r, 0] = _INF
        extents[r, 1] = -_INF
    for k in range(ns):
        x = slots[k, 0]
        y = slots[k, 1]
        for r in range(4):
            p = x if r == 0 else (y if r == 1 else (x + y if r == 2 else x - y))
            extents[r, 0] = min(extents[r, 0], p)
            extents[r, 1] = max(extents[r, 1], p)
        slots[k, 0] = x - cx
        slots[k, 1] = y - cy
    lines = np.zeros((ns, 3))
    for k in range(ns):
        if is_edge[k]:
            x0 = slots[k, 0]
            y0 = slots[k, 1]
            x1 = slots[k + 1, 0]
            y1 = slots[k + 1, 1]
            lines[k, 0] = y0 - y1
            lines[k, 1] = x1 - x0
            lines[k, 2] = x0 * y1 - y0 * x1
    return slots, is_edge, lines, bbox, extents


@kernel(parallel=True, error_model="numpy")
def prepare_masks(src, is_bool, scale, thr, subpixel, merge, out, cells):
    """Every camera's silhouette made ready for the hull, the cameras in parallel.

    Per camera ``c``: :func:`unit_mask` (:func:`unit_mask_bool` for a bool mask whose width
    is a multiple of 8) into ``out[c]``, :func:`inside_cells` into ``cells[c]`` (with
    ``subpixel``) and :func:`contour_loops`.

    Parameters
    ----------
    src : typed List of (H_c, W_c) C-contiguous arrays, one dtype (bool, integer or float)
    is_bool : bool, the dtype is bool
    scale : float, as :func:`unit_mask`'s (ignored for bool masks)
    thr : float; subpixel, merge : bool, as :func:`contour_loops`'s
    out : typed List of (H_c, W_c) float32 (or one (C, H, W) array), written; cells : the
        same in uint8, written with ``subpixel``

    Returns
    -------
    contours : typed List of :func:`contour_loops`' results, one per camera
    n_bad : (C,) int64, each mask's NaN or infinite values (its contour is then empty)
    """
    n = len(src)
    n_bad = np.zeros(n, np.int64)
    contours = List()
    for _ in range(n):  # a slot per camera, replaced below: the list is never resized
        contours.append(
            (
                np.zeros((0, 2)),
                np.zeros(0, np.bool_),
                np.zeros((0, 3)),
                np.zeros(4, np.int64),
                np.zeros((4, 2)),
            )
        )
    for pc in prange(n):
        c = np.int64(pc)
        m = src[c]
        o = out[c]
        if is_bool and m.shape[1] % 8 == 0:
            i0, i1, j0, j1 = unit_mask_bool(m, o)  # its bytes, eight at a time
        else:
            i0, i1, j0, j1, bad = unit_mask(m, scale, thr, o)
            n_bad[c] = bad
        if n_bad[c] > 0:
            i0, i1, j0, j1 = o.shape[0], -1, o.shape[1], -1  # no contour: the caller raises
        box = np.array([i0, i1, j0, j1], np.int64)
        if subpixel:
            inside_cells(o, thr, box, cells[c])
        # each iteration replaces its own item: the list's storage is not shared otherwise
        contours[c] = contour_loops(o, thr, subpixel, box, merge)
    return contours, n_bad


# ------------------------------------------------------------------ epipolar binning
@kernel(error_model="numpy", inline="always")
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


# ------------------------------------------------------------------------ interval lists
@kernel(error_model="numpy", inline="always")
def _intersect(alo, ahi, na, blo, bhi, nb, olo, ohi):
    """Intersection of two sorted, disjoint interval lists; returns the count written."""
    i = 0
    j = 0
    n = 0
    while i < na and j < nb:
        lo = alo[i] if alo[i] > blo[j] else blo[j]
        hi = ahi[i] if ahi[i] < bhi[j] else bhi[j]
        if lo < hi:
            if n < olo.shape[0]:
                olo[n] = lo
                ohi[n] = hi
                n += 1
        if ahi[i] < bhi[j]:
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


# ---------------------------------------------------------------------------- the hull
# (fused multiply-adds: 3-4 % of the view's time, the same float32 depths on the benchmarks)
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
    for ii in prange(H):
        y = row_order[ii]
        fy = np.float64(y)
        Llo = np.empty((W, MI))
        Lhi = np.empty((W, MI))
        nLs = np.zeros(W, np.int64)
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
        for x in range(W):
            depth_out[y, x] = np.nan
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
                        a, b = _in_image(mx, my, mw, cam_e[k], cam_rect[k])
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
                    nK = 0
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
                    nL = _intersect(Llo[x], Lhi[x], nL, Klo, Khi, nK, Tlo, Thi)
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
                        a, b = _in_image(mx, my, mw, cam_e[k], cam_rect[k])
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
def _in_image(mx, my, mw, e, rect):
    """The ray's depth range [a, b] in front of a camera and inside its image rectangle."""
    ex, ey, ew = e[0], e[1], e[2]
    a = -_INF
    b = _INF
    for c in range(5):
        if c == 0:
            al = ew
            be = mw
        elif c == 1:
            al = ex - rect[0] * ew
            be = mx - rect[0] * mw
        elif c == 2:
            al = rect[1] * ew - ex
            be = rect[1] * mw - mx
        elif c == 3:
            al = ey - rect[2] * ew
            be = my - rect[2] * mw
        else:
            al = rect[3] * ew - ey
            be = rect[3] * mw - my
        if be > 0.0:
            a = max(a, -al / be)
        elif be < 0.0:
            b = min(b, -al / be)
        elif al < 0.0 or (c == 0 and al <= 0.0):
            a = _INF
            b = -_INF
    return a, b


# --------------------------------------------------------------- bounding polyhedron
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
            order = np.argsort(ang[:ncap])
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


# ---------------------------------------------------------------------------- texture
@kernel(error_model="numpy", inline="always")
def _bilinear_rgb(img, off, h, w, u, v, out):
    """Bilinear sample of image rows ``img[off : off + h * w]`` (clamped at the border)."""
    uu = min(max(u, 0.0), w - 1.0)
    vv = min(max(v, 0.0), h - 1.0)
    j0 = min(int(uu), w - 2) if w > 1 else 0
    i0 = min(int(vv), h - 2) if h > 1 else 0
    fx = uu - j0
    fy = vv - i0
    j1 = j0 + 1 if w > 1 else 0
    i1 = i0 + 1 if h > 1 else 0
    for c in range(3):
        a = img[off + i0 * w + j0, c] * (1 - fx) + img[off + i0 * w + j1, c] * fx
        b = img[off + i1 * w + j0, c] * (1 - fx) + img[off + i1 * w + j1, c] * fx
        out[c] = a * (1 - fy) + b * fy


@kernel(error_model="numpy", inline="always")
def _ray_penalty(cam_c, i, X0, X1, X2, rx, ry, rz, rn):
    """1 - cos of the angle between camera i's ray to X and the virtual ray (rx, ry, rz) of
    length rn: the unstructured-lumigraph penalty, clamped at 0."""
    cx = X0 - cam_c[i, 0]
    cy = X1 - cam_c[i, 1]
    cz = X2 - cam_c[i, 2]
    cn = np.sqrt(cx * cx + cy * cy + cz * cz)
    return max(1.0 - (cx * rx + cy * ry + cz * rz) / (cn * rn), 0.0)


@kernel(error_model="numpy", inline="always")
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


# ------------------------------------------------------------------ voxel grid (mesh, baseline)
@kernel(parallel=True, error_model="numpy")
def carve_grid(
    lo, step, shape, cam_p, masks, mask_off, mask_hw, carve_outside, thr, min_views, soft, out
):
    """Voxel carving: the hull's occupancy (or a smooth field) at grid points.

    Parameters
    ----------
    lo : (3,) float64, world position of grid point (0, 0, 0); step : (3,) float64 spacing
    shape : (3,) int64, grid points along x, y, z
    cam_p : (N, 3, 4) float64 projections; masks : (sum H_i W_i,) float32 0..1 values
    mask_off : (N,) int64; mask_hw : (N, 2) int64
    carve_outside : (N,) bool, True where outside camera i's image carves
    thr : float; min_views : int
    soft : bool
        False: ``out`` is 1 where every camera that sees the point has it inside its
        silhouette (nearest pixel) and at least ``min_views`` do, else 0. True: ``out`` is the
        smallest over those cameras of (bilinear mask value - thr), -0.5 where the point is
        carved for being outside an image or seen by too few: its zero level is the hull's
        surface, with the silhouettes' sub-pixel boundary.
    out : (nx, ny, nz) float32, written
    """
    nx, ny, nz = shape[0], shape[1], shape[2]
    N = cam_p.shape[0]
    for ix in prange(nx):
        X0 = lo[0] + ix * step[0]
        for iy in range(ny):
            X1 = lo[1] + iy * step[1]
            for iz in range(nz):
                X2 = lo[2] + iz * step[2]
                val = 0.5
                cnt = 0
                carved = False
                for i in range(N):
                    P = cam_p[i]
                    hz = P[2, 0] * X0 + P[2, 1] * X1 + P[2, 2] * X2 + P[2, 3]
                    h = mask_hw[i, 0]
                    w = mask_hw[i, 1]
                    inimg = False
                    u = 0.0
                    v = 0.0
                    if hz > 0.0:
                        u = (P[0, 0] * X0 + P[0, 1] * X1 + P[0, 2] * X2 + P[0, 3]) / hz
                        v = (P[1, 0] * X0 + P[1, 1] * X1 + P[1, 2] * X2 + P[1, 3]) / hz
                        inimg = u >= -0.5 and v >= -0.5 and u <= w - 0.5 and v <= h - 0.5
                    if not inimg:
                        if carve_outside[i]:
                            carved = True
                            break
                        continue
                    off = mask_off[i]
                    if soft:
                        uu = min(max(u, 0.0), w - 1.0)
                        vv = min(max(v, 0.0), h - 1.0)
                        j0 = min(int(uu), w - 2) if w > 1 else 0
                        i0 = min(int(vv), h - 2) if h > 1 else 0
                        fx = uu - j0
                        fy = vv - i0
                        j1 = j0 + 1 if w > 1 else 0
                        i1 = i0 + 1 if h > 1 else 0
                        a = masks[off + i0 * w + j0] * (1 - fx) + masks[off + i0 * w + j1] * fx
                        b = masks[off + i1 * w + j0] * (1 - fx) + masks[off + i1 * w + j1] * fx
                        m = a * (1 - fy) + b * fy - thr
                        if m < val:
                            val = m
                        if m >= 0.0:
                            cnt += 1
                    else:
                        jj = min(max(int(np.floor(u + 0.5)), 0), w - 1)
                        ii = min(max(int(np.floor(v + 0.5)), 0), h - 1)
                        if masks[off + ii * w + jj] < thr:
                            carved = True
                            break
                        cnt += 1
                if soft:
                    if carved or cnt < min_views:
                        val = min(val, -0.5)
                    out[ix, iy, iz] = val
                else:
                    out[ix, iy, iz] = 0.0 if (carved or cnt < min_views) else 1.0


@kernel(parallel=True, error_model="numpy")
def march_grid(H, W, origin, dmat, lo, step, occ, depth_out):
    """First occupied voxel along each pixel ray (3-D DDA through the grid's cells).

    Parameters
    ----------
    origin, dmat : the virtual camera's rays ``origin + s * dmat @ (x, y, 1)``
    lo, step : (3,) float64, the cells: cell (i, j, k) spans lo + [i, i + 1) * step
    occ : (nx, ny, nz) float32, occupied where > 0
    depth_out : (H, W) float32, written: depth along the camera's z of the entry into the
        first occupied cell, NaN where none
    """
    nx, ny, nz = occ.shape
    hi0 = lo[0] + nx * step[0]
    hi1 = lo[1] + ny * step[1]
    hi2 = lo[2] + nz * step[2]
    for y in prange(H):
        for x in range(W):
            depth_out[y, x] = np.nan
            d0 = dmat[0, 0] * x + dmat[0, 1] * y + dmat[0, 2]
            d1 = dmat[1, 0] * x + dmat[1, 1] * y + dmat[1, 2]
            d2 = dmat[2, 0] * x + dmat[2, 1] * y + dmat[2, 2]
            t0 = 0.0
            t1 = np.inf
            for ax in range(3):
                o = origin[ax]
                d = d0 if ax == 0 else (d1 if ax == 1 else d2)
                a = lo[ax]
                b = hi0 if ax == 0 else (hi1 if ax == 1 else hi2)
                if d == 0.0:
                    if o < a or o > b:
                        t1 = -1.0
                else:
                    ta = (a - o) / d
                    tb = (b - o) / d
                    if ta > tb:
                        ta, tb = tb, ta
                    t0 = max(t0, ta)
                    t1 = min(t1, tb)
            if not t0 < t1:
                continue
            # cell of the entry point and the DDA increments
            t = t0
            p0 = origin[0] + t * d0
            p1 = origin[1] + t * d1
            p2 = origin[2] + t * d2
            i = min(max(int((p0 - lo[0]) / step[0]), 0), nx - 1)
            j = min(max(int((p1 - lo[1]) / step[1]), 0), ny - 1)
            k = min(max(int((p2 - lo[2]) / step[2]), 0), nz - 1)
            si = 1 if d0 > 0 else -1
            sj = 1 if d1 > 0 else -1
            sk = 1 if d2 > 0 else -1
            tdx = abs(step[0] / d0) if d0 != 0 else np.inf
            tdy = abs(step[1] / d1) if d1 != 0 else np.inf
            tdz = abs(step[2] / d2) if d2 != 0 else np.inf
            nbx = lo[0] + (i + (1 if si > 0 else 0)) * step[0]
            nby = lo[1] + (j + (1 if sj > 0 else 0)) * step[1]
            nbz = lo[2] + (k + (1 if sk > 0 else 0)) * step[2]
            tmx = (nbx - origin[0]) / d0 if d0 != 0 else np.inf
            tmy = (nby - origin[1]) / d1 if d1 != 0 else np.inf
            tmz = (nbz - origin[2]) / d2 if d2 != 0 else np.inf
            while True:
                if occ[i, j, k] > 0.0:
                    depth_out[y, x] = t
                    break
                if tmx <= tmy and tmx <= tmz:
                    t = tmx
                    tmx += tdx
                    i += si
                    if i < 0 or i >= nx:
                        break
                elif tmy <= tmz:
                    t = tmy
                    tmy += tdy
                    j += sj
                    if j < 0 or j >= ny:
                        break
                else:
                    t = tmz
                    tmz += tdz
                    k += sk
                    if k < 0 or k >= nz:
                        break
                if t > t1:
                    break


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
    o1 = np.argsort(pts[:, 1], kind="mergesort")
    o2 = np.argsort(pts[o1, 0], kind="mergesort")
    order = o1[o2]  # by x, then y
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


# --------------------------------------------------------------- photo-consistent outline
@kernel(error_model="numpy", inline="always")
def _project(P, i, X0, X1, X2):
    """(u, v, z): the image of world point X in camera ``P[i]`` (3, 4) and its depth there
    (u, v are meaningless where z <= 0)."""
    z = P[i, 2, 0] * X0 + P[i, 2, 1] * X1 + P[i, 2, 2] * X2 + P[i, 2, 3]
    u = (P[i, 0, 0] * X0 + P[i, 0, 1] * X1 + P[i, 0, 2] * X2 + P[i, 0, 3]) / z
    v = (P[i, 1, 0] * X0 + P[i, 1, 1] * X1 + P[i, 1, 2] * X2 + P[i, 1, 3]) / z
    return u, v, z


@kernel(error_model="numpy", inline="always")
def _inside_near(masks, off, h, w, u, v, thr):
    """Whether a silhouette pixel at or above ``thr`` lies within one pixel of (u, v)."""
    j = int(np.floor(u + 0.5))
    i = int(np.floor(v + 0.5))
    for a in range(max(i - 1, 0), min(i + 2, h)):
        for b in range(max(j - 1, 0), min(j + 2, w)):
            if masks[off + a * w + b] >= thr:
                return True
    return False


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
    masks,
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
    masks : (sum H_i W_i,) float32 silhouettes (0..1), with the images' offsets and sizes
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
                n_vis = 0
                for i in range(N):
                    u, v, hz = _project(cam_p, i, X0, X1, X2)
                    if not hz > 0.0:
                        continue
                    hi_ = img_hw[i, 0]
                    wi = img_hw[i, 1]
                    if u < -0.5 or v < -0.5 or u > wi - 0.5 or v > hi_ - 0.5:
                        continue
                    if not _inside_near(masks, img_off[i], hi_, wi, u, v, mask_thr):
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


# ------------------------------------------------------------------------- sRGB encoding
SRGB_TABLE_STEPS = 65536  # buckets of [0, 1] in the sRGB encoding tables


@kernel(nogil=True, error_model="numpy")
def srgb8_encode(x, start_code, thresholds, out):
    """Linear values -> 8-bit sRGB codes, exactly as the formula rounds them.

    Parameters
    ----------
    x : (n,) float32, linear values (any; clipped to [0, 1], NaN gives 0)
    start_code : (SRGB_TABLE_STEPS,) uint8, the code of ``k / SRGB_TABLE_STEPS``
    thresholds : (257,) float32, ``thresholds[c]`` the smallest value whose code is c
        (c = 1..255), with ``-inf`` and ``+inf`` at both ends
    out : (n,) uint8, written

    A value's bucket gives the code at the bucket's start; the thresholds inside the bucket
    (at most one: the encoding's slope is at most 12.92) move it up.
    """
    steps = np.float32(SRGB_TABLE_STEPS)
    for i in range(x.shape[0]):
        v = x[i]
        if not v > np.float32(0.0):  # NaN too
            out[i] = 0
        elif v >= np.float32(1.0):
            out[i] = 255
        else:
            c = np.int64(start_code[np.int64(v * steps)])
            while v >= thresholds[c + 1]:
                c += 1
            out[i] = c


@kernel(nogil=True, error_model="numpy")
def srgb_display(x, table, out):
    """Linear values -> sRGB-encoded values in [0, 1] by a linearly interpolated table.

    Parameters
    ----------
    x : (n,) float32, linear values (clipped to [0, 1]; NaN stays NaN)
    table : (SRGB_TABLE_STEPS + 1,) float64, the power piece ``1.055 x^(1/2.4) - 0.055``
        at ``k / SRGB_TABLE_STEPS`` (the linear piece ``12.92 x`` is computed)
    out : (n,) float64, written
    """
    steps = np.float64(SRGB_TABLE_STEPS)
    for i in range(x.shape[0]):
        v = np.float64(x[i])
        if v != v:
            out[i] = v
            continue
        v = min(max(v, 0.0), 1.0)
        if v <= 0.0031308:
            out[i] = 12.92 * v
            continue
        t = v * steps
        k = min(np.int64(t), SRGB_TABLE_STEPS - 1)
        f = t - k
        out[i] = table[k] + f * (table[k + 1] - table[k])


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
