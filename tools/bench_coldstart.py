"""A fresh clone's cold start: ``hullsplat bench coldstart [--with-tests] [--keep]``.

The repository this code runs from (the folder above ``tools/``) is cloned at its last
commit (``git clone``: uncommitted work is not measured; the line printed first says so)
into a temporary folder, and what a new user would type is timed there, each command a
child process whose output goes to a log file beside the clone:

- ``coldstart/install_s``: ``make .venv/.installed`` (a new ``.venv``, pip installing the
  project with its dev extras; pip's download cache and ``$PIP_FIND_LINKS`` are used as
  they are, so this is an install without downloads where the wheels are cached);
- ``coldstart/demo_s``: ``make demo`` with an empty kernel cache (``$HULLSPLAT_KERNEL_CACHE``,
  and numba's own ``$NUMBA_CACHE_DIR``, a new empty folder): the demo data set is
  generated, the kernels compile, 48 frames are relit;
- ``coldstart/first_frame_s``: ``.venv/bin/hullsplat run`` on the demo's data set with
  another empty kernel cache: from just before the process is launched to the end of the
  first relit frame (``timings.json``'s ``warmup.first_frame_unix``), interpreter start-up,
  imports and compilation included; with ``coldstart/steady_fps`` (``warmup.steady_fps``)
  and ``coldstart/first_run_s``, the whole run from launch to exit. A ``hullsplat run``
  that does not write ``warmup`` yet gets no first-frame figure (the line says why);
- ``coldstart/warm_demo_s``: ``make demo`` again in the same clone, with the kernel cache
  the first ``make demo`` filled (the data set is then reused, not generated);
- ``coldstart/test_s`` (``--with-tests`` only): ``make test`` in a second fresh clone with an
  empty kernel cache, its own ``.venv`` install included, as a new user sees it.

Each figure is one wall-clock time of one run: a cold start happens once, so there is no
warm-up and no median (``--quick`` changes nothing but skipping the machine-speed probe);
compare two runs only where their machine-speed probes agree, and expect the spread of a
shared machine. Python's bytecode caches are not emptied between the steps (the clone's
``.venv`` was compiled by pip, the clone's sources by the first ``make demo``): the kernel
cache is what ``first_frame_s`` starts without.

The real captured data (``../shared/data/real`` beside the project, unless
``$HULLSPLAT_REAL_DATA`` says where) is linked at the same place beside each clone, so
that ``make test``'s real-data tests find it as they do in the original checkout.

A failing step raises :class:`StepError` naming the step and the last lines of its log;
the temporary folder is removed at the end, failed or not, unless ``keep`` (``--keep``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

#: Longest each step may run (seconds) before it is stopped and reported as failed.
TIMEOUT_S = {"install": 1800, "demo": 1800, "first_frame": 1800, "warm_demo": 1800, "test": 5400}

#: Seconds between progress lines while a step runs.
PROGRESS_S = 30.0

#: Lines of a failed step's log quoted in its error.
TAIL_LINES = 20


class StepError(RuntimeError):
    """A step of the cold start failed: its command's exit status, or its time ran out."""


@dataclasses.dataclass(frozen=True)
class Step:
    """One timed command.

    Attributes
    ----------
    name : str
        The step (``install``, ``demo``, ...).
    seconds : float
        Wall-clock time from launch to exit, s.
    launch_unix : float
        ``time.time()`` just before the process was launched, s since the epoch.
    log : Path
        The file holding the command's stdout and stderr.
    """

    name: str
    seconds: float
    launch_unix: float
    log: Path


@dataclasses.dataclass(frozen=True)
class FirstFrame:
    """What ``timings.json`` says of a run's first frame.

    Attributes
    ----------
    first_frame_s : float or None
        From the launch of the process to its first relit frame, s; None where the run's
        ``timings.json`` has no ``warmup`` object (``note`` says so).
    steady_fps : float or None
        ``warmup.steady_fps``: frames per second after the warm-up, or None.
    steady_frames : int or None
        ``warmup.steady_frames``: the frames ``steady_fps`` was measured on, or None.
    note : str
        Empty, or why ``first_frame_s`` is None.
    """

    first_frame_s: float | None
    steady_fps: float | None = None
    steady_frames: int | None = None
    note: str = ""


