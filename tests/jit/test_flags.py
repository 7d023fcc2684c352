"""hullsplat._flags: numba's compiler-flag comparisons, faster, with the same results."""

from __future__ import annotations

import itertools

import numba
import numpy as np
import pytest
from numba.core import targetconfig
from numba.core.compiler import Flags

from hullsplat import _flags

pytestmark = pytest.mark.skipif(
    not _flags.supported(), reason=f"numba {numba.__version__} keeps its own TargetConfig"
)


class _Other(targetconfig.TargetConfig):
    """Another TargetConfig with one option of Flags' name (equal values, other options)."""

    nrt = targetconfig.Option(type=bool, default=False, doc="")


def _variants() -> list:
    """Flags unset, set to their defaults, set otherwise, in either order, and copies."""
    settings = [
        {},
        {"nrt": True},
        {"nrt": False},  # the default, set
        {"nrt": True, "boundscheck": True},
        {"boundscheck": True, "nrt": True},  # the same, set in the other order
        {"error_model": "numpy"},
        {"error_model": "python"},  # the default, set
        {"error_model": "numpy", "fastmath": True},
        {"fastmath": False},
        {"noalias": True, "nrt": True, "error_model": "numpy"},
    ]
    out = []
    for values in settings:
        flags = Flags()
        for name, value in values.items():
            setattr(flags, name, value)
        out.append(flags)
        out.append(flags.copy())
    other = _Other()
    out.append(other)
    other_set = _Other()
    other_set.nrt = True
    out.append(other_set)
    return out


def test_installed_in_numba_where_supported():
    import hullsplat.jit  # noqa: F401  (installs it)

    cls = targetconfig.TargetConfig
    assert cls.__eq__ is _flags.equal and cls.__hash__ is _flags.hashed
    assert _flags.original("__eq__") is not _flags.equal
    assert not _flags.supported("0.59.1")


def test_the_same_equality_hash_and_values_as_numbas():
    numba_eq = _flags.original("__eq__")
    numba_hash = _flags.original("__hash__")
    numba_values = _flags.original("values")
    flags = _variants()
    n_equal = 0
    for a, b in itertools.product(flags, flags):
        assert _flags.equal(a, b) == numba_eq(a, b), (a, b)
        n_equal += bool(numba_eq(a, b))
    # the pairs the variants make equal: each with itself and its copy, and the flags whose
    # set values are defaults with the unset ones (more than the diagonal alone)
    assert n_equal > 2 * len(flags)
    for a in flags:
        assert _flags.hashed(a) == numba_hash(a)
        assert _flags.values(a) == numba_values(a)
    assert _flags.equal(flags[0], 3) is NotImplemented


def test_typing_caches_still_tell_flags_apart():
    # a kernel typed under two error models gets two implementations of the same overload
    def div(a, b):
        return a // b

    python_model = numba.njit(error_model="python")(div)
    numpy_model = numba.njit(error_model="numpy")(div)
    with pytest.raises(ZeroDivisionError):
        python_model(np.int64(1), np.int64(0))
    assert numpy_model(np.int64(1), np.int64(0)) == 0
