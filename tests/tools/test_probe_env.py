"""``hullsplat run --probe FILE.hdr|FILE.exr|FOLDER``: light a capture with environment maps.

Everything runs on the tiny recipe's data set (conftest.py): 4 cameras at 128x128, 3 frames,
a 160x120 mirror-ball probe, and ``env/NNNNNN.exr``, the 32 x 64 lat-long map that lit each
frame (a sky with a sun, turning slowly).
"""

import json
import shutil
import warnings

import numpy as np
import pytest
from hullsplat.hull.dataset import Dataset, env_path, linear_to_srgb8
from hullsplat.lighting.envmap import (
    EnvironmentMap,
    angular_to_latlong,
    latlong_to_angular,
    load_environment,
    texel_directions,
)
from hullsplat.lighting.hdr_io import read_exr, write_exr, write_hdr
from hullsplat.lighting.mirrorball import srgb8_to_linear_lut
from hullsplat.lighting.sampling import (
    exact_irradiance,
    fibonacci_sphere,
    light_irradiance,
    relative_rms,
    sample_lights,
)
from hullsplat.tools.cli import main
from hullsplat.tools.modes import apply_overrides, preset
from hullsplat.tools.pipeline import (
    LATLONG_PROBE,
    EnvProbeSource,
    FrameInput,
    HeldProbe,
    Pipeline,
    ProbeSource,
    ProbeWarning,
    VideoProbeSource,
    dataset_frames,
    open_probe,
    turned_camera,
)
from hullsplat.tools.video import VideoWriter

RUN = ["--quiet", "--workers", "1"]


def _run(tiny, out, *extra) -> dict:
    """``hullsplat run`` on the tiny data set with EXR frames; its timings.json."""
    assert main(["run", str(tiny), "--out", str(out), *RUN, "--exr", *extra]) == 0
    return json.loads((out / "timings.json").read_text())


def _frames(out, n: int) -> list[np.ndarray]:
    return [read_exr(out / "frames" / f"{f:06d}.exr") for f in range(n)]


def _relit_with(ds: Dataset, index: int, lights, mode: str = "fast") -> np.ndarray:
    """Frame ``index`` relit with the given lights (the pipeline's own sampling bypassed)."""
    (frame,) = dataset_frames(ds, ProbeSource.from_dataset(ds), [index])
    return Pipeline(ds.virtual_camera, ds.probe.camera, mode).process(frame, lights=lights).image


def _map_lights(env: EnvironmentMap, mode: str = "fast"):
    cfg = preset(mode)
    return sample_lights(env, cfg.lights, cfg.sampler, cfg.sampler_cfg)


def _env(ds: Dataset, f: int = 0) -> EnvironmentMap:
    return EnvironmentMap(read_exr(ds.root / env_path(f)))


def _psnr_object(image: np.ndarray, reference: np.ndarray, mask: np.ndarray) -> float:
    """PSNR in dB over the object's pixels, the peak the reference's brightest there."""
    err = np.mean((image[mask].astype(np.float64) - reference[mask]) ** 2)
    return float(10 * np.log10(float(reference[mask].max()) ** 2 / err))


def _one_line_exit_2(argv, capfd, match):
    # capfd: the file descriptors, so a decoder library's own prints would show too
    assert main(argv) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert match in err[0], err[0]


