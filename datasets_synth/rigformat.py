"""Write a synthetic capture the way real rigs store it: per-camera videos, background
plates, OpenCV calibration in other units and another up axis, lens distortion.

:func:`write_rig_capture` renders a recipe's capture with the generator's own cameras,
animation and renderer (:func:`datasets_synth.generate.setup`,
:func:`datasets_synth.generate.posed_scene`) and writes, in the folder ``out``::

    cam_00/calibration.xml   OpenCV FileStorage (cv2.FileStorage): K, distortion, pose, size
    cam_00/video.avi         the camera's frames, distorted, lossy (MJPEG; video.mp4: H.264)
    cam_00/background.avi    a background plate: a few frames without the object
    ...                      one folder per camera, cam_00, cam_01, ...
    truth_masks.npz          key "masks": (F, C, H, W) bool, the true pinhole silhouettes
    truth.json               everything else that is true (:class:`RigCaptureTruth`), last

Every file is written into a temporary folder beside ``out``, which becomes ``out`` only
when complete (``truth.json`` is its last file): a failed write leaves nothing that looks
finished. :func:`load_rig_truth` reads the truth back.

**The written world.** hullsplat's world is metres with +Y up. The written world is
``x_written = s * Q @ x_hullsplat``, with ``s`` the written units per metre (``m``: 1,
``cm``: 100, ``mm``: 1000) and ``Q`` the rotation that takes +Y to the chosen up axis
(:data:`UP_ROTATIONS`; ``"-z"``: a rotation of -90 degrees about X, ``(x, y, z) -> (x, z,
-y)``). A camera ``x_cam = R x + t`` (metres) is written as ``R_w = R Q^T`` and ``t_w = s
t`` (written units), so that ``x_cam_written = R_w x_written + t_w = s x_cam``; K is
unchanged. :attr:`RigCaptureTruth.world_to_hullsplat` is the inverse, ``[[Q^T / s, 0], [0,
1]]``: ``x_hullsplat = M @ (x_written, 1)``.

**The images.** Each camera films a procedural backdrop (a smooth colour gradient, wall
tiles with grout lines at a random angle, blotches and a fine grain, seeded per camera:
real backgrounds are not black) with the object composited over it (alpha from a 2x2
supersampled silhouette, so edges blend as a lens blends them; pyrender's multisampled
colour against black is already premultiplied) and a soft shadow beside the object (its
coverage moved down and to one side by 6 % of the image height, grown by 1.5 % and
blurred by 2 % of the image size, darkening the backdrop by up to
:data:`SHADOW_DARKEN`), so background subtraction meets shadows. The render is a pinhole image; the lens distortion (OpenCV's five-coefficient model
``k1 k2 p1 p2 k3``, the same K) is then applied: for every pixel of the distorted image its
undistorted location is found (``cv2.undistortPoints``, polished by three fixed-point steps
of the forward model) and the pinhole image, rendered with a margin wide enough for every
such location, is sampled there bilinearly. Gaussian sensor noise is added to every frame
(video and plates; a fresh draw per frame), then the frame is encoded lossily.
"""

from __future__ import annotations

import json
import math
import os
import secrets
import shutil
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np
from hullsplat.hull.camera import Camera
from hullsplat.hull.dataset import DatasetError, atomic_write, sha256_file

from .generate import posed_scene, setup
from .recipe import Recipe

SCHEMA = "hullsplat-rig-truth/1"
TRUTH_FILE = "truth.json"
MASKS_FILE = "truth_masks.npz"

#: Written units per metre.
UNITS = {"m": 1.0, "cm": 100.0, "mm": 1000.0}

#: Q, hullsplat axes -> written axes (``x_written = s Q x_hullsplat``): the rotation that
#: takes hullsplat's up (+Y) to the written up axis, about X for the Y and Z axes and about
#: Z for the X axes.
UP_ROTATIONS = {
    "+y": np.eye(3),  # identity
    "-y": np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]]),  # 180 deg about X: (x, -y, -z)
    "+z": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),  # +90 deg about X: (x, -z, y)
    "-z": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),  # -90 deg about X: (x, z, -y)
    "+x": np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]]),  # -90 deg about Z: (y, -x, z)
    "-x": np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]),  # +90 deg about Z: (-y, x, z)
}
CONTAINERS = {"avi": "mjpeg", "mp4": "libx264"}
NODE_STYLES = ("snake", "camel")
#: FileStorage node names per style: camera matrix, distortion, rotation, translation,
#: width, height. ``snake`` writes the rotation as a Rodrigues 3x1 vector, ``camel`` as a
#: 3x3 matrix.
NODE_NAMES = {
    "snake": (
        "camera_matrix",
        "distortion_coefficients",
        "rvec",
        "tvec",
        "image_width",
        "image_height",
    ),
    "camel": (
        "CameraMatrix",
        "DistortionCoeffs",
        "Rotation",
        "Translation",
        "ImageWidth",
        "ImageHeight",
    ),
}

