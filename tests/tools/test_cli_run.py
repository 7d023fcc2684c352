"""``hullsplat run``: EXR frames, a probe video, and ``--follow`` on a folder still being filled.

Everything runs on the tiny recipe's data set (conftest.py): 4 cameras at 128x128, 3 frames,
a 160x120 mirror-ball probe.
"""

import json
import shutil
import threading
import time

import numpy as np
import pytest
from hullsplat.hull.dataset import (
    Dataset,
    image_path,
    linear_to_srgb8,
    mask_path,
    probe_path,
    srgb_to_linear,
)
from hullsplat.lighting.hdr_io import read_exr
from hullsplat.tools.cli import main
from hullsplat.tools.modes import apply_overrides, preset
from hullsplat.tools.pipeline import (
    FrameInput,
    Pipeline,
    ProbeSource,
    VideoProbeSource,
    dataset_frames,
)
from hullsplat.tools.video import VideoWriter

# Per-frame gains of the probe video's frames: each frame is clearly unlike the others, so a
# frame decoded out of order (or the wrong one) cannot pass for the right one.
GAINS = (1.0, 0.55, 0.3)


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR in dB of linear images in [0, 1] (peak 1)."""
    return float(10 * np.log10(1.0 / np.mean((np.asarray(a, float) - b) ** 2)))


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute difference relative to the mean of ``b``."""
    return float(np.abs(a - b).mean() / b.mean())


def _write_camera(path, camera):
    path.write_text(json.dumps(camera.to_dict()))
    return str(path)


def _probe_frames8(ds: Dataset) -> list[np.ndarray]:
    """8-bit sRGB frames of the data set's probe, one exposure for all, times :data:`GAINS`."""
    raw = [read_exr(ds.root / probe_path(f)) for f in range(ds.num_frames)]
    lum = raw[0] @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    base = 0.8 / float(np.percentile(lum, 99))
    return [linear_to_srgb8(raw[f] * base * GAINS[f]) for f in range(ds.num_frames)]


@pytest.fixture(scope="module")
def probe_video(tiny, tmp_path_factory):
    """(mp4 path, PNG folder of the same 8-bit frames, the frames) of the tiny probe."""
    import cv2

    ds = Dataset(tiny)
    root = tmp_path_factory.mktemp("probe_video")
    frames8 = _probe_frames8(ds)
    pngs = root / "pngs"
    pngs.mkdir()
    with VideoWriter(root / "probe.mp4", fps=4) as video:  # libx264, crf 20, yuv420p
        for f, img in enumerate(frames8):
            video.write(img)
            cv2.imwrite(str(pngs / f"{f:06d}.png"), img[..., ::-1])
    return root / "probe.mp4", pngs, frames8


def _assert_one_line_exit_2(argv, capsys, match):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert match in err[0], err[0]


# ------------------------------------------------------------------------------ EXR frames
def test_exr_frames_hold_the_relit_images(tiny, tmp_path):
    import OpenEXR

    out = tmp_path / "run"
    assert (
        main(["run", str(tiny), "--out", str(out), "--quiet", "--exr", "--set", "lights=16"]) == 0
    )
    ds = Dataset(tiny)
    cfg = apply_overrides(preset("fast"), ["lights=16"])
    pipe = Pipeline(ds.virtual_camera, ds.probe.camera, cfg)
    expected = [r.image for r in pipe.run(dataset_frames(ds))]
    files = sorted((out / "frames").iterdir())
    assert [p.name for p in files] == [f"{f:06d}.exr" for f in range(ds.num_frames)]
    for path, image in zip(files, expected, strict=True):
        with OpenEXR.File(str(path)) as exr:  # read with OpenEXR itself, not lighting.hdr_io
            pixels = exr.channels()["RGB"].pixels
        # The frames are written as 32-bit floats (write_exr's default, not half), so the
        # round trip is exact: tolerance 0. (Half floats would need rtol 2**-11.)
        assert pixels.dtype == np.float32 and pixels.shape == image.shape
        np.testing.assert_array_equal(pixels, image)
        assert float(image.max()) > 0  # a lit frame, not an empty one that trivially matches
    # the frames differ from one another (the object moves), so a frame written under the
    # wrong number would not match
    assert not np.array_equal(expected[0], expected[1])


