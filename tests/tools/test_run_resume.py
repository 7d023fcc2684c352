"""``hullsplat run --resume`` (issue 22): a stopped run continues from its finished frames,
checked by sha256, and gives the same bytes as an uninterrupted run; the video's segments.

In-process: the run is stopped by a Ctrl-C (``KeyboardInterrupt``) raised when a segment
is recorded, which keeps the staging folder as a kill does. The kill -9 cases are in
test_run_faults.py.
"""

import dataclasses
import json

import numpy as np
import pytest
from hullsplat.datasets_synth.generate import generate
from hullsplat.datasets_synth.recipe import load_recipe
from hullsplat.hull.dataset import sha256_file
from hullsplat.tools import resume as resume_mod
from hullsplat.tools.cli import main
from hullsplat.tools.outputs import INCOMPLETE, RUN_MANIFEST
from hullsplat.tools.relight import run_dataset
from hullsplat.tools.video import SegmentedVideo, VideoWriter, segment_frames

#: Frames of the data set below: 8 give 4 segments of 2 frames and a report that shows 3 of
#: them (0, 4, 7), so a resumed run both skips frames (lights only) and relights shown ones.
FRAMES = 8
SEGMENT = segment_frames(FRAMES)
#: Median cut carries its partition from frame to frame (lighting/temporal.py): a resumed
#: run that did not sample the lights of the frames it keeps again would light the rest
#: otherwise (the fast preset's hybrid_fast has no such state).
SETTINGS = ["sampler=median_cut"]


@pytest.fixture(scope="module")
def eight(tmp_path_factory):
    """The tiny recipe with 8 frames (4 cameras at 128x128)."""
    root = tmp_path_factory.mktemp("eight") / "ds"
    generate(dataclasses.replace(load_recipe("tiny"), num_frames=FRAMES), root, progress=False)
    return root


def outputs(folder) -> dict[str, str]:
    """sha256 of the outputs whose bytes do not hold times: the frames and the video."""
    files = sorted(folder.glob("frames/*.exr")) + [folder / "relit.mp4"]
    return {p.relative_to(folder).as_posix(): sha256_file(p) for p in files}


def beside(out) -> list[str]:
    return sorted(p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}."))


@pytest.fixture(scope="module")
def reference(eight, tmp_path_factory):
    """An uninterrupted run with EXR frames (one process), and its outputs' hashes."""
    out = tmp_path_factory.mktemp("ref") / "out"
    run_dataset(eight, out, exr=True, progress=False, settings=SETTINGS)
    return outputs(out)


def stopped_run(eight, out, monkeypatch, after: int, **kw):
    """A run into ``out`` stopped by Ctrl-C once ``after`` segments are recorded; returns
    its staging folder (kept, marked)."""
    original = resume_mod.RunProgress.segment_closed
    calls = []

    def closed(self, video):
        original(self, video)
        calls.append(video)
        if len(calls) == after:
            raise KeyboardInterrupt

    monkeypatch.setattr(resume_mod.RunProgress, "segment_closed", closed)
    with pytest.raises(KeyboardInterrupt) as e:
        run_dataset(eight, out, exr=True, progress=False, settings=SETTINGS, **kw)
    monkeypatch.setattr(resume_mod.RunProgress, "segment_closed", original)
    assert "--resume continues the run" in str(e.value)
    (staging,) = out.parent.glob(f".{out.name}.run-*")
    assert (staging / INCOMPLETE).is_file() and not out.exists()
    return staging


# ------------------------------------------------------------------------- the segments
def test_segment_frames_cuts_a_run_into_4_segments_of_at_most_120():
    assert [segment_frames(n) for n in (1, 3, 8, 9, 48, 480, 481, 10_000)] == [
        1, 1, 2, 3, 12, 120, 120, 120,
    ]  # fmt: skip
    assert segment_frames(None) == 120


def _frames(count: int) -> list[np.ndarray]:
    """Smooth colour waves, each frame shifted (easy for x264, distinct from each other)."""
    y, x = np.mgrid[0:48, 0:64] / 64.0
    return [
        (
            127.5
            + 100
            * np.stack(
                [np.sin(6 * x + i), np.cos(5 * y - 0.7 * i), np.sin(4 * (x + y) + 0.3 * i)], -1
            )
        ).astype(np.uint8)
        for i in range(count)
    ]


