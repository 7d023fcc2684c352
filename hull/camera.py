"""The pinhole camera model shared by every stage of hullsplat.

Convention (DESIGN.md): OpenCV pinhole, camera x right, y down, z forward;
``x_cam = R @ x_world + t``; pixel centres at integer coordinates with the origin
at the top-left pixel. Units are metres for positions, pixels for K.

The two conversions to and from the OpenGL camera-to-world matrix (used by
nerfstudio's ``transforms.json`` and by pyrender) live here and nowhere else:
:meth:`Camera.to_opengl_c2w` and :meth:`Camera.from_opengl_c2w`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

# Flips camera y and z: OpenCV (y down, z forward) <-> OpenGL (y up, z backward).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0])


def _as_matrix(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    # a copy (the caller's array stays writable), in C order: a kernel is compiled once per
    # memory layout, and a transposed rotation (an importer's R.T) would be another
    arr = np.array(value, dtype=np.float64, order="C")
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got NaN or Inf in {arr.tolist()}")
    return arr


@dataclass(frozen=True, eq=False)
class Camera:
    """An OpenCV pinhole camera.

    Parameters
    ----------
    K : (3, 3) float64
        Intrinsic matrix in pixels: ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.
    R : (3, 3) float64
        World-to-camera rotation (proper: ``det(R) = +1``).
    t : (3,) float64
        World-to-camera translation in metres; ``x_cam = R @ x_world + t``.
    width, height : int
        Image size in pixels.
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    def __post_init__(self):
        K = _as_matrix("K", self.K, (3, 3))
        R = _as_matrix("R", self.R, (3, 3))
        t = _as_matrix("t", np.asarray(self.t, dtype=np.float64).reshape(-1), (3,))
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise ValueError(f"K: expected positive focal lengths, got fx={K[0, 0]}, fy={K[1, 1]}")
        if abs(K[2, 2] - 1.0) > 1e-9 or abs(K[1, 0]) > 1e-9 or abs(K[2, 0]) + abs(K[2, 1]) > 1e-9:
            raise ValueError(
                f"K: expected an upper-triangular matrix with K[2,2]=1, got {K.tolist()}"
            )
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError(f"R: expected a proper rotation matrix, got {R.tolist()}")
        w, h = int(self.width), int(self.height)
        if w <= 0 or h <= 0 or w != self.width or h != self.height:
            raise ValueError(
                f"width, height: expected positive integers, got {self.width}x{self.height}"
            )
        for name, arr in (("K", K), ("R", R), ("t", t)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "width", w)
        object.__setattr__(self, "height", h)

    @classmethod
    def _valid(cls, K, R, t, width: int, height: int) -> Camera:
        """A camera made from parts known to be valid (read-only float64 arrays of the right
        shapes, a proper rotation, positive integer sizes), without checking them again:
        the derived cameras of :meth:`scaled` and :meth:`cropped`."""
        self = object.__new__(cls)
        for name, value in (("K", K), ("R", R), ("t", t), ("width", width), ("height", height)):
            if isinstance(value, np.ndarray):
                if not value.flags.c_contiguous:  # one memory layout (see _as_matrix)
                    value = np.ascontiguousarray(value)
                if value.flags.writeable:
                    value.setflags(write=False)
            object.__setattr__(self, name, value)
        return self

    # ------------------------------------------------------------------ basics
    # (a camera never changes: what is derived from it is computed once)
    @functools.cached_property
    def center(self) -> np.ndarray:
        """(3,) float64, read-only — the camera centre in world coordinates, ``-R^T t``."""
        c = -self.R.T @ self.t
        c.setflags(write=False)
        return c

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) of the image, as numpy arrays have it."""
        return (self.height, self.width)

    @functools.cached_property
    def P(self) -> np.ndarray:
        """(3, 4) float64, read-only — the projection matrix ``K [R | t]``."""
        P = self.K @ np.hstack([self.R, self.t[:, None]])
        P.setflags(write=False)
        return P

    def __eq__(self, other) -> bool:
        if not isinstance(other, Camera):
            return NotImplemented
        return (
            self.width == other.width
            and self.height == other.height
            and np.array_equal(self.K, other.K)
            and np.array_equal(self.R, other.R)
            and np.array_equal(self.t, other.t)
        )

    def __hash__(self) -> int:
        return hash((self.width, self.height, self.K.tobytes(), self.R.tobytes(), self.t.tobytes()))

    def __repr__(self) -> str:
        c = self.center
        return (
            f"Camera({self.width}x{self.height}, f=({self.fx:.4g}, {self.fy:.4g}), "
            f"c=({self.cx:.4g}, {self.cy:.4g}), centre=({c[0]:.4g}, {c[1]:.4g}, {c[2]:.4g}))"
        )

    # ------------------------------------------------------------ projection
    def world_to_camera(self, points: np.ndarray) -> np.ndarray:
        """Points in camera coordinates.

        Parameters
        ----------
        points : (N, 3) float
            World points, metres.

        Returns
        -------
        (N, 3) float64
            ``R @ p + t`` for every point.
        """
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points: expected shape (N, 3), got {pts.shape}")
        return pts @ self.R.T + self.t

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Project world points into the image.

        Parameters
        ----------
        points : (N, 3) float
            World points, metres.

        Returns
        -------
        uv : (N, 2) float64
            Pixel coordinates (x right, y down; pixel centres at integers). NaN where
            the point is not in front of the camera.
        depth : (N,) float64
            Depth along the camera's +z axis, metres.
        valid : (N,) bool
            True where the point lies in front of the camera (depth > 0).
        """
        pc = self.world_to_camera(points)
        depth = pc[:, 2]
        valid = depth > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = pc[:, 0] / depth
            yn = pc[:, 1] / depth
        u = self.K[0, 0] * xn + self.K[0, 1] * yn + self.K[0, 2]
        v = self.K[1, 1] * yn + self.K[1, 2]
        uv = np.stack([u, v], axis=1)
        uv[~valid] = np.nan
        return uv, depth, valid

    def pixel_rays(self, uv: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """World-space rays through pixels.

        Parameters
        ----------
        uv : (N, 2) float, optional
            Pixel coordinates. When omitted, every pixel centre of the image, row by row.

        Returns
        -------
        origin : (3,) float64
            The camera centre (every ray starts there).
        directions : (N, 2) -> (N, 3) float64, or (H, W, 3) when ``uv`` is omitted
            Unit directions in world coordinates.
        """
        if uv is None:
            ys, xs = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
            pix = np.stack([xs.ravel(), ys.ravel()], axis=1)
        else:
            pix = np.asarray(uv, dtype=np.float64)
            if pix.ndim != 2 or pix.shape[1] != 2:
                raise ValueError(f"uv: expected shape (N, 2), got {pix.shape}")
        homo = np.hstack([pix, np.ones((len(pix), 1))])
        d_cam = homo @ np.linalg.inv(self.K).T
        d_world = d_cam @ self.R  # (R^T d)^T = d^T R
        d_world /= np.linalg.norm(d_world, axis=1, keepdims=True)
        if uv is None:
            d_world = d_world.reshape(self.height, self.width, 3)
        return self.center, d_world

    def camera_rays(self) -> np.ndarray:
        """(H, W, 3) float64 — per-pixel direction in camera coordinates with z = 1.

        Multiplying by a depth map (metres along z) gives camera-space points.
        """
        ys, xs = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        Kinv = np.linalg.inv(self.K)
        x = Kinv[0, 0] * xs + Kinv[0, 1] * ys + Kinv[0, 2]
        y = Kinv[1, 1] * ys + Kinv[1, 2]
        return np.stack([x, y, np.ones_like(x)], axis=-1)

    # ----------------------------------------------------------- constructors
    @staticmethod
    def intrinsics(width: int, height: int, fov_y_deg: float) -> np.ndarray:
        """(3, 3) float64 — K for a vertical field of view, principal point at the centre."""
        if not 0 < fov_y_deg < 180:
            raise ValueError(f"fov_y_deg: expected a value in (0, 180), got {fov_y_deg}")
        f = 0.5 * height / np.tan(np.radians(fov_y_deg) / 2)
        return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])

    @classmethod
    def look_at(
        cls,
        eye,
        target,
        up=(0.0, 1.0, 0.0),
        *,
        width: int,
        height: int,
        fov_y_deg: float | None = None,
        K: np.ndarray | None = None,
    ) -> Camera:
        """A camera at ``eye`` looking at ``target``, image up along ``up``.

        Parameters
        ----------
        eye, target, up : (3,) float
            Camera centre and look-at point (metres), and the world's up direction.
        width, height : int
            Image size in pixels.
        fov_y_deg : float, optional
            Vertical field of view in degrees (principal point at the image centre).
        K : (3, 3) float, optional
            Intrinsics; give this or ``fov_y_deg``.
        """
        eye = _as_matrix("eye", eye, (3,))
        target = _as_matrix("target", target, (3,))
        up = _as_matrix("up", up, (3,))
        if (K is None) == (fov_y_deg is None):
            raise ValueError("look_at: give exactly one of fov_y_deg and K")
        if K is None:
            K = cls.intrinsics(width, height, fov_y_deg)
        z = target - eye
        if np.linalg.norm(z) < 1e-12:
            raise ValueError(f"look_at: eye and target coincide at {eye.tolist()}")
        z = z / np.linalg.norm(z)
        x = np.cross(-up, z)  # right-handed: x = y cross z with camera y down (= -up)
        if np.linalg.norm(x) < 1e-9:
            raise ValueError(f"look_at: up {up.tolist()} is parallel to the viewing direction")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        return cls(K, R, -R @ eye, width, height)

    @classmethod
    def from_projection(cls, P: np.ndarray, width: int, height: int) -> Camera:
        """Decompose a 3x4 projection matrix ``P ~ K [R | t]``.

        The RQ decomposition's signs are fixed so that K has a positive diagonal and R
        is a proper rotation; P's overall scale (and sign) is removed.

        Parameters
        ----------
        P : (3, 4) float
            Projection matrix with ``P @ [X, 1] = d * [u, v, 1]``.
        width, height : int
            Image size in pixels.
        """
        P = _as_matrix("P", P, (3, 4))
        M = P[:, :3]
        if np.linalg.matrix_rank(P) < 3 or abs(np.linalg.det(M)) < 1e-12 * np.abs(M).max() ** 3:
            raise ValueError(
                f"P: expected a projection matrix of rank 3 with invertible left 3x3, got {P.tolist()}"
            )
        # A proper rotation needs det(M) > 0 with K's diagonal positive: flip P's sign if not.
        if np.linalg.det(M) < 0:
            P = -P
            M = -M
        K, R = _rq(M)
        signs = np.diag(np.sign(np.diag(K)))
        K = K @ signs
        R = signs @ R
        t = np.linalg.solve(K, P[:, 3])  # P = K [R | K^-1 p4]
        return cls(K / K[2, 2], R, t, width, height)  # dividing K only rescales P

    @classmethod
    def from_opengl_c2w(cls, c2w: np.ndarray, K: np.ndarray, width: int, height: int) -> Camera:
        """From an OpenGL camera-to-world matrix (x right, y up, looking down -z).

        Parameters
        ----------
        c2w : (4, 4) or (3, 4) float
            Camera-to-world transform as nerfstudio's ``transform_matrix`` and pyrender's
            camera pose have it.
        K : (3, 3) float
            Intrinsics in the OpenCV pixel convention.
        """
        c2w = np.asarray(c2w, dtype=np.float64)
        if c2w.shape not in ((4, 4), (3, 4)):
            raise ValueError(f"c2w: expected shape (4, 4) or (3, 4), got {c2w.shape}")
        c2w = _as_matrix("c2w", c2w[:3], (3, 4))
        R_c2w_cv = c2w[:, :3] @ _CV_TO_GL
        R = R_c2w_cv.T
        return cls(K, R, -R @ c2w[:, 3], width, height)

    def to_opengl_c2w(self) -> np.ndarray:
        """(4, 4) float64 — the OpenGL camera-to-world matrix (inverse of :meth:`from_opengl_c2w`)."""
        c2w = np.eye(4)
        c2w[:3, :3] = self.R.T @ _CV_TO_GL
        c2w[:3, 3] = self.center
        return c2w

    # -------------------------------------------------------- image geometry
    def scaled(self, factor: float) -> Camera:
        """The same camera for an image resized by ``factor`` (pixel centres kept consistent)."""
        if not factor > 0:
            raise ValueError(f"factor: expected a positive number, got {factor}")
        memo = self.__dict__.setdefault("_scaled_memo", {})  # the stages ask every frame
        if factor not in memo:
            memo[factor] = self._rescaled(factor)
        return memo[factor]

    def _rescaled(self, factor: float) -> Camera:
        w = int(round(self.width * factor))
        h = int(round(self.height * factor))
        sx, sy = w / self.width, h / self.height
        K = self.K.copy()
        K[0, :] *= sx
        K[1, :] *= sy
        K[0, 2] = (self.K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (self.K[1, 2] + 0.5) * sy - 0.5
        K[2] = [0, 0, 1]
        if w <= 0 or h <= 0:
            raise ValueError(
                f"factor: {factor} leaves no pixel of a {self.width}x{self.height} image"
            )
        return Camera._valid(K, self.R, self.t, w, h)

    def cropped(self, x0: int, y0: int, width: int, height: int) -> Camera:
        """The camera of the sub-image ``[y0:y0+height, x0:x0+width]``."""
        w, h = int(width), int(height)
        if w <= 0 or h <= 0 or w != width or h != height:
            raise ValueError(f"crop size: expected positive integers, got {width}x{height}")
        K = self.K.copy()
        K[0, 2] -= x0
        K[1, 2] -= y0
        return Camera._valid(K, self.R, self.t, w, h)

    # -------------------------------------------------------------- dict I/O
    def to_dict(self) -> dict:
        """A JSON-ready dict: K, R, t as nested lists, width, height."""
        return {
            "K": self.K.tolist(),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "width": self.width,
            "height": self.height,
        }

    @classmethod
    def from_dict(cls, d: dict, where: str = "camera") -> Camera:
        """Inverse of :meth:`to_dict`; ``where`` names the source in error messages."""
        missing = [k for k in ("K", "R", "t", "width", "height") if k not in d]
        if missing:
            raise ValueError(f"{where}: missing field(s) {', '.join(missing)}")
        try:
            return cls(
                np.array(d["K"]), np.array(d["R"]), np.array(d["t"]), d["width"], d["height"]
            )
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None


def _rq(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RQ decomposition of a 3x3 matrix: ``M = Rt @ Q`` with Rt upper triangular, Q orthogonal."""
    flip = np.eye(3)[::-1]
    q, r = np.linalg.qr((flip @ M).T)
    Rt = flip @ r.T @ flip
    Q = flip @ q.T
    return Rt, Q
