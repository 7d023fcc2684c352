"""Real mirror-ball photographs: PSBox's dark chrome sphere under 12 known point lights, two
captures of 8-bit JPEGs (../shared/data/real/chromeball/psbox; skipped when absent)."""

import numpy as np
import pytest
from hullsplat.tools.bench_lighting import psbox_camera, psbox_captures, psbox_direction_errors


@pytest.fixture(scope="module")
def captures(real_data):
    root = real_data / "chromeball" / "psbox"
    if not root.is_dir():
        pytest.skip(f"PSBox photographs not found at {root}")
    caps = psbox_captures(root)
    assert len(caps) == 2 and all(len(c["images"]) == 12 for c in caps)
    return caps


@pytest.mark.parametrize("which", [0, 1])
def test_lights_from_the_given_circle(captures, which):
    errors, _ = psbox_direction_errors(captures[which], given=True)
    # The highlight's core on circle_data.txt's sphere against light_directions.txt
    # (which its authors found from the highlights too): measured mean 0.31 / 0.47 deg,
    # max 0.60 / 0.96 deg.
    assert len(errors) == 12
    assert np.mean(errors) < 0.7 and np.max(errors) < 1.3


@pytest.mark.parametrize("which", [0, 1])
def test_the_ball_is_found_in_every_photograph(captures, which):
    cap = captures[which]
    errors, circles = psbox_direction_errors(cap, given=False)
    assert all(c is not None for c in circles)  # found in all 12, no circle given
    t = cap["circle"]
    off = np.array([np.hypot(c.cx - t.cx, c.cy - t.cy) for c in circles])
    dr = np.array([abs(c.radius - t.radius) for c in circles])
    # Found against circle_data.txt: centres a median 2.7 / 2.3 px off (of a 420 px
    # radius); in the darkest photographs (no light on the backdrop: the lower half of the
    # outline is black on black) one is 16.5 px off, its radius 12 px short.
    assert np.median(off) < 4 and np.median(dr) < 3
    assert np.max(off) < 25
    # Directions: measured mean 0.98 / 1.29 deg, max 1.33 / 5.54 deg (that darkest one).
    assert np.mean(errors) < 1.6
    assert np.sum(np.asarray(errors) > 3.0) <= 1


@pytest.mark.parametrize("which", [0, 1])
def test_the_ball_followed_over_the_photographs_as_a_folder_is_read(captures, which):
    # BallTracker, as `run --probe FOLDER` reads the photographs: each from the last one's
    # circle, its radius held steady, a doubtful local fit checked by a whole-frame search
    errors, circles = psbox_direction_errors(captures[which], given=False, tracked=True)
    assert len(errors) == 12 and all(c is not None for c in circles)
    # measured mean 1.02 / 1.29 deg, max 1.51 / 2.23 deg (without the whole-frame check:
    # 1.12 / 1.45 and 2.94 / 2.54; the darkest photograph of LightProbe-2, 5.54 deg found on
    # its own, is 1.59 followed); the margin is for other CPUs' rounding
    assert np.mean(errors) < 1.4 and np.max(errors) < 2.6


def test_a_folder_of_the_photographs_lights_a_run(captures):
    # What `hullsplat run --probe LightProbe-1 --probe-camera CAM.json` does with the
    # photographs: the probe source, the pipeline's ball lights and its record.
    import warnings

    import cv2
    from hullsplat.tools.pipeline import Pipeline, ProbeSource, ball_record

    cap = captures[0]
    folder = cap["images"][0].parent
    h, w = cv2.imread(str(cap["images"][0]), cv2.IMREAD_UNCHANGED).shape[:2]
    source = ProbeSource.from_folder(folder, psbox_camera(w, h))
    pipe = Pipeline(None, source.camera, "fast")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the 8-bit frames' note
        for i in range(2):
            lights = pipe._lights(pipe.config, source.frame(i), i)
            assert len(lights) == pipe.config.lights and np.isfinite(lights.colors).all()
    t = cap["circle"]
    for i in range(2):
        c = ball_record(source, i)["circle"]
        assert not c["given"] and np.hypot(c["cx"] - t.cx, c["cy"] - t.cy) < 4