# ------------------------------------------------------------------ a static environment file
def test_env_file_lights_every_frame_with_the_maps_own_lights(tiny, tmp_path):
    ds = Dataset(tiny)
    out = tmp_path / "run"
    timings = _run(tiny, out, "--probe", str(tiny / env_path(0)))
    assert len(timings["frames"]) == 3
    assert timings["probe"] == {
        "path": str(tiny / env_path(0)),
        "kind": "latlong",
        "rotation_deg": 0.0,
        "frames": None,
        "hdr": True,
    }
    # the map is not the ground truth's light (that changes from frame to frame): no PSNR
    assert timings["psnr_mean_db"] is None and "psnr_db" not in timings["frames"][0]
    assert all(f["lights"] == 64 for f in timings["frames"])
    # A static map is sampled once; the next frames reuse its lights (an identity check):
    # measured 4.9 ms on frame 0, 0.02 ms after (a mirror-ball frame: ~0.3-0.8 ms).
    assert max(f["timings_ms"]["lights"] for f in timings["frames"][1:]) < 1.0
    lights = _map_lights(_env(ds, 0))
    for f, relit in enumerate(_frames(out, 3)):
        # the same lights, sampled from the same map by the mode's sampler: the same image
        # (float32 rounding only; measured 0.0)
        np.testing.assert_allclose(relit, _relit_with(ds, f, lights), rtol=0, atol=1e-6)


def test_env_file_lights_as_the_mirror_ball_that_filmed_it(tiny):
    """The data set's own env/000000.exr, against its mirror-ball frame 0 (the same light
    seen by a ball): the relit frame 0 agrees, by PSNR over the object."""
    ds = Dataset(tiny)
    (frame,) = dataset_frames(ds, ProbeSource.from_dataset(ds), [0])
    env = EnvProbeSource.from_file(tiny / env_path(0))
    # Measured 44.2 dB with the paper's LL (64 lights), 38.3 dB with the fast preset's
    # hybrid_fast (its point lights sit on the sources' centroids, which the ball's blind
    # spot and pixels move; LL's cells average them the same way from both). Wrong light
    # is far below: the map turned by 10 degrees 34.7 dB (LL), by 90 23.0, upside down
    # 18.3, the next frame's map 31.8.
    for settings, floor in ((["sampler=ll"], 40.0), ([], 36.0)):
        cfg = apply_overrides(preset("fast"), settings)
        ball = Pipeline(ds.virtual_camera, ds.probe.camera, cfg).process(frame)
        lit = Pipeline(ds.virtual_camera, env.camera, cfg).process(
            FrameInput(0, frame.cameras, frame.masks, frame.images, env.frame(0))
        )
        mask = np.isfinite(lit.depth)
        assert _psnr_object(lit.image, ball.image, mask) > floor, settings


def test_env_file_on_frame_workers_is_the_same_as_in_one_process(tiny, tmp_path):
    one = tmp_path / "one"
    _run(tiny, one, "--probe", str(tiny / env_path(1)), "--frames", "2")
    two = tmp_path / "two"
    argv = ["run", str(tiny), "--out", str(two), "--quiet", "--exr", "--frames", "2"]
    assert main([*argv, "--workers", "2", "--probe", str(tiny / env_path(1))]) == 0
    for a, b in zip(_frames(one, 2), _frames(two, 2), strict=True):
        np.testing.assert_array_equal(a, b)  # the lights are sampled in frame order: bit for bit


