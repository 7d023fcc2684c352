"""``hullsplat regenerate``: plans, determinism across workers, resume, failures, bad input,
and an external Dask cluster that loses a worker (and a client) mid-run."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hullsplat.datasets_synth.generate import generate
from hullsplat.datasets_synth.recipe import load_recipe
from hullsplat.hull.dataset import MANIFEST, DatasetError, read_manifest, verify_dataset
from hullsplat.tools.cli import main as cli_main
from hullsplat.tools.regenerate import (
    INCOMPLETE,
    STATE_DIR,
    PlanError,
    TaskFailure,
    load_plan,
    run_plan,
)

REPO = Path(__file__).resolve().parents[2]

# Five tasks: the tiny recipe as shipped (3 frames) and a two-frame variant with its own seed.
PLAN = """
retries = 0
[[dataset]]
recipe = "tiny"

[[dataset]]
recipe = "tiny"
name = "small"
seeds = [8]
overrides = { num_frames = 2, rig.width = 96 }
"""
NAMES = ("tiny", "small-seed8")
LABELS = tuple(f"datasets/{n}" for n in NAMES)


def write_plan(folder: Path, text: str, name: str = "plan.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


def disk_hashes(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root``, by relative path."""
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def client():
    """One embedded 2-worker cluster shared by the tests that do not test cluster start-up."""
    from distributed import Client
    from hullsplat.tools.regenerate import local_cluster

    cluster = local_cluster(2)
    c = Client(cluster, set_as_default=False)
    yield c
    c.close()
    cluster.close()


# ----------------------------------------------------------------- the plan
def test_sweeps_expand_to_named_recipes(tmp_path):
    plan = load_plan(
        write_plan(
            tmp_path,
            """
            [[dataset]]
            recipe = "tiny"
            seeds = [1, 2]
            sweep = { rig.num_cameras = [2, 3], fps = [2.5] }
            overrides = { num_frames = 2 }
            """,
        )
    )
    names = [job.name for job in plan.datasets]
    assert names == [
        "tiny-seed1-rig_num_cameras2-fps2p5",
        "tiny-seed1-rig_num_cameras3-fps2p5",
        "tiny-seed2-rig_num_cameras2-fps2p5",
        "tiny-seed2-rig_num_cameras3-fps2p5",
    ]
    got = [
        (j.recipe.name, j.recipe.seed, j.recipe.rig.num_cameras, j.recipe.fps)
        for j in plan.datasets
    ]
    assert got == [
        (n, s, c, 2.5) for n, (s, c) in zip(names, [(1, 2), (1, 3), (2, 2), (2, 3)], strict=False)
    ]
    assert all(j.recipe.num_frames == 2 for j in plan.datasets)
    assert plan.num_tasks == 8 and plan.retries == 2


def test_recipe_path_is_relative_to_the_plan(tmp_path):
    (tmp_path / "recipes").mkdir()
    (tmp_path / "recipes" / "mine.toml").write_text(
        "num_frames = 1\n[rig]\nnum_cameras = 2\nwidth = 64\nheight = 64\n"
    )
    plan = load_plan(write_plan(tmp_path, '[[dataset]]\nrecipe = "recipes/mine.toml"\n'))
    assert [j.name for j in plan.datasets] == ["mine"]
    assert plan.datasets[0].recipe.rig.width == 64


