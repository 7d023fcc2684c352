"""Mirror-ball geometry (the paper's section 2.1), with the probe camera's true perspective.

A probe camera (any object with OpenCV ``K``, ``R``, ``t``, ``width``, ``height``, such as
``hull.Camera``) films a mirror ball of radius ``r`` centred at ``c`` (world, metres). For a
pixel whose ray ``V`` from the camera centre hits the ball at ``E``, the ball normal is
``N = (E - c) / r`` and the pixel sees the environment in the reflected direction
``R = V - 2 (V . N) N`` (all unit vectors).
"""

from __future__ import annotations

import numpy as np


def mirror_ball_directions(camera, center, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The world direction every probe pixel sees by reflection on the ball.

    Parameters
    ----------
    camera : camera-like
        ``K`` (3, 3), ``R`` (3, 3), ``t`` (3,), ``width``, ``height`` (OpenCV convention).
    center : (3,) float
        Ball centre, world coordinates, metres.
    radius : float
        Ball radius, metres.

    Returns
    -------
    directions : (H, W, 3) float32
        Unit reflected directions (toward the environment); zero where the pixel misses.
    hit : (H, W) bool
        True where the pixel's ray hits the ball.
    """
    center = np.asarray(center, dtype=np.float64)
    if center.shape != (3,) or not np.all(np.isfinite(center)):
        raise ValueError(f"center: expected 3 finite numbers, got {center!r}")
    if not radius > 0:
        raise ValueError(f"radius: expected a positive number, got {radius}")
    K, R, t = (np.asarray(a, dtype=np.float64) for a in (camera.K, camera.R, camera.t))
    h, w = int(camera.height), int(camera.width)
    eye = -R.T @ t
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    pix = np.stack([xs, ys, np.ones_like(xs)], axis=-1)
    v = pix @ np.linalg.inv(K).T @ R  # camera rays rotated to world
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    oc = eye - center
    b = v @ oc
    disc = b * b - (oc @ oc - radius * radius)
    hit = disc >= 0
    s = -b - np.sqrt(np.where(hit, disc, 0.0))
    hit &= s > 0
    e = eye + s[..., None] * v
    n = (e - center) / radius
    refl = v - 2 * np.sum(v * n, axis=-1, keepdims=True) * n
    refl /= np.linalg.norm(refl, axis=-1, keepdims=True)
    refl[~hit] = 0
    return refl.astype(np.float32), hit


def render_mirror_ball(
    env,
    camera,
    center,
    radius: float,
    *,
    background: np.ndarray | None = None,
    occluder_deg: float = 0.0,
    occluder_color=(0.02, 0.02, 0.02),
) -> tuple[np.ndarray, np.ndarray]:
    """The image a probe camera takes of a mirror ball reflecting ``env`` (exact, per pixel).

    Parameters
    ----------
    env : EnvironmentMap
        What the ball reflects (lat-long, world directions).
    camera : camera-like
        The probe camera (see :func:`mirror_ball_directions`).
    center : (3,) float
        Ball centre, world, metres.
    radius : float
        Ball radius, metres.
    background : (H, W, 3) float32, optional
        Linear RGB seen around the ball (default black).
    occluder_deg : float
        Angular radius, seen from the ball centre, of the probe camera's own body: reflected
        directions within this angle of the direction toward the camera show
        ``occluder_color`` instead of the environment, as in a real photograph.
    occluder_color : (3,) float
        Linear RGB of the camera body.

    Returns
    -------
    image : (H, W, 3) float32
        Linear RGB (HDR).
    hit : (H, W) bool
        Pixels on the ball.
    """
    dirs, hit = mirror_ball_directions(camera, center, radius)
    h, w = hit.shape
    if background is None:
        image = np.zeros((h, w, 3), np.float32)
    else:
        image = np.array(background, dtype=np.float32, copy=True)
        if image.shape != (h, w, 3):
            raise ValueError(f"background: expected shape {(h, w, 3)}, got {image.shape}")
    image[hit] = env.lookup(dirs[hit])
    if occluder_deg > 0:
        eye = -np.asarray(camera.R, np.float64).T @ np.asarray(camera.t, np.float64)
        to_cam = eye - np.asarray(center, np.float64)
        to_cam /= np.linalg.norm(to_cam)
        blocked = hit & (dirs @ to_cam > np.cos(np.radians(occluder_deg)))
        image[blocked] = np.asarray(occluder_color, np.float32)
    return image, hit
