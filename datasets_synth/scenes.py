"""Procedural animated scenes: rigid parts with per-vertex albedo, posed per frame.

Every scene is a set of rigid :class:`Part` meshes (metres, +Y up, built once) and a pose
per part and time (4 x 4 part-to-world). The humanoid is an articulated figure of smooth
tapered capsules and ellipsoids joined at sphere-capped joints (the caps of neighbouring
parts coincide at the joint, so bends stay smooth); it walks on a circle (turning as it
goes) and waves its right arm. The sphere, torus and pyvista meshes are single rigid parts
that spin and bob.

Vertex normals are analytic where the shape has them (revolved profiles, sphere, torus),
area-weighted otherwise (pyvista meshes). Albedo is a per-vertex sRGB colour from a
procedural pattern in part coordinates, so it moves with the surface.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .recipe import MotionSpec, SceneSpec

# Up axis of each pyvista example mesh as it ships ("y" or "z").
_PYVISTA_UP = {"ant": "y", "airplane": "z", "nut": "y", "globe": "z"}


@dataclass(frozen=True, eq=False)
class Part:
    """One rigid piece of a scene, in its own coordinates.

    Attributes
    ----------
    name : str
    vertices : (V, 3) float64
        Metres, part coordinates.
    faces : (F, 3) int32
        Triangles, indices into ``vertices``.
    normals : (V, 3) float64
        Unit vertex normals (outward).
    colors : (V, 3) uint8
        sRGB albedo per vertex.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    colors: np.ndarray


@dataclass(frozen=True, eq=False)
class SceneModel:
    """A scene: its parts and how they move.

    Attributes
    ----------
    spec : SceneSpec
    motion : MotionSpec
    parts : tuple[Part, ...]
    """

    spec: SceneSpec
    motion: MotionSpec
    parts: tuple[Part, ...]

    @property
    def num_vertices(self) -> int:
        return sum(len(p.vertices) for p in self.parts)

    @property
    def num_faces(self) -> int:
        return sum(len(p.faces) for p in self.parts)

    def poses(self, t: float) -> np.ndarray:
        """(P, 4, 4) float64 — part-to-world transforms at time ``t`` seconds."""
        if self.spec.kind == "humanoid":
            return _humanoid_poses(self.spec, self.motion, t)
        m = self.motion
        pose = _rot_y(math.radians(m.spin_deg_per_s * t))
        bob = m.bob_m * math.sin(2 * math.pi * m.bob_hz * t)
        pose = _trans(*np.add(self.spec.position, (0.0, bob, 0.0))) @ pose
        return pose[None]

    def world_mesh(self, poses: np.ndarray) -> WorldMesh:
        """All parts posed and concatenated into one world-space mesh."""
        verts, norms, faces, cols = [], [], [], []
        offset = 0
        for part, pose in zip(self.parts, poses, strict=True):
            rot, tr = pose[:3, :3], pose[:3, 3]
            verts.append(part.vertices @ rot.T + tr)
            norms.append(part.normals @ rot.T)
            faces.append(part.faces + offset)
            cols.append(part.colors)
            offset += len(part.vertices)
        return WorldMesh(
            np.concatenate(verts),
            np.concatenate(faces),
            np.concatenate(norms),
            np.concatenate(cols),
        )

    def bounds(self, times) -> tuple[np.ndarray, np.ndarray]:
        """(3,), (3,) float64 — lower and upper corner of the object over all ``times``."""
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for t in times:
            v = self.world_mesh(self.poses(float(t))).vertices
            lo = np.minimum(lo, v.min(axis=0))
            hi = np.maximum(hi, v.max(axis=0))
        return lo, hi