# ------------------------------------------------------------------------------ video probe
def test_video_probe_decodes_every_frame_in_order_opening_the_file_once(tiny, probe_video):
    mp4, _, frames8 = probe_video
    ds = Dataset(tiny)
    src = VideoProbeSource(mp4, ds.probe.camera)
    assert src.num_frames == 3 and src.path(1) == mp4
    decoded = [src.frame(f) for f in range(3)]
    again = src.frame(2)  # the same frame twice: from memory
    assert src.opens == 1  # sequential decoding never re-opened or sought in the file
    assert again is decoded[2]
    for f, linear in enumerate(decoded):
        assert linear.dtype == np.float32 and linear.shape == (120, 160, 3)
        psnrs = [_psnr(linear, srgb_to_linear(img)) for img in frames8]
        # x264 at crf 20, yuv420p: 37.5-39.4 dB against the frame that was encoded, at most
        # 20.6 dB against the others (measured); 32 dB leaves 5 dB for encoder versions.
        assert psnrs[f] > 32, psnrs
        assert int(np.argmax(psnrs)) == f, psnrs
    # a step back re-opens the file and decodes the same pixels again
    np.testing.assert_array_equal(src.frame(0), decoded[0])
    assert src.opens == 2
    np.testing.assert_array_equal(src.frame(1), decoded[1])
    assert src.opens == 2
    with pytest.raises(ValueError, match=r"probe\.mp4: expected probe frame 3, got a video of 3"):
        src.frame(3)
    src.close()


def test_video_probe_odd_size_and_bad_files(tiny, tmp_path):
    ds = Dataset(tiny)
    # an odd-sized probe camera: H.264 pads 159x119 to 160x120, the source crops it back
    cam = ds.probe.camera.cropped(0, 0, 159, 119)
    frames = [np.full((119, 159, 3), 40 * (f + 1), np.uint8) for f in range(2)]
    with VideoWriter(tmp_path / "odd.mp4", fps=4) as video:
        for img in frames:
            video.write(img)
    src = VideoProbeSource(tmp_path / "odd.mp4", cam)
    first = src.frame(0)
    assert first.shape == (119, 159, 3)
    # flat grey 40 survives x264 within a few codes (tests/tools/test_video.py: within 3)
    assert abs(float(linear_to_srgb8(first).mean()) - 40) < 3
    # a camera of another size is refused, naming the file, the expected and the got sizes
    with pytest.raises(ValueError, match=r"odd\.mp4: frame 0: expected 100x80 .* got 160x120"):
        VideoProbeSource(tmp_path / "odd.mp4", ds.probe.camera.cropped(0, 0, 100, 80)).frame(0)
    with pytest.raises(ValueError, match=r"missing\.mp4: probe video not found"):
        VideoProbeSource(tmp_path / "missing.mp4", cam)
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video at all" * 100)
    with pytest.raises(ValueError, match=r"junk\.mp4: not a readable video file"):
        VideoProbeSource(junk, cam)
    with pytest.raises(ValueError, match="index: expected a frame number >= 0, got -1"):
        src.frame(-1)


