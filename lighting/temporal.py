"""Temporal stability of sampled lights over video, and the mirror-ball video pipeline.

Re-running median cut on every frame of a slowly changing environment makes lights jump:
a small change of the map moves a cut, and a light moves with it. :class:`TemporalSampler`
keeps the partition instead: each frame's lights are the energy centroids and sums of the
*previous* regions over the *new* map, which change continuously with the map. The
partition is renewed when it has gone stale (the energy balance between regions drifted)
or after ``refresh_frames``, and the change is cross-faded over ``fade_frames`` frames
(old and new lights together, weights summing to one), so nothing jumps. The hybrid keeps
its threshold quantile and the partition of the excess; its colours and SH are refitted
every frame (a strictly convex fit, continuous in the map). With a glossy residual
(``SamplerConfig.glossy_shininess``) the hybrid's lights take the first-moment colours of
the excess over the kept regions instead (sums over fixed regions), the SH is fitted to the
rest of the irradiance (linear least squares) and the glossy term is that of the clipped
residual: all continuous in the map as well.

:func:`flicker_ratio` measures what the issue asks: the frame-to-frame change of a relit
static sphere under the sampled lights, against the change of the exact result.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from .envmap import EnvironmentMap, texel_directions
from .glossy import glossy_residual
from .lights import LightSet, Material
from .sampling import (
    METHODS,
    PIXEL_METHODS,
    STATELESS_METHODS,
    GlossyScore,
    SamplerConfig,
    _regions_to_lights,
    _work_map,
    exact_irradiance,
    fibonacci_sphere,
    fit_lights_and_sh,
    fit_sh_to,
    hybrid_thresholds,
    light_irradiance,
    median_cut_regions,
    relative_rms,
    sample_lights,
    split_at_threshold,
)


@dataclass(frozen=True)
class TemporalConfig:
    """How :class:`TemporalSampler` keeps lights steady.

    Attributes
    ----------
    refresh_frames : int
        Renew the partition at least this often (0: only when stale).
    stale_ratio : float
        Renew when the largest region's share of the energy exceeds this many times its
        share right after partitioning.
    fade_frames : int
        Frames over which an old and a new partition are cross-faded.
    """

    refresh_frames: int = 120
    stale_ratio: float = 1.5
    fade_frames: int = 8

    def __post_init__(self):
        if self.refresh_frames < 0 or self.fade_frames < 0 or self.stale_ratio <= 1:
            raise ValueError(
                "TemporalConfig: refresh_frames, fade_frames >= 0 and stale_ratio > 1 expected"
            )


def _scaled(ls: LightSet, w: float) -> LightSet:
    return LightSet(
        ls.directions,
        ls.colors * w,
        None if ls.sh is None else ls.sh * w,
        None if ls.glossy is None else ls.glossy.scaled(w),
    )


def _union(a: LightSet, b: LightSet) -> LightSet:
    sh = None
    if a.sh is not None or b.sh is not None:
        sh = (0 if a.sh is None else a.sh) + (0 if b.sh is None else b.sh)
    glossy = a.glossy if b.glossy is None else b.glossy
    if a.glossy is not None and b.glossy is not None:
        glossy = a.glossy.plus(b.glossy)
    return LightSet(
        np.concatenate([a.directions, b.directions]),
        np.concatenate([a.colors, b.colors]),
        sh,
        glossy,
    )


class TemporalSampler:
    """Samples lights frame after frame without flicker (see the module doc).

    Parameters
    ----------
    k : int
    method : str
        One of :data:`lighting.sampling.METHODS`; ``ll``, ``ca`` and ``sh`` are continuous
        in the map already and pass through.
    cfg : SamplerConfig, optional
    temporal : TemporalConfig, optional
    """

    def __init__(self, k: int, method: str = "hybrid", cfg=None, temporal=None):
        if method not in METHODS:
            raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
        self.k = k
        self.method = method
        self.cfg = cfg or SamplerConfig()
        self.temporal = temporal or TemporalConfig()
        self._regions = None
        self._old_regions = None
        self._fade = 0
        self._age = 0
        self._share0 = 1.0
        self._quantile = None
        self._fit = None

    def reset(self) -> None:
        """Forget the partition (the next frame partitions afresh, without a fade)."""
        self._regions = self._old_regions = None
        self._fade = self._age = 0

    # -- the per-region light sets -------------------------------------------------------
    def _lights(self, env: EnvironmentMap, regions, *, glossy: bool = True) -> LightSet:
        """The light set of ``regions`` over ``env``; ``glossy=False`` leaves the glossy
        residual out (scoring needs only the lights and SH)."""
        if self.method == "median_cut":
            return _regions_to_lights(
                env.data, env.solid_angles(), env.directions(), regions, self.cfg.first_moment
            )
        residual, excess = split_at_threshold(env, self._threshold(env))
        if excess.data.max() <= 0 or len(regions) == 0:
            moment = LightSet(np.zeros((0, 3)), np.zeros((0, 3)))
        else:
            moment = _regions_to_lights(
                excess.data, excess.solid_angles(), excess.directions(), regions, True
            )
        if self.cfg.glossy_shininess is not None:
            g = None
            if glossy:
                g = glossy_residual(residual, self.cfg.glossy_shininess, size=self.cfg.glossy_size)
            normals, target = self._fit_target(env)
            return fit_sh_to(LightSet(moment.directions, moment.colors, glossy=g), normals, target)
        normals, target = self._fit_target(env)
        colors, sh, _ = fit_lights_and_sh(moment.directions, normals, target)
        return LightSet(moment.directions, colors, sh=sh.astype(np.float32))

    def _threshold(self, env) -> float:
        return float(hybrid_thresholds(env, [self._quantile])[0])

    def _fit_target(self, env):
        h = max(4, min(self.cfg.hybrid_eval_height, env.height))
        h = max(h, int(np.ceil(np.sqrt(4 * (self.k + 9) / 2))))
        normals = texel_directions(h).reshape(-1, 3)
        coarse = env.downsampled(min(env.height, 2 * h))
        return normals, exact_irradiance(coarse, normals)

    def _partition(self, env: EnvironmentMap):
        if self.method == "median_cut":
            return median_cut_regions(env, self.k, by_extent=self.cfg.median_cut_by_extent)
        if self._quantile is None or self._age == 0:
            self._quantile = self._choose_quantile(env)
        _, excess = split_at_threshold(env, self._threshold(env))
        if excess.data.max() <= 0:
            return np.zeros((0, 4), np.int64)
        return median_cut_regions(excess, self.k, by_extent=self.cfg.median_cut_by_extent)

    def _choose_quantile(self, env) -> float:
        """The hybrid's quantile with the smallest irradiance error on this map (with a
        glossy residual: the smallest ``sqrt(e_irr^2 + e_spec^2)``, as in
        :func:`lighting.sampling.hybrid`)."""
        normals = fibonacci_sphere(max(1000, 4 * (self.k + 9)))
        exact = exact_irradiance(env, normals)
        spec = None
        if self.cfg.glossy_shininess is not None:
            spec = GlossyScore(env, self.cfg.glossy_shininess, normals)
        best, best_err = self.cfg.hybrid_quantiles[0], np.inf
        for q in self.cfg.hybrid_quantiles:
            self._quantile = q
            _, excess = split_at_threshold(env, self._threshold(env))
            regions = (
                median_cut_regions(excess, self.k, by_extent=self.cfg.median_cut_by_extent)
                if excess.data.max() > 0
                else np.zeros((0, 4), np.int64)
            )
            ls = self._lights(env, regions, glossy=False)
            err = relative_rms(light_irradiance(ls, normals), exact)
            if spec is not None:
                err = float(np.hypot(err, spec.error(ls, spec.excess_sum(excess))))
            if err < best_err:
                best, best_err = q, err
        return best

    def _max_share(self, env, regions) -> float:
        if len(regions) == 0:
            return 1.0
        src = env
        if self.method == "hybrid":
            _, src = split_at_threshold(env, self._threshold(env))
        e = (src.data.astype(np.float64) @ np.array([0.2126, 0.7152, 0.0722])) * src.solid_angles()
        tot = e.sum()
        if tot <= 0:
            return 1.0
        return max(e[r0:r1, c0:c1].sum() for r0, r1, c0, c1 in regions) / tot

    # -- per frame ---------------------------------------------------------------------------
    def __call__(self, source) -> LightSet:
        """The lights of the next frame (an EnvironmentMap or an UnwrappedBall)."""
        env = source if isinstance(source, EnvironmentMap) else getattr(source, "env", None)
        if not isinstance(env, EnvironmentMap):
            raise TypeError(
                f"source: expected an EnvironmentMap or an UnwrappedBall, got {type(source).__name__}"
            )
        if self.method in STATELESS_METHODS:
            return sample_lights(env, self.k, self.method, self.cfg)
        env = _work_map(env, self.cfg)
        tc = self.temporal
        if self._regions is None:
            self._age = 0
            self._regions = self._partition(env)
            self._share0 = self._max_share(env, self._regions)
        else:
            self._age += 1
            stale = self._max_share(env, self._regions) > tc.stale_ratio * self._share0
            due = tc.refresh_frames and self._age >= tc.refresh_frames
            if (stale or due) and self._fade == 0:
                self._old_regions = self._regions
                self._age = 0
                self._regions = self._partition(env)
                self._share0 = self._max_share(env, self._regions)
                self._fade = tc.fade_frames
        new = self._lights(env, self._regions)
        if self._fade > 0 and self._old_regions is not None:
            w = 1.0 - self._fade / (tc.fade_frames + 1)
            old = self._lights(env, self._old_regions)
            self._fade -= 1
            if self._fade == 0:
                self._old_regions = None
            return _union(_scaled(old, 1 - w), _scaled(new, w))
        return new


# ---------------------------------------------------------------------------------------------
# Measuring flicker.


def sphere_normals(size: int = 64) -> np.ndarray:
    """(P, 3) float32 normals of the visible pixels of a unit sphere seen along -Z
    (orthographic, ``size`` x ``size`` image, viewer at +Z)."""
    y, x = np.mgrid[0:size, 0:size]
    u = (x + 0.5) / size * 2 - 1
    v = 1 - (y + 0.5) / size * 2
    inside = u * u + v * v < 1
    n = np.stack([u, v, np.sqrt(np.maximum(1 - u * u - v * v, 0))], axis=-1)[inside]
    return n.astype(np.float32)


def relit_sphere(lights: LightSet, material: Material, size: int = 64, albedo=0.8) -> np.ndarray:
    """(P, 3) float32 radiance of the visible pixels of a sphere relit by ``lights``."""
    from .shading import shade

    n = sphere_normals(size)
    view = np.broadcast_to(np.array([0.0, 0.0, 1.0], np.float32), n.shape).copy()
    alb = np.broadcast_to(np.asarray(albedo, np.float32), n.shape).copy()
    return shade(n, view, alb, lights, material)


def flicker_ratio(sampled: list, exact: list) -> float:
    """Mean frame-to-frame RMS change of the sampled images over that of the exact ones.

    1 means the sampled result changes exactly as much as the truth; flicker shows as more.
    """
    if len(sampled) != len(exact) or len(sampled) < 2:
        raise ValueError("sampled, exact: expected two sequences of the same length >= 2")

    def change(seq):
        return np.mean(
            [
                np.sqrt(np.mean((np.asarray(b) - np.asarray(a)) ** 2))
                for a, b in zip(seq[:-1], seq[1:], strict=True)
            ]
        )

    ref = change(exact)
    return float(change(sampled) / ref) if ref > 0 else np.inf


# ---------------------------------------------------------------------------------------------
# Mirror-ball video -> lights.


@dataclass(frozen=True)
class VideoConfig:
    """The mirror-ball video pipeline.

    Attributes
    ----------
    keep_last_on_loss : bool
        When the ball is not found in a frame, return the previous frame's lights with a
        warning instead of raising (raising is the default).
    move_tolerance_px : float
        The ball geometry (and the samplers' precomputation) is renewed when the tracked
        circle moves or grows more than this.
    ball_radius : float
        Ball radius in metres when placing the ball from its circle (directions do not
        depend on it).
    """

    keep_last_on_loss: bool = False
    move_tolerance_px: float = 0.5
    ball_radius: float = 1.0


class BallVideoLights:
    """Frames of a mirror-ball video in, light sets out: track the ball, place it in the
    probe camera's world, sample (LL / CA straight from the pixels; other methods through
    an unwrapped map and a :class:`TemporalSampler`).

    Several videos of the same ball filmed at once from different sides (``camera`` a
    sequence, each frame a sequence of one image per view) are tracked one by one and
    sampled together (:class:`lighting.sampling.BallLightSampler`: each view fills the
    others' blind spots).

    Parameters
    ----------
    camera : camera-like or sequence of camera-like
        The probe camera (``K``, ``R``, ``t``, ``width``, ``height``), or one per view, all
        in one world.
    k, method, cfg : see :func:`lighting.sampling.sample_lights`
    detect : BallDetectConfig, optional
    unwrap : UnwrapConfig, optional
        Its blind spots left None are computed from the geometry
        (:meth:`lighting.mirrorball.UnwrapConfig.resolved`).
    video : VideoConfig, optional
    initial : BallCircle or (cx, cy, radius), optional
        The user's circle (pixels): used as it is on every frame, with no search and no
        tracking (the ball and the probe camera stand still). Its radius must be positive
        and its centre inside the frames (ValueError naming ``initial_name``). With several
        views, a sequence of one circle (or None: tracked) per view.
    initial_name : str
        What to call ``initial`` in errors (the command line's ``--probe-circle``).

    Attributes
    ----------
    last_circle : BallCircle or None
        The circle the last frame's lights were sampled on (the first view's).
    last_circles : list of BallCircle
        Every view's, in order.
    circle_given : bool
        Whether the (first view's) circle is the user's (``initial``).
    circles_given : list of bool
        The same for every view.
    """

    def __init__(
        self,
        camera,
        k: int,
        method: str = "ll",
        cfg=None,
        *,
        detect=None,
        unwrap=None,
        video=None,
        initial=None,
        temporal=None,
        initial_name: str = "initial",
    ):
        from .mirrorball import BallDetectConfig, BallTracker, UnwrapConfig, check_circle

        self.cameras = list(camera) if isinstance(camera, (list, tuple)) else [camera]
        n = len(self.cameras)
        if n == 0:
            raise ValueError("camera: expected a probe camera or a sequence of them, got none")
        self.camera = self.cameras[0]
        self.k, self.method = k, method
        self.cfg = cfg or SamplerConfig()
        self.unwrap = unwrap or UnwrapConfig()
        self.video = video or VideoConfig()
        self.initial_name = initial_name
        given = [initial] if n == 1 else list(initial or [None] * n)
        if len(given) != n:
            raise ValueError(
                f"{initial_name}: expected {n} circles (or None), one per view, got {len(given)}"
            )
        self.givens = [
            None if c is None else check_circle(c, name=self._view_name(initial_name, v))
            for v, c in enumerate(given)
        ]
        self.given = self.givens[0]
        self.circles_given = [c is not None for c in self.givens]
        self.circle_given = self.circles_given[0]
        self.trackers = [BallTracker(detect or BallDetectConfig()) for _ in range(n)]
        self.tracker = self.trackers[0]
        self._temporal = TemporalSampler(k, method, self.cfg, temporal)
        self._sampler = None
        self._circles = None
        self.last_lights: LightSet | None = None
        self.last_circles: list = []
        self.last_circle = None

    def _view_name(self, name: str, v: int) -> str:
        return name if len(self.cameras) == 1 else f"{name} (view {v})"

    def _circle_of(self, v: int, frame, name: str):
        """View ``v``'s circle in this frame: the user's (checked against the frame once)
        or the tracker's."""
        from .mirrorball import check_circle

        given = self.givens[v]
        if given is None:
            return self.trackers[v].update(frame, name=name)
        if self._circles is None:
            check_circle(
                given, np.shape(frame), name=self._view_name(self.initial_name, v), frame=name
            )
        return given

    def __call__(self, frame, *, name="frame") -> LightSet:
        """The lights of one frame: an (H, W, 3) image (uint8 sRGB or float linear), or
        with several views a sequence of one per view; ``name`` (what errors call the
        frame) a string, or one per view."""
        from .mirrorball import BallNotFoundError, ball_from_circle
        from .sampling import BallLightSampler

        n = len(self.cameras)
        frames = [frame] if n == 1 else list(frame)
        if len(frames) != n:
            raise ValueError(f"{name}: expected {n} frames, one per ball view, got {len(frames)}")
        if isinstance(name, str):
            names = [name] if n == 1 else [f"{name} (view {v})" for v in range(n)]
        else:
            names = list(name)
        try:
            circles = [
                self._circle_of(v, f, nm)
                for v, (f, nm) in enumerate(zip(frames, names, strict=True))
            ]
        except BallNotFoundError as e:
            if self.video.keep_last_on_loss and self.last_lights is not None:
                warnings.warn(f"{e}; keeping the previous frame's lights", stacklevel=2)
                return self.last_lights
            raise
        tol = self.video.move_tolerance_px
        moved = self._circles is None or any(
            max(abs(c.cx - c0.cx), abs(c.cy - c0.cy), abs(c.radius - c0.radius)) > tol
            for c, c0 in zip(circles, self._circles, strict=True)
        )
        if moved:
            geoms = [
                ball_from_circle(cam, c, self.video.ball_radius)
                for cam, c in zip(self.cameras, circles, strict=True)
            ]
            self._sampler = BallLightSampler(
                geoms if n > 1 else geoms[0], self.k, self.method, self.cfg, self.unwrap
            )
            self._circles = circles
        views, what = (frames, names) if n > 1 else (frames[0], names[0])
        if self.method in PIXEL_METHODS:
            lights = self._sampler(views, name=what)
        else:
            lights = self._temporal(self._sampler.unwrap(views, name=what).env)
        self.last_lights = lights
        self.last_circles = circles
        self.last_circle = circles[0]
        return lights