def repo_root() -> Path:
    """The repository this code runs from: the folder above ``tools/``."""
    return Path(__file__).resolve().parents[1]


def log_tail(path: Path, lines: int = TAIL_LINES) -> str:
    """The last ``lines`` lines of a log file ("(empty log)" / "(no log)" where none)."""
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return "(no log)"
    kept = text.rstrip().splitlines()[-lines:]
    return "\n".join(kept) if kept else "(empty log)"


def _last_line(path: Path, width: int = 100) -> str:
    try:
        with open(path, "rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - 4096))
            chunk = f.read().decode(errors="replace")
    except OSError:
        return ""
    # progress bars rewrite their line with carriage returns: the latest state is after the last
    lines = [s.strip() for s in chunk.replace("\r", "\n").splitlines() if s.strip()]
    return lines[-1][:width] if lines else ""


def run_step(
    name: str,
    cmd: Sequence[str],
    *,
    cwd: Path,
    env: dict[str, str],
    log: Path,
    echo: Callable[[str], None] = print,
    timeout_s: float | None = None,
    progress_s: float = PROGRESS_S,
) -> Step:
    """Run one command, its stdout and stderr into ``log``, and time it.

    Parameters
    ----------
    name : str
        The step's name, for the progress lines and the error.
    cmd : sequence of str
        The command and its arguments (no shell).
    cwd : Path
        Where it runs.
    env : dict
        Its whole environment.
    log : Path
        The file its output goes to (created, or replaced).
    echo : callable
        Where progress lines go: one at the start, one every ``progress_s`` seconds with
        the log's latest line.
    timeout_s : float, optional
        Stop it (its whole process group) after this many seconds: a :class:`StepError`.

    Returns
    -------
    Step
        The wall-clock time from launch to exit and the launch's ``time.time()``.

    Raises
    ------
    StepError
        The command exited with a status other than 0, could not be started, or ran out
        of time; the message names the step, the command and the log's last lines.
    """
    shown = " ".join(cmd)
    echo(f"   {name}: {shown}  (log: {log})")
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "wb") as out:
        launch_unix = time.time()
        t0 = time.perf_counter()
        try:  # its own session: a timeout or Ctrl-C stops make and everything it started
            proc = subprocess.Popen(
                list(cmd),
                cwd=cwd,
                env=env,
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
            )
        except OSError as e:
            raise StepError(f"coldstart step {name!r}: {shown}: cannot be started ({e})") from e
        status = None
        try:
            while status is None:
                elapsed = time.perf_counter() - t0
                if timeout_s is not None and elapsed > timeout_s:
                    _stop(proc)
                    raise StepError(
                        f"coldstart step {name!r}: {shown}: still running after "
                        f"{timeout_s:.0f} s, stopped\nlast lines of {log}:\n{log_tail(log)}"
                    )
                wait = progress_s if timeout_s is None else min(progress_s, timeout_s - elapsed)
                try:
                    status = proc.wait(timeout=max(wait, 0.01))
                except subprocess.TimeoutExpired:
                    elapsed = time.perf_counter() - t0
                    echo(f"   {name}: {elapsed:4.0f} s ... {_last_line(log)}")
        except BaseException:  # Ctrl-C or the timeout: leave no child running
            _stop(proc)
            raise
        seconds = time.perf_counter() - t0
    if status != 0:
        raise StepError(
            f"coldstart step {name!r}: {shown}: exit status {status} after {seconds:.1f} s"
            f"\nlast lines of {log}:\n{log_tail(log)}"
        )
    return Step(name, seconds, launch_unix, log)


