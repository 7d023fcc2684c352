"""Shadow rays with Embree, for the quality mode.

For every shaded point and every light above its surface, one occlusion ray from the point
(pushed off the surface along its normal) toward the light: is the light blocked by the
object? The object is a triangle mesh or a set of oriented discs (surfels, each made a small
polygon of triangles).

Two ways to reach Embree, chosen per :class:`ShadowScene`:

- ``"open3d"`` (default): Open3D's ``RaycastingScene``. It takes the triangles as one
  array (a scene of the demo's 10k surfels, 20k triangles, is ready in about 1 ms) and
  traces a batch of rays on several threads.
- ``"embreex"``: the ``embreex`` package, imported only when such a scene is made (without
  it that raises an ImportError that says so). Its mesh construction reads the triangles
  one element at a time (about 4 us a triangle: 80 ms for those 20k) and its ``run`` holds
  the GIL (two threads trace no faster than one), so both cores are used by a helper
  process that traces half of the points (``workers=2``).

Both give the same answers (a test traces the same rays with both). The rays of all pairs
are made by one kernel (:func:`lighting._kernels.shadows.shadow_rays`).
"""

from __future__ import annotations

import atexit
import itertools

import numpy as np

_SCENE_IDS = itertools.count(1)
_POOL = None  # the helper process (_Helper)
_WORKER_SCENES: dict = {}  # in the helper process: scene id -> embree scene
_SENT_SCENE = 0  # in this process: the scene id the helper holds


BACKENDS = ("open3d", "embreex")


def import_embree():
    """The embreex modules (rtcore_scene, mesh_construction), or a clear ImportError."""
    try:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
    except ImportError as e:  # pragma: no cover - exercised with embreex hidden
        raise ImportError(
            f"shadow rays need the optional package 'embreex' (pip install embreex), which failed to import: {e}"
        ) from e
    return rtcore_scene, TriangleMesh


def _build(triangles: np.ndarray, backend: str):
    """The backend's scene of (T, 3, 3) float32 C-contiguous triangles."""
    if backend == "open3d":
        from ._optional import import_open3d

        o3d = import_open3d()
        scene = o3d.t.geometry.RaycastingScene()
        vertices = triangles.reshape(-1, 3)
        faces = np.arange(len(vertices), dtype=np.uint32).reshape(-1, 3)
        scene.add_triangles(o3d.core.Tensor.from_numpy(vertices), o3d.core.Tensor.from_numpy(faces))
        return scene
    rtcore_scene, TriangleMesh = import_embree()
    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene, triangles)
    return scene


def _tracer(scene, backend: str, threads: int = 1):
    """``trace(rays (M, 6) float32) -> (M,) bool``: is each ray blocked?"""
    if backend == "open3d":
        from ._optional import import_open3d

        o3d = import_open3d()

        def trace(rays):
            tensor = o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays))
            return scene.test_occlusions(tensor, nthreads=threads).numpy()

        return trace

    def trace(rays):
        o = np.ascontiguousarray(rays[:, :3])
        d = np.ascontiguousarray(rays[:, 3:])
        return scene.run(o, d, query="OCCLUDED") != -1

    return trace


