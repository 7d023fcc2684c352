"""The frame pool: frames relit on worker processes equal the in-process pipeline's."""

import numpy as np
import pytest

from hull.dataset import Dataset
from tools.framepool import FramePool
from tools.modes import ModeSchedule
from tools.pipeline import Pipeline, ProbeSource, dataset_frames


@pytest.mark.slow
def test_pooled_frames_equal_the_pipeline_and_follow_the_schedule(tiny):
    ds = Dataset(tiny)
    probe = ProbeSource.from_dataset(ds)
    schedule = ModeSchedule.parse("0:fast,2:quality")
    pipe = Pipeline(ds.virtual_camera, probe.camera, "fast")
    expected = list(pipe.run(dataset_frames(ds, probe), schedule))
    with FramePool(tiny, "fast", workers=2, preload=[0]) as pool:  # frames 1, 2 read on demand
        got = list(pool.run(range(ds.num_frames), schedule))
        with pytest.raises(RuntimeError, match=r"frame 7: "):
            list(pool.run([7]))  # past the end: the worker's error names the frame
    assert [r.index for r in got] == [0, 1, 2]
    assert [r.mode for r in got] == ["fast", "fast", "quality"]
    for a, b in zip(expected, got, strict=True):
        # the same kernels on the same inputs, on one thread instead of two: no kernel
        # reduces across threads, so the images are bit-identical
        np.testing.assert_array_equal(a.image, b.image)
        assert a.stats == b.stats
        assert set(b.timings) >= {"hull", "render", "lights", "total"}


def test_frame_pool_rejects_a_bad_worker_count(tiny):
    with pytest.raises(ValueError, match="workers: expected an integer >= 1, got 0"):
        FramePool(tiny, workers=0)
