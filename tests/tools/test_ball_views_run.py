"""``hullsplat run --probe A --probe-camera A.json --probe B --probe-camera B.json``: two
views of one mirror ball, filmed at once from different sides, light a run together.

The views are rendered from the tiny data set's own environment maps (``env/NNNNNN.exr``)
by its probe's spec and the same spec turned 90 degrees round the ball.
"""

import json
from dataclasses import replace

import numpy as np
import pytest
from hullsplat.datasets_synth.environment import render_probe
from hullsplat.datasets_synth.recipe import load_recipe
from hullsplat.datasets_synth.rig import probe_camera
from hullsplat.hull.camera import Camera
from hullsplat.hull.dataset import Dataset
from hullsplat.lighting.envmap import EnvironmentMap
from hullsplat.lighting.hdr_io import read_exr, write_exr
from hullsplat.lighting.mirrorball import BallGeometry
from hullsplat.lighting.sampling import (
    exact_irradiance,
    fibonacci_sphere,
    light_irradiance,
    relative_rms,
)
from hullsplat.tools.cli import main
from hullsplat.tools.modes import preset
from hullsplat.tools.pipeline import BallViewsSource, Pipeline, ProbeSource


def _views(tiny, tmp_path, frames=None):
    """Two folders of ball frames (the probe's spec, and it turned 90 degrees) with their
    camera files, and each view's true circle."""
    ds = Dataset(tiny)
    spec = load_recipe("tiny").probe
    out = []
    for name, s in (("front", spec), ("side", replace(spec, azimuth_deg=spec.azimuth_deg + 90))):
        folder = tmp_path / name
        folder.mkdir()
        for f in range(ds.num_frames if frames is None else frames):
            env = EnvironmentMap(read_exr(ds.root / "env" / f"{f:06d}.exr"))
            write_exr(folder / f"{f:06d}.exr", render_probe(env, s)[0])
        cam = probe_camera(s)
        cam_file = tmp_path / f"{name}.json"
        cam_file.write_text(json.dumps(cam.to_dict()))
        circle = BallGeometry(cam, np.asarray(s.center, np.float64), s.radius_m).image_circle()
        out.append((folder, cam_file, circle))
    return out


def test_two_ball_views_light_a_run(tiny, tmp_path):
    views = _views(tiny, tmp_path)
    out = tmp_path / "run"
    argv = ["run", str(tiny), "--out", str(out), "--quiet", "--exr"]
    for folder, cam_file, _ in views:
        argv += ["--probe", str(folder), "--probe-camera", str(cam_file)]
    assert main(argv) == 0
    timings = json.loads((out / "timings.json").read_text())
    assert timings["probe"]["kind"] == "balls"
    assert [v["path"] for v in timings["probe"]["views"]] == [str(v[0]) for v in views]
    assert len(timings["frames"]) == 3
    for entry in timings["frames"]:
        found = entry["probe_circles"]
        assert len(found) == 2
        for got, (_, _, true) in zip(found, views, strict=True):
            # the tracker's circle of a synthetic ball: measured within 0.3 px
            assert abs(got["cx"] - true.cx) < 1.0 and abs(got["cy"] - true.cy) < 1.0
            assert abs(got["radius"] - true.radius) < 1.0
        assert entry["probe_circle"] == found[0]
    report = (out / "report.html").read_text()
    assert "probe: 2 views of the ball (" in report


def test_two_ball_views_give_the_light_one_view_cannot(tiny, tmp_path):
    # the pipeline's lights against the exact irradiance of each frame's true map
    views = _views(tiny, tmp_path)
    ds = Dataset(tiny)
    cams = [Camera.from_dict(json.loads(cam_file.read_text())) for _, cam_file, _ in views]

    def two(cameras):
        folders = [folder for folder, _, _ in views]
        return BallViewsSource(
            tuple(ProbeSource.from_folder(f, c) for f, c in zip(folders, cameras, strict=True))
        )

    cfg = preset("fast")
    normals = fibonacci_sphere(1000)

    def errors(source):
        pipe = Pipeline(ds.virtual_camera, source.camera, cfg)
        out = []
        for f in range(ds.num_frames):
            lights = pipe.sample_lights(cfg, source.frame(f), f)
            env = EnvironmentMap(read_exr(ds.root / "env" / f"{f:06d}.exr"))
            out.append(
                relative_rms(light_irradiance(lights, normals), exact_irradiance(env, normals))
            )
        return np.array(out)

    # measured: the data set's one view 2.9-13 % (light in its blind spots), two views
    # 0.6-0.7 %, the two views with their cameras swapped 18-21 % (both cameras look at the
    # ball's centre from as far: the geometry cannot tell them apart, only the order can)
    one, both, swapped = (
        errors(ProbeSource.from_dataset(ds)),
        errors(two(cams)),
        errors(two(cams[::-1])),
    )
    assert np.all(both < 0.02)
    assert one.max() > 0.05
    assert np.all(swapped > 0.1)


