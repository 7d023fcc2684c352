"""Relight the frames of a data set on several processes, one frame per process at a time.

A frame's work is a chain of short kernels (hull, texture, splats, shading), each split
over the cores; on a small machine the threads of such short kernels often end up sharing
one core. Handing whole frames to separate processes, each running its kernels on one
thread, keeps every core busy instead: throughput grows with the number of workers, and
each frame takes about as long as it does on one thread (its latency).

What carries state from one frame to the next stays in the calling process, in frame
order: the mode schedule and the lights (the ball tracker and the temporal sampler). The
workers read the capture frames from the data set themselves (or keep the ones they were
given to preload), so only frame numbers, modes and lights travel to them. The relit images come back
through shared memory (:class:`_ImageSlots`); the depth / normal / texture maps, camera 0's
capture and the reference images, where asked for, through the results queue.

Results equal :meth:`tools.pipeline.Pipeline.process` on the same frames, in order.
A frame whose input is bad (a corrupt image, a frame past the end) raises ``ValueError``
here, naming the frame and the worker's message (which names the file).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
from collections import deque
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from multiprocessing import shared_memory
from pathlib import Path

import numpy as np

from .modes import ModeSchedule, PipelineConfig, preset
from .pipeline import STAGES, Pipeline, ProbeSource, dataset_frames
from .threads import one_thread, worker_environment


@dataclass(frozen=True, eq=False)
class PooledResult:
    """One relit frame from a worker.

    Attributes
    ----------
    index : int
    mode : str
    image : (H, W, 3) float32, relit linear RGB
    timings : dict[str, float]
        Milliseconds per stage in the worker, plus ``"lights"`` (sampled here, in frame
        order) and ``"total"`` (the worker's total plus the lights), in
        :data:`~tools.pipeline.STAGES` order.
    stats : dict[str, float]
    probe : (h, w, 3) float32
        The mirror-ball frame the lights were sampled from (read here).
    capture : (Hc, Wc, 3) float32 or None
        Camera 0's capture image, linear RGB (``run(..., capture=True)``).
    depth : (H, W) float32 or None
        The hull's depth, NaN outside (frames in ``run(..., maps=...)``, else None).
    normals : (H, W, 3) float32 or None
        Camera-space normals, zeros outside (as ``depth``).
    color : (H, W, 3) float32 or None
        The texture map, linear RGB (as ``depth``).
    reference : (H, W, 3) float32 or None
        The exact relit image of the frame
        (:func:`datasets_synth.evaluate.reference_relit` with the frame's material), made
        by the worker (``run(..., reference=True)``), else None.
    """

    index: int
    mode: str
    image: np.ndarray
    timings: dict
    stats: dict
    probe: np.ndarray | None = None
    capture: np.ndarray | None = None
    depth: np.ndarray | None = None
    normals: np.ndarray | None = None
    color: np.ndarray | None = None
    reference: np.ndarray | None = None


def peak_rss_kb(pid: int) -> int | None:
    """Peak resident memory of process ``pid`` so far, in KiB (its ``VmHWM``), or None
    where it is not running or there is no ``/proc`` (Linux only)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def _error_message(e: BaseException) -> str:
    """The one-line message of ``e``, with an OSError's file name (as the command line shows it)."""
    msg = str(e) or type(e).__name__
    filename = getattr(e, "filename", None)
    if isinstance(e, OSError) and filename and str(filename) not in msg:
        msg = f"{filename}: {msg}"
    return msg


#: Seconds between a worker's looks at whether its parent is still there.
PARENT_POLL_S = 0.1


def _watch_parent(parent: int, slots_name: str) -> None:
    """A worker's thread: once the process that started it has gone, however it went
    (``kill -9`` too), unlink the worker's shared memory and end the worker at once.

    ``os._exit`` from this thread ends the process whatever its main thread is doing (a
    kernel, or waiting for a task that will never come).
    """
    import time

    while os.getppid() == parent:
        time.sleep(PARENT_POLL_S)
    try:
        shared_memory.SharedMemory(name=slots_name).unlink()  # the caller can no more
    except (OSError, ValueError):
        pass
    os._exit(3)


def _worker(
    root: str,
    virtual,
    preload: tuple,
    tasks,
    results,
    slots_name: str,
    parent: int = 0,
    warm: tuple | None = None,
) -> None:
    """A worker process: relight the frames named in ``tasks`` until it gets None.

    ``parent``: the caller's pid; the worker ends (:func:`_watch_parent`) when that
    process has gone, so no worker outlives a killed run. ``warm``: ``(share, everything,
    barrier)`` of :func:`tools.warmup.warm_worker`, done before the first task.
    """
    import signal
    import threading
    import traceback

    if parent:
        threading.Thread(
            target=_watch_parent, args=(parent, slots_name), daemon=True, name="parent-watch"
        ).start()
    # Ctrl-C reaches the whole process group: the caller stops the workers, and they print
    # no traceback of their own.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from hullsplat.hull.dataset import Dataset

    ds = Dataset(root)
    frames = {f.index: f for f in dataset_frames(ds, _NoProbe(), preload)}
    pipe = Pipeline(virtual, None, "fast")
    slots = _ImageSlots.attach(slots_name, (int(virtual.height), int(virtual.width), 3))
    if warm is not None:
        from .warmup import warm_worker

        warm_worker(*warm)
    try:
        while True:
            task = tasks.get()
            if task is None:
                return
            seq, index, cfg, lights, want_maps, want_capture, want_reference, slot = task
            try:
                frame = frames.get(index)
                if frame is None:
                    frame = next(iter(dataset_frames(ds, _NoProbe(), [index])))
                # the image is rendered straight into the slot the caller reads
                view = slots.view(slot)
                r = pipe.process(frame, cfg, lights=lights, out=view)
                if r.image is not view:  # a stage that made an image of its own
                    np.copyto(view, r.image)
                maps = (r.depth, r.normals, r.color) if want_maps else (None, None, None)
                capture = frame.images[0] if want_capture else None
                reference = None
                if want_reference:
                    from hullsplat.datasets_synth.evaluate import reference_relit

                    reference = reference_relit(ds, index, cfg.material)
                out = (r.mode, None, r.timings, r.stats, capture, *maps, reference)
                del r, view  # no view into the slots outlives the frame
                results.put((seq, out, None))
            except Exception as e:  # reported in the caller, with the frame it belongs to
                if isinstance(e, ValueError | OSError):  # bad input: one line, naming the file
                    error = ("input", _error_message(e))
                else:  # a bug: the worker's traceback goes with it
                    error = ("bug", f"{type(e).__name__}: {e}\n{traceback.format_exc()}")
                results.put((seq, None, error))
    finally:
        slots.close()


def _warm_plan(ctx, mode: str, workers: int) -> tuple | None:
    """The workers' warm-up (:mod:`tools.warmup`): the queue the workers take the mode's
    kernels from (:class:`~tools.warmup.TakeTurns`), all of them, and the barrier; None
    with one worker or without a kernel cache (the workers could not share what they
    compile)."""
    from hullsplat.jit import cache_root

    from .warmup import TakeTurns, load_signatures

    if workers < 2 or cache_root() is None:
        return None
    entries = load_signatures([mode])
    if not entries:
        return None
    return TakeTurns(entries, ctx), [e[:2] for e in entries], ctx.Barrier(workers)


_IN_FLIGHT = 2  # frames per worker handed out ahead of the results


class _ImageSlots:
    """Room in shared memory for ``_IN_FLIGHT`` relit images of each worker.

    A worker renders a frame's float32 image into the slot its task names and the caller
    copies it out: 3 MB a frame through the results queue's pipe took the caller about
    9 ms of CPU a frame (pickled, then read 64 KiB at a time), a copy out of a slot 0.3 ms.
    A task reuses a slot only after the caller has read the frame before it there (tasks
    go to the workers in turn, and at most ``_IN_FLIGHT`` per worker are unread).
    """

    def __init__(self, shm: shared_memory.SharedMemory, shape: tuple, owner: bool):
        self._shm = shm
        self.shape = tuple(shape)
        self._owner = owner
        self._size = int(np.prod(self.shape))

    @classmethod
    def create(cls, shape: tuple, count: int) -> _ImageSlots:
        """Slots for ``count`` float32 images of ``shape`` (the caller's side).

        Raises OSError naming the size where this process may not make a file that large
        (``ulimit -f``: shared memory is a file; asked for anyway, Python's resource
        tracker would print a traceback of its own).
        """
        import resource

        size = max(int(np.prod(shape)) * 4 * count, 1)
        limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
        if limit != resource.RLIM_INFINITY and size > limit:
            raise OSError(
                f"shared memory for the frame workers' images: {size} bytes needed, over the "
                f"file size limit of {limit} bytes (ulimit -f); use --workers 1"
            )
        return cls(shared_memory.SharedMemory(create=True, size=size), shape, True)

    @classmethod
    def attach(cls, name: str, shape: tuple) -> _ImageSlots:
        """The slots made by :meth:`create` (a worker's side)."""
        return cls(shared_memory.SharedMemory(name=name), shape, False)

    @property
    def name(self) -> str:
        return self._shm.name

    def view(self, slot: int) -> np.ndarray:
        """The image in ``slot``, (H, W, 3) float32, in the shared memory itself."""
        return np.ndarray(
            self.shape, np.float32, buffer=self._shm.buf, offset=slot * self._size * 4
        )

    def get(self, slot: int) -> np.ndarray:
        """A copy of the image in ``slot``."""
        return self.view(slot).copy()

    def close(self) -> None:
        """Let go of the memory (and, on the caller's side, free it)."""
        try:
            self._shm.close()
        except BufferError:  # a view is still alive somewhere: the memory goes at exit
            return
        if self._owner:
            self._shm.unlink()


class _NoProbe:
    """Probe source for workers: their lights come with the task, the ball is not read."""

    camera = None

    def frame(self, index: int) -> np.ndarray:
        return np.zeros((1, 1, 3), np.float32)


class FramePool:
    """Relight a finished data set's frames on ``workers`` processes.

    Parameters
    ----------
    dataset_root : str or Path
        A data set (``hull.dataset.Dataset``).
    config : PipelineConfig or str
        The mode of every frame that ``schedule`` does not set.
    workers : int
        Processes (default 2, one per core of a small machine).
    threads : int
        Numba threads of each worker (default 1: on a small machine, one core each;
        such a worker prefers numba's OpenMP layer, :mod:`tools.threads`). Results do not
        depend on it (no kernel reduces across threads).
    preload : iterable of int, optional
        Frames each worker reads once when it starts, and whose ball images are read here
        at once (benchmarks: leaves disk reads out of the timed frames). Other frames are
        read when they are asked for.
    probe : ProbeSource or VideoProbeSource, optional
        The mirror-ball frames (default: the data set's own). Read here, in frame order.
    virtual : Camera, optional
        The view to render (default: the data set's virtual camera).

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        dataset_root,
        config: PipelineConfig | str = "fast",
        workers: int = 2,
        preload: Iterable[int] = (),
        probe: ProbeSource | None = None,
        virtual=None,
        threads: int = 1,
    ):
        from hullsplat.hull.dataset import Dataset

        if not (isinstance(workers, int) and workers >= 1):
            raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
        if not (isinstance(threads, int) and threads >= 1):
            raise ValueError(f"threads: expected an integer >= 1, got {threads!r}")
        self.root = str(Path(dataset_root))
        preload = tuple(preload)
        ds = Dataset(self.root)
        virtual = virtual or ds.virtual_camera
        if virtual is None:
            raise ValueError(f"{ds.root}: the data set has no virtual camera; give one (virtual)")
        self.probe = probe or ProbeSource.from_dataset(ds)
        self.config = preset(config) if isinstance(config, str) else config
        # the caller's pipeline only samples lights (in frame order); workers do the rest
        self._lights = Pipeline(virtual, self.probe.camera, self.config)
        self._closed = False
        ctx = mp.get_context("spawn")
        self._results = ctx.Queue()
        self._tasks = [ctx.Queue() for _ in range(workers)]
        self._procs = []
        self._slots = [
            _ImageSlots.create((int(virtual.height), int(virtual.width), 3), _IN_FLIGHT)
            for _ in range(workers)
        ]
        self._unread = 0  # tasks handed out whose results have not come back
        # kept: the barrier's semaphores must outlive the workers' start
        self._warm = warm = _warm_plan(ctx, self.config.name, workers)
        env = dict(os.environ)
        # read by the children when numba loads (tools.threads: one thread runs on OpenMP)
        os.environ.update(worker_environment(threads))
        try:
            for k, q in enumerate(self._tasks):
                p = ctx.Process(
                    target=_worker,
                    args=(
                        self.root,
                        virtual,
                        preload,
                        q,
                        self._results,
                        self._slots[k].name,
                        os.getpid(),
                        warm,
                    ),
                    daemon=True,
                    name=f"hullsplat-frame-{k}",
                )
                p.start()
                self._procs.append(p)
        except BaseException:
            self.close(wait=False)
            raise
        finally:
            os.environ.clear()
            os.environ.update(env)
        self._next = 0
        # the preloaded frames' ball images too: the lights are sampled here
        self._probe_frames = {i: self.probe.frame(i) for i in preload}

    @property
    def workers(self) -> int:
        return len(self._tasks)

    def run(
        self,
        frames: Iterable[int],
        schedule: ModeSchedule | None = None,
        *,
        configs: Mapping[str, PipelineConfig] | None = None,
        maps: Iterable[int] = (),
        capture: bool = False,
        reference: bool = False,
        lights_only: Iterable[int] = (),
    ) -> Iterator[PooledResult]:
        """Relight ``frames`` (frame numbers) in order, up to two frames per worker in flight
        (a worker that hands in a frame finds the next one waiting: it never idles while this
        process samples lights or uses the results).

        Parameters
        ----------
        frames : iterable of int
        schedule : ModeSchedule, optional
            Switches the mode at given frames (as :meth:`Pipeline.run`); the last mode set
            stays for a later call.
        configs : mapping of mode name to PipelineConfig, optional
            With ``schedule``: the config of each mode it names (e.g. presets with
            ``--set`` overrides); a mode missing from it runs its preset.
        maps : iterable of int
            Frames whose depth, normal and texture maps come back too (a few: each is
            several images' worth of copying between processes).
        capture : bool
            Also return each frame's camera-0 capture image.
        reference : bool
            Also return each frame's exact relit image (the data set must have ground
            truth): the workers make them, in parallel, instead of the caller.
        lights_only : iterable of int
            Frames of ``frames`` whose lights are sampled (in order, as for the others) but
            which are not relit and do not come back (a resumed run's finished frames).

        Raises
        ------
        ValueError
            A frame's input is bad: "frame N: <the worker's message, naming the file>".
        RuntimeError
            A worker failed otherwise (its traceback in the message) or stopped.
        """
        # the workers hold the cores: this process's own kernels (the lights) take one
        with one_thread():
            yield from self._run(
                frames,
                schedule,
                configs,
                frozenset(maps),
                capture,
                reference,
                frozenset(lights_only),
            )

    def _run(
        self, frames, schedule, configs, maps, capture, reference, lights_only
    ) -> Iterator[PooledResult]:
        import time

        pending: deque = deque()
        done: dict = {}
        n = len(self._tasks)
        # results of an earlier run left unread (its loop stopped early) are not wanted,
        # and their slots are about to be reused
        while self._unread:
            self._get("a frame of an earlier run")
        it = iter(frames)
        exhausted = False
        while True:
            while not exhausted and len(pending) < _IN_FLIGHT * n:
                try:
                    index = next(it)
                except StopIteration:
                    exhausted = True
                    break
                if schedule is not None:
                    mode = schedule.mode_at(index)
                    if configs is not None and mode in configs:
                        self.config = configs[mode]
                    elif mode != self.config.name:
                        self.config = preset(mode)
                cfg = self.config
                t0 = time.perf_counter()
                ball = self._probe_frames.get(index)
                if ball is None:
                    ball = self.probe.frame(index)
                lights = self._lights._lights(cfg, ball, index)
                lights_ms = (time.perf_counter() - t0) * 1e3
                if index in lights_only:
                    continue
                # results are matched to tasks by the task's number (a frame may be in
                # flight twice)
                seq = self._next
                worker, slot = seq % n, (seq // n) % _IN_FLIGHT
                task = (seq, index, cfg, lights, index in maps, capture, reference, slot)
                self._tasks[worker].put(task)
                self._next += 1
                self._unread += 1
                pending.append((seq, index, lights_ms, ball, worker, slot))
            if not pending:
                return
            seq, index, lights_ms, ball, worker, slot = pending[0]
            while seq not in done:
                got = self._get(f"frame {index}")
                done[got[0]] = got
            _, out, error = done.pop(seq)
            pending.popleft()
            if error is not None:
                kind, message = error
                raise (ValueError if kind == "input" else RuntimeError)(f"frame {index}: {message}")
            mode, image, timings, stats, capture_image, depth, normals, color, ref = out
            image = self._slots[worker].get(slot)  # the worker's image is in its slot
            # in the order Pipeline.process times them (the lights between surfels and shadows)
            worker = dict(timings, lights=lights_ms)
            timings = {k: worker[k] for k in STAGES if k in worker}
            timings.update((k, v) for k, v in worker.items() if k not in timings)
            timings["total"] = worker.get("total", 0.0) + lights_ms
            yield PooledResult(
                index, mode, image, timings, stats, ball, capture_image, depth, normals, color, ref
            )

    def _get(self, what: str):
        """The next result from any worker; a worker that has stopped raises RuntimeError
        (its message starts with ``what``, the frame waited for)."""
        while True:
            try:
                got = self._results.get(timeout=1.0)
                self._unread -= 1
                return got
            except queue.Empty:
                for p in self._procs:
                    if not p.is_alive():
                        raise RuntimeError(
                            f"{what}: worker {p.name} stopped (exit code {p.exitcode})"
                        ) from None

    def peak_rss_mb(self) -> list[float]:
        """Each live worker's peak resident memory so far, in MB (:func:`peak_rss_kb`)."""
        peaks = (peak_rss_kb(p.pid) for p in self._procs)
        return [kb / 1024.0 for kb in peaks if kb is not None]

    def close(self, wait: bool = True) -> None:
        """Stop the workers: after their current frame (``wait``), or at once."""
        if self._closed:
            return
        self._closed = True
        if wait:
            for q in self._tasks:
                q.put(None)
        for p in self._procs:
            if wait:
                p.join(timeout=10)
            if p.is_alive():
                p.terminate()
                p.join(timeout=10)
        for slots in self._slots:
            slots.close()

    def __enter__(self) -> FramePool:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        # on an error (a bad frame, Ctrl-C) the frames still in flight are not wanted
        self.close(wait=exc_type is None)
