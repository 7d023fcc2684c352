"""Benchmarks of the synthetic data-set generator (``hullsplat bench generate``).

``generate/rig_frame_8x512``: one rig-frame of the ``bench`` recipe (8 cameras at 512x512,
colour and silhouette each, virtual-view ground truth, environment map, 640x480 mirror-ball
frame and preview), files written, into a temporary folder. Successive calls write
successive frames (each frame has its own pose and light), after a warm-up that builds the
per-process state (renderer, meshes, Embree scenes, probe geometry).
"""

from __future__ import annotations

import itertools
import tempfile


def run(bench, quick: bool) -> None:
    from hullsplat.datasets_synth.generate import generate_frame, setup
    from hullsplat.datasets_synth.recipe import load_recipe

    recipe = load_recipe("bench")
    setup(recipe)
    frames = itertools.cycle(range(recipe.num_frames))
    with tempfile.TemporaryDirectory(prefix="hullsplat-bench-generate-") as root:
        entry = bench.measure(
            "generate/rig_frame_8x512",
            lambda: generate_frame(recipe, next(frames), root),
            repeats=3 if quick else 10,
            warmup=1 if quick else 2,
        )
    bench.metric("generate/rig_frames_per_s", 1000.0 / entry["median_ms"], "rig-frames/s")