def test_run_with_a_video_probe_matches_the_same_frames_as_images(tiny, probe_video, tmp_path):
    mp4, pngs, frames8 = probe_video
    ds = Dataset(tiny)
    cam = _write_camera(tmp_path / "probe_camera.json", ds.probe.camera)
    out = tmp_path / "run"
    argv = ["run", str(tiny), "--out", str(out), "--quiet", "--exr"]
    assert main([*argv, "--probe", str(mp4), "--probe-camera", cam]) == 0
    timings = json.loads((out / "timings.json").read_text())
    assert len(timings["frames"]) == 3
    # another probe's light is not the ground truth's: no PSNR against it
    assert timings["psnr_mean_db"] is None and "psnr_db" not in timings["frames"][0]
    # relit with the lossless PNGs of the same 8-bit frames
    pipe = Pipeline(ds.virtual_camera, ds.probe.camera, "fast")
    from hullsplat.tools.pipeline import ProbeWarning

    folder = ProbeSource.from_folder(pngs, ds.probe.camera)
    with pytest.warns(ProbeWarning, match="an 8-bit image, not HDR"):  # said once, as it should
        expected = [r.image for r in pipe.run(dataset_frames(ds, folder))]
    for f, image in enumerate(expected):
        relit = read_exr(out / "frames" / f"{f:06d}.exr")
        # Measured: 1.5-1.7 % mean and 2.6-3.4 % largest relative difference from H.264's
        # loss (yuv420p chroma, crf 20). Wrong decoding is far off: swapped R/B 23-38 %,
        # the next frame's probe ~42 %, an upside-down frame 40-47 % (mean).
        assert _rel(relit, image) < 0.05
        assert float(np.abs(relit - image).max() / image.max()) < 0.08
    # a video shorter than the data set: a warning naming both counts, its last frame held
    short = tmp_path / "short.mp4"
    with VideoWriter(short, fps=4) as video:
        video.write(frames8[0])
    out2 = tmp_path / "run2"
    with pytest.warns(ProbeWarning, match="short.mp4"):
        rc = main([*argv[:2], "--out", str(out2), "--probe", str(short), "--probe-camera", cam])
    assert rc == 0
    assert len(json.loads((out2 / "timings.json").read_text())["frames"]) == 3


def test_run_probe_bad_input_is_one_line_and_exit_2(tiny, probe_video, tmp_path, capsys):
    mp4, pngs, _ = probe_video
    ds = Dataset(tiny)
    cam = _write_camera(tmp_path / "cam.json", ds.probe.camera)
    base = ["run", str(tiny), "--out", str(tmp_path / "o"), "--quiet"]
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"\x00garbage" * 64)
    bad_json = tmp_path / "bad.json"
    bad_json.write_text("{K: oops")
    listed = tmp_path / "list.json"
    listed.write_text("[1, 2, 3]")
    partial = tmp_path / "partial.json"
    partial.write_text(json.dumps({"K": ds.probe.camera.K.tolist(), "width": 160}))
    cases = [
        (["--probe", str(tmp_path / "nope.mp4"), "--probe-camera", cam], "no such data set"),
        (["--probe", str(mp4)], "--probe-camera: a probe video"),
        (["--probe", str(pngs)], "--probe-camera: a folder of probe frames"),
        (["--probe", str(junk), "--probe-camera", cam], "junk.mp4: not a readable video file"),
        (["--probe", str(mp4), "--probe-camera", str(tmp_path / "x.json")], "file not found"),
        (["--probe", str(mp4), "--probe-camera", str(bad_json)], "bad.json: not valid JSON"),
        (["--probe", str(mp4), "--probe-camera", str(listed)], "expected a camera object"),
        (["--probe", str(mp4), "--probe-camera", str(partial)], "missing field(s) R, t, height"),
        (["--probe", str(pngs / "000000.png"), "--probe-camera", cam], "got an image"),
        (["--idle-timeout", "3"], "--idle-timeout: only with --follow"),
    ]
    for extra, match in cases:
        _assert_one_line_exit_2([*base, *extra], capsys, match)
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------------------ --follow
def _copy_frame(src, dst, f: int, num_cameras: int) -> None:
    """Copy frame ``f`` (images, masks, probe) whole-file-wise, as a capture writes it."""
    rels = [image_path(f, c) for c in range(num_cameras)]
    rels += [mask_path(f, c) for c in range(num_cameras)] + [probe_path(f)]
    for rel in rels:
        (dst / rel).parent.mkdir(parents=True, exist_ok=True)
        tmp = dst / (rel + ".part")
        shutil.copy(src / rel, tmp)
        tmp.rename(dst / rel)


