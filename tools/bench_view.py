"""Benchmarks of the browser viewer (``hullsplat bench view``), driven in a real browser.

Debian's Chromium (``chromium`` on the PATH), headless, through Playwright, opens a
:class:`tools.view.Viewer` of the demo data set (generated into a temporary folder unless
``out/demo/dataset`` already holds it) at 512x512:

- ``view/interactive_fps``: background images received by the browser per second while
  its camera moves (mouse drags, fast mode), counted from the viewer's websocket frames as
  the browser receives them (:class:`BrowserWatch`).
- ``view/mode_switch_ms``: from the click on the quality-mode switch to the browser's
  receipt of the first image rendered in quality mode (the status line sent with each
  image names its mode); median of repeats, the camera still.

The Chromium and Playwright helpers here (:func:`launch_browser`, :class:`BrowserWatch`,
:func:`drag`) are those of ``tests/tools/test_view.py`` too.
"""

from __future__ import annotations

import re
import shutil
import statistics
import tempfile
import threading
import time
from pathlib import Path

#: Chromium's flags for a headless machine without a GPU: WebGL on SwiftShader.
CHROMIUM_ARGS = (
    "--headless=new",
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-dev-shm-usage",
)
#: The browser window, CSS pixels: square, so the canvas's aspect is the render's.
VIEWPORT = {"width": 800, "height": 800}

_STATUS = re.compile(r"image (\d+) · frame (\d+) · \*\*(\w+)\*\*")


def browser_missing() -> str | None:
    """Why the browser tests and benchmark cannot run here (None: they can)."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install playwright; the dev extra has it)"
    if shutil.which("chromium") is None:
        return "chromium is not on the PATH (Debian: apt-get install chromium; make browser)"
    return None


def launch_browser(playwright):
    """Debian's Chromium, headless, through Playwright (its own browsers are not used)."""
    return playwright.chromium.launch(
        executable_path=shutil.which("chromium"), args=list(CHROMIUM_ARGS)
    )


