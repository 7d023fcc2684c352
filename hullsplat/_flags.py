"""Faster comparisons of numba's compiler flags (the same results).

numba looks every overloaded call it types up in a cache keyed by, among others, the
compiler's ``Flags`` (``typing.templates._get_impl``). ``TargetConfig.__hash__`` hashes the
sorted option names, the same for every ``Flags``, and ``__eq__`` builds two dicts of every
option's value through its property, about 50 of them, for each key compared. Typing a
frame worker's kernels makes some 150 000 such comparisons: 4 of its 54 s of compiling.

Here the hash is computed once per class (the same value: it depends only on the names),
and two flags are equal when their set values are, each option left unset read as its
default; :func:`values` reads the values without the properties. :func:`install` puts them
in ``numba.core.targetconfig.TargetConfig`` for the numba versions they were checked
against (:data:`CHECKED`); elsewhere it does nothing. ``tests/jit/test_flags.py`` compares
them with numba's own on flags set in many ways.
"""

from __future__ import annotations

import numba
from numba.core import targetconfig

#: numba minor versions whose ``TargetConfig.__eq__``, ``__hash__`` and ``values`` these
#: replace (their code read and the results compared); another numba keeps its own.
CHECKED = ("0.68",)

_ORIGINAL: dict[str, object] = {}
_HASHES: dict[type, int] = {}


def values(self) -> dict:
    """numba's ``TargetConfig.values``: every option's value, the default where unset."""
    given = self._values
    return {name: given.get(name, option.default) for name, option in self.options.items()}


def equal(self, other):
    """numba's ``TargetConfig.__eq__``: the same values for every option."""
    if not isinstance(other, targetconfig.TargetConfig):
        return NotImplemented
    if type(self) is not type(other):
        return values(self) == values(other)
    mine, theirs = self._values, other._values
    if mine == theirs:
        return True
    options = self.options
    for name in mine.keys() | theirs.keys():  # the others are the default in both
        default = options[name].default
        if not mine.get(name, default) == theirs.get(name, default):
            return False
    return True


def hashed(self) -> int:
    """numba's ``TargetConfig.__hash__``: the hash of the sorted option names."""
    cls = type(self)
    value = _HASHES.get(cls)
    if value is None:
        value = _HASHES[cls] = hash(tuple(sorted(self.options)))
    return value


def supported(version: str = numba.__version__) -> bool:
    """Whether this numba's ``TargetConfig`` is one :data:`CHECKED` covers."""
    return ".".join(version.split(".")[:2]) in CHECKED


def install() -> bool:
    """Use :func:`values`, :func:`equal` and :func:`hashed` in numba (once; a supported numba
    only).

    Returns
    -------
    bool
        Whether numba now uses them.
    """
    if not supported():
        return False
    if not _ORIGINAL:
        cls = targetconfig.TargetConfig
        _ORIGINAL.update(values=cls.values, __eq__=cls.__eq__, __hash__=cls.__hash__)
        cls.values = values
        cls.__eq__ = equal
        cls.__hash__ = hashed
    return True


def original(name: str):
    """numba's own ``TargetConfig`` method ``name`` (``values``, ``__eq__`` or ``__hash__``),
    installed or not."""
    return _ORIGINAL.get(name) or getattr(targetconfig.TargetConfig, name)