def test_follow_relights_a_folder_while_it_is_filled(tiny, tmp_path):
    import av

    ds = Dataset(tiny)
    live = tmp_path / "live"
    live.mkdir()
    virtual = _write_camera(tmp_path / "virtual.json", ds.virtual_camera)
    probe_cam = _write_camera(tmp_path / "probe.json", ds.probe.camera)
    expected = [
        r.image
        for r in Pipeline(ds.virtual_camera, ds.probe.camera, "fast").run(dataset_frames(ds))
    ]

    def capture():  # one frame every 0.3 s, the manifest last
        shutil.copy(tiny / "transforms.json", live / "transforms.json")
        for f in range(ds.num_frames):
            time.sleep(0.3)
            _copy_frame(tiny, live, f, ds.num_cameras)
        shutil.copy(tiny / "dataset.json", live / "dataset.json")

    writer = threading.Thread(target=capture)
    out = tmp_path / "out"
    start = time.monotonic()
    writer.start()
    argv = ["run", str(live), "--follow", "--out", str(out), "--quiet", "--exr"]
    argv += ["--virtual-camera", virtual, "--probe-camera", probe_cam, "--idle-timeout", "60"]
    rc = main(argv)
    elapsed = time.monotonic() - start
    writer.join()
    assert rc == 0
    # It stopped because dataset.json came and counted 3 frames, not on the 60 s idle timeout.
    assert elapsed < 60
    timings = json.loads((out / "timings.json").read_text())
    assert [f["frame"] for f in timings["frames"]] == [0, 1, 2]
    assert timings["psnr_mean_db"] is None  # a growing folder has no ground truth to compare
    for f, image in enumerate(expected):
        # the same frames and probe EXRs as the finished data set: the same pixels (float32 EXR)
        np.testing.assert_array_equal(read_exr(out / "frames" / f"{f:06d}.exr"), image)
    with av.open(str(out / "relit.mp4")) as container:
        assert sum(1 for _ in container.decode(video=0)) == 3
    html = (out / "report.html").read_text()
    # stage chart + 3 sample rows of 4 (capture, depth, normals, relit; no ground truth here)
    assert html.count("data:image/png;base64,") >= 1 + 3 * 4
    assert "relighting of live" in html


def test_follow_stops_after_frames_or_when_idle(tiny, tmp_path):
    ds = Dataset(tiny)
    live = tmp_path / "live"
    live.mkdir()
    shutil.copy(tiny / "transforms.json", live / "transforms.json")
    for f in range(2):  # two complete frames, and the capture never goes on
        _copy_frame(tiny, live, f, ds.num_cameras)
    # --virtual-camera / --probe-camera also take a data set's dataset.json (its cameras)
    cams = [
        "--virtual-camera",
        str(tiny / "dataset.json"),
        "--probe-camera",
        str(tiny / "dataset.json"),
    ]
    base = ["run", str(live), "--follow", "--quiet", *cams]
    assert (
        main([*base, "--out", str(tmp_path / "one"), "--frames", "1", "--idle-timeout", "60"]) == 0
    )
    assert len(json.loads((tmp_path / "one" / "timings.json").read_text())["frames"]) == 1
    assert main([*base, "--out", str(tmp_path / "idle"), "--idle-timeout", "0.5"]) == 0
    timings = json.loads((tmp_path / "idle" / "timings.json").read_text())
    assert [f["frame"] for f in timings["frames"]] == [0, 1]
    assert (tmp_path / "idle" / "relit.mp4").is_file()


def test_follow_with_a_probe_video(tiny, probe_video, tmp_path):
    mp4, _, _ = probe_video
    ds = Dataset(tiny)
    live = tmp_path / "live"
    live.mkdir()
    shutil.copy(tiny / "transforms.json", live / "transforms.json")
    for f in range(ds.num_frames):
        _copy_frame(tiny, live, f, ds.num_cameras)
    cam = _write_camera(tmp_path / "cam.json", ds.probe.camera)
    virtual = _write_camera(tmp_path / "virtual.json", ds.virtual_camera)
    out = tmp_path / "out"
    argv = [
        "run",
        str(live),
        "--follow",
        "--out",
        str(out),
        "--quiet",
        "--exr",
        "--idle-timeout",
        "0.5",
    ]
    assert (
        main([*argv, "--virtual-camera", virtual, "--probe", str(mp4), "--probe-camera", cam]) == 0
    )
    # the same probe frames, decoded once here, light the same pixels
    with VideoProbeSource(mp4, ds.probe.camera) as src:
        pipe = Pipeline(ds.virtual_camera, src.camera, "fast")
        for f in range(ds.num_frames):
            frame = FrameInput(f, ds.cameras, ds.masks(f), ds.images(f), src.frame(f))
            np.testing.assert_array_equal(
                read_exr(out / "frames" / f"{f:06d}.exr"), pipe.process(frame).image
            )


