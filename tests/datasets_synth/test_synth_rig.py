"""Rig, virtual view and probe camera placement."""

import numpy as np
import pytest
from hullsplat.datasets_synth.recipe import ProbeSpec, Recipe, RecipeError
from hullsplat.datasets_synth.rig import (
    check_sees_object,
    probe_camera,
    rig_cameras,
    rig_directions,
    virtual_camera,
)

TARGET = np.array([0.1, 0.9, -0.2])


def _axis(cam):
    return cam.R[2]  # the optical axis in world coordinates


@pytest.mark.parametrize("layout", ["ring", "dome"])
def test_every_camera_looks_at_the_target_from_its_distance(layout):
    r = Recipe().with_overrides({"rig.layout": layout, "rig.num_cameras": 7})
    cams = rig_cameras(r, TARGET)
    assert len(cams) == 7
    for cam in cams:
        assert np.linalg.norm(cam.center - TARGET) == pytest.approx(r.rig.distance_m)
        to_target = (TARGET - cam.center) / np.linalg.norm(TARGET - cam.center)
        np.testing.assert_allclose(_axis(cam), to_target, atol=1e-12)
        uv, _, _ = cam.project(TARGET[None])
        np.testing.assert_allclose(uv[0], [cam.cx, cam.cy], atol=1e-9)
        assert cam.R[1] @ [0, 1, 0] < 0  # image y (down) points against world +Y: upright
    centres = np.array([c.center for c in cams])
    assert len(np.unique(np.round(centres, 9), axis=0)) == 7


def test_ring_and_dome_elevations():
    ring = rig_directions(Recipe().rig)
    assert [round(az, 9) for az, _ in ring] == [45.0 * i for i in range(8)]
    assert {el for _, el in ring} == {10.0}
    dome = rig_directions(Recipe().with_overrides({"rig.layout": "dome"}).rig)
    els = [el for _, el in dome]
    assert 10.0 < min(els) < max(els) < 60.0
    assert els == sorted(els)  # a spiral climbing the cap
    with pytest.raises(RecipeError, match=r"^rig\.max_elevation_deg"):
        Recipe().with_overrides({"rig.layout": "dome", "rig.max_elevation_deg": 5.0})


def test_default_virtual_view_is_none_of_the_rig_cameras():
    r = Recipe()
    v = virtual_camera(r, TARGET)
    assert min(np.linalg.norm(c.center - v.center) for c in rig_cameras(r, TARGET)) > 0.5
    assert (v.width, v.height) == (r.rig.width, r.rig.height)
    w = virtual_camera(r.with_overrides({"virtual.width": 300, "virtual.fov_y_deg": 30.0}), TARGET)
    assert (w.width, w.height) == (300, r.rig.height)


def test_probe_camera_sits_where_the_paper_puts_it():
    spec = ProbeSpec()
    cam = probe_camera(spec)
    np.testing.assert_allclose(cam.center, [0.0, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(_axis(cam), [0.0, 0.0, 1.0], atol=1e-12)
    assert (cam.width, cam.height) == (640, 480)


def test_a_camera_that_does_not_see_the_box_is_refused():
    cam = rig_cameras(Recipe().with_overrides({"rig.width": 64, "rig.height": 64}), TARGET)[0]
    lo, hi = TARGET - 0.3, TARGET + 0.3
    check_sees_object(cam, lo, hi, "rig camera 0", "hint")  # fits
    with pytest.raises(RecipeError, match=r"^rig camera 0: does not see the whole object"):
        check_sees_object(cam, lo + [3.0, 0, 0], hi + [3.0, 0, 0], "rig camera 0", "hint")
    behind = cam.center + (cam.center - TARGET)
    with pytest.raises(RecipeError, match="not in front of the camera"):
        check_sees_object(cam, behind - 0.1, behind + 0.1, "rig camera 0", "hint")
