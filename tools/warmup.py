"""Warm-up of the frame workers: a mode's kernels compiled once, shared out over the workers.

Each of the frame pool's workers calls the same kernels. Left to themselves they would
compile every one of them at once, each its own copy, on the same cores (a fresh clone's
demo: about 50 s of compiling, twice over). Instead each worker compiles a share of the
kernels a frame of the mode calls into the kernel cache (:mod:`hullsplat.jit`), waits for
the others, and loads theirs from the cache: the compiling is done once, on all cores.

The frame pool's workers take the kernels from one queue, longest first
(:class:`TakeTurns`): the times recorded are each kernel's own, but a kernel compiles the
kernels it calls that are not compiled yet, so fixed shares came out seconds apart.
Processes that share no memory (the test processes, meeting through files) split the
kernels into fixed shares instead (:func:`shares`).

Which kernels a frame's worker calls, with which argument types, is recorded in
``kernel_signatures.json`` beside this module, per mode, with each one's compile time on
one thread (to order the queue and balance the shares). ``python -m hullsplat.tools.warmup record`` rewrites
it; ``tests/tools/test_warmup.py`` fails, naming the kernel, when a frame calls a kernel or a
signature the file does not hold. A kernel the file misses still works: it compiles on its
first call, in every worker.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

SIGNATURES = Path(__file__).with_name("kernel_signatures.json")

#: (kernel name, signature text, compile seconds)
Entry = tuple[str, str, float]


def load_signatures(modes: Iterable[str], path: Path = SIGNATURES) -> list[Entry]:
    """The recorded kernels of a frame worker in ``modes``, each once.

    Parameters
    ----------
    modes : iterable of str
        Mode names (``fast``, ``quality``).
    path : Path
        The signatures file.

    Returns
    -------
    list of (str, str, float)
        ``(kernel, signature, seconds)``; empty where the file is missing or unreadable
        (the workers then compile as they go).
    """
    try:
        recorded = json.loads(Path(path).read_text())["modes"]
    except (OSError, ValueError, KeyError, TypeError):
        return []
    seen: dict[tuple[str, str], float] = {}
    for mode in modes:
        for name, sig, seconds in recorded.get(mode, []):
            seen.setdefault((name, sig), float(seconds))
    return [(name, sig, s) for (name, sig), s in seen.items()]


def _longest_first(entries: list[Entry]) -> list[Entry]:
    """``entries`` by compile time, longest first (then by name: the same order everywhere)."""
    return sorted(entries, key=lambda e: (-e[2], e[0], e[1]))


def shares(entries: list[Entry], n: int) -> list[list[tuple[str, str]]]:
    """Split kernels over ``n`` workers, longest compile first to the least loaded.

    Returns
    -------
    list of n lists of (str, str)
        ``(kernel, signature)`` per worker.
    """
    load = [0.0] * n
    out: list[list[tuple[str, str]]] = [[] for _ in range(n)]
    for name, sig, seconds in _longest_first(entries):
        k = min(range(n), key=load.__getitem__)
        out[k].append((name, sig))
        load[k] += seconds
    return out


class TakeTurns:
    """Kernels handed out one at a time, longest compile first, to whichever worker asks
    next (a counter the workers share): each is compiled once, and no worker idles while
    another still has a list to work through.

    Iterating gives this process's next ``(kernel, signature)`` until none is left, so a
    :class:`TakeTurns` passed to several processes at their start is every worker's share.

    Parameters
    ----------
    entries : list of (str, str, float)
        ``(kernel, signature, seconds)`` (:func:`load_signatures`).
    ctx : multiprocessing context
        That of the worker processes (the counter is made in it).
    """

    def __init__(self, entries: list[Entry], ctx):
        self.entries = [e[:2] for e in _longest_first(entries)]
        self._next = ctx.Value("l", 0)

    def __iter__(self) -> Iterator[tuple[str, str]]:
        while True:
            with self._next.get_lock():
                i = self._next.value
                self._next.value = i + 1
            if i >= len(self.entries):
                return
            yield self.entries[i]


def warm_worker(share, everything, barrier, timeout_s: float = 600.0) -> None:
    """A worker's warm-up: compile ``share``, wait for the others, load ``everything``.

    Parameters
    ----------
    share : list of (str, str), or TakeTurns
        This worker's kernels (``(kernel, signature)``), or the queue all workers take
        theirs from.
    everything : list of (str, str)
        All workers' kernels.
    barrier : multiprocessing Barrier
        Shared by the workers. A worker that fails breaks it: the others go on, compiling
        what is missing as they need it.
    """
    from hullsplat.jit import compile_signatures

    try:
        compile_signatures(share)
    except BaseException:
        barrier.abort()
        raise
    try:
        barrier.wait(timeout_s)
    except Exception:  # BrokenBarrierError: a worker failed or is late; no more waiting
        pass
    compile_signatures(everything)


@contextmanager
def kernel_compiles() -> Iterator[list[Entry]]:
    """Record the kernels this process compiles or loads, as they happen: ``(kernel,
    signature text, seconds)``, the seconds its own (without the kernels it calls).

    Kernels called from other kernels are recorded too (once cached, a caller holds their
    code and a Python call of theirs is a compile of its own); those numba inlines
    (``inline="always"``) are not: they are never called on their own.
    """
    from numba.core.dispatcher import Dispatcher

    from hullsplat.jit import KERNELS, signature_text

    names = {
        id(d): name for name, d in KERNELS.items() if d.targetoptions.get("inline") != "always"
    }
    original = Dispatcher.compile
    children = [0.0]  # seconds of the compiles nested in the one running
    calls: list[Entry] = []

    def compile(self, sig):
        outer, children[0] = children[0], 0.0
        t0 = time.perf_counter()
        try:
            return original(self, sig)
        finally:
            spent = time.perf_counter() - t0
            own = spent - children[0]
            children[0] = outer + spent
            if id(self) in names:
                args = sig.args if hasattr(sig, "args") else tuple(sig)
                calls.append((names[id(self)], signature_text(args), own))

    Dispatcher.compile = compile
    try:
        yield calls
    finally:
        Dispatcher.compile = original


def frame_worker_calls(dataset_root, mode: str, probe: str | None = None) -> list[Entry]:
    """The kernels a frame worker calls to relight frame 0 of a data set in ``mode``
    (in this process: what its lights take is left out, the caller samples them).

    ``probe``: the light (:func:`tools.pipeline.open_probe`: an HDR file, ...) where the
    data set has no mirror ball of its own (an imported capture); the view is the data
    set's, or the one ``run`` chooses (:func:`tools.viewpoint.default_view`).

    Returns
    -------
    list of (str, str, float)
        ``(kernel, signature, seconds)``, in the order first called.
    """
    from hullsplat.datasets_synth.evaluate import reference_relit
    from hullsplat.hull.dataset import Dataset
    from hullsplat.tools.modes import preset
    from hullsplat.tools.pipeline import Pipeline, ProbeSource, dataset_frames, open_probe
    from hullsplat.tools.viewpoint import default_view

    ds = Dataset(dataset_root)
    source = ProbeSource.from_dataset(ds) if ds.probe is not None else open_probe(probe)
    frame = next(iter(dataset_frames(ds, source, [0])))
    view = ds.virtual_camera or default_view(ds)[0]
    cfg = preset(mode)
    pipe = Pipeline(view, source.camera, cfg)
    lights = pipe.sample_lights(cfg, frame.probe, 0)
    with kernel_compiles() as calls:
        pipe.process(frame, cfg, lights=lights)
        try:  # the worker's reference image, where the run compares with the ground truth
            reference_relit(ds, 0, cfg.material)
        except (ValueError, OSError):  # a data set without ground truth
            pass
    first: dict[tuple[str, str], float] = {}
    for name, sig, seconds in calls:
        first[(name, sig)] = first.get((name, sig), 0.0) + seconds
    return [(name, sig, round(s, 3)) for (name, sig), s in first.items()]


def fresh_process_calls(
    dataset_root, mode: str, cache: str | None = None, probe: str | None = None
) -> list[Entry]:
    """:func:`frame_worker_calls` in a fresh interpreter on one thread, as a frame worker.

    Parameters
    ----------
    dataset_root : path
    mode : str
    cache : str, optional
        ``HULLSPLAT_KERNEL_CACHE`` for it (``"off"``: compile everything, in memory, and
        time it); default: this process's.
    probe : str, optional
        The light, for a data set without its own (:func:`frame_worker_calls`).

    Raises
    ------
    RuntimeError
        The interpreter failed (its error's last lines), or numba could not cache a kernel
        it compiled (its warning names it): the workers could not share it, each would
        compile it on every start.
    """
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    if cache is not None:
        env["HULLSPLAT_KERNEL_CACHE"] = cache
    code = (
        "import json, sys\n"
        "from hullsplat.tools.warmup import frame_worker_calls\n"
        "probe = sys.argv[3] or None\n"
        "json.dump(frame_worker_calls(sys.argv[1], sys.argv[2], probe), sys.stdout)\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code, str(dataset_root), mode, str(probe or "")],
        env=env,
        capture_output=True,
        text=True,
    )
    if r.returncode:
        raise RuntimeError(f"recording {mode} on {dataset_root} failed:\n{r.stderr[-2000:]}")
    uncached = [line for line in r.stderr.splitlines() if "Cannot cache compiled function" in line]
    if uncached:
        raise RuntimeError(f"{mode} on {dataset_root}: " + "; ".join(sorted(set(uncached))))
    return [tuple(e) for e in json.loads(r.stdout)]


def _record(args) -> int:
    modes = {}
    for mode in args.modes:
        seen: dict[tuple[str, str], float] = {}
        for dataset in args.dataset:
            print(f"recording {mode} on {dataset} (compiles every kernel: a minute or so)")
            try:
                calls = fresh_process_calls(dataset, mode, cache="off", probe=args.probe)
            except RuntimeError as e:
                print(e, file=sys.stderr)
                return 1
            for name, sig, seconds in calls:
                seen[(name, sig)] = max(seen.get((name, sig), 0.0), seconds)
        modes[mode] = [[name, sig, s] for (name, sig), s in seen.items()]
        total = sum(seen.values())
        print(f"  {len(seen)} kernels, {total:.1f} s of compiling on one thread")
    body = {
        "about": "kernels a frame worker calls per mode, with their compile seconds on one "
        "thread; written by `python -m hullsplat.tools.warmup record`",
        "modes": modes,
    }
    args.out.write_text(json.dumps(body, indent=1) + "\n")
    print(f"written {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hullsplat.tools.warmup")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("record", help="record the kernels a frame worker calls, per mode")
    r.add_argument(
        "--dataset",
        type=Path,
        nargs="+",
        required=True,
        help="data sets (e.g. the demo's and tiny's): the kernels any of them calls",
    )
    r.add_argument(
        "--probe",
        help="the light where a data set has no mirror ball of its own (an imported capture): "
        "an HDR file",
    )
    r.add_argument("--modes", nargs="+", default=["fast", "quality"])
    r.add_argument("--out", type=Path, default=SIGNATURES)
    r.set_defaults(func=_record)
    args = p.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
