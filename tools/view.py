"""``hullsplat view``: a live viewer in the browser, on top of :class:`~tools.pipeline.Pipeline`.

The server renders; the browser shows. Each browser (viser "client") gets a session of its
own: its camera drives the session's virtual camera (:func:`camera_from_viser`, exact), and
its GUI holds the session's mode, frame, light and what to show. One render thread serves
the sessions in turn and sends each new image as the scene's background
(``set_background_image``, JPEG). While a camera moves the frames are rendered in fast mode;
once it has been still for :data:`SETTLE_S` the chosen mode renders and replaces the image.

Why viser: it is a pip-installable Python server with a ready-made three.js client
(orbit/pan/zoom camera controls, a GUI panel, frusta, background images), so the viewer is
a few hundred lines of Python with no JavaScript to build or ship.

Safe by default: the server listens on 127.0.0.1 unless ``--host`` says otherwise, and
serves viser's own client and nothing else (no file of the data set, no upload). A browser
that disconnects ends its session only; Ctrl-C stops the server.

This module adds no numerics: the pipeline's stages do the work.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import io
import math
import re
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from hullsplat.hull.camera import Camera
from hullsplat.hull.colmap import quaternion_to_rotation, rotation_to_quaternion

#: Seconds without a camera update after which the chosen mode renders (the camera "stopped").
SETTLE_S = 0.3
#: The rendered image's size when ``--size`` is not given, (width, height) pixels.
DEFAULT_RENDER_SIZE = (512, 512)
#: What the viewer can show: the relit image, or one of the pipeline's maps of the view.
SHOW = ("relit", "depth", "normals", "texture")
#: JPEG quality of the streamed background images.
JPEG_QUALITY = 90
#: The lat-long map in the GUI, pixels high (twice as wide).
LATLONG_HEIGHT = 96
#: Frames per second of playback when the data set does not say.
DEFAULT_PLAY_FPS = 24.0
#: Numba threads of the render thread. One: the browser usually runs on the same cores
#: (WebGL in software on a machine without a GPU), and OpenMP's threads, spinning while a
#: core is taken, lose badly to it: a fast 512x512 demo frame took a median of 490 ms on
#: two threads against 12 ms on one, with another busy process on this 2-core machine.
RENDER_THREADS = 1


# --------------------------------------------------------------------- camera conversion
def _vector(name: str, value, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected {n} finite numbers, got {np.asarray(value).tolist()!r}")
    return arr


def camera_from_viser(position, wxyz, fov: float, aspect: float, size) -> Camera:
    """The hullsplat camera that renders exactly what a viser client's camera sees.

    viser's camera follows the OpenCV axes (x right, y down, z forward) with its pose
    camera-to-world: ``p_world = R_c2w @ p_camera + position``. Its canvas is ``aspect``
    times as wide as it is high and spans the vertical field of view ``fov``; the rendered
    image, ``size`` pixels, is stretched over the whole canvas, so the focal lengths are
    ``fy = (height / 2) / tan(fov / 2)`` and ``fx = (width / 2) / (aspect tan(fov / 2))``
    (square pixels only where ``width / height == aspect``), and the principal point is the
    image's centre, ``((width - 1) / 2, (height - 1) / 2)`` (pixel centres at integers).

    Parameters
    ----------
    position : (3,) float
        The camera's centre in the world, metres.
    wxyz : (4,) float
        Unit quaternion (w, x, y, z) of the camera-to-world rotation (normalised here).
    fov : float
        Vertical field of view, radians, in (0, pi).
    aspect : float
        The canvas's width / height (> 0).
    size : (int, int)
        The rendered image's width and height, pixels.

    Returns
    -------
    Camera
        World-to-camera ``R = R_c2w.T``, ``t = -R @ position``; ``size`` pixels.

    :func:`viser_from_camera` is the inverse for cameras with a centred principal point and
    no skew.
    """
    pos = _vector("position", position, 3)
    q = _vector("wxyz", wxyz, 4)
    norm = float(np.linalg.norm(q))
    if norm < 1e-12:
        raise ValueError("wxyz: expected a unit quaternion, got one of length 0")
    fov = float(fov)
    if not (math.isfinite(fov) and 0.0 < fov < math.pi):
        raise ValueError(f"fov: expected a vertical field of view in (0, pi) radians, got {fov!r}")
    aspect = float(aspect)
    if not (math.isfinite(aspect) and aspect > 0):
        raise ValueError(f"aspect: expected a width / height > 0, got {aspect!r}")
    width, height = (int(v) for v in size)
    if width < 1 or height < 1:
        raise ValueError(f"size: expected a width and height >= 1 pixel, got {tuple(size)!r}")
    r_c2w = quaternion_to_rotation(q / norm)
    R = r_c2w.T
    t = -R @ pos
    half = math.tan(fov / 2.0)
    fy = (height / 2.0) / half
    fx = (width / 2.0) / (aspect * half)
    K = np.array([[fx, 0.0, (width - 1) / 2.0], [0.0, fy, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    return Camera(K, R, t, width, height)


def viser_from_camera(camera: Camera) -> tuple[np.ndarray, np.ndarray, float, float]:
    """A viser camera pose for a hullsplat camera (the inverse of :func:`camera_from_viser`).

    Parameters
    ----------
    camera : Camera

    Returns
    -------
    position : (3,) float64
        The camera's centre, metres.
    wxyz : (4,) float64
        Unit quaternion of the camera-to-world rotation, w >= 0.
    fov : float
        Vertical field of view, radians: ``2 atan(height / (2 fy))``.
    aspect : float
        The canvas aspect that shows the image undistorted: ``(width / fx) / (height / fy)``.

    The principal point and skew are not represented (viser's camera has neither): a
    camera whose principal point is off the image's centre comes back centred.
    """
    position = -camera.R.T @ camera.t
    wxyz = rotation_to_quaternion(camera.R.T)
    fov = 2.0 * math.atan(camera.height / (2.0 * camera.fy))
    aspect = (camera.width / camera.fx) / (camera.height / camera.fy)
    return position, wxyz, fov, aspect


def parse_size(text: str, option: str = "--size") -> tuple[int, int]:
    """``WxH`` as (width, height) pixels, each 16..4096; ValueError naming ``option``."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(text))
    if not m:
        raise ValueError(f"{option}: expected WIDTHxHEIGHT in pixels (e.g. 512x512), got {text!r}")
    w, h = int(m.group(1)), int(m.group(2))
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise ValueError(f"{option}: expected each side in 16..4096 pixels, got {w}x{h}")
    return w, h


# --------------------------------------------------------------------- what is shown
def display_image(result, show: str = "relit") -> np.ndarray:
    """(H, W, 3) uint8 sRGB picture of one pipeline result.

    Parameters
    ----------
    result : FrameResult
    show : {"relit", "depth", "normals", "texture"}
        ``relit``: the image; ``texture``: the texture map (both linear RGB, encoded to
        sRGB, clipped to [0, 1]); ``depth``: near white to far dark grey over the object's
        depth range (black where there is no surface); ``normals``: camera-space normals
        as ``(n + 1) / 2`` (black outside).
    """
    from hullsplat.hull.dataset import linear_to_srgb8

    if show == "relit":
        return linear_to_srgb8(result.image)
    if show == "texture":
        return linear_to_srgb8(result.color)
    if show == "normals":
        n = result.normals
        inside = np.any(n != 0, axis=-1)
        out = np.clip((n + 1.0) * 127.5, 0, 255).astype(np.uint8)
        out[~inside] = 0
        return out
    if show == "depth":
        d = result.depth
        ok = np.isfinite(d)
        out = np.zeros(d.shape + (3,), np.uint8)
        if ok.any():
            lo, hi = float(d[ok].min()), float(d[ok].max())
            g = 1.0 - (d[ok] - lo) / max(hi - lo, 1e-9)
            out[ok] = (40 + 215 * g)[:, None].astype(np.uint8)
        return out
    raise ValueError(f"show: expected one of {', '.join(SHOW)}, got {show!r}")


def lights_image(env: np.ndarray | None, lights, height: int = LATLONG_HEIGHT) -> np.ndarray:
    """(height, 2 height, 3) uint8: the lat-long map with the sampled lights drawn on it.

    Parameters
    ----------
    env : (h, 2h, 3) float32 or None
        The environment, linear RGB, lat-long (DESIGN.md); None: a dark grey map.
    lights : LightSet or None
        Each light is a ring at its direction, its radius growing with the light's share
        of the total power.
    height : int
        The picture's height in pixels.
    """
    import cv2
    from hullsplat.hull.dataset import linear_to_srgb8
    from hullsplat.lighting.envmap import direction_to_latlong

    w, h = 2 * height, height
    if env is None:
        pic = np.full((h, w, 3), 30, np.uint8)
    else:
        small = cv2.resize(
            np.ascontiguousarray(env, np.float32), (w, h), interpolation=cv2.INTER_AREA
        )
        scale = float(np.percentile(small.mean(axis=-1), 90)) or 1.0
        pic = linear_to_srgb8(np.clip(small / (2.0 * scale), 0, 1))
    if lights is not None and len(lights.directions):
        u, v = direction_to_latlong(np.asarray(lights.directions, np.float64), w, h)
        power = np.asarray(lights.colors, np.float64).sum(axis=1)
        share = power / max(float(power.max()), 1e-12)
        for x, y, s in zip(np.asarray(u).ravel(), np.asarray(v).ravel(), share, strict=True):
            r = 1 + int(round(3 * math.sqrt(max(s, 0.0))))
            cv2.circle(pic, (int(x), int(y)), r, (255, 60, 40), 1, lineType=cv2.LINE_AA)
    return pic


# --------------------------------------------------------------------- lights the viewer offers
@dataclass(frozen=True)
class LightOption:
    """A light the GUI can pick: the data set's mirror-ball video, or a file or folder the
    command line named (``--probe``)."""

    label: str
    path: Path
    camera: object = None  # the camera filming the ball of a folder of frames or a video


@dataclass
class LightState:
    """The light of one session: its option, rotation, source and the pipeline lit by it."""

    index: int
    rotation_deg: float
    source: object
    pipeline: object
    lights: dict = field(default_factory=dict)  # (frame, lights key) -> LightSet
    probes: dict = field(default_factory=dict)  # frame -> the probe's frame


def open_light(option: LightOption, rotation_deg: float = 0.0):
    """The probe source of ``option`` turned by ``rotation_deg`` about +Y
    (:func:`tools.pipeline.open_probe`); ValueError/OSError naming the file if it cannot
    be read."""
    from .pipeline import open_probe

    return open_probe(option.path, option.camera, rotation_deg=rotation_deg)


# --------------------------------------------------------------------- per-client session
@dataclass
class Rendered:
    """What a session's last image was made from (for tests and the benchmark).

    Attributes
    ----------
    seq : int
        The session's image counter (1 for its first image).
    camera : Camera
        The view rendered.
    frame : int
        The capture frame.
    config : PipelineConfig
        The settings of the frame (``config.name`` its mode).
    light_index : int
        The light option used (:attr:`Viewer.lights`), -1 for none (unlit).
    rotation_deg : float
    show : str
    image : (H, W, 3) float32
        The relit image (linear RGB) as the pipeline returned it.
    picture : (H, W, 3) uint8
        What was sent to the browser (:func:`display_image`).
    timings : dict[str, float]
        Milliseconds per stage and ``total``.
    sent_at : float
        ``time.time()`` when it was queued for the browser.
    """

    seq: int
    camera: Camera
    frame: int
    config: object
    light_index: int
    rotation_deg: float
    show: str
    image: np.ndarray
    picture: np.ndarray
    timings: dict
    sent_at: float


class Session:
    """One browser's state: camera, settings, frame, light, GUI handles, last image."""

    def __init__(self, viewer: Viewer, client):
        self.viewer = viewer
        self.client = client
        self.id = client.client_id
        self.lock = threading.RLock()
        self.gui_lock = threading.RLock()  # GUI callbacks of this session, one at a time
        self.camera: Camera | None = None
        self.moved_at = 0.0
        self.version = 0  # bumped by every change that needs a new image
        self.done_version = -1  # the version of the last image sent ...
        self.done_final = False  # ... and whether it was in the chosen mode
        self.config = viewer.start_config
        self.frame = 0
        self.playing = False
        self.next_play = 0.0
        self.show = "relit"
        self.light: LightState | None = None
        self.seq = 0
        self.last: Rendered | None = None
        self.history: collections.deque = collections.deque(maxlen=200)  # (sent_at, mode)
        self.error = ""
        self.lights_shown = None  # the lights the lat-long picture shows
        self.closed = False
        self._syncing = False

    # ------------------------------------------------------------------ changes
    def touch(self) -> None:
        with self.lock:
            self.version += 1
        self.viewer.wake()

    def set_camera(self, camera: Camera) -> None:
        with self.lock:
            self.camera = camera
            self.moved_at = time.monotonic()
            self.version += 1
        self.viewer.wake()

    def set_error(self, text: str) -> None:
        self.error = text
        handle = getattr(self, "error_md", None)
        if handle is not None:
            handle.content = f"**Error:** {text}" if text else ""
            handle.visible = bool(text)

    def job(self, now: float):
        """The config to render next (None: nothing to do), and whether it is final."""
        with self.lock:
            if self.closed or self.camera is None:
                return None
            if self.playing and now >= self.next_play:
                self.frame = (self.frame + 1) % self.viewer.dataset.num_frames
                self.next_play = now + 1.0 / self.viewer.play_fps
                self.version += 1
                self._show_frame()
            moving = now - self.moved_at < SETTLE_S
            if self.done_version == self.version and (self.done_final or moving):
                return None
            chosen = self.config
            if moving and chosen.name != "fast":
                return self.viewer.moving_config, False
            return chosen, True

    def _show_frame(self) -> None:
        slider = getattr(self, "frame_slider", None)
        if slider is not None and slider.value != self.frame:
            self._syncing = True
            try:
                slider.value = self.frame
            finally:
                self._syncing = False


class Viewer:
    """The live viewer: a viser server, one :class:`Session` per browser, one render thread.

    Parameters
    ----------
    dataset : Dataset
        The capture.
    virtual : Camera
        The starting view (the data set's default virtual camera).
    lights : list[LightOption]
        The lights to pick from; the first that opens lights the sessions at first.
    size : (int, int)
        Rendered width and height, pixels.
    host : str
        The address to listen on (127.0.0.1: this machine only).
    port : int
        The port; a port in use is skipped for the next free one (:attr:`notes` says so).
    config : str or PipelineConfig
        The starting mode.

    Attributes
    ----------
    url : str
        ``http://HOST:PORT`` the server answers on.
    port : int
        The port it listens on.
    notes : list[str]
        Lines for the user (a port taken, a light that did not open).
    sessions : dict[int, Session]
        The browsers connected, by viser client id.
    frustum_scale : float
        Depth of the capture cameras' frusta in the scene, metres (8 % of their median
        distance to the point the rig looks at).
    """

    def __init__(
        self,
        dataset,
        virtual: Camera,
        lights: list[LightOption],
        *,
        size=DEFAULT_RENDER_SIZE,
        host: str = "127.0.0.1",
        port: int = 8080,
        config="fast",
    ):
        from .modes import preset

        self.dataset = dataset
        self.virtual = virtual
        self.size = (int(size[0]), int(size[1]))
        self.lights = list(lights)
        self.start_config = preset(config) if isinstance(config, str) else config
        self.moving_config = preset("fast")
        self.play_fps = float(dataset.manifest.get("fps") or DEFAULT_PLAY_FPS)
        self.notes: list[str] = []
        self.sessions: dict[int, Session] = {}
        self._frames: collections.OrderedDict = collections.OrderedDict()
        self._frames_lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.render_errors: list[str] = []
        self._start_light = self._first_light()
        self._server = self._serve(host, int(port))
        self.host = host
        self.port = int(self._server.get_port())
        if self.port != int(port) and int(port) != 0:
            self.notes.append(f"port {port} is in use: listening on port {self.port} instead")
        self.url = f"http://{host}:{self.port}"
        self._add_scene()

    # ------------------------------------------------------------------ set-up
    def _first_light(self):
        """(index, source) of the first light that opens; (-1, None) if none does."""
        if not self.lights:
            self.notes.append(
                "no light: the data set has no mirror ball and no --probe was given; "
                "the view is rendered unlit (the capture's own colours)"
            )
        for i, option in enumerate(self.lights):
            try:
                return i, open_light(option)
            except (ValueError, OSError) as e:
                self.notes.append(f"light {option.label}: {_one_line(e)}")
        return -1, None

    def _serve(self, host: str, port: int):
        import socket

        import viser

        # viser tries port after port on any bind error: an address this machine does not
        # have would never bind, so it is tried here first
        try:
            family = socket.getaddrinfo(host, None)[0][0]
            with socket.socket(family, socket.SOCK_STREAM) as probe:
                probe.bind((host, 0))
        except OSError as e:
            raise ValueError(f"--host: cannot listen on {host!r} ({e.strerror or e})") from None

        quiet = io.StringIO()  # viser prints a banner of its own; ours is one line
        with contextlib.redirect_stdout(quiet):
            server = viser.ViserServer(host=host, port=port, verbose=False)
        server.scene.set_up_direction("+y")
        position, wxyz, fov, _ = viser_from_camera(self.virtual)
        target = self._orbit_target(self.virtual)
        server.initial_camera.position = position
        server.initial_camera.look_at = target
        server.initial_camera.up = (0.0, 1.0, 0.0)
        server.initial_camera.fov = fov
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)
        return server

    def _orbit_target(self, camera: Camera) -> np.ndarray:
        """The point a camera orbits about: on its axis, as deep as the rig's look-at point."""
        from hullsplat.hull.rig import look_at_point

        centre = camera.center
        axis = camera.R[2]
        depth = float(axis @ (look_at_point(self.dataset.cameras) - centre))
        return centre + axis * (depth if depth > 1e-3 else 1.0)

    def _add_scene(self) -> None:
        from hullsplat.hull.rig import look_at_point

        from .viewpoint import camera_names

        target = look_at_point(self.dataset.cameras)
        dist = np.median([np.linalg.norm(c.center - target) for c in self.dataset.cameras])
        self.frustum_scale = 0.08 * float(dist)  # metres: a frustum's depth in the scene
        for i, (cam, name) in enumerate(
            zip(self.dataset.cameras, camera_names(self.dataset), strict=True)
        ):
            position, wxyz, fov, aspect = viser_from_camera(cam)
            handle = self._server.scene.add_camera_frustum(
                f"/cameras/{name}",
                fov=fov,
                aspect=aspect,
                scale=self.frustum_scale,
                color=(230, 180, 40),
                wxyz=wxyz,
                position=position,
            )
            handle.on_click(lambda event, i=i: self.jump(event.client.client_id, i))

    # ------------------------------------------------------------------ sessions
    def _connect(self, client) -> None:
        session = Session(self, client)
        index, source = self._start_light
        if source is not None:
            session.light = self._light_state(index, 0.0, source)
        self._add_gui(session)
        for note in self.notes:
            if note.startswith(("light ", "no light")):
                session.set_error(note)
        self.sessions[client.client_id] = session
        client.camera.on_update(lambda cam, s=session: self._camera_update(s, cam))
        if client.camera._state.update_timestamp != 0.0:  # its first message came already
            self._camera_update(session, client.camera)
        self.wake()

    def _disconnect(self, client) -> None:
        session = self.sessions.pop(client.client_id, None)
        if session is not None:
            session.closed = True

    def _camera_update(self, session: Session, cam) -> None:
        try:
            camera = camera_from_viser(cam.position, cam.wxyz, cam.fov, cam.aspect, self.size)
        except ValueError as e:  # a canvas of no size (a hidden tab): keep the last camera
            session.set_error(f"camera: {_one_line(e)}")
            return
        session.set_camera(camera)

    def _light_state(self, index: int, rotation: float, source) -> LightState:
        from .pipeline import Pipeline

        return LightState(index, rotation, source, Pipeline(self.virtual, source.camera))

    def jump(self, client_id: int, camera_index: int) -> None:
        """Move a browser's camera to capture camera ``camera_index`` (its centre and axis;
        the view keeps +Y up)."""
        session = self.sessions.get(client_id)
        if session is None:
            return
        cam = self.dataset.cameras[camera_index]
        _, _, fov, _ = viser_from_camera(cam)
        target = self._orbit_target(cam)
        handle = session.client.camera
        with session.client.atomic():
            handle.up_direction = (0.0, 1.0, 0.0)
            handle.position = cam.center
            handle.look_at = target
            handle.fov = fov

    def set_light(self, session: Session, index: int, rotation: float | None = None) -> bool:
        """Light ``session`` with option ``index`` (turned by ``rotation`` degrees, default
        the session's); on a failure keep its light and show the error. True if it changed."""
        with session.lock:
            old = session.light
        rotation = (old.rotation_deg if old else 0.0) if rotation is None else float(rotation)
        option = self.lights[index]
        try:
            source = open_light(option, rotation)
        except (ValueError, OSError) as e:
            session.set_error(f"light {option.label}: {_one_line(e)} (the previous light is kept)")
            if hasattr(session, "probe_dd") and old is not None:
                session._syncing = True
                try:
                    session.probe_dd.value = self.lights[old.index].label
                finally:
                    session._syncing = False
            return False
        with session.lock:
            session.light = self._light_state(index, rotation, source)
        session.set_error("")
        session.touch()
        return True

    # ------------------------------------------------------------------ GUI
    def _add_gui(self, s: Session) -> None:
        from hullsplat.lighting.sampling import METHODS
        from hullsplat.splat.normals import NORMAL_METHODS
        from hullsplat.splat.render import RENDER_MODES

        gui = s.client.gui
        cfg = s.config
        with gui.add_folder("Render"):
            s.quality_cb = gui.add_checkbox("Quality mode", initial_value=cfg.name == "quality")
            s.lights_sl = gui.add_slider("Lights", 1, 256, 1, cfg.lights)
            s.sampler_dd = gui.add_dropdown("Sampler", METHODS, initial_value=cfg.sampler)
            s.normals_dd = gui.add_dropdown(
                "Normals", NORMAL_METHODS, initial_value=cfg.normals.method
            )
            s.splat_dd = gui.add_dropdown("Splats", RENDER_MODES, initial_value=cfg.render.mode)
            s.shadows_cb = gui.add_checkbox("Shadows", initial_value=cfg.shadows)
            s.feather_sl = gui.add_slider("Feather px", 0.0, 8.0, 0.5, float(cfg.feather_px))
            s.show_dd = gui.add_dropdown("Show", SHOW, initial_value="relit")
        with gui.add_folder("Frames"):
            n = self.dataset.num_frames
            s.play_bt = gui.add_button("Play / pause")
            s.step_bt = gui.add_button("Step")
            s.frame_slider = gui.add_slider("Frame", 0, max(n - 1, 1), 1, 0, disabled=n < 2)
        with gui.add_folder("Light"):
            labels = [o.label for o in self.lights] or ["(none)"]
            current = labels[s.light.index] if s.light is not None else labels[0]
            s.probe_dd = gui.add_dropdown("Probe", labels, initial_value=current)
            s.rotate_sl = gui.add_slider("Rotate about up, deg", -180.0, 180.0, 1.0, 0.0)
            s.latlong_img = gui.add_image(
                np.full((LATLONG_HEIGHT, 2 * LATLONG_HEIGHT, 3), 30, np.uint8),
                label="sampled lights",
                format="png",
            )
        s.error_md = gui.add_markdown("", visible=False)
        s.status_md = gui.add_markdown("waiting for the first frame")
        s.timings_md = gui.add_markdown("")

        s.quality_cb.on_update(lambda _e: self._mode_changed(s))
        for h in (s.lights_sl, s.sampler_dd, s.normals_dd, s.splat_dd, s.shadows_cb, s.feather_sl):
            h.on_update(lambda _e: self._settings_changed(s))
        s.show_dd.on_update(lambda _e: self._show_changed(s))
        s.play_bt.on_click(lambda _e: self._play(s))
        s.step_bt.on_click(lambda _e: self._step(s))
        s.frame_slider.on_update(lambda _e: self._frame_changed(s))
        s.probe_dd.on_update(lambda _e: self._probe_changed(s))
        s.rotate_sl.on_update(lambda _e: self._rotate_changed(s))

    def _mode_changed(self, s: Session) -> None:
        """The mode switch: the controls take the preset's values, then the config."""
        from .modes import preset

        with s.gui_lock:  # one GUI change at a time: two quick clicks do not interleave
            cfg = preset("quality" if s.quality_cb.value else "fast")
            s._syncing = True
            try:
                s.lights_sl.value = cfg.lights
                s.sampler_dd.value = cfg.sampler
                s.normals_dd.value = cfg.normals.method
                s.splat_dd.value = cfg.render.mode
                s.shadows_cb.value = cfg.shadows
                s.feather_sl.value = float(cfg.feather_px)
            finally:
                s._syncing = False
            self._settings_changed(s, force=True)

    def _settings_changed(self, s: Session, force: bool = False) -> None:
        if s._syncing and not force:
            return
        with s.gui_lock:
            try:
                cfg = self.config_from_gui(s)
            except (ValueError, TypeError) as e:
                s.set_error(f"settings: {_one_line(e)} (the previous settings are kept)")
                return
            with s.lock:
                s.config = cfg
            s.set_error("")
            s.touch()

    def config_from_gui(self, s: Session):
        """The session's PipelineConfig: the mode switch's preset with the controls' values."""
        from .modes import preset

        cfg = preset("quality" if s.quality_cb.value else "fast")
        return dataclasses.replace(
            cfg,
            lights=int(s.lights_sl.value),
            sampler=str(s.sampler_dd.value),
            normals=dataclasses.replace(cfg.normals, method=str(s.normals_dd.value)),
            render=dataclasses.replace(cfg.render, mode=str(s.splat_dd.value)),
            shadows=bool(s.shadows_cb.value),
            feather_px=float(s.feather_sl.value),
        )

    def _show_changed(self, s: Session) -> None:
        with s.lock:
            s.show = str(s.show_dd.value)
        s.touch()

    def _play(self, s: Session) -> None:
        with s.lock:
            s.playing = not s.playing
            s.next_play = time.monotonic() + 1.0 / self.play_fps
        s.touch()

    def _step(self, s: Session) -> None:
        with s.lock:
            s.playing = False
            s.frame = (s.frame + 1) % self.dataset.num_frames
            s._show_frame()
        s.touch()

    def _frame_changed(self, s: Session) -> None:
        if s._syncing:
            return
        frame = int(min(max(int(s.frame_slider.value), 0), self.dataset.num_frames - 1))
        with s.lock:
            if frame == s.frame:  # the slider following playback, or no change
                return
            s.frame = frame
        s.touch()

    def _probe_changed(self, s: Session) -> None:
        if s._syncing or not self.lights:
            return
        labels = [o.label for o in self.lights]
        with s.gui_lock:
            value = str(s.probe_dd.value)
            if value in labels and (s.light is None or labels.index(value) != s.light.index):
                self.set_light(s, labels.index(value))

    def _rotate_changed(self, s: Session) -> None:
        with s.gui_lock:  # a dragged slider: its values in turn
            degrees = float(s.rotate_sl.value)
            if s.light is not None and degrees != s.light.rotation_deg:
                self.set_light(s, s.light.index, degrees)

    # ------------------------------------------------------------------ rendering
    def wake(self) -> None:
        self._wake.set()

    def frame_input(self, frame: int, light: LightState | None):
        """The pipeline's FrameInput of capture frame ``frame`` lit by ``light`` (the last
        few frames' images and masks are kept)."""
        from .pipeline import FrameInput

        with self._frames_lock:
            data = self._frames.get(frame)
            if data is not None:
                self._frames.move_to_end(frame)
        if data is None:
            data = (self.dataset.masks(frame), self.dataset.images(frame))
            with self._frames_lock:
                self._frames[frame] = data
                while len(self._frames) > 4:
                    self._frames.popitem(last=False)
        probe = None
        if light is not None:  # a file read per frame, not per image
            probe = light.probes.get(frame)
            if probe is None:
                probe = light.probes[frame] = light.source.frame(frame)
                while len(light.probes) > 4:
                    light.probes.pop(next(iter(light.probes)))
        return FrameInput(frame, self.dataset.cameras, data[0], data[1], probe)

    def render(self, s: Session, cfg, final: bool) -> Rendered:
        """Render session ``s``'s current view with ``cfg`` and send it to its browser."""
        with s.lock:
            camera, frame, light, show = s.camera, s.frame, s.light, s.show
            version = s.version
        if light is None:
            cfg = dataclasses.replace(cfg, shading="unlit")
            from .pipeline import Pipeline

            pipeline = Pipeline(camera, None, cfg)
        else:
            pipeline = light.pipeline
        pipeline.virtual = camera
        inp = self.frame_input(frame, light)
        lights = None
        t_lights = 0.0
        if light is not None and cfg.shading != "unlit":
            key = (frame, cfg.lights, cfg.sampler, cfg.sampler_cfg, cfg.material.shininess)
            lights = light.lights.get(key)
            if lights is None:
                t0 = time.perf_counter()
                lights = pipeline.sample_lights(cfg, inp.probe, frame)
                t_lights = (time.perf_counter() - t0) * 1e3
                light.lights[key] = lights
                while len(light.lights) > 16:
                    light.lights.pop(next(iter(light.lights)))
        result = pipeline.process(inp, cfg, lights=lights)
        timings = dict(result.timings)
        timings["lights"] = t_lights
        timings["total"] = timings.get("total", 0.0) + t_lights
        t0 = time.perf_counter()
        picture = display_image(result, show)
        if s.closed:  # the browser left while its image was rendered
            raise _Gone
        with s.lock:
            s.seq += 1
            seq = s.seq
        now = time.time()
        s.history.append((now, cfg.name))
        fps = _rate(s.history, now)
        s.status_md.content = (
            f"image {seq} · frame {frame} · **{cfg.name}** · {timings['total']:.0f} ms · "
            f"{fps:.1f} frames/s"
        )
        s.client.scene.set_background_image(picture, format="jpeg", jpeg_quality=JPEG_QUALITY)
        if light is not None and lights is not s.lights_shown:
            s.lights_shown = lights
            s.latlong_img.image = lights_image(_environment(light.source, frame, inp.probe), lights)
        timings["picture"] = (time.perf_counter() - t0) * 1e3  # to sRGB, JPEG, queued
        s.timings_md.content = "ms: " + " · ".join(
            f"{k} {v:.1f}" for k, v in timings.items() if k != "total"
        )
        rendered = Rendered(
            seq, camera, frame, cfg, -1 if light is None else light.index,
            0.0 if light is None else light.rotation_deg, show,
            result.image, picture, timings, now,
        )  # fmt: skip
        with s.lock:
            s.last = rendered
            s.done_version = version
            s.done_final = final
        return rendered

    def _loop(self) -> None:
        import numba

        numba.set_num_threads(min(RENDER_THREADS, numba.config.NUMBA_NUM_THREADS))  # this thread's
        turn = 0
        while not self._stop.is_set():
            now = time.monotonic()
            sessions = list(self.sessions.values())
            jobs = []
            for k in range(len(sessions)):
                s = sessions[(turn + k) % len(sessions)]
                job = s.job(now)
                if job is not None:
                    jobs.append((s, *job))
            if not jobs:
                self._wake.wait(0.02)
                self._wake.clear()
                continue
            turn += 1
            s, cfg, final = jobs[0]
            try:
                self.render(s, cfg, final)
            except _Gone:
                pass
            except Exception as e:  # a bad frame or setting must not end the server
                msg = _one_line(e)
                self.render_errors.append(msg)
                s.set_error(f"render: {msg}")
                with s.lock:
                    s.done_version, s.done_final = s.version, True

    def start(self) -> Viewer:
        """Start the render thread (the server already listens)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="hullsplat-view", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop rendering and close the server."""
        self._stop.set()
        self.wake()
        if self._thread is not None:
            self._thread.join(timeout=30)
        with contextlib.redirect_stdout(io.StringIO()):
            self._server.stop()

    def __enter__(self) -> Viewer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class _Gone(Exception):
    """The session's browser disconnected during a render."""


