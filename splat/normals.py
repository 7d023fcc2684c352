"""Normals from a depth map: the paper's two fast methods (§2.2), cross products, FALS, PCA.

Every method returns camera-space unit normals (OpenCV axes: x right, y down, z forward)
that face the camera (``n . p < 0`` for the pixel's point ``p``).

The paper's methods, as DESIGN.md restates them, for the 3x3 neighbourhood 1..9 (4, 6 left
and right of the centre 5; 2, 8 above and below):

- (a) *height difference*: the chord from 4 to 6 (and 2 to 8), moved to pass through 5,
  makes the angle ``atan(dz)`` with the horizontal, ``dz = (z6 - z4) / 2``. The printed
  ``z6' = z6 - dz`` gives ``z6' - z5 = (z4 + z6) / 2 - z5``, a second difference that is zero
  on every plane (every plane would get the normal (0, 0, 1)); the chord moved through 5 has
  ``z6' - z5 = dz``, which is what is computed.
- (b) *angles*: ``alpha, beta`` the angles of the one-sided segments 5-4 and 5-6. The
  printed ``theta = (pi - alpha - beta) / 2`` is half the angle between the two segments;
  the normal bisects it, at ``(pi - alpha - beta) / 2 + beta`` from the horizontal, so the
  slope angle used is the mean of the two one-sided slope angles. (The printed
  ``alpha' = atan(z2 - z8)`` is taken as ``atan(z2 - z5)``, as DESIGN.md notes.)

Both need their height differences in the units of the pixel pitch: a depth difference
``dz`` (metres) over one pixel at depth ``z`` is a slope ``dz / (z / f)``. With the slope
angles ``psi_x, psi_y`` (theta = pi/2 - psi_x, phi = pi/2 + psi_y; signs flipped because our
depth grows away from the viewer and our y points down) the normal is
``(sin psi_x cos psi_y, sin psi_y cos psi_x, -cos psi_x cos psi_y)`` — the exact normal of
the two slopes. The paper's printed ``N = (cos theta, cos phi, sin theta sin phi)`` drops the
``cos`` factors of the first two components (``combine="paper"``; 8.7 deg off for two 45 deg
slopes). A perspective camera adds one more term: off-axis the footprint is not a height
field over the image plane, and ``n_z`` gains ``-(n_x r_x + n_y r_y)`` for the pixel's ray
``r = (r_x, r_y, 1)`` (``perspective=True``; exact for a plane). The trigonometry comes from
precomputed tables (nearest entry; 4097 entries: < 0.03 deg per lookup), as in the paper.

At the silhouette a missing neighbour gives a one-sided difference; where both neighbours
of an axis are present but their one-sided differences disagree by more than
``discontinuity`` footprints (one surface in front of another), the smaller one is used.
A one-sided chord is the slope half a pixel inward, and toward a silhouette a surface
turns fast: on a limb 14 px across, the chord of the outermost pixel is 8 deg flatter than
its normal. Where the pixel beyond the neighbour continues the surface, the one-sided
difference is of second order instead (``edge_order=2``, as ``numpy.gradient``'s),
``1.5 (z - z1) - 0.5 (z1 - z2)``, which takes off about 40 % of that error (a sphere's
outermost ring: 6.0 -> 3.6 deg); the chord and this difference are both exact on a plane.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from . import _kernels
from .lowpass import check_depth_mask

NORMAL_METHODS = ("height", "angle", "cross", "fals", "pca")


@dataclass(frozen=True)
class NormalConfig:
    """Settings of :func:`estimate_normals`.

    Attributes
    ----------
    method : str
        ``"height"`` (the paper's (a)), ``"angle"`` (the paper's (b)), ``"cross"`` (cross
        product of back-projected neighbour differences; the default — exact for planes, the
        fastest), ``"fals"`` (OpenCV ``RgbdNormals`` FALS, least squares over a window),
        ``"pca"`` (open3d's PCA over k nearest points).
    combine : str
        height/angle: ``"exact"`` (default) or ``"paper"`` (the printed N; see module doc).
    perspective : bool
        height/angle: add the perspective term (default True).
    table_size : int
        height/angle: entries of the atan and sin/cos tables (default 4097: odd, so that 0
        is an entry and a fronto-parallel plane comes out exact).
    discontinuity : float
        height/angle/cross: one-sided differences that disagree by more than this many
        pixel footprints mark a depth edge (default 4: a surface at 76 deg against its
        neighbour).
    edge_order : int
        height/angle/cross: order of the one-sided differences at silhouettes and depth
        edges, 1 (the chord to the neighbour) or 2 (default; where the next pixel
        continues the surface; see the module doc).
    smooth : bool
        Every method: after the estimate, each normal becomes the unit mean of its own and
        its 3x3 window's point-symmetric pairs that lie inside and on its surface (weights
        of a Gaussian of 1 pixel). Default True: on the synthetic humanoid's noisy depth
        the mean error drops by 0.15 deg, most of it along the silhouette, where the
        depth's low-pass has pairs along the outline only and the one-sided differences
        keep their noise.
    smooth_step : float
        Metres; a pair whose second difference ``|z_a + z_b - 2 z|`` exceeds it lies across
        a depth edge and is left out. Default 0.01: a step between a limb and the body is
        centimetres, a surface's own second difference over one pixel (zero for a plane in
        an orthographic view) millimetres or less except near grazing.
    window : int
        fals: window size, 3, 5 or 7 (default 5).
    knn : int
        pca: neighbours per point (default 16).
    """

    method: str = "cross"
    combine: str = "exact"
    perspective: bool = True
    table_size: int = 4097
    discontinuity: float = 4.0
    edge_order: int = 2
    smooth: bool = True
    smooth_step: float = 0.01
    window: int = 5
    knn: int = 16

    def __post_init__(self):
        if self.method not in NORMAL_METHODS:
            raise ValueError(
                f"NormalConfig.method: expected one of {NORMAL_METHODS}, got {self.method!r}"
            )
        if self.combine not in ("exact", "paper"):
            raise ValueError(
                f"NormalConfig.combine: expected 'exact' or 'paper', got {self.combine!r}"
            )
        if int(self.table_size) != self.table_size or self.table_size < 16:
            raise ValueError(
                f"NormalConfig.table_size: expected an integer >= 16, got {self.table_size}"
            )
        if not (np.isfinite(self.discontinuity) and self.discontinuity > 0):
            raise ValueError(
                f"NormalConfig.discontinuity: expected a finite value > 0, got {self.discontinuity}"
            )
        if self.edge_order not in (1, 2):
            raise ValueError(f"NormalConfig.edge_order: expected 1 or 2, got {self.edge_order}")
        if not (np.isfinite(self.smooth_step) and self.smooth_step > 0):
            raise ValueError(
                f"NormalConfig.smooth_step: expected a finite value > 0, got {self.smooth_step}"
            )
        if self.window not in (3, 5, 7):
            raise ValueError(f"NormalConfig.window: expected 3, 5 or 7, got {self.window}")
        if int(self.knn) != self.knn or self.knn < 3:
            raise ValueError(f"NormalConfig.knn: expected an integer >= 3, got {self.knn}")


@dataclass(frozen=True, eq=False)
class NormalMap:
    """Per-pixel normals of a depth map.

    Attributes
    ----------
    normals : (H, W, 3) float32
        Camera-space unit normals facing the camera where ``mask``; zeros elsewhere.
    mask : (H, W) bool
        Pixels with a normal (the depth's mask).
    method : str
        The method that made them.
    """

    normals: np.ndarray
    mask: np.ndarray
    method: str


@functools.cache
def trig_tables(size: int) -> tuple[np.ndarray, np.ndarray]:
    """The tables of the paper's methods.

    Returns
    -------
    atan_tab : (size,) float32
        ``atan(u / (1 - |u|))`` at ``u = -1 + 2 k / (size - 1)`` (covers every slope).
    sc_tab : (size, 2) float32
        ``sin psi, cos psi`` at ``psi = -pi/2 + pi k / (size - 1)``.
    """
    u = np.linspace(-1.0, 1.0, size)
    with np.errstate(divide="ignore"):
        s = u / (1.0 - np.abs(u))
    atan_tab = np.arctan(s).astype(np.float32)
    psi = np.linspace(-np.pi / 2, np.pi / 2, size)
    sc_tab = np.stack([np.sin(psi), np.cos(psi)], axis=1).astype(np.float32)
    for a in (atan_tab, sc_tab):
        a.setflags(write=False)
    return atan_tab, sc_tab


def estimate_normals(depth, mask, camera, cfg: NormalConfig | None = None) -> NormalMap:
    """Camera-space unit normals of a depth map, facing the camera.

    Parameters
    ----------
    depth : (H, W) float
        Metres along +z, finite and > 0 inside ``mask`` (usually low-pass filtered first:
        :func:`splat.lowpass.lowpass_depth`).
    mask : (H, W) bool
    camera : camera-like
        ``K`` (3, 3) and ``width``, ``height`` equal to the maps' size (``hull.Camera``).
    cfg : NormalConfig, optional

    Returns
    -------
    NormalMap
    """
    cfg = NormalConfig() if cfg is None else cfg
    if not isinstance(cfg, NormalConfig):
        raise TypeError(f"cfg: expected a NormalConfig, got {type(cfg).__name__}")
    d, m = check_depth_mask(depth, mask, camera)
    K = np.asarray(camera.K, np.float64)
    out = np.empty(d.shape + (3,), np.float32)
    if cfg.method in ("height", "angle", "cross"):
        code = {
            "height": _kernels.METHOD_HEIGHT,
            "angle": _kernels.METHOD_ANGLE,
            "cross": _kernels.METHOD_CROSS,
        }[cfg.method]
        atan_tab, sc_tab = trig_tables(int(cfg.table_size))
        _kernels.normals_grid(
            d,
            m,
            np.linalg.inv(K),
            code,
            cfg.combine == "paper",
            bool(cfg.perspective),
            np.float32(cfg.discontinuity),
            int(cfg.edge_order),
            atan_tab,
            sc_tab,
            out,
        )
    elif cfg.method == "fals":
        out = _fals(d, m, K, cfg.window, cfg.discontinuity)
    else:
        out = _pca(d, m, K, cfg.knn)
    if cfg.smooth:
        smooth = np.empty_like(out)
        _kernels.symmetric_normal_mean(out, d, m, np.float32(cfg.smooth_step), smooth)
        out = smooth
    return NormalMap(out, m, cfg.method)


@functools.lru_cache(maxsize=8)
def _fals_object(h: int, w: int, k_bytes: bytes, window: int):
    import cv2

    K = np.frombuffer(k_bytes, np.float64).reshape(3, 3).astype(np.float32)
    return cv2.RgbdNormals_create(
        h, w, cv2.CV_32F, K, window, 50.0, cv2.RgbdNormals_RGBD_NORMALS_METHOD_FALS
    )


def _fals(d, m, K, window, discontinuity):
    """OpenCV FALS (Badino et al. 2011) through ``cv2.RgbdNormals`` and ``cv2.depthTo3d``.

    Outside pixels are NaN, so they take no part; any pixel FALS leaves undefined (NaN) gets
    the cross-product normal.
    """
    import cv2

    h, w = d.shape
    pts = cv2.depthTo3d(np.where(m, d, np.float32(np.nan)), K.astype(np.float32))
    est = _fals_object(h, w, K.tobytes(), window)
    n = est.apply(pts)[..., :3]
    # FALS fits one plane to the whole window: empty pixels are not left out (on a plane cut
    # by a square mask, 16 deg mean within the window's reach of the cut, 0.13 deg inside),
    # nor is a depth edge (one limb before another). Where the window is not all inside the
    # mask, or holds a depth edge (a second difference of more than ``discontinuity``
    # footprints, as the cross product's test), the cross product's normal.
    # (each axis's footprint as normals_grid takes it: depth over that axis's focal length)
    ok = m.copy()
    dd = np.where(m, d, np.float32(np.nan))
    thr = discontinuity * np.abs(dd)
    with np.errstate(invalid="ignore"):
        sx = np.abs(dd[:, 2:] - 2 * dd[:, 1:-1] + dd[:, :-2])
        sy = np.abs(dd[2:, :] - 2 * dd[1:-1, :] + dd[:-2, :])
        ok[:, 1:-1] &= ~(sx > thr[:, 1:-1] / abs(K[0, 0]))
        ok[1:-1, :] &= ~(sy > thr[1:-1, :] / abs(K[1, 1]))
    box = np.ones((window, window), np.uint8)
    ok = cv2.erode(ok.astype(np.uint8), box, borderValue=0).astype(bool)
    n[~ok] = np.nan
    return _finish(n, d, m, K)


def _pca(d, m, K, knn):
    """open3d's ``estimate_normals`` (PCA of the k nearest points), oriented to the camera."""
    from hullsplat.lighting._optional import import_open3d

    o3d = import_open3d()
    h, w = d.shape
    ys, xs = np.nonzero(m)
    z = d[ys, xs].astype(np.float64)
    Kinv = np.linalg.inv(K)
    pts = np.stack(
        [
            z * (Kinv[0, 0] * xs + Kinv[0, 1] * ys + Kinv[0, 2]),
            z * (Kinv[1, 1] * ys + Kinv[1, 2]),
            z,
        ],
        axis=1,
    )
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=int(knn)))
    nrm = np.asarray(pc.normals)
    flip = np.einsum("ij,ij->i", nrm, pts) > 0
    nrm[flip] *= -1
    n = np.full((h, w, 3), np.nan, np.float32)
    n[ys, xs] = nrm
    return _finish(n, d, m, K)


