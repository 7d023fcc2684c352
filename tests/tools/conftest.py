"""Fixtures shared by the tools tests: the tiny synthetic data set, generated once per session."""

from pathlib import Path

import pytest
from hullsplat.datasets_synth.generate import generate
from hullsplat.datasets_synth.recipe import load_recipe


@pytest.fixture(scope="session")
def tiny(tmp_path_factory) -> Path:
    """The ``tiny`` recipe's data set: 4 cameras at 128x128, 3 frames, a 160x120 probe."""
    root = tmp_path_factory.mktemp("tiny") / "ds"
    generate(load_recipe("tiny"), root, progress=False)
    return root
