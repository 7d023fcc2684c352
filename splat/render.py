"""The splatting renderer with deferred Phong shading, after Botsch et al. 2005.

Three stages, all per frame:

1. **Visibility.** Every surfel (a disc, or the ellipse ``{p + s a + t b : s^2 + t^2 <= 1}``
   of :class:`splat.surfels.Surfels`) is moved into the camera (positions, normals, axes),
   culled if it faces away, is seen edge-on (its plane passes the camera within 0.11 deg: a
   contour surfel from its own camera) or reaches behind the near plane, and bounded on
   screen by the exact bounding box of its projected ellipse (from the outline's dual conic;
   in ``ewa`` mode joined with the prefilter's circle). Each pixel of that box casts its ray
   against the surfel's plane (perspectively exact, as Botsch et al.'s per-pixel ray
   casting): the hit is inside the splat when its elliptical distance ``rho`` (``s^2 + t^2``
   of the hit, over the support) is at most 1.
2. **Blending** (``ewa`` mode). A pixel is covered where a surfel itself (``rho`` at most
   ``1 / ewa_support``) or its prefilter reaches it; the nearest such depth is the front.
   At covered pixels, every splat whose hit lies within a depth tolerance of that front
   (``blend_tolerance`` support radii of the larger of the splat and the front's) adds its
   albedo, normal and depth with the Gaussian weight ``exp(-sharpness rho^2)`` over its
   area (the EWA kernel's normalisation: where a large grazing splat overlaps small ones, the
   small ones, sampling the surface more densely, dominate). ``rho`` is the smaller of the
   object-space one and the screen-space distance to the projected centre over
   ``prefilter_px``: Botsch et al.'s approximation of the EWA resampling filter (the
   reconstruction kernel convolved with a screen-space low-pass), which keeps every splat at
   least a prefilter wide, so surfels smaller than a pixel neither alias nor leave holes. The
   support beyond the surfels blends neighbours but does not grow the silhouette.
   ``disc`` mode blends nothing: the front disc wins, and among discs within the depth
   tolerance of the front (one surface: on a curved surface a neighbour's tangent plane lies
   in front of the pixel's own) the one whose centre is nearest the hit, in metres. Flat,
   fast, aliased when discs shrink below a pixel.
3. **Deferred shading.** Per covered pixel, the normalised blended normal, the view
   direction and the blended albedo go through ``lighting.shading.shade`` (the one shading
   code of the project) once. Without lights (``lights=None``: unlit, pass-through) the
   blended albedo itself is the pixel's colour.

Spaces: surfels are world space. Shading happens in the renderer's camera space: the
LightSet's directions are world space and are rotated into the camera once per frame
(``l_cam = R l_world``: K rotations, not one per pixel). A LightSet with an SH term is shaded
in world space instead (normals and view directions rotated back per pixel), since SH
coefficients do not rotate by a 3x3 matrix. The rasteriser works on horizontal bands of
``band_rows`` rows in parallel (each band owns its pixels; no atomics).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from hullsplat.lighting.lights import LightSet, Material
from hullsplat.lighting.shading import shade

from . import _kernels
from .surfels import Surfels

RENDER_MODES = ("disc", "ewa")
_NO_AXES = np.zeros((0, 2, 3), np.float32)  # circular discs


@functools.cache
def _weight_table(sharpness: float, size: int = 1025) -> np.ndarray:
    """``exp(-sharpness rho^2)`` at ``rho^2 = k / (size - 1)``; linear interpolation in it
    errs by at most ``(sharpness / (size - 1))^2 / 8`` relative (5e-7 for the default 2)."""
    tab = np.exp(-sharpness * np.linspace(0.0, 1.0, size)).astype(np.float32)
    tab.setflags(write=False)
    return tab


@dataclass(frozen=True)
class RenderConfig:
    """Settings of :func:`render_surfels`.

    Attributes
    ----------
    mode : str
        ``"ewa"`` (default; blended elliptical Gaussians with a screen-space prefilter) or
        ``"disc"`` (flat opaque discs, nearest wins).
    background : (3,) float
        Linear RGB of uncovered pixels (default black).
    near : float
        Near plane, metres (default 1 mm).
    cull_backfaces : bool
        Drop surfels facing away from the camera (default True); otherwise they are drawn
        two-sided (normal flipped toward the camera).
    radius_scale : float
        Multiplies every surfel radius (default 1).
    ewa_support : float
        ewa: splat support in surfel radii (default 1.5, so neighbours overlap and blend;
        the support beyond the surfel covers no pixel of its own).
    ewa_sharpness : float
        ewa: Gaussian weight ``exp(-sharpness rho^2)`` for ``rho`` in [0, 1] (default 2: the
        weight falls to 0.135 at the support's edge).
    prefilter_px : float
        ewa: screen-space low-pass radius, pixels (default 0.71 = sqrt(2)/2: every pixel
        centre lies that close to a splat centre wherever the projected surfels are at most a
        pixel apart, so minified surfels leave no holes; larger radii grow the silhouette).
    blend_tolerance : float
        Depth tolerance in support radii, of the larger of two splats (default 1): ewa
        blends the splats whose hit is within it behind the front; disc picks, among those,
        the one with the nearest centre.
    band_rows : int
        Rows per parallel raster band (default 8).
    shadow_start_radii : float
        With shadows: occluders nearer than this many typical (median) surfel radii along a
        shadow ray are not seen (default 16, ~6 cm on the demo). The hull's ridges and the
        tilt of neighbouring discs would otherwise shadow the surface they lie on: against
        references with the true object's shadows the demo's quality mode scores 28.1 dB
        with 0, 29.3 dB with 16, and its mean shadow factor on a frame whose hull is good
        is then the truth's (0.958 against 0.949).
    """

    mode: str = "ewa"
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    near: float = 1e-3
    cull_backfaces: bool = True
    radius_scale: float = 1.0
    ewa_support: float = 1.5
    ewa_sharpness: float = 2.0
    prefilter_px: float = 0.71
    blend_tolerance: float = 1.0
    band_rows: int = 8
    shadow_start_radii: float = 16.0

    def __post_init__(self):
        if self.mode not in RENDER_MODES:
            raise ValueError(
                f"RenderConfig.mode: expected one of {RENDER_MODES}, got {self.mode!r}"
            )
        bg = np.asarray(self.background, np.float64)
        if bg.shape != (3,) or not np.all(np.isfinite(bg)):
            raise ValueError(
                f"RenderConfig.background: expected 3 finite values (RGB), got {self.background!r}"
            )
        for name in ("near", "radius_scale", "ewa_support", "ewa_sharpness"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"RenderConfig.{name}: expected a finite value > 0, got {v}")
        for name in ("prefilter_px", "blend_tolerance", "shadow_start_radii"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"RenderConfig.{name}: expected a finite value >= 0, got {v}")
        if int(self.band_rows) != self.band_rows or self.band_rows < 1:
            raise ValueError(
                f"RenderConfig.band_rows: expected an integer >= 1, got {self.band_rows}"
            )


@dataclass(frozen=True, eq=False)
class RenderResult:
    """A rendered frame: the shaded image, and the covered pixels' attributes.

    Attributes
    ----------
    image : (H, W, 3) float32
        Shaded linear RGB; ``background`` where nothing was drawn.
    pixels : (M,) int64
        Row-major indices of the covered pixels (pixels covered by at least one splat),
        ascending.
    pixel_albedo, pixel_normal : (M, 3) float32
        Blended albedo and unit normal (render camera space) at those pixels.
    pixel_depth : (M,) float32
        Depth along the render camera's +z, metres, at those pixels.

    The whole-view maps ``mask`` (H, W) bool, ``albedo`` and ``normal`` (H, W, 3) float32
    (0 outside the mask) and ``depth`` (H, W) float32 (NaN outside) are made from these on
    first read: a caller that wants only the image does not pay for writing them.
    """

    image: np.ndarray
    pixels: np.ndarray
    pixel_albedo: np.ndarray
    pixel_normal: np.ndarray
    pixel_depth: np.ndarray

    def _map(self, values: np.ndarray, fill) -> np.ndarray:
        h, w = self.image.shape[:2]
        out = np.full((h * w,) + values.shape[1:], fill, np.float32)
        out[self.pixels] = values
        return out.reshape((h, w) + values.shape[1:])

    @functools.cached_property
    def mask(self) -> np.ndarray:
        h, w = self.image.shape[:2]
        out = np.zeros(h * w, bool)
        out[self.pixels] = True
        return out.reshape(h, w)

    @functools.cached_property
    def albedo(self) -> np.ndarray:
        return self._map(self.pixel_albedo, 0.0)

    @functools.cached_property
    def normal(self) -> np.ndarray:
        return self._map(self.pixel_normal, 0.0)

    @functools.cached_property
    def depth(self) -> np.ndarray:
        return self._map(self.pixel_depth, np.nan)


def render_surfels(
    surfels: Surfels,
    camera,
    lights: LightSet | None,
    material: Material | None = None,
    ambient=None,
    cfg: RenderConfig | None = None,
    shadows=None,
    out: np.ndarray | None = None,
) -> RenderResult:
    """Splat ``surfels`` into ``camera`` and shade them with ``lights``.

    Parameters
    ----------
    surfels : Surfels
        World space.
    camera : hull.Camera (or camera-like: K, R, t, width, height)
        The view to render; it sets the image size.
    lights : LightSet or None
        World-space light directions (rotated into the camera here). None: unlit, each
        covered pixel is its blended albedo as it is (no shading, no shadows; ``material``,
        ``ambient`` and ``shadows`` are not used).
    material : Material, optional
        Default ``Material()`` (Lambertian).
    ambient : (3,) float, optional
        Ambient radiance I_a.
    cfg : RenderConfig, optional
    shadows : lighting.shadows.ShadowScene, optional
        Occluders (world space): every shaded pixel traces one shadow ray per light and
        lights it blocks do not reach it (the ambient and SH terms are not shadowed).
    out : (H, W, 3) float32, C-contiguous, optional
        Where to write the image (for example shared memory another process reads);
        default: a new array.

    Returns
    -------
    RenderResult
        Its ``image`` is ``out`` where given.
    """
    cfg = RenderConfig() if cfg is None else cfg
    material = Material() if material is None else material
    if not isinstance(surfels, Surfels):
        raise TypeError(f"surfels: expected Surfels, got {type(surfels).__name__}")
    if lights is not None and not isinstance(lights, LightSet):
        raise TypeError(f"lights: expected a LightSet or None, got {type(lights).__name__}")
    if not isinstance(cfg, RenderConfig):
        raise TypeError(f"cfg: expected a RenderConfig, got {type(cfg).__name__}")
    if not isinstance(material, Material):
        raise TypeError(f"material: expected a Material, got {type(material).__name__}")
    try:
        K = np.asarray(camera.K, np.float64)
        R = np.asarray(camera.R, np.float64)
        t = np.asarray(camera.t, np.float64).reshape(3)
        w, h = int(camera.width), int(camera.height)
    except AttributeError:
        raise TypeError(
            f"camera: expected a camera with K, R, t, width, height, got {type(camera).__name__}"
        ) from None
    if K.shape != (3, 3) or R.shape != (3, 3) or w <= 0 or h <= 0:
        raise ValueError(
            f"camera: expected K and R of shape (3, 3) and a positive size, got {K.shape}, {R.shape}, {w}x{h}"
        )
    kinv = np.linalg.inv(K)
    bg = np.asarray(cfg.background, np.float32)
    n = len(surfels)
    ewa = cfg.mode == "ewa"
    geom = np.empty((n, _kernels._NG), np.float32)
    box = np.empty((n, 4), np.int32)
    support = cfg.radius_scale * (cfg.ewa_support if ewa else 1.0)
    if n:
        _kernels.splat_setup(
            surfels.positions,
            surfels.normals,
            surfels.radii,
            _NO_AXES if surfels.axes is None else surfels.axes,
            R,
            t,
            K,
            w,
            h,
            float(cfg.near),
            bool(cfg.cull_backfaces),
            float(support),
            float(cfg.prefilter_px) if ewa else 0.0,
            float(cfg.blend_tolerance),
            geom,
            box,
        )
    band = int(cfg.band_rows)
    n_bands = (h + band - 1) // band
    offsets, items = _kernels.bin_rows(box, band, n_bands)
    zbuf = np.full((h, w), np.inf, np.float32)
    tbuf = np.empty((h, w), np.float32)
    if ewa:
        acc = np.zeros((h, w, 8), np.float32)
        _kernels.raster_ewa(
            geom,
            box,
            offsets,
            items,
            band,
            kinv,
            float(cfg.prefilter_px),
            1.0 / (float(cfg.ewa_support) * float(cfg.ewa_support)),
            _weight_table(float(cfg.ewa_sharpness)),
            surfels.albedo,
            zbuf,
            tbuf,
            acc,
        )
        rows = _kernels.row_offsets_acc(acc)
    else:
        ids = np.full((h, w), -1, np.int32)
        rbuf = np.empty((h, w), np.float32)
        _kernels.raster_disc(geom, box, offsets, items, band, kinv, zbuf, rbuf, tbuf, ids)
        rows = _kernels.row_offsets_ids(ids)
    m = int(rows[-1])
    g_n = np.empty((m, 3), np.float32)
    g_v = np.empty((m, 3), np.float32)
    g_a = np.empty((m, 3), np.float32)
    g_d = np.empty(m, np.float32)
    g_i = np.empty(m, np.int64)
    if out is None:
        image = np.empty((h, w, 3), np.float32)
    elif out.shape != (h, w, 3) or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise ValueError(
            f"out: expected a C-contiguous float32 array of shape {(h, w, 3)} to match the camera, got {out.dtype} {out.shape}"
        )
    else:
        image = out
    _kernels.fill_uncovered(image, bg)
    if ewa:
        _kernels.resolve_ewa(acc, kinv, rows, g_n, g_v, g_a, g_d, g_i)
    else:
        _kernels.resolve_disc(ids, zbuf, geom, surfels.albedo, kinv, rows, g_n, g_v, g_a, g_d, g_i)
    if lights is None:
        # unlit (pass-through): the blended albedo is the colour
        if m:
            _kernels.scatter_shaded(g_a, g_i, image)
        return RenderResult(image, g_i, g_a, g_n, g_d)
    shaded = np.empty((m, 3), np.float32)
    if m:
        visibility = None
        if shadows is not None and len(lights):
            # World-space points of the shaded pixels: x_world = R^T (depth K^-1 [u, v, 1] - t).
            u = (g_i % w).astype(np.float64)
            v = (g_i // w).astype(np.float64)
            z = g_d.astype(np.float64)
            p_cam = np.stack([u, v, np.ones_like(u)], axis=1) @ kinv.T * z[:, None]
            p_world = (p_cam - t) @ R
            # Start rays two typical surfel radii off the surface (the discs around a pixel
            # tilt with the surface's curvature and would shadow it at grazing lights), and
            # look for occluders only beyond cfg.shadow_start_radii along them.
            r_typical = float(np.median(surfels.radii))
            visibility = shadows.light_visibility(
                p_world,
                g_n @ R.astype(np.float32),
                lights.directions,
                bias=2.0 * r_typical,
                start=cfg.shadow_start_radii * r_typical,
            )
        if lights.sh is None and lights.glossy is None:
            # point lights only: rotate the few lights into camera space instead of every
            # pixel's normal into the world (SH and glossy terms are kept in world space)
            lights_cam = LightSet(lights.directions @ R.T.astype(np.float32), lights.colors)
            shade(g_n, g_v, g_a, lights_cam, material, ambient, out=shaded, visibility=visibility)
        else:
            Rf = R.astype(np.float32)
            shade(
                g_n @ Rf,
                g_v @ Rf,
                g_a,
                lights,
                material,
                ambient,
                out=shaded,
                visibility=visibility,
            )
        _kernels.scatter_shaded(shaded, g_i, image)
    return RenderResult(image, g_i, g_a, g_n, g_d)


def feather_outline(
    image, mask, width_px: float, background=(0.0, 0.0, 0.0), *, in_place: bool = False
) -> np.ndarray:
    """Fade a rendered object's outline into the background.

    A visual hull holds the object with a margin at its outline (it bulges where the
    camera cones meet past the object's limbs), so its outermost pixels are the least
    certain: they are drawn with coverage ``alpha = clip((d - 1/2) / width_px, 0, 1)``,
    ``d`` the distance of the pixel's centre to the nearest pixel outside ``mask`` (the
    outline lies half a pixel beyond the last pixel centre). The image's edge is not an
    outline: an object the frame cuts keeps its edge there.

    Parameters
    ----------
    image : (H, W, 3) float32
        Rendered linear RGB, ``background`` outside ``mask`` (as the renderer leaves it).
    mask : (H, W) bool
        The pixels the object covers.
    width_px : float
        Width of the fade, pixels (> 0; 0 returns ``image`` as it is).
    background : (3,) float
        Linear RGB behind the object.
    in_place : bool
        Fade ``image`` itself (a C-contiguous float32 array) instead of a copy.

    Returns
    -------
    (H, W, 3) float32
        ``background + alpha (image - background)``: a new array, or ``image`` itself with
        ``in_place`` or when nothing fades.
    """
    import cv2

    if not (np.isfinite(width_px) and width_px >= 0):
        raise ValueError(f"width_px: expected a finite value >= 0, got {width_px}")
    m = np.asarray(mask)
    if m.shape != image.shape[:2]:
        raise ValueError(
            f"mask: expected shape {image.shape[:2]} to match the image, got {m.shape}"
        )
    m = m.astype(bool, copy=False)
    rows = np.flatnonzero(m.any(axis=1))
    if width_px == 0 or not len(rows):
        return image
    cols = np.flatnonzero(m.any(axis=0))
    # the object's box and one uncovered pixel around it (where the image allows): the
    # distances inside it are those of the whole image
    H, W = m.shape
    y0, y1 = max(int(rows[0]) - 1, 0), min(int(rows[-1]) + 2, H)
    x0, x1 = max(int(cols[0]) - 1, 0), min(int(cols[-1]) + 2, W)
    box = m[y0:y1, x0:x1]
    padded = cv2.copyMakeBorder(box.astype(np.uint8), 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=1)
    d = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    alpha = (d - np.float32(0.5)) / np.float32(width_px)
    out = image if in_place else np.array(image, dtype=np.float32)
    bg = np.asarray(background, np.float32)
    _kernels.fade_outline(out, np.ascontiguousarray(box), alpha, y0, x0, bg)
    return out