BAD_PLANS = [
    ('workers = 2\n[[dataset]]\nrecipe = "tiny"', r"unknown key 'workers'"),
    ('[[dataset]]\nrecipe = "tiny"\nseed = 3', r"dataset\[0\]: unknown key 'seed'"),
    ('[[dataset]]\nrecipe = "tiny"\noverrides = { rig.nope = 1 }', r"unknown key 'rig\.nope'"),
    (
        '[[dataset]]\nrecipe = "nope.toml"',
        r"dataset\[0\]\.recipe: .*nope\.toml: recipe file not found",
    ),
    ('[[dataset]]\nrecipe = "tinyy"', r"expected a shipped recipe \(tiny, demo, bench\)"),
    ('[[dataset]]\nname = "a"', r"missing key 'recipe'"),
    ("[[dataset]]\nrecipe = 3", r"recipe: expected a recipe name or file, got int 3"),
    ('[[dataset]]\nrecipe = "tiny"\nseeds = 3', r"seeds: expected a non-empty list, got int 3"),
    (
        '[[dataset]]\nrecipe = "tiny"\nsweep = { "rig.width" = [] }',
        r"sweep\.rig\.width: expected a non-empty list",
    ),
    (
        '[[dataset]]\nrecipe = "tiny"\noverrides = { rig.num_cameras = "four" }',
        r"rig\.num_cameras: expected an integer",
    ),
    ('[[dataset]]\nrecipe = "tiny"\noverrides = 4', r"overrides: expected a table, got int 4"),
    ('retries = "2"\n[[dataset]]\nrecipe = "tiny"', r"retries: expected an integer >= 0"),
    ('dataset = "tiny"', r"dataset: expected \[\[dataset\]\] tables"),
    (
        '[[dataset]]\nrecipe = "tiny"\n[[dataset]]\nrecipe = "tiny"',
        r"two data sets are named 'tiny'",
    ),
    ('[[dataset]]\nrecipe = "tiny"\nname = "a b"', r"name: expected letters, digits"),
    ("retries = 1", r"nothing to do"),
    (
        '[[dataset]]\nrecipe = "tiny"\noverrides = { rig.distance_m = 0.5 }',
        r"rig camera 0 .*does not see",
    ),
    (
        '[[dataset]]\nrecipe = "tiny"\n[[relight]]\ndataset = "nope"',
        r"relight\[0\]\.dataset: 'nope' is neither",
    ),
    (
        '[[dataset]]\nrecipe = "tiny"\n[[relight]]\ndataset = "tiny"\nmode = "slow"',
        r"relight\[0\]\.mode: expected one of 'fast', 'quality', got 'slow'",
    ),
    (
        '[[dataset]]\nrecipe = "tiny"\n[[relight]]\ndataset = "tiny"\nprob = "x"',
        r"unknown key 'prob'",
    ),
    ("[[dataset]\n", r"not a valid TOML document"),
]


@pytest.mark.parametrize(("text", "message"), BAD_PLANS)
def test_bad_plans_are_refused_with_one_clear_line(tmp_path, text, message):
    path = write_plan(tmp_path, text)
    with pytest.raises(PlanError, match=message) as info:
        load_plan(path)
    assert "\n" not in str(info.value)
    assert str(path) in str(info.value)


def test_relight_jobs_expand_and_are_refused_without_the_pipeline(tmp_path, monkeypatch):
    import hullsplat.tools.regenerate as regenerate

    text = (
        PLAN
        + '[[relight]]\ndataset = ["tiny", "small-seed8"]\nprobe = "tiny"\nmode = ["fast", "quality"]\n'
    )
    plan = load_plan(write_plan(tmp_path, text))
    got = [(j.name, j.dataset, j.probe, j.mode, j.num_frames) for j in plan.relights]
    assert got == [
        ("tiny-tiny-fast", "tiny", "tiny", "fast", 3),
        ("tiny-tiny-quality", "tiny", "tiny", "quality", 3),
        ("small-seed8-tiny-fast", "small-seed8", "tiny", "fast", 2),
        ("small-seed8-tiny-quality", "small-seed8", "tiny", "quality", 2),
    ]
    assert plan.num_tasks == 5 + 10
    monkeypatch.setattr(regenerate, "_relight_frame", lambda: None)
    with pytest.raises(
        PlanError, match=r"relight\[0\]: relighting jobs need tools\.pipeline\.relight_frame"
    ):
        load_plan(tmp_path / "plan.toml")


