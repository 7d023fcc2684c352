"""Off-screen capture with pyrender (headless EGL) and exact ground truth for the virtual view.

Per camera two rasterisations of the same posed scene:

- **colour**: flat, unlit albedo (what a texture map holds), with pyrender's 4x
  multisampling giving anti-aliased edges against a black background;
- **mask** (and rasterised depth): pyrender's segmentation pass, which turns
  multisampling off, so every pixel is decided at its centre (hullsplat's pixel
  convention). The depth buffer pyrender resolves from a multisampled pass keeps one
  sample that is not at the pixel centre (Mesa: 1/8 pixel left, 3/8 down), so masks are
  never taken from the colour pass.

That pass culls back faces whatever the material says, so the mesh is uploaded with each
triangle twice, once per winding, and culling keeps exactly the copy that faces the
camera: open and inconsistently wound meshes (pyvista's) render from both sides, in both
passes. The posed parts go to pyrender as one mesh per frame: pyrender's cost per node
and render (Python-side uniform setting) far outweighs uploading the vertices once a frame.

The ground truth of the virtual view uses the same mask pass (so a virtual view placed on
a capture camera reproduces that camera's silhouette exactly) and then ray-casts each mask
pixel's centre with Embree: depth along camera z, barycentric interpolation of the vertex
normals and of the vertex albedo, all in float. Each rigid part keeps its own Embree scene
(built once) and the rays are moved into the part's frame instead.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from hullsplat.hull.camera import Camera
from hullsplat.hull.dataset import srgb_to_linear

from .scenes import SceneModel

ZNEAR, ZFAR = 0.05, 100.0

_RENDERER = None


def _pyrender():
    """Import pyrender, choosing headless EGL first unless the user chose a platform."""
    if "PYOPENGL_PLATFORM" not in os.environ:
        os.environ["PYOPENGL_PLATFORM"] = "egl"
    import pyrender

    return pyrender


def renderer(width: int, height: int):
    """The process's one ``pyrender.OffscreenRenderer``, resized to ``width`` x ``height``."""
    global _RENDERER
    pr = _pyrender()
    if _RENDERER is None:
        _RENDERER = pr.OffscreenRenderer(width, height)
    _RENDERER.viewport_width = width
    _RENDERER.viewport_height = height
    return _RENDERER


def _pyrender_camera(pr, camera: Camera):
    """pyrender intrinsics for ``camera`` (pyrender measures from the pixel corner: +0.5)."""
    if abs(camera.K[0, 1]) > 1e-12:
        raise ValueError(f"camera: pyrender has no skew, got K[0,1]={camera.K[0, 1]}")
    return pr.IntrinsicsCamera(
        camera.fx, camera.fy, camera.cx + 0.5, camera.cy + 0.5, znear=ZNEAR, zfar=ZFAR
    )


@dataclass(frozen=True, eq=False)
class CaptureImage:
    """One camera's capture.

    Attributes
    ----------
    color : (H, W, 3) uint8
        sRGB albedo under even white light (anti-aliased; black background).
    mask : (H, W) bool
        Silhouette: True where the pixel centre sees the object.
    depth : (H, W) float32
        Rasterised depth along camera z, metres (24-bit depth buffer); 0 outside the mask.
    """

    color: np.ndarray
    mask: np.ndarray
    depth: np.ndarray


