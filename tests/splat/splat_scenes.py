"""Analytic test scenes for the splat tests: exact depth, normals, albedo, and their camera.

Independent of the synthetic data generator: a sphere ray-cast into a pinhole camera, and a
depth field (a tilted plane with a bump) whose normals follow from its exact derivatives.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hullsplat.hull.camera import Camera
from hullsplat.lighting.lights import LightSet, Material


@dataclass(frozen=True, eq=False)
class Scene:
    camera: Camera
    depth: np.ndarray  # (H, W) float32, NaN outside
    mask: np.ndarray  # (H, W) bool
    normals: np.ndarray  # (H, W, 3) float32, camera space, zeros outside
    albedo: np.ndarray  # (H, W, 3) float32
    center: np.ndarray | None = None  # sphere centre (world)
    radius: float | None = None


SPHERE_CENTER = np.array([0.1, 1.0, -0.2])
SPHERE_RADIUS = 0.5


def albedo_of(dirs: np.ndarray) -> np.ndarray:
    """(..., 3) smooth albedo pattern of world-space unit directions from the sphere's centre."""
    x, y, z = dirs[..., 0], dirs[..., 1], dirs[..., 2]
    a = np.stack(
        [
            0.55 + 0.25 * np.sin(4.0 * x + 1.0) * np.cos(3.0 * y),
            0.45 + 0.2 * np.cos(5.0 * z - 0.5),
            0.5 + 0.2 * np.sin(3.0 * y + 2.0 * z),
        ],
        axis=-1,
    )
    return a.astype(np.float32)


def sphere_camera(size: int = 128, azimuth_deg: float = 0.0, fov_deg: float = 30.0) -> Camera:
    """A camera 3 m from the sphere's centre, at ``azimuth_deg`` about the world's +Y axis."""
    a = np.radians(25.0 + azimuth_deg)
    eye = SPHERE_CENTER + 3.0 * np.array([np.sin(a), 0.35, np.cos(a)]) / np.linalg.norm(
        [np.sin(a), 0.35, np.cos(a)]
    )
    return Camera.look_at(eye, SPHERE_CENTER, width=size, height=size, fov_y_deg=fov_deg)


def ray_sphere(camera: Camera, center=SPHERE_CENTER, radius=SPHERE_RADIUS):
    """Exact depth, mask, camera-space normals and world points of a sphere."""
    rays = camera.camera_rays()  # (H, W, 3), z = 1
    c = camera.R @ np.asarray(center, np.float64) + camera.t
    a = np.einsum("hwk,hwk->hw", rays, rays)
    b = -2.0 * rays @ c
    cc = c @ c - radius * radius
    disc = b * b - 4 * a * cc
    mask = disc > 0
    t = (-b - np.sqrt(np.where(mask, disc, 0.0))) / (2 * a)
    p = rays * t[..., None]
    n = (p - c) / radius
    depth = np.where(mask, t, np.nan).astype(np.float32)
    n = np.where(mask[..., None], n, 0.0).astype(np.float32)
    pw = (p - camera.t) @ camera.R  # world points
    return depth, mask, n, pw


def sphere_scene(size: int = 128, azimuth_deg: float = 0.0) -> Scene:
    cam = sphere_camera(size, azimuth_deg)
    depth, mask, n, pw = ray_sphere(cam)
    dirs = (pw - SPHERE_CENTER) / SPHERE_RADIUS
    alb = np.where(mask[..., None], albedo_of(dirs), 0.0).astype(np.float32)
    return Scene(cam, depth, mask, n, alb, SPHERE_CENTER, SPHERE_RADIUS)