def test_ball_views_bad_input_is_named(tiny, tmp_path, capsys):
    views = _views(tiny, tmp_path, frames=2)
    (front, front_cam, _), (side, side_cam, _) = views
    base = ["run", str(tiny), "--out", str(tmp_path / "o"), "--quiet"]
    cases = [
        (
            ["--probe", str(front), "--probe-camera", str(front_cam), "--probe", str(side)],
            "--probe-camera: expected one per --probe (2 views of the ball), got 1",
        ),
        (
            ["--probe", str(front), "--probe-camera", str(front_cam), "--probe-camera", str(side_cam)],
            "--probe-camera: given 2 times, but --probe 1",
        ),
        (
            [
                "--probe", str(front), "--probe-camera", str(front_cam),
                "--probe", str(side), "--probe-camera", str(side_cam),
                "--probe-circle", "80,60,20",
            ],
            "--probe-circle: expected none or one per --probe (2 views), got 1",
        ),
    ]  # fmt: skip
    for extra, message in cases:
        assert main([*base, *extra]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
    # views of different lengths: named with their counts
    (side / "000001.exr").unlink()
    with pytest.raises(
        ValueError, match=r"same number of frames, got .*front \(2 frames\), .*side \(1 frames\)"
    ):
        BallViewsSource(
            (
                ProbeSource.from_folder(front, Dataset(tiny).probe.camera),
                ProbeSource.from_folder(side, Dataset(tiny).probe.camera),
            )
        )
    # an environment map is no view of a ball
    env = tmp_path / "env.hdr"
    from hullsplat.lighting.hdr_io import write_hdr

    write_hdr(env, np.ones((16, 32, 3), np.float32))
    argv = [*base, "--probe", str(front), "--probe-camera", str(front_cam), "--probe", str(env)]
    argv += ["--probe-camera", str(side_cam)]
    assert main(argv) == 2
    assert (
        "--probe-camera: expected a data set, a folder of probe frames" in capsys.readouterr().err
    )


def test_a_data_set_that_films_its_ball_from_the_side_too_is_lit_by_both(tmp_path):
    from hullsplat.datasets_synth.generate import generate
    from hullsplat.hull.dataset import probe_side_path, verify_dataset

    recipe = load_recipe("tiny")
    recipe = replace(recipe, probe=replace(recipe.probe, side_view_deg=90.0))
    root = tmp_path / "ds"
    generate(recipe, root, progress=False)
    ds = Dataset(root)
    assert ds.probe.side_camera is not None
    assert all(probe_side_path(f) in ds.manifest["files"] for f in range(ds.num_frames))
    report = verify_dataset(root)
    assert not report.missing and not report.changed and not report.unlisted
    source = ProbeSource.from_dataset(ds)
    assert isinstance(source, BallViewsSource) and len(source.views) == 2
    # the side view is the same camera 90 degrees round the ball
    to_cam = [v.camera.camera.center - ds.probe.center for v in source.views]
    cos = to_cam[0] @ to_cam[1] / np.linalg.norm(to_cam[0]) / np.linalg.norm(to_cam[1])
    assert abs(cos) < 1e-9
    out = tmp_path / "run"
    assert main(["run", str(root), "--out", str(out), "--quiet"]) == 0
    timings = json.loads((out / "timings.json").read_text())
    assert timings["probe"]["kind"] == "balls" and len(timings["frames"][0]["probe_circles"]) == 2
    # and its own light is still the ground truth's: the run compares with it
    assert timings["psnr_mean_db"] is not None
    with pytest.raises(ValueError, match="films its ball from two sides"):
        from hullsplat.tools.pipeline import open_probe

        open_probe(root, ds.probe.camera)
