"""``hullsplat run --workers N``: frames relit on a frame pool give the one-process outputs.

On the tiny recipe's data set (conftest.py): 4 cameras at 128x128, 3 frames.
"""

import json
import re
import shutil

import numpy as np
import pytest
from hullsplat.hull.dataset import image_path, sha256_file
from hullsplat.lighting.hdr_io import read_exr
from hullsplat.tools.cli import main
from hullsplat.tools.relight import check_workers, default_workers


def _decoded(mp4) -> list[np.ndarray]:
    import av

    with av.open(str(mp4)) as container:
        return [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]


def _sample_images(report) -> list[str]:
    """The report's frame images (data URIs), not its charts (whose bars are times)."""
    html = report.read_text()
    return [
        uri
        for uri, alt in re.findall(r'<img src="(data:image/png;base64,[^"]+)" alt="([^"]*)"', html)
        if alt != "chart"
    ]


@pytest.mark.slow
def test_run_on_two_workers_equals_one_process(tiny, tmp_path, monkeypatch):
    from hullsplat.tools.video import VideoWriter

    # The frames handed to the video encoder, per run. (Not the decoded MP4: x264 has been
    # seen to encode the same frames a little differently from one run to the next, by up
    # to 37 codes in a few hundred pixels of the demo, with --workers 1 both times.)
    video_frames: list[list[np.ndarray]] = []
    write = VideoWriter.write

    def recording_write(self, frame):
        video_frames[-1].append(np.array(frame))
        write(self, frame)

    monkeypatch.setattr(VideoWriter, "write", recording_write)
    # a mode switch at frame 2 and a setting on every mode: both must reach the workers
    argv = ["run", str(tiny), "--quiet", "--exr", "--mode-schedule", "0:fast,2:quality"]
    argv += ["--set", "lights=16"]
    one, two = tmp_path / "one", tmp_path / "two"
    for out, workers in ((one, "1"), (two, "2")):
        video_frames.append([])
        assert main([*argv, "--out", str(out), "--workers", workers]) == 0

    for f in range(3):
        a = read_exr(one / "frames" / f"{f:06d}.exr")
        b = read_exr(two / "frames" / f"{f:06d}.exr")
        # the same kernels on the same inputs and lights (sampled in frame order in the
        # calling process either way): bit-identical, tolerance 0
        assert np.array_equal(a, b), f
        assert float(a.max()) > 0
    assert not np.array_equal(read_exr(one / "frames" / "000000.exr"), b)  # frames differ

    t1 = json.loads((one / "timings.json").read_text())
    t2 = json.loads((two / "timings.json").read_text())
    assert [r["mode"] for r in t2["frames"]] == ["fast", "fast", "quality"]  # the schedule
    assert [r["lights"] for r in t2["frames"]] == [16, 16, 16]  # --set, in both modes
    for a, b in zip(t1["frames"], t2["frames"], strict=True):
        # everything but the times: frame, mode, counts, PSNR / SSIM (of the same pixels)
        assert {k: v for k, v in a.items() if k != "timings_ms"} == {
            k: v for k, v in b.items() if k != "timings_ms"
        }
        assert set(a["timings_ms"]) == set(b["timings_ms"])  # the same stages, lights included
    assert "shadows" in t2["frames"][2]["timings_ms"]  # quality mode ran its Embree shadows
    assert (t1["workers"], t2["workers"]) == (1, 2)
    assert t1["psnr_mean_db"] == t2["psnr_mean_db"] is not None
    assert len(t2["peak_rss_workers_mb"]) == 2 and t1["peak_rss_workers_mb"] == []

    # the video: the same frames (capture, relit, probe side by side) went to the encoder
    v1, v2 = video_frames
    assert len(v1) == len(v2) == 3
    assert all(np.array_equal(a, b) for a, b in zip(v1, v2, strict=True))
    assert len(_decoded(two / "relit.mp4")) == 3
    # the report's sample rows (capture, depth, normals, relit, truth, error of frames 0, 1,
    # 2): the workers sent back the depth and normal maps of those frames
    s1, s2 = _sample_images(one / "report.html"), _sample_images(two / "report.html")
    assert len(s1) == 3 * 7 and s1 == s2  # 3 sample frames: 6 maps and the probe frame each
    assert "Relit on 2 worker processes" in (two / "report.html").read_text()


@pytest.mark.slow
def test_a_corrupt_frame_on_a_worker_is_one_line_naming_the_file(tiny, tmp_path, capsys):
    root = tmp_path / "ds"
    shutil.copytree(tiny, root)
    (root / image_path(1, 2)).write_bytes(b"not a png" * 50)
    # the manifest says so too (a file written broken): the run's check of the files
    # against the manifest passes, and the decoder, on a worker, is what finds it
    manifest = json.loads((root / "dataset.json").read_text())
    manifest["files"][image_path(1, 2)] = sha256_file(root / image_path(1, 2))
    (root / "dataset.json").write_text(json.dumps(manifest))
    messages = []
    for workers in ("1", "2"):
        out = tmp_path / f"out{workers}"
        argv = ["run", str(root), "--out", str(out), "--quiet", "--workers", workers]
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1, err
        assert f"{root / image_path(1, 2)}: not a readable image" in err[0], err[0]
        assert not (out / "relit.mp4").exists()  # no video from a run that failed
        messages.append(err[0])
    assert messages[1] == messages[0].replace("error: ", "error: frame 1: ", 1)


def test_bad_worker_counts_are_one_line_and_exit_2(tiny, tmp_path, capsys):
    out = tmp_path / "o"
    for bad in ("0", "-2", "two", "1.5", ""):
        for argv in (
            ["run", str(tiny), "--out", str(out), "--quiet", "--workers", bad],
            ["demo", "--out", str(out), "--workers", bad],  # refused before generating
        ):
            assert main(argv) == 2
            err = capsys.readouterr().err.strip().splitlines()
            assert err == [f"hullsplat: error: --workers: expected an integer >= 1, got {bad!r}"]
    assert not out.exists()  # nothing written


def test_worker_count_checks_and_default():
    import os

    assert check_workers(3) == 3 and check_workers("2") == 2
    for bad in (0, -1, True, 2.0, None, "x"):
        with pytest.raises(ValueError, match="--workers: expected an integer >= 1"):
            check_workers(bad)
    assert default_workers() == min(2, len(os.sched_getaffinity(0)))


def test_follow_with_workers_relights_in_one_process(tiny, tmp_path):
    live = tmp_path / "live"
    shutil.copytree(tiny, live)  # a "growing" folder that is already complete
    out = tmp_path / "out"
    argv = ["run", str(live), "--follow", "--out", str(out), "--quiet", "--frames", "1"]
    assert main([*argv, "--idle-timeout", "5", "--workers", "2"]) == 0  # no error: one process
    assert json.loads((out / "timings.json").read_text())["workers"] == 1
