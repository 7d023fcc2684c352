"""The frame workers' warm-up: the recorded kernels cover a frame, shared out evenly."""

from __future__ import annotations

import pytest
from hullsplat.tools import warmup


def test_shares_hold_every_kernel_once_longest_first_to_the_least_loaded():
    entries = [("a", "s", 5.0), ("b", "s", 4.0), ("c", "s", 3.0), ("d", "s", 3.0), ("e", "s", 1)]
    parts = warmup.shares(entries, 2)
    assert sorted(e for p in parts for e in p) == sorted(e[:2] for e in entries)
    seconds = {name: s for name, _, s in entries}
    loads = sorted(sum(seconds[n] for n, _ in p) for p in parts)
    assert loads == [8.0, 8.0]  # a+c | b+d+e: as even as it gets here
    assert warmup.shares(entries[:1], 3) == [[("a", "s")], [], []]


def _take_all(turns, out, delay):
    import time

    for entry in turns:
        out.put(entry)
        time.sleep(delay)  # a long compile: the other worker takes the next ones
    out.put(None)


def test_take_turns_hands_every_kernel_out_once_longest_first_to_whoever_asks():
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    entries = [(f"k{i}", "s", float(i)) for i in range(12)]
    turns = warmup.TakeTurns(entries, ctx)
    assert turns.entries[0] == ("k11", "s")  # longest first
    out = ctx.Queue()
    procs = [ctx.Process(target=_take_all, args=(turns, out, d)) for d in (0.3, 0.0)]
    for p in procs:
        p.start()
    got, done = [], 0
    while done < 2:
        entry = out.get(timeout=60)
        done += entry is None
        got += [tuple(entry)] if entry is not None else []
    for p in procs:
        p.join(60)
    assert sorted(got) == sorted(e[:2] for e in entries)  # each once, none lost
    assert list(turns) == []  # and none left for a late worker


def test_signatures_file_lists_each_mode_and_a_bad_file_reads_as_none(tmp_path):
    for mode in ("fast", "quality"):
        entries = warmup.load_signatures([mode])
        assert len(entries) >= 20, mode  # every stage's kernels: hull, splat, shading
        # a helper the recording process had compiled for its lights before the frame
        # (the lights' kernels call it too) records 0 s; the frame's kernels take seconds
        assert all(s >= 0 for _, _, s in entries)
        assert sum(s for _, _, s in entries) > 10, mode
    both = warmup.load_signatures(["fast", "quality"])
    assert len({(n, s) for n, s, _ in both}) == len(both)  # each once
    bad = tmp_path / "sig.json"
    bad.write_text("{not json")
    assert warmup.load_signatures(["fast"], bad) == []
    assert warmup.load_signatures(["fast"], tmp_path / "missing.json") == []


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["fast", "quality"])
def test_recorded_signatures_cover_what_a_frame_worker_calls(tiny, mode):
    # in a fresh interpreter (a kernel compiled earlier in this one would not show)
    have = {(n, s) for n, s, _ in warmup.load_signatures([mode])}
    calls = warmup.fresh_process_calls(tiny, mode)
    assert calls, "a frame calls kernels"
    missing = [name for name, sig, _ in calls if (name, sig) not in have]
    assert not missing, (
        f"{mode}: kernels or signatures not in {warmup.SIGNATURES.name}: {missing}; "
        "rerun `python -m hullsplat.tools.warmup record --dataset <demo> <tiny>`"
    )


@pytest.mark.slow
def test_a_real_capture_calls_only_recorded_kernels(real_data, tmp_path):
    """The Panoptic capture, imported as a user would and lit by an HDR file, calls no
    kernel with types the demo and tiny did not (its importer's rotations came transposed,
    in Fortran order, and compiled 5 kernels again in every worker: 5 s of a cold run)."""
    from hullsplat.hull.importers import import_dataset

    src = real_data / "multiview_video" / "panoptic_basketball"
    probe = real_data / "probes" / "latlong" / "pisa_256x128.hdr"
    if not (src / "train_meta.json").is_file() or not probe.is_file():
        pytest.skip(f"the Panoptic capture or the Pisa probe is not under {real_data}")
    ds = tmp_path / "panoptic"
    import_dataset(src, "d3dgs", ds, frames=range(0, 1))
    have = {(n, s) for n, s, _ in warmup.load_signatures(["fast", "quality"])}
    for mode in ("fast", "quality"):
        calls = warmup.fresh_process_calls(ds, mode, probe=str(probe))
        missing = [name for name, sig, _ in calls if (name, sig) not in have]
        assert calls and not missing, f"{mode}: not in {warmup.SIGNATURES.name}: {missing}"


def test_no_warm_up_without_a_cache_to_share_or_with_one_worker(monkeypatch):
    import multiprocessing as mp

    from hullsplat.tools import framepool

    from hullsplat import jit

    ctx = mp.get_context("spawn")
    assert framepool._warm_plan(ctx, "fast", 1) is None
    monkeypatch.setattr(jit, "cache_root", lambda: None)
    assert framepool._warm_plan(ctx, "fast", 2) is None
    monkeypatch.undo()
    if jit.cache_root() is not None:
        queue, everything, barrier = framepool._warm_plan(ctx, "fast", 2)
        assert sorted(queue.entries) == sorted(everything)
        assert barrier.parties == 2


def test_no_kernel_is_compiled_for_two_sets_of_types():
    # a kernel called with one set of argument types is compiled once; a second set (an
    # int32 where an int64 came before, a non-contiguous array) compiles it again
    by_name: dict[str, set[str]] = {}
    for name, sig, _ in warmup.load_signatures(["fast", "quality"]):
        by_name.setdefault(name, set()).add(sig)
    twice = {name: len(sigs) for name, sigs in by_name.items() if len(sigs) > 1}
    assert not twice, f"kernels compiled for several signatures: {twice}"
