"""A faster copy propagation for numba's parallel compilation (the same results).

numba's ``ir_utils.copy_propagate`` solves its data-flow equations to a fixed point and
compares each round with the last through ``copy.deepcopy`` of every block's set of
copies, and ``init_copy_propagate_data`` rebuilds a block's assigned names once per copy
of the whole function. On ``ibvh_depth`` (a long ``prange`` body: hundreds of blocks and
thousands of copies) that was 2 of its 7 s of compiling. The copies are ``(str, str)``
pairs, immutable, so a set copy is as good as a deep copy; :func:`copy_propagate` and
:func:`init_copy_propagate_data` here compute the same sets with those two costs gone.

:func:`install` puts them in place of numba's (in ``numba.core.ir_utils`` and the
``numba.parfors.parfor`` module that imported the name), for the numba versions whose
originals they were checked against (:data:`CHECKED`); elsewhere it does nothing.
``tests/jit/test_copyprop.py`` compiles parallel kernels with numba's and these side by
side and compares every result.
"""

from __future__ import annotations

import numba
from numba.core import ir_utils
from numba.core.analysis import compute_cfg_from_blocks

#: numba minor versions whose ``copy_propagate`` and ``init_copy_propagate_data`` these
#: replace (their code read and the results compared); another numba keeps its own.
CHECKED = ("0.68",)

_ORIGINAL = {}


def init_copy_propagate_data(blocks, entry, typemap):
    """numba's ``init_copy_propagate_data``: the copies each block generates and kills, and
    the initial in and out sets (label -> set of ``(lhs, rhs)`` names)."""
    gen_copies, extra_kill = ir_utils.get_block_copies(blocks, typemap)
    all_copies = set()
    for copies in gen_copies.values():
        all_copies |= copies
    kill_copies = {}
    for label, gen_set in gen_copies.items():
        extra = extra_kill[label]
        assigned = {lhs for lhs, _ in gen_set}
        kill = set()
        for c in all_copies:
            lhs, rhs = c
            # killed: either name may be changed in the block, or one is assigned here
            # by a copy other than this one
            if lhs in extra or rhs in extra:
                kill.add(c)
            elif c not in gen_set and (lhs in assigned or rhs in assigned):
                kill.add(c)
        kill_copies[label] = kill
    in_copies = {label: all_copies.copy() for label in blocks}
    in_copies[entry] = set()
    out_copies = {
        label: gen_copies[label] | (in_copies[label] - kill_copies[label]) for label in blocks
    }
    out_copies[entry] = gen_copies[entry]
    return gen_copies, all_copies, kill_copies, in_copies, out_copies


def copy_propagate(blocks, typemap):
    """numba's ``copy_propagate``: the copies live at the entry and exit of every block,
    ``in_b = intersect(out_p for p in preds(b))`` and ``out_b = gen_b | (in_b - kill_b)``
    iterated to their fixed point.

    Returns
    -------
    (dict, dict)
        ``in_copies`` and ``out_copies``, label -> set of ``(lhs, rhs)``.
    """
    cfg = compute_cfg_from_blocks(blocks)
    entry = cfg.entry_point()
    gen, _, kill, in_copies, out_copies = init_copy_propagate_data(blocks, entry, typemap)
    preds = {label: [p for p, _ in cfg.predecessors(label)] for label in blocks if label != entry}
    old_point = None
    new_point = {label: set(s) for label, s in out_copies.items()}
    while old_point != new_point:
        for label in blocks:
            if label == entry:
                continue
            p = preds[label]
            cur = out_copies[p[0]].copy()
            for q in p:
                cur &= out_copies[q]
            in_copies[label] = cur
            out_copies[label] = gen[label] | (cur - kill[label])
        old_point = new_point
        new_point = {label: set(s) for label, s in out_copies.items()}
    return in_copies, out_copies


def supported(version: str = numba.__version__) -> bool:
    """Whether this numba's copy propagation is one :data:`CHECKED` replaces."""
    return ".".join(version.split(".")[:2]) in CHECKED


def install() -> bool:
    """Use :func:`copy_propagate` in numba's compiler (once; a supported numba only).

    Returns
    -------
    bool
        Whether numba now uses it.
    """
    if not supported():
        return False
    if not _ORIGINAL:
        from numba.parfors import parfor

        _ORIGINAL["copy_propagate"] = ir_utils.copy_propagate
        _ORIGINAL["init_copy_propagate_data"] = ir_utils.init_copy_propagate_data
        ir_utils.copy_propagate = copy_propagate
        ir_utils.init_copy_propagate_data = init_copy_propagate_data
        parfor.copy_propagate = copy_propagate
    return True


def original(name: str):
    """numba's own function ``name`` (``copy_propagate`` or ``init_copy_propagate_data``),
    installed or not."""
    return _ORIGINAL.get(name) or getattr(ir_utils, name)
