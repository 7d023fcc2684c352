"""hull/world.py: a capture's units and up axis found from its rig, and the similarity that
brings it to metres with +Y up."""

from __future__ import annotations

import numpy as np
import pytest
from hullsplat.hull.camera import Camera
from hullsplat.hull.rig import image_down
from hullsplat.hull.world import UP_SNAP_DEG, WorldTransform, find_world


def _rot_x(deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot(axis, deg: float) -> np.ndarray:
    """Rodrigues: the rotation by ``deg`` about the unit vector ``axis``."""
    k = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = np.radians(deg)
    return np.eye(3) + np.sin(a) * Kx + (1 - np.cos(a)) * Kx @ Kx


#: R0 for each source up axis: the rotation taking it to +Y, about X as world.py documents
#: for the axes ±Y and ±Z (so the other axes stay axes). Built here from angles, not taken
#: from world.py, so the test checks the convention.
R0 = {"+y": np.eye(3), "-y": _rot_x(180.0), "-z": _rot_x(90.0), "+z": _rot_x(-90.0)}


def metre_rig(n=10, radius=3.0, height=1.5, target=(0.2, 1.0, -0.1), size=(64, 48)):
    """A studio in metres with +Y up: ``n`` cameras on a 3 m circle, 1.5 m up, looking at a
    person-height point (alternately 0.3 m higher and lower, so the rig is not flat)."""
    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n
        eye = [radius * np.sin(a), height + 0.3 * (1 if k % 2 else -1), radius * np.cos(a)]
        cams.append(Camera.look_at(eye, target, width=size[0], height=size[1], fov_y_deg=50))
    return cams


def to_source(cams, scale: float, R: np.ndarray):
    """The rig in a source world where ``x_m = scale * R x_src``: R_src = R_m R, t_src = t_m / s."""
    return [Camera(c.K, c.R @ R, c.t / scale, c.width, c.height) for c in cams]


def _assert_same_rig(got, want):
    for g, w in zip(got, want, strict=True):
        # 1e-9 relative: float rounding through a scale and two rotations (measured 1e-16)
        assert np.linalg.norm(g.center - w.center) <= 1e-9 * np.linalg.norm(w.center)
        np.testing.assert_allclose(g.R, w.R, atol=1e-12)
        np.testing.assert_array_equal(g.K, w.K)
        assert (g.width, g.height) == (w.width, w.height)


@pytest.mark.parametrize(
    "units, scale, up",
    [("m", 1.0, "+y"), ("mm", 0.001, "-z"), ("cm", 0.01, "+z"), ("m", 1.0, "-y")],
)
def test_auto_finds_units_and_up_and_brings_the_rig_back(units, scale, up):
    truth = metre_rig()
    src = to_source(truth, scale, R0[up])
    world = find_world(src)
    assert isinstance(world, WorldTransform)
    assert (world.units, world.up) == (units, up)
    assert world.scale == scale
    assert world.found == {"units": True, "up": True}
    np.testing.assert_allclose(world.rotation, R0[up], atol=1e-12)
    # the rig's size is reported in source units: a median ~3.1 m
    assert 3.0 < world.rig_size * scale < 3.3
    _assert_same_rig([world.apply(c) for c in src], truth)
    # the matrix maps source points to metres: the camera centres among them
    M = world.matrix
    assert M.shape == (4, 4) and np.array_equal(M[3], [0, 0, 0, 1])
    for s, t in zip(src, truth, strict=True):
        mapped = M[:3, :3] @ s.center + M[:3, 3]
        assert np.linalg.norm(mapped - t.center) <= 1e-9 * np.linalg.norm(t.center)
    assert world.is_identity == (units == "m" and up == "+y")
    d = world.to_dict()
    assert d["units"] == units and d["up"] == up and d["scale"] == scale
    np.testing.assert_allclose(d["from_source"], M)


def test_a_tabletop_rig_in_millimetres_stays_millimetres():
    # 40 cm from the object: in mm that reads 400 units, nearest 1.5 m as 0.4 m
    truth = metre_rig(radius=0.4, height=0.2, target=(0.0, 0.05, 0.0))
    world = find_world(to_source(truth, 0.001, R0["+y"]))
    assert world.units == "mm"


def test_given_units_and_up_are_used_as_given():
    truth = metre_rig()
    src = to_source(truth, 0.001, R0["-z"])  # really mm with -Z up
    world = find_world(src, units="cm", up="+x")
    assert (world.units, world.up, world.scale) == ("cm", "+x", 0.01)
    assert world.found == {"units": False, "up": False}
    np.testing.assert_allclose(world.rotation @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(world.rotation @ world.rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(world.rotation) == pytest.approx(1.0, abs=1e-12)
    # a number is metres per unit
    inches = find_world(src, units=0.0254, up="-z")
    assert (inches.scale, inches.units) == (0.0254, "x0.0254")
    np.testing.assert_allclose(inches.rotation, R0["-z"], atol=1e-12)
    # one given, one found
    half = find_world(src, units="mm")
    assert half.found == {"units": False, "up": True} and half.up == "-z"


def test_summary_names_units_up_and_how_they_were_known():
    src = to_source(metre_rig(), 0.01, R0["+z"])
    line = find_world(src).summary()
    assert "\n" not in line
    assert "units cm (found" in line and "up +z (found" in line
    assert "metres with +Y up" in line
    assert f"{find_world(src).rig_size:.4g}" in line  # the rig's size in source units
    given = find_world(src, units="mm", up="-x").summary()
    assert "units mm (given" in given and "up -x (given" in given


@pytest.mark.parametrize("units", ["km", "", "M", -1.0, 0.0, True, None])
def test_bad_units_name_the_option(units):
    with pytest.raises(ValueError, match=r"^--units: expected auto, m, cm, mm"):
        find_world(metre_rig(), units=units)


@pytest.mark.parametrize("up", ["y", "up", "+Y", "", None])
def test_bad_up_names_the_option(up):
    with pytest.raises(ValueError, match=r"^--up: expected auto, \+x"):
        find_world(metre_rig(), up=up)


def test_units_of_a_rig_at_one_point_are_assumed_and_said():
    cams = [
        Camera.look_at([0, 0, 0], d, width=32, height=32, fov_y_deg=40)
        for d in ([1, 0, 0], [0, 0, 1], [-1, 0, 0])
    ]
    world = find_world(cams)  # no size to read: metres assumed, and said
    assert world.scale == 1.0 and world.found["units"] is None
    assert "assumed" in world.summary() and "--units" in world.summary()
    assert find_world(cams[:1]).found["units"] is None  # one camera: the same
    assert find_world(cams, units="mm").scale == 0.001  # given: as given


def test_a_tilted_rig_is_not_snapped():
    truth = metre_rig()
    # the source's up is +Y turned 40 degrees about X, then 30 about Y: 40 degrees or more
    # from every signed axis (checked below), beyond the 25-degree snap
    tilt = _rot([0, 1, 0], 30.0) @ _rot_x(40.0)
    up_src = tilt @ [0.0, 1.0, 0.0]
    axes = np.vstack([np.eye(3), -np.eye(3)])
    assert np.degrees(np.arccos(np.max(axes @ up_src))) >= 40.0 - 1e-9
    src = to_source(truth, 1.0, tilt.T)  # x_m = tilt^T x_src: tilt takes +Y to up_src
    world = find_world(src)
    assert world.up.startswith("(") and world.found["up"]
    # the up used is the one found, against the mean image-down axis, unsnapped (1e-12:
    # float rounding) ...
    np.testing.assert_allclose(world.rotation @ -image_down(src), [0.0, 1.0, 0.0], atol=1e-12)
    # ... which is the tilted up to 0.1 degree: the cameras' tilts toward the off-centre
    # target almost cancel in the mean (measured 0.019 degree off)
    err = np.degrees(np.arccos(np.clip(world.rotation @ up_src @ [0.0, 1.0, 0.0], -1, 1)))
    assert err < 0.1
    parsed = np.array([float(v) for v in world.up.strip("()").split(",")])
    np.testing.assert_allclose(parsed, up_src, atol=1e-3)  # printed to 3 decimals
    moved = [world.apply(c) for c in src]
    np.testing.assert_allclose(image_down(moved), [0.0, -1.0, 0.0], atol=1e-12)
    # the rotation keeps the rig's shape: the distances between the cameras
    d0 = np.diff([c.center for c in truth], axis=0)
    d1 = np.diff([c.center for c in moved], axis=0)
    np.testing.assert_allclose(np.linalg.norm(d1, axis=1), np.linalg.norm(d0, axis=1), rtol=1e-12)


@pytest.mark.parametrize("seed, lean", [(0, 0.0), (1, 0.0), (2, 12.0), (3, -20.0)])
def test_a_rig_with_noisy_image_down_axes_snaps(seed, lean):
    rng = np.random.default_rng(seed)
    # each camera rolled about its optical axis and tipped about its x axis by up to 5
    # degrees, and the whole rig leaning ``lean`` degrees about X (a floor out of level,
    # a calibration board not quite square): within the 25-degree snap
    lean_R = _rot_x(lean)
    noisy = []
    for c in metre_rig(n=12):
        R = _rot([0, 0, 1], rng.uniform(-5, 5)) @ _rot([1, 0, 0], rng.uniform(-5, 5)) @ c.R
        R = R @ lean_R.T  # the rig turned by lean_R in the metre world
        noisy.append(Camera(c.K, R, -R @ (lean_R @ c.center), c.width, c.height))
    down = np.array([0.0, -1.0, 0.0])
    per_camera = np.degrees(np.arccos(np.clip([c.R[1] @ down for c in noisy], -1, 1)))
    assert per_camera.max() > 3.0  # noisy by a few degrees
    src = to_source(noisy, 0.001, R0["-z"])
    off = np.degrees(np.arccos(np.clip(image_down(src) @ (R0["-z"].T @ down), -1, 1)))
    assert off == pytest.approx(abs(lean), abs=1.0)  # the noise averages out to < 1 degree
    assert off < UP_SNAP_DEG
    world = find_world(src)
    assert (world.up, world.units) == ("-z", "mm")
    np.testing.assert_allclose(world.rotation, R0["-z"], atol=1e-12)  # the axis, exactly
    # so the cameras come back as they were in metres, the lean and the noise kept
    _assert_same_rig([world.apply(c) for c in src], noisy)