def _environment(source, frame: int, probe: np.ndarray | None) -> np.ndarray | None:
    """(h, 2h, 3) lat-long map of what lit ``frame``, for the GUI: an environment map as
    it is; a mirror ball unwrapped on the circle its lights were sampled on; None where
    there is none (the lights are drawn on a dark map then)."""
    from .pipeline import LatLongProbe, ball_record

    if probe is None:
        return None
    if isinstance(source.camera, LatLongProbe):
        return probe
    record = ball_record(source, frame)
    if record is None:
        return None
    from .pipeline import unwrapped_probe

    try:
        return unwrapped_probe(probe, record, LATLONG_HEIGHT).data
    except ValueError:  # a picture only: the lights are drawn on a dark map instead
        return None


def _rate(history, now: float, span: float = 2.0) -> float:
    """Images per second over the last ``span`` seconds of ``history`` ((time, mode) pairs)."""
    times = [t for t, _ in history if now - t <= span]
    if len(times) < 2:
        return 0.0
    return (len(times) - 1) / max(times[-1] - times[0], 1e-6)


def _one_line(e: BaseException) -> str:
    msg = str(e) or type(e).__name__
    if isinstance(e, OSError) and e.filename and str(e.filename) not in msg:
        msg = f"{e.filename}: {msg}"
    return msg.splitlines()[0]


