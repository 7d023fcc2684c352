"""The run summary, ``timings.json``'s ``warmup`` and the report: the warm-up (compilation on
each worker's first frame) apart from the steady rate after it.

The runs are on the tiny recipe's data set (conftest.py): 4 cameras at 128x128, 3 frames;
the frame-pool run on a 7-frame copy of the recipe (a pool of 2 needs 6 frames or more for a
steady rate, :func:`tools.relight.steady_start_frame`).
"""

import contextlib
import io
import json
import re
import time
from html.parser import HTMLParser
from pathlib import Path

import pytest
from hullsplat.datasets_synth.generate import generate
from hullsplat.datasets_synth.recipe import load_recipe
from hullsplat.tools.cli import main
from hullsplat.tools.relight import (
    RunSummary,
    describe_warmup,
    steady_rate,
    steady_start_frame,
)

#: "compiled and warmed up in 21.3 s (...)" and "2 frames at 38.2 frames/s after it/them"
WARMUP = re.compile(r"compiled and warmed up in (\d+\.\d) s \(")
STEADY = re.compile(r"; (\d+) frames? at (\d+\.\d) frames/s after (it|them)")
#: an unfilled str.format placeholder: "{difference}", "{psnr_db}", "{}"
PLACEHOLDER = re.compile(r"\{[a-z_]*\}")


class _Text(HTMLParser):
    """The text a browser shows (not the style sheet), image captions and alt texts included."""

    def __init__(self):
        super().__init__()
        self.parts: list[str] = []
        self._in_style = False

    def handle_starttag(self, tag, attrs):
        self._in_style = tag == "style"
        self.parts += [v for k, v in attrs if k == "alt" and v]

    def handle_endtag(self, tag):
        self._in_style = False

    def handle_data(self, data):
        if not self._in_style:
            self.parts.append(data)


def _report_text(out: Path) -> str:
    parser = _Text()
    parser.feed((out / "report.html").read_text())
    return "\n".join(parser.parts)


def _run(argv) -> tuple[str, dict, float, float]:
    """``hullsplat run ARGV``: (its summary line, timings.json, time.time() before and after)."""
    stdout = io.StringIO()
    before = time.time()
    with contextlib.redirect_stdout(stdout):
        assert main(["run", *argv, "--quiet"]) == 0
    after = time.time()
    out = Path(argv[argv.index("--out") + 1])
    lines = stdout.getvalue().splitlines()
    return lines[0], json.loads((out / "timings.json").read_text()), before, after


# --------------------------------------------------------------------- analytic cases
def test_steady_rate_is_timed_from_the_start_frame():
    # one process: frames finished at 10 s (warm-up), then every 0.5 s
    assert steady_rate([10.0, 10.5, 11.0, 11.5], 0) == (pytest.approx(2.0), 3)
    assert steady_start_frame(1) == 0


def test_steady_rate_of_a_pool_leaves_out_the_frames_made_during_the_warm_up():
    # 2 workers, 2 frames each in flight: worker 0 (warm at 10 s) relit frames 0, 2 and 4
    # while worker 1 was warming up; they all come out when worker 1's frame 1 does (20 s),
    # then one frame every 0.25 s. Timed from frame 1 (the warm-up's end) the rate would be
    # 5 frames in 0.75 s (6.7/s); timed from frame 4, 2 frames in 0.5 s: the true 4/s.
    done = [10.0, 20.0, 20.0, 20.0, 20.25, 20.5, 20.75]
    assert steady_start_frame(2) == 4
    assert steady_rate(done, steady_start_frame(2)) == (pytest.approx(4.0), 2)


@pytest.mark.parametrize("done", [[], [3.0], [3.0, 4.0, 5.0]])
def test_too_few_frames_for_a_steady_rate_give_none(done):
    assert steady_rate(done, len(done) - 1 if done else 0) == (None, 0)


def test_no_time_passed_is_no_rate():
    assert steady_rate([1.0, 1.0], 0) == (None, 1)


def _summary(**kw) -> RunSummary:
    return RunSummary(Path("out"), 48, {"total": 25.0}, [], [], 100.0, **kw)


def test_describe_warmup_says_both_figures():
    text = describe_warmup(
        _summary(first_frame_s=21.31, warm_s=21.31, steady_fps=38.24, steady_frames=47)
    )
    assert text == (
        "compiled and warmed up in 21.3 s (first frame); 47 frames at 38.2 frames/s after it"
    )
    pool = describe_warmup(
        _summary(
            workers=2,
            first_frame_s=20.0,
            warm_s=22.04,
            steady_fps=60.0,
            steady_frames=43,
            steady_start=4,
        )
    )
    assert WARMUP.search(pool).group(1) == "22.0"  # every worker warm
    assert "the first frame at 20.0 s" in pool
    assert STEADY.search(pool).groups() == ("43", "60.0", "them")


def test_describe_warmup_says_when_there_is_no_steady_rate():
    text = describe_warmup(
        _summary(workers=2, first_frame_s=5.0, warm_s=5.5, steady_fps=None, steady_start=4)
    )
    assert WARMUP.search(text) and not STEADY.search(text)
    assert "too few frames after them to measure a steady rate" in text
    assert "6 frames or more on 2 workers" in text


