"""``hullsplat run`` with a kernel cache folder that cannot be written: it still works."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from hullsplat import jit


@pytest.mark.slow
def test_run_with_an_unwritable_kernel_cache_compiles_in_memory_and_says_so_once(tiny, tmp_path):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the cache folder would be")
    env = {**os.environ, jit.CACHE_ENV: str(blocker / "kernels")}
    env.pop(jit._WARNED_ENV, None)
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "hullsplat", "run", str(tiny), "--out", str(out), "--workers", "2"],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    said = [line for line in r.stderr.splitlines() if "kernel cache" in line]
    # once: the frame workers, started after the warning, stay quiet
    assert len(said) == 1, r.stderr
    assert "not-a-folder/kernels" in said[0] and "compile in memory" in said[0]
    assert not (blocker.parent / "kernels").exists()
    timings = json.loads((out / "timings.json").read_text())
    assert len(timings["frames"]) == 3  # every frame relit
    assert (out / "relit.mp4").stat().st_size > 0