MJPEG_QSCALE = 5  # ffmpeg's -q:v for MJPEG (2 best .. 31 worst): moderate, ~JPEG quality 80
H264_CRF = 20
SHADOW_DARKEN = 0.35  # the shadow's darkest: the backdrop times 1 - 0.35
SEED_RIG = 3  # spawn-key root of this module's randomness (environment.py uses 1 and 2)
_STREAM_CAMERA, _STREAM_FRAME, _STREAM_PLATE = 0, 1, 2


# ------------------------------------------------------------------ world transform
def _choice(name: str, value, choices) -> str:
    key = value.lower() if isinstance(value, str) else value
    if name == "up" and isinstance(key, str) and key in ("x", "y", "z"):
        key = "+" + key
    if key not in choices:
        raise ValueError(f"{name}: expected one of {', '.join(map(repr, choices))}, got {value!r}")
    return key


def rig_transform(units: str = "mm", up: str = "-z") -> np.ndarray:
    """The similarity from a written world to hullsplat's.

    Parameters
    ----------
    units : str
        ``m``, ``cm`` or ``mm``: the written world's unit of length.
    up : str
        ``+x``, ``-x``, ``+y``, ``-y``, ``+z`` or ``-z`` (``x`` = ``+x``): the written world's
        up axis.

    Returns
    -------
    (4, 4) float64
        ``M = [[Q^T / s, 0], [0, 1]]`` with ``s`` = :data:`UNITS` ``[units]`` and ``Q`` =
        :data:`UP_ROTATIONS` ``[up]``: ``x_hullsplat (metres, +Y up) = M @ (x_written, 1)``.

    Raises
    ------
    ValueError
        An unknown ``units`` or ``up``.
    """
    s = UNITS[_choice("units", units, UNITS)]
    Q = UP_ROTATIONS[_choice("up", up, UP_ROTATIONS)]
    M = np.eye(4)
    M[:3, :3] = Q.T / s
    return M


def camera_to_rig(camera: Camera, units: str = "mm", up: str = "-z"):
    """A hullsplat camera in the written world's units and axes.

    Returns
    -------
    R : (3, 3) float64
        World-to-camera rotation of the written world, ``R Q^T``.
    t : (3,) float64
        World-to-camera translation in written units, ``s t``.
    """
    s = UNITS[_choice("units", units, UNITS)]
    Q = UP_ROTATIONS[_choice("up", up, UP_ROTATIONS)]
    return camera.R @ Q.T, s * camera.t


# ------------------------------------------------------------------ lens distortion
def distort_normalized(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """OpenCV's five-coefficient lens model on normalised image coordinates.

    Parameters
    ----------
    xy : (N, 2) float64
        Undistorted normalised coordinates ``((u - cx) / fx, (v - cy) / fy)``.
    dist : (5,) float64
        ``k1 k2 p1 p2 k3``.

    Returns
    -------
    (N, 2) float64
        The distorted normalised coordinates.
    """
    k1, k2, p1, p2, k3 = (float(v) for v in dist)
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=1)


def _max_radius2(camera: Camera) -> float:
    """Largest squared normalised radius over the image's corners (pixel edges)."""
    u = np.array([-0.5, camera.width - 0.5])
    v = np.array([-0.5, camera.height - 0.5])
    x = (u - camera.cx) / camera.fx
    y = (v - camera.cy) / camera.fy
    return float((x**2).max() + (y**2).max())


def _draw_distortion(rng: np.random.Generator, camera: Camera) -> np.ndarray:
    """Plausible ``k1 k2 p1 p2 k3`` for ``camera``: barrel distortion that shrinks the
    corner radius by 3-8 % in all (``k1 r^2 + k2 r^4 + k3 r^6`` at the corner, ``k2`` taking
    back up to 30 % of it and ``k3`` +-10 %: scaled by the field of view, so any lens gets
    the same), and tangential terms that move the corners by at most ~0.3 % of their
    radius. The radial map stays monotonic (its derivative stays above 0.5 out to beyond
    the corners), so it is invertible."""
    r2 = _max_radius2(camera)
    total = rng.uniform(0.03, 0.08)
    b = rng.uniform(0.0, 0.3) * total
    c = rng.uniform(-0.1, 0.1) * total
    a = -total - b - c
    k1, k2, k3 = a / r2, b / r2**2, c / r2**3
    p1, p2 = rng.uniform(-1e-3, 1e-3, 2) / math.sqrt(r2)
    return np.array([k1, k2, p1, p2, k3])