@dataclass(frozen=True, eq=False)
class WorldMesh:
    """A posed scene as one triangle mesh.

    Attributes
    ----------
    vertices : (V, 3) float64
        World coordinates, metres.
    faces : (F, 3) int32
    normals : (V, 3) float64
        Unit vertex normals, world.
    colors : (V, 3) uint8
        sRGB albedo.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    colors: np.ndarray


def build_scene(spec: SceneSpec, motion: MotionSpec) -> SceneModel:
    """The scene a recipe names (built once per process, then cached)."""
    return _build_cached(spec, motion)


@lru_cache(maxsize=8)
def _build_cached(spec: SceneSpec, motion: MotionSpec) -> SceneModel:
    if spec.kind == "humanoid":
        parts = _humanoid_parts(spec)
    elif spec.kind == "sphere":
        parts = (_sphere_part(spec),)
    elif spec.kind == "torus":
        parts = (_torus_part(spec),)
    else:
        parts = (_pyvista_part(spec),)
    for p in parts:
        for a in (p.vertices, p.faces, p.normals, p.colors):
            a.setflags(write=False)
    return SceneModel(spec, motion, parts)


# --------------------------------------------------------------- transforms
def _trans(x: float, y: float, z: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    m = np.eye(4)
    m[1:3, 1:3] = [[c, -s], [s, c]]
    return m


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    m = np.eye(4)
    m[0, 0], m[0, 2], m[2, 0], m[2, 2] = c, s, -s, c
    return m


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    return m


# ------------------------------------------------------------ mesh shapes
def _revolve(rad: np.ndarray, y: np.ndarray, nr: np.ndarray, ny: np.ndarray, segments: int):
    """Surface of revolution about +Y of a profile running from the top pole to the bottom.

    ``rad``/``y`` are the profile points (the first and last have ``rad = 0``: the poles),
    ``nr``/``ny`` the profile's unit outward normal. Returns vertices, faces, normals.
    """
    phi = 2 * np.pi * np.arange(segments) / segments
    c, s = np.cos(phi), np.sin(phi)
    rings = len(rad) - 2
    body_v = np.stack(
        [rad[1:-1, None] * c, np.repeat(y[1:-1, None], segments, 1), rad[1:-1, None] * s], -1
    ).reshape(-1, 3)
    body_n = np.stack(
        [nr[1:-1, None] * c, np.repeat(ny[1:-1, None], segments, 1), nr[1:-1, None] * s], -1
    ).reshape(-1, 3)
    verts = np.vstack([[0.0, y[0], 0.0], body_v, [0.0, y[-1], 0.0]])
    norms = np.vstack([[0.0, np.sign(ny[0]), 0.0], body_n, [0.0, np.sign(ny[-1]), 0.0]])
    bottom = len(verts) - 1
    j = np.arange(segments)
    jn = (j + 1) % segments
    faces = [np.stack([np.zeros(segments, int), 1 + jn, 1 + j], 1)]
    for k in range(rings - 1):
        a = 1 + k * segments
        b = a + segments
        faces.append(np.stack([a + j, a + jn, b + j], 1))
        faces.append(np.stack([a + jn, b + jn, b + j], 1))
    last = 1 + (rings - 1) * segments
    faces.append(np.stack([np.full(segments, bottom), last + j, last + jn], 1))
    norms /= np.linalg.norm(norms, axis=1, keepdims=True)
    return verts, np.concatenate(faces).astype(np.int32), norms


def tapered_capsule(y_top: float, r_top: float, y_bot: float, r_bot: float, detail: int):
    """A capsule along Y from a sphere of radius ``r_top`` at ``y_top`` to one of ``r_bot`` at
    ``y_bot``, joined by the cone tangent to both (C1-smooth). Returns vertices, faces, normals.
    """
    length = y_top - y_bot
    if not (length > abs(r_top - r_bot) and r_top > 0 and r_bot > 0):
        raise ValueError(f"tapered_capsule: radii {r_top}, {r_bot} do not fit length {length}")
    alpha = math.asin((r_top - r_bot) / length)
    split = math.pi / 2 + alpha
    n_cap = 4 + 2 * detail
    n_mid = max(2, int(round(length / max(r_top, r_bot) * (1 + detail))))
    th_top = np.linspace(0.0, split, n_cap + 1)
    th_bot = np.linspace(split, math.pi, n_cap + 1)
    top_r, top_y = r_top * np.sin(th_top), y_top + r_top * np.cos(th_top)
    bot_r, bot_y = r_bot * np.sin(th_bot), y_bot + r_bot * np.cos(th_bot)
    w = np.linspace(0.0, 1.0, n_mid + 1)[1:-1]
    mid_r = top_r[-1] + w * (bot_r[0] - top_r[-1])
    mid_y = top_y[-1] + w * (bot_y[0] - top_y[-1])
    th_mid = np.full_like(w, split)
    rad = np.concatenate([top_r, mid_r, bot_r])
    y = np.concatenate([top_y, mid_y, bot_y])
    th = np.concatenate([th_top, th_mid, th_bot])
    return _revolve(rad, y, np.sin(th), np.cos(th), 12 + 6 * detail)


def ellipsoid(radii, detail: int):
    """An ellipsoid centred at the origin with semi-axes ``radii`` (x, y, z)."""
    n = 8 + 4 * detail
    th = np.linspace(0.0, math.pi, n + 1)
    v, f, nrm = _revolve(np.sin(th), np.cos(th), np.sin(th), np.cos(th), 2 * n)
    return _scaled(v, f, nrm, radii)


def _scaled(v, f, nrm, scale):
    """Vertices scaled per axis; normals by the inverse transpose, renormalised."""
    s = np.asarray(scale, dtype=np.float64)
    n = nrm / s
    return v * s, f, n / np.linalg.norm(n, axis=1, keepdims=True)


# ----------------------------------------------------------------- patterns
def _pattern(points: np.ndarray, kind: str, period: float) -> np.ndarray:
    """(V,) float in {0, 1}: checks (3-D checkerboard) or stripes (bands along y)."""
    q = np.floor(points / period + 1e-9).astype(np.int64)
    if kind == "stripes":
        return (q[:, 1] % 2).astype(np.float64)
    return (q.sum(axis=1) % 2).astype(np.float64)


def _two_tone(mask: np.ndarray, a, b) -> np.ndarray:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.round(a + mask[:, None] * (b - a)).astype(np.uint8)


# -------------------------------------------------------------- humanoid
# Body proportions for a 1.75 m figure (scaled to height_m): joint positions and radii.
_H_REF = 1.75
_HIP_Y = 0.93
_HIP_X = 0.095
_THIGH, _SHIN = 0.44, 0.42
_SHOULDER_Y, _SHOULDER_X = 1.43, 0.20
_UPPER_ARM, _FOREARM = 0.29, 0.25
_TORSO_BASE, _TORSO_LEN = 0.92, 0.50
_NECK_LEN = 0.09
_HEAD_RADII = (0.095, 0.115, 0.105)

_SHIRT = ((200, 55, 45), (245, 225, 190))
_TROUSERS = ((35, 60, 130), (95, 130, 200))
_SKIN = ((225, 175, 140), (200, 150, 120))
_HAIR = (60, 40, 25)
_SHOES = ((40, 40, 40), (210, 210, 210))


def _humanoid_parts(spec: SceneSpec) -> tuple[Part, ...]:
    d = spec.detail
    k = spec.height_m / _H_REF
    per = spec.pattern_scale_m

    def part(name, shape, colors):
        v, f, n = shape
        return Part(name, v * k, f, n, colors(v * k))

    def pattern_colors(tones, pattern=spec.pattern, scale=per):
        return lambda v: _two_tone(_pattern(v, pattern, scale), *tones)

    def torso_colors(v):
        c = _two_tone(_pattern(v, "stripes", per / 2), *_SHIRT)
        # A yellow chest badge on the front (+Z) tells front from back.
        badge = (v[:, 2] > 0.05 * k) & (np.abs(v[:, 0]) < 0.06 * k)
        badge &= np.abs(v[:, 1] - 0.36 * k) < 0.05 * k
        c[badge] = (250, 210, 40)
        return c

    def head_colors(v):
        c = _two_tone(_pattern(v, spec.pattern, per / 3), *_SKIN)
        hair = (v[:, 1] > 0.02 * k) & (v[:, 2] < 0.07 * k) | (v[:, 1] > 0.07 * k)
        c[hair] = _HAIR
        return c

    torso = _scaled(*tapered_capsule(_TORSO_LEN, 0.17, 0.0, 0.14, d), (1.0, 1.0, 0.62))
    parts = [
        part("torso", torso, torso_colors),
        part("neck", tapered_capsule(_NECK_LEN, 0.05, 0.0, 0.055, d), pattern_colors(_SKIN)),
        part("head", ellipsoid(_HEAD_RADII, d), head_colors),
    ]
    for side in ("left", "right"):
        parts += [
            part(
                f"{side}_upper_arm",
                tapered_capsule(0.0, 0.055, -_UPPER_ARM, 0.042, d),
                pattern_colors(_SHIRT, "stripes", per / 2),
            ),
            part(
                f"{side}_forearm",
                tapered_capsule(0.0, 0.042, -_FOREARM, 0.032, d),
                pattern_colors(_SKIN),
            ),
            part(f"{side}_hand", ellipsoid((0.03, 0.055, 0.045), d), pattern_colors(_SKIN)),
            part(
                f"{side}_thigh",
                tapered_capsule(0.0, 0.085, -_THIGH, 0.058, d),
                pattern_colors(_TROUSERS),
            ),
            part(
                f"{side}_shin",
                tapered_capsule(0.0, 0.058, -_SHIN, 0.045, d),
                pattern_colors(_TROUSERS),
            ),
            part(
                f"{side}_foot",
                _foot_shape(d),
                pattern_colors(_SHOES, "stripes", per / 3),
            ),
        ]
    return tuple(parts)


def _foot_shape(detail: int):
    """A capsule from the ankle pointing forward (+Z), flattened."""
    v, f, n = tapered_capsule(0.03, 0.045, -0.16, 0.04, detail)
    rot = _rot_x(-math.pi / 2)[:3, :3]  # local -Y (down the capsule) -> +Z (forward)
    v, n = v @ rot.T, n @ rot.T
    v, f, n = _scaled(v, f, n, (1.0, 0.75, 1.0))
    return v + (0.0, -0.035, 0.0), f, n


def humanoid_joint_angles(motion: MotionSpec, t: float) -> dict[str, float]:
    """The pose parameters (radians, metres) of the humanoid at time ``t``."""
    gait = 2 * math.pi * motion.step_hz * t
    swing = math.radians(28) * math.sin(gait)
    # 0 -> 1 -> 0 over one wave period: the right arm rises, waves, comes down.
    wave = 0.5 - 0.5 * math.cos(2 * math.pi * t / motion.wave_period_s)
    heading = 2 * math.pi * t / motion.lap_s
    return {
        "heading": heading,
        "hip_left": -swing,
        "hip_right": swing,
        "knee_left": math.radians(35) * max(0.0, math.sin(gait + 0.5 * math.pi)),
        "knee_right": math.radians(35) * max(0.0, math.sin(gait + 1.5 * math.pi)),
        "shoulder_left": 0.8 * swing,
        "shoulder_right": -0.8 * swing * (1 - wave),
        "raise_right": wave * math.radians(150),
        "wave_right": wave * math.radians(35) * math.sin(2 * math.pi * 2.0 * t),
        "elbow_left": math.radians(15) + 0.3 * max(0.0, swing),
        "elbow_right": math.radians(15) * (1 - wave),
        "bounce": 0.015 * abs(math.sin(gait)) if motion.step_hz > 0 else 0.0,
        "head_turn": math.radians(25) * math.sin(2 * math.pi * t / motion.wave_period_s),
    }


def _humanoid_poses(spec: SceneSpec, motion: MotionSpec, t: float) -> np.ndarray:
    a = humanoid_joint_angles(motion, t)
    k = spec.height_m / _H_REF
    psi = a["heading"]
    r = motion.walk_radius_m
    cx, cy, cz = spec.position
    # Walk on a circle about the scene position, facing along the path (counter-clockwise
    # seen from above); with walk_radius_m = 0 it turns on the spot.
    root = _trans(cx + r * math.sin(psi), cy + a["bounce"] * k, cz + r * math.cos(psi))
    root = root @ _rot_y(psi + math.pi / 2) @ np.diag([k, k, k, 1.0])
    torso = root @ _trans(0, _TORSO_BASE, 0)
    neck = torso @ _trans(0, _TORSO_LEN, 0)
    head = neck @ _trans(0, _NECK_LEN + 0.12, 0) @ _rot_y(a["head_turn"])
    poses = [torso, neck, head]
    for side, sx in (("left", 1.0), ("right", -1.0)):
        shoulder = torso @ _trans(sx * _SHOULDER_X, _SHOULDER_Y - _TORSO_BASE, 0)
        raise_ = a["raise_right"] if side == "right" else 0.0
        upper = shoulder @ _rot_z(sx * (math.radians(6) + raise_)) @ _rot_x(a[f"shoulder_{side}"])
        if side == "right":
            elbow = _rot_z(a["wave_right"]) @ _rot_x(-a["elbow_right"])
        else:
            elbow = _rot_x(-a["elbow_left"])
        fore = upper @ _trans(0, -_UPPER_ARM, 0) @ elbow
        hand = fore @ _trans(0, -_FOREARM - 0.05, 0)
        thigh = root @ _trans(sx * _HIP_X, _HIP_Y, 0) @ _rot_x(a[f"hip_{side}"])
        shin = thigh @ _trans(0, -_THIGH, 0) @ _rot_x(a[f"knee_{side}"])
        foot = shin @ _trans(0, -_SHIN, 0) @ _rot_x(-a[f"hip_{side}"] * 0.3)
        poses += [upper, fore, hand, thigh, shin, foot]
    out = np.stack(poses)
    # Parts are built at real size already: take the uniform scale k out of the rotation.
    out[:, :3, :3] /= k
    return out


# ------------------------------------------------------------ rigid objects
def _sphere_part(spec: SceneSpec) -> Part:
    import trimesh

    r = spec.size_m / 2
    mesh = trimesh.creation.icosphere(subdivisions=min(spec.detail + 1, 6), radius=1.0)
    n = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    v = n * r
    colors = _two_tone(
        _pattern(v, spec.pattern, spec.pattern_scale_m), (40, 90, 200), (235, 200, 60)
    )
    return Part("sphere", v, mesh.faces.astype(np.int32), n, colors)


def _torus_part(spec: SceneSpec) -> Part:
    big = spec.size_m / 2 * 0.7
    small = spec.size_m / 2 * 0.3
    nu, nv = 24 + 12 * spec.detail, 12 + 6 * spec.detail
    u = 2 * np.pi * np.arange(nu) / nu
    w = 2 * np.pi * np.arange(nv) / nv
    uu, ww = np.meshgrid(u, w, indexing="ij")
    # Axis along +Y (the torus lies flat); the tube's centre circle in the XZ plane.
    n = np.stack([np.cos(uu) * np.cos(ww), np.sin(ww), np.sin(uu) * np.cos(ww)], -1).reshape(-1, 3)
    centre = np.stack([np.cos(uu) * big, np.zeros_like(uu), np.sin(uu) * big], -1).reshape(-1, 3)
    v = centre + small * n
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a = i * nv + j
    b = ((i + 1) % nu) * nv + j
    c = ((i + 1) % nu) * nv + (j + 1) % nv
    d = i * nv + (j + 1) % nv
    faces = np.concatenate(
        [np.stack([a, c, b], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    ).astype(np.int32)
    # Tile the pattern in tube coordinates (angle along, angle around) so it wraps cleanly.
    per = spec.pattern_scale_m
    nu_t = max(2, 2 * int(round(2 * np.pi * big / per / 2)))
    nv_t = max(2, 2 * int(round(2 * np.pi * small / per / 2)))
    qu = np.floor(uu.ravel() / (2 * np.pi) * nu_t).astype(int)
    qv = np.floor(ww.ravel() / (2 * np.pi) * nv_t).astype(int)
    mask = (qu % 2) if spec.pattern == "stripes" else ((qu + qv) % 2)
    colors = _two_tone(mask.astype(float), (170, 40, 120), (240, 240, 230))
    return Part("torus", v, faces, n, colors)


def _pyvista_part(spec: SceneSpec) -> Part:
    from pyvista import examples

    loader = getattr(examples, f"load_{spec.pyvista_mesh}")
    mesh = loader().extract_surface(algorithm="dataset_surface").triangulate().clean()
    v = np.asarray(mesh.points, dtype=np.float64)
    faces = np.asarray(mesh.faces).reshape(-1, 4)[:, 1:].astype(np.int32)
    if _PYVISTA_UP[spec.pyvista_mesh] == "z":
        v = v[:, [0, 2, 1]] * (1.0, 1.0, -1.0)  # z up -> y up (a proper rotation about x)
    lo, hi = v.min(axis=0), v.max(axis=0)
    v = (v - (lo + hi) / 2) * (spec.size_m / float((hi - lo).max()))
    normals = _vertex_normals(v, faces)
    v, faces, normals = _subdivide_for_pattern(v, faces, normals, spec.pattern_scale_m / 4)
    colors = _two_tone(
        _pattern(v, spec.pattern, spec.pattern_scale_m), (60, 150, 80), (230, 120, 40)
    )
    return Part(spec.pyvista_mesh, v, faces, normals, colors)


def _subdivide_for_pattern(v, faces, normals, max_edge: float, max_faces: int = 40000):
    """Split every face in four (normals interpolated) until 90 % of the edges are below
    ``max_edge`` or another split would pass ``max_faces``: the per-vertex pattern then
    has vertices to show on. Uniform splits keep the mesh free of T-junctions."""
    from trimesh.remesh import subdivide

    while len(faces) * 4 <= max_faces:
        edges = np.linalg.norm(v[faces] - v[np.roll(faces, 1, axis=1)], axis=2)
        if np.percentile(edges, 90) <= max_edge:
            break
        v, faces, attrs = subdivide(v, faces, vertex_attributes={"normal": normals})[:3]
        normals = attrs["normal"]
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    return v, faces.astype(np.int32), normals


def _vertex_normals(v: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted vertex normals; vertices on no face get +Y."""
    tri = v[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(length > 0, n / np.where(length > 0, length, 1), (0.0, 1.0, 0.0))
    return n
