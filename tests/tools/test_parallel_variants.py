"""The kernels compiled for several threads give the images of their one-thread variants."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

# Relight frames 0 and 1 of a data set in both modes; save every map of each frame.
RELIGHT = """
import sys, numpy as np
from hullsplat.hull.dataset import Dataset
from hullsplat.tools.modes import preset
from hullsplat.tools.pipeline import Pipeline, ProbeSource, dataset_frames
ds = Dataset(sys.argv[1]); probe = ProbeSource.from_dataset(ds)
out = {}
for mode in ("fast", "quality"):
    pipe = Pipeline(ds.virtual_camera, probe.camera, mode)
    for f in dataset_frames(ds, probe, [0, 1]):
        r = pipe.process(f, preset(mode))
        for k in ("image", "depth", "normals", "color"):
            out[f"{mode}{f.index}_{k}"] = getattr(r, k)
np.savez(sys.argv[2], **out)
"""


@pytest.mark.slow
def test_multi_thread_kernels_equal_their_serial_variants_bit_for_bit(tiny, tmp_path):
    maps = {}
    for threads in ("1", "2"):
        env = {**os.environ, "NUMBA_NUM_THREADS": threads}
        path = tmp_path / f"threads{threads}.npz"
        subprocess.run(
            [sys.executable, "-c", RELIGHT, str(tiny), str(path)],
            env=env,
            check=True,
            capture_output=True,
            timeout=900,
        )
        maps[threads] = np.load(path)
    serial, parallel = maps["1"], maps["2"]
    assert len(serial.files) == 16
    for key in serial.files:
        # the same code on the same inputs (no kernel reduces across threads): equal bits,
        # NaN where the other has NaN
        np.testing.assert_array_equal(serial[key], parallel[key], err_msg=key)