def _undistort_grid(camera: Camera, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For every pixel centre of the distorted image, where it lies in the pinhole image of
    the same K: ``(map_x, map_y)``, each (H, W) float64 pixels."""
    import cv2

    h, w = camera.height, camera.width
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    pts = np.stack([u.ravel(), v.ravel()], axis=1)
    K = np.asarray(camera.K)
    xy = cv2.undistortPoints(pts.reshape(-1, 1, 2), K, dist).reshape(-1, 2)
    xd = np.stack([(pts[:, 0] - camera.cx) / camera.fx, (pts[:, 1] - camera.cy) / camera.fy], 1)
    for _ in range(3):  # cv2's iterations leave up to ~1e-3 px; these, below 1e-4 px
        xy = xy + (xd - distort_normalized(xy, dist))
    map_x = xy[:, 0] * camera.fx + camera.cx
    map_y = xy[:, 1] * camera.fy + camera.cy
    return map_x.reshape(h, w), map_y.reshape(h, w)


# ------------------------------------------------------------------ backdrop, shadow
def _blur(img: np.ndarray, sigma: float) -> np.ndarray:
    import cv2

    return cv2.GaussianBlur(img, (0, 0), sigmaX=sigma, borderType=cv2.BORDER_REFLECT)


def _backdrop(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """A procedural backdrop: (H, W, 3) float32 sRGB levels 10-245 (a gradient between two
    colours in a random direction, tiles of +-15 % brightness with grout lines 30 % darker,
    every 1/6-1/10 of the image, turned by a random angle; blotches of +-12 % brightness;
    a fine grey grain of 6 levels)."""
    c0, c1 = rng.uniform(60.0, 190.0, (2, 3))
    angle = rng.uniform(0.0, 2 * math.pi)
    size = max(height, width)
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    s = ((u - width / 2) * math.cos(angle) + (v - height / 2) * math.sin(angle)) / size
    t = np.clip(s + 0.5, 0.0, 1.0)[..., None]
    img = c0 + t * (c1 - c0)
    blotch = _blur(rng.standard_normal((height, width)).astype(np.float32), 0.04 * size)
    blotch /= max(float(blotch.std()), 1e-6)
    grain = _blur(rng.standard_normal((height, width)).astype(np.float32), 1.5)
    grain /= max(float(grain.std()), 1e-6)
    # tiles of a wall, turned by a random angle: each tile a little brighter or darker,
    # darker grout lines between them (drawn hard, then softened to about a pixel)
    period = size / rng.uniform(6.0, 10.0)
    turn = rng.uniform(0.0, math.pi / 2)
    a = (u * math.cos(turn) + v * math.sin(turn)) / period + rng.uniform(0, 1)
    b = (-u * math.sin(turn) + v * math.cos(turn)) / period + rng.uniform(0, 1)
    shades = rng.uniform(0.85, 1.15, (64, 64)).astype(np.float32)
    tile = shades[np.floor(a).astype(np.int64) % 64, np.floor(b).astype(np.int64) % 64]
    grout = np.minimum(np.abs(a - np.round(a)), np.abs(b - np.round(b))) * period < 0.75
    tile = _blur(np.where(grout, 0.7, tile).astype(np.float32), 0.7)
    img = img * (tile * (1.0 + 0.12 * blotch))[..., None] + 6.0 * grain[..., None]
    return np.clip(img, 10.0, 245.0).astype(np.float32)


def _shadow(alpha: np.ndarray, offset: tuple[int, int], grow: int, sigma: float) -> np.ndarray:
    """(H, W) float32 factor <= 1 that darkens the backdrop: the coverage ``alpha`` moved
    by ``offset`` (dx, dy pixels), grown by ``grow`` pixels, blurred (``sigma`` pixels),
    times :data:`SHADOW_DARKEN`."""
    import cv2

    h, w = alpha.shape
    dx, dy = offset
    moved = np.zeros_like(alpha)
    ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
    xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
    moved[yd, xd] = alpha[ys, xs]
    if grow > 0:
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1))
        moved = cv2.dilate(moved, disc)
    return 1.0 - SHADOW_DARKEN * np.clip(_blur(moved, sigma), 0.0, 1.0)


# ------------------------------------------------------------------ per-camera setup
@dataclass(frozen=True, eq=False)
class _View:
    """How one camera's frames are made (private to this module)."""

    big: Camera  # the pinhole camera with ``margin`` extra pixels on every side
    margin: int
    map_x: np.ndarray | None  # (H, W) float32 into ``big``'s image; None: no distortion
    map_y: np.ndarray | None
    backdrop: np.ndarray | None  # (H + 2m, W + 2m, 3) float32 sRGB levels, pinhole; None: black
    shadow_offset: tuple[int, int]
    shadow_grow: int
    shadow_sigma: float


@dataclass(frozen=True, eq=False)
class RigSetup:
    """Everything about a rig capture that does not change from frame to frame.

    Attributes
    ----------
    recipe : Recipe
    names : tuple of str
        ``cam_00``, ``cam_01``, ...
    cameras : tuple of Camera
        The true pinhole cameras, hullsplat's convention (metres, +Y up).
    distortion : (C, 5) float64
        ``k1 k2 p1 p2 k3`` per camera (zeros without distortion).
    backdrops : (C, H, W, 3) uint8
        sRGB backdrop each camera sees without the object, distorted, noise-free
        (black without background): what the background plates show, less the noise.
    backdrops_pinhole : (C, H, W, 3) uint8
        The same through the pinhole cameras.
    seed : int
    noise_std : float
        Sensor noise, 8-bit levels.
    background : bool
    """

    recipe: Recipe
    names: tuple
    cameras: tuple
    distortion: np.ndarray
    backdrops: np.ndarray
    backdrops_pinhole: np.ndarray
    seed: int
    noise_std: float
    background: bool
    _views: tuple


@dataclass(frozen=True, eq=False)
class RigFrame:
    """One frame of every camera.

    Attributes
    ----------
    image : (C, H, W, 3) uint8
        sRGB, distorted, with sensor noise: what is handed to the video encoder.
    pinhole : (C, H, W, 3) uint8
        The same frame through the pinhole cameras, noise-free (the reference an
        undistorted frame should match).
    mask : (C, H, W) bool
        True silhouettes of the pinhole cameras (pixel centres; as :mod:`generate` masks).
    """

    image: np.ndarray
    pinhole: np.ndarray
    mask: np.ndarray


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SEED_RIG, *key)))


