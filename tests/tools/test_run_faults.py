"""``hullsplat run`` killed (``kill -9``), out of disk (``RLIMIT_FSIZE``) and raced by a
second run, in child processes (issue 22): the output folder is always either the previous
output, whole, or the new one, whole; no process or shared memory of a killed run is left;
a second run is refused naming the first, and a killed run's lock is taken over.

Linux only (``/proc``, ``/dev/shm``, ``RLIMIT_FSIZE``).
"""

import json
import os
import random
import resource
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hullsplat.hull.dataset import sha256_file
from hullsplat.tools.outputs import INCOMPLETE, RUN_MANIFEST

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="needs /proc, /dev/shm and RLIMIT_FSIZE"
)

#: The tiny data set's outputs (measured): EXR frames 13.7-17.8 kB, relit.mp4 8.1 kB,
#: report.html 149 kB, the frame pool's shared memory 393 kB a worker (128x128 float32 RGB,
#: two slots). A file-size limit below one of them and above those written before it fails
#: that one.
LIMITS = {
    "frames/000000.exr": (10_000, ["--exr", "--workers", "1"]),
    "relit.mp4": (4_000, ["--workers", "1"]),
    "report.html": (100_000, ["--workers", "1"]),
    "shared memory": (100_000, ["--workers", "2"]),
}


