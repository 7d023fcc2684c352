"""``hullsplat bench coldstart``'s parts, without the multi-minute cold start itself:
the first frame's time from ``timings.json``, the step runner and its errors, the clone,
the step's environment, and the command line (``bench all`` leaves coldstart out)."""

import json
import subprocess
import sys
import types
from pathlib import Path

import pytest
from hullsplat.tools import bench_coldstart as cs
from hullsplat.tools import cli
from hullsplat.tools.bench import STAGES, Bench


def _timings(tmp_path, body):
    path = tmp_path / "timings.json"
    path.write_text(json.dumps(body))
    return path


# ------------------------------------------------------------------------- first frame
def test_first_frame_is_the_time_from_launch_to_the_first_relit_frame(tmp_path):
    warmup = {
        "first_frame_s": 1.5,  # the run's own figure (from its start): not the one reported
        "first_frame_unix": 1_000_012.25,
        "steady_fps": 7.5,
        "steady_frames": 40,
    }
    path = _timings(tmp_path, {"frames": [], "warmup": warmup})
    got = cs.first_frame(path, launch_unix=1_000_000.0)
    assert got.first_frame_s == pytest.approx(12.25)
    assert (got.steady_fps, got.steady_frames, got.note) == (7.5, 40, "")


def test_first_frame_without_warmup_is_none_and_says_why(tmp_path):
    path = _timings(tmp_path, {"frames": [], "wall_s": 30.0})
    got = cs.first_frame(path, launch_unix=1_000_000.0)
    assert got.first_frame_s is None and got.steady_fps is None
    assert '"warmup"' in got.note and "timings.json" in got.note


@pytest.mark.parametrize(
    "body, words",
    [
        ({"warmup": [1, 2]}, '"warmup": expected an object, got list'),
        ({"warmup": {"steady_fps": 3.0}}, 'first_frame_unix": expected a time'),
        ({"warmup": {"first_frame_unix": "soon"}}, "got 'soon'"),
        ({"warmup": {"first_frame_unix": float("nan")}}, "got nan"),
        ({"warmup": {"first_frame_unix": 999_999.0}}, "before the launch"),
        ([1, 2, 3], "expected a JSON object, got list"),
    ],
)
def test_first_frame_rejects_timings_it_cannot_read(tmp_path, body, words):
    path = _timings(tmp_path, body)
    with pytest.raises(ValueError, match="timings.json") as e:
        cs.first_frame(path, launch_unix=1_000_000.0)
    assert words in str(e.value)