def test_a_segmented_video_stopped_and_continued_is_the_same_file_with_every_frame(tmp_path):
    import av

    frames = _frames(10)
    whole = SegmentedVideo(tmp_path / "a", fps=12, segment=4)
    closed = [whole.write(f) for f in frames]
    assert [c is not None for c in closed] == [i % 4 == 3 for i in range(10)]
    whole.join(tmp_path / "a.mp4")

    first = SegmentedVideo(tmp_path / "b", fps=12, segment=4)
    for f in frames[:6]:
        first.write(f)
    first.discard()  # stopped in segment 1: segment 0 stays
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == ["000000.mp4"]
    rest = SegmentedVideo(tmp_path / "b", fps=12, segment=4, start=4)
    for f in frames[4:]:
        rest.write(f)
    rest.join(tmp_path / "b.mp4")
    assert sha256_file(tmp_path / "a.mp4") == sha256_file(tmp_path / "b.mp4")

    with av.open(str(tmp_path / "b.mp4")) as c:
        decoded = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
        duration = float(c.duration) / 1e6
    assert len(decoded) == 10
    assert duration == pytest.approx(10 / 12, abs=1e-3)
    for got, want in zip(decoded, frames, strict=True):
        err = np.mean((got.astype(float) - want) ** 2)
        # x264 at crf 20 (yuv420p) on these waves: 34.4-36.4 dB measured against the frame
        # written, 14.6 dB at most against its neighbours: 30 dB holds only for the right one
        assert 10 * np.log10(255**2 / err) > 30


def test_a_segmented_video_is_as_one_writer_s_up_to_the_key_frames(tmp_path):
    """One segment: the same frames as :class:`VideoWriter` gives, decoded."""
    import av

    frames = _frames(5)
    seg = SegmentedVideo(tmp_path / "s", fps=10, segment=8)
    for f in frames:
        seg.write(f)
    seg.join(tmp_path / "s.mp4")
    with VideoWriter(tmp_path / "w.mp4", fps=10) as w:
        for f in frames:
            w.write(f)
    decoded = []
    for name in ("s.mp4", "w.mp4"):
        with av.open(str(tmp_path / name)) as c:
            decoded.append([f.to_ndarray(format="rgb24") for f in c.decode(video=0)])
    assert all(np.array_equal(a, b) for a, b in zip(*decoded, strict=True))


# -------------------------------------------------------------------------- --resume
@pytest.mark.parametrize("after", [1, 3])
def test_a_stopped_run_resumed_gives_the_same_frames_and_video(
    eight, reference, tmp_path, monkeypatch, after
):
    out = tmp_path / "out"
    staging = stopped_run(eight, out, monkeypatch, after=after)
    assert len(list((staging / ".resume").glob("segment-*.json"))) == after
    notes = []
    summary = run_dataset(
        eight, out, exr=True, progress=False, settings=SETTINGS, resume=True, note=notes.append
    )
    kept = after * SEGMENT
    assert notes == [
        f"--resume: continuing {staging.name} from frame {kept} of {FRAMES} "
        f"({kept} frames finished and checked)"
    ]
    assert summary.resumed_from == kept and summary.frames == FRAMES
    assert outputs(out) == reference
    timings = json.loads((out / "timings.json").read_text())
    assert [f["frame"] for f in timings["frames"]] == list(range(FRAMES))
    assert timings["warmup"]["resumed_from"] == kept
    assert "continued a stopped one" in (out / "report.html").read_text()
    listed = json.loads((out / RUN_MANIFEST).read_text())["files"]
    assert not any(rel.startswith(".resume") for rel in listed)
    assert not (out / ".resume").exists() and beside(out) == []


@pytest.mark.slow
def test_a_run_stopped_on_workers_is_resumed_on_one_process_the_same(
    eight, reference, tmp_path, monkeypatch
):
    out = tmp_path / "out"
    stopped_run(eight, out, monkeypatch, after=3, workers=2)  # frames 0-5 kept
    run_dataset(eight, out, exr=True, progress=False, settings=SETTINGS, resume=True, workers=1)
    assert outputs(out) == reference
    out2 = tmp_path / "out2"
    stopped_run(eight, out2, monkeypatch, after=2, workers=1)
    run_dataset(eight, out2, exr=True, progress=False, settings=SETTINGS, resume=True, workers=2)
    assert outputs(out2) == reference


def test_a_changed_frame_in_the_staging_folder_is_relit_again(
    eight, reference, tmp_path, monkeypatch
):
    out = tmp_path / "out"
    staging = stopped_run(eight, out, monkeypatch, after=3)
    (staging / "frames" / "000003.exr").write_bytes(b"not the frame")
    notes = []
    summary = run_dataset(
        eight, out, exr=True, progress=False, settings=SETTINGS, resume=True, note=notes.append
    )
    assert notes[0] == (
        "frames/000003.exr is missing or differs from its record: frames from 2 on are relit again"
    )
    assert summary.resumed_from == SEGMENT  # the changed frame's segment starts there
    assert outputs(out) == reference


def test_a_lost_video_segment_is_relit_again(eight, reference, tmp_path, monkeypatch):
    out = tmp_path / "out"
    staging = stopped_run(eight, out, monkeypatch, after=3)
    (staging / ".resume" / "video" / "000001.mp4").unlink()
    # writes a kill cut short: a segment's and a record's temporary files
    (staging / ".resume" / "video" / ".000003.1a2b3c4d.tmp.mp4").write_bytes(b"\0" * 100)
    (staging / ".resume" / ".segment-000003.json.5e6f.tmp").write_bytes(b"{")
    summary = run_dataset(eight, out, exr=True, progress=False, settings=SETTINGS, resume=True)
    assert summary.resumed_from == SEGMENT  # segment 1's first frame
    assert outputs(out) == reference


