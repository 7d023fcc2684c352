"""hullsplat._copyprop: numba's copy propagation, faster, with the same results."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from numba import prange
from numba.core import ir_utils

from hullsplat import _copyprop

pytestmark = pytest.mark.skipif(
    not _copyprop.supported(), reason=f"numba {numba.__version__} keeps its own copy propagation"
)


def test_installed_in_numba_where_supported():
    assert _copyprop.install()
    assert ir_utils.copy_propagate is _copyprop.copy_propagate
    from numba.parfors import parfor

    assert parfor.copy_propagate is _copyprop.copy_propagate
    assert _copyprop.original("copy_propagate") is not _copyprop.copy_propagate
    assert not _copyprop.supported("0.59.1")


def _branchy(a, b, t):
    """A prange body with copies, branches, inner loops and an early exit per row."""
    out = np.empty_like(a)
    for i in prange(a.shape[0]):
        row = a[i]
        acc = 0.0
        x = row
        y = x
        for j in range(row.shape[0]):
            v = y[j]
            if v > t:
                w = v
                acc += w * b[j]
            elif v < -t:
                w = -v
                acc -= w
            else:
                continue
            if acc > 1e6:
                break
        z = acc
        out[i, 0] = z
        for j in range(1, row.shape[0]):
            out[i, j] = out[i, j - 1] + row[j]
    return out


def _reductions(a):
    s = 0.0
    for i in prange(a.shape[0]):
        c = a[i] * 2.0
        d = c
        s += d
    return s, a.sum(), (a * a).mean()


def test_same_copies_as_numbas_on_every_call_of_parallel_compiles(monkeypatch):
    """Each copy propagation numba runs while compiling parallel functions (its parfor
    passes and ``simplify``) is done by numba's original and by ours; every in and out set
    of every block must be the same, and the compiled functions must compute the same."""
    calls = []
    numba_cp = _copyprop.original("copy_propagate")
    numba_init = _copyprop.original("init_copy_propagate_data")

    def checked(blocks, typemap):
        # numba's own, with its own initial sets
        monkeypatch.setattr(ir_utils, "init_copy_propagate_data", numba_init)
        want = numba_cp(blocks, typemap)
        monkeypatch.setattr(
            ir_utils, "init_copy_propagate_data", _copyprop.init_copy_propagate_data
        )
        got = _copyprop.copy_propagate(blocks, typemap)
        assert got == want
        entry = min(blocks)
        assert _copyprop.init_copy_propagate_data(blocks, entry, typemap) == numba_init(
            blocks, entry, typemap
        )
        calls.append(sum(len(s) for s in want[1].values()))
        return got

    from numba.parfors import parfor

    monkeypatch.setattr(ir_utils, "copy_propagate", checked)
    monkeypatch.setattr(parfor, "copy_propagate", checked)
    rng = np.random.default_rng(0)
    a = rng.normal(size=(9, 13))
    b = rng.normal(size=13)
    for fn, args in ((_branchy, (a, b, 0.3)), (_reductions, (a[0],))):
        par = numba.njit(parallel=True, cache=False)(fn)
        ser = numba.njit(cache=False)(fn)
        np.testing.assert_array_equal(np.asarray(par(*args)[0]), np.asarray(ser(*args)[0]))
    # a real kernel's long prange body too (the depth low-pass, about 1 s to compile)
    from hullsplat.splat._kernels import lowpass  # noqa: F401  (registers its kernels)
    from hullsplat.tools.warmup import load_signatures

    from hullsplat.jit import KERNELS, parse_signature

    name = "hullsplat.splat._kernels.lowpass.symmetric_bilateral"
    (text,) = [sig for n, sig, _ in load_signatures(["fast"]) if n == name]
    numba.njit(parallel=True, fastmath=True, cache=False)(KERNELS[name].py_func).compile(
        parse_signature(text)
    )
    assert len(calls) >= 4, "the parallel compiles ran no copy propagation to compare"
    assert max(calls) > 0, "no copies found: the comparison compared nothing"
