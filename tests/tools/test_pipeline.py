"""The frame pipeline on the tiny synthetic data set: modes, schedules, the run command's outputs."""

import json
import shutil
import subprocess

import numpy as np
import pytest
from hullsplat.hull.dataset import Dataset
from hullsplat.tools.cli import main
from hullsplat.tools.modes import ModeSchedule, apply_overrides, preset
from hullsplat.tools.pipeline import Pipeline, ProbeSource, dataset_frames

# The `tiny` fixture (the tiny recipe's data set) is in conftest.py.


def test_schedule_parsing():
    s = ModeSchedule.parse("0:fast,24:quality")
    assert [s.mode_at(f) for f in (0, 23, 24, 99)] == ["fast", "fast", "quality", "quality"]
    assert ModeSchedule.parse("quality").mode_at(5) == "quality"
    assert ModeSchedule.parse("10:quality").mode_at(3) == "fast"  # before the first entry: fast
    for bad, match in (
        ("0:slow", "mode: expected"),
        ("5:fast,2:quality", "must increase"),
        ("x:fast", "FRAME:MODE"),
    ):
        with pytest.raises(ValueError, match=match):
            ModeSchedule.parse(bad)


def test_overrides_from_pairs_and_toml(tmp_path):
    toml = tmp_path / "m.toml"
    toml.write_text('lights = 32\n[normals]\nmethod = "angle"\n[render]\nmode = "ewa"\n')
    cfg = apply_overrides(preset("fast"), ["lights=8", "simplify.target_fraction=0.5"], str(toml))
    assert (cfg.lights, cfg.normals.method, cfg.render.mode) == (8, "angle", "ewa")
    assert cfg.simplify.target_fraction == 0.5
    with pytest.raises(ValueError, match="normals.bogus: unknown setting"):
        apply_overrides(cfg, ["normals.bogus=1"])
    with pytest.raises(ValueError, match="lights: expected an integer"):
        apply_overrides(cfg, ["lights=many"])
    with pytest.raises(ValueError, match="normals.method: expected one of"):
        apply_overrides(cfg, ["normals.method=guess"])
    toml.write_text("[normals]\nnope = 1\n")
    with pytest.raises(ValueError, match=r"m.toml: normals.nope: unknown setting"):
        apply_overrides(cfg, [], str(toml))


def test_mode_switch_changes_exactly_the_scheduled_frames(tiny):
    ds = Dataset(tiny)
    probe = ProbeSource.from_dataset(ds)
    fast_only = list(
        Pipeline(ds.virtual_camera, probe.camera, "fast").run(dataset_frames(ds, probe))
    )
    switched = list(
        Pipeline(ds.virtual_camera, probe.camera, "fast").run(
            dataset_frames(ds, probe), ModeSchedule.parse("0:fast,2:quality")
        )
    )
    assert [r.mode for r in switched] == ["fast", "fast", "quality"]
    assert [r.stats["lights"] for r in switched] == [64, 64, preset("quality").lights]
    for a, b in zip(fast_only[:2], switched[:2], strict=True):
        np.testing.assert_array_equal(a.image, b.image)  # same mode, same frame: same pixels
        assert a.stats == b.stats
    # The quality frame differs from the fast frame by far more than float noise: a mean
    # absolute difference above 1e-4 of the image's mean is a different rendering.
    diff = np.abs(switched[2].image - fast_only[2].image).mean()
    assert diff > 1e-4 * max(fast_only[2].image.mean(), 1e-6)
    assert set(switched[2].timings) >= {
        "hull",
        "texture",
        "normals",
        "surfels",
        "lights",
        "render",
        "total",
    }
    assert switched[2].stats["surfels"] > fast_only[2].stats["surfels"]  # quality does not simplify


def test_run_writes_video_report_and_timings(tiny, tmp_path):
    out = tmp_path / "run"
    assert main(["run", str(tiny), "--out", str(out), "--quiet", "--set", "lights=16"]) == 0
    timings = json.loads((out / "timings.json").read_text())
    assert len(timings["frames"]) == 3
    assert all(f["lights"] == 16 for f in timings["frames"])
    # The relit frames of the tiny set (4 cameras at 128x128: a coarse hull) reach about
    # 19-22 dB against the exact relighting; 15 dB would mean the shading or geometry broke.
    assert timings["psnr_mean_db"] > 15 and 0 < timings["ssim_mean"] <= 1
    assert (out / "relit.mp4").stat().st_size > 1000
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 2 + 3 * 6  # charts + 3 sample rows of 6
    for word in ("Time per stage", "Quality per frame", "Light samplers"):
        assert word in html


