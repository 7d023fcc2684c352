"""The ``hullsplat`` command line.

Bad input (a missing or corrupt file, a wrong field, an impossible count) ends the
command with one line on stderr naming the file or argument, and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

from .bench import STAGES, Bench

DEFAULT_DEMO_OUT = Path("out/demo")
#: Benchmarks ``bench all`` leaves out: they take minutes (``bench coldstart``: a fresh clone).
SLOW_STAGES = ("coldstart",)


def _cmd_generate(args) -> int:
    from hullsplat.datasets_synth.generate import generate
    from hullsplat.datasets_synth.recipe import load_recipe

    recipe = load_recipe(args.recipe)
    out = Path(args.out) if args.out else Path("out/datasets") / recipe.name
    generate(recipe, out, overwrite=args.overwrite, progress=not args.quiet)
    print(f"data set written to {out}")
    return 0


def _cmd_verify(args) -> int:
    from hullsplat.hull.dataset import read_manifest, verify_dataset

    report = verify_dataset(args.dataset)
    if report.ok:
        print(f"{args.dataset}: ok ({len(read_manifest(args.dataset)['files'])} files verified)")
        return 0
    print(f"{args.dataset}: {report.summary()}", file=sys.stderr)
    return 1


def _cmd_import(args) -> int:
    from hullsplat.hull.importers import import_dataset

    silhouette = None
    if args.silhouette:
        from .modes import override

        pairs = []
        for pair in args.silhouette:
            key, sep, value = pair.partition("=")
            if not sep:
                raise ValueError(f"--silhouette: expected KEY=VALUE, got {pair!r}")
            pairs.append((key.strip(), value.strip()))

        def silhouette(default):
            # the settings change the format's own default (tum's masks stay inverted)
            for key, value in pairs:
                default = override(default, key, value, "--silhouette ")
            return default

    units = args.units
    if units not in ("auto", "m", "cm", "mm"):
        try:
            units = float(units)
        except ValueError:
            raise ValueError(
                f"--units: expected auto, m, cm, mm or metres per unit, got {units!r}"
            ) from None
    out = import_dataset(
        args.src,
        args.format,
        args.out,
        overwrite=args.overwrite,
        silhouette=silhouette,
        frames=args.frames,
        units=units,
        up=args.up,
        fps=args.fps,
        progress=not args.quiet and sys.stderr.isatty(),  # stderr stays one line on error
        report=print,
        background=args.background,
        strict=args.strict,
    )
    print(f"data set written to {out}")
    return 0


def _cmd_bench(args) -> int:
    stages = STAGES if args.stage == "all" else (args.stage,)
    if (args.with_tests or args.keep) and args.stage != "coldstart":
        raise ValueError("--with-tests, --keep: only with bench coldstart")
    bench = Bench(quick=args.quick)
    ran = []
    for stage in stages:
        try:
            module = importlib.import_module(f"hullsplat.tools.bench_{stage}")
        except ModuleNotFoundError as e:
            if args.stage == "all" and e.name == f"hullsplat.tools.bench_{stage}":
                continue
            raise
        print(f"== bench {stage}")
        if stage == "coldstart":
            module.run(bench, quick=args.quick, with_tests=args.with_tests, keep=args.keep)
        else:
            module.run(bench, quick=args.quick)
        ran.append(stage)
    if args.json:
        path = bench.save(args.json)
        print(f"results saved to {path}")
    return 0


def _read_camera(path: str, option: str, manifest_key: str):
    """A camera from a JSON file: ``Camera.to_dict``'s K, R, t, width, height, or a data set's
    ``dataset.json`` (its ``virtual_camera`` / ``probe.camera``, as ``manifest_key`` says)."""
    import json

    from hullsplat.hull.camera import Camera

    cam_path = Path(path)
    try:
        body = json.loads(cam_path.read_text())
    except OSError as e:
        if isinstance(e, IsADirectoryError):
            raise ValueError(f"{option}: {cam_path}: expected a JSON file, got a folder") from None
        from hullsplat.fsio import why_not_a_file

        raise ValueError(f"{option}: {cam_path}: {why_not_a_file(cam_path)}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{option}: {cam_path}: not valid JSON ({e})") from None
    where = f"{option}: {cam_path}"
    if isinstance(body, dict) and "K" not in body:
        if manifest_key == "probe" and isinstance(body.get("probe"), dict):
            body, where = body["probe"].get("camera"), f"{where}: probe.camera"
        elif manifest_key == "probe" and isinstance(body.get("camera"), dict):
            body, where = body["camera"], f"{where}: camera"
        elif manifest_key in body:
            body, where = body[manifest_key], f"{where}: {manifest_key}"
    if not isinstance(body, dict):
        raise ValueError(
            f"{where}: expected a camera object (K, R, t, width, height), got {type(body).__name__}"
        )
    return Camera.from_dict(body, where)


def _probe_source(args, follow_root: Path | None = None):
    """The light named by --probe: a mirror-ball video (a data set, a folder of frames or a
    video file: those two need --probe-camera) or environment maps (an .hdr / .exr file, or
    a folder of them, one per frame; --probe-format to say latlong or angular). Without
    --probe: the data set's own (None: run_dataset's default; with --probe-camera or
    --probe-rotate, its frames filmed by that camera / turned), or for --follow the followed
    folder's ``probe/NNNNNN.exr`` frames. --probe-rotate DEG turns the environment about +Y
    (counter-clockwise seen from above)."""
    from hullsplat.hull.dataset import MANIFEST, Dataset

    from .pipeline import ProbeSource, check_degrees, open_probe

    rotation = 0.0 if args.probe_rotate is None else check_degrees(args.probe_rotate)
    fmt = args.probe_format
    if fmt is not None and fmt not in ("latlong", "angular"):
        raise ValueError(f"--probe-format: expected latlong or angular, got {fmt!r}")
    if fmt is not None and not args.probe:
        raise ValueError(
            "--probe-format: only with --probe FILE or FOLDER of environment maps (.hdr, .exr)"
        )
    probes = list(args.probe or [])
    cameras = [_read_camera(c, "--probe-camera", "probe") for c in args.probe_camera or []]
    circles = [_probe_circle(c) for c in getattr(args, "probe_circle", None) or []]
    if len(probes) > 1:
        return _ball_views(probes, cameras, circles, rotation, fmt)
    for option, given in (("--probe-camera", cameras), ("--probe-circle", circles)):
        if len(given) > 1:
            raise ValueError(
                f"{option}: given {len(given)} times, but --probe {len(probes) or 'not at all'}: "
                "one of each per view of the ball"
            )
    camera = cameras[0] if cameras else None
    circle = circles[0] if circles else None
    if probes:
        return open_probe(probes[0], camera, format=fmt, rotation_deg=rotation, circle=circle)
    if follow_root is None:
        if camera is None and not rotation and circle is None:
            return None
        return open_probe(args.dataset, camera, rotation_deg=rotation, circle=circle)
    if camera is None and (follow_root / MANIFEST).is_file():
        probe = Dataset(follow_root).probe
        camera = None if probe is None else probe.camera
    if camera is None:
        raise ValueError(
            f"--probe-camera: {follow_root} has no {MANIFEST} yet to take the probe camera "
            "from; give its JSON file (K, R, t, width, height)"
        )
    source = ProbeSource(camera, pattern=str(follow_root / "probe" / "{:06d}.exr"), circle=circle)
    return source.with_rotation(rotation)


def _ball_views(probes, cameras, circles, rotation: float, fmt):
    """Several --probe: views of one mirror ball filmed at once, each with its
    --probe-camera (and its --probe-circle, if any), in order."""
    from .pipeline import BallViewsSource, open_probe

    n = len(probes)
    if fmt is not None:
        raise ValueError("--probe-format: only for one --probe of environment maps")
    if len(cameras) != n:
        raise ValueError(
            f"--probe-camera: expected one per --probe ({n} views of the ball), got {len(cameras)}"
        )
    if circles and len(circles) != n:
        raise ValueError(
            f"--probe-circle: expected none or one per --probe ({n} views), got {len(circles)}"
        )
    circles = circles or [None] * n
    views = [
        open_probe(p, c, rotation_deg=rotation, circle=r)
        for p, c, r in zip(probes, cameras, circles, strict=True)
    ]
    return BallViewsSource(tuple(views))


def _probe_circle(text):
    """``--probe-circle X,Y,R`` as a BallCircle (None without it); ValueError naming the
    option for anything but three finite numbers with a positive radius."""
    if text is None:
        return None
    from hullsplat.lighting.mirrorball import check_circle

    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 3:
        raise ValueError(f"--probe-circle: expected X,Y,R (three numbers, pixels), got {text!r}")
    return check_circle(values, name="--probe-circle")


def _virtual_camera(args, follow_root: Path | None = None):
    """--virtual-camera (a JSON file, a capture camera's name or ``between:A,B:W``), or
    (None) the data set's own, or one chosen from the rig (:mod:`tools.viewpoint`); a
    followed folder without a manifest yet needs the option as a JSON file."""
    from hullsplat.hull.dataset import MANIFEST, Dataset

    if follow_root is None:
        from .viewpoint import resolve_view

        camera, line = resolve_view(Dataset(args.dataset), args.virtual_camera)
        if line and not args.quiet:
            print(line)
        return camera
    if args.virtual_camera:
        return _read_camera(args.virtual_camera, "--virtual-camera", "virtual_camera")
    camera = None
    if (follow_root / MANIFEST).is_file():
        camera = Dataset(follow_root).virtual_camera
    if camera is None:
        raise ValueError(
            f"--virtual-camera: {follow_root} has no {MANIFEST} yet to take the virtual camera "
            "from; give its JSON file (K, R, t, width, height, as hull.camera.Camera.to_dict writes)"
        )
    return camera


def _print_summary(summary) -> None:
    from .relight import describe_warmup

    total = summary.median_ms.get("total")
    # the warm-up (compilation, each worker's first frame) apart from the steady rate: a
    # rate over the whole run would be mostly the compiler's
    line = f"relit {summary.frames} frames"
    kept = getattr(summary, "resumed_from", 0)
    if kept >= summary.frames:
        print(f"all {summary.frames} frames were finished by the stopped run (checked)")
        print(f"video:  {summary.out / 'relit.mp4'}")
        print(f"report: {summary.out / 'report.html'}")
        return
    if kept:
        first = "frame 0" if kept == 1 else f"frames 0-{kept - 1}"
        line = f"relit frames {kept}-{summary.frames - 1} of {summary.frames} ({first} kept "
        line += "from the stopped run)"
    if summary.workers > 1:
        line += f" on {summary.workers} workers"
    line += f": {describe_warmup(summary)}"
    if summary.steady_fps is not None:
        line += " (writing" + (" and the ground-truth comparison" if summary.psnr else "")
        line += " included)"
    if total is not None:
        line += f"; one frame: median {total:.1f} ms"
    if summary.psnr:
        line += f", PSNR {sum(summary.psnr) / len(summary.psnr):.2f} dB"
    print(line)
    print(f"video:  {summary.out / 'relit.mp4'}")
    print(f"report: {summary.out / 'report.html'}")


def _workers(args) -> int:
    """--workers as an int >= 1 (checked here, not by argparse: one line, exit 2), or its default."""
    from .relight import check_workers, default_workers

    return default_workers() if args.workers is None else check_workers(args.workers)


def _fps(text: str | None) -> int | None:
    """--fps as an int >= 1 (checked here, not by argparse: one line, exit 2), or None."""
    if text is None:
        return None
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or value < 1:
        raise ValueError(f"--fps: expected a positive integer frame rate, got {text!r}")
    return value


def _cmd_run(args) -> int:
    from .outputs import check_run_output
    from .relight import follow_dataset, run_dataset

    workers = _workers(args)
    # not /, the home folder, the data set or around it; files no run wrote: --overwrite
    check_run_output(args.out, [args.dataset], overwrite=args.overwrite)
    common = dict(
        schedule=args.mode_schedule or args.mode,
        settings=args.set,
        settings_file=args.config,
        frames=args.frames,
        exr=args.exr,
        fps=_fps(args.fps),
        progress=not args.quiet,
    )
    if args.follow:
        if args.resume:
            raise ValueError(
                "--resume: not with --follow (a followed capture is relit as it comes)"
            )
        root = Path(args.dataset)
        if not root.is_dir():
            raise ValueError(
                f"{root}: no such folder to follow (create it before the capture starts)"
            )
        summary = follow_dataset(
            root,
            args.out,
            virtual=_virtual_camera(args, root),
            probe=_probe_source(args, root),
            idle_timeout_s=10.0 if args.idle_timeout is None else args.idle_timeout,
            **common,
        )
    else:
        if args.idle_timeout is not None:
            raise ValueError(
                "--idle-timeout: only with --follow (a finished data set does not grow)"
            )
        common.update(resume=args.resume, note=None if args.quiet else print)
        from .modes import ModeSchedule

        ModeSchedule.parse(args.mode_schedule or args.mode)  # a bad schedule before any file
        virtual = _virtual_camera(args)
        summary = run_dataset(
            args.dataset,
            args.out,
            probe=_probe_source(args),
            virtual=virtual,
            workers=workers,
            save_view=virtual is not None,  # among the outputs, committed with them
            **common,
        )
    _print_summary(summary)
    return 0


def _cmd_demo(args) -> int:
    from hullsplat.datasets_synth.generate import generate
    from hullsplat.datasets_synth.recipe import load_recipe
    from hullsplat.hull.dataset import MANIFEST, verify_dataset

    from .relight import run_dataset

    workers = _workers(args)  # before the data set is generated
    out = Path(args.out)
    dataset = out / "dataset"
    if (dataset / MANIFEST).is_file() and verify_dataset(dataset).ok:
        print(f"demo data set present at {dataset}")
    else:
        generate(load_recipe("demo"), dataset, overwrite=True, progress=True)
        print(f"demo data set written to {dataset}")
    _print_summary(run_dataset(dataset, out, schedule="fast", progress=True, workers=workers))
    return 0


def _add_workers(parser: argparse.ArgumentParser, follow: bool = False) -> None:
    parser.add_argument(
        "--workers",
        metavar="N",
        help="relight whole frames on N processes (the lights are still sampled in frame order, "
        "so the outputs are the same bit for bit); 1: all in this process. Default: the usable "
        "cores, at most 2 (the measured case; this process's per-frame work - lights, video, "
        "PSNR - and one copy of the kernels and frames per worker weigh against more); spare "
        "cores become numba threads of the workers"
        + (
            ". --follow always relights in one process (the option is then ignored)"
            if follow
            else ""
        ),
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hullsplat",
        description="Relight captured, moving objects with live mirror-ball light.",
    )
    sub = p.add_subparsers(dest="command", required=True)

    g = sub.add_parser("generate", help="generate a synthetic data set from a recipe")
    g.add_argument("recipe", help="a shipped recipe name (tiny, demo, bench) or a .toml/.json file")
    g.add_argument("--out", help="output folder (default out/datasets/NAME)")
    g.add_argument(
        "--overwrite",
        action="store_true",
        help="replace a data set already in --out (it stays valid until the new one is complete)",
    )
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_cmd_generate)

    v = sub.add_parser("verify", help="re-check every file of a data set against its manifest")
    v.add_argument("dataset")
    v.set_defaults(func=_cmd_verify)

    i = sub.add_parser(
        "import",
        help="make a data set from a real multi-view capture",
        description="Make a hullsplat data set (metres, +Y up, undistorted) from a real "
        "capture. Layouts of each format: README, 'Relight your own capture'.",
    )
    i.add_argument("src", help="source folder, calibration file or transforms.json")
    i.add_argument(
        "--format",
        required=True,
        help="d3dgs (train_meta.json, ims/, seg/) | opencv (FileStorage calibration; "
        "images, per-camera videos or frames/<frame>/ folders) | tum | middlebury | pmatrix | "
        "colmap (cameras.txt, images.txt, images/, masks/) | nerfstudio (transforms.json "
        "with mask_path)",
    )
    i.add_argument("--out", required=True)
    i.add_argument(
        "--frames", metavar="START:STOP:STEP", help="the frames to import (default: all)"
    )
    i.add_argument(
        "--units",
        default="auto",
        help="the calibration's unit: m | cm | mm | auto (found from the rig's size; default)",
    )
    i.add_argument(
        "--up",
        default="auto",
        choices=("auto", "+x", "-x", "+y", "-y", "+z", "-z"),
        help="the calibration's up axis (default auto: against the cameras' image-down axes)",
    )
    i.add_argument(
        "--fps", type=float, help="frame rate where the source does not say it (default 30)"
    )
    i.add_argument(
        "--background",
        metavar="FOLDER",
        help="background plates, NAME.* per camera (an image, or a video whose median is the "
        "plate): silhouettes by background subtraction (per-camera folders' background.* "
        "and opencv's backgrounds/NAME.* are found without it)",
    )
    i.add_argument(
        "--strict",
        action="store_true",
        help="a silhouette covering more than 60%% or less than 0.05%% of its image is an "
        "error, not a warning",
    )
    i.add_argument("--quiet", action="store_true", help="no progress bar")
    i.add_argument(
        "--silhouette",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="silhouette setting (hull.silhouettes.SilhouetteConfig), e.g. method=threshold, "
        "threshold=0.05, margin=2, invert=true; repeatable",
    )
    i.add_argument("--overwrite", action="store_true")
    i.set_defaults(func=_cmd_import)

    b = sub.add_parser("bench", help="run benchmarks, print medians, save JSON")
    b.add_argument("stage", nargs="?", default="all", choices=(*STAGES, *SLOW_STAGES, "all"))
    b.add_argument("--json", help="write (merge) results into this JSON file")
    b.add_argument(
        "--quick", action="store_true", help="few repeats: check that the benchmarks run"
    )
    b.add_argument(
        "--with-tests",
        action="store_true",
        help="coldstart only: also time make test in a second fresh clone (several minutes)",
    )
    b.add_argument(
        "--keep",
        action="store_true",
        help="coldstart only: keep the temporary clones, logs and kernel caches",
    )
    b.set_defaults(func=_cmd_bench)

    r = sub.add_parser("run", help="relight a data set: video, report, timings")
    r.add_argument("dataset")
    r.add_argument("--out", required=True, help="output folder")
    r.add_argument("--mode", default="fast", choices=("fast", "quality"))
    r.add_argument("--mode-schedule", help="switch modes at frames, e.g. 0:fast,24:quality")
    r.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a setting, e.g. lights=16 or normals.method=angle; repeatable",
    )
    r.add_argument("--config", help="a TOML file of settings (tables mirror the config)")
    r.add_argument(
        "--probe",
        action="append",
        help="the light: a mirror-ball video (another data set, a folder of frames, or a video "
        "file: MP4 ...), or an HDR environment map (.hdr / .exr: lat-long 2:1 or angular "
        "square; an 8-bit image is clipped) or a folder of them, one per frame (without "
        "--probe-camera). Given twice or more: views of the same ball filmed at once from "
        "different sides (each with its --probe-camera, in the same order), which fill each "
        "other's blind spots",
    )
    r.add_argument(
        "--probe-camera",
        metavar="FILE",
        action="append",
        help="JSON camera (K, R, t, width, height) of a folder of probe frames or a probe video "
        "(or a dataset.json: its probe camera); a folder with it holds mirror-ball frames. "
        "One per --probe of a ball",
    )
    r.add_argument(
        "--probe-format",
        metavar="latlong|angular",
        help="environment maps' format (default: by shape, 2:1 lat-long, square angular)",
    )
    r.add_argument(
        "--probe-rotate",
        metavar="DEG",
        help="turn the light about +Y (world up) by DEG degrees, counter-clockwise seen from "
        "above (+X toward -Z); environment maps and mirror balls alike",
    )
    r.add_argument(
        "--probe-circle",
        metavar="X,Y,R",
        action="append",
        help="the mirror ball's circle in the probe frames, pixels (centre x, y from the "
        "top-left pixel's centre; radius): used as it is on every frame, no search",
    )
    r.add_argument(
        "--virtual-camera",
        metavar="FILE",
        help="the view to render: a JSON camera (K, R, t, width, height; or a dataset.json: its "
        "virtual camera), a capture camera by name (cam_03), or between:cam_01,cam_02:0.5. "
        "Default: the data set's, else the capture camera nearest the rig's mean viewing "
        "direction, reframed to 512x512 around the object (written to OUT/virtual_camera.json)",
    )
    r.add_argument("--frames", type=int, help="relight only the first N frames")
    r.add_argument("--exr", action="store_true", help="also write every relit frame as EXR")
    r.add_argument(
        "--fps", help="video frame rate, an integer (default: the data set's; 24 with --follow)"
    )
    r.add_argument(
        "--follow",
        action="store_true",
        help="DATASET is a folder still being filled: relight each frame as soon as it is "
        "complete (needs --virtual-camera and --probe-camera until dataset.json exists)",
    )
    r.add_argument(
        "--idle-timeout",
        type=float,
        metavar="SECONDS",
        help="with --follow: stop when no new frame has come for this long (default 10)",
    )
    _add_workers(r, follow=True)
    r.add_argument(
        "--overwrite",
        action="store_true",
        help="write into a folder that holds files no hullsplat run wrote: the run's own "
        "outputs (relit.mp4, report.html, timings.json, frames/, virtual_camera.json, "
        "run.json) replace files of those names, the others are kept",
    )
    r.add_argument(
        "--resume",
        action="store_true",
        help="continue a run into the same --out that was killed or interrupted, with the "
        "same data set, frames and settings: its finished frames (checked by sha256) are "
        "kept, the rest relit; the outputs are the same bytes as an uninterrupted run's",
    )
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=_cmd_run)

    from . import regenerate, view

    regenerate.add_parser(sub)
    view.add_parser(sub)

    d = sub.add_parser("demo", help="run the main job on the embedded demo recipe")
    d.add_argument("--out", default=str(DEFAULT_DEMO_OUT))
    _add_workers(d)
    d.set_defaults(func=_cmd_demo)
    return p


def _threading_defaults() -> None:
    """Numba's OpenMP layer first, unless the user chose a layer (:mod:`tools.threads`)."""
    from .threads import ALONE, prefer

    prefer(ALONE)


def _one_line_warnings() -> None:
    """Warnings as one line each, ``hullsplat: warning: ...`` (no source line)."""
    import warnings

    warnings.formatwarning = lambda message, *args, **kwargs: f"hullsplat: warning: {message}\n"


def main(argv: list[str] | None = None) -> int:
    _threading_defaults()
    _one_line_warnings()
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, OSError) as e:
        msg = str(e) or type(e).__name__
        if isinstance(e, OSError) and e.filename and str(e.filename) not in msg:
            msg = f"{e.filename}: {msg}"
        print(
            f"hullsplat: error: {msg.splitlines()[0] if msg else type(e).__name__}", file=sys.stderr
        )
        return 2
    except KeyboardInterrupt as e:
        said = f" ({e.args[0]})" if e.args and isinstance(e.args[0], str) else ""
        print(f"hullsplat: interrupted{said}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
