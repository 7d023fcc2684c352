"""Ground truth of relighting, and the image metrics that compare a relit frame against it.

The reference relit image of a synthetic frame shades the exact ground truth of the virtual
view (depth, normals, albedo) with every texel of the frame's environment as a light (the
brute-force integrator of :mod:`lighting.sampling`), through the same reflection model the
renderer uses (:func:`lighting.shading.shade`). What a relit frame loses against it is what
the visual hull, the normals, the texture, the splats and the light sampling lose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hullsplat.hull.dataset import Dataset, env_path, gt_path, read_png
from hullsplat.lighting.hdr_io import read_exr
from hullsplat.lighting.lights import Material


@dataclass(frozen=True, eq=False)
class GroundTruthView:
    """The virtual view's ground truth of one frame (see ``datasets_synth.generate``).

    Attributes
    ----------
    depth : (H, W) float32, metres, NaN outside ``mask``
    normal : (H, W, 3) float32, camera-space unit normals
    albedo : (H, W, 3) float32, linear RGB
    mask : (H, W) bool
    """

    depth: np.ndarray
    normal: np.ndarray
    albedo: np.ndarray
    mask: np.ndarray


def read_ground_truth(dataset: Dataset, frame: int) -> GroundTruthView:
    """Read ``gt/<frame>/*``; a data set without ground truth raises ValueError naming the file."""
    root = dataset.root
    rel = gt_path(frame, "depth.exr")
    if not dataset.has(rel):
        raise ValueError(f"{root / rel}: the data set has no ground truth for frame {frame}")
    return GroundTruthView(
        depth=read_exr(root / rel),
        normal=read_exr(root / gt_path(frame, "normal.exr")),
        albedo=read_exr(root / gt_path(frame, "albedo.exr")),
        mask=read_png(root / gt_path(frame, "mask.png"), grey=True) > 127,
    )


def reference_relit(
    dataset: Dataset,
    frame: int,
    material: Material,
    *,
    env_height: int = 32,
    background=(0.0, 0.0, 0.0),
    shadows: bool = False,
) -> np.ndarray:
    """The exact relit image of the virtual view at ``frame``.

    Parameters
    ----------
    dataset : Dataset
        A synthetic data set (with ``gt/`` and ``env/``).
    frame : int
    material : Material
        The reflection model's coefficients (the same the pipeline renders with).
    env_height : int
        The environment is downsampled (solid-angle weighted) to env_height x 2 env_height
        texels, each one light (32: 2048 lights).
    background : (3,) float
        Linear RGB outside the object.
    shadows : bool
        Lights the true object blocks do not reach a point (:func:`true_mesh`; rays start
        :data:`SHADOW_BIAS_M` off the surface). The ambient term is not shadowed.

    Returns
    -------
    (H, W, 3) float32 linear RGB.
    """
    from hullsplat.lighting.envmap import EnvironmentMap
    from hullsplat.lighting.sampling import brute_force_lights
    from hullsplat.lighting.shading import shade

    cam = dataset.virtual_camera
    gt = read_ground_truth(dataset, frame)
    env = EnvironmentMap(read_exr(dataset.root / env_path(frame)))
    lights = brute_force_lights(env, env_height)
    m = gt.mask & np.isfinite(gt.depth)
    R = np.asarray(cam.R, np.float64)
    p_cam = cam.camera_rays()[m] * gt.depth[m, None]
    view = -p_cam / np.linalg.norm(p_cam, axis=1, keepdims=True)
    n_world = gt.normal[m].astype(np.float64) @ R  # R^T n for row vectors
    v_world = view @ R
    out = np.empty(gt.depth.shape + (3,), np.float32)
    out[:] = np.asarray(background, np.float32)
    visibility = None
    if shadows:
        from hullsplat.lighting.shadows import ShadowScene

        vertices, faces = true_mesh(dataset, frame)
        p_world = (p_cam - np.asarray(cam.t, np.float64).reshape(3)) @ R
        visibility = ShadowScene.from_mesh(vertices, faces).light_visibility(
            p_world, n_world, lights.directions, bias=SHADOW_BIAS_M
        )
    out[m] = shade(
        n_world.astype(np.float32),
        v_world.astype(np.float32),
        gt.albedo[m],
        lights,
        material,
        visibility=visibility,
    )
    return out


# Shadow rays of the reference start 1 mm off the true surface: the normals are interpolated
# over 2-4 mm faces, and a ray toward a light at a grazing angle would otherwise hit the
# face it starts on.
SHADOW_BIAS_M = 1e-3


def true_mesh(dataset: Dataset, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """The synthetic object of ``frame`` as one world-space mesh, from the data set's recipe.

    Returns
    -------
    vertices : (V, 3) float64, metres
    faces : (F, 3) int64
    """
    from .generate import frame_time
    from .recipe import RecipeError, recipe_from_dict
    from .scenes import build_scene

    source = str(dataset.root / "dataset.json")
    if "recipe" not in dataset.manifest:
        raise ValueError(f"{source}: the data set has no recipe to rebuild its object from")
    try:
        recipe = recipe_from_dict(dataset.manifest["recipe"], source)
    except RecipeError as e:
        raise ValueError(f"{source}: its recipe does not load: {e}") from None
    model = build_scene(recipe.scene, recipe.motion)
    mesh = model.world_mesh(model.poses(frame_time(recipe, frame)))
    return mesh.vertices, mesh.faces


# ------------------------------------------------------------------------------ metrics
def _display(image: np.ndarray) -> np.ndarray:
    """Linear RGB -> display-referred sRGB in [0, 1] (values clipped), float64.

    Through the interpolated table of :func:`hull.dataset.srgb_tables` (within 1e-7 of the
    float64 formula, a fraction of the time of a power per sample).
    """
    from hullsplat.hull._kernels import srgb_display
    from hullsplat.hull.dataset import srgb_tables

    x = np.ascontiguousarray(image, dtype=np.float32)
    out = np.empty(x.shape, np.float64)
    srgb_display(x.reshape(-1), srgb_tables()[2], out.reshape(-1))
    return out


def psnr(image: np.ndarray, reference: np.ndarray) -> float:
    """Peak signal-to-noise ratio in dB of two linear RGB images, compared as displayed.

    Both are clipped to [0, 1] and sRGB-encoded first (the error a viewer sees); the peak
    is 1. Identical images give ``inf``.
    """
    return _psnr_displayed(*_displayed_pair(image, reference))


def compare(image: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """``(psnr(image, reference), ssim(image, reference))``, encoding each image once.

    Parameters
    ----------
    image, reference : (H, W, 3) float
        Linear RGB.

    Returns
    -------
    psnr : float
        dB, as :func:`psnr`.
    ssim : float
        As :func:`ssim`.
    """
    a, b = _displayed_pair(image, reference)
    return _psnr_displayed(a, b), _ssim_displayed(a, b)


def _displayed_pair(image, reference) -> tuple[np.ndarray, np.ndarray]:
    a, b = _display(image), _display(reference)
    if a.shape != b.shape:
        raise ValueError(f"image: expected shape {b.shape} to match the reference, got {a.shape}")
    return a, b


def _psnr_displayed(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a - b) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(1.0 / mse)


def angular_error_deg(normals: np.ndarray, reference: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Angle between two normal maps at the pixels of ``mask``, in degrees.

    Parameters
    ----------
    normals, reference : (H, W, 3) float
        Unit normals in the same space (e.g. camera space).
    mask : (H, W) bool

    Returns
    -------
    (N,) float64
        One angle per pixel of ``mask`` (row-major order), from ``atan2(|a x b|, a . b)``:
        accurate for small angles too, where ``acos`` of the dot product is not.
    """
    a = np.asarray(normals)[mask].astype(np.float64)
    b = np.asarray(reference)[mask].astype(np.float64)
    return np.degrees(
        np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b))
    )


def error_breakdown(
    image: np.ndarray, reference: np.ndarray, mask: np.ndarray, true_mask: np.ndarray
) -> dict:
    """Where the displayed error of a relit image lies: on the object, or off it.

    Parameters
    ----------
    image, reference : (H, W, 3) float
        Linear RGB, compared as :func:`psnr` compares them (clipped, sRGB-encoded).
    mask : (H, W) bool
        Where the image has a surface (the visual hull's pixels).
    true_mask : (H, W) bool
        Where the reference has one (the ground-truth mask).

    Returns
    -------
    dict of float
        ``psnr_object``: PSNR (dB, peak 1) over the pixels both masks hold: the error of
        the relit surface itself, not diluted by the empty background; ``share_excess``,
        ``share_missing``, ``share_object``, ``share_background``: the fractions of the
        whole image's squared error in the pixels only ``mask`` holds (the hull larger
        than the object), only ``true_mask`` holds, both, neither (they add up to 1, or
        are all 0 for identical images).
    """
    a, b = _display(image), _display(reference)
    m, t = np.asarray(mask, bool), np.asarray(true_mask, bool)
    if a.shape != b.shape or a.shape[:2] != m.shape or m.shape != t.shape:
        raise ValueError(
            f"error_breakdown: expected images {b.shape} and masks {b.shape[:2]}, got "
            f"{a.shape}, {m.shape} and {t.shape}"
        )
    se = ((a - b) ** 2).sum(axis=2)
    total = float(se.sum())
    parts = {"excess": m & ~t, "missing": t & ~m, "object": m & t, "background": ~m & ~t}
    out = {f"share_{k}": (float(se[v].sum()) / total if total else 0.0) for k, v in parts.items()}
    obj = se[parts["object"]] / 3.0  # mean over the channels, as psnr
    mse = float(obj.mean()) if obj.size else 0.0
    out["psnr_object"] = float("inf") if mse == 0 else 10.0 * np.log10(1.0 / mse)
    return out


def ssim(image: np.ndarray, reference: np.ndarray) -> float:
    """Structural similarity (Wang et al. 2004) of the displayed luma, Gaussian window sigma 1.5.

    Constants K1 = 0.01, K2 = 0.03, dynamic range 1; the mean of the SSIM map.
    """
    return _ssim_displayed(*_displayed_pair(image, reference))


def _ssim_displayed(a: np.ndarray, b: np.ndarray) -> float:
    import cv2

    w = np.array([0.2126, 0.7152, 0.0722])
    a, b = a @ w, b @ w
    c1, c2 = 0.01**2, 0.03**2

    def blur(x):
        return cv2.GaussianBlur(x, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT)

    mu_a, mu_b = blur(a), blur(b)
    s_aa = blur(a * a) - mu_a**2
    s_bb = blur(b * b) - mu_b**2
    s_ab = blur(a * b) - mu_a * mu_b
    num = (2 * mu_a * mu_b + c1) * (2 * s_ab + c2)
    den = (mu_a**2 + mu_b**2 + c1) * (s_aa + s_bb + c2)
    return float(np.mean(num / den))
