"""``hullsplat run``'s outputs commit or do not exist: staging, run.json, guards, the lock,
and ``generate --overwrite`` keeping the old data set valid (issue 22).

In-process cases on the tiny data set (conftest.py); the kill -9 and disk-full cases, which
need a child process, are in test_run_faults.py.
"""

import errno
import json
import os
import shutil

import pytest
from hullsplat.hull.dataset import MANIFEST, image_path, sha256_file, verify_dataset
from hullsplat.tools.cli import main
from hullsplat.tools.outputs import INCOMPLETE, RUN_MANIFEST, RunLock, RunOutput

RUN = ["--quiet", "--workers", "1"]


def tree(folder) -> dict[str, str]:
    """sha256 of every file under ``folder`` (hidden ones too), by relative path."""
    return {
        p.relative_to(folder).as_posix(): sha256_file(p)
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def beside(out) -> list[str]:
    """What a run left beside ``out`` (its lock, staging folders, an old output)."""
    return sorted(p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}."))


def one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.fixture(scope="module")
def good(tiny, tmp_path_factory):
    """A finished run of the tiny data set with EXR frames, and its files' hashes."""
    out = tmp_path_factory.mktemp("good") / "out"
    assert main(["run", str(tiny), "--out", str(out), "--exr", *RUN]) == 0
    return out, tree(out)


def copy_of(good, tmp_path):
    out, hashes = good
    dest = tmp_path / "out"
    shutil.copytree(out, dest)
    return dest, hashes


# ----------------------------------------------------------------------- what a run writes
def test_a_run_lists_what_it_wrote_in_run_json_and_leaves_nothing_beside(good, tiny):
    out, hashes = good
    body = json.loads((out / RUN_MANIFEST).read_text())
    assert body["schema"] == "hullsplat.run/1"
    assert body["frames"] == 3 and body["exr"] is True
    assert body["dataset"] == str(tiny.resolve())
    listed = {rel: f["sha256"] for rel, f in body["files"].items()}
    assert listed == {rel: h for rel, h in hashes.items() if rel != RUN_MANIFEST}
    assert set(listed) == {
        "relit.mp4",
        "report.html",
        "timings.json",
        "frames/000000.exr",
        "frames/000001.exr",
        "frames/000002.exr",
    }
    assert all(f["bytes"] == (out / rel).stat().st_size for rel, f in body["files"].items())
    assert not (out / INCOMPLETE).exists()
    assert beside(out) == []  # no lock, no staging folder, no old output


def test_a_rerun_with_fewer_frames_leaves_no_stale_frames(good, tiny, tmp_path):
    out, _ = copy_of(good, tmp_path)
    argv = ["run", str(tiny), "--out", str(out), "--frames", "1", *RUN]
    assert main([*argv, "--exr"]) == 0
    assert sorted(p.name for p in (out / "frames").iterdir()) == ["000000.exr"]
    assert json.loads((out / RUN_MANIFEST).read_text())["frames"] == 1
    assert main(argv) == 0  # without --exr: no frames/ at all
    assert not (out / "frames").exists()
    assert beside(out) == []


def broken_copy(tiny, tmp_path):
    """The tiny data set with frame 1's first image cut short (frame 0 relights)."""
    broken = tmp_path / "broken"
    shutil.copytree(tiny, broken)
    (broken / image_path(1, 0)).write_bytes((broken / image_path(1, 0)).read_bytes()[:100])
    return broken


def test_a_failed_rerun_leaves_the_previous_output_whole(good, tiny, tmp_path, capsys):
    out, hashes = copy_of(good, tmp_path)
    broken = broken_copy(tiny, tmp_path)
    capsys.readouterr()
    rc = main(["run", str(broken), "--out", str(out), "--exr", "--mode", "quality", *RUN])
    assert rc == 2
    line = one_line(capsys)
    assert "cam_00.png" in line, line
    assert tree(out) == hashes  # frame 0 was relit in quality mode, but not here
    assert beside(out) == []  # the staging folder and the lock are gone


def test_a_failed_first_run_leaves_no_folder(tiny, tmp_path, capsys):
    broken = broken_copy(tiny, tmp_path)
    out = tmp_path / "new" / "deeper" / "out"
    assert main(["run", str(broken), "--out", str(out), "--exr", *RUN]) == 2
    assert "cam_00.png" in one_line(capsys)
    assert not (tmp_path / "new").exists()  # the folders made for it went too


def test_the_chosen_view_is_written_with_the_outputs(tiny, tmp_path):
    out = tmp_path / "out"
    rc = main(["run", str(tiny), "--out", str(out), "--virtual-camera", "cam_01", "--frames", "1"])
    assert rc == 0
    body = json.loads((out / RUN_MANIFEST).read_text())
    assert "virtual_camera.json" in body["files"]
    assert json.loads((out / "virtual_camera.json").read_text())["width"] == 128
    # a rerun with the data set's own view: no stale camera file
    assert main(["run", str(tiny), "--out", str(out), "--frames", "1", *RUN]) == 0
    assert not (out / "virtual_camera.json").exists()


def test_a_data_set_inside_the_output_is_kept_as_the_demo_has_it(tiny, tmp_path):
    """``hullsplat demo`` keeps its data set in ``OUT/dataset``: the run's swap carries it
    into the new output (hard links), valid, and a rerun replaces only the run's files."""
    from hullsplat.tools.relight import run_dataset

    out = tmp_path / "demo"
    shutil.copytree(tiny, out / "dataset")
    before = tree(out / "dataset")
    for frames in (2, 1):
        summary = run_dataset(out / "dataset", out, frames=frames, progress=False)
        assert summary.out == out and summary.frames == frames
        assert tree(out / "dataset") == before and verify_dataset(out / "dataset").ok
        body = json.loads((out / RUN_MANIFEST).read_text())
        assert not any(rel.startswith("dataset/") for rel in body["files"])
    assert (out / "dataset" / MANIFEST).stat().st_nlink == 1  # the old folder's links went
    assert beside(out) == []


# --------------------------------------------------------------------------------- guards
def test_a_folder_with_files_no_run_wrote_is_refused_unless_overwrite(tiny, tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "report.html").write_text("<p>my own report</p>")
    (out / "relit.mp4").write_bytes(b"my own video")
    (out / "notes").mkdir()
    (out / "notes" / "todo.txt").write_text("keep me")
    before = tree(out)
    assert main(["run", str(tiny), "--out", str(out), "--frames", "1", *RUN]) == 2
    line = one_line(capsys)
    assert f"--out: {out}: holds files hullsplat run did not write" in line, line
    assert "(e.g. 'relit.mp4')" in line and "--overwrite" in line, line
    assert tree(out) == before and beside(out) == []
    # --overwrite: the run's own names replaced, the rest kept
    args = ["run", str(tiny), "--out", str(out), "--frames", "1", "--overwrite", *RUN]
    assert main(args) == 0
    assert (out / "notes" / "todo.txt").read_text() == "keep me"
    assert (out / "report.html").read_text() != "<p>my own report</p>"
    body = json.loads((out / RUN_MANIFEST).read_text())
    assert "notes/todo.txt" not in body["files"]  # still not the run's


@pytest.mark.parametrize(
    "where, match",
    [
        ("root", "a file system's root"),
        ("home", "is the home folder"),
        ("above_home", "or holds it"),
        ("cwd", "is the current folder"),
        ("dataset", "is the input"),
        ("inside_dataset", "or inside it"),
        ("around_dataset", "holds the input"),
        ("file", "exists and is not a folder"),
    ],
)
def test_run_refuses_outputs_it_must_not_replace(tiny, tmp_path, monkeypatch, capsys, where, match):
    home = tmp_path / "users" / "me"
    home.mkdir(parents=True)
    monkeypatch.setenv("HOME", str(home))
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    dataset = tiny
    if where == "around_dataset":
        dataset = tmp_path / "around" / "ds"
        shutil.copytree(tiny, dataset)
    out = {
        "root": "/",
        "home": str(home),
        "above_home": str(home.parent),
        "cwd": ".",
        "dataset": str(tiny),
        "inside_dataset": str(tiny / "relit"),
        "around_dataset": str(tmp_path / "around"),
        "file": str(tmp_path / "a_file"),
    }[where]
    (tmp_path / "a_file").write_text("x")
    before = tree(tmp_path)
    assert main(["run", str(dataset), "--out", out, "--overwrite", "--frames", "1", *RUN]) == 2
    line = one_line(capsys)
    assert line.startswith("hullsplat: error: --out: ") and match in line, line
    assert tree(tmp_path) == before


def test_follow_refuses_its_own_folder_too(tiny, capsys):
    assert main(["run", str(tiny), "--follow", "--out", str(tiny / "o"), "--quiet"]) == 2
    assert "is the input" in one_line(capsys)
    assert not (tiny / "o").exists()


# ----------------------------------------------------------------------------------- lock
def test_a_second_run_into_the_same_folder_is_refused_naming_the_first(tiny, tmp_path, capsys):
    out = tmp_path / "out"
    with RunOutput(out, inputs=[tiny]) as first:  # a run of this process holds the lock
        assert main(["run", str(tiny), "--out", str(out), "--frames", "1", *RUN]) == 2
        line = one_line(capsys)
        assert f"another hullsplat run (pid {os.getpid()}, started " in line, line
        assert f".{out.name}.lock" in line
        assert first.root.is_dir() and (first.root / INCOMPLETE).is_file()
    assert not out.exists() and beside(out) == []  # the holder left without a commit


def test_a_stale_lock_and_leftovers_of_a_killed_run_are_taken_over(tiny, tmp_path):
    out = tmp_path / "out"
    lock = tmp_path / ".out.lock"
    # what a killed run leaves: its lock (a pid that is not running) and its staging folder
    lock.write_text(json.dumps({"pid": 2**22 + 12345, "started": "yesterday"}))
    staging = tmp_path / ".out.run-deadbeef"
    (staging / "frames").mkdir(parents=True)
    (staging / INCOMPLETE).write_text("{}")
    (staging / "frames" / "000000.exr").write_bytes(b"half")
    assert main(["run", str(tiny), "--out", str(out), "--frames", "1", *RUN]) == 0
    assert (out / RUN_MANIFEST).is_file()
    assert beside(out) == []


def test_the_lock_refuses_while_held_and_is_free_after(tmp_path):
    out = tmp_path / "out"
    a = RunLock(out).acquire()
    with pytest.raises(OSError, match=rf"another hullsplat run \(pid {os.getpid()}, started"):
        RunLock(out).acquire()
    body = json.loads(a.path.read_text())
    assert body["pid"] == os.getpid() and body["out"] == str(out)
    a.release()
    assert not a.path.exists()
    b = RunLock(out).acquire()
    assert b.stale is None
    b.release()


def test_the_lock_without_flock_uses_the_pid_in_the_file(tmp_path, monkeypatch):
    import fcntl

    def no_flock(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_flock)
    out = tmp_path / "out"
    a = RunLock(out).acquire()
    with pytest.raises(OSError, match=rf"another hullsplat run \(pid {os.getpid()}, started"):
        RunLock(out).acquire()  # this process runs: the lock is held
    a.release()
    a.path.write_text(json.dumps({"pid": 2**22 + 12345, "started": "yesterday"}))
    b = RunLock(out).acquire()  # a pid that does not run: taken over
    assert b.stale == {"pid": 2**22 + 12345, "started": "yesterday"}
    assert json.loads(b.path.read_text())["pid"] == os.getpid()
    b.release()


def test_a_swap_cut_short_is_put_back_by_the_next_run(good, tiny, tmp_path):
    """Where the system cannot exchange two folders at once, the old output is renamed
    aside first; a run killed between the two renames leaves it there, and the next run
    puts it back before anything else."""
    out, hashes = copy_of(good, tmp_path)
    aside = tmp_path / ".out.replaced-99999"
    os.rename(out, aside)
    with RunOutput(out, inputs=[tiny]) as o:
        assert tree(out) == hashes  # back, before the run writes anything
        assert o.existed
    assert tree(out) == hashes and beside(out) == []


# ----------------------------------------------------------------------------- disk full
@pytest.mark.parametrize(
    "target",
    ["frames/000001.exr", "relit.mp4", "report.html", "timings.json", "run.json", "incomplete"],
)
def test_a_full_disk_at_any_output_is_one_line_and_leaves_the_output(
    good, tiny, tmp_path, monkeypatch, capsys, target
):
    """Every output goes to its name by ``os.replace`` (atomic writes): a full disk there
    stands for one anywhere in the file. The subprocess cases with a real file-size limit
    are in test_run_faults.py."""
    out, hashes = copy_of(good, tmp_path)
    real = os.replace

    def replace(src, dst, *a, **kw):
        name = os.fspath(dst)
        if name.endswith("/" + (INCOMPLETE if target == "incomplete" else target)):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(src, dst, *a, **kw)

    monkeypatch.setattr(os, "replace", replace)
    capsys.readouterr()
    rc = main(["run", str(tiny), "--out", str(out), "--exr", "--set", "lights=16", *RUN])
    monkeypatch.setattr(os, "replace", real)
    assert rc == 2
    line = one_line(capsys)
    tail = f": cannot write it (No space left on device); {out} is left as it was"
    if target == "incomplete":  # the staging folder's marker, named where it was
        assert line.startswith(f"hullsplat: error: {tmp_path}/.out.run-"), line
        assert line.endswith(f"/{INCOMPLETE}{tail}"), line
    else:
        assert line == f"hullsplat: error: {out / target}{tail}"
    assert tree(out) == hashes
    assert beside(out) == []


# ------------------------------------------------------------------ generate --overwrite
def test_generate_overwrite_keeps_the_old_data_set_valid_until_the_new_one_is_done(
    tiny, tmp_path, monkeypatch
):
    import hullsplat.datasets_synth.generate as generate
    from hullsplat.datasets_synth.recipe import load_recipe

    root = tmp_path / "ds"
    shutil.copytree(tiny, root)
    (root / "my_notes.txt").write_text("mine")
    before = tree(root)
    real = generate.generate_frame
    seen = []

    def frame(recipe, f, writer):
        seen.append(writer.root)
        assert verify_dataset(root).ok  # while the new one is written, the old one is whole
        if f == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(recipe, f, writer)

    monkeypatch.setattr(generate, "generate_frame", frame)
    with pytest.raises(OSError, match="No space left"):
        generate.generate(load_recipe("tiny"), root, overwrite=True, progress=False)
    assert tree(root) == before
    assert seen[0].parent == tmp_path and seen[0].name.startswith(".ds.writing-")
    assert beside(root) == []  # the staging folder went
    monkeypatch.setattr(generate, "generate_frame", real)
    generate.generate(load_recipe("tiny"), root, overwrite=True, progress=False)
    assert verify_dataset(root).ok
    assert (root / "my_notes.txt").read_text() == "mine"  # a user's own file is kept
    assert tree(root) == before  # the same recipe: the same bytes
    assert beside(root) == []


# ------------------------------------------------------------------- the shared helpers
@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "two renames"])
def test_swap_into_place_replaces_a_folder_whole(tmp_path, monkeypatch, exchange):
    import sys

    import hullsplat.hull.dataset as d

    if exchange and not (sys.platform.startswith("linux") and d._renameat2() is not None):
        pytest.skip("no renameat2 here")
    if not exchange:
        monkeypatch.setattr(d, "_exchange", lambda a, b: False)
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    new, _ = d.make_staging_folder(out, "test")
    assert new.parent == tmp_path and new.name.startswith(".out.test-")
    (new / "new.txt").write_text("new")
    d.swap_into_place(new, out)
    assert sorted(os.listdir(out)) == ["new.txt"]
    assert sorted(os.listdir(tmp_path)) == ["out"]


def test_carry_over_links_what_is_not_the_writers_own(tmp_path):
    from hullsplat.hull.dataset import carry_over

    old, new = tmp_path / "old", tmp_path / "new"
    (old / "sub").mkdir(parents=True)
    (old / "empty").mkdir()
    (old / "mine.txt").write_text("mine")
    (old / "sub" / "deep.txt").write_text("deep")
    (old / "report.html").write_text("the old run's")
    (old / "relit.mp4").write_text("a user's, replaced by the new one")
    (old / ".relit.abc.tmp.mp4").write_text("an interrupted write")
    (old / "link").symlink_to("mine.txt")
    new.mkdir()
    (new / "relit.mp4").write_text("new")
    carried = carry_over(old, new, {"report.html"})
    assert carried == ["link", "mine.txt", "sub/deep.txt"]
    assert (new / "empty").is_dir() and (new / "link").is_symlink()
    assert (new / "relit.mp4").read_text() == "new" and not (new / "report.html").exists()
    assert (new / "mine.txt").stat().st_ino == (old / "mine.txt").stat().st_ino  # a hard link
    assert (old / "report.html").exists()  # the old folder is not changed
