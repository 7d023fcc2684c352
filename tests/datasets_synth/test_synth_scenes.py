"""Procedural scenes: shapes, sizes, normals, albedo, animation."""

import numpy as np
import pytest
from hullsplat.datasets_synth.recipe import PYVISTA_MESHES, MotionSpec, SceneSpec
from hullsplat.datasets_synth.scenes import build_scene, humanoid_joint_angles, tapered_capsule


def _humanoid(**motion):
    return build_scene(SceneSpec(kind="humanoid", detail=2), MotionSpec(**motion))


def test_humanoid_is_about_1_75_m_tall_standing_on_the_ground():
    model = _humanoid(wave_period_s=1000.0)  # arm down at t = 0
    lo, hi = model.bounds([0.0])
    assert -0.01 < lo[1] < 0.03  # feet on y = 0
    assert 1.65 < hi[1] - lo[1] < 1.80
    names = {p.name for p in model.parts}
    for part in ("torso", "head", "left_upper_arm", "right_forearm", "left_thigh", "right_shin"):
        assert part in names


def test_humanoid_pose_changes_between_frames():
    model = _humanoid()
    a = model.world_mesh(model.poses(0.0)).vertices
    b = model.world_mesh(model.poses(0.25)).vertices
    moved = np.linalg.norm(a - b, axis=1)
    assert moved.max() > 0.1  # limbs swing by decimetres in a quarter second
    # The articulation is not one rigid motion: the parts move relative to each other.
    pa, pb = model.poses(0.0), model.poses(0.25)
    rel = [np.linalg.inv(pa[0]) @ pa[k] - np.linalg.inv(pb[0]) @ pb[k] for k in range(len(pa))]
    assert max(np.abs(r).max() for r in rel) > 0.1


def test_humanoid_walks_turns_and_waves():
    motion = MotionSpec(walk_radius_m=0.3, lap_s=8.0, wave_period_s=4.0)
    model = build_scene(SceneSpec(kind="humanoid", detail=1), motion)
    names = [p.name for p in model.parts]
    hand = names.index("right_hand")
    head = names.index("head")
    # Walks: the body moves along a circle of radius 0.3 m; turns: its heading follows it.
    p0, p2 = model.poses(0.0), model.poses(2.0)  # a quarter lap
    np.testing.assert_allclose(np.linalg.norm(p0[0][[0, 2], 3]), 0.3, atol=1e-9)
    assert np.linalg.norm(p0[0][:3, 3] - p2[0][:3, 3]) > 0.3
    assert humanoid_joint_angles(motion, 2.0)["heading"] == pytest.approx(np.pi / 2)
    forward0, forward2 = p0[0][:3, 2], p2[0][:3, 2]
    assert abs(forward0 @ forward2) < 1e-6  # turned by 90 degrees
    # Waves: at half the wave period the right hand is above the head; at 0 it hangs low.
    assert model.poses(2.0)[hand][1, 3] > model.poses(2.0)[head][1, 3]
    assert model.poses(0.0)[hand][1, 3] < 1.0


def test_albedo_is_not_uniform():
    model = _humanoid()
    colors = np.concatenate([p.colors for p in model.parts])
    assert len(np.unique(colors, axis=0)) >= 8
    torso = next(p for p in model.parts if p.name == "torso")
    assert len(np.unique(torso.colors, axis=0)) >= 2  # stripes within one part


@pytest.mark.parametrize("kind", ["sphere", "torus"])
def test_rigid_shapes_have_unit_outward_normals_and_move(kind):
    model = build_scene(SceneSpec(kind=kind, size_m=1.0, detail=2), MotionSpec())
    (part,) = model.parts
    np.testing.assert_allclose(np.linalg.norm(part.normals, axis=1), 1.0, atol=1e-12)
    lo, hi = part.vertices.min(axis=0), part.vertices.max(axis=0)
    assert (hi - lo).max() == pytest.approx(1.0, rel=0.02)
    if kind == "sphere":
        np.testing.assert_allclose(part.normals, part.vertices / 0.5, atol=1e-12)
    else:  # outward: away from the tube's centre circle
        ring = part.vertices * [1, 0, 1]
        ring *= 0.35 / np.linalg.norm(ring, axis=1, keepdims=True)
        assert (np.sum((part.vertices - ring) * part.normals, axis=1) > 0).all()
    assert len(np.unique(part.colors, axis=0)) == 2
    assert not np.allclose(model.poses(0.0), model.poses(1.0))


def test_static_object_stays_put():
    model = build_scene(SceneSpec(kind="sphere"), MotionSpec(spin_deg_per_s=0.0, bob_m=0.0))
    np.testing.assert_array_equal(model.poses(0.0), model.poses(3.0))


def test_pyvista_meshes_load_offline_and_are_scaled():
    for name in PYVISTA_MESHES:
        model = build_scene(SceneSpec(kind="pyvista", pyvista_mesh=name, size_m=0.8), MotionSpec())
        (part,) = model.parts
        assert len(part.faces) > 100, name
        extent = part.vertices.max(axis=0) - part.vertices.min(axis=0)
        assert extent.max() == pytest.approx(0.8, rel=1e-9), name
        np.testing.assert_allclose(np.linalg.norm(part.normals, axis=1), 1.0, atol=1e-9)


def test_tapered_capsule_is_smooth_at_the_cone_joins():
    v, f, n = tapered_capsule(0.0, 0.06, -0.3, 0.04, detail=2)
    # Every vertex lies on the ideal surface: distance from the axis matches the profile.
    r = np.hypot(v[:, 0], v[:, 2])
    on_top = v[:, 1] >= 0
    np.testing.assert_allclose(np.hypot(r[on_top], v[on_top, 1]), 0.06, atol=1e-12)
    # Normals are unit and continuous: neighbouring profile rings differ by small angles.
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    tri_n = n[f]
    cosines = np.einsum("fkd,fkd->fk", tri_n, np.roll(tri_n, 1, axis=1))
    assert cosines.min() > np.cos(np.radians(25))
    with pytest.raises(ValueError, match="do not fit"):
        tapered_capsule(0.0, 0.3, -0.1, 0.01, detail=1)