class SceneRenderer:
    """pyrender state for one :class:`SceneModel`: a scene with a camera node and the posed mesh.

    :meth:`set_poses` replaces the mesh node with the parts posed for a frame;
    :meth:`capture` and :meth:`mask` render it through the process's one off-screen renderer,
    each camera through the window of its image that the object can cover (pixel centres
    keep their place: the cropped camera moves the principal point by whole pixels).
    """

    def __init__(self, model: SceneModel):
        pr = _pyrender()
        self._pr = pr
        self.model = model
        self.scene = pr.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[0.0, 0.0, 0.0])
        self._cam_node = self.scene.add(
            pr.IntrinsicsCamera(1.0, 1.0, 0.0, 0.0, znear=ZNEAR, zfar=ZFAR), pose=np.eye(4)
        )
        faces = np.concatenate(
            [p.faces + o for p, o in zip(model.parts, _offsets(model), strict=True)]
        )
        # Back-face culling stays on (the segmentation pass forces it): each triangle goes
        # in twice, once per winding, and the copy facing the camera is drawn.
        self._faces = np.ascontiguousarray(np.concatenate([faces, faces[:, ::-1]]), dtype=np.int32)
        self._colors = np.concatenate([p.colors for p in model.parts])
        self._material = pr.MetallicRoughnessMaterial(
            baseColorFactor=[1.0, 1.0, 1.0, 1.0], doubleSided=False, alphaMode="OPAQUE"
        )
        self._mesh_node = None
        self._seg = {}
        self._verts = None

    def set_poses(self, poses: np.ndarray) -> None:
        """Show the parts posed by ``poses`` (P, 4, 4) part-to-world."""
        pr = self._pr
        verts = np.concatenate(
            [
                p.vertices @ m[:3, :3].T + m[:3, 3]
                for p, m in zip(self.model.parts, poses, strict=True)
            ]
        )
        prim = pr.Primitive(
            positions=verts.astype(np.float32),
            color_0=self._colors,
            indices=self._faces,
            material=self._material,
        )
        if self._mesh_node is not None:
            self.scene.remove_node(self._mesh_node)
        self._mesh_node = self.scene.add(pr.Mesh([prim]))
        self._seg = {self._mesh_node: 255}
        self._verts = verts

    def window(self, camera: Camera) -> tuple[int, int, int, int] | None:
        """``(x0, y0, width, height)``: the part of the image the posed object can cover (its
        projected vertices plus 2 pixels), or None when that is empty. Only this window is
        rasterised; the pixels outside are background."""
        if self._mesh_node is None:
            raise ValueError("SceneRenderer: call set_poses before rendering")
        uv, _, valid = camera.project(self._verts)
        if not valid.all():
            return (0, 0, camera.width, camera.height)  # partly behind the camera: no shortcut
        x0 = max(int(np.floor(uv[:, 0].min())) - 2, 0)
        y0 = max(int(np.floor(uv[:, 1].min())) - 2, 0)
        x1 = min(int(np.ceil(uv[:, 0].max())) + 3, camera.width)
        y1 = min(int(np.ceil(uv[:, 1].max())) + 3, camera.height)
        if x1 <= x0 or y1 <= y0:
            return None
        return (x0, y0, x1 - x0, y1 - y0)

    def _render(self, camera: Camera, window, flags, **kw):
        """Colour (H, W, 3) uint8 and depth (H, W) float32 of the full image, rendering
        only ``window``."""
        color = np.zeros((camera.height, camera.width, 3), np.uint8)
        depth = np.zeros((camera.height, camera.width), np.float32)
        if window is None:
            return color, depth
        x0, y0, w, h = window
        sub = camera.cropped(x0, y0, w, h)
        self._cam_node.camera = _pyrender_camera(self._pr, sub)
        self.scene.set_pose(self._cam_node, sub.to_opengl_c2w())
        c, d = renderer(w, h).render(self.scene, flags=flags, **kw)
        color[y0 : y0 + h, x0 : x0 + w] = c[..., :3]
        depth[y0 : y0 + h, x0 : x0 + w] = d
        return color, depth

    def mask(self, camera: Camera, window=None) -> tuple[np.ndarray, np.ndarray]:
        """Silhouette decided at pixel centres.

        Returns
        -------
        mask : (H, W) bool
            True where the pixel centre sees the object.
        depth : (H, W) float32
            Rasterised depth along camera z, metres (0 = background).
        """
        window = self.window(camera) if window is None else window
        _, depth = self._render(camera, window, self._pr.RenderFlags.SEG, seg_node_map=self._seg)
        return depth > 0, depth

    def capture(self, camera: Camera) -> CaptureImage:
        """The colour image and silhouette ``camera`` records of the posed scene."""
        window = self.window(camera)
        color, _ = self._render(camera, window, self._pr.RenderFlags.FLAT)
        mask, depth = self.mask(camera, window)
        return CaptureImage(color, mask, depth)


def _offsets(model: SceneModel) -> list[int]:
    """Index of each part's first vertex in the concatenated mesh."""
    sizes = [len(p.vertices) for p in model.parts]
    return [int(x) for x in np.concatenate([[0], np.cumsum(sizes)[:-1]])]


# -------------------------------------------------------------- ground truth
@dataclass(frozen=True, eq=False)
class GroundTruth:
    """Ground truth of one view.

    Attributes
    ----------
    depth : (H, W) float32
        Metres along camera z; NaN outside ``mask``.
    normal : (H, W, 3) float32
        Camera-space unit normals (OpenCV axes), on the camera's side of the surface; NaN
        outside ``mask``.
    albedo : (H, W, 3) float32
        Linear RGB albedo; 0 outside ``mask``.
    mask : (H, W) bool
        The silhouette, from the same rasterisation as the capture masks.
    filled : int
        Mask pixels whose centre ray grazed past the mesh (the rasteriser and the ray
        caster disagree at an edge); they take their nearest ray-cast neighbour's values.
    """

    depth: np.ndarray
    normal: np.ndarray
    albedo: np.ndarray
    mask: np.ndarray
    filled: int