def tree(folder: Path) -> dict[str, str]:
    return {
        p.relative_to(folder).as_posix(): sha256_file(p)
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def beside(out: Path) -> list[str]:
    return sorted(p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}."))


def hullsplat(*args, cwd, preexec_fn=None, **kw) -> subprocess.Popen:
    """``hullsplat ARGS`` in a child process of its own (stdout and stderr piped)."""
    return subprocess.Popen(
        [sys.executable, "-m", "hullsplat", *map(str, args)],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=preexec_fn,
        **kw,
    )


def finish(p: subprocess.Popen, timeout: float = 120) -> tuple[int, str]:
    _, err = p.communicate(timeout=timeout)
    return p.returncode, err


def frames_and_video(out: Path) -> dict[str, str]:
    """sha256 of the outputs whose bytes hold no times: the EXR frames and the video."""
    files = [*sorted(out.glob("frames/*.exr")), out / "relit.mp4"]
    return {p.relative_to(out).as_posix(): sha256_file(p) for p in files}


def is_complete_new(out: Path, frames: int) -> bool:
    """Whether ``out`` is a whole output of ``frames`` frames: ``run.json`` lists exactly
    the files there, with their hashes."""
    body = json.loads((out / RUN_MANIFEST).read_text())
    listed = {rel: f["sha256"] for rel, f in body["files"].items()}
    return body["frames"] == frames and tree(out) == {
        **listed,
        RUN_MANIFEST: sha256_file(out / RUN_MANIFEST),
    }


# ------------------------------------------------------------------- processes and memory
def _ppid_state(pid: int) -> tuple[int, str] | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    rest = stat[stat.rindex(")") + 2 :].split()
    return int(rest[1]), rest[0]


def descendants(pid: int) -> set[int]:
    """The processes below ``pid`` now (from /proc)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            got = _ppid_state(int(d.name))
            if got is not None:
                children.setdefault(got[0], []).append(int(d.name))
    found, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            if c not in found:
                found.add(c)
                todo.append(c)
    return found


def shm_of(pids) -> set[str]:
    """The /dev/shm files the processes ``pids`` have mapped (shared memory, semaphores)."""
    names = set()
    for pid in pids:
        try:
            maps = Path(f"/proc/{pid}/maps").read_text()
        except OSError:
            continue
        for line in maps.splitlines():
            if "/dev/shm/" in line:
                names.add(line.split("/dev/shm/", 1)[1].split()[0])
    return names


def running(pids) -> set[int]:
    """Those of ``pids`` still running (a zombie has ended)."""
    return {p for p in pids if (s := _ppid_state(p)) is not None and s[1] != "Z"}


def assert_nothing_left(pids, shm, since: float, within_s: float = 5.0) -> float:
    """No process of ``pids`` runs and no /dev/shm file of ``shm`` exists, within
    ``within_s`` seconds of ``since`` (``time.monotonic``); returns the seconds it took.
    (Not through the run's pipes: its children hold them open until they end.)"""
    t0 = since
    while True:
        alive, left = running(pids), {n for n in shm if os.path.exists(f"/dev/shm/{n}")}
        if not alive and not left:
            return time.monotonic() - t0
        if time.monotonic() - t0 > within_s:
            raise AssertionError(f"after {within_s} s: processes {alive}, /dev/shm {left}")
        time.sleep(0.02)


# ------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def previous(tiny, tmp_path_factory):
    """A good output of 3 frames with EXRs (two workers), made by the command line in a
    child process (which also warms numba's and matplotlib's caches for the children to
    come), and its hashes."""
    work = tmp_path_factory.mktemp("faults")
    out = work / "good"
    rc, err = finish(
        hullsplat("run", tiny, "--out", out, "--exr", "--workers", "2", "--quiet", cwd=work)
    )
    assert rc == 0, err
    return out, tree(out)


def copy_of(previous, tmp_path) -> tuple[Path, dict]:
    import shutil

    out, hashes = previous
    shutil.copytree(out, tmp_path / "out")
    return tmp_path / "out", hashes


def staging(out: Path, pid: int) -> Path | None:
    """The staging folder of the run ``pid`` beside ``out`` (not one an earlier run left)."""
    for s in out.parent.glob(f".{out.name}.run-*"):
        try:
            if json.loads((s / INCOMPLETE).read_text())["pid"] == pid:
                return s
        except (OSError, ValueError):
            continue
    return None


# -------------------------------------------------------------------------------- kill -9
#: Moments to kill a rerun at: a test on what its staging folder holds, then a random
#: delay of up to 20 ms (seeded). The rerun relights 2 frames (the previous output has 3).
MOMENTS = {
    "start": lambda s: (s / INCOMPLETE).is_file(),
    "after 1 frame": lambda s: (s / "frames" / "000000.exr").is_file(),
    "video": lambda s: (s / "frames" / "000001.exr").is_file(),  # the last frame, then mp4
    "report": lambda s: (s / "relit.mp4").is_file(),  # the video done: the report next
    "commit": lambda s: (s / "timings.json").is_file(),  # run.json, carry-over, swap next
}


@pytest.mark.slow
def test_kill_9_at_any_moment_leaves_the_old_or_the_new_output_and_no_process(
    previous, tiny, tmp_path
):
    out, hashes = copy_of(previous, tmp_path)
    rng = random.Random(22)
    outcomes = {}
    for moment, ready in MOMENTS.items():
        p = hullsplat(
            "run", tiny, "--out", out, "--exr", "--frames", "2", "--workers", "2", "--quiet",
            cwd=tmp_path,
        )  # fmt: skip
        pids, shm = set(), set()
        t0 = time.monotonic()
        while p.poll() is None and time.monotonic() - t0 < 60:
            pids |= descendants(p.pid)
            shm |= shm_of(pids)
            s = staging(out, p.pid)
            if s is not None and ready(s):
                break
            time.sleep(0.002)
        time.sleep(rng.uniform(0, 0.02))
        pids |= descendants(p.pid)
        shm |= shm_of(pids)
        killed = time.monotonic()
        p.kill()
        p.wait()
        took = assert_nothing_left(pids, shm, killed)
        finish(p)
        if tree(out) == hashes:
            outcomes[moment] = f"old ({len(pids)} processes gone in {took:.2f} s)"
        else:
            assert is_complete_new(out, frames=2), f"killed at {moment}: a mix: {tree(out)}"
            outcomes[moment] = f"new ({len(pids)} processes gone in {took:.2f} s)"
        assert (out / "frames").is_dir()
    print(outcomes)
    assert any(v.startswith("old") for v in outcomes.values())  # the kills did land in runs
    # a run after the kills: takes the stale lock, removes what they left, and completes
    rc, err = finish(hullsplat("run", tiny, "--out", out, "--quiet", cwd=tmp_path))
    assert rc == 0, err
    assert is_complete_new(out, frames=3)
    assert beside(out) == []


@pytest.mark.slow
def test_kill_9_of_a_run_with_workers_leaves_no_process_and_no_shared_memory(tiny, tmp_path):
    out = tmp_path / "out"
    p = hullsplat("run", tiny, "--out", out, "--workers", "2", "--quiet", cwd=tmp_path)
    pids, shm = set(), set()
    t0 = time.monotonic()
    # until both workers have their shared memory (and the resource tracker runs)
    while p.poll() is None and time.monotonic() - t0 < 60:
        pids |= descendants(p.pid)
        shm |= shm_of(pids)
        if sum(n.startswith("psm_") for n in shm) >= 2 and len(pids) >= 3:
            break
        time.sleep(0.005)
    assert p.poll() is None, "the run ended before its workers were seen"
    killed = time.monotonic()
    p.send_signal(signal.SIGKILL)
    p.wait()
    took = assert_nothing_left(pids, shm, killed, within_s=5.0)
    finish(p)
    print(f"{len(pids)} processes and {len(shm)} /dev/shm files gone {took:.2f} s after kill -9")
    assert not out.exists()
    assert staging(out, p.pid) is not None  # left, marked, for the next run to remove


# ----------------------------------------------------------------------------- disk full
def _limit(nbytes: int):
    def preexec():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes fail with EFBIG instead
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))

    return preexec


