"""The kernel cache: keyed by content, shared across clones, never stale; serial variants."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from hullsplat import jit

# One small kernel, compiled or loaded in a fresh interpreter: prints hits, misses, result.
PROBE = textwrap.dedent(
    """
    import numpy as np
    from hullsplat.hull import _kernels as K
    m = np.zeros((5, 7), np.float32); m[1:3, 2:6] = 1
    box = K.mask_bbox(m, 0.5)
    s = K.mask_bbox.stats
    print(sum(s.cache_hits.values()), sum(s.cache_misses.values()), tuple(box))
    """
)


def _probe(cache, **env):
    full = {**os.environ, jit.CACHE_ENV: str(cache), **env}
    full.pop(jit._WARNED_ENV, None)
    r = subprocess.run(
        [sys.executable, "-c", PROBE], env=full, capture_output=True, text=True, check=True
    )
    hits, misses, box = r.stdout.split(" ", 2)
    assert box.strip() == "(1, 2, 2, 5)"  # the answer is right whether compiled or loaded
    return int(hits), int(misses), r.stderr


def _index(cache: Path) -> Path:
    (index,) = cache.glob("hullsplat.hull._kernels._common/*/_common.mask_bbox-*.nbi")
    return index


def test_second_process_loads_what_the_first_compiled_under_a_content_key(tmp_path):
    assert _probe(tmp_path)[:2] == (0, 1)
    assert _probe(tmp_path)[:2] == (1, 0)
    index = _index(tmp_path)
    # the folder is named by module and source stamp, not by the clone's path: another
    # clone of the same sources finds it
    assert index.parent.name == jit.source_stamp("hullsplat.hull._kernels._common")
    assert index.parent.parent.name == "hullsplat.hull._kernels._common"
    assert str(Path(jit.__file__).parents[1]) not in str(index)


def test_entries_of_another_cpu_or_numba_version_are_ignored_and_recompiled(tmp_path):
    assert _probe(tmp_path)[:2] == (0, 1)
    # another CPU: numba keys each entry by the CPU's name and features
    assert _probe(tmp_path, NUMBA_CPU_NAME="generic")[:2] == (0, 1)
    assert _probe(tmp_path)[:2] == (1, 0)  # both CPUs' entries live side by side
    # another numba: the index starts with the version that wrote it
    index = _index(tmp_path)
    with open(index, "rb") as f:
        version = pickle.load(f)
        rest = f.read()
    with open(index, "wb") as f:
        pickle.dump("0.1.0-other", f, protocol=-1)
        f.write(rest)
    assert version != "0.1.0-other"
    assert _probe(tmp_path)[:2] == (0, 1)
    assert _probe(tmp_path)[:2] == (1, 0)


def test_a_cache_folder_that_cannot_be_written_compiles_in_memory_and_says_so_once(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    hits, misses, err = _probe(blocker / "cache")
    assert (hits, misses) == (0, 1)
    lines = [line for line in err.splitlines() if "KernelCacheWarning" in line]
    assert len(lines) == 1, err
    assert "a-file/cache" in lines[0] and "compile in memory" in lines[0]
    if os.geteuid() != 0:  # root writes anywhere
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        assert _probe(locked)[:2] == (0, 1)
    # the setting "off" compiles in memory without a word
    hits, misses, err = _probe("off")
    assert (hits, misses) == (0, 1) and "KernelCacheWarning" not in err


def test_stamp_covers_the_modules_imported_and_nothing_else(tmp_path, monkeypatch):
    pkg = tmp_path / "stamppkg"
    (pkg / "kernels").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "kernels" / "__init__.py").write_text("")
    # a kernel module in a sub-package: its siblings (relative) and the package's other
    # modules (absolute, like hullsplat.jit) both count
    (pkg / "kernels" / "kern.py").write_text(
        "from . import consts\nfrom stamppkg.more import helper\n"
    )
    (pkg / "kernels" / "consts.py").write_text("LIMIT = 1\n")
    (pkg / "more.py").write_text("def helper():\n    return 1\n")
    (pkg / "unrelated.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))

    def stamp():
        jit.source_stamp.cache_clear()
        return jit.source_stamp("stamppkg.kernels.kern", package="stamppkg")

    first = stamp()
    (pkg / "unrelated.py").write_text("X = 2\n")
    assert stamp() == first
    (pkg / "kernels" / "consts.py").write_text("LIMIT = 2\n")  # frozen into compiled code
    second = stamp()
    assert second != first
    (pkg / "more.py").write_text("def helper():\n    return 2\n")
    assert stamp() != second
    jit.source_stamp.cache_clear()


def test_one_thread_processes_compile_parallel_kernels_serially():
    code = (
        "from hullsplat.hull import _kernels as K\n"
        "d = K.blend_texture\n"
        "print(d.targetoptions.get('parallel', False), d.py_func.__qualname__)\n"
    )
    for threads, expected in (("1", "False blend_texture__serial"), ("2", "True blend_texture")):
        env = {**os.environ, "NUMBA_NUM_THREADS": threads}
        r = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
        )
        assert r.stdout.strip() == expected


def test_every_kernel_is_registered_under_its_module():
    pytest.importorskip("numba")
    from hullsplat.hull import _kernels as hk
    from hullsplat.lighting import _kernels as lk
    from hullsplat.splat import _kernels as sk

    for module in (hk, sk, lk):
        names = [n for n, v in vars(module).items() if hasattr(v, "py_func")]
        assert names
        for n in names:  # each kernel lives in one of the package's stage modules
            k = getattr(module, n)
            where = k.py_func.__module__
            assert where == module.__name__ or where.startswith(module.__name__ + ".")
            assert jit.KERNELS[f"{where}.{n}"] is k


def test_signatures_round_trip_through_text():
    import numpy as np
    from numba import typeof, types

    sig = (
        typeof(np.zeros((2, 3), np.float32)),
        types.Array(types.float64, 1, "C", readonly=True),
        types.int64,
        types.boolean,
        types.UniTuple(types.int64, 2),
    )
    assert jit.parse_signature(jit.signature_text(sig)) == sig


def test_a_kernel_may_keep_its_parallel_compilation_on_one_thread():
    code = (
        "from hullsplat.splat import _kernels as K\n"
        "d = K.symmetric_bilateral\n"
        "print(d.targetoptions.get('parallel', False), d.py_func.__qualname__)\n"
    )
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    r = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert r.stdout.strip() == "True symmetric_bilateral"  # serial=False: slower serially