def decode_frame(payload: bytes) -> list[dict]:
    """The viser messages in one websocket frame from the server (its wire format: two
    little-endian uint64 sizes, zstd-compressed msgpack, raw buffers)."""
    import msgspec
    import zstandard

    if not isinstance(payload, bytes | bytearray) or len(payload) < 16:
        return []
    size = int.from_bytes(payload[0:8], "little")
    csize = int.from_bytes(payload[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(payload[16 : 16 + csize], max_output_size=size)
    return list(msgspec.msgpack.decode(inner).get("messages", ()))


class BrowserWatch:
    """What one page receives from the viewer: each background image, labelled with the
    status line sent just before it (image number, frame, mode).

    Attributes
    ----------
    images : list[tuple[float, int, int, str]]
        (``time.time()`` of receipt, image number, frame, mode) per background image.
    """

    def __init__(self, page):
        self.images: list[tuple[float, int, int, str]] = []
        self._label = (0, -1, "?")
        self._lock = threading.Lock()
        page.on("websocket", lambda ws: ws.on("framereceived", self._frame))

    def _frame(self, payload) -> None:
        now = time.time()
        for msg in decode_frame(payload):
            kind = msg.get("type")
            if kind == "GuiUpdateMessage":
                text = (msg.get("updates") or {}).get("_markdown")
                m = _STATUS.search(text) if isinstance(text, str) else None
                if m:
                    self._label = (int(m.group(1)), int(m.group(2)), m.group(3))
            elif kind == "BackgroundImageMessage" and self._label[0] > 0:  # not the backlog's
                with self._lock:
                    self.images.append((now, *self._label))

    def count(self) -> int:
        with self._lock:
            return len(self.images)

    def wait(self, page, predicate, timeout_s: float, what: str):
        """Pump the page's events until ``predicate(images)`` is true; the images then.
        TimeoutError naming ``what`` after ``timeout_s``."""
        end = time.time() + timeout_s
        while time.time() < end:
            with self._lock:
                images = list(self.images)
            if predicate(images):
                return images
            page.wait_for_timeout(20)
        raise TimeoutError(f"{what}: not seen within {timeout_s:g} s")


def drag(page, dx: float, dy: float = 0.0, steps: int = 20, pause_ms: float = 15.0) -> None:
    """A mouse drag from the canvas's centre (orbits the camera)."""
    x0, y0 = VIEWPORT["width"] * 0.35, VIEWPORT["height"] * 0.5
    page.mouse.move(x0, y0)
    page.mouse.down()
    for k in range(1, steps + 1):
        page.mouse.move(x0 + dx * k / steps, y0 + dy * k / steps)
        page.wait_for_timeout(pause_ms)
    page.mouse.up()


def open_viewer(page, viewer, watch: BrowserWatch, timeout_s: float = 120.0):
    """Load the viewer's page and wait for its first image (compilation included)."""
    page.goto(viewer.url)
    watch.wait(page, lambda im: len(im) >= 1, timeout_s, "the first image")


def _interactive_fps(page, watch: BrowserWatch, seconds: float) -> tuple[float, set]:
    """Images per second the browser receives while drags turn its camera for ``seconds``
    (back and forth), and the modes they were rendered in."""
    t0 = time.time()
    sign = 1
    while time.time() - t0 < seconds:
        drag(page, 150 * sign, steps=30, pause_ms=10)
        sign = -sign
    t1 = time.time()
    received = [im for im in watch.images if t0 <= im[0] <= t1]
    return len(received) / (t1 - t0), {im[3] for im in received}


def _mode_switch_ms(page, watch: BrowserWatch) -> float:
    """Milliseconds from the click on the quality-mode switch to the browser's receipt of
    the first quality image (the switch is clicked back to fast after it)."""
    switch = page.get_by_label("Quality mode")
    n = watch.count()
    t_click = time.time()
    switch.set_checked(True)  # a click, and a check that it took
    images = watch.wait(
        page, lambda im: any(x[3] == "quality" for x in im[n:]), 300, "the first quality image"
    )
    first = next(x for x in images[n:] if x[3] == "quality")
    switch.set_checked(False)
    n = watch.count()
    watch.wait(page, lambda im: any(x[3] == "fast" for x in im[n:]), 120, "a fast image")
    page.wait_for_timeout(500)
    return (first[0] - t_click) * 1e3


def run(bench, quick: bool = False) -> None:
    reason = browser_missing()
    if reason:
        print(f"bench view: skipped ({reason})")
        return
    import numpy as np
    from hullsplat.hull.dataset import Dataset
    from playwright.sync_api import sync_playwright

    from .bench_pipeline import _demo_dataset
    from .view import LightOption, Viewer
    from .viewpoint import resolve_view

    if not quick:
        bench.probe_speed("view")
    with tempfile.TemporaryDirectory(prefix="hullsplat-bench-view-") as tmp:
        ds = Dataset(_demo_dataset(Path(tmp)))
        camera, _ = resolve_view(ds, None)
        lights = [LightOption("data set mirror ball", Path(ds.root))]
        viewer = Viewer(ds, camera or ds.virtual_camera, lights, size=(512, 512), port=0)
        viewer.start()
        try:
            with sync_playwright() as pw:
                browser = launch_browser(pw)
                try:
                    page = browser.new_page(viewport=VIEWPORT)
                    watch = BrowserWatch(page)
                    open_viewer(page, viewer, watch)
                    # warm-up: both modes' kernels compiled and run once, the camera moved
                    _mode_switch_ms(page, watch)
                    drag(page, 60)
                    page.wait_for_timeout(1000)

                    windows = [_interactive_fps(page, watch, 3.0) for _ in range(1 if quick else 3)]
                    fps = [w[0] for w in windows]
                    modes = set().union(*(w[1] for w in windows))
                    bench.metric("view/interactive_fps", statistics.median(fps), "frames/s")
                    print(
                        f"  {len(fps)} windows of 3 s: {', '.join(f'{v:.1f}' for v in fps)} "
                        f"frames/s; rendered in {', '.join(sorted(modes))} mode"
                    )

                    page.wait_for_timeout(1000)
                    ms = np.array([_mode_switch_ms(page, watch) for _ in range(2 if quick else 5)])
                    bench.results["view/mode_switch"] = {
                        "median_ms": float(np.median(ms)),
                        "p90_ms": float(np.percentile(ms, 90)),
                        "min_ms": float(ms.min()),
                        "n": len(ms),
                    }
                    bench.metric("view/mode_switch_ms", float(np.median(ms)), "ms")
                    print(f"  each: {', '.join(f'{v:.0f}' for v in ms)} ms")
                except TimeoutError as e:
                    errors = "; ".join(viewer.render_errors[-2:]) or "none"
                    raise TimeoutError(
                        f"bench view: {e} (the server's last errors: {errors})"
                    ) from None
                finally:
                    browser.close()
        finally:
            viewer.stop()