@pytest.mark.slow
@pytest.mark.parametrize("target", LIMITS)
def test_a_file_size_limit_at_each_output_is_one_line_and_leaves_the_output(
    previous, tiny, tmp_path, target
):
    out, hashes = copy_of(previous, tmp_path)
    nbytes, extra = LIMITS[target]
    p = hullsplat(
        "run", tiny, "--out", out, "--quiet", "--set", "lights=16", *extra,
        cwd=tmp_path, preexec_fn=_limit(nbytes),
    )  # fmt: skip
    rc, err = finish(p)
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    if target == "shared memory":
        assert "shared memory for the frame workers' images" in lines[0]
        assert "file size limit" in lines[0] and "--workers 1" in lines[0]
    else:
        assert lines[0] == (
            f"hullsplat: error: {out / target}: cannot write it (File too large); "
            f"{out} is left as it was"
        )
    assert tree(out) == hashes
    assert beside(out) == []


# ------------------------------------------------------------------------- two at once
@pytest.mark.slow
def test_a_second_run_is_refused_naming_the_first_and_a_killed_ones_lock_is_taken(tiny, tmp_path):
    out = tmp_path / "out"
    lock = tmp_path / ".out.lock"
    first = hullsplat("run", tiny, "--out", out, "--workers", "1", "--quiet", cwd=tmp_path)
    t0 = time.monotonic()
    while not (lock.is_file() and lock.read_text().strip()) and time.monotonic() - t0 < 60:
        assert first.poll() is None, first.communicate()
        time.sleep(0.005)
    first.send_signal(signal.SIGSTOP)  # held mid-run, its lock with it
    try:
        assert json.loads(lock.read_text())["pid"] == first.pid
        rc, err = finish(hullsplat("run", tiny, "--out", out, "--quiet", cwd=tmp_path))
        assert rc == 2
        (line,) = err.strip().splitlines()
        assert line.startswith(f"hullsplat: error: {out}: another hullsplat run (pid {first.pid}")
        assert "is writing there" in line and str(lock) in line
        assert not out.exists()
    finally:
        first.kill()
        finish(first)
    assert lock.is_file()  # what the killed run left
    rc, err = finish(hullsplat("run", tiny, "--out", out, "--quiet", cwd=tmp_path))
    assert rc == 0, err
    assert is_complete_new(out, frames=3)
    assert beside(out) == []


# -------------------------------------------------------------------------- generate
@pytest.mark.slow
def test_kill_9_of_generate_overwrite_leaves_the_old_data_set_valid(tiny, tmp_path):
    import shutil

    from hullsplat.hull.dataset import verify_dataset

    root = tmp_path / "ds"
    shutil.copytree(tiny, root)
    before = tree(root)
    p = hullsplat("generate", "tiny", "--out", root, "--overwrite", "--quiet", cwd=tmp_path)
    t0 = time.monotonic()
    while p.poll() is None and time.monotonic() - t0 < 60:
        found = list(tmp_path.glob(".ds.writing-*/frames/000001"))
        if found:
            break
        time.sleep(0.005)
    assert p.poll() is None, "generate ended before it was killed"
    p.kill()
    finish(p)
    assert verify_dataset(root).ok
    assert tree(root) == before


# ------------------------------------------------------------- kill -9 at random moments
def _watch(p: subprocess.Popen, out: Path, until: float, ready=None):
    """Poll the run ``p`` (its processes, their /dev/shm files, its staging folder) until
    its staging folder appears (with ``ready``), ``until`` (``time.monotonic``) passes or it ends; returns
    (pids, shm, the moment its staging folder was first seen or None)."""
    pids, shm, seen = {p.pid}, set(), None
    while p.poll() is None and time.monotonic() < until:
        pids |= descendants(p.pid)
        shm |= shm_of(pids)
        if seen is None and staging(out, p.pid) is not None:
            seen = time.monotonic()
            if ready is not None:
                return pids, shm, seen
        time.sleep(0.002)
    pids |= descendants(p.pid)
    shm |= shm_of(pids)
    return pids, shm, seen