def test_missing_plan_file_through_the_cli(tmp_path, capsys):
    status = cli_main(["regenerate", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert status == 2
    assert err.startswith("hullsplat: error: ") and "none.toml: plan file not found" in err
    assert err.count("\n") == 1


# ------------------------------------------------------- bad run arguments
def test_output_root_that_cannot_be_written(tmp_path, capsys):
    plan_path = write_plan(tmp_path, PLAN)
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    with pytest.raises(ValueError, match=r"--out .*a-file/out: cannot write there"):
        run_plan(load_plan(plan_path), blocker / "out", workers=1, progress=False)
    status = cli_main(["regenerate", str(plan_path), "--out", str(blocker / "out"), "--quiet"])
    assert status == 2 and "cannot write there" in capsys.readouterr().err
    assert blocker.read_text() == "not a folder"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_scheduler_is_reported_within_10_s(tmp_path):
    out = tmp_path / "out"
    address = f"tcp://127.0.0.1:{_free_port()}"
    t0 = time.monotonic()
    plan = load_plan(write_plan(tmp_path, PLAN + '[[relight]]\ndataset = "tiny"\n'))
    with pytest.raises(ValueError, match=rf"--scheduler {address}: no Dask scheduler answered"):
        run_plan(plan, out, scheduler=address, progress=False)
    assert time.monotonic() - t0 < 10.0  # the limit
    # Nothing was written before the cluster answered.
    assert not (out / "datasets").exists() and not (out / "relit").exists()


def test_a_second_client_on_the_same_root_is_refused(tmp_path):
    import fcntl

    out = tmp_path / "out"
    (out / STATE_DIR).mkdir(parents=True)
    with open(out / STATE_DIR / "lock", "a+") as held:  # as a running client holds it
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(ValueError, match=r"another `hullsplat regenerate` is writing there"):
            run_plan(load_plan(write_plan(tmp_path, PLAN)), out, workers=1, progress=False)
    assert not (out / "datasets").exists()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"scheduler": "127.0.0.1:8786"}, r"--scheduler: expected tcp://HOST:PORT"),
        ({"workers": 0}, r"--workers: expected a whole number >= 1, got 0"),
        ({"workers": 2, "scheduler": "tcp://127.0.0.1:8786"}, r"one or the other"),
    ],
)
def test_bad_run_arguments(tmp_path, kwargs, message):
    with pytest.raises(ValueError, match=message):
        run_plan(load_plan(write_plan(tmp_path, PLAN)), tmp_path / "out", progress=False, **kwargs)
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------- running
def test_one_and_two_workers_write_identical_files(tmp_path, client):
    from hullsplat.lighting.hdr_io import read_exr
    from hullsplat.tools.pipeline import relight_frame

    # Five generation tasks, then two relighting tasks (one data set under the other's light).
    text = PLAN + '[[relight]]\ndataset = "small-seed8"\nprobe = "tiny"\n'
    plan = load_plan(write_plan(tmp_path, text))
    one = run_plan(plan, tmp_path / "one", workers=1, progress=False)  # embedded cluster
    two = run_plan(plan, tmp_path / "two", client=client, progress=False)
    assert (one.computed, one.skipped, one.exit_status, one.workers_used) == (7, 0, 0, 1)
    assert (two.computed, two.skipped, two.exit_status, two.workers_used) == (7, 0, 0, 2)
    h1 = disk_hashes(tmp_path / "one")
    h2 = disk_hashes(tmp_path / "two")
    assert h1 == h2  # every file: data sets, relit frames, manifests, frame records
    for label in (*LABELS, "relit/small-seed8-tiny-fast"):
        root = tmp_path / "one" / label
        assert verify_dataset(root).ok
        on_disk = {rel[len(label) + 1 :] for rel in h1 if rel.startswith(f"{label}/")}
        assert on_disk == set(read_manifest(root)["files"]) | {MANIFEST}  # nothing else
    # ... and identical to one process: the generator (manifest included) and the pipeline.
    generate(load_recipe("tiny"), tmp_path / "seq", progress=False)
    tiny = {
        rel[len("datasets/tiny/") :]: h for rel, h in h1.items() if rel.startswith("datasets/tiny/")
    }
    assert disk_hashes(tmp_path / "seq") == tiny
    relit = tmp_path / "one" / "relit" / "small-seed8-tiny-fast"
    assert sorted(read_manifest(relit)["files"]) == [
        "frames/000000.exr",
        "frames/000000.png",
        "frames/000001.exr",
        "frames/000001.png",
    ]
    here = relight_frame(
        tmp_path / "one" / "datasets" / "small-seed8", 1, probe_root=tmp_path / "seq"
    )
    assert np.array_equal(read_exr(relit / "frames" / "000001.exr"), here)