# --------------------------------------------------------------------- command line
#: Files that are environment maps (the rest of what ``--probe`` names: ball frames or video)
_MAP_SUFFIXES = (".hdr", ".pic", ".exr")


def light_options(dataset, probes: list[str], probe_camera=None) -> list[LightOption]:
    """The lights of ``hullsplat view``: each ``--probe`` (checked to exist), then the data
    set's own mirror-ball video (if it has one). ``probe_camera`` (a Camera) films the
    ball of the ``--probe`` folders and video files (as ``run --probe-camera``); an
    environment map file needs none."""
    options = []
    for p in probes:
        path = Path(p)
        if not path.exists():
            raise ValueError(f"--probe: {path}: no such file or folder")
        is_map = path.is_file() and path.suffix.lower() in _MAP_SUFFIXES
        options.append(LightOption(path.name, path, None if is_map else probe_camera))
    if dataset.probe is not None:
        options.append(LightOption("data set mirror ball", Path(dataset.root)))
    return options


def make_viewer(args) -> Viewer:
    """The :class:`Viewer` the command line asks for (not started)."""
    from hullsplat.hull.dataset import Dataset

    from .viewpoint import resolve_view

    size = parse_size(args.size)
    root = Path(args.dataset)
    if not root.is_dir():
        raise ValueError(f"{root}: no such data set (expected a folder with dataset.json)")
    ds = Dataset(root)
    camera, line = resolve_view(ds, args.virtual_camera)
    if camera is None:
        camera = ds.virtual_camera
    if line:
        print(line)
    port = int(args.port)
    if not 0 <= port <= 65535:
        raise ValueError(f"--port: expected 0..65535, got {args.port}")
    probe_camera = None
    if args.probe_camera:
        from .cli import _read_camera

        if not args.probe:
            raise ValueError("--probe-camera: only with --probe FOLDER or VIDEO of ball frames")
        probe_camera = _read_camera(args.probe_camera, "--probe-camera", "probe")
    return Viewer(
        ds,
        camera,
        light_options(ds, args.probe, probe_camera),
        size=size,
        host=args.host,
        port=port,
        config=args.mode,
    )