@pytest.mark.slow
def test_kill_9_at_20_random_moments_leaves_the_previous_or_the_new_output_whole(
    previous, tiny, tmp_path
):
    """kill -9 of ``run --exr --frames 2`` 20 times (seed 22), at a delay after its staging
    folder appears drawn uniformly over 1.1 times the span an uninterrupted run takes from
    there to its end (2 workers: 1.6 times that at first), so the kills fall among the
    frames, the video, the report and the commit, a few after the end; every 5th with 2
    workers. The span is the median of the last 5 seen, from the runs that ended before
    their kill and the resumed ones that relit every frame: the machine's load changes
    during the suite (measured: 1.6 s alone, 7 s while the other tests compiled). After each:
    ``OUT`` is the output it held before (hashes unchanged) or the new one whole (run.json
    lists exactly what is there), no process of the run (by pid) runs and no /dev/shm file
    it mapped is left; and where the kill left the run's staging folder, ``--resume`` then
    gives the same frames and video, byte for byte, as an uninterrupted run (the next
    kill's previous output)."""
    out, hashes = copy_of(previous, tmp_path)
    args = ["run", tiny, "--out", out, "--exr", "--frames", "2", "--quiet"]
    # a first run compiles (or loads) the kernels: the span below is a warm run's, as the
    # killed runs are (measured cold, it took the compiling and the kills fell after the end)
    for w in (1, 2):
        warm = hullsplat(*args[:3], tmp_path / f"warm{w}", *args[4:], "--workers", w, cwd=tmp_path)
        assert finish(warm)[0] == 0
    ref = tmp_path / "ref"  # the span from staging folder to end, uninterrupted
    p = hullsplat(*args[:3], ref, *args[4:], "--workers", 1, cwd=tmp_path)
    _, _, seen = _watch(p, ref, time.monotonic() + 60)
    assert finish(p)[0] == 0
    span = time.monotonic() - seen
    # 2 workers: their start-up on top (measured: 4.7 s a run against 3.0 s)
    spans = {1: [span], 2: [1.6 * span]}
    rng = random.Random(22)
    current = hashes
    outcomes = []
    for k in range(20):
        w = 2 if k % 5 == 4 else 1
        delay = rng.uniform(0, 1.1 * statistics.median(spans[w][-5:]))
        p = hullsplat(*args, "--workers", w, cwd=tmp_path)
        pids, shm, seen = _watch(p, out, time.monotonic() + 60, ready=True)
        assert seen is not None or p.poll() is not None, "no staging folder within 60 s"
        more = _watch(p, out, time.monotonic() + delay)
        pids, shm = pids | more[0], shm | more[1]
        if p.poll() is not None and seen is not None:  # it ended before its kill: a span
            spans[w].append(time.monotonic() - seen)
        killed = time.monotonic()
        p.kill()
        p.wait()
        took = assert_nothing_left(pids, shm, killed)
        rc, _ = finish(p)
        now = tree(out)
        if now == current:
            outcomes.append(f"{delay:.2f}s w{w}: old ({len(pids)} pids gone in {took:.2f} s)")
        else:
            assert is_complete_new(out, frames=2), f"kill {k} after {delay:.2f} s: a mix: {now}"
            outcomes.append(f"{delay:.2f}s w{w}: new (rc {rc})")
            current = now  # the previous good output of the next kill
        assert not (out / INCOMPLETE).exists()
        if not any(n.startswith(".out.run-") for n in beside(out)):
            continue  # killed after its commit (or its end): nothing to resume
        resumed = hullsplat(*args, "--workers", w, "--resume", cwd=tmp_path)
        _, _, taken = _watch(resumed, out, time.monotonic() + 60)  # to its end
        ended = time.monotonic()
        rc, err = finish(resumed)
        assert rc == 0, err
        assert is_complete_new(out, frames=2)
        assert frames_and_video(out) == frames_and_video(ref), f"kill {k}: resumed differs"
        kept = json.loads((out / "timings.json").read_text())["warmup"]["resumed_from"]
        if kept == 0 and taken is not None:  # it relit both frames: a span
            spans[w].append(ended - taken)
        outcomes[-1] += f"; resumed, {kept} frames kept"
        current = tree(out)
    print(spans, *outcomes, sep="\n")
    # many kills did land inside a run. Measured 12 of 20 alone, 9 beside other tests: the
    # delays follow the spans seen so far, and a suite whose other tests stop compiling
    # midway shortens the runs faster than the spans' median follows, so more kills then
    # fall after the end
    assert sum("old" in o for o in outcomes) >= 6
    # and some left finished frames for --resume to keep (measured: 6 of the 12 resumed)
    assert any(o.endswith("frames kept") and "0 frames" not in o for o in outcomes)
    rc, err = finish(hullsplat(*args, "--workers", 1, cwd=tmp_path))
    assert rc == 0, err
    assert is_complete_new(out, frames=2)
    assert beside(out) == []