def _check_points(name: str, arr, n: int | None = None) -> np.ndarray:
    a = np.asarray(arr, np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or (n is not None and len(a) != n):
        want = f"({n}, 3)" if n is not None else "(N, 3)"
        raise ValueError(f"{name}: expected shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected finite values, got NaN or Inf")
    return a


def disc_triangles(centers, normals, radii, segments: int = 6) -> np.ndarray:
    """Oriented discs as polygons: (N * (segments - 2), 3, 3) float32 triangles.

    Each disc becomes a regular polygon of ``segments`` sides with the disc's area, cut into
    ``segments - 2`` triangles that share its first corner (a square is two triangles).

    Parameters
    ----------
    centers, normals : (N, 3) float
        Disc centres (metres) and unit normals.
    radii : (N,) float or float
        Disc radii (metres).
    """
    c = _check_points("centers", centers)
    n = _check_points("normals", normals, len(c))
    r = np.broadcast_to(np.asarray(radii, np.float64), (len(c),))
    if not np.all(np.isfinite(r)) or np.any(r <= 0):
        raise ValueError("radii: expected finite positive radii")
    if segments < 3:
        raise ValueError(f"segments: expected >= 3, got {segments}")
    from ._kernels import disc_polygons

    out = np.empty((len(c) * (segments - 2), 3, 3), np.float32)
    disc_polygons(c, n, np.ascontiguousarray(r), int(segments), out)
    return out


class ShadowScene:
    """An occluder for shadow rays.

    Parameters
    ----------
    triangles : (T, 3, 3) float
        Triangle vertices, world, metres.
    backend : {"open3d", "embreex"}
        How Embree is reached (module docstring); default ``"open3d"``.
    """

    def __init__(self, triangles, backend: str = "open3d"):
        if backend not in BACKENDS:
            raise ValueError(f"backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
        tri = np.asarray(triangles, np.float32)
        if tri.ndim != 3 or tri.shape[1:] != (3, 3) or len(tri) == 0:
            raise ValueError(f"triangles: expected shape (T, 3, 3) with T >= 1, got {tri.shape}")
        if not np.all(np.isfinite(tri)):
            raise ValueError("triangles: expected finite vertices, got NaN or Inf")
        self.triangles = np.ascontiguousarray(tri)
        self.backend = backend
        self._scene = _build(self.triangles, backend)
        self._id = next(_SCENE_IDS)
        # per axis (a column each): numpy's min over axis 0 of an (M, 3) array is ~20x slower
        corners = self.triangles.reshape(-1, 3)
        extent = [corners[:, k].max() - corners[:, k].min() for k in range(3)]
        self.diagonal = float(np.linalg.norm(extent))

    @classmethod
    def from_mesh(cls, vertices, faces, backend: str = "open3d") -> ShadowScene:
        """From a mesh: vertices (V, 3) float, faces (F, 3) int."""
        v = _check_points("vertices", vertices)
        f = np.asarray(faces)
        if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
            raise ValueError(f"faces: expected an (F, 3) integer array, got {f.dtype} {f.shape}")
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError(f"faces: indices must be in [0, {len(v)}), got {f.min()}..{f.max()}")
        return cls(v[f], backend)

    @classmethod
    def from_discs(
        cls, centers, normals, radii, segments: int = 6, backend: str = "open3d"
    ) -> ShadowScene:
        """From oriented discs (surfels); see :func:`disc_triangles`."""
        return cls(disc_triangles(centers, normals, radii, segments), backend)

    def occluded(self, origins, directions) -> np.ndarray:
        """(R,) bool: does the ray from each origin along its unit direction hit the scene?"""
        o = np.asarray(origins, np.float32)
        d = np.asarray(directions, np.float32)
        if o.shape != d.shape or o.ndim != 2 or o.shape[1] != 3:
            raise ValueError(
                f"origins, directions: expected two (R, 3) arrays, got {o.shape} and {d.shape}"
            )
        if len(o) == 0:
            return np.zeros(0, bool)
        return _tracer(self._scene, self.backend)(np.concatenate([o, d], axis=1))

    def light_visibility(
        self,
        points,
        normals,
        light_dirs,
        *,
        bias: float | None = None,
        start: float = 0.0,
        workers: int = 2,
        batch: int = 1 << 21,
    ) -> np.ndarray:
        """Which lights reach which points.

        Parameters
        ----------
        points, normals : (N, 3) float
            Shaded points (world, metres) and their unit normals.
        light_dirs : (K, 3) float
            Unit directions toward the (distant) lights.
        bias : float, optional
            Ray origins are pushed this far along the normal (metres; default 1e-4 of the
            scene's bounding-box diagonal) against self-shadowing.
        start : float
            Each ray starts this far along its direction from its (pushed) origin, metres
            (default 0): occluders nearer than that along the ray are not seen.
        workers : int
            Cores that trace: threads of the ``"open3d"`` backend (>= 1); with
            ``"embreex"``, 1 traces here and 2 has a helper process trace half the points
            at the same time.
        batch : int
            Rays traced per call (memory bound: 32 bytes a ray).

        Returns
        -------
        (N, K) bool
            True where the light is above the surface (n . l > 0) and not blocked.
        """
        p = _check_points("points", points)
        n = _check_points("normals", normals, len(p))
        ld = _check_points("light_dirs", light_dirs)
        if isinstance(workers, bool) or not isinstance(workers, int | np.integer) or workers < 1:
            raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
        if self.backend == "embreex" and workers > 2:
            raise ValueError(f"workers: the embreex backend takes 1 or 2, got {workers}")
        b = 1e-4 * self.diagonal if bias is None else float(bias)
        if not (np.isfinite(start) and start >= 0):
            raise ValueError(f"start: expected a distance >= 0 in metres, got {start!r}")
        origins = (p + b * n).astype(np.float32)
        n32 = n.astype(np.float32)
        ld32 = ld.astype(np.float32)
        if self.backend == "open3d":
            trace = _tracer(self._scene, "open3d", int(workers))
            return _visibility(trace, origins, n32, ld32, start, batch)
        trace = _tracer(self._scene, "embreex")
        if workers == 1 or len(p) < 4096:
            return _visibility(trace, origins, n32, ld32, start, batch)
        global _SENT_SCENE
        half = len(p) // 2
        helper = _pool()
        send = None if _SENT_SCENE == self._id else self.triangles
        helper.send(self._id, send, origins[half:], n32[half:], ld32, start, batch)
        _SENT_SCENE = self._id
        first = _visibility(trace, origins[:half], n32[:half], ld32, start, batch)
        packed, shape = helper.receive()
        second = np.unpackbits(packed, count=shape[0] * shape[1]).reshape(shape).astype(bool)
        return np.concatenate([first, second])


def _visibility(trace, origins, normals, light_dirs, start, batch) -> np.ndarray:
    """(N, K) bool: lights above each point's surface whose ray ``trace`` finds free."""
    from ._kernels import shadow_rays

    n_pts, k = len(origins), len(light_dirs)
    vis = np.zeros((n_pts, k), bool)
    if n_pts == 0 or k == 0:
        return vis
    step = max(1, batch // k)
    for i in range(0, n_pts, step):
        rays, pairs = shadow_rays(
            origins[i : i + step], normals[i : i + step], light_dirs, np.float32(start)
        )
        if len(rays):
            vis[i : i + step].reshape(-1)[pairs] = ~trace(rays)
    return vis


def _worker_visibility(scene_id, triangles, origins, normals, light_dirs, start, batch):
    """Runs in the helper process (embreex backend); keeps the most recent scene built."""
    scene = _WORKER_SCENES.get(scene_id)
    if scene is None:
        if triangles is None:
            raise RuntimeError(f"shadow helper: scene {scene_id} was never sent")
        _WORKER_SCENES.clear()
        scene = _WORKER_SCENES[scene_id] = _build(triangles, "embreex")
    vis = _visibility(_tracer(scene, "embreex"), origins, normals, light_dirs, start, batch)
    return np.packbits(vis), vis.shape


class _Helper:
    """A helper Python process running :func:`_worker_visibility` on request.

    Started as ``python -m lighting._shadow_worker`` with pickled messages over its standard
    input and output, so nothing of the caller's main module is re-imported (unlike
    multiprocessing's spawn) and no thread state is inherited (unlike fork).
    """

    def __init__(self):
        import os
        import subprocess
        import sys

        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hullsplat.lighting._shadow_worker"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
        )

    def send(self, *args) -> None:
        import pickle
        import struct

        body = pickle.dumps(args, protocol=pickle.HIGHEST_PROTOCOL)
        self.proc.stdin.write(struct.pack("<Q", len(body)))
        self.proc.stdin.write(body)
        self.proc.stdin.flush()

    def receive(self):
        import pickle
        import struct

        head = self.proc.stdout.read(8)
        if len(head) < 8:
            raise RuntimeError("shadow helper process ended unexpectedly")
        (size,) = struct.unpack("<Q", head)
        ok, value = pickle.loads(self.proc.stdout.read(size))
        if not ok:
            raise RuntimeError(f"shadow helper process failed: {value}")
        return value

    def close(self) -> None:
        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=5)
        except Exception:  # noqa: BLE001 - best effort at exit
            self.proc.kill()


def _pool() -> _Helper:
    global _POOL
    if _POOL is None or _POOL.proc.poll() is not None:
        _POOL = _Helper()
        atexit.register(_POOL.close)
    return _POOL


def shutdown_workers() -> None:
    """Stop the helper process (it starts again when next needed)."""
    global _POOL, _SENT_SCENE
    _SENT_SCENE = 0
    if _POOL is not None:
        _POOL.close()
        _POOL = None