def _check_recipe(recipe) -> None:
    if not isinstance(recipe, Recipe):
        raise TypeError(f"recipe: expected a datasets_synth.recipe.Recipe, got {type(recipe)}")


def _check_seed(seed, recipe: Recipe) -> int:
    if seed is None:
        return recipe.seed
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected a non-negative integer or None, got {seed!r}")
    return int(seed)


def prepare_rig(
    recipe: Recipe,
    *,
    distortion: bool = True,
    background: bool = True,
    noise_std: float = 2.0,
    seed: int | None = None,
) -> RigSetup:
    """The rig of ``recipe``: cameras, seeded lens coefficients and backdrops.

    Parameters
    ----------
    recipe : Recipe
    distortion : bool
        Draw lens distortion per camera (else the coefficients are zero).
    background : bool
        Film a textured backdrop with shadows (else the object is on black).
    noise_std : float
        Gaussian sensor noise, 8-bit levels (>= 0).
    seed : int, optional
        Seeds coefficients, backdrops and noise; default ``recipe.seed``.

    Raises
    ------
    RecipeError
        A camera that does not see the object (:func:`datasets_synth.generate.setup`).
    """
    _check_recipe(recipe)
    seed = _check_seed(seed, recipe)
    if isinstance(noise_std, bool) or not isinstance(noise_std, (int, float)):
        raise ValueError(f"noise_std: expected a number >= 0, got {noise_std!r}")
    if not (math.isfinite(noise_std) and noise_std >= 0):
        raise ValueError(f"noise_std: expected a finite number >= 0, got {noise_std!r}")
    s = setup(recipe)
    names, views, dists, backdrops, pinholes = [], [], [], [], []
    for c, cam in enumerate(s.cameras):
        rng = _rng(seed, _STREAM_CAMERA, c)
        d = _draw_distortion(rng, cam) if distortion else np.zeros(5)
        if distortion:
            mx, my = _undistort_grid(cam, d)
            over = max(
                -mx.min(), mx.max() - (cam.width - 1), -my.min(), my.max() - (cam.height - 1)
            )
            margin = max(int(math.ceil(over)), 0) + 2  # + 2: bilinear taps inside the image
            mx = (mx + margin).astype(np.float32)
            my = (my + margin).astype(np.float32)
        else:
            mx = my = None
            margin = 0
        K = np.array(cam.K)
        K[0, 2] += margin
        K[1, 2] += margin
        big = Camera(K, cam.R, cam.t, cam.width + 2 * margin, cam.height + 2 * margin)
        bh, bw = big.height, big.width
        back = _backdrop(rng, bh, bw) if background else None
        # the shadow falls down and to one side (image y is down), 6 % of the image height
        angle = math.radians(rng.uniform(20.0, 60.0))
        angle = angle if rng.uniform() < 0.5 else math.pi - angle
        length = 0.06 * cam.height
        offset = (int(round(length * math.cos(angle))), int(round(length * math.sin(angle))))
        size = max(cam.width, cam.height)
        grow = max(1, int(round(0.015 * size)))
        view = _View(big, margin, mx, my, back, offset, grow, 0.02 * size)
        if background:
            plate = _distorted(view, back)
            pinhole = back[margin : margin + cam.height, margin : margin + cam.width]
        else:
            plate = pinhole = np.zeros((cam.height, cam.width, 3), np.float32)
        names.append(f"cam_{c:02d}")
        views.append(view)
        dists.append(d)
        backdrops.append(_to_uint8(plate))
        pinholes.append(_to_uint8(pinhole))
    return RigSetup(
        recipe,
        tuple(names),
        tuple(s.cameras),
        np.array(dists, dtype=np.float64),
        np.stack(backdrops),
        np.stack(pinholes),
        seed,
        float(noise_std),
        bool(background),
        tuple(views),
    )