def test_first_frame_names_a_missing_or_broken_file(tmp_path):
    with pytest.raises(ValueError, match=r"timings.json: not found"):
        cs.first_frame(tmp_path / "timings.json", 0.0)
    (tmp_path / "timings.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"timings.json: not valid JSON"):
        cs.first_frame(tmp_path / "timings.json", 0.0)


# ------------------------------------------------------------------------- step runner
def test_a_step_is_timed_and_its_output_logged(tmp_path):
    lines = []
    log = tmp_path / "logs" / "hello.log"
    cmd = [
        sys.executable,
        "-c",
        "import time; print('hello from the step', flush=True); time.sleep(0.5)",
    ]
    step = cs.run_step(
        "hello",
        cmd,
        cwd=tmp_path,
        env=cs.step_env(None),
        log=log,
        echo=lines.append,
        progress_s=0.05,
    )
    assert step.name == "hello" and step.log == log
    assert 0.5 <= step.seconds < 30
    assert "hello from the step" in log.read_text()
    assert lines[0].startswith("   hello: ") and str(log) in lines[0]
    assert any("hello from the step" in line for line in lines[1:])  # progress: latest line


def test_a_failing_step_names_itself_its_status_and_its_last_lines(tmp_path):
    log = tmp_path / "bad.log"
    code = (
        "import sys\nfor i in range(50): print(f'line {i}')\nprint('boom: it broke'); sys.exit(3)"
    )
    with pytest.raises(cs.StepError) as e:
        cs.run_step(
            "demo",
            [sys.executable, "-c", code],
            cwd=tmp_path,
            env=cs.step_env(None),
            log=log,
            echo=lambda _: None,
        )
    msg = str(e.value)
    assert "coldstart step 'demo'" in msg and "exit status 3" in msg and str(log) in msg
    assert "boom: it broke" in msg and "line 49" in msg
    assert "line 10\n" not in msg  # the last lines only (TAIL_LINES)


def test_a_step_past_its_time_is_stopped_with_its_children(tmp_path):
    code = (
        "import subprocess, sys, time\n"
        "child = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])\n"
        "print('child', child.pid, flush=True); time.sleep(60)"
    )
    log = tmp_path / "slow.log"
    with pytest.raises(cs.StepError, match=r"(?s)'slow'.*still running after 1 s, stopped"):
        cs.run_step(
            "slow",
            [sys.executable, "-c", code],
            cwd=tmp_path,
            env=cs.step_env(None),
            log=log,
            echo=lambda _: None,
            timeout_s=1.0,
            progress_s=0.2,
        )
    pid = int(log.read_text().split()[1])
    # the grandchild got SIGTERM with its process group; wait for it to be reaped
    for _ in range(100):
        state = subprocess.run(["ps", "-o", "stat=", "-p", str(pid)], capture_output=True)
        if not state.stdout.strip() or state.stdout.strip().startswith(b"Z"):
            break
        subprocess.run(["sleep", "0.05"])
    else:
        pytest.fail(f"the step's child {pid} is still running")


def test_a_command_that_cannot_start_is_a_step_error(tmp_path):
    with pytest.raises(cs.StepError, match=r"'install'.*cannot be started"):
        cs.run_step(
            "install",
            [str(tmp_path / "no-such-make")],
            cwd=tmp_path,
            env=cs.step_env(None),
            log=tmp_path / "x.log",
            echo=lambda _: None,
        )


# -------------------------------------------------------------- environment and clone
def test_step_env_sets_both_kernel_caches_and_leaves_this_venv(tmp_path):
    base = {
        "PATH": f"/some/venv/bin:{sys.prefix}/bin:/usr/bin",
        "VIRTUAL_ENV": "/some/venv",
        "HULLSPLAT_KERNEL_CACHE": "/old/cache",
        "HOME": "/home/x",
    }
    env = cs.step_env(tmp_path / "k", base)
    assert env["HULLSPLAT_KERNEL_CACHE"] == env["NUMBA_CACHE_DIR"] == str(tmp_path / "k")
    assert "VIRTUAL_ENV" not in env and env["HOME"] == "/home/x"
    assert "/some/venv/bin" not in env["PATH"].split(":") and "/usr/bin" in env["PATH"]
    if sys.prefix != sys.base_prefix:
        assert f"{sys.prefix}/bin" not in env["PATH"].split(":")
    assert cs.step_env(None, base)["HULLSPLAT_KERNEL_CACHE"] == "/old/cache"


def _git(*args, cwd):
    subprocess.run(
        ["git", "-c", "user.name=t", "-c", "user.email=t@t", *args],
        cwd=cwd,
        check=True,
        capture_output=True,
    )


def test_clone_takes_the_last_commit_and_links_the_real_data_beside_it(tmp_path, monkeypatch):
    monkeypatch.delenv("HULLSPLAT_REAL_DATA", raising=False)
    root = tmp_path / "work" / "main"
    real = tmp_path / "work" / "shared" / "data" / "real"
    real.mkdir(parents=True)
    root.mkdir()
    _git("init", "-q", cwd=root)
    (root / "a.txt").write_text("committed")
    _git("add", "a.txt", cwd=root)
    _git("commit", "-q", "-m", "one", cwd=root)
    (root / "a.txt").write_text("work in progress")  # not in the clone
    dest = tmp_path / "tmp" / "clone"
    commit = cs.clone(root, dest)
    assert len(commit) == 40
    assert (dest / "a.txt").read_text() == "committed"
    link = tmp_path / "tmp" / "shared" / "data" / "real"
    assert link.is_symlink() and link.resolve() == real.resolve()
    cs.clone(root, tmp_path / "tmp" / "clone-tests")  # the link is kept


def test_clone_of_a_folder_that_is_no_checkout_says_so(tmp_path):
    with pytest.raises(ValueError, match="not a git checkout"):
        cs.clone(tmp_path, tmp_path / "clone")


# ------------------------------------------------------------------------ command line
@pytest.fixture
def fake_benches(monkeypatch):
    """Every ``hullsplat.tools.bench_*`` module replaced by one that records its call."""
    calls = []
    real_import = cli.importlib.import_module

    def fake_import(name, *args):
        if not name.startswith("hullsplat.tools.bench_"):
            return real_import(name, *args)
        stage = name.rpartition("bench_")[2]
        return types.SimpleNamespace(run=lambda bench, **kw: calls.append((stage, kw)))

    monkeypatch.setattr(cli.importlib, "import_module", fake_import)
    return calls


def test_bench_all_leaves_coldstart_out(fake_benches):
    assert "coldstart" not in STAGES and "coldstart" in cli.SLOW_STAGES
    assert cli.main(["bench", "all", "--quick"]) == 0
    assert [stage for stage, _ in fake_benches] == list(STAGES)


def test_bench_coldstart_passes_its_options(fake_benches):
    assert cli.main(["bench", "coldstart", "--with-tests", "--keep"]) == 0
    assert fake_benches == [("coldstart", {"quick": False, "with_tests": True, "keep": True})]
    fake_benches.clear()
    assert cli.main(["bench", "coldstart"]) == 0
    assert fake_benches == [("coldstart", {"quick": False, "with_tests": False, "keep": False})]


def test_coldstart_options_on_another_stage_are_an_error(fake_benches, capsys):
    assert cli.main(["bench", "hull", "--with-tests"]) == 2
    assert "--with-tests, --keep: only with bench coldstart" in capsys.readouterr().err
    assert fake_benches == []


def test_the_real_module_is_found_by_the_bench_command():
    import importlib

    module = importlib.import_module("hullsplat.tools.bench_coldstart")
    assert callable(module.run) and module.repo_root() == cs.repo_root()
    assert (cs.repo_root() / "tools" / "bench_coldstart.py").is_file()


# ------------------------------------------------------------------ the steps in order
@pytest.fixture
def fake_steps(tmp_path, monkeypatch):
    """run() with clone and run_step replaced: records each step's command and cache."""
    seen = []
    tmp = tmp_path / "t"

    def mkdtemp(prefix=""):
        tmp.mkdir()
        return str(tmp)

    def fake_clone(root, dest):
        dest.mkdir(parents=True)
        return "0" * 40

    def fake_step(name, cmd, *, cwd, env, log, echo, timeout_s):
        cache = env.get("HULLSPLAT_KERNEL_CACHE")
        empty = cache is not None and not any(Path(cache).iterdir())
        seen.append((name, list(cmd), cwd, cache, empty))
        if cache:
            (Path(cache) / f"{name}.nbi").write_text("compiled")  # the step fills its cache
        launch = 1_000_000.0
        if name == "first_frame":
            out = Path(cmd[cmd.index("--out") + 1])
            out.mkdir()
            warmup = {"first_frame_unix": launch + 9.0, "steady_fps": 6.0, "steady_frames": 40}
            (out / "timings.json").write_text(json.dumps({"warmup": warmup}))
        if name == "warm_demo" and fail_at == "warm_demo":
            raise cs.StepError("coldstart step 'warm_demo': make demo: exit status 2")
        return cs.Step(name, 10.0 + len(seen), launch, log)

    fail_at = None
    # as a user's shell would be (make test inside this bench sets them for its clone)
    monkeypatch.delenv("HULLSPLAT_KERNEL_CACHE", raising=False)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setattr(cs.tempfile, "mkdtemp", mkdtemp)
    monkeypatch.setattr(cs, "clone", fake_clone)
    monkeypatch.setattr(cs, "run_step", fake_step)

    def set_fail(step):
        nonlocal fail_at
        fail_at = step

    return types.SimpleNamespace(seen=seen, tmp=tmp, fail=set_fail)


def test_run_times_the_steps_with_the_caches_the_brief_asks_for(fake_steps):
    lines = []
    bench = Bench(quick=True, echo=lines.append)
    cs.run(bench, quick=True, with_tests=True)
    names = [s[0] for s in fake_steps.seen]
    assert names == ["install", "demo", "first_frame", "warm_demo", "test"]
    caches = {s[0]: (s[3], s[4]) for s in fake_steps.seen}
    assert caches["install"][0] is None or "kernels" not in caches["install"][0]
    assert caches["demo"][1] and caches["first_frame"][1] and caches["test"][1]  # empty
    assert caches["warm_demo"] == (caches["demo"][0], False)  # the demo's, filled
    assert len({caches[n][0] for n in ("demo", "first_frame", "test")}) == 3
    assert fake_steps.seen[4][2] != fake_steps.seen[0][2]  # the tests in a second clone
    ff = fake_steps.seen[2][1]
    assert ff[0].endswith(".venv/bin/hullsplat") and ff[1] == "run"
    assert ff[2].endswith("out/demo/dataset")
    assert bench.metrics == {
        "coldstart/install_s": 11.0,
        "coldstart/demo_s": 12.0,
        "coldstart/first_frame_s": 9.0,
        "coldstart/steady_fps": 6.0,
        "coldstart/first_run_s": 13.0,
        "coldstart/warm_demo_s": 14.0,
        "coldstart/test_s": 15.0,
    }
    assert any(line.startswith("coldstart/first_frame_s") for line in lines)
    assert not fake_steps.tmp.exists()  # cleaned up


def test_a_failed_step_still_cleans_up_unless_kept(fake_steps):
    fake_steps.fail("warm_demo")
    bench = Bench(quick=True, echo=lambda _: None)
    with pytest.raises(cs.StepError, match="warm_demo"):
        cs.run(bench, quick=True)
    assert not fake_steps.tmp.exists()
    assert "coldstart/demo_s" in bench.metrics and "coldstart/warm_demo_s" not in bench.metrics


def test_keep_keeps_the_temporary_folder(fake_steps):
    lines = []
    cs.run(Bench(quick=True, echo=lines.append), quick=True, keep=True)
    assert fake_steps.tmp.is_dir() and any(str(fake_steps.tmp) in line for line in lines)