def bump_scene(size: int = 64) -> Scene:
    """A plane 2 m away, tilted 30 deg about the camera's y axis, with a Gaussian bump at
    the centre; camera at the world origin looking down +z (R = I)."""
    f = 0.5 * size / np.tan(np.radians(20.0))
    K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1.0]])
    cam = Camera(K, np.eye(3), np.zeros(3), size, size)
    ys, xs = np.mgrid[0:size, 0:size].astype(np.float64)
    u = (xs - K[0, 2]) / f
    v = (ys - K[1, 2]) / f
    # plane z = z0 + tan(30 deg) X  =>  z = z0 / (1 - tan30 u)
    k = np.tan(np.radians(30.0))
    z_plane = 2.0 / (1.0 - k * u)
    amp, s = 0.08, 0.12
    g = amp * np.exp(-(u**2 + v**2) / (2 * s * s))
    z = z_plane - g
    # exact derivatives with respect to the normalised image coordinates u, v
    zu = 2.0 * k / (1.0 - k * u) ** 2 + g * u / (s * s)
    zv = g * v / (s * s)
    rays = np.stack([u, v, np.ones_like(u)], -1)
    du = np.stack([z + zu * u, zu * v, zu], -1)  # d(z r)/du
    dv = np.stack([zv * u, z + zv * v, zv], -1)
    n = np.cross(dv, du)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    flip = np.einsum("hwk,hwk->hw", n, rays) > 0
    n[flip] *= -1
    mask = np.ones((size, size), bool)
    alb = np.full((size, size, 3), 0.6, np.float32)
    return Scene(cam, z.astype(np.float32), mask, n.astype(np.float32), alb)


def scene_lights() -> LightSet:
    """Eight world-space lights of different colours (one of them a rim light from behind)."""
    d = np.array(
        [
            [0.3, 0.8, 0.5],
            [-0.6, 0.4, 0.7],
            [0.8, -0.2, 0.3],
            [0.0, 0.2, 1.0],
            [-0.3, -0.7, 0.6],
            [0.5, 0.5, -0.7],
            [-0.8, 0.1, -0.2],
            [0.1, 1.0, 0.0],
        ]
    )
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    c = np.array(
        [
            [1.0, 0.9, 0.8],
            [0.3, 0.4, 0.6],
            [0.5, 0.3, 0.2],
            [0.4, 0.4, 0.4],
            [0.2, 0.3, 0.2],
            [0.6, 0.6, 0.7],
            [0.3, 0.2, 0.4],
            [0.5, 0.5, 0.5],
        ]
    )
    return LightSet(d, c)


MATERIAL = Material(ambient=0.1, diffuse=1.0, specular=0.2, shininess=20.0)
AMBIENT = np.array([0.2, 0.2, 0.25], np.float32)


def gt_image(scene: Scene, lights: LightSet, material: Material = MATERIAL) -> np.ndarray:
    """The ground-truth relit image: the exact normals and albedo shaded in world space."""
    from hullsplat.lighting.shading import shade

    cam = scene.camera
    m = scene.mask
    n_w = scene.normals[m] @ cam.R  # camera -> world: R^T n
    rays = cam.camera_rays()[m]
    v_c = -rays / np.linalg.norm(rays, axis=1, keepdims=True)
    v_w = v_c @ cam.R
    img = np.zeros(m.shape + (3,), np.float32)
    img[m] = shade(
        n_w.astype(np.float32),
        v_w.astype(np.float32),
        scene.albedo[m],
        lights,
        material,
        AMBIENT,
    )
    return img


def psnr(img: np.ndarray, ref: np.ndarray, region: np.ndarray) -> float:
    """PSNR in dB over ``region``, peak = the reference's maximum there."""
    err = (img[region] - ref[region]) ** 2
    mse = float(err.mean())
    peak = float(ref[region].max())
    return float("inf") if mse == 0 else 10.0 * np.log10(peak * peak / mse)


def angular_error_deg(n: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(M,) angles between the normals at ``mask``, degrees (atan2 of |a x b| and a . b, which
    stays precise for tiny angles where arccos of a rounded dot product does not)."""
    a = n[mask].astype(np.float64)
    b = np.asarray(ref[mask], np.float64)
    cross = np.linalg.norm(np.cross(a, b), axis=1)
    return np.degrees(np.arctan2(cross, np.einsum("ij,ij->i", a, b)))


def seen_by(scene: Scene, source: Camera) -> np.ndarray:
    """(H, W) bool — pixels of ``scene`` whose sphere point ``source`` sees (faces it)."""
    rays = scene.camera.camera_rays()
    p_c = rays * np.nan_to_num(scene.depth)[..., None]
    p_w = (p_c - scene.camera.t) @ scene.camera.R
    n_w = (p_w - scene.center) / scene.radius
    facing = np.einsum("hwk,hwk->hw", n_w, source.center - p_w) > 0
    return scene.mask & facing
