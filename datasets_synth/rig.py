"""The capture rig, the virtual view and the probe camera of a recipe.

Azimuth 0 looks from +Z (the humanoid's front at time 0), azimuth grows toward +X;
elevation is measured up from the horizontal plane through the target.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from hullsplat.hull.camera import Camera

from .recipe import ProbeSpec, Recipe, RecipeError, RigSpec


def orbit_camera(
    target, distance: float, azimuth_deg: float, elevation_deg: float, *, width, height, fov_y_deg
) -> Camera:
    """A camera ``distance`` metres from ``target`` in the given direction, looking at it, +Y up."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    offset = np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
    eye = np.asarray(target, dtype=np.float64) + distance * offset
    return Camera.look_at(
        eye, target, (0.0, 1.0, 0.0), width=width, height=height, fov_y_deg=fov_y_deg
    )


def rig_directions(rig: RigSpec) -> list[tuple[float, float]]:
    """(azimuth_deg, elevation_deg) of every rig camera."""
    n = rig.num_cameras
    if rig.layout == "ring":
        return [(rig.azimuth_offset_deg + 360.0 * i / n, rig.elevation_deg) for i in range(n)]
    # Dome: equal-area spiral over the cap (sin(elevation) evenly spaced, golden-angle azimuths).
    s0, s1 = (
        math.sin(math.radians(rig.elevation_deg)),
        math.sin(math.radians(rig.max_elevation_deg)),
    )
    golden = 180.0 * (3.0 - math.sqrt(5.0))
    out = []
    for i in range(n):
        s = s0 + (s1 - s0) * ((i + 0.5) / n if n > 1 else 0.0)
        out.append((rig.azimuth_offset_deg + golden * i, math.degrees(math.asin(s))))
    return out


def rig_cameras(recipe: Recipe, target) -> list[Camera]:
    """The capture cameras, all looking at ``target``."""
    rig = recipe.rig
    return [
        orbit_camera(
            target,
            rig.distance_m,
            az,
            el,
            width=rig.width,
            height=rig.height,
            fov_y_deg=rig.fov_y_deg,
        )
        for az, el in rig_directions(rig)
    ]


def virtual_camera(recipe: Recipe, target) -> Camera:
    """The virtual view; placed with the same arithmetic as a rig camera, so a virtual view
    given a rig camera's azimuth, elevation, distance, field of view and size equals it exactly."""
    v = recipe.virtual
    return orbit_camera(
        target,
        recipe.virtual_distance_m,
        v.azimuth_deg,
        v.elevation_deg,
        width=recipe.virtual_width,
        height=recipe.virtual_height,
        fov_y_deg=recipe.virtual_fov_y_deg,
    )


def probe_camera(probe: ProbeSpec) -> Camera:
    """The mirror-ball camera: ``distance_m`` from the ball centre, looking at it.

    Azimuth and elevation 0 put it at ``center + (0, 0, -distance)`` (the paper's set-up).
    """
    az, el = math.radians(probe.azimuth_deg), math.radians(probe.elevation_deg)
    offset = np.array([math.cos(el) * math.sin(az), math.sin(el), -math.cos(el) * math.cos(az)])
    eye = np.asarray(probe.center) + probe.distance_m * offset
    return Camera.look_at(
        eye,
        probe.center,
        (0.0, 1.0, 0.0),
        width=probe.width,
        height=probe.height,
        fov_y_deg=probe.fov_y_deg,
    )


def side_probe(probe: ProbeSpec) -> ProbeSpec | None:
    """The spec of the second camera filming the ball (``side_view_deg`` round it about
    +Y), as a one-view spec; None where there is none."""
    if not probe.side_view_deg:
        return None
    return replace(probe, azimuth_deg=probe.azimuth_deg + probe.side_view_deg, side_view_deg=0.0)


def bbox_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(8, 3) float64 corners of an axis-aligned box."""
    return np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )


def check_sees_object(camera: Camera, lo, hi, what: str, hint: str) -> None:
    """Refuse a camera whose image does not hold the object's whole bounding box.

    Raises
    ------
    RecipeError
        Naming the camera (``what``), where the box projects and how to fix it (``hint``).
    """
    from .capture import ZFAR, ZNEAR

    uv, depth, valid = camera.project(bbox_corners(np.asarray(lo), np.asarray(hi)))
    if depth.max() > ZFAR:
        raise RecipeError(
            f"{what}: the object reaches {depth.max():.4g} m from the camera, beyond the "
            f"renderer's far plane at {ZFAR:g} m; {hint}"
        )
    if not valid.all() or depth.min() < ZNEAR:
        raise RecipeError(
            f"{what}: the object is not in front of the camera (bounding box "
            f"{np.round(lo, 3).tolist()}..{np.round(hi, 3).tolist()} reaches depth {depth.min():.3g} m); {hint}"
        )
    u0, v0 = uv.min(axis=0)
    u1, v1 = uv.max(axis=0)
    if u0 < -0.5 or v0 < -0.5 or u1 > camera.width - 0.5 or v1 > camera.height - 0.5:
        raise RecipeError(
            f"{what}: does not see the whole object: its bounding box projects to "
            f"x {u0:.1f}..{u1:.1f}, y {v0:.1f}..{v1:.1f}, outside the {camera.width}x{camera.height} "
            f"image; {hint}"
        )