def test_writes_a_kill_cut_short_are_not_carried_into_the_output(
    eight, reference, tmp_path, monkeypatch
):
    out = tmp_path / "out"
    staging = stopped_run(eight, out, monkeypatch, after=2)
    # an EXR, the joined video and a record, each cut short by the kill mid-write
    (staging / "frames" / ".000004.1a2b3c4d.tmp.exr").write_bytes(b"\0" * 64)
    (staging / ".relit.5e6f7a8b.tmp.mp4").write_bytes(b"\0" * 64)
    run_dataset(eight, out, exr=True, progress=False, settings=SETTINGS, resume=True)
    listed = json.loads((out / RUN_MANIFEST).read_text())["files"]
    on_disk = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    assert on_disk == {*listed, RUN_MANIFEST}  # nothing but what run.json lists
    assert outputs(out) == reference


def test_resume_with_other_settings_takes_nothing_and_says_why(eight, tmp_path, monkeypatch):
    out = tmp_path / "out"
    staging = stopped_run(eight, out, monkeypatch, after=2)
    notes = []
    summary = run_dataset(
        eight,
        out,
        exr=True,
        progress=False,
        resume=True,
        note=notes.append,
        settings=[*SETTINGS, "lights=16"],
    )
    assert notes == [
        f"--resume: nothing to continue beside {out} ({staging.name} was another run "
        "(its configs differs)): relighting every frame"
    ]
    assert summary.resumed_from == 0
    assert not staging.exists() and beside(out) == []


def test_a_run_stopped_under_other_code_is_not_continued(eight, tmp_path, monkeypatch):
    out = tmp_path / "out"
    staging = stopped_run(eight, out, monkeypatch, after=2)
    monkeypatch.setattr(resume_mod, "code_stamp", lambda: "0" * 32)  # hullsplat was changed
    notes = []
    summary = run_dataset(
        eight, out, exr=True, progress=False, settings=SETTINGS, resume=True, note=notes.append
    )
    assert notes == [
        f"--resume: nothing to continue beside {out} ({staging.name} was another run "
        "(its code differs)): relighting every frame"
    ]
    assert summary.resumed_from == 0 and not staging.exists()


def test_resume_with_nothing_there_relights_every_frame(eight, reference, tmp_path):
    out = tmp_path / "out"
    notes = []
    run_dataset(
        eight, out, exr=True, progress=False, settings=SETTINGS, resume=True, note=notes.append
    )
    assert notes == [
        f"--resume: nothing to continue beside {out} (no unfinished run is there): "
        "relighting every frame"
    ]
    assert outputs(out) == reference


def test_a_run_without_resume_removes_a_stopped_one(eight, reference, tmp_path, monkeypatch):
    out = tmp_path / "out"
    staging = stopped_run(eight, out, monkeypatch, after=2)
    summary = run_dataset(eight, out, exr=True, progress=False, settings=SETTINGS)
    assert summary.resumed_from == 0 and not staging.exists()
    assert outputs(out) == reference and beside(out) == []


def test_a_run_whose_frames_were_all_finished_writes_the_rest(
    eight, reference, tmp_path, monkeypatch
):
    out = tmp_path / "out"
    stopped_run(eight, out, monkeypatch, after=FRAMES // SEGMENT)  # before the report
    summary = run_dataset(eight, out, exr=True, progress=False, settings=SETTINGS, resume=True)
    assert summary.resumed_from == FRAMES
    assert outputs(out) == reference
    assert (out / "report.html").is_file() and (out / "timings.json").is_file()


# ----------------------------------------------------------------------- command line
def test_the_command_line_resumes_and_says_so(eight, reference, tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    stopped_run(eight, out, monkeypatch, after=2)
    capsys.readouterr()
    argv = ["run", str(eight), "--out", str(out), "--exr", "--workers", "1", "--resume"]
    argv += ["--set", *SETTINGS]
    assert main(argv) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[0].startswith("--resume: continuing .out.run-")
    assert printed[1].startswith(
        f"relit frames 4-7 of {FRAMES} (frames 0-3 kept from the stopped run)"
    )
    assert outputs(out) == reference


def test_ctrl_c_is_one_line_saying_the_run_can_be_resumed(eight, tmp_path, monkeypatch, capsys):
    def stop(self, video):
        raise KeyboardInterrupt

    monkeypatch.setattr(resume_mod.RunProgress, "segment_closed", stop)
    out = tmp_path / "out"
    argv = ["run", str(eight), "--out", str(out), "--workers", "1", "--quiet"]
    assert main(argv) == 130
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line == (f"hullsplat: interrupted ({out} is left as it was; --resume continues the run)")
    assert len(list(tmp_path.glob(".out.run-*"))) == 1


def test_resume_with_follow_is_refused(eight, tmp_path, capsys):
    argv = ["run", str(eight), "--out", str(tmp_path / "o"), "--follow", "--resume"]
    assert main(argv) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("hullsplat: error: --resume: not with --follow")
