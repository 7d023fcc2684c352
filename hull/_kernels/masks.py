"""Silhouette preparation: masks of any dtype made into the hull's 0..1 float32 masks.

:func:`unit_mask` / :func:`unit_mask_bool` convert a mask and find its box,
:func:`inside_cells` marks the cells wholly inside a silhouette (the lazy point tests of
:func:`.ibvh.ibvh_depth`), and :func:`prepare_masks` does all of it, contours included
(:mod:`.contours`), for every camera in parallel.
"""

from __future__ import annotations

import numpy as np
from numba import prange
from numba.typed import List

from hullsplat.jit import kernel

from ._common import _f32_threshold, _grow_box
from .contours import contour_loops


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
    i0, i1, j0, j1 = H, np.int64(-1), W, np.int64(-1)  # typed: one compile of _grow_box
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