def _to_uint8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _distorted(view: _View, pinhole_big: np.ndarray) -> np.ndarray:
    """The pinhole image of ``view.big`` seen through the lens: (H, W, ...) float32."""
    import cv2

    if view.map_x is None:
        return pinhole_big
    return cv2.remap(
        pinhole_big, view.map_x, view.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )


def _noisy(img: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    if std > 0:
        img = img + rng.normal(0.0, std, img.shape).astype(np.float32)
    return _to_uint8(img)


def render_rig_frame(rig: RigSetup, frame_index: int) -> RigFrame:
    """Render one frame of every camera of ``rig``.

    Parameters
    ----------
    rig : RigSetup
    frame_index : int
        0 .. recipe.num_frames - 1.
    """
    shots = []
    with posed_scene(rig.recipe, frame_index) as scene:
        for cam, view in zip(rig.cameras, rig._views, strict=True):
            color = scene.capture(view.big).color
            alpha = None
            if view.backdrop is not None:
                fine, _ = scene.mask(view.big.scaled(2))
                h, w = view.big.height, view.big.width
                alpha = fine.reshape(h, 2, w, 2).mean(axis=(1, 3), dtype=np.float32)
            mask, _ = scene.mask(cam)
            shots.append((color, alpha, mask))
    f = int(frame_index)
    images, pinholes, masks = [], [], []
    for c, (view, (color, alpha, mask)) in enumerate(zip(rig._views, shots, strict=True)):
        # pyrender's multisampled colour against black is colour premultiplied by coverage
        img = color.astype(np.float32)
        if alpha is not None:
            shade = _shadow(alpha, view.shadow_offset, view.shadow_grow, view.shadow_sigma)
            img += ((1.0 - alpha) * shade)[..., None] * view.backdrop
        m, cam = view.margin, rig.cameras[c]
        pinholes.append(_to_uint8(img[m : m + cam.height, m : m + cam.width]))
        images.append(
            _noisy(_distorted(view, img), rig.noise_std, _rng(rig.seed, _STREAM_FRAME, f, c))
        )
        masks.append(mask)
    return RigFrame(np.stack(images), np.stack(pinholes), np.stack(masks))


def render_plate_frame(rig: RigSetup, index: int) -> np.ndarray:
    """Background plate frame ``index`` of every camera: (C, H, W, 3) uint8, the distorted
    backdrop with fresh sensor noise."""
    return np.stack(
        [
            _noisy(b.astype(np.float32), rig.noise_std, _rng(rig.seed, _STREAM_PLATE, index, c))
            for c, b in enumerate(rig.backdrops)
        ]
    )


# ------------------------------------------------------------------ files
def _fps(recipe: Recipe) -> Fraction:
    """The recipe's frame rate as an exact fraction (29.97 -> 2997/100, 30000/1001 kept)."""
    return Fraction(recipe.fps).limit_denominator(100_000)


class _VideoWriter:
    """One video file through PyAV: MJPEG in AVI or H.264 (yuv420p) in MP4, one encoder
    thread (the same frames give the same bytes), frame n at n / fps exactly."""

    def __init__(self, path: Path, container: str, fps: Fraction, width: int, height: int):
        import av

        self.fps = fps
        self.frames = 0
        opts = {"movflags": "+faststart"} if container == "mp4" else {}
        self._out = av.open(str(path), mode="w", format=container, options=opts)
        stream = self._out.add_stream(CONTAINERS[container], rate=fps)
        stream.width, stream.height = width, height
        if container == "avi":
            stream.pix_fmt = "yuvj420p"  # full-range 4:2:0, as cameras' MJPEG
            q = str(MJPEG_QSCALE)
            stream.options = {"qmin": q, "qmax": q, "threads": "1"}
        else:
            stream.pix_fmt = "yuv420p"
            stream.options = {"crf": str(H264_CRF), "preset": "veryfast", "threads": "1"}
        stream.codec_context.time_base = 1 / fps
        self._stream = stream

    def write(self, image: np.ndarray) -> None:
        import av

        picture = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
        picture.pts = self.frames
        picture.time_base = 1 / self.fps
        for packet in self._stream.encode(picture):
            self._out.mux(packet)
        self.frames += 1

    def close(self) -> None:
        try:
            for packet in self._stream.encode():
                self._out.mux(packet)
        finally:
            self._out.close()


def _write_calibration(
    path: Path, camera: Camera, dist: np.ndarray, units: str, up: str, node_style: str
) -> None:
    import cv2

    R, t = camera_to_rig(camera, units, up)
    k_name, d_name, r_name, t_name, w_name, h_name = NODE_NAMES[node_style]

    def write(tmp: Path) -> None:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
        try:
            fs.write(k_name, np.array(camera.K, dtype=np.float64))
            fs.write(d_name, np.asarray(dist, dtype=np.float64).reshape(1, 5))
            if node_style == "snake":
                fs.write(r_name, cv2.Rodrigues(R)[0].reshape(3, 1))
            else:
                fs.write(r_name, np.asarray(R, dtype=np.float64))
            fs.write(t_name, np.asarray(t, dtype=np.float64).reshape(3, 1))
            fs.write(w_name, int(camera.width))
            fs.write(h_name, int(camera.height))
        finally:
            fs.release()

    atomic_write(path, write)


def _video_name(kind: str, container: str) -> str:
    return f"{kind}.{container}"


@dataclass(frozen=True, eq=False)
class RigCaptureTruth:
    """The ground truth of a capture written by :func:`write_rig_capture`.

    Attributes
    ----------
    root : Path
        The capture folder.
    names : tuple of str
        Camera names, folder names: ``cam_00``, ...
    cameras : tuple of Camera
        The true pinhole cameras in hullsplat's convention (metres, +Y up).
    masks : (F, C, H, W) bool
        True silhouettes per frame and camera (pinhole, undistorted; pixel centres).
    world_to_hullsplat : (4, 4) float64
        ``x_hullsplat = M @ (x_written, 1)`` (:func:`rig_transform`).
    scale : float
        Metres per written unit (0.001 for ``mm``): ``M[:3, :3] = scale * rotation``.
    rotation : (3, 3) float64
        The rotation part of ``world_to_hullsplat`` (written axes -> hullsplat's), ``Q^T``.
    units, up : str
        As written.
    distortion : (C, 5) float64
        ``k1 k2 p1 p2 k3`` per camera, as written to the calibrations.
    fps : Fraction
        Frame rate of the videos, exact.
    num_frames, plate_frames : int
        Frames in each ``video.*`` and in each ``background.*`` (0: no plates).
    container : str
        ``avi`` (MJPEG) or ``mp4`` (H.264).
    node_style : str
        ``snake`` or ``camel`` (:data:`NODE_NAMES`).
    """

    root: Path
    names: tuple
    cameras: tuple
    masks: np.ndarray
    world_to_hullsplat: np.ndarray
    scale: float
    rotation: np.ndarray
    units: str
    up: str
    distortion: np.ndarray
    fps: Fraction
    num_frames: int
    plate_frames: int
    container: str
    node_style: str

    def calibration_path(self, camera: int) -> Path:
        return self.root / self.names[camera] / "calibration.xml"

    def video_path(self, camera: int) -> Path:
        return self.root / self.names[camera] / _video_name("video", self.container)

    def background_path(self, camera: int) -> Path:
        return self.root / self.names[camera] / _video_name("background", self.container)


def _check_int(name: str, value, lo: int, hi: int | None = None) -> int:
    ok = not isinstance(value, bool) and isinstance(value, (int, np.integer))
    if not ok or value < lo or (hi is not None and value > hi):
        rng = f"{lo}..{hi}" if hi is not None else f">= {lo}"
        raise ValueError(f"{name}: expected an integer {rng}, got {value!r}")
    return int(value)


def write_rig_capture(
    recipe: Recipe,
    out,
    *,
    units: str = "mm",
    up: str = "-z",
    container: str = "avi",
    node_style: str = "snake",
    distortion: bool = True,
    background: bool = True,
    frames: int | None = None,
    plate_frames: int = 5,
    noise_std: float = 2.0,
    seed: int | None = None,
    overwrite: bool = False,
) -> RigCaptureTruth:
    """Render ``recipe``'s capture and write it as a real rig stores it (module docstring).

    Parameters
    ----------
    recipe : Recipe
    out : path
        The capture folder (created; an existing non-empty one only with ``overwrite``).
    units : str
        ``m``, ``cm`` or ``mm``: unit of the calibrations' translations.
    up : str
        The written world's up axis: ``+x``, ``-x``, ``+y``, ``-y``, ``+z``, ``-z``.
    container : str
        ``avi`` (MJPEG, ffmpeg quantiser :data:`MJPEG_QSCALE`, yuvj420p) or ``mp4``
        (H.264, CRF :data:`H264_CRF`, yuv420p; needs an even width and height).
    node_style : str
        ``snake`` (``camera_matrix``, ``distortion_coefficients``, ``rvec`` Rodrigues 3x1,
        ``tvec``, ``image_width``, ``image_height``) or ``camel`` (``CameraMatrix``,
        ``DistortionCoeffs``, ``Rotation`` 3x3, ``Translation``, ``ImageWidth``,
        ``ImageHeight``).
    distortion : bool
        Apply seeded lens distortion (else its coefficients are written as zeros).
    background : bool
        Composite over a textured backdrop with a shadow and write ``background.*``
        plates; False: the object on black and no plates.
    frames : int, optional
        Write the first ``frames`` frames (1 .. recipe.num_frames); default all.
    plate_frames : int
        Frames of each background plate (>= 1).
    noise_std : float
        Gaussian sensor noise of every frame, 8-bit levels.
    seed : int, optional
        Seeds lens coefficients, backdrops, shadows and noise; default ``recipe.seed``.
    overwrite : bool
        Replace what ``out`` holds.

    Returns
    -------
    RigCaptureTruth
        Also written to ``out/truth.json`` and ``out/truth_masks.npz``.

    Raises
    ------
    ValueError
        An unknown ``units``, ``up``, ``container`` or ``node_style``, a bad ``frames``,
        ``plate_frames``, ``noise_std`` or ``seed``, an odd image size for ``mp4``, or a
        non-empty ``out`` without ``overwrite`` (:class:`hull.dataset.DatasetError`).
    """
    _check_recipe(recipe)
    units = _choice("units", units, UNITS)
    up = _choice("up", up, UP_ROTATIONS)
    container = _choice("container", container, CONTAINERS)
    node_style = _choice("node_style", node_style, NODE_STYLES)
    n_frames = (
        recipe.num_frames if frames is None else _check_int("frames", frames, 1, recipe.num_frames)
    )
    n_plates = _check_int("plate_frames", plate_frames, 1) if background else 0
    width, height = recipe.rig.width, recipe.rig.height
    if container == "mp4" and (width % 2 or height % 2):
        raise ValueError(
            f"container: 'mp4' (H.264 yuv420p) needs an even image size, the recipe has "
            f"{width}x{height} (rig.width, rig.height); use container='avi'"
        )
    rig = prepare_rig(
        recipe, distortion=distortion, background=background, noise_std=noise_std, seed=seed
    )
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out}: expected a folder for the capture, found a file")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise DatasetError(f"{out}: folder is not empty (pass overwrite=True to replace it)")
    fps = _fps(recipe)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.tmp-{secrets.token_hex(4)}"
    tmp.mkdir()
    try:
        masks = _write_all(rig, tmp, units, up, container, node_style, n_frames, n_plates, fps)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    M = rig_transform(units, up)
    return RigCaptureTruth(
        out,
        rig.names,
        rig.cameras,
        masks,
        M,
        1.0 / UNITS[units],
        UP_ROTATIONS[up].T.copy(),
        units,
        up,
        rig.distortion,
        fps,
        n_frames,
        n_plates,
        container,
        node_style,
    )