def test_follow_bad_input_is_one_line_and_exit_2(tiny, tmp_path, capsys):
    ds = Dataset(tiny)
    virtual = _write_camera(tmp_path / "virtual.json", ds.virtual_camera)
    probe_cam = _write_camera(tmp_path / "probe.json", ds.probe.camera)
    bad = tmp_path / "bad.json"
    bad.write_text('{"K": [[1, 0, 0]')
    empty = tmp_path / "empty"  # a folder with no rig yet
    empty.mkdir()
    rig_only = tmp_path / "rig_only"  # the rig, but no frame ever comes
    rig_only.mkdir()
    shutil.copy(tiny / "transforms.json", rig_only / "transforms.json")
    out = tmp_path / "o"
    cams = ["--virtual-camera", virtual, "--probe-camera", probe_cam]
    cases = [
        ([str(tmp_path / "nope"), *cams], "no such folder to follow"),
        ([str(empty), "--probe-camera", probe_cam], "--virtual-camera: "),
        ([str(empty), "--virtual-camera", virtual], "--probe-camera: "),
        (
            [str(empty), "--virtual-camera", str(tmp_path / "x.json"), "--probe-camera", probe_cam],
            "x.json: file not found",
        ),
        (
            [str(empty), "--virtual-camera", str(bad), "--probe-camera", probe_cam],
            "bad.json: not valid JSON",
        ),
        (
            [str(empty), "--virtual-camera", str(tmp_path), "--probe-camera", probe_cam],
            "got a folder",
        ),
        ([str(empty), *cams, "--idle-timeout", "0.2"], "transforms.json: not there after 0.2 s"),
        ([str(rig_only), *cams, "--idle-timeout", "0.2"], "no complete frame came within 0.2 s"),
        ([str(rig_only), *cams, "--idle-timeout", "0"], "--idle-timeout: expected a positive"),
        ([str(rig_only), *cams, "--frames", "0"], "--frames: expected at least 1"),
    ]
    for extra, match in cases:
        _assert_one_line_exit_2(
            ["run", "--follow", "--out", str(out), "--quiet", *extra], capsys, match
        )
    assert not out.exists()  # nothing half-written


def test_run_renders_another_virtual_camera_without_ground_truth(tiny, tmp_path):
    ds = Dataset(tiny)
    half = ds.virtual_camera.scaled(0.5)
    cam = _write_camera(tmp_path / "half.json", half)
    out = tmp_path / "run"
    argv = ["run", str(tiny), "--out", str(out), "--quiet", "--exr", "--frames", "1"]
    assert main([*argv, "--virtual-camera", cam]) == 0
    relit = read_exr(out / "frames" / "000000.exr")
    frame = next(iter(dataset_frames(ds, frames=[0])))
    expected = Pipeline(half, ds.probe.camera, "fast").process(frame).image
    assert relit.shape == (half.height, half.width, 3)
    np.testing.assert_array_equal(relit, expected)  # float32 EXR: exact
    # the data set's ground truth is of its own view, so no PSNR for another one
    assert json.loads((out / "timings.json").read_text())["psnr_mean_db"] is None


def test_report_samples_of_a_run_of_unknown_length():
    from hullsplat.tools.relight import _Samples

    samples = _Samples(None)
    buffer = np.zeros(4, np.float32)  # one buffer the "pipeline" reuses for every frame
    for f in range(100):
        buffer[:] = f
        samples.offer(f, {"frame": f, "depth": buffer})
    picked = samples.pick(99)
    # first, the power of two nearest the middle (|64 - 49.5| < |32 - 49.5|), last
    assert [s["frame"] for s in picked] == [0, 64, 99]
    # the kept frames were copied, so the reused buffer did not overwrite them
    assert [float(s["depth"][0]) for s in picked] == [0.0, 64.0, 99.0]
    assert len(samples.kept) <= 2 + int(np.log2(100)) + 1  # O(log n) frames held
    known = _Samples(5)
    for f in range(5):
        known.offer(f, {"frame": f})
    assert [s["frame"] for s in known.pick(4)] == [0, 2, 4]