def _stop(proc: subprocess.Popen) -> None:
    """End the process group ``proc`` leads (the command and its children), by its id."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    except ProcessLookupError:
        pass


def first_frame(timings_path: Path, launch_unix: float) -> FirstFrame:
    """The first frame's time after launch, from a run's ``timings.json``.

    Parameters
    ----------
    timings_path : Path
        The run's ``timings.json``.
    launch_unix : float
        ``time.time()`` just before the run's process was launched, s since the epoch.

    Returns
    -------
    FirstFrame
        ``first_frame_s = warmup.first_frame_unix - launch_unix``; all None, with a note,
        where the file has no top-level ``warmup`` object.

    Raises
    ------
    ValueError
        The file is missing or not JSON, ``warmup`` is not an object, its
        ``first_frame_unix`` is missing or not a finite number, or before the launch.
    """
    try:
        body = json.loads(Path(timings_path).read_text())
    except FileNotFoundError:
        raise ValueError(f"{timings_path}: not found (the run wrote no timings)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{timings_path}: not valid JSON ({e})") from None
    if not isinstance(body, dict):
        raise ValueError(f"{timings_path}: expected a JSON object, got {type(body).__name__}")
    warmup = body.get("warmup")
    if warmup is None:
        return FirstFrame(
            None,
            note=f'{timings_path.name} has no "warmup": this hullsplat run does not record '
            "its first frame's time",
        )
    if not isinstance(warmup, dict):
        raise ValueError(
            f'{timings_path}: "warmup": expected an object, got {type(warmup).__name__}'
        )
    done = warmup.get("first_frame_unix")
    if isinstance(done, bool) or not isinstance(done, int | float) or not math.isfinite(done):
        raise ValueError(
            f'{timings_path}: "warmup.first_frame_unix": expected a time in seconds since '
            f"the epoch, got {done!r}"
        )
    if done < launch_unix:
        raise ValueError(
            f'{timings_path}: "warmup.first_frame_unix" {done:.3f} is before the launch of '
            f"the run ({launch_unix:.3f}): not this run's timings?"
        )
    fps = warmup.get("steady_fps")
    frames = warmup.get("steady_frames")
    return FirstFrame(
        float(done - launch_unix),
        float(fps) if isinstance(fps, int | float) and not isinstance(fps, bool) else None,
        int(frames) if isinstance(frames, int) and not isinstance(frames, bool) else None,
    )


def step_env(kernel_cache: Path | None, base: dict[str, str] | None = None) -> dict[str, str]:
    """A new user's environment for a step in the clone.

    Parameters
    ----------
    kernel_cache : Path or None
        The kernel cache folder: ``$HULLSPLAT_KERNEL_CACHE`` and numba's own
        ``$NUMBA_CACHE_DIR`` (where a checkout without ``hullsplat.jit`` caches its kernels,
        and numba the cached functions of other packages); None leaves both as they are.
    base : dict, optional
        The environment to start from (default ``os.environ``).

    Returns
    -------
    dict
        ``base`` without the virtual environment this process may run in
        (``$VIRTUAL_ENV`` and its ``bin`` on ``$PATH``): ``make`` finds the system's Python.
    """
    env = dict(os.environ if base is None else base)
    venv = env.pop("VIRTUAL_ENV", None)
    drop = {
        str(Path(p) / "bin")
        for p in (venv, sys.prefix if sys.prefix != sys.base_prefix else None)
        if p
    }
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if p not in drop)
    env.pop("PYTHONHOME", None)
    if kernel_cache is not None:
        env["HULLSPLAT_KERNEL_CACHE"] = str(kernel_cache)
        env["NUMBA_CACHE_DIR"] = str(kernel_cache)
    return env


def clone(root: Path, dest: Path) -> str:
    """``git clone`` ``root`` at its HEAD into ``dest``; link its real data beside ``dest``.

    Returns
    -------
    str
        The commit cloned (40 hex digits).

    Raises
    ------
    ValueError
        ``root`` is not a git checkout.
    StepError
        The clone failed.
    """
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True
        )
    except FileNotFoundError:
        raise ValueError("git: not found (the cold start clones the repository)") from None
    if commit.returncode != 0:
        raise ValueError(f"{root}: not a git checkout with a commit ({commit.stderr.strip()})")
    done = subprocess.run(
        ["git", "clone", "-q", str(root), str(dest)], capture_output=True, text=True
    )
    if done.returncode != 0:
        raise StepError(f"coldstart step 'clone': git clone {root}: {done.stderr.strip()}")
    # the real data is found beside the project (../shared/data/real): the same beside the clone
    real = root.parent / "shared" / "data" / "real"
    link = dest.parent / "shared" / "data" / "real"
    if real.is_dir() and not os.environ.get("HULLSPLAT_REAL_DATA") and not link.exists():
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to(real, target_is_directory=True)
    return commit.stdout.strip()


def _uncommitted(root: Path) -> int:
    done = subprocess.run(
        ["git", "-C", str(root), "status", "--porcelain"], capture_output=True, text=True
    )
    return len(done.stdout.splitlines()) if done.returncode == 0 else 0


def run(bench, quick: bool = False, *, with_tests: bool = False, keep: bool = False) -> None:
    """Time a fresh clone's install, demo, first frame, warm demo (and tests): see the module.

    Parameters
    ----------
    bench : tools.bench.Bench
        Where the ``coldstart/...`` metrics go.
    quick : bool
        Skips the machine-speed probe only (a cold start cannot be made shorter).
    with_tests : bool
        Also ``coldstart/test_s``: ``make test`` in a second fresh clone (several minutes).
    keep : bool
        Keep the temporary folder (clones, logs, kernel caches) and print where it is.
    """
    echo = bench.echo
    root = repo_root()
    if not quick:
        bench.probe_speed("coldstart")
    tmp = Path(tempfile.mkdtemp(prefix="hullsplat-coldstart-"))
    try:
        _run_in(bench, root, tmp, with_tests)
    except BaseException:
        if not keep:
            echo(f"   removing {tmp} and its logs (--keep keeps them)")
        raise
    finally:
        if keep:
            echo(f"   kept {tmp} (clones, logs, kernel caches)")
        else:
            shutil.rmtree(tmp, ignore_errors=True)


def _run_in(bench, root: Path, tmp: Path, with_tests: bool) -> None:
    echo = bench.echo
    work = tmp / "clone"
    commit = clone(root, work)
    dirty = _uncommitted(root)
    echo(
        f"   cloned {root} at {commit[:12]} into {work}"
        + (f" ({dirty} uncommitted changes there are not in the clone)" if dirty else "")
    )
    logs = tmp / "logs"
    cache = tmp / "kernels-demo"
    cache.mkdir()

    def step(name, cmd, cwd, kernel_cache):
        return run_step(
            name,
            cmd,
            cwd=cwd,
            env=step_env(kernel_cache),
            log=logs / f"{name}.log",
            echo=echo,
            timeout_s=TIMEOUT_S[name],
        )

    s = step("install", ["make", ".venv/.installed"], work, None)
    bench.metric(
        "coldstart/install_s", s.seconds, "s  (make .venv/.installed: new .venv, pip install)"
    )

    s = step("demo", ["make", "demo"], work, cache)
    bench.metric(
        "coldstart/demo_s",
        s.seconds,
        "s  (make demo, empty kernel cache: data set generated, kernels compiled, 48 frames relit)",
    )

    ff_cache = tmp / "kernels-first-frame"
    ff_cache.mkdir()
    ff_out = tmp / "ff"
    dataset = work / "out" / "demo" / "dataset"
    s = step(
        "first_frame",
        [str(work / ".venv/bin/hullsplat"), "run", str(dataset), "--out", str(ff_out)],
        work,
        ff_cache,
    )
    ff = first_frame(ff_out / "timings.json", s.launch_unix)
    if ff.first_frame_s is None:
        echo(f"{'coldstart/first_frame_s':<40s} n/a  ({ff.note}; no figure saved)")
    else:
        bench.metric(
            "coldstart/first_frame_s",
            ff.first_frame_s,
            "s  (hullsplat run, empty kernel cache: launch to first relit frame)",
        )
        if ff.steady_fps is not None:
            frames = "" if ff.steady_frames is None else f" over {ff.steady_frames} frames"
            bench.metric(
                "coldstart/steady_fps", ff.steady_fps, f"frames/s  (after the warm-up{frames})"
            )
    bench.metric("coldstart/first_run_s", s.seconds, "s  (that hullsplat run, launch to exit)")

    s = step("warm_demo", ["make", "demo"], work, cache)
    bench.metric(
        "coldstart/warm_demo_s",
        s.seconds,
        "s  (make demo again, kernel cache of the first: data set reused, not generated)",
    )

    if with_tests:
        fresh = tmp / "clone-tests"
        clone(root, fresh)
        test_cache = tmp / "kernels-tests"
        test_cache.mkdir()
        s = step("test", ["make", "test"], fresh, test_cache)
        bench.metric(
            "coldstart/test_s",
            s.seconds,
            "s  (make test in a second fresh clone, .venv install included, empty kernel cache)",
        )
