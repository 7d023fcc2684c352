"""pyrender capture and the ray-cast ground truth against analytic shapes."""

import numpy as np
import pytest
from hullsplat.datasets_synth.capture import PartTracer, SceneRenderer, ground_truth
from hullsplat.datasets_synth.recipe import MotionSpec, SceneSpec
from hullsplat.datasets_synth.scenes import build_scene
from hullsplat.hull.camera import Camera

STILL = MotionSpec(spin_deg_per_s=0.0, bob_m=0.0)


def _sphere(detail):
    model = build_scene(SceneSpec(kind="sphere", size_m=1.0, detail=detail), STILL)
    scene = SceneRenderer(model)
    poses = model.poses(0.0)
    scene.set_poses(poses)
    return model, scene, poses


def test_silhouette_is_centred_on_the_principal_point():
    """Pixel centres at integers: a sphere on the optical axis has its mask centroid at
    (cx, cy). A half-pixel slip between conventions would move it by 0.5."""
    _, scene, _ = _sphere(3)
    for w, h in ((128, 128), (101, 80)):
        cam = Camera.look_at([0.4, 0.3, 3.0], [0, 0, 0], width=w, height=h, fov_y_deg=40)
        mask, _ = scene.mask(cam)
        ys, xs = np.nonzero(mask)
        # The icosphere is symmetric to within its facets: 0.02 px is well above what
        # was measured (2e-4 px) and far below the 0.5 px of a convention error.
        assert abs(xs.mean() - cam.cx) < 0.02 and abs(ys.mean() - cam.cy) < 0.02


def test_ground_truth_of_a_sphere_matches_the_analytic_sphere():
    model, scene, poses = _sphere(5)
    cam = Camera.look_at([1.2, 0.8, 2.4], [0, 0, 0], width=128, height=128, fov_y_deg=40)
    mask, raster_depth = scene.mask(cam)
    gt = ground_truth(model, PartTracer(model), poses, cam, mask)
    assert np.array_equal(gt.mask, mask) and gt.filled <= 2
    origin, d = cam.pixel_rays()
    d = d[mask]
    b = d @ origin
    disc = b * b - (origin @ origin - 0.25)
    assert (disc > 0).all()  # every mask pixel sees the true sphere as well
    p = origin + (-b - np.sqrt(disc))[:, None] * d
    n_true = (p / 0.5) @ cam.R.T
    z_true = (p @ cam.R.T + cam.t)[:, 2]
    angle = np.degrees(np.arccos(np.clip(np.sum(n_true * gt.normal[mask], axis=1), -1, 1)))
    dz = np.abs(z_true - gt.depth[mask])
    # The mesh is a 40962-vertex icosphere (edges of about 1 deg): its flat facets lie up
    # to about 3e-5 m inside the 0.5 m sphere, more as seen at grazing pixels. Measured:
    # normal median 0.005 deg, max 0.24 deg; depth median 3e-5 m, max 2e-3 m (silhouette).
    assert np.median(angle) < 0.02 and angle.max() < 0.5
    assert np.median(dz) < 1e-4 and dz.max() < 5e-3
    # The normals face the camera.
    assert (np.sum(gt.normal[mask] * (d @ cam.R.T), axis=1) < 0).all()
    # The rasterised depth (24-bit buffer) agrees with the ray-cast depth: measured 6e-5 m.
    assert np.abs(raster_depth[mask] - gt.depth[mask]).max() < 5e-4


def test_masks_are_decided_at_pixel_centres():
    model = build_scene(SceneSpec(kind="humanoid", detail=2), MotionSpec())
    scene, tracer = SceneRenderer(model), PartTracer(model)
    poses = model.poses(0.7)
    scene.set_poses(poses)
    cam = Camera.look_at([2.0, 1.5, 3.0], [0, 0.9, 0.3], width=128, height=128, fov_y_deg=45)
    mask, _ = scene.mask(cam)
    origin, d = cam.pixel_rays()
    _, face, _ = tracer.cast(poses, origin, d.reshape(-1, 3))
    hit = (face >= 0).reshape(mask.shape)
    # Rasteriser and ray caster disagree only where an edge passes within float32
    # rounding of a pixel centre: measured 31 in 648k mask pixels at 512x512.
    assert (mask ^ hit).sum() <= max(3, mask.sum() // 500)
    shot = scene.capture(cam)
    assert np.array_equal(shot.mask, mask)
    assert shot.color[mask].std() > 20  # textured
    # Colour only appears on or next to the silhouette (anti-aliased edges).
    from scipy import ndimage

    assert shot.color[~ndimage.binary_dilation(mask)].max() == 0


@pytest.mark.parametrize("eye", [[0.0, 2.0, 0.01], [0.0, -2.0, 0.01]])
def test_open_meshes_render_and_face_the_camera_from_both_sides(eye):
    model = build_scene(SceneSpec(kind="pyvista", pyvista_mesh="airplane"), STILL)
    scene, tracer = SceneRenderer(model), PartTracer(model)
    poses = model.poses(0.0)
    scene.set_poses(poses)
    cam = Camera.look_at(eye, [0, 0, 0], up=(0, 0, 1), width=96, height=96, fov_y_deg=40)
    mask, _ = scene.mask(cam)
    assert mask.sum() > 200
    gt = ground_truth(model, tracer, poses, cam, mask)
    rays = cam.camera_rays()[mask]
    assert (np.sum(gt.normal[mask] * rays, axis=1) <= 0).mean() > 0.99
