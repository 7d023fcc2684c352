"""hullsplat's numba kernels: one decorator, a cache that outlives the clone, and warm-up.

Every kernel of ``hull``, ``splat`` and ``lighting`` is declared with :func:`kernel` (numba's
``njit`` with hullsplat's defaults) rather than ``njit`` itself, for three things:

- **A cache in the user's cache folder**, keyed by content: the compiled code of a module
  lives under ``<cache>/<module>/<stamp>/``, the stamp a hash of the module's source and of
  every hullsplat module it imports (their constants are frozen into the compiled code).
  A second clone, CI's clean checkout and ``make test`` after ``make demo`` reuse it; a
  changed kernel, a numba of another version (numba's index records it) or another CPU
  (numba keys each entry by the CPU's name and features) compiles afresh and never loads
  a stale entry. The folder: ``$HULLSPLAT_KERNEL_CACHE``, else ``$NUMBA_CACHE_DIR/hullsplat``,
  else ``$XDG_CACHE_HOME/hullsplat/kernels`` (``~/.cache/hullsplat/kernels``);
  ``HULLSPLAT_KERNEL_CACHE=off`` compiles in memory. A folder that cannot be written
  compiles in memory too, with one warning.
- **Serial variants where a process has one numba thread** (``NUMBA_NUM_THREADS=1``, as
  the frame pool's workers on a small machine): a ``parallel=True`` kernel is then
  compiled without numba's parallel passes, which take about half of its compile time and
  buy nothing on one thread; ``prange`` runs as ``range``, the results are the same bit
  for bit (no kernel reduces across threads). The variant is cached under its own name.
- **Faster compiling**: numba's copy propagation (a third of a parallel kernel's compile
  time) and its comparisons of compiler flags (7 % of all) are replaced by ones with the
  same results (:mod:`hullsplat._copyprop`, :mod:`hullsplat._flags`).
- **A registry** (:data:`KERNELS`) of every kernel by name, from which
  :func:`compile_signatures` compiles a list of ``(kernel, signature)`` without running
  anything: the frame pool's workers take a mode's kernels from one queue and compile
  them into the cache before any frame (:mod:`hullsplat.tools.warmup`).
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib.util
import os
import sys
import tempfile
import types
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path

import numba
from numba.core import caching, config

from . import _copyprop, _flags

_copyprop.install()  # numba's parallel passes, faster (the same results)
_flags.install()  # numba's typing caches compare compiler flags faster (the same results)

CACHE_ENV = "HULLSPLAT_KERNEL_CACHE"
_WARNED_ENV = "HULLSPLAT_KERNEL_CACHE_WARNED"  # set once warned: spawned children stay quiet
PACKAGE = "hullsplat"

#: Every kernel declared with :func:`kernel`, by ``module.name`` (the name it is called by).
KERNELS: dict[str, numba.core.registry.CPUDispatcher] = {}


class KernelCacheWarning(UserWarning):
    """The kernel cache folder cannot be used: kernels compile in memory."""


def serial_process() -> bool:
    """Whether this process runs numba kernels on one thread (``NUMBA_NUM_THREADS=1``)."""
    return int(config.NUMBA_NUM_THREADS) == 1


def cache_root() -> Path | None:
    """The kernel cache folder this process uses, or None where it compiles in memory.

    Returns
    -------
    Path or None
        The folder from ``$HULLSPLAT_KERNEL_CACHE`` / ``$NUMBA_CACHE_DIR`` / the user's cache
        folder (see the module's notes), created; None when the setting is ``off`` or the
        folder cannot be created or written (one :class:`KernelCacheWarning` then).
    """
    return _cache_root()


@functools.cache
def _cache_root() -> Path | None:
    given = os.environ.get(CACHE_ENV, "").strip()
    if given.lower() in ("off", "0", "none", "false"):
        return None
    if given:
        root = Path(given).expanduser()
    elif os.environ.get("NUMBA_CACHE_DIR"):
        root = Path(os.environ["NUMBA_CACHE_DIR"]).expanduser() / PACKAGE
    else:
        base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
        root = Path(base).expanduser() / PACKAGE / "kernels"
    try:
        root.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=root).close()
    except OSError as e:
        if not os.environ.get(_WARNED_ENV):
            os.environ[_WARNED_ENV] = "1"
            reason = e.strerror or type(e).__name__
            warnings.warn(
                f"kernel cache {root}: cannot be written ({reason}); kernels compile in memory "
                f"this run (set {CACHE_ENV} to a writable folder to keep them)",
                KernelCacheWarning,
                stacklevel=3,
            )
        return None
    return root


def _module_file(name: str) -> Path | None:
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    origin = spec.origin if spec else None
    return Path(origin) if origin and origin.endswith(".py") else None


def _imports(name: str, path: Path, package: str) -> set[str]:
    """The modules of ``package`` a module's source imports (absolute or relative)."""
    tree = ast.parse(path.read_bytes(), str(path))
    parent = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = parent.rsplit(".", node.level - 1)[0] if node.level > 1 else parent
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module or ""
            found.add(mod)
            found.update(f"{mod}.{a.name}" for a in node.names)  # from pkg import module
    return {m for m in found if m == package or m.startswith(package + ".")}


@functools.cache
def source_stamp(module: str, package: str = PACKAGE) -> str:
    """Hash of a module's source and of every module of ``package`` it imports, transitively.

    Parameters
    ----------
    module : str
        A module's name, e.g. ``"hullsplat.hull._kernels"``.
    package : str
        The top-level package whose imports count (the others are installed libraries,
        whose versions numba's index and the environment cover).

    Returns
    -------
    str
        32 hex digits; equal in every clone holding the same sources.
    """
    seen: dict[str, Path] = {}
    todo = [module]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        path = _module_file(name)
        if path is None:
            continue
        seen[name] = path
        todo.extend(_imports(name, path, package) - seen.keys())
    digest = hashlib.sha256()
    for name in sorted(seen):
        digest.update(name.encode() + b"\0" + seen[name].read_bytes() + b"\0")
    return digest.hexdigest()[:32]


class _ContentLocator(caching._SourceFileBackedLocatorMixin, caching._CacheLocator):
    """numba cache locator for hullsplat's kernels: a folder named by the module and its
    :func:`source_stamp`, not by the clone's path."""

    def __init__(self, py_func, py_file):
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        self._stamp = source_stamp(py_func.__module__)
        self._cache_path = str(_cache_root() / py_func.__module__ / self._stamp)

    def get_cache_path(self):
        return self._cache_path

    def get_source_stamp(self):
        return self._stamp

    @classmethod
    def from_function(cls, py_func, py_file):
        if not py_func.__module__.startswith(PACKAGE + ".") or _cache_root() is None:
            return None
        return super().from_function(py_func, py_file)


# numba tries its locators in this order (``CacheImpl``; ``_CacheImpl`` before numba 0.63)
_LOCATORS = (getattr(caching, "CacheImpl", None) or caching._CacheImpl)._locator_classes
if _ContentLocator not in _LOCATORS:
    _LOCATORS.insert(0, _ContentLocator)


def _renamed(fn: Callable, suffix: str) -> Callable:
    """A copy of ``fn`` under another qualified name (its own cache entries)."""
    copy = types.FunctionType(
        fn.__code__, fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__
    )
    copy.__kwdefaults__ = fn.__kwdefaults__
    copy.__qualname__ = f"{fn.__qualname__}{suffix}"
    copy.__module__ = fn.__module__
    copy.__doc__ = fn.__doc__
    return copy


def kernel(fn: Callable | None = None, **options):
    """``numba.njit`` for hullsplat's kernels: cached by content, serial on one thread.

    Parameters
    ----------
    fn : function, optional
        The kernel (``@kernel``); or leave it out and give options (``@kernel(parallel=True)``).
    **options
        numba's ``njit`` options. ``cache`` defaults to True (the folder of
        :func:`cache_root`; in memory where there is none); ``parallel=True`` compiles
        serially in a one-thread process (:func:`serial_process`), unless ``serial=False``:
        a kernel whose serial compilation runs slower than numba's parallel one on one
        thread (seen where a prange loop calls inlined helpers with array arguments:
        ``symmetric_bilateral`` 5.8 ms against 1.2).

    Returns
    -------
    numba dispatcher
        Registered in :data:`KERNELS` under ``module.name``.
    """
    if fn is None:
        return lambda f: kernel(f, **options)
    options.setdefault("cache", True)
    if options["cache"] and _cache_root() is None:
        options["cache"] = False
    serial = options.pop("serial", True)
    if options.get("parallel") and serial and serial_process():
        options["parallel"] = False
        fn = _renamed(fn, "__serial")
    dispatcher = numba.njit(**options)(fn)
    KERNELS[f"{fn.__module__}.{fn.__name__}"] = dispatcher
    return dispatcher


def signature_text(sig: tuple) -> str:
    """A compiled signature as text :func:`parse_signature` reads back (numba's reprs)."""
    return ", ".join(repr(t) for t in sig)


def parse_signature(text: str) -> tuple:
    """The argument types of :func:`signature_text`'s text."""
    namespace = dict(vars(numba.types))
    namespace["bool"] = numba.types.boolean
    value = eval(f"({text},)", {"__builtins__": {}}, namespace)  # numba's own type reprs
    return tuple(value)


def compile_signatures(entries: Iterable[tuple[str, str]]) -> tuple[int, int]:
    """Compile (or load from the cache) kernels for given signatures, running nothing.

    Parameters
    ----------
    entries : iterable of (str, str)
        ``(kernel name in KERNELS, signature_text)``; kernels of modules not imported yet
        are imported first; a name or signature that no longer exists is skipped (the
        kernel then compiles when first called).

    Returns
    -------
    (int, int)
        Signatures compiled or loaded, and skipped.
    """
    done = skipped = 0
    for name, text in entries:
        dispatcher = KERNELS.get(name)
        if dispatcher is None:
            module = name.rpartition(".")[0]
            if module in sys.modules or _module_file(module) is None:
                skipped += 1
                continue
            importlib.import_module(module)
            dispatcher = KERNELS.get(name)
            if dispatcher is None:
                skipped += 1
                continue
        try:
            sig = parse_signature(text)
            if sig not in dispatcher.overloads:
                dispatcher.compile(sig)
            done += 1
        except Exception:  # a stale signature: the kernel compiles on its first call instead
            skipped += 1
    return done, skipped