# ------------------------------------------------------------------------------- rotation
def test_turned_y_moves_a_light_counter_clockwise_seen_from_above():
    h = 16
    dirs = texel_directions(h)
    data = np.full((h, 2 * h, 3), 0.01, np.float32)
    data[h // 2, int(0.75 * 2 * h)] = 100.0  # a light on the horizon at +X (phi = 90 deg)
    env = EnvironmentMap(data)
    turned = env.turned_y(np.pi / 2)
    i, j = np.unravel_index(np.argmax(turned.data[..., 0]), (h, 2 * h))
    # +90 deg about +Y, counter-clockwise seen from above: +X goes to -Z (texel-centre
    # direction, within half a texel of the horizon: 1/32 of the height)
    np.testing.assert_allclose(dirs[i, j], [0.0, 0.0, -1.0], atol=0.1)
    # a whole number of columns is an exact shift; a fractional turn is the bilinear
    # lookup's (EnvironmentMap.rotated_y) up to rounding
    np.testing.assert_array_equal(turned.data, np.roll(data, -h // 2, axis=1))
    smooth = EnvironmentMap(np.random.default_rng(0).random((h, 2 * h, 3), np.float32))
    np.testing.assert_allclose(
        smooth.turned_y(0.3).data, smooth.rotated_y(0.3).data, rtol=1e-5, atol=1e-6
    )
    with pytest.raises(ValueError, match="angle_rad: expected a finite angle"):
        env.turned_y(np.nan)


def test_probe_rotate_90_is_the_map_rolled_by_a_quarter_of_its_width(tiny, tmp_path):
    ds = Dataset(tiny)
    data = read_exr(tiny / env_path(0))
    rolled = tmp_path / "rolled.exr"
    write_exr(rolled, np.roll(data, -data.shape[1] // 4, axis=1))
    turned = _run(
        tiny,
        tmp_path / "turned",
        "--probe",
        str(tiny / env_path(0)),
        "--probe-rotate",
        "90",
        "--frames",
        "1",
    )
    _run(tiny, tmp_path / "rolled", "--probe", str(rolled), "--frames", "1")
    assert turned["probe"]["rotation_deg"] == 90.0
    # a quarter turn of a 64-texel-wide map is a shift by 16 columns: the same map, the same
    # lights, the same image, bit for bit (max |difference| = 0)
    np.testing.assert_array_equal(
        _frames(tmp_path / "turned", 1)[0], _frames(tmp_path / "rolled", 1)[0]
    )
    # and the turn is a real one: against the unturned map's image it differs
    unturned = _relit_with(ds, 0, _map_lights(_env(ds, 0)))
    assert np.abs(_frames(tmp_path / "turned", 1)[0] - unturned).max() > 0.05


def test_probe_rotate_turns_a_mirror_balls_light(tiny, tmp_path):
    ds = Dataset(tiny)
    ball = ProbeSource.from_dataset(ds).frame(0)
    normals = fibonacci_sphere(2000)
    r_y = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # R_y(90): +X -> -Z
    camera = turned_camera(ds.probe.camera, 90.0)
    # The world the ball shows turned by R_y: the irradiance of the turned lights at n is
    # the unturned one's at R_y^T n. Relative RMS over 2000 normals, measured 8e-10 for
    # the paper's LL (a quarter turn is two whole LL columns: the colours move one cell
    # over), 4.3e-4 for the fast preset's hybrid_fast (its cells' centroids and SH fit
    # again in the turned world), 0.7 % for quality mode's median cut; the turn the wrong
    # way is 34 % / 24 % off, no turn 25 % / 17 %.
    for cfg, tolerance in (
        (apply_overrides(preset("fast"), ["sampler=ll"]), 1e-6),
        (preset("fast"), 2e-3),
        (preset("quality"), 0.02),
    ):
        mode = cfg.sampler
        plain = Pipeline(ds.virtual_camera, ds.probe.camera, cfg)._lights(cfg, ball, 0)
        turned = Pipeline(ds.virtual_camera, camera, cfg)._lights(cfg, ball, 0)
        err = relative_rms(
            light_irradiance(turned, normals), light_irradiance(plain, normals @ r_y)
        )
        assert err < tolerance, (mode, err)
    # the command line: the data set's own ball, turned, recorded in timings.json
    timings = _run(tiny, tmp_path / "run", "--probe-rotate", "-45", "--frames", "1")
    assert timings["probe"]["kind"] == "ball" and timings["probe"]["rotation_deg"] == -45.0


# ------------------------------------------------------------------------- angular maps
def test_angular_map_lights_as_its_lat_long_conversion(tiny, tmp_path):
    ds = Dataset(tiny)
    angular = latlong_to_angular(_env(ds, 0), 128)
    write_exr(tmp_path / "probe_angular.exr", angular)
    source = open_probe(tmp_path / "probe_angular.exr")
    assert isinstance(source, EnvProbeSource) and source.kind == "angular"
    # the file's light is its conversion to lat-long at half its size, exactly
    np.testing.assert_array_equal(source.frame(0), angular_to_latlong(angular, 64).data)
    # ... which lights as the lat-long map it was made from: irradiance of the mode's lights
    # over 2000 normals, relative RMS (measured 0.28 % for fast mode's LL, 0.46 % for
    # quality mode's median cut; the exact irradiance of the round trip is 0.14 % off)
    normals = fibonacci_sphere(2000)
    for mode in ("fast", "quality"):
        cfg = preset(mode)
        got = Pipeline(ds.virtual_camera, LATLONG_PROBE, cfg)._lights(cfg, source.frame(0), 0)
        want = _map_lights(_env(ds, 0), mode)
        assert len(got) == cfg.lights
        err = relative_rms(light_irradiance(got, normals), light_irradiance(want, normals))
        assert err < 0.01, (mode, err)
    timings = _run(
        tiny, tmp_path / "run", "--probe", str(tmp_path / "probe_angular.exr"), "--frames", "1"
    )
    assert timings["probe"]["kind"] == "angular"


def test_real_angular_probe_is_read_as_load_environment_reads_it(real_data):
    grace = real_data / "probes" / "grace_probe_angular_1000.hdr"
    if not grace.is_file():
        pytest.skip(f"{grace} not found")
    source = EnvProbeSource.from_file(grace)
    assert source.kind == "angular" and source.size == (1000, 1000)
    np.testing.assert_array_equal(source.frame(0), load_environment(grace).data)
    normals = fibonacci_sphere(500)
    cfg = preset("fast")
    lights = Pipeline(None, LATLONG_PROBE, cfg)._lights(cfg, source.frame(0), 0)
    exact = exact_irradiance(EnvironmentMap(source.frame(0)).downsampled(64), normals)
    # 64 LL lights on a map with small windows hundreds of times brighter than the mean
    # (measured 6.8 %)
    assert relative_rms(light_irradiance(lights, normals), exact) < 0.12
    with pytest.raises(ValueError, match=r"--probe-format latlong: .*grace_probe_angular_1000"):
        EnvProbeSource.from_file(grace, format="latlong")


# --------------------------------------------------------------------- a folder of maps
def test_env_folder_lights_each_frame_with_its_own_map(tiny, tmp_path):
    ds = Dataset(tiny)
    folder = tmp_path / "envs"
    shutil.copytree(tiny / "env", folder)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ProbeWarning)  # as long as the capture: no warning
        timings = _run(tiny, tmp_path / "run", "--probe", str(folder))
    assert timings["probe"]["kind"] == "latlong" and timings["probe"]["frames"] == 3
    for f, relit in enumerate(_frames(tmp_path / "run", 3)):
        # fast mode's LL sampler passes each map straight through (no temporal state)
        np.testing.assert_allclose(relit, _relit_with(ds, f, _map_lights(_env(ds, f))), atol=1e-6)


def test_probe_folder_without_a_camera_is_maps_or_an_error_that_says_why(tiny, tmp_path):
    # the data set's mirror-ball frames (160x120) are not maps: they need their camera
    with pytest.raises(ValueError, match=r"--probe-camera: .*probe holds HDR images .*160x120"):
        open_probe(tiny / "probe")
    cam = ProbeSource.from_dataset(Dataset(tiny)).camera
    assert isinstance(open_probe(tiny / "probe", cam), ProbeSource)  # with it: a ball
    # a folder of maps whose second file is of another size is refused at that file
    folder = tmp_path / "mixed"
    folder.mkdir()
    shutil.copy(tiny / env_path(0), folder / "a.exr")
    write_exr(folder / "b.exr", np.ones((16, 32, 3), np.float32))
    source = open_probe(folder)
    with pytest.raises(ValueError, match=r"b\.exr: expected a 64x32 latlong map like a\.exr"):
        source.frame(1)


# ---------------------------------------------------------------------------- 8-bit files
def test_8bit_file_works_decoded_from_srgb_and_warns_once(tiny, tmp_path):
    import cv2

    data = read_exr(tiny / env_path(0))
    srgb = linear_to_srgb8(data / 4)
    png = tmp_path / "env8.png"
    cv2.imwrite(str(png), srgb[..., ::-1])
    with pytest.warns(ProbeWarning) as seen:
        timings = _run(tiny, tmp_path / "run", "--probe", str(png))
    clipped = [w for w in seen if issubclass(w.category, ProbeWarning)]
    assert len(clipped) == 1, [str(w.message) for w in clipped]  # once, not per frame
    assert "env8.png: an 8-bit image" in str(clipped[0].message)
    assert "highlights are clipped" in str(clipped[0].message)
    assert len(timings["frames"]) == 3 and timings["probe"]["hdr"] is False
    with pytest.warns(ProbeWarning):
        source = EnvProbeSource.from_file(png)
    # decoded by the sRGB curve (IEC 61966-2-1), not taken as linear codes
    np.testing.assert_array_equal(source.frame(0), srgb8_to_linear_lut()[srgb])


# --------------------------------------------------------------- a probe shorter than the capture
@pytest.fixture
def short_probes(tiny, tmp_path):
    """(name, --probe arguments, probe frame count) of sources shorter than the 3 frames."""
    ds = Dataset(tiny)
    envs = tmp_path / "envs"
    envs.mkdir()
    for f in range(2):
        shutil.copy(tiny / env_path(f), envs / f"{f:06d}.exr")
    balls = tmp_path / "balls"
    balls.mkdir()
    shutil.copy(tiny / "probe" / "000000.exr", balls / "000000.exr")
    cam = tmp_path / "probe_camera.json"
    cam.write_text(json.dumps(ds.probe.camera.to_dict()))
    video = tmp_path / "one.mp4"
    frame = linear_to_srgb8(ProbeSource.from_dataset(ds).frame(0) * 0.5)
    with VideoWriter(video, fps=4) as writer:
        writer.write(frame)
    return {
        "env folder": (["--probe", str(envs)], 2),
        "ball folder": (["--probe", str(balls), "--probe-camera", str(cam)], 1),
        "video": (["--probe", str(video), "--probe-camera", str(cam)], 1),
    }


@pytest.mark.parametrize("kind", ["env folder", "ball folder", "video"])
def test_probe_shorter_than_the_capture_warns_and_holds_its_last_frame(
    tiny, tmp_path, short_probes, kind
):
    argv, count = short_probes[kind]
    out = tmp_path / "run"
    with pytest.warns(ProbeWarning) as seen:
        timings = _run(tiny, out, *argv)
    held = [str(w.message) for w in seen if issubclass(w.category, ProbeWarning)]
    assert len(held) == 1, held
    assert f"the probe has {count} frame{'s' * (count != 1)}, the capture 3" in held[0]
    assert argv[1] in held[0]  # names the probe
    assert len(timings["frames"]) == 3  # every frame of the capture is relit
    assert (out / "frames" / "000002.exr").is_file()
    assert timings["probe"]["held_from_frame"] == count
    if kind == "env folder":
        # frame 2 lit by the last map (frame 1's), exactly as sampled from it
        ds = Dataset(tiny)
        np.testing.assert_allclose(
            _frames(out, 3)[2], _relit_with(ds, 2, _map_lights(_env(ds, 1))), atol=1e-6
        )


def test_video_of_unknown_length_holds_its_last_frame_when_it_ends(tiny, tmp_path):
    ds = Dataset(tiny)
    video = tmp_path / "two.mp4"
    frames = [np.full((120, 160, 3), 60 * (f + 1), np.uint8) for f in range(2)]
    with VideoWriter(video, fps=4) as writer:
        for img in frames:
            writer.write(img)
    source = VideoProbeSource(video, ds.probe.camera)
    source.num_frames = None  # as a container that does not say (MKV)
    held = HeldProbe(source, 3)
    last = held.frame(1)
    with pytest.warns(ProbeWarning, match="two.mp4: the probe has 2 frames, the capture 3"):
        again = held.frame(2)
    np.testing.assert_array_equal(again, last)
    assert held.describe()["held_from_frame"] == 2


def test_static_env_file_is_never_short(tiny, tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("error", ProbeWarning)
        held = HeldProbe(EnvProbeSource.from_file(tiny / env_path(0)), 1000)
        assert held.frame(999) is held.frame(0)  # one array: its lights are sampled once


# ------------------------------------------------------------------------------ bad input
def test_env_probe_bad_input_is_one_line_and_exit_2(tiny, tmp_path, capfd):
    base = ["run", str(tiny), "--out", str(tmp_path / "o"), *RUN]
    env0 = str(tiny / env_path(0))
    corrupt_hdr = tmp_path / "corrupt.hdr"
    corrupt_hdr.write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 8 +X 16\n" + b"\x07" * 9)
    truncated = tmp_path / "truncated.exr"
    truncated.write_bytes((tiny / env_path(0)).read_bytes()[:2000])  # OpenEXR prints its own
    wide = tmp_path / "wide.exr"
    write_exr(wide, np.ones((32, 96, 3), np.float32))
    square = tmp_path / "square.hdr"
    write_hdr(square, np.ones((32, 32, 3), np.float32))
    nan = tmp_path / "nan.exr"
    bad = np.ones((32, 64, 3), np.float32)
    bad[3, 4] = np.nan
    write_exr(nan, bad)
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps(Dataset(tiny).probe.camera.to_dict()))
    cases = [
        (["--probe", str(corrupt_hdr)], "corrupt.hdr: not a readable RGB HDR image"),
        (["--probe", str(truncated)], "truncated.exr: not a readable"),
        (["--probe", str(tmp_path / "missing.exr")], "missing.exr: no such data set"),
        (
            ["--probe", str(wide)],
            "wide.exr: expected a 2:1 lat-long or a square angular environment map, got 96x32",
        ),
        (
            ["--probe", str(square), "--probe-format", "latlong"],
            "--probe-format latlong: " + str(square) + ": expected a 2:1 latlong map, got 32x32",
        ),
        (
            ["--probe", env0, "--probe-format", "angular"],
            "expected a square angular map, got 64x32",
        ),
        (
            ["--probe", env0, "--probe-format", "cube"],
            "--probe-format: expected latlong or angular",
        ),
        (["--probe-format", "latlong"], "--probe-format: only with --probe"),
        (
            ["--probe", env0, "--probe-rotate", "abc"],
            "--probe-rotate: expected a finite number of degrees, got 'abc'",
        ),
        (["--probe", env0, "--probe-rotate", "inf"], "--probe-rotate: expected a finite number"),
        (["--probe", str(nan)], "nan.exr: expected finite radiance, got 3 NaN"),
        (["--probe", env0, "--probe-camera", str(cam)], "got an image"),
        (["--probe", str(tiny / "probe")], "--probe-camera: " + str(tiny / "probe") + " holds HDR"),
        (
            ["--probe", str(tiny), "--probe-format", "latlong"],
            "--probe-format: only for environment map files or folders, got a data set",
        ),
    ]
    for extra, match in cases:
        _one_line_exit_2([*base, *extra], capfd, match)
    assert not (tmp_path / "o").exists()


def test_follow_with_a_shorter_env_folder_holds_its_last_map(tiny, tmp_path):
    envs = tmp_path / "envs"
    envs.mkdir()
    for f in range(2):
        shutil.copy(tiny / env_path(f), envs / f"{f:06d}.exr")
    out = tmp_path / "run"
    argv = ["run", str(tiny), "--follow", "--out", str(out), *RUN, "--probe", str(envs)]
    # the length of a followed capture is not known: the warning comes at its frame 2
    with pytest.warns(ProbeWarning, match="the probe has 2 frames, fewer than the capture"):
        assert main([*argv, "--idle-timeout", "1"]) == 0
    timings = json.loads((out / "timings.json").read_text())
    assert len(timings["frames"]) == 3 and timings["probe"]["held_from_frame"] == 2