def _write_all(rig, root, units, up, container, node_style, n_frames, n_plates, fps):
    """Write every file of the capture into ``root``; return the masks (F, C, H, W)."""
    cams = rig.cameras
    w, h = cams[0].width, cams[0].height
    for name, cam, dist in zip(rig.names, cams, rig.distortion, strict=True):
        (root / name).mkdir()
        _write_calibration(root / name / "calibration.xml", cam, dist, units, up, node_style)
    writers = [
        _VideoWriter(root / n / _video_name("video", container), container, fps, w, h)
        for n in rig.names
    ]
    masks = np.zeros((n_frames, len(cams), h, w), bool)
    try:
        for f in range(n_frames):
            rf = render_rig_frame(rig, f)
            masks[f] = rf.mask
            for c, wr in enumerate(writers):
                wr.write(rf.image[c])
    finally:
        for wr in writers:
            wr.close()
    if n_plates:
        plates = [
            _VideoWriter(root / n / _video_name("background", container), container, fps, w, h)
            for n in rig.names
        ]
        try:
            for k in range(n_plates):
                frame = render_plate_frame(rig, k)
                for c, wr in enumerate(plates):
                    wr.write(frame[c])
        finally:
            for wr in plates:
                wr.close()
    atomic_write(root / MASKS_FILE, lambda p: np.savez_compressed(p, masks=masks))
    files = {
        p.relative_to(root).as_posix(): sha256_file(p)
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }
    M = rig_transform(units, up)
    doc = {
        "schema": SCHEMA,
        "name": rig.recipe.name,
        "recipe": rig.recipe.to_dict(),
        "seed": rig.seed,
        "units": units,
        "up": up,
        "world_to_hullsplat": M.tolist(),
        "transform": "x_hullsplat (metres, +Y up) = world_to_hullsplat @ [x_written, 1]",
        "fps": f"{fps.numerator}/{fps.denominator}",
        "num_frames": n_frames,
        "plate_frames": n_plates,
        "width": w,
        "height": h,
        "container": container,
        "codec": CONTAINERS[container],
        "node_style": node_style,
        "noise_std": rig.noise_std,
        "background": rig.background,
        "cameras": [
            {
                "name": name,
                "camera": cam.to_dict(),
                "distortion": [float(v) for v in dist],
            }
            for name, cam, dist in zip(rig.names, cams, rig.distortion, strict=True)
        ],
        "masks": {"file": MASKS_FILE, "key": "masks", "shape": list(masks.shape)},
        "files": files,
    }
    text = json.dumps(doc, indent=1)
    atomic_write(root / TRUTH_FILE, lambda p: p.write_text(text))
    return masks


