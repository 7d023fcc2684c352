"""The frame pool: frames relit on worker processes equal the in-process pipeline's."""

import numpy as np
import pytest
from hullsplat.hull.dataset import Dataset
from hullsplat.tools.framepool import FramePool
from hullsplat.tools.modes import ModeSchedule
from hullsplat.tools.pipeline import Pipeline, ProbeSource, dataset_frames


@pytest.mark.slow
def test_pooled_frames_equal_the_pipeline_and_follow_the_schedule(tiny):
    ds = Dataset(tiny)
    probe = ProbeSource.from_dataset(ds)
    schedule = ModeSchedule.parse("0:fast,2:quality")
    pipe = Pipeline(ds.virtual_camera, probe.camera, "fast")
    expected = list(pipe.run(dataset_frames(ds, probe), schedule))
    with FramePool(tiny, "fast", workers=2, preload=[0]) as pool:  # frames 1, 2 read on demand
        got = list(pool.run(range(ds.num_frames), schedule, maps=[1], capture=True))
        with_refs = list(pool.run([0, 2], schedule, reference=True))
        # a run left after its first frame (the others still in flight), then one longer
        # than the frames in flight: every image slot is written again, the early run's
        # images read by nobody
        early = pool.run(range(ds.num_frames), schedule)
        next(early)
        early.close()
        again = list(pool.run([2, 1, 0, 1, 2], schedule))
        # past the end: a bad input, as ValueError (the command line's one line), naming
        # the frame and the file
        with pytest.raises(ValueError, match=r"frame 7: .*ds: frame 7 out of range 0\.\.2"):
            list(pool.run([7]))
    assert [r.index for r in got] == [0, 1, 2]
    assert [r.mode for r in got] == ["fast", "fast", "quality"]
    for a, b in zip(expected, got, strict=True):
        # the same kernels on the same inputs, on one thread instead of two: no kernel
        # reduces across threads, so the images are bit-identical
        np.testing.assert_array_equal(a.image, b.image)
        assert a.stats == b.stats
        assert set(b.timings) >= {"hull", "render", "lights", "total"}
        assert list(b.timings)[-1] == "total"
        np.testing.assert_array_equal(b.probe, probe.frame(b.index))
        np.testing.assert_array_equal(b.capture, ds.images(b.index)[0])
    for b in again:
        np.testing.assert_array_equal(b.image, expected[b.index].image)
    # the maps come back only for the frames asked
    assert got[0].depth is None and got[2].normals is None and got[2].color is None
    for name in ("depth", "normals", "color"):
        np.testing.assert_array_equal(getattr(got[1], name), getattr(expected[1], name))
    # the exact relit images, made by the workers with each frame's material
    from hullsplat.datasets_synth.evaluate import reference_relit
    from hullsplat.tools.modes import preset

    assert all(r.reference is None for r in got)
    for r in with_refs:
        want = reference_relit(ds, r.index, preset(r.mode).material)
        np.testing.assert_array_equal(r.reference, want)


@pytest.mark.slow
def test_pooled_frames_take_the_configs_of_the_scheduled_modes(tiny):
    from hullsplat.tools.modes import apply_overrides, preset

    ds = Dataset(tiny)
    configs = {m: apply_overrides(preset(m), ["lights=8"]) for m in ("fast", "quality")}
    schedule = ModeSchedule.parse("0:fast,1:quality")
    with FramePool(tiny, configs["fast"], workers=2) as pool:
        got = list(pool.run(range(2), schedule, configs=configs))
    assert [(r.mode, r.stats["lights"]) for r in got] == [("fast", 8), ("quality", 8)]
    pipe = Pipeline(ds.virtual_camera, ds.probe.camera, configs["fast"])
    frames = list(dataset_frames(ds, frames=range(2)))
    expected = [pipe.process(frames[0]), pipe.process(frames[1], configs["quality"])]
    for a, b in zip(expected, got, strict=True):
        np.testing.assert_array_equal(a.image, b.image)


def test_frame_pool_rejects_a_bad_worker_count(tiny):
    with pytest.raises(ValueError, match="workers: expected an integer >= 1, got 0"):
        FramePool(tiny, workers=0)
    with pytest.raises(ValueError, match="threads: expected an integer >= 1, got 0"):
        FramePool(tiny, threads=0)


def test_a_worker_that_stops_is_reported_not_waited_for(tiny):
    with FramePool(tiny, "fast", workers=2) as pool:
        pool._procs[0].kill()  # as the kernel's OOM killer would
        pool._procs[0].join()
        with pytest.raises(RuntimeError, match=r"frame 0: worker hullsplat-frame-0 stopped"):
            list(pool.run([0, 1]))