class PartTracer:
    """Embree ray casting of a posed :class:`SceneModel`, one cached scene per rigid part."""

    def __init__(self, model: SceneModel):
        from embreex import rtcore, rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.model = model
        self._device = rtcore.EmbreeDevice()
        self._scenes = []
        self._spheres = []
        self._face_offsets = []
        offset = 0
        for part in model.parts:
            scene = rtcore_scene.EmbreeScene(self._device)
            TriangleMesh(
                scene,
                np.ascontiguousarray(part.vertices, dtype=np.float32),
                np.ascontiguousarray(part.faces, dtype=np.int32),
            )
            self._scenes.append(scene)
            lo, hi = part.vertices.min(axis=0), part.vertices.max(axis=0)
            centre = (lo + hi) / 2
            radius = float(np.linalg.norm(part.vertices - centre, axis=1).max()) * 1.001 + 1e-6
            self._spheres.append((centre, radius))
            self._face_offsets.append(offset)
            offset += len(part.faces)

    def cast(self, poses: np.ndarray, origin, directions: np.ndarray):
        """First hits of rays from one origin.

        Parameters
        ----------
        poses : (P, 4, 4) float
            Part-to-world transforms (rigid).
        origin : (3,) float
            Ray origin, world, metres.
        directions : (N, 3) float
            Unit world directions.

        Returns
        -------
        t : (N,) float64
            Distance to the first hit, metres (inf where none).
        face : (N,) int64
            Index of the face hit in :meth:`SceneModel.world_mesh` order (-1 where none).
        bary : (N, 3) float64
            Barycentric weights of that face's three vertices at the hit.
        """
        d = np.asarray(directions, dtype=np.float64)
        n = len(d)
        best = np.full(n, np.inf)
        face = np.full(n, -1, np.int64)
        uv = np.zeros((n, 2))
        o = np.asarray(origin, dtype=np.float64)
        for scene, (centre, radius), f0, pose in zip(
            self._scenes, self._spheres, self._face_offsets, poses, strict=True
        ):
            rot, tr = pose[:3, :3], pose[:3, 3]
            o_local = rot.T @ (o - tr)
            d_local = d @ rot  # R^T d for each row
            # Only the rays that pass the part's bounding sphere go to Embree.
            oc = o_local - centre
            b = d_local @ oc
            near = b * b - (oc @ oc - radius * radius) >= 0
            idx = np.flatnonzero(near)
            if idx.size == 0:
                continue
            origins = np.broadcast_to(o_local.astype(np.float32), (idx.size, 3)).copy()
            res = scene.run(origins, np.ascontiguousarray(d_local[idx], dtype=np.float32), output=1)
            hit = np.asarray(res["geomID"]) >= 0
            t = np.asarray(res["tfar"], dtype=np.float64)
            closer = hit & (t < best[idx])
            sel = idx[closer]
            best[sel] = t[closer]
            face[sel] = np.asarray(res["primID"], np.int64)[closer] + f0
            uv[sel, 0] = np.asarray(res["u"], np.float64)[closer]
            uv[sel, 1] = np.asarray(res["v"], np.float64)[closer]
        bary = np.stack([1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
        return best, face, bary


def ground_truth(
    model: SceneModel, tracer: PartTracer, poses: np.ndarray, camera: Camera, mask: np.ndarray
) -> GroundTruth:
    """Depth, normals and albedo at every mask pixel of ``camera``.

    Parameters
    ----------
    model : SceneModel
    tracer : PartTracer
        Of ``model``.
    poses : (P, 4, 4) float
        The frame's part poses.
    camera : Camera
    mask : (H, W) bool
        The rasterised silhouette (:meth:`SceneRenderer.mask`).
    """
    from scipy import ndimage

    mesh = model.world_mesh(poses)
    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    origin, dirs = camera.pixel_rays(np.stack([xs, ys], axis=1).astype(np.float64))
    t, face, bary = tracer.cast(poses, origin, dirs)
    hit = face >= 0
    fidx = mesh.faces[np.where(hit, face, 0)]

    n = np.einsum("nk,nkd->nd", bary, mesh.normals[fidx])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    tri = mesh.vertices[fidx]
    ng = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    # Put the normal on the camera's side of the face hit, whatever the winding:
    # flip it when it lies on the same side of the face plane as the ray direction.
    flip = np.einsum("nd,nd->n", ng, n) * np.einsum("nd,nd->n", ng, dirs) > 0
    n[flip] *= -1
    srgb = np.einsum("nk,nkd->nd", bary, mesh.colors[fidx].astype(np.float64))
    albedo = srgb_to_linear(np.clip(srgb, 0.0, 255.0))

    depth_px = np.where(hit, t, 0.0) * (dirs @ camera.R[2])
    normal_cam = n @ camera.R.T

    depth = np.full((h, w), np.nan, np.float32)
    normal = np.full((h, w, 3), np.nan, np.float32)
    alb = np.zeros((h, w, 3), np.float32)
    depth[ys[hit], xs[hit]] = depth_px[hit]
    normal[ys[hit], xs[hit]] = normal_cam[hit]
    alb[ys[hit], xs[hit]] = albedo[hit]
    filled = int((~hit).sum())
    if filled:
        if not hit.any():
            raise ValueError("ground truth: no ray through the mask hit the mesh")
        unknown = np.ones((h, w), bool)
        unknown[ys[hit], xs[hit]] = False
        _, (iy, ix) = ndimage.distance_transform_edt(unknown, return_indices=True)
        my, mx = ys[~hit], xs[~hit]
        depth[my, mx] = depth[iy[my, mx], ix[my, mx]]
        normal[my, mx] = normal[iy[my, mx], ix[my, mx]]
        alb[my, mx] = alb[iy[my, mx], ix[my, mx]]
    return GroundTruth(depth, normal, alb, mask.copy(), filled)