def test_a_stopped_client_is_resumed_without_redoing_frames(tmp_path, client):
    plan = load_plan(write_plan(tmp_path, PLAN))
    out = tmp_path / "out"
    first = run_plan(plan, out, client=client, progress=False, max_tasks=2)
    assert (first.computed, first.skipped, first.not_run, first.exit_status) == (2, 0, 3, 1)
    assert first.incomplete == LABELS
    for name in NAMES:  # neither claims to be complete
        with pytest.raises(DatasetError, match="missing"):
            verify_dataset(out / "datasets" / name)
    note = json.loads((out / "datasets" / "tiny" / INCOMPLETE).read_text())
    assert (note["missing_frames"], note["not_run"], note["failed"]) == ([2], [2], {})

    second = run_plan(plan, out, client=client, progress=False)
    assert (second.computed, second.skipped, second.not_run, second.exit_status) == (3, 2, 0, 0)
    for name in NAMES:
        assert verify_dataset(out / "datasets" / name).ok
        assert not (out / "datasets" / name / INCOMPLETE).exists()

    third = run_plan(plan, out, workers=1, progress=False)
    assert (third.computed, third.skipped, third.cluster_seconds) == (0, 5, 0.0)  # no cluster

    # A damaged file: only its frame is computed again.
    damaged = out / "datasets" / "tiny" / "gt" / "000001" / "depth.exr"
    damaged.write_bytes(b"damaged")
    fourth = run_plan(plan, out, client=client, progress=False)
    assert (fourth.computed, fourth.skipped, fourth.exit_status) == (1, 4, 0)
    assert verify_dataset(out / "datasets" / "tiny").ok


def test_a_failing_frame_is_reported_and_the_others_finish(tmp_path, client):
    text = 'retries = 0\n[[dataset]]\nrecipe = "tiny"\n[[relight]]\ndataset = "tiny"\n'
    plan = load_plan(write_plan(tmp_path, text))
    out = tmp_path / "out"
    root = out / "datasets" / "tiny"
    blocker = root / "frames" / "000001" / "cam_00.png"
    blocker.mkdir(parents=True)  # frame 1 cannot write its first image
    lines = []
    result = run_plan(plan, out, client=client, progress=False, echo=lines.append)
    assert (result.computed, result.exit_status, result.blocked) == (2, 1, 3)
    assert result.incomplete == ("datasets/tiny", "relit/tiny-own-fast")
    assert [(f.output, f.frame) for f in result.failed] == [("datasets/tiny", 1)]
    assert isinstance(result.failed[0], TaskFailure)
    assert result.failed[0].error.startswith("IsADirectoryError")
    assert any("datasets/tiny frame 1: IsADirectoryError" in line for line in lines)
    assert not (root / MANIFEST).exists()
    with pytest.raises(DatasetError, match="not a finished hullsplat data set"):
        verify_dataset(root)
    note = json.loads((root / INCOMPLETE).read_text())
    assert note["missing_frames"] == [1] and note["failed"]["1"].startswith("IsADirectoryError")
    assert sorted(p.name for p in (out / STATE_DIR / "datasets" / "tiny").iterdir()) == [
        "000000.json",
        "000002.json",
    ]

    relit = out / "relit" / "tiny-own-fast"  # waits for its data set, and says so
    waiting = json.loads((relit / INCOMPLETE).read_text())
    assert (waiting["waiting_for"], waiting["missing_frames"]) == (["datasets/tiny"], [0, 1, 2])
    assert not (relit / MANIFEST).exists()

    blocker.rmdir()
    again = run_plan(plan, out, client=client, progress=False)
    assert (again.computed, again.skipped, again.blocked, again.exit_status) == (1 + 3, 2, 0, 0)
    for folder in (root, relit):
        assert verify_dataset(folder).ok and not (folder / INCOMPLETE).exists()
    last = run_plan(plan, out, workers=1, progress=False)
    assert (last.computed, last.skipped, last.cluster_seconds) == (0, 6, 0.0)


# ------------------------------------------------- an external Dask cluster
def _wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


