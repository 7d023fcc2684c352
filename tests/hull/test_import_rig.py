"""A capture stored the way real rigs store it, imported end to end against exact truth.

:func:`datasets_synth.rigformat.write_rig_capture` writes per-camera folders (OpenCV XML
calibration in millimetres with -Z up, an MJPEG video with lens distortion applied, a
background-plate video); ``hullsplat import --format opencv`` must find the units and the
up axis, undistort, subtract the background and write a data set in metres with +Y up.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from hullsplat.hull.dataset import MANIFEST, Dataset
from hullsplat.hull.importers import import_dataset

# Small enough to write and import in about a second; 240 rows leave the figure ~70 px tall.
RIG = {"rig.width": 320, "rig.height": 240, "rig.num_cameras": 4, "num_frames": 2}


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    from hullsplat.datasets_synth.recipe import load_recipe
    from hullsplat.datasets_synth.rigformat import write_rig_capture

    root = tmp_path_factory.mktemp("rig") / "capture"
    truth = write_rig_capture(load_recipe("tiny", RIG), root)
    return root, truth


def test_rig_capture_imports_in_metres_with_y_up(rig, tmp_path):
    root, truth = rig
    notes = []
    ds = Dataset(import_dataset(root, "opencv", tmp_path / "ds", report=notes.append))
    assert any("units mm (found" in n and "up -z (found)" in n for n in notes), notes
    assert any(n.startswith("skipped truth.json") for n in notes), notes  # not a calibration
    assert ds.num_frames == 2 and ds.num_cameras == 4
    for got, want in zip(ds.cameras, truth.cameras, strict=True):
        # XML keeps 17 digits: the mm -> m, -Z -> +Y similarity leaves ~1e-15 m
        np.testing.assert_allclose(got.center, want.center, atol=1e-9)
        np.testing.assert_allclose(got.R, want.R, atol=1e-9)
        np.testing.assert_allclose(got.K, want.K, atol=1e-9)
    m = ds.manifest
    assert m["world"]["units"] == "mm" and m["world"]["up"] == "-z"
    assert m["fps"] == float(truth.fps) and m["undistorted"]
    assert m["silhouette"]["method"] == "background"


def test_background_subtraction_on_distorted_lossy_footage(rig, tmp_path):
    root, truth = rig
    ds = Dataset(import_dataset(root, "opencv", tmp_path / "ds"))
    ious = []
    for f in range(ds.num_frames):
        for made, true in zip(ds.masks(f), truth.masks[f], strict=True):
            ious.append((made & true).sum() / (made | true).sum())
    # Measured 0.75-0.86 per view (MJPEG at ~31 dB, sensor noise, a soft shadow beside a
    # figure ~12 px wide): the shadow-tolerant subtraction's level on this footage today.
    # A mask left distorted, or taken from the wrong plate, falls below 0.5.
    assert min(ious) > 0.7, ious


def test_frame_range_and_mismatched_lengths(rig, tmp_path):
    root, _ = rig
    ds = Dataset(import_dataset(root, "opencv", tmp_path / "one", frames="1:2"))
    assert ds.num_frames == 1 and ds.manifest["source"]["frames"] == [1]
    # a camera whose video is one frame short: an error naming it, unless a range agrees
    import shutil

    from hullsplat.hull.footage import open_sequence

    short = tmp_path / "short"
    shutil.copytree(root, short)
    import av

    src = short / "cam_02" / "video.avi"
    with open_sequence(src) as seq:
        first = seq.read(0)
        rate = seq.fps
    src.unlink()
    with av.open(str(src), "w") as out:
        stream = out.add_stream("mjpeg", rate=rate)
        stream.width, stream.height, stream.pix_fmt = first.shape[1], first.shape[0], "yuvj420p"
        out.mux(stream.encode(av.VideoFrame.from_ndarray(first, format="rgb24")))
        out.mux(stream.encode(None))
    with pytest.raises(ValueError, match="cam_02"):
        import_dataset(short, "opencv", tmp_path / "bad")
    assert not (tmp_path / "bad").exists()
    ds = Dataset(import_dataset(short, "opencv", tmp_path / "agree", frames="0:1"))
    assert ds.num_frames == 1


def test_plate_of_the_wrong_size_names_it(rig, tmp_path):
    import shutil

    import cv2

    root, _ = rig
    bad = tmp_path / "src"
    shutil.copytree(root, bad)
    (bad / "cam_01" / "background.avi").unlink()
    cv2.imwrite(str(bad / "cam_01" / "background.png"), np.zeros((10, 12, 3), np.uint8))
    with pytest.raises(ValueError, match=r"background.png: plate is 12x10, expected 320x240"):
        import_dataset(bad, "opencv", tmp_path / "ds")


def test_cli_import_of_a_rig_prints_the_world(rig, tmp_path, capsys):
    from hullsplat.tools.cli import main

    root, _ = rig
    assert main(["import", str(root), "--format", "opencv", "--out", str(tmp_path / "ds")]) == 0
    out = capsys.readouterr().out
    assert "units mm (found" in out and "written in metres with +Y up" in out
    body = json.loads((tmp_path / "ds" / MANIFEST).read_text())
    assert body["world"]["scale"] == 0.001
