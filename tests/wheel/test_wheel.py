"""One import name: the wheel holds ``hullsplat/`` alone, and the code imports itself that way."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
FOLDERS = ("hull", "splat", "lighting", "datasets_synth", "tools")
TOP_LEVEL = ("hull", "splat", "lighting", "datasets_synth", "tools")


def _sources() -> set[str]:
    """Every module of the repository's package folders, at its installed path."""
    out = {str(p.relative_to(ROOT)) for p in (ROOT / "hullsplat").rglob("*.py")}
    for folder in FOLDERS:
        for p in (ROOT / folder).rglob("*.py"):
            if "__pycache__" not in p.parts:
                out.add(f"hullsplat/{p.relative_to(ROOT)}")
    return out


def test_wheel_holds_hullsplat_alone_with_every_module(tmp_path):
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path), str(ROOT)],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("hullsplat-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names}
    dist_info = {t for t in top if t.endswith(".dist-info")}
    assert top - dist_info == {"hullsplat"}, sorted(top)
    missing = _sources() - set(names)
    assert not missing, f"modules left out of the wheel: {sorted(missing)[:5]}"
    assert "hullsplat/datasets_synth/recipes/demo.toml" in names
    assert "hullsplat/tools/kernel_signatures.json" in names
    entry = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith("entry_points.txt")))
    assert b"hullsplat = hullsplat.tools.cli:main" in entry


def _module_names() -> list[str]:
    names = []
    for path in sorted(_sources()):
        parts = path[: -len(".py")].split("/")
        if parts[-1] == "__main__":
            continue
        names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


def test_every_module_imports_as_hullsplat_and_no_top_level_name(tmp_path):
    names = _module_names()
    # run away from the repository, so its folders are not on sys.path as top-level names
    code = (
        "import importlib, sys\n"
        f"for name in {names!r}:\n"
        "    importlib.import_module(name)\n"
        f"print(sorted(n for n in sys.modules if n.split('.')[0] in {TOP_LEVEL!r}))\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    assert len(names) >= 60  # the five folders' modules, not only the root
    assert r.stdout.strip() == "[]", f"modules imported under a top-level name: {r.stdout}"
