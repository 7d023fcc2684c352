"""The unlit (pass-through) shading mode: ``PipelineConfig.shading = "unlit"``.

The image is the view-dependent texture itself, through the same splatting and visibility
as a lit frame, with no lights sampled; ``"lit"`` (the default) leaves the presets as they
were.
"""

import numpy as np
import pytest
import scipy.ndimage as ndi
from hullsplat.hull.camera import Camera
from hullsplat.hull.dataset import Dataset, linear_to_srgb8
from hullsplat.lighting.hdr_io import read_exr
from hullsplat.lighting.lights import LightSet
from hullsplat.splat.render import RenderConfig, render_surfels
from hullsplat.splat.surfels import Surfels
from hullsplat.tools.cli import main
from hullsplat.tools.modes import PipelineConfig, apply_overrides, preset
from hullsplat.tools.pipeline import FrameInput, Pipeline, ProbeSource, dataset_frames

# The `tiny` fixture (the tiny recipe's data set) is in conftest.py.


def _relit(ds, cfg, probe=None):
    probe = probe or ProbeSource.from_dataset(ds)
    return list(Pipeline(ds.virtual_camera, probe.camera, cfg).run(dataset_frames(ds, probe)))


def _psnr8(image, reference, where) -> float:
    """PSNR (dB) of two linear RGB images as 8-bit sRGB codes (peak 255) at ``where``."""
    d = linear_to_srgb8(image)[where].astype(np.float64) - linear_to_srgb8(reference)[where]
    mse = float(np.mean(d * d))
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0**2 / mse)


# ------------------------------------------------------------------------------ the setting
def test_shading_is_lit_by_default_and_parses_from_set():
    assert PipelineConfig().shading == "lit"
    assert preset("fast").shading == preset("quality").shading == "lit"
    assert apply_overrides(preset("fast"), ["shading=unlit"]).shading == "unlit"
    assert apply_overrides(preset("quality"), ["shading = lit"]) == preset("quality")
    with pytest.raises(ValueError, match=r"^shading: expected one of lit, unlit, got 'glossy'"):
        apply_overrides(preset("fast"), ["shading=glossy"])
    with pytest.raises(ValueError, match="shading: expected one of lit, unlit"):
        PipelineConfig(shading="Unlit")


def test_lit_shading_leaves_the_presets_bit_identical(tiny):
    # The presets' own images against the same presets with shading=lit set explicitly,
    # through --set's parser: equal to the bit. (Before and after the unlit mode was added
    # the fast and quality images of all three tiny frames were compared the same way,
    # with the earlier code: equal to the bit.)
    ds = Dataset(tiny)
    for mode in ("fast", "quality"):
        lit = apply_overrides(preset(mode), ["shading=lit"])
        for a, b in zip(_relit(ds, preset(mode)), _relit(ds, lit), strict=True):
            np.testing.assert_array_equal(a.image, b.image)
            assert a.stats == b.stats and a.stats["lights"] > 0  # lit: lights sampled


# ------------------------------------------------------------------------------ the image
def test_unlit_image_inside_the_mask_is_the_texture_map(tiny):
    ds = Dataset(tiny)
    fast = apply_overrides(preset("fast"), ["shading=unlit"])
    hard = apply_overrides(fast, ["feather_px=0"])
    every = apply_overrides(hard, ["simplify=none"])
    lit = _relit(ds, preset("fast"))
    for r_fast, r_hard, r_every, r_lit in zip(
        _relit(ds, fast), _relit(ds, hard), _relit(ds, every), lit, strict=True
    ):
        mask = np.isfinite(r_hard.depth)  # the hull's pixels, where the texture map is
        assert mask.sum() > 500  # the tiny object covers ~900-1200 pixels
        assert r_hard.stats["lights"] == 0 and "lights" not in r_hard.timings
        # One surfel per pixel, hard edge: each pixel is its own surfel's texture colour.
        # Measured 40.3 dB to inf over the three frames (the few pixels off are where a
        # neighbour's tilted disc lies in front): 38 dB leaves a margin.
        assert _psnr8(r_every.image, r_every.color, mask) >= 38.0
        # The fast preset's simplified surfels carry their block's colour: measured
        # 36.0-44.2 dB, so 32 dB allows for that and nothing more (a lit image, or a
        # texture from the wrong place, scores below 20 dB: see the last check).
        assert _psnr8(r_hard.image, r_hard.color, mask) >= 32.0
        # The fast preset as it is fades its outline over 3 pixels: 4 pixels inside the
        # mask it is the texture again (measured 35.1-42.9 dB).
        inner = ndi.binary_erosion(mask, iterations=4)
        assert inner.sum() > 100
        assert _psnr8(r_fast.image, r_fast.color, inner) >= 32.0
        # the same frame lit is not the texture (measured 14.5-15.2 dB): the checks above tell
        # the modes apart
        assert _psnr8(r_lit.image, r_lit.color, mask) < 20.0