def _length(n):
    """(H, W) float32 length of (H, W, 3) vectors, summed in the order np.linalg.norm sums."""
    return np.sqrt(n[..., 0] * n[..., 0] + n[..., 1] * n[..., 1] + n[..., 2] * n[..., 2])


def _finish(n, d, m, K):
    """Unit, camera-facing normals inside ``m``, zeros outside; undefined ones by cross product.

    Whole-image array operations (no boolean indexing: on a 512x512 view it took 60 ms)."""
    inside = m[..., None]
    n = np.where(inside, n, np.float32(0.0)).astype(np.float32)
    length = _length(n)
    bad = m & ~(np.isfinite(length) & (length > 1e-6))
    if bad.any():
        fallback = estimate_normals(
            d, m, _SizedK(K, d.shape), NormalConfig(method="cross", smooth=False)
        ).normals
        n = np.where(bad[..., None], fallback, n)
        length = _length(n)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.where(inside, n / length[..., None], np.float32(0.0))
    Kinv = np.linalg.inv(K)
    ys = np.arange(d.shape[0], dtype=np.float64)[:, None]
    xs = np.arange(d.shape[1], dtype=np.float64)[None, :]
    rx = Kinv[0, 0] * xs + Kinv[0, 1] * ys + Kinv[0, 2]
    ry = Kinv[1, 1] * ys + Kinv[1, 2]
    away = m & (n[..., 0] * rx + n[..., 1] * ry + n[..., 2] > 0)
    return np.ascontiguousarray(np.where(away[..., None], -n, n), dtype=np.float32)


@dataclass(frozen=True, eq=False)
class _SizedK:
    """The camera-like (K, width, height) the fallback needs."""

    K: np.ndarray
    shape: tuple[int, int]

    @property
    def width(self) -> int:
        return self.shape[1]

    @property
    def height(self) -> int:
        return self.shape[0]