@contextlib.contextmanager
def _external_cluster(folder: Path, n_workers: int):
    """``dask scheduler`` and ``n_workers`` ``dask worker`` processes on 127.0.0.1, random ports."""
    dask_cli = str(Path(sys.executable).parent / "dask")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    procs: list[subprocess.Popen] = []
    logs = []

    def start(args, name):
        log = open(folder / f"{name}.log", "wb")  # noqa: SIM115 - closed in the finally
        logs.append(log)
        procs.append(
            subprocess.Popen(args, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
        )
        return procs[-1]

    sched_file = folder / "scheduler.json"
    try:
        start(
            [
                dask_cli,
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(sched_file),
            ],
            "scheduler",
        )
        _wait_for(
            lambda: sched_file.is_file() and sched_file.stat().st_size > 0, 30, "the scheduler"
        )
        address = json.loads(sched_file.read_text())["address"]
        workers = [
            start(
                [
                    dask_cli,
                    "worker",
                    address,
                    "--nthreads",
                    "1",
                    "--no-nanny",
                    "--no-dashboard",
                    "--host",
                    "127.0.0.1",
                    "--memory-limit",
                    "0",
                    "--death-timeout",
                    "20",
                    "--name",
                    f"w{i}",
                    "--local-directory",
                    str(folder / f"w{i}"),
                ],
                f"worker{i}",
            )
            for i in range(n_workers)
        ]
        yield address, workers
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for log in logs:
            log.close()


def _start_client(plan: Path, out: Path, address: str) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hullsplat",
            "regenerate",
            str(plan),
            "--out",
            str(out),
            "--scheduler",
            address,
            "--quiet",
        ],
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.slow
def test_external_cluster_survives_a_killed_client_and_a_killed_worker(tmp_path):
    from distributed import Client

    frames = 24
    plan = write_plan(
        tmp_path,
        f'[[dataset]]\nrecipe = "tiny"\noverrides = {{ num_frames = {frames}, fps = 24.0, rig.width = 160, rig.height = 160 }}\n',
    )
    out = tmp_path / "out"
    root = out / "datasets" / "tiny"
    records = out / STATE_DIR / "datasets" / "tiny"

    def n_records() -> int:
        return len(list(records.glob("0*.json"))) if records.is_dir() else 0

    with _external_cluster(tmp_path, 2) as (address, workers):
        # 1. The client is killed mid-run.
        cli = _start_client(plan, out, address)
        _wait_for(lambda: n_records() >= 3 or cli.poll() is not None, 45, "3 finished frames")
        cli.kill()
        _, stderr = cli.communicate(timeout=10)
        done_at_kill = n_records()
        assert 3 <= done_at_kill < frames, f"the client was not stopped mid-run: {stderr}"
        assert not (root / MANIFEST).exists()

        # 2. The rerun finishes the rest; a worker busy with a frame is killed meanwhile.
        cli = _start_client(plan, out, address)
        with Client(address, timeout=10, set_as_default=False) as watcher:

            def busy_worker():
                if n_records() < done_at_kill + 2:
                    return None
                info = watcher.scheduler_info(n_workers=-1)["workers"]
                busy = [a for a, keys in watcher.processing().items() if keys and a in info]
                return info[busy[0]]["name"] if busy else None

            name = _wait_for(busy_worker, 45, "a worker busy with a frame")
            victim = workers[int(name[1:])]  # started as --name w0, w1
            left_at_kill = frames - n_records()
            victim.send_signal(signal.SIGKILL)
            victim.wait(timeout=10)
        stdout, stderr = cli.communicate(timeout=60)
        assert cli.returncode == 0, stderr
        assert left_at_kill > 0, "the worker was killed after the run's last frame"

    computed, skipped = map(int, re.search(r"(\d+) computed, (\d+) skipped", stdout).groups())
    assert computed + skipped == frames
    assert skipped >= done_at_kill  # nothing finished before the client died was redone
    assert verify_dataset(root).ok
    listed = set(read_manifest(root)["files"]) | {MANIFEST}
    assert set(disk_hashes(root)) == listed  # no partial, temporary or duplicate files
    assert not [p for p in out.rglob("*") if ".tmp" in p.name]
    assert n_records() == frames