def test_unlit_needs_no_probe_and_lit_says_it_does(tiny):
    ds = Dataset(tiny)
    frame = FrameInput(0, ds.cameras, ds.masks(0), ds.images(0), None)
    unlit = apply_overrides(preset("quality"), ["shading=unlit"])  # shadows off with it
    pipe = Pipeline(ds.virtual_camera, None, unlit)  # no probe camera either
    r = pipe.process(frame)
    assert r.stats["lights"] == 0 and "shadows" not in r.timings
    assert r.coverage.shape == r.image.shape[:2] and r.coverage.sum() > 500
    # the lights given by a caller (the frame pool) are not used
    lights = LightSet(np.array([[0.0, 1.0, 0.0]]), np.array([[5.0, 5.0, 5.0]]))
    np.testing.assert_array_equal(pipe.process(frame, lights=lights).image, r.image)
    with pytest.raises(ValueError, match="probe: frame 0 has no probe frame"):
        Pipeline(ds.virtual_camera, ds.probe.camera, "fast").process(frame)


def test_run_with_set_shading_unlit_writes_the_unlit_frames(tiny, tmp_path):
    # through the command line and the frame pool (two workers): the lights it samples in
    # frame order are none, and the EXR frames are the pipeline's unlit images
    out = tmp_path / "run"
    argv = ["run", str(tiny), "--out", str(out), "--quiet", "--exr", "--workers", "2"]
    assert main([*argv, "--set", "shading=unlit"]) == 0
    ds = Dataset(tiny)
    expected = _relit(ds, apply_overrides(preset("fast"), ["shading=unlit"]))
    for r in expected:
        np.testing.assert_array_equal(read_exr(out / "frames" / f"{r.index:06d}.exr"), r.image)
        assert float(r.image.max()) > 0


# ------------------------------------------------------------------------------ renderer
def test_render_surfels_without_lights_draws_the_albedo():
    # Two facing discs 2 m in front of a 9x9 camera (f = 9 px): each covers the pixels of
    # its half exactly with its albedo, the rest is the background.
    cam = Camera(np.array([[9.0, 0, 4], [0, 9.0, 4], [0, 0, 1]]), np.eye(3), np.zeros(3), 9, 9)
    surfels = Surfels(
        positions=np.array([[-0.45, 0.0, 2.0], [0.45, 0.0, 2.0]], np.float32),
        normals=np.array([[0, 0, -1.0], [0, 0, -1.0]], np.float32),
        radii=np.array([0.4, 0.4], np.float32),
        albedo=np.array([[0.2, 0.4, 0.6], [0.9, 0.1, 0.3]], np.float32),
    )
    cfg = RenderConfig(mode="disc", background=(0.05, 0.05, 0.05))
    r = render_surfels(surfels, cam, None, cfg=cfg)
    left, right = r.mask[:, :4], r.mask[:, 5:]
    assert left.sum() > 4 and right.sum() > 4
    np.testing.assert_array_equal(
        r.image[:, :4][left], np.broadcast_to(surfels.albedo[0], (left.sum(), 3))
    )
    np.testing.assert_array_equal(
        r.image[:, 5:][right], np.broadcast_to(surfels.albedo[1], (right.sum(), 3))
    )
    np.testing.assert_array_equal(r.image[~r.mask], np.full(((~r.mask).sum(), 3), 0.05, np.float32))
    lit = render_surfels(surfels, cam, LightSet(np.array([[0, 0, -1.0]]), np.ones((1, 3))), cfg=cfg)
    assert not np.array_equal(lit.image, r.image)
    with pytest.raises(TypeError, match="lights: expected a LightSet or None"):
        render_surfels(surfels, cam, "none", cfg=cfg)


# ------------------------------------------------------------------------------ frames
def test_restricted_frame_keeps_the_cameras_asked_for(tiny):
    ds = Dataset(tiny)
    full = FrameInput(1, ds.cameras, ds.masks(1), ds.images(1), None)
    part = full.restricted([3, 0])
    assert part.cameras == [ds.cameras[3], ds.cameras[0]] and part.index == 1
    np.testing.assert_array_equal(part.masks, full.masks[[3, 0]])
    np.testing.assert_array_equal(part.images, full.images[[3, 0]])
    for bad in ([], [4], [-1]):
        with pytest.raises(ValueError, match="cameras: expected indices of the frame's 4"):
            full.restricted(bad)
