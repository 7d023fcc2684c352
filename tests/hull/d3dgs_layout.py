"""A tiny Dynamic-3D-Gaussians capture on disk, for the importer's and the viewpoint's tests.

``train_meta.json`` (w, h, k, w2c, fn, cam_id per time step), ``ims/<cam>/<t:06d>.jpg`` and
``seg/<cam>/<t:06d>.png``, in metres with **-Y up** (as the Panoptic captures are): six
cameras on an arc 2.5 m around a sphere that moves along +x, of which the last has no
``seg/`` folder (so the importer skips it). The truth, in hullsplat's metres with +Y up,
comes back with the layout.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from hullsplat.hull import _reference as ref
from hullsplat.hull.camera import Camera

W, H = 64, 48
#: The cameras' ids in the meta file and their azimuths (degrees) on the arc: symmetric
#: about 0 for those with masks, so the middle one (id 5) looks along the rig's mean axis;
#: id 11 stands apart and has no masks.
CAMERAS = {1: -50.0, 2: -25.0, 5: 0.0, 7: 25.0, 8: 50.0, 11: 120.0}
NO_SEG = (11,)
FRAMES = 3
RADIUS = 2.5
SPHERE_R = 0.5
#: -Y up to +Y up: a half turn about X (hull.world's rotation for "-y").
FLIP_Y = np.diag([1.0, -1.0, -1.0])


def sphere_centre(t: int) -> np.ndarray:
    """(3,) the sphere's centre at time step ``t``, metres, +Y up."""
    return np.array([0.08 * t, 0.0, 0.0])


@dataclass
class Layout:
    root: Path
    meta: dict
    ids: tuple[int, ...]  # the cameras with masks, in the order the importer takes them
    cameras: dict[int, Camera]  # the truth: metres, +Y up, by id
    masks: dict[tuple[int, int], np.ndarray]  # (t, id) -> (H, W) bool

    def write_meta(self, meta: dict | None = None) -> None:
        (self.root / "train_meta.json").write_text(json.dumps(meta or self.meta))


def metre_cameras() -> dict[int, Camera]:
    cams = {}
    for k, (cid, az) in enumerate(CAMERAS.items()):
        a = np.radians(az)
        eye = [RADIUS * np.sin(a), 0.4 * (1 if k % 2 else -1), RADIUS * np.cos(a)]
        f = 60.0 + 2.0 * k  # a little different per camera
        K = np.array([[f, 0.0, (W - 1) / 2 + 0.5], [0.0, f * 1.01, (H - 1) / 2 - 0.25], [0, 0, 1]])
        cams[cid] = Camera.look_at(eye, [0.0, 0.0, 0.0], width=W, height=H, K=K)
    return cams


def to_minus_y_up(cam: Camera) -> np.ndarray:
    """(4, 4) world-to-camera of ``cam`` in the -Y-up world: ``x_src = FLIP_Y x``."""
    w2c = np.eye(4)
    w2c[:3, :3] = cam.R @ FLIP_Y  # FLIP_Y is its own inverse
    w2c[:3, 3] = cam.t
    return w2c


def build(root: Path, frames: int = FRAMES) -> Layout:
    """Write the layout into ``root`` (created) and return it with its truth."""
    import cv2

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    cams = metre_cameras()
    ids = tuple(CAMERAS)
    meta = {
        "w": W,
        "h": H,
        "k": [[cams[c].K.tolist() for c in ids] for _ in range(frames)],
        "w2c": [[to_minus_y_up(cams[c]).tolist() for c in ids] for _ in range(frames)],
        "fn": [[f"{c}/{t:06d}.jpg" for c in ids] for t in range(frames)],
        "cam_id": [list(ids) for _ in range(frames)],
    }
    masks = {}
    for t in range(frames):
        for k, c in enumerate(ids):
            hit = np.isfinite(ref.ellipsoid_hits(cams[c], [sphere_centre(t)], [[SPHERE_R] * 3]))
            masks[(t, c)] = hit
            img = np.full((H, W, 3), (40 + 20 * k, 90, 160 - 30 * t), np.uint8)
            img[hit] = (220, 200 - 40 * t, 60 + 10 * k)
            (root / "ims" / str(c)).mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(root / "ims" / str(c) / f"{t:06d}.jpg"), img)
            if c not in NO_SEG:
                (root / "seg" / str(c)).mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(root / "seg" / str(c) / f"{t:06d}.png"), hit * np.uint8(255))
    layout = Layout(root, meta, tuple(c for c in ids if c not in NO_SEG), cams, masks)
    layout.write_meta()
    return layout
