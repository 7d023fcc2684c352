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


def _cmd_generate(args) -> int:
    from datasets_synth.generate import generate
    from datasets_synth.recipe import load_recipe

    recipe = load_recipe(args.recipe)
    out = Path(args.out) if args.out else Path("out/datasets") / recipe.name
    generate(recipe, out, overwrite=args.overwrite, progress=not args.quiet)
    print(f"data set written to {out}")
    return 0


def _cmd_verify(args) -> int:
    from hull.dataset import read_manifest, verify_dataset

    report = verify_dataset(args.dataset)
    if report.ok:
        print(f"{args.dataset}: ok ({len(read_manifest(args.dataset)['files'])} files verified)")
        return 0
    print(f"{args.dataset}: {report.summary()}", file=sys.stderr)
    return 1


def _cmd_import(args) -> int:
    from hull.importers import import_dataset

    out = import_dataset(args.src, args.format, args.out, overwrite=args.overwrite)
    print(f"data set written to {out}")
    return 0


def _cmd_bench(args) -> int:
    stages = STAGES if args.stage == "all" else (args.stage,)
    bench = Bench(quick=args.quick)
    ran = []
    for stage in stages:
        try:
            module = importlib.import_module(f"tools.bench_{stage}")
        except ModuleNotFoundError as e:
            if args.stage == "all" and e.name == f"tools.bench_{stage}":
                continue
            raise
        print(f"== bench {stage}")
        module.run(bench, quick=args.quick)
        ran.append(stage)
    if args.json:
        path = bench.save(args.json)
        print(f"results saved to {path}")
    return 0


def _cmd_demo(args) -> int:
    from datasets_synth.generate import generate
    from datasets_synth.recipe import load_recipe

    from hull.dataset import MANIFEST, verify_dataset

    out = Path(args.out)
    dataset = out / "dataset"
    if (dataset / MANIFEST).is_file() and verify_dataset(dataset).ok:
        print(f"demo data set present at {dataset}")
    else:
        generate(load_recipe("demo"), dataset, overwrite=True, progress=True)
        print(f"demo data set written to {dataset}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hullsplat",
        description="Relight captured, moving objects with live mirror-ball light.",
    )
    sub = p.add_subparsers(dest="command", required=True)

    g = sub.add_parser("generate", help="generate a synthetic data set from a recipe")
    g.add_argument("recipe", help="a shipped recipe name (tiny, demo, bench) or a .toml/.json file")
    g.add_argument("--out", help="output folder (default out/datasets/NAME)")
    g.add_argument("--overwrite", action="store_true", help="replace a data set already in --out")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_cmd_generate)

    v = sub.add_parser("verify", help="re-check every file of a data set against its manifest")
    v.add_argument("dataset")
    v.set_defaults(func=_cmd_verify)

    i = sub.add_parser("import", help="make a data set from a real multi-view capture")
    i.add_argument("src", help="source folder or calibration file")
    i.add_argument(
        "--format",
        required=True,
        help="tum (P-matrix folder), middlebury (*_par.txt), opencv (FileStorage)",
    )
    i.add_argument("--out", required=True)
    i.add_argument("--overwrite", action="store_true")
    i.set_defaults(func=_cmd_import)

    b = sub.add_parser("bench", help="run benchmarks, print medians, save JSON")
    b.add_argument("stage", nargs="?", default="all", choices=(*STAGES, "all"))
    b.add_argument("--json", help="write (merge) results into this JSON file")
    b.add_argument(
        "--quick", action="store_true", help="few repeats: check that the benchmarks run"
    )
    b.set_defaults(func=_cmd_bench)

    d = sub.add_parser("demo", help="run the main job on the embedded demo recipe")
    d.add_argument("--out", default=str(DEFAULT_DEMO_OUT))
    d.set_defaults(func=_cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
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
    except KeyboardInterrupt:
        print("hullsplat: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
