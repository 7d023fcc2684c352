"""A capture's world brought to hullsplat's: metres, right-handed, +Y up.

Calibrations come in millimetres or centimetres and with any axis up. An importer finds
(or is told) the units and the up axis, and applies one similarity ``x' = s R0 x`` to the
whole rig (the origin stays where the capture put it), so that every threshold in metres
means what it says on every data set. The transform is recorded in ``dataset.json``.

Finding them (``"auto"``):

- **up**: against the mean of the cameras' image-down axes (upright cameras have image
  rows running down along gravity). It is snapped to the nearest signed axis when within
  :data:`UP_SNAP_DEG` of it, else used as found.
- **units**: the rig's size, the median distance from the cameras to the point they look
  at (:func:`hull.rig.rig_scale`), read in each unit; the unit that puts it nearest
  :data:`TYPICAL_DISTANCE_M` wins. A tabletop capture in millimetres (300 units) and a
  room in centimetres (300 units) look alike: say ``--units`` where it matters.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .camera import Camera
from .rig import image_down, rig_scale

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
AXES = {
    "+x": (1.0, 0.0, 0.0),
    "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0),
    "-y": (0.0, -1.0, 0.0),
    "+z": (0.0, 0.0, 1.0),
    "-z": (0.0, 0.0, -1.0),
}
#: A found up direction within this many degrees of a signed axis is taken as that axis.
UP_SNAP_DEG = 25.0
#: The camera-to-subject distance the units are judged by, metres: studios and domes film
#: people from 2-5 m, tabletop rigs objects from 0.3-1 m.
TYPICAL_DISTANCE_M = 1.5


@dataclass(frozen=True)
class WorldTransform:
    """The similarity ``x' = scale * rotation @ x`` from a capture's world to hullsplat's.

    Attributes
    ----------
    scale : float
        Metres per source unit.
    rotation : (3, 3) float64
        Takes the source's up direction to +Y.
    units : str
        ``"m"``, ``"cm"``, ``"mm"`` or ``"x<scale>"`` for a scale given as a number.
    up : str
        The source's up axis (``"-y"``...) or ``"(x, y, z)"`` where it is no axis.
    found : dict
        ``{"units": bool or None, "up": bool}``: which of the two were found rather than
        given; ``units`` None where it was assumed (metres: a rig of one camera, or of
        cameras at one point, has no size to read it from).
    rig_size : float
        The rig's size in source units (median camera distance to the look-at point).
    """

    scale: float
    rotation: np.ndarray
    units: str
    up: str
    found: dict
    rig_size: float

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) float64 homogeneous ``x' = M x``."""
        M = np.eye(4)
        M[:3, :3] = self.scale * self.rotation
        return M

    @property
    def is_identity(self) -> bool:
        return self.scale == 1.0 and np.array_equal(self.rotation, np.eye(3))

    def apply(self, camera: Camera) -> Camera:
        """The camera in the new world: ``R' = R R0^T``, ``t' = s t`` (intrinsics unchanged)."""
        R = camera.R @ self.rotation.T
        return Camera(camera.K, R, self.scale * camera.t, camera.width, camera.height)

    def to_dict(self) -> dict:
        return {
            "from_source": self.matrix.tolist(),
            "scale": self.scale,
            "units": self.units,
            "up": self.up,
            "found": dict(self.found),
        }

    def summary(self) -> str:
        """One line for the user: what was found and what was done."""

        def how(key):
            if self.found[key] is None:
                return "assumed: the cameras stand at one point, give --units"
            return "found" if self.found[key] else "given"

        return (
            f"world: units {self.units} ({how('units')}; the cameras stand a median "
            f"{self.rig_size:.4g} units, {self.rig_size * self.scale:.3g} m, from what they "
            f"look at), up {self.up} ({how('up')}); written in metres with +Y up"
        )


def _rotation_to_y(up: np.ndarray) -> np.ndarray:
    """(3, 3) the rotation taking the unit vector ``up`` to +Y: about X for the signed axes
    ±Y and ±Z (so the other axes stay axes), the shortest one otherwise."""
    y = np.array([0.0, 1.0, 0.0])
    c = float(np.dot(up, y))
    if np.allclose(up, y):
        return np.eye(3)
    if np.allclose(up, -y):
        return np.diag([1.0, -1.0, -1.0])
    axis = np.cross(up, y)
    s = np.linalg.norm(axis)
    axis /= s
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + s * Kx + (1 - c) * Kx @ Kx


def find_world(
    cameras: Sequence[Camera], units: str | float = "auto", up: str = "auto"
) -> WorldTransform:
    """The transform to metres and +Y up for a rig (module docstring).

    Parameters
    ----------
    cameras : sequence of Camera
        The rig in its own world.
    units : {"auto", "m", "cm", "mm"} or float
        The source's unit, or metres per source unit as a positive number.
    up : {"auto", "+x", "-x", "+y", "-y", "+z", "-z"}
        The source's up axis.

    Raises
    ------
    ValueError
        An unknown unit or axis (naming ``--units`` / ``--up``).
    """
    size = rig_scale(cameras)
    found = {"units": units == "auto", "up": up == "auto"}
    if units == "auto":
        centres = np.array([c.center for c in cameras])
        spread = float(np.linalg.norm(centres - centres.mean(axis=0), axis=1).max())
        if len(cameras) < 2 or not spread > 1e-9 * max(1.0, float(np.abs(centres).max())):
            # no size to measure: metres, and the summary says it was assumed
            name, scale, found["units"] = "m", 1.0, None
        else:
            name = min(UNITS, key=lambda u: abs(np.log(size * UNITS[u] / TYPICAL_DISTANCE_M)))
            scale = UNITS[name]
    elif isinstance(units, str) and units in UNITS:
        name, scale = units, UNITS[units]
    elif isinstance(units, int | float) and not isinstance(units, bool) and units > 0:
        name, scale = f"x{float(units):g}", float(units)
    else:
        raise ValueError(f"--units: expected auto, m, cm, mm or a positive number, got {units!r}")
    if up == "auto":
        vec = -image_down(cameras)
        axis = max(AXES, key=lambda a: float(np.dot(AXES[a], vec)))
        if np.degrees(np.arccos(np.clip(np.dot(AXES[axis], vec), -1, 1))) <= UP_SNAP_DEG:
            up_name, vec = axis, np.array(AXES[axis])
        else:
            up_name = "(" + ", ".join(f"{v:.3f}" for v in vec) + ")"
    elif up in AXES:
        up_name, vec = up, np.array(AXES[up])
    else:
        raise ValueError(f"--up: expected auto, {', '.join(AXES)}, got {up!r}")
    return WorldTransform(float(scale), _rotation_to_y(vec), name, up_name, found, size)
