"""``hullsplat view``: the live viewer, driven in a real browser (Debian's Chromium through
Playwright), and its bad inputs.

The browser tests open the viewer of the tiny data set (4 cameras at 128x128, 3 frames,
a mirror-ball video) at 256x256, move its camera with the mouse, and compare what the
server rendered for that camera with a direct :meth:`Pipeline.process` of it.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from hullsplat.hull.dataset import Dataset
from hullsplat.tools import bench_view as bv
from hullsplat.tools.cli import main
from hullsplat.tools.pipeline import FrameInput, Pipeline, ProbeSource
from hullsplat.tools.view import LightOption, Viewer, camera_from_viser, viser_from_camera

SIZE = (256, 256)


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR in dB of two linear images over [0, 1] (inf when equal)."""
    mse = float(np.mean((np.clip(a, 0, 1) - np.clip(b, 0, 1)) ** 2))
    return float("inf") if mse == 0 else float(10 * np.log10(1.0 / mse))


def _hdr(path: Path) -> Path:
    """A small lat-long sky: blue above, brown below, a bright sun."""
    from hullsplat.lighting.hdr_io import write_hdr

    h = 32
    env = np.zeros((h, 2 * h, 3), np.float32)
    env[: h // 2] = (0.3, 0.5, 1.0)
    env[h // 2 :] = (0.3, 0.2, 0.1)
    env[6:9, 20:23] = (2000.0, 1800.0, 1500.0)  # the sun: most of the light
    write_hdr(path, env)
    return path


@pytest.fixture(scope="module")
def lights_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("view_lights")
    _hdr(d / "sky.hdr")
    (d / "broken.hdr").write_bytes(b"#?RADIANCE\nthis is not a picture\n")
    return d


# ------------------------------------------------------------------------ bad input, no browser
def test_a_missing_data_set_is_one_line_and_exit_2(tmp_path, capsys):
    missing = tmp_path / "nowhere"
    assert main(["view", str(missing)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(missing) in err[0] and err[0].startswith("hullsplat: error:")


@pytest.mark.parametrize(
    "extra, says",
    [
        (["--size", "big"], "--size: expected WIDTHxHEIGHT"),
        (["--probe", "no-such.hdr"], "--probe: no-such.hdr: no such file"),
        (["--port", "70000"], "--port: expected 0..65535"),
        (["--host", "203.0.113.9"], "--host: cannot listen on '203.0.113.9'"),  # TEST-NET-3
    ],
)
def test_bad_options_are_one_line_and_exit_2(tiny, capsys, extra, says):
    assert main(["view", str(tiny), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0]


def _viewer(ds: Dataset, lights, port=0, host="127.0.0.1") -> Viewer:
    return Viewer(ds, ds.virtual_camera, lights, size=SIZE, host=host, port=port)


def test_a_port_in_use_is_skipped_with_a_note(tiny):
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    port = busy.getsockname()[1]
    try:
        viewer = _viewer(Dataset(tiny), [], port=port)
        try:
            assert viewer.port != port
            assert any(
                f"port {port} is in use" in n and str(viewer.port) in n for n in viewer.notes
            )
        finally:
            viewer.stop()
    finally:
        busy.close()


def test_a_folder_of_ball_frames_is_offered_with_its_probe_camera(tiny, tmp_path, capsys):
    """``--probe FOLDER --probe-camera CAM``: the folder's ball frames lit through the
    camera given, as ``run`` reads them; an HDR file beside it needs no camera."""
    import shutil

    from hullsplat.tools.view import light_options, open_light

    ds = Dataset(tiny)
    frames = tmp_path / "ball"
    shutil.copytree(tiny / "probe", frames)
    hdr = tmp_path / "sky.hdr"
    from hullsplat.lighting.hdr_io import write_hdr

    write_hdr(hdr, np.full((16, 32, 3), 0.5, np.float32))
    options = light_options(ds, [str(frames), str(hdr)], ds.probe.camera)
    assert [o.camera is ds.probe.camera for o in options[:2]] == [True, False]
    source = open_light(options[0])
    np.testing.assert_array_equal(source.frame(1), ProbeSource.from_dataset(ds).frame(1))
    # without --probe, --probe-camera has nothing to film
    assert main(["view", str(tiny), "--probe-camera", str(tiny / "dataset.json")]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line == (
        "hullsplat: error: --probe-camera: only with --probe FOLDER or VIDEO of ball frames"
    )


def test_listens_on_loopback_and_serves_no_data_set_file(tiny):
    viewer = _viewer(Dataset(tiny), [])
    try:
        assert viewer.url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(viewer.url + "/", timeout=10) as r:
            assert r.status == 200  # viser's own page
        for path in ("/dataset.json", f"/{tiny}/dataset.json", "/../../../../etc/passwd"):
            with pytest.raises(urllib.error.HTTPError) as e:
                urllib.request.urlopen(viewer.url + path, timeout=10)
            assert e.value.code == 404
        # not on the machine's other addresses (where it has one)
        try:
            other = socket.gethostbyname(socket.gethostname())
        except OSError:
            other = "127.0.0.1"
        if not other.startswith("127."):
            with pytest.raises(OSError):
                socket.create_connection((other, viewer.port), timeout=2).close()
    finally:
        viewer.stop()


def test_the_command_prints_its_address_and_ctrl_c_ends_it_cleanly(tiny):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "hullsplat.tools.cli", "view", str(tiny), "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        line = ""
        end = time.time() + 120
        while time.time() < end and "open http" not in line:
            line = proc.stdout.readline()
            if not line and proc.poll() is not None:
                break
        m = re.search(r"open (http://127\.0\.0\.1:(\d+))", line)
        assert m, f"no address printed: {line!r}"
        with urllib.request.urlopen(m.group(1) + "/", timeout=10) as r:
            assert r.status == 200
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    assert "hullsplat view: stopped" in out


# ------------------------------------------------------------------------ in the browser
@pytest.fixture(scope="module")
def playwright_or_skip():
    reason = bv.browser_missing()
    if reason:
        pytest.skip(reason)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = bv.launch_browser(pw)
        yield browser
        browser.close()


@pytest.fixture(scope="module")
def live(tiny, lights_dir, playwright_or_skip):
    ds = Dataset(tiny)
    lights = [
        LightOption("data set mirror ball", Path(tiny)),
        LightOption("sky.hdr", lights_dir / "sky.hdr"),
        LightOption("broken.hdr", lights_dir / "broken.hdr"),
    ]
    viewer = _viewer(ds, lights).start()
    yield viewer, playwright_or_skip
    viewer.stop()


def _page(browser):
    page = browser.new_page(viewport=bv.VIEWPORT)
    return page, bv.BrowserWatch(page)


def _session_of(viewer, before: set):
    end = time.time() + 30
    while time.time() < end:
        new = set(viewer.sessions) - before
        if new:
            return viewer.sessions[new.pop()]
        time.sleep(0.05)
    raise TimeoutError("no session for the new page")


@contextlib.contextmanager
def _opened(live):
    """A new page on the live viewer: (viewer, page, its image watch, its session, its first
    image)."""
    viewer, browser = live
    before = set(viewer.sessions)
    page, watch = _page(browser)
    try:
        bv.open_viewer(page, viewer, watch)
        s = _session_of(viewer, before)
        yield viewer, page, watch, s, _started(viewer, s, page)
    finally:
        page.close()


def _settled(viewer, session, page, after_seq: int, timeout=120.0):
    """The session's last image once its camera is still and the image is in the chosen
    mode, newer than ``after_seq``."""
    end = time.time() + timeout
    while time.time() < end:
        last = session.last
        if (
            last is not None
            and last.seq > after_seq
            and session.done_final
            and session.done_version == session.version
            and time.monotonic() - session.moved_at > 0.5
        ):
            return last
        page.wait_for_timeout(50)
    raise TimeoutError("the view did not settle")


def _started(viewer, session, page, timeout=60.0):
    """The session's first settled image from the starting view (a new page may report
    viser's default pose for a moment before the server's initial camera reaches it)."""
    end = time.time() + timeout
    seq = 0
    while time.time() < end:
        last = _settled(viewer, session, page, seq, timeout=end - time.time())
        if np.abs(last.camera.center - viewer.virtual.center).max() < 1e-3:
            return last
        seq = last.seq
    raise TimeoutError("the page never reported the starting view")


def _close_toasts(page):
    # viser's "software WebGL" notice would cover part of the screenshots
    for button in page.locator(".mantine-Notification-closeButton").all():
        try:
            button.click(timeout=1000)
        except Exception:
            pass


def _screenshot(page, path: Path) -> np.ndarray:
    import cv2

    page.screenshot(path=str(path))
    return cv2.imread(str(path))


def _direct(ds: Dataset, last) -> np.ndarray:
    """The same view rendered directly by a fresh Pipeline, lit by the data set's ball."""
    probe = ProbeSource.from_dataset(ds)
    frame = FrameInput(
        last.frame, ds.cameras, ds.masks(last.frame), ds.images(last.frame), probe.frame(last.frame)
    )
    return Pipeline(last.camera, probe.camera, last.config).process(frame).image


def test_the_browser_camera_drives_the_view_and_the_mode_switch(live, tmp_path):
    viewer, browser = live
    ds = viewer.dataset
    before = set(viewer.sessions)
    page, watch = _page(browser)
    try:
        bv.open_viewer(page, viewer, watch)
        session = _session_of(viewer, before)
        first = _started(viewer, session, page)
        # the browser starts at the data set's virtual camera: its centre and axis (viser
        # sends float32 poses; 1e-5 m and 1e-5 rad are their rounding at these distances)
        np.testing.assert_allclose(first.camera.center, ds.virtual_camera.center, atol=1e-5)
        np.testing.assert_allclose(first.camera.R[2], ds.virtual_camera.R[2], atol=1e-5)
        _close_toasts(page)
        page.wait_for_timeout(300)
        shot1 = _screenshot(page, tmp_path / "1_start.png")

        bv.drag(page, 120, 20)
        moved = _settled(viewer, session, page, first.seq)
        shot2 = _screenshot(page, tmp_path / "2_moved.png")
        angle = np.degrees(np.arccos(np.clip(moved.camera.R[2] @ first.camera.R[2], -1, 1)))
        assert angle > 5, f"the drag turned the camera by {angle:.2f} degrees only"
        assert moved.config.name == "fast"
        # what the server rendered for the browser's camera is what the pipeline renders
        # for it directly; 40 dB: the bar (equal lights and settings give the same
        # image up to the threads' order of summation)
        direct = _direct(ds, moved)
        psnr = _psnr(moved.image, direct)
        assert psnr >= 40.0, f"the server's image is {psnr:.1f} dB from the direct render"
        assert np.abs(moved.image - first.image).mean() > 1e-3  # a new view, not the old one
        # the browser shows it: the screenshots differ outside the GUI panel (its right 340
        # pixels); 2 grey levels on average: a turned object against a mean of ~0 when equal
        diff = np.abs(shot2[:, :450].astype(int) - shot1[:, :450].astype(int)).mean()
        assert diff > 2.0, f"the browser's picture changed by {diff:.2f} grey levels only"

        # the mode switch: the next image is rendered in quality mode
        n = watch.count()
        page.get_by_label("Quality mode").set_checked(True)  # a click, checked to have taken
        images = watch.wait(
            page, lambda im: any(x[3] == "quality" for x in im[n:]), 300, "a quality image"
        )
        assert images[n][3] == "quality"  # the first image after the click
        q = _settled(viewer, session, page, moved.seq)
        assert q.config.name == "quality" and q.config.shadows and q.config.render.mode == "ewa"
        _screenshot(page, tmp_path / "3_quality.png")
        page.get_by_label("Quality mode").set_checked(False)  # back to fast for the others
        _settled(viewer, session, page, q.seq)
    finally:
        page.close()


def test_two_browsers_have_a_camera_each(live, tmp_path):
    viewer, browser = live
    before = set(viewer.sessions)
    page_a, watch_a = _page(browser)
    try:
        bv.open_viewer(page_a, viewer, watch_a)
        a = _session_of(viewer, before)
        page_b, watch_b = _page(browser)
        try:
            bv.open_viewer(page_b, viewer, watch_b)
            b = _session_of(viewer, before | {a.id})
            a0 = _started(viewer, a, page_a)
            b0 = _started(viewer, b, page_b)
            bv.drag(page_a, -150)
            a1 = _settled(viewer, a, page_a, a0.seq)
            page_b.wait_for_timeout(500)
            # 1e-3: a turn of 0.06 degrees; the drag turns A by tens of degrees
            assert np.abs(a1.camera.R - a0.camera.R).max() > 1e-3
            assert np.abs(b.camera.R - b0.camera.R).max() < 1e-9  # B's camera did not move
            assert b.last.seq == b0.seq  # and B was sent nothing new
        finally:
            page_b.close()
        # a browser that leaves ends its session only: A still gets images
        end = time.time() + 10
        while b.id in viewer.sessions and time.time() < end:
            time.sleep(0.05)
        assert b.id not in viewer.sessions and a.id in viewer.sessions
        bv.drag(page_a, 100)
        _settled(viewer, a, page_a, a1.seq)
    finally:
        page_a.close()


def _pick(page, label: str, option: str):
    """Choose ``option`` in the GUI's dropdown ``label`` (a Mantine select)."""
    page.get_by_role("combobox", name=label).click()
    page.get_by_role("option", name=option).click()


def test_an_unreadable_probe_keeps_the_last_light_and_says_why(live, tmp_path):
    with _opened(live) as (viewer, page, watch, s, first):
        _pick(page, "Probe", "sky.hdr")
        sky = _settled(viewer, s, page, first.seq)
        assert sky.light_index == 1
        assert np.abs(sky.image - first.image).mean() > 1e-3  # another light, another image
        _pick(page, "Probe", "broken.hdr")
        page.get_by_text("previous light is kept", exact=False).wait_for(timeout=10_000)
        end = time.time() + 10
        while "broken.hdr" not in s.error and time.time() < end:
            page.wait_for_timeout(50)
        assert "broken.hdr" in s.error and "previous light is kept" in s.error
        shown = page.get_by_text("previous light is kept", exact=False).inner_text()
        assert "broken.hdr" in shown  # the GUI names the file
        assert s.light.index == 1  # still the sky
        bv.drag(page, 80)
        after = _settled(viewer, s, page, sky.seq)
        assert after.light_index == 1
        _screenshot(page, tmp_path / "broken_probe.png")


def test_step_settings_and_show_change_the_next_image(live):
    with _opened(live) as (viewer, page, watch, s, first):
        assert first.frame == 0
        page.get_by_role("button", name="Step").click()
        stepped = _settled(viewer, s, page, first.seq)
        assert stepped.frame == 1
        pipeline = s.light.pipeline
        _pick(page, "Sampler", "ll")
        ll = _settled(viewer, s, page, stepped.seq)
        assert ll.config.sampler == "ll" and ll.config.name == "fast"  # the next image has it
        assert s.light.pipeline is pipeline  # and nothing was restarted for it
        _pick(page, "Show", "depth")
        depth = _settled(viewer, s, page, ll.seq)
        assert depth.show == "depth"
        grey = depth.picture[..., 0].astype(int)
        assert np.array_equal(grey, depth.picture[..., 2].astype(int))  # a grey picture
        assert grey.max() == 255  # the nearest surface point is white


def test_camera_from_viser_matches_the_session_camera(live):
    """What the server keeps as the session's camera is camera_from_viser of the browser's."""
    with _opened(live) as (viewer, page, watch, s, last):
        cam = s.client.camera
        again = camera_from_viser(cam.position, cam.wxyz, cam.fov, cam.aspect, SIZE)
        np.testing.assert_allclose(again.R, last.camera.R, atol=1e-12)  # the same numbers
        assert (last.camera.width, last.camera.height) == SIZE


def test_a_frustum_click_jumps_there_and_the_light_turns(live):
    """A click on a capture camera's frustum (its apex, where its lines meet) moves the
    browser's camera to that camera, and the server renders from there; the rotation
    slider turns the light, and the image changes with it."""
    ds = live[0].dataset
    with _opened(live) as (viewer, page, watch, s, first):
        _close_toasts(page)
        page.mouse.move(300, 400)
        for _ in range(10):  # zoom out until the rig's frusta are in view
            page.mouse.wheel(0, 400)
            page.wait_for_timeout(50)
        last = _settled(viewer, s, page, first.seq)
        c = s.client.camera
        canvas = camera_from_viser(
            c.position, c.wxyz, c.fov, c.aspect, (bv.VIEWPORT["width"], bv.VIEWPORT["height"])
        )
        scale = viewer.frustum_scale

        def edge_points(cam):
            """Points on the frustum's four edges (apex to far corners), a quarter to
            three quarters of the way out: where a click hits its lines."""
            _, wxyz, fov, aspect = viser_from_camera(cam)
            tf = np.tan(fov / 2)
            corners = np.array(
                [[sx * aspect * tf, sy * tf, 1.0] for sx in (-1, 1) for sy in (-1, 1)]
            )
            return np.array(
                [cam.center + f * scale * (cam.R.T @ c) for f in (0.5, 0.25, 0.75) for c in corners]
            )

        def clickable(points):
            uv, _, ok = canvas.project(points)
            # left of the GUI panel (its 340 pixels on the right), inside the window
            keep = ok & (uv[:, 0] > 5) & (uv[:, 0] < 440) & (uv[:, 1] > 5) & (uv[:, 1] < 795)
            return uv[keep]

        targets = [i for i, cam in enumerate(ds.cameras) if len(clickable(edge_points(cam)))]
        assert targets, "no capture camera's frustum in view"
        target = targets[0]
        jumped = False
        for x, y in clickable(edge_points(ds.cameras[target])):
            # +0.5: the camera's pixel centres are at integers, CSS pixels' at half-integers
            page.mouse.click(float(x) + 0.5, float(y) + 0.5)
            end = time.time() + 3
            while time.time() < end and not jumped:
                jumped = np.abs(s.camera.center - ds.cameras[target].center).max() < 1e-4
                page.wait_for_timeout(50)
            if jumped:
                break
        assert jumped, "no click on the frustum's edges moved the camera there"
        last = _settled(viewer, s, page, last.seq)
        # 1e-4 m: float32 poses through the browser (see above), at a few metres
        np.testing.assert_allclose(last.camera.center, ds.cameras[target].center, atol=1e-4)
        # 1e-4: the capture camera's axis, through the orbit target on it
        np.testing.assert_allclose(last.camera.R[2], ds.cameras[target].R[2], atol=1e-4)

        _pick(page, "Probe", "sky.hdr")
        sky = _settled(viewer, s, page, last.seq)
        assert (sky.light_index, sky.rotation_deg) == (1, 0.0)
        # the rotation slider's thumb, by keyboard: End is its maximum, 180 degrees
        slider_id = page.locator("label", has_text="Rotate about up, deg").get_attribute("for")
        page.locator(f"[id='{slider_id}'] [role=slider]").focus()
        page.keyboard.press("End")
        turned = _settled(viewer, s, page, sky.seq)
        end = time.time() + 10
        while turned.rotation_deg != 180.0 and time.time() < end:
            turned = _settled(viewer, s, page, turned.seq, timeout=end - time.time())
        assert turned.rotation_deg == 180.0 and turned.light_index == 1
        # the sun went half a turn around the object: its shading differs
        region = np.any(sky.image > 0, axis=-1)
        change = np.abs(turned.image - sky.image)[region].mean() / sky.image[region].mean()
        # 0.2: the half turn changed it by 4.3 here (the sun now lights the side the view
        # sees); a quarter turn by 0.48, and a quarter turn of a sun 25 times dimmer
        # (a third of the light) by 0.03
        assert change > 0.2


def test_play_advances_the_frames_and_pause_stops_them(live):
    with _opened(live) as (viewer, page, watch, s, _):
        play = page.get_by_role("button", name="Play / pause")
        n = watch.count()
        play.click()
        # the tiny data set's 3 frames at its 4 frames/s: 1, 2, 0 within a second or so
        images = watch.wait(
            page, lambda im: {x[2] for x in im[n:]} >= {0, 1, 2}, 30, "three frames played"
        )
        play.click()
        end = time.time() + 10
        while s.playing and time.time() < end:
            page.wait_for_timeout(50)
        assert not s.playing
        still = s.frame
        page.wait_for_timeout(1000)
        assert s.frame == still  # paused
        assert s.frame_slider.value == still  # the slider follows the frames
        assert len(images) > n
