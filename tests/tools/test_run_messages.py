"""One line naming the file, for the inputs issue 22 found unclear: a settings file that is
not text, a folder or a loop of symbolic links where a file belongs, a data set under a
name that is not UTF-8 (relit, not refused), and the progress bar not redrawn after an
error."""

import errno
import os
import re
import shutil
import sys

import pytest
from hullsplat.tools.cli import main

from hullsplat.fsio import imread, native, why_not_a_file

RUN = ["--quiet", "--workers", "1"]


def one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


# ---------------------------------------------------------------------- why_not_a_file
def test_why_not_a_file_names_folders_loops_and_broken_links(tmp_path):
    (tmp_path / "f").write_text("x")
    (tmp_path / "d").mkdir()
    (tmp_path / "a").symlink_to("b")
    (tmp_path / "b").symlink_to("a")
    (tmp_path / "gone").symlink_to("nowhere")
    assert why_not_a_file(tmp_path / "f") == ""
    assert why_not_a_file(tmp_path / "d", "recipe") == "expected a recipe, got a folder"
    assert why_not_a_file(tmp_path / "a") == "a loop of symbolic links, not a file"
    assert why_not_a_file(tmp_path / "gone") == (
        "a symbolic link to nowhere, which does not exist (file not found)"
    )
    assert why_not_a_file(tmp_path / "none", "plan file") == "plan file not found"
    assert why_not_a_file(tmp_path / "f" / "under") == "file not found"


@pytest.mark.parametrize("kind", ["folder", "loop"])
def test_a_settings_file_that_is_a_folder_or_a_loop_is_named_so(tiny, tmp_path, capsys, kind):
    config = tmp_path / "s.toml"
    if kind == "folder":
        config.mkdir()
    else:
        config.symlink_to(tmp_path / "t.toml")
        (tmp_path / "t.toml").symlink_to(config)
    out = tmp_path / "out"
    assert main(["run", str(tiny), "--out", str(out), "--config", str(config), *RUN]) == 2
    want = "expected a settings file, got a folder" if kind == "folder" else "a loop of symbolic"
    assert one_line(capsys).startswith(f"hullsplat: error: {config}: {want}")
    assert not out.exists()


def test_a_settings_file_that_is_not_text_is_named_so(tiny, tmp_path, capsys):
    config = tmp_path / "s.toml"
    config.write_bytes(b"lights = 16\n\xc0\xff\x00")
    out = tmp_path / "out"
    assert main(["run", str(tiny), "--out", str(out), "--config", str(config), *RUN]) == 2
    assert one_line(capsys) == (
        f"hullsplat: error: {config}: not a TOML settings file (not UTF-8 text: byte 12)"
    )
    assert not out.exists()


@pytest.mark.parametrize("kind", ["folder", "loop"])
def test_a_frame_file_that_is_a_folder_or_a_loop_is_named_so(tiny, tmp_path, capsys, kind):
    ds = tmp_path / "ds"
    shutil.copytree(tiny, ds)
    image = ds / "frames" / "000001" / "cam_02.png"
    image.unlink()
    if kind == "folder":
        image.mkdir()
    else:
        image.symlink_to(image.name)
    out = tmp_path / "out"
    assert main(["run", str(ds), "--out", str(out), *RUN]) == 2
    why = "expected a file, got a folder" if kind == "folder" else "a loop of symbolic links"
    assert one_line(capsys).startswith(f"hullsplat: error: {image}: {why}")
    assert not out.exists()


# ----------------------------------------------------------------------- names not UTF-8
@pytest.mark.skipif(sys.platform != "linux", reason="a file name of any bytes: Linux")
def test_a_data_set_under_a_name_that_is_not_utf8_is_relit(tiny, tmp_path):
    folder = tmp_path / os.fsdecode(b"caf\xe9")  # Latin-1 bytes: not UTF-8
    assert native(folder) is None
    shutil.copytree(tiny, folder / "ds")
    out = folder / "out"
    assert main(["run", str(folder / "ds"), "--out", str(out), "--exr", *RUN]) == 0
    from hullsplat.lighting.hdr_io import read_exr

    assert read_exr(out / "frames" / "000000.exr").shape == (128, 128, 3)
    assert (out / "relit.mp4").stat().st_size > 0
    assert "caf\ufffd" in (out / "report.html").read_text()  # shown, one character replaced
    assert imread(folder / "ds" / "frames" / "000000" / "cam_00.png", 1).shape == (128, 128, 3)


# -------------------------------------------------------------------- the progress bar
def test_an_error_mid_run_is_the_last_line_the_bar_not_redrawn_after_it(
    tiny, tmp_path, monkeypatch, capsys
):
    """With the progress bar on: a write failing at the second frame's EXR."""
    from hullsplat.lighting import hdr_io

    real = hdr_io.write_exr
    calls = []

    def write_exr(path, image, **kw):
        calls.append(path)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(path, image, **kw)

    monkeypatch.setattr(hdr_io, "write_exr", write_exr)
    out = tmp_path / "out"
    assert main(["run", str(tiny), "--out", str(out), "--exr", "--workers", "1"]) == 2
    err = capsys.readouterr().err
    last = re.split(r"[\r\n]", err.strip())[-1]  # the bar redraws its line after \r
    assert last == (
        f"hullsplat: error: {out / 'frames' / '000001.exr'}: cannot write it (No space left "
        f"on device); {out} was not made"
    )
    assert "relighting" in err  # the bar was drawn, before the error
    assert not out.exists()


# ------------------------------------------------------- settings of the wrong kind
@pytest.mark.parametrize("how", ["--set", "--config"])
def test_a_group_of_settings_given_a_value_is_one_line_and_exit_2(tiny, tmp_path, capsys, how):
    out = tmp_path / "out"
    if how == "--set":
        args, where, value = ["--set", "normals=3"], "", "3"
    else:
        config = tmp_path / "s.toml"
        config.write_text('normals = "angle"\n')
        args, where, value = ["--config", str(config)], f"{config}: ", "angle"
    assert main(["run", str(tiny), "--out", str(out), *args, *RUN]) == 2
    assert one_line(capsys) == (
        f"hullsplat: error: {where}normals: is a group of settings, not a value; set its "
        f"fields (normals.NAME=VALUE), got '{value}'"
    )
    assert not out.exists()