def _cmd_view(args) -> int:
    import signal

    viewer = make_viewer(args)
    stop = threading.Event()
    # Ctrl-C (and SIGTERM) only set the event: no KeyboardInterrupt lands in the middle of
    # a render or of the server's shutdown
    previous = {
        sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        viewer.start()
        for note in viewer.notes:
            print(f"note: {note}")
        if viewer.host not in ("127.0.0.1", "localhost", "::1"):
            print(
                f"note: listening on {viewer.host}: anyone who can reach this machine there "
                "can watch and steer the viewer"
            )
        shown = "localhost" if viewer.host in ("0.0.0.0", "::") else viewer.host
        print(f"hullsplat view: open http://{shown}:{viewer.port} in a browser (Ctrl-C to stop)")
        sys.stdout.flush()
        while not stop.wait(0.5):
            pass
    finally:
        viewer.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print("hullsplat view: stopped")
    return 0


def add_parser(subparsers) -> None:
    """Register ``hullsplat view`` on an ``argparse`` subparsers object."""
    p = subparsers.add_parser(
        "view",
        help="a live viewer in the browser (orbit the relit object, switch modes and lights)",
        description="Serve a live relighting viewer on this machine: the browser's camera "
        "drives the virtual camera; GUI controls switch modes, frames and lights.",
    )
    p.add_argument("dataset", help="a finished data set")
    p.add_argument(
        "--probe",
        action="append",
        default=[],
        metavar="FILE",
        help="a light to offer: an HDR environment map (.hdr / .exr) or a folder of them, "
        "another data set's mirror ball, or a folder of ball frames or a ball video (with "
        "--probe-camera); repeatable (the data set's own ball is offered too)",
    )
    p.add_argument(
        "--probe-camera",
        metavar="FILE",
        help="JSON camera (K, R, t, width, height; or a dataset.json: its probe camera) filming "
        "the ball of the --probe folders of frames and videos, as for hullsplat run",
    )
    p.add_argument(
        "--port", type=int, default=8080, help="the port (default 8080; taken: the next free one)"
    )
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="the address to listen on (default 127.0.0.1: this machine only; 0.0.0.0: every "
        "network the machine is on)",
    )
    p.add_argument(
        "--virtual-camera",
        metavar="FILE",
        help="the starting view: a JSON camera, a capture camera by name or "
        "between:cam_01,cam_02:0.5 (default: the data set's, as hullsplat run chooses it)",
    )
    p.add_argument(
        "--size", default="512x512", metavar="WxH", help="rendered image size (default 512x512)"
    )
    p.add_argument("--mode", default="fast", choices=("fast", "quality"), help="the starting mode")
    p.set_defaults(func=_cmd_view)