# --------------------------------------------------------------------- whole runs
@pytest.fixture(scope="module")
def one_process(tiny, tmp_path_factory):
    """The tiny set relit in this process, with its own light (ground truth: PSNR)."""
    out = tmp_path_factory.mktemp("summary") / "run"
    return (out, *_run([str(tiny), "--out", str(out), "--workers", "1"]))


def test_summary_line_has_the_warm_up_and_the_steady_rate(one_process):
    _, line, timings, _, _ = one_process
    w = timings["warmup"]
    assert line.startswith("relit 3 frames: compiled and warmed up in")
    assert float(WARMUP.search(line).group(1)) == pytest.approx(w["first_frame_s"], abs=0.051)
    frames, fps, _ = STEADY.search(line).groups()
    assert int(frames) == w["steady_frames"] == 2
    assert float(fps) == pytest.approx(w["steady_fps"], abs=0.051)
    assert "PSNR" in line


def test_timings_have_the_warm_up(one_process):
    _, _, timings, before, after = one_process
    w = timings["warmup"]
    assert {"first_frame_s", "first_frame_unix", "steady_fps", "steady_frames"} <= set(w)
    assert 0 < w["first_frame_s"] <= timings["wall_s"] + (after - before)
    # the first frame was finished during the run, and at least first_frame_s after it began
    assert before + w["first_frame_s"] <= w["first_frame_unix"] + 1e-3
    assert w["first_frame_unix"] <= after
    assert w["steady_fps"] > 0 and w["steady_frames"] == 2
    assert (w["warm_s"], w["warm_frames"], w["steady_start"]) == (w["first_frame_s"], 1, 0)
    # 2 frames after the first, in no more time than the run took after it
    assert w["steady_fps"] >= 2 / (after - before - w["first_frame_s"]) * 0.999


def test_report_has_the_figures_and_no_unfilled_placeholder(one_process):
    out, _, timings, _, _ = one_process
    text = _report_text(out)
    assert PLACEHOLDER.findall(text) == []
    assert WARMUP.search(text) and STEADY.search(text)
    # the error images' captions: each frame's own PSNR, as timings.json has it
    captions = re.findall(r"error \|relit - ground truth\|: PSNR (\d+\.\d\d) dB", text)
    psnr = {f"{f['psnr_db']:.2f}" for f in timings["frames"]}
    assert len(captions) >= 3 * 2  # 3 sample frames: figure caption and alt text
    assert set(captions) <= psnr
    assert "Light samplers on frame 0's environment" in text


def test_a_one_frame_run_has_no_steady_rate(tiny, tmp_path):
    out = tmp_path / "run"
    line, timings, _, _ = _run([str(tiny), "--out", str(out), "--workers", "1", "--frames", "1"])
    w = timings["warmup"]
    assert w["first_frame_s"] > 0 and w["steady_fps"] is None and w["steady_frames"] == 0
    assert WARMUP.search(line) and not STEADY.search(line)
    assert "too few frames after it to measure a steady rate" in line
    assert "frames/s" not in line  # no made-up rate
    text = _report_text(out)
    assert "too few frames" in text and PLACEHOLDER.findall(text) == []


@pytest.mark.parametrize(
    "light, table",
    [
        # an environment map as the light: its first map
        (["--probe", "env/000001.exr"], "Light samplers on the probe's first map"),
        # a mirror ball other than the data set's own (here its frames, as a folder): the
        # ball of the first probe frame, unwrapped
        (["--probe", "probe", "--probe-camera", "dataset.json"], "mirror ball, unwrapped"),
    ],
    ids=["env-map", "ball"],
)
def test_a_run_without_ground_truth_has_the_sampler_table(tiny, tmp_path, light, table):
    out = tmp_path / "run"
    light = [a if a.startswith("--") else str(tiny / a) for a in light]
    line, timings, _, _ = _run([str(tiny), "--out", str(out), "--workers", "1", *light])
    assert timings["psnr_mean_db"] is None and "PSNR" not in line  # no ground truth
    html = (out / "report.html").read_text()
    text = _report_text(out)
    assert table in text and "No sampler table" not in text
    table_html = html[html.index("Light samplers") :]
    rows = re.findall(r"<tr><td>(\w+)</td><td>(\d+\.\d\d) %</td>", table_html)
    assert [r[0] for r in rows[:5]] == ["ll", "ca", "median_cut", "hybrid", "hybrid_fast"]
    assert "ground truth" not in text.split("Frames")[-1]  # no error images, no captions
    assert PLACEHOLDER.findall(text) == []


@pytest.mark.slow
def test_a_frame_pool_run_times_the_steady_rate_after_every_worker_warmed_up(tmp_path):
    ds = tmp_path / "ds"
    generate(load_recipe("tiny", {"num_frames": 7}), ds, progress=False)
    out = tmp_path / "run"
    line, timings, before, after = _run([str(ds), "--out", str(out), "--workers", "2"])
    w = timings["warmup"]
    assert (w["warm_frames"], w["steady_start"], w["steady_frames"]) == (2, 4, 2)
    assert 0 < w["first_frame_s"] <= w["warm_s"] < after - before
    assert w["steady_fps"] > 0
    assert line.startswith("relit 7 frames on 2 workers: compiled and warmed up in ")
    assert float(WARMUP.search(line).group(1)) == pytest.approx(w["warm_s"], abs=0.051)
    assert STEADY.search(line).groups()[:2] == ("2", f"{w['steady_fps']:.1f}")
    text = _report_text(out)
    assert STEADY.search(text) and PLACEHOLDER.findall(text) == []
