"""Relight the frames of a data set on several processes, one frame per process at a time.

A frame's work is a chain of short kernels (hull, texture, splats, shading), each split
over the cores; on a small machine the threads of such short kernels often end up sharing
one core. Handing whole frames to separate processes, each running its kernels on one
thread, keeps every core busy instead: throughput grows with the number of workers, and
each frame takes about as long as it does on one thread (its latency).

What carries state from one frame to the next stays in the calling process, in frame
order: the mode schedule and the lights (the ball tracker and the temporal sampler). The
workers read the capture frames from the data set themselves (or keep the ones they were
given to preload), so only frame numbers, modes and lights travel to them, and relit
images back.

Results equal :meth:`tools.pipeline.Pipeline.process` on the same frames, in order.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .modes import ModeSchedule, PipelineConfig, preset
from .pipeline import Pipeline, ProbeSource, dataset_frames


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
        order) and ``"total"`` (the worker's total plus the lights).
    stats : dict[str, float]
    """

    index: int
    mode: str
    image: np.ndarray
    timings: dict
    stats: dict


def _worker(root: str, preload: tuple, tasks, results) -> None:
    """A worker process: relight the frames named in ``tasks`` until it gets None."""
    from hull.dataset import Dataset

    ds = Dataset(root)
    frames = {f.index: f for f in dataset_frames(ds, _NoProbe(), preload)}
    pipe = Pipeline(ds.virtual_camera, None, "fast")
    while True:
        task = tasks.get()
        if task is None:
            return
        index, cfg, lights = task
        try:
            frame = frames.get(index)
            if frame is None:
                frame = next(iter(dataset_frames(ds, _NoProbe(), [index])))
            r = pipe.process(frame, cfg, lights=lights)
            results.put((index, r.mode, r.image, r.timings, r.stats, None))
        except Exception as e:  # reported in the caller, with the frame it belongs to
            results.put((index, None, None, None, None, f"{type(e).__name__}: {e}"))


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
        Processes (default 2, one per core of a small machine); each runs numba on one
        thread.
    preload : iterable of int, optional
        Frames each worker reads once when it starts, and whose ball images are read here
        at once (benchmarks: leaves disk reads out of the timed frames). Other frames are
        read when they are asked for.
    probe : ProbeSource, optional
        The mirror-ball frames (default: the data set's own).

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        dataset_root,
        config: PipelineConfig | str = "fast",
        workers: int = 2,
        preload: Iterable[int] = (),
        probe: ProbeSource | None = None,
    ):
        from hull.dataset import Dataset

        if not (isinstance(workers, int) and workers >= 1):
            raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
        self.root = str(Path(dataset_root))
        preload = tuple(preload)
        ds = Dataset(self.root)
        self.probe = probe or ProbeSource.from_dataset(ds)
        self.config = preset(config) if isinstance(config, str) else config
        # the caller's pipeline only samples lights (in frame order); workers do the rest
        self._lights = Pipeline(ds.virtual_camera, self.probe.camera, self.config)
        ctx = mp.get_context("spawn")
        self._results = ctx.Queue()
        self._tasks = [ctx.Queue() for _ in range(workers)]
        env = dict(os.environ)
        os.environ["NUMBA_NUM_THREADS"] = "1"  # read by the children when numba loads
        try:
            self._procs = [
                ctx.Process(
                    target=_worker,
                    args=(self.root, tuple(preload), q, self._results),
                    daemon=True,
                    name=f"hullsplat-frame-{k}",
                )
                for k, q in enumerate(self._tasks)
            ]
            for p in self._procs:
                p.start()
        finally:
            os.environ.clear()
            os.environ.update(env)
        self._next = 0
        # the preloaded frames' ball images too: the lights are sampled here
        self._probe_frames = {i: self.probe.frame(i) for i in preload}

    def run(
        self, frames: Iterable[int], schedule: ModeSchedule | None = None
    ) -> Iterator[PooledResult]:
        """Relight ``frames`` (frame numbers) in order; at most one frame per worker in flight."""
        import time

        pending: deque = deque()
        done: dict = {}
        n = len(self._tasks)
        it = iter(frames)
        exhausted = False
        while True:
            while not exhausted and len(pending) < n:
                try:
                    index = next(it)
                except StopIteration:
                    exhausted = True
                    break
                cfg = self.config
                if schedule is not None:
                    mode = schedule.mode_at(index)
                    if mode != cfg.name:
                        cfg = self.config = preset(mode)
                t0 = time.perf_counter()
                ball = self._probe_frames.get(index)
                if ball is None:
                    ball = self.probe.frame(index)
                lights = self._lights._lights(cfg, ball, index)
                lights_ms = (time.perf_counter() - t0) * 1e3
                self._tasks[self._next % n].put((index, cfg, lights))
                self._next += 1
                pending.append((index, lights_ms))
            if not pending:
                return
            index, lights_ms = pending[0]
            while index not in done:
                got = self._results.get()
                done[got[0]] = got
            _, mode, image, timings, stats, error = done.pop(index)
            pending.popleft()
            if error is not None:
                raise RuntimeError(f"frame {index}: {error}")
            timings = dict(timings)
            timings["lights"] = lights_ms
            timings["total"] = timings.get("total", 0.0) + lights_ms
            yield PooledResult(index, mode, image, timings, stats)

    def close(self) -> None:
        """Stop the workers."""
        for q in self._tasks:
            q.put(None)
        for p in self._procs:
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()

    def __enter__(self) -> FramePool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
