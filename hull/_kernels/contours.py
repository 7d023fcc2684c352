"""Contour tracing: a silhouette's boundary as oriented edges, then as closed loops.

:func:`contour_pixel` (pixel model, the edges between pixel squares) and
:func:`contour_linear` (linear model, marching squares over the triangulated cells, table
:data:`_MARCHING`) give edge lists; :func:`chain_loops` chains them into closed loops,
:func:`merge_collinear` joins straight runs, and :func:`contour_loops` does all three for one
mask (inside a bounding box).
"""

from __future__ import annotations

import numpy as np

from hullsplat.jit import kernel

from ._common import _INF, _f32_threshold, mask_bbox


@kernel(error_model="numpy")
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
    # element by element: a slice assignment compiles numba's shape-mismatch message (2 s)
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            b[i, j] = a[i, j]
    return b


@kernel(error_model="numpy")
def _grow2i(a):
    b = np.empty((2 * a.shape[0], a.shape[1]), a.dtype)
    # element by element: a slice assignment compiles numba's shape-mismatch message (2 s)
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            b[i, j] = a[i, j]
    return b


@kernel(error_model="numpy", nogil=True)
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