def load_rig_truth(root) -> RigCaptureTruth:
    """Read the truth of a capture written by :func:`write_rig_capture`.

    Raises
    ------
    hull.dataset.DatasetError
        ``truth.json`` or the masks missing, unreadable or of another schema (naming the file).
    """
    root = Path(root)
    path = root / TRUTH_FILE
    if not path.is_file():
        raise DatasetError(f"{path}: not found (not a finished rig capture)")
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path}: not readable JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        got = doc.get("schema") if isinstance(doc, dict) else None
        raise DatasetError(f"{path}: schema: expected {SCHEMA!r}, got {got!r}")
    try:
        names = tuple(c["name"] for c in doc["cameras"])
        cameras = tuple(
            Camera.from_dict(c["camera"], f"{path}: cameras[{i}]")
            for i, c in enumerate(doc["cameras"])
        )
        dist = np.array([c["distortion"] for c in doc["cameras"]], dtype=np.float64)
        M = np.array(doc["world_to_hullsplat"], dtype=np.float64)
        units, up = doc["units"], doc["up"]
        info = doc["masks"]
        fps = Fraction(doc["fps"])
        fields = (int(doc["num_frames"]), int(doc["plate_frames"]))
        container, node_style = doc["container"], doc["node_style"]
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"{path}: missing or malformed field ({e})") from None
    mpath = root / info["file"]
    try:
        with np.load(mpath) as z:
            masks = np.asarray(z[info["key"]], dtype=bool)
    except (OSError, KeyError, ValueError) as e:
        raise DatasetError(f"{mpath}: cannot read the masks ({e})") from None
    if list(masks.shape) != list(info["shape"]):
        raise DatasetError(f"{mpath}: expected masks of shape {info['shape']}, got {masks.shape}")
    scale = 1.0 / UNITS[units] if units in UNITS else float(np.cbrt(np.linalg.det(M[:3, :3])))
    return RigCaptureTruth(
        root,
        names,
        cameras,
        masks,
        M,
        scale,
        M[:3, :3] / scale,
        units,
        up,
        dist,
        fps,
        fields[0],
        fields[1],
        container,
        node_style,
    )