def test_run_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such data-set folder" in err[0]
    assert (
        main(
            [
                "run",
                str(tmp_path / "nope"),
                "--out",
                str(tmp_path / "o"),
                "--mode-schedule",
                "0:slow",
            ]
        )
        == 2
    )
    assert "mode: expected" in capsys.readouterr().err


@pytest.mark.slow
def test_report_loads_in_headless_chromium(tiny, tmp_path):
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("chromium not installed (make test installs Debian's chromium where it can)")
    out = tmp_path / "run"
    assert main(["run", str(tiny), "--out", str(out), "--quiet", "--frames", "2"]) == 0
    html = (out / "report.html").read_text()
    probe = (
        "<script>window.__errors=[];window.addEventListener('error',e=>window.__errors.push(String(e.message||e)),true);"
        "const _ce=console.error;console.error=(...a)=>{window.__errors.push(a.join(' '));_ce(...a)};"
        "window.addEventListener('load',()=>{const imgs=[...document.images];"
        "document.body.setAttribute('data-images',imgs.length);"
        "document.body.setAttribute('data-broken',imgs.filter(i=>!i.complete||i.naturalWidth===0).length);"
        "document.body.setAttribute('data-errors',window.__errors.length)});</script>"
    )
    page = tmp_path / "check.html"
    page.write_text(html.replace("<head>", "<head>" + probe, 1))
    proc = subprocess.run(
        [
            browser,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            f"--user-data-dir={tmp_path / 'profile'}",
            "--virtual-time-budget=5000",
            "--dump-dom",
            page.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    dom = proc.stdout
    assert 'data-images="' in dom, proc.stderr[-2000:]
    n_images = int(dom.split('data-images="')[1].split('"')[0])
    assert n_images == html.count("<img ")
    assert 'data-broken="0"' in dom
    assert 'data-errors="0"' in dom


def test_follow_frames_relights_a_folder_while_it_is_filled(tiny, tmp_path):
    import threading
    import time

    from hullsplat.hull.dataset import atomic_write, image_path, mask_path, probe_path
    from hullsplat.tools.pipeline import follow_frames

    ds = Dataset(tiny)
    live = tmp_path / "live"
    live.mkdir()
    arrived = {}

    def capture():  # a capture that writes one frame every 0.6 s, the manifest last
        atomic_write(live / "transforms.json", lambda p: shutil.copy(tiny / "transforms.json", p))
        for f in range(ds.num_frames):
            time.sleep(0.6)
            rels = [image_path(f, c) for c in range(ds.num_cameras)]
            rels += [mask_path(f, c) for c in range(ds.num_cameras)] + [probe_path(f)]
            for k, rel in enumerate(rels):
                (live / rel).parent.mkdir(parents=True, exist_ok=True)
                tmp = live / (rel + ".part")
                shutil.copy(tiny / rel, tmp)
                if k == len(rels) - 1:
                    # stamped before the file that completes the frame appears, so a
                    # follower that sees the frame sees it after this time, however the
                    # threads are scheduled
                    arrived[f] = time.monotonic()
                tmp.rename(live / rel)  # whole files only, as hull.dataset.atomic_write does
        atomic_write(live / "dataset.json", lambda p: shutil.copy(tiny / "dataset.json", p))

    probe = ProbeSource(ds.probe.camera, pattern=str(live / "probe" / "{:06d}.exr"))
    done = list(Pipeline(ds.virtual_camera, probe.camera, "fast").run(dataset_frames(ds)))
    # (that also compiled every kernel, so frames below take milliseconds, not seconds)
    writer = threading.Thread(target=capture)
    writer.start()
    pipe = Pipeline(ds.virtual_camera, probe.camera, "fast")
    seen, images = [], []
    for result in pipe.run(follow_frames(live, probe, idle_timeout_s=60)):
        seen.append((result.index, time.monotonic()))
        images.append(result.image)
    writer.join()
    assert [i for i, _ in seen] == list(range(ds.num_frames))
    # every frame was processed after it arrived, and the first before the capture ended
    assert all(t >= arrived[i] for i, t in seen)
    assert seen[0][1] < arrived[ds.num_frames - 1]
    # the same pixels as relighting the finished data set
    for a, b in zip(done, images, strict=True):
        np.testing.assert_array_equal(a.image, b)


def test_follow_frames_waits_for_a_rig_file_that_is_still_being_written(tiny, tmp_path):
    """A rig file copied in rather than renamed can be seen empty or cut short; the
    follower reads it again until it parses, and names the file if it never does."""
    import threading
    import time

    from hullsplat.tools.pipeline import follow_frames

    ds = Dataset(tiny)
    probe = ProbeSource(ds.probe.camera, pattern=str(tmp_path / "probe" / "{:06d}.exr"))
    live = tmp_path / "live"
    live.mkdir()
    rig = (tiny / "transforms.json").read_text()
    (live / "transforms.json").write_text(rig[: len(rig) // 2])  # half of it, for now
    (live / "dataset.json").write_text('{"num_frames": 0}')  # no frames: ends once the rig is read

    def finish():
        time.sleep(0.3)
        (live / "transforms.json").write_text(rig)

    writer = threading.Thread(target=finish)
    writer.start()
    assert list(follow_frames(live, probe, poll_s=0.01, idle_timeout_s=30)) == []
    writer.join()

    (live / "transforms.json").write_text(rig[: len(rig) // 2])  # and one that stays cut
    with pytest.raises(ValueError, match=r"transforms\.json: not valid JSON"):
        list(follow_frames(live, probe, poll_s=0.01, idle_timeout_s=0.2))


def test_object_window_is_aligned_with_a_margin_and_clamped():
    from hullsplat.tools.pipeline import WINDOW_ALIGN, WINDOW_MARGIN, object_window

    mask = np.zeros((100, 120), bool)
    assert object_window(mask) is None
    mask[30:41, 50:53] = True
    y0, y1, x0, x1 = object_window(mask)
    assert y0 % WINDOW_ALIGN == 0 and x0 % WINDOW_ALIGN == 0
    assert y1 % WINDOW_ALIGN == 0 and x1 % WINDOW_ALIGN == 0
    assert y0 <= 30 - WINDOW_MARGIN and x0 <= 50 - WINDOW_MARGIN
    assert y1 >= 41 + WINDOW_MARGIN and x1 >= 53 + WINDOW_MARGIN
    mask[99, 0] = True  # the image's edges clamp it (rows 30-99, columns 0-52)
    assert object_window(mask) == (24, 100, 0, 56)


def test_the_object_window_gives_the_whole_views_results(tiny):
    """The pipeline runs the per-pixel stages on the window around the object; the same
    stages on the whole view give the same maps and the same image, bit for bit."""
    from hullsplat.hull.texture import texture
    from hullsplat.hull.visual_hull import hull_depth, prepare_frame
    from hullsplat.splat.lowpass import lowpass_depth
    from hullsplat.splat.normals import estimate_normals
    from hullsplat.splat.render import feather_outline, render_surfels
    from hullsplat.splat.simplify import simplify_surfels
    from hullsplat.tools.pipeline import object_window

    ds = Dataset(tiny)
    probe = ProbeSource.from_dataset(ds)
    frame = next(iter(dataset_frames(ds, probe)))
    view = ds.virtual_camera
    pipe = Pipeline(view, probe.camera, "fast")
    cfg = pipe.config
    lights = pipe._lights(cfg, frame.probe, frame.index)
    got = pipe.process(frame, lights=lights)

    hf = prepare_frame(frame.cameras, frame.masks, cfg.hull)
    hd = hull_depth(hf, view)
    y0, y1, x0, x1 = object_window(hd.mask)
    assert (y1 - y0) * (x1 - x0) < 0.5 * hd.mask.size  # the window is a real cut
    depth = lowpass_depth(hd.depth, hd.mask, cfg.lowpass)
    normals = estimate_normals(depth, hd.mask, view, cfg.normals)
    color = texture(hf, frame.images, hd, cfg.texture, normals.normals).color
    surfels = simplify_surfels(depth, hd.mask, normals, color, view, cfg.simplify, cfg.surfels)
    render = render_surfels(surfels.surfels, view, lights, cfg.material, cfg=cfg.render)
    image = feather_outline(render.image, render.mask, cfg.feather_px, cfg.render.background)
    np.testing.assert_array_equal(got.depth, hd.depth)
    np.testing.assert_array_equal(got.normals, normals.normals)
    np.testing.assert_array_equal(got.color, color)
    np.testing.assert_array_equal(got.image, image)
