"""Shared fixtures of the hull tests."""

from __future__ import annotations

import pytest

# The demo's rig at full size over two frames: 8 cameras at 512x512 on a ring, the view
# between two of them, where the hull's excess outline shows and its surface is off the
# object's by millimetres (matters of pixels, so smaller images would not show them).
RING_RECIPE = """
name = "ring-test"
seed = 2006
num_frames = 2
fps = 2.0

[scene]
kind = "humanoid"
detail = 2

[rig]
num_cameras = 8
width = 512
height = 512

[virtual]
azimuth_deg = 22.5
elevation_deg = 20.0

[environment]
kind = "sky"
height = 16

[probe]
width = 64
height = 48
"""


@pytest.fixture(scope="session")
def ring_capture(tmp_path_factory):
    """The data set of :data:`RING_RECIPE` (generated once per test process)."""
    from hullsplat.datasets_synth.generate import generate
    from hullsplat.datasets_synth.recipe import load_recipe
    from hullsplat.hull.dataset import Dataset

    root = tmp_path_factory.mktemp("ring")
    (root / "ring.toml").write_text(RING_RECIPE)
    generate(load_recipe(root / "ring.toml"), root / "ds", progress=False)
    return Dataset(root / "ds")
