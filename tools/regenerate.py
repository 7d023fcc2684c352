"""Offline regeneration of many data sets on Dask: ``hullsplat regenerate PLAN --out ROOT``.

A plan is a TOML file. Each ``[[dataset]]`` table names a recipe, optional overrides and
optional parameter sweeps; every combination of the sweeps is one data set. Each
``[[relight]]`` table asks for data sets relit under probes and modes::

    retries = 2                        # re-runs of a task that raised (default 2); a task whose
                                       # worker died is re-run by the scheduler in any case

    [[dataset]]
    recipe = "tiny"                    # a shipped recipe (tiny, demo, bench) or a .toml/.json
                                       # file, relative to the plan's folder
    name = "walk"                      # default: the recipe's name
    overrides = { num_frames = 2, rig.width = 96 }   # dotted keys of the recipe
    seeds = [1, 2]                     # short for sweep.seed
    sweep = { "rig.num_cameras" = [4, 8] }

    [[relight]]
    dataset = "walk-seed1-rig_num_cameras4"   # a data set of the plan or a data-set folder (or a list)
    probe = "walk-seed2-rig_num_cameras4"     # whose mirror-ball video lights it; default its own (or a list)
    mode = ["fast", "quality"]                # default "fast"

A swept data set is named ``NAME-KEYVALUE-...`` in the order the sweep lists its keys
(dots become ``_``; in numbers ``.`` becomes ``p`` and ``-`` becomes ``m``), so the example
above makes ``walk-seed1-rig_num_cameras4``, ``walk-seed1-rig_num_cameras8``,
``walk-seed2-rig_num_cameras4``, ``walk-seed2-rig_num_cameras8``; the recipe inside each is
given that name. A relit sequence is named ``DATASET-PROBE-MODE`` (``PROBE`` is ``own``
when the data set's own video lights it).

Each (data set, frame) and each (relit sequence, frame) is one task on dask.distributed: an
embedded ``LocalCluster`` of single-threaded worker processes by default (one per core), or
an existing cluster (``--scheduler tcp://HOST:PORT``) whose workers run this hullsplat and
see ``ROOT`` at the same path. Relighting a plan's data set starts once that data set is
finished.

Layout under ``ROOT``::

    datasets/NAME/                    a data set (hull.dataset layout), dataset.json last
    relit/NAME/frames/F.exr, F.png    relit virtual view (float32 linear RGB; sRGB preview)
    relit/NAME/dataset.json           its manifest (same schema: ``hullsplat verify`` checks it)
    */NAME/incomplete.json            only while unfinished: the missing frames and why
    .regenerate/{datasets,relit}/NAME/F.json   per finished frame: {relpath: sha256}

Every frame depends on the recipe (or the source data sets and the mode) and the frame
index only, so the files are byte-identical whatever the number of workers or the order of
execution. A frame whose record matches its inputs and whose files still have the recorded
sha256 is skipped; an output whose ``dataset.json`` matches the plan and verifies is skipped
whole. An output gets its ``dataset.json`` only when every frame is done: a folder with
``incomplete.json`` and no manifest is what a partly failed (or interrupted) one looks
like, and ``hullsplat verify`` refuses it.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import re
import sys
import time
import tomllib
import uuid
from collections.abc import Callable
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path

CONNECT_TIMEOUT_S = 5.0  # an unreachable --scheduler is reported after this long
WORKER_WAIT_S = 10.0  # how long a reachable scheduler may take to show its first worker
ALLOWED_FAILURES = 3  # embedded cluster: worker deaths a task survives (the Dask default)
DEFAULT_RETRIES = 2
DATASETS_DIR = "datasets"
RELIT_DIR = "relit"
STATE_DIR = ".regenerate"
INCOMPLETE = "incomplete.json"
RECORD_SCHEMA = "hullsplat.regenerate.frame/1"
INCOMPLETE_SCHEMA = "hullsplat.regenerate.incomplete/1"

_PLAN_KEYS = ("retries", "dataset", "relight")
_DATASET_KEYS = ("recipe", "name", "overrides", "seeds", "sweep")
_RELIGHT_KEYS = ("dataset", "probe", "mode")
_NAME = re.compile(r"[A-Za-z0-9_-]+")
_ADDRESS = re.compile(r"(tcp|tls)://(\[[0-9A-Fa-f:.]+\]|[^\s:/\[\]]+):(\d{1,5})/?")


class PlanError(ValueError):
    """A plan is malformed; the message names the file, the table and the key."""


# ====================================================================== the plan
@dataclass(frozen=True)
class DatasetJob:
    """One data set to generate.

    Attributes
    ----------
    name : str
        Folder name under ``ROOT/datasets`` (also the recipe's ``name``).
    recipe : datasets_synth.recipe.Recipe
        The validated recipe, overrides and sweep values applied.
    where : str
        The plan table it came from, for messages (``plan.toml: dataset[0]``).
    """

    name: str
    recipe: object
    where: str


@dataclass(frozen=True)
class RelightJob:
    """One relit sequence: a data set under a probe's light, in one mode.

    Attributes
    ----------
    name : str
        Folder name under ``ROOT/relit``: ``DATASET-PROBE-MODE``.
    dataset : str
        A data set of the plan (its name) or a finished data-set folder (absolute path).
    probe : str or None
        Same, for the mirror-ball video; None: the data set's own.
    mode : str
        ``fast`` or ``quality``.
    num_frames : int
        Frames of ``dataset`` (a shorter probe video repeats its last frame).
    where : str
        The plan table it came from.
    """

    name: str
    dataset: str
    probe: str | None
    mode: str
    num_frames: int
    where: str


@dataclass(frozen=True)
class Plan:
    """A validated plan.

    Attributes
    ----------
    source : str
        The plan file (for messages).
    datasets : tuple[DatasetJob, ...]
        In plan order, sweeps expanded.
    relights : tuple[RelightJob, ...]
    retries : int
        Re-runs of a task that raised. Default 2.
    """

    source: str
    datasets: tuple[DatasetJob, ...]
    relights: tuple[RelightJob, ...] = ()
    retries: int = DEFAULT_RETRIES

    @property
    def num_tasks(self) -> int:
        """One task per frame of every data set and every relit sequence."""
        generate = sum(job.recipe.num_frames for job in self.datasets)
        return generate + sum(job.num_frames for job in self.relights)


def _kind(value) -> str:
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "a list"
    return f"{type(value).__name__} {value!r}"


def _check_keys(table: dict, known: tuple[str, ...], where: str) -> None:
    for key in table:
        if key not in known:
            raise PlanError(f"{where}: unknown key {key!r} (known: {', '.join(known)})")


def _flatten(table, where: str, prefix: str = "") -> dict:
    """Nested tables (TOML's ``rig.width = 1``) -> dotted keys (``{"rig.width": 1}``)."""
    if not isinstance(table, dict):
        raise PlanError(f"{where}: expected a table, got {_kind(table)}")
    flat = {}
    for key, value in table.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, where, f"{path}."))
        else:
            flat[path] = value
    return flat


def _value_label(value) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (int, float)):
        return repr(value).replace("-", "m").replace(".", "p").replace("+", "")
    if isinstance(value, list):
        return "_".join(_value_label(v) for v in value)
    return re.sub(r"[^A-Za-z0-9_]", "_", str(value))


def sweep_name(base: str, values: dict) -> str:
    """The data-set name of one sweep combination: ``base-seed1-rig_num_cameras4``."""
    parts = [base] + [f"{key.replace('.', '_')}{_value_label(v)}" for key, v in values.items()]
    return "-".join(parts)


def _dataset_jobs(entry, where: str, base_dir: Path) -> list[DatasetJob]:
    from hullsplat.datasets_synth.recipe import SHIPPED, RecipeError, load_recipe

    if not isinstance(entry, dict):
        raise PlanError(f"{where}: expected a table ([[dataset]]), got {_kind(entry)}")
    _check_keys(entry, _DATASET_KEYS, where)
    if "recipe" not in entry:
        raise PlanError(f"{where}: missing key 'recipe' (a shipped recipe or a recipe file)")
    ref = entry["recipe"]
    if not isinstance(ref, str) or not ref:
        raise PlanError(f"{where}.recipe: expected a recipe name or file, got {_kind(ref)}")
    if ref not in SHIPPED and not Path(ref).is_absolute():
        ref = str(base_dir / ref)
    try:
        base = load_recipe(ref)
    except RecipeError as e:
        raise PlanError(f"{where}.recipe: {e}") from None

    overrides = _flatten(entry.get("overrides", {}), f"{where}.overrides")
    sweep = _flatten(entry.get("sweep", {}), f"{where}.sweep")
    if "seeds" in entry:
        if "seed" in sweep:
            raise PlanError(f"{where}: give 'seeds' or 'sweep.seed', not both")
        sweep = {"seed": entry["seeds"], **sweep}
    for key, values in sweep.items():
        label = "seeds" if key == "seed" and "seeds" in entry else f"sweep.{key}"
        if not isinstance(values, list) or not values:
            raise PlanError(f"{where}.{label}: expected a non-empty list, got {_kind(values)}")
    for key in ("name", *sweep):
        if key in overrides:
            what = "use the table's 'name' key" if key == "name" else "it is also swept"
            raise PlanError(f"{where}.overrides: {key!r} cannot be overridden here ({what})")
    if "name" in sweep:
        raise PlanError(f"{where}.sweep: 'name' cannot be swept (names come from the sweep)")

    base_name = entry.get("name", base.name)
    if not isinstance(base_name, str) or not _NAME.fullmatch(base_name):
        raise PlanError(
            f"{where}.name: expected letters, digits, '-' and '_', got {_kind(base_name)}"
        )
    jobs = []
    for combo in itertools.product(*sweep.values()):
        values = dict(zip(sweep, combo, strict=True))
        name = sweep_name(base_name, values)
        try:
            recipe = base.with_overrides(
                {**overrides, **values, "name": name}, source=f"{where} ({name})"
            )
        except RecipeError as e:
            raise PlanError(str(e)) from None
        jobs.append(DatasetJob(name, recipe, f"{where} ({name})"))
    return jobs


def _as_list(value, where: str) -> list[str]:
    items = value if isinstance(value, list) else [value]
    if not items or not all(isinstance(v, str) and v for v in items):
        raise PlanError(f"{where}: expected a string or a list of strings, got {_kind(value)}")
    return items


def _relight_ref(ref: str, frames: dict[str, int], base_dir: Path, where: str, need: tuple):
    """(reference, frame count): a data set of the plan (by name) or a finished folder."""
    from hullsplat.hull.dataset import MANIFEST, DatasetError, read_manifest

    if ref in frames:
        return ref, frames[ref]
    path = Path(ref) if Path(ref).is_absolute() else base_dir / ref
    if not (path / MANIFEST).is_file():
        known = ", ".join(frames) if frames else "none"
        raise PlanError(
            f"{where}: {ref!r} is neither a data set of this plan (known: {known}) "
            f"nor a data-set folder with {MANIFEST}"
        )
    try:
        m = read_manifest(path)
    except DatasetError as e:
        raise PlanError(f"{where}: {e}") from None
    for key in need:
        if not m.get(key):
            raise PlanError(f"{where}: {path / MANIFEST}: has no {key!r} (cannot be relit)")
    return str(path.resolve()), int(m.get("num_frames", 1))


def _relight_jobs(entry, where: str, frames: dict[str, int], base_dir: Path) -> list[RelightJob]:
    from hullsplat.tools.modes import MODES

    if not isinstance(entry, dict):
        raise PlanError(f"{where}: expected a table ([[relight]]), got {_kind(entry)}")
    _check_keys(entry, _RELIGHT_KEYS, where)
    if "dataset" not in entry:
        raise PlanError(f"{where}: missing key 'dataset' (a data set of the plan or a folder)")
    need_ds = ("virtual_camera", "probe")
    datasets = [
        _relight_ref(r, frames, base_dir, f"{where}.dataset", need_ds)
        for r in _as_list(entry["dataset"], f"{where}.dataset")
    ]
    probes = [(None, 0)]
    if "probe" in entry:
        probes = [
            _relight_ref(r, frames, base_dir, f"{where}.probe", ("probe",))
            for r in _as_list(entry["probe"], f"{where}.probe")
        ]
    modes = _as_list(entry.get("mode", "fast"), f"{where}.mode")
    for m in modes:
        if m not in MODES:
            expected = ", ".join(repr(x) for x in MODES)
            raise PlanError(f"{where}.mode: expected one of {expected}, got {m!r}")

    def label(ref):
        return "own" if ref is None else (ref if ref in frames else Path(ref).name)

    return [
        RelightJob(f"{label(d)}-{label(p)}-{m}", d, p, m, n, where)
        for (d, n), (p, _), m in itertools.product(datasets, probes, modes)
    ]


def plan_from_dict(data, source: str = "<plan>", base_dir=".") -> Plan:
    """Validate a parsed plan document.

    Parameters
    ----------
    data : dict
        As ``tomllib`` gives it.
    source : str
        Names the plan in messages.
    base_dir : path
        Folder that relative recipe and data-set paths are relative to.

    Raises
    ------
    PlanError
        One line naming the table and key: an unknown key, a missing or malformed recipe,
        a value of the wrong type, two outputs with one name, an unknown data set or mode
        in a relighting job, a recipe whose cameras miss the object.
    """
    base_dir = Path(base_dir)
    if not isinstance(data, dict):
        raise PlanError(f"{source}: expected a table at the top level, got {_kind(data)}")
    _check_keys(data, _PLAN_KEYS, source)
    retries = data.get("retries", DEFAULT_RETRIES)
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise PlanError(f"{source}: retries: expected an integer >= 0, got {_kind(retries)}")
    tables = {}
    for key in ("dataset", "relight"):
        tables[key] = data.get(key, [])
        if not isinstance(tables[key], list):
            raise PlanError(
                f"{source}: {key}: expected [[{key}]] tables (a list), got {_kind(tables[key])}"
            )

    jobs: list[DatasetJob] = []
    for i, entry in enumerate(tables["dataset"]):
        jobs.extend(_dataset_jobs(entry, f"{source}: dataset[{i}]", base_dir))
    relights: list[RelightJob] = []
    frames = {job.name: job.recipe.num_frames for job in jobs}
    for i, entry in enumerate(tables["relight"]):
        relights.extend(_relight_jobs(entry, f"{source}: relight[{i}]", frames, base_dir))
    for kind, outputs in (("data sets", jobs), ("relit sequences", relights)):
        seen: dict[str, str] = {}
        for job in outputs:
            if job.name in seen:
                raise PlanError(
                    f"{source}: two {kind} are named {job.name!r} ({seen[job.name]} and "
                    f"{job.where}); give the tables different names or remove the repeat"
                )
            seen[job.name] = job.where
    if not jobs and not relights:
        raise PlanError(f"{source}: nothing to do (add [[dataset]] or [[relight]] tables)")
    if relights and _relight_frame() is None:
        raise PlanError(
            f"{relights[0].where}: relighting jobs need tools.pipeline.relight_frame, which "
            "this hullsplat does not have; remove the [[relight]] tables to generate only"
        )

    from hullsplat.datasets_synth.generate import setup

    for job in jobs:  # cameras that miss the object, a missing probe file: before any work
        try:
            setup(job.recipe)
        except ValueError as e:
            raise PlanError(f"{job.where}: {str(e).splitlines()[0]}") from None
    return Plan(source, tuple(jobs), tuple(relights), retries)


def load_plan(path) -> Plan:
    """Read and validate a plan file (TOML). Raises :class:`PlanError` naming the file."""
    path = Path(path)
    if not path.is_file():
        from hullsplat.fsio import why_not_a_file

        raise PlanError(f"{path}: {why_not_a_file(path, 'plan file')}")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise PlanError(f"{path}: not a valid TOML document ({e})") from None
    return plan_from_dict(data, str(path), path.parent)


def _relight_frame():
    """``tools.pipeline.relight_frame`` if this hullsplat has it, else None."""
    import importlib

    try:
        module = importlib.import_module("hullsplat.tools.pipeline")
    except ModuleNotFoundError as e:
        if e.name == "hullsplat.tools.pipeline":
            return None
        raise
    return getattr(module, "relight_frame", None)


# ================================================================ worker side
def relit_frame_path(frame: int) -> str:
    """``frames/F.exr`` of a relit sequence: (H, W, 3) float32 linear RGB."""
    return f"frames/{frame:06d}.exr"


def relit_preview_path(frame: int) -> str:
    """``frames/F.png``: the 8-bit sRGB preview (linear values clipped to [0, 1])."""
    return f"frames/{frame:06d}.png"


def _write_record(path: str, fingerprint: str, frame: int, files: dict) -> None:
    from hullsplat.hull.dataset import atomic_write_bytes, dumps_json

    body = {
        "schema": RECORD_SCHEMA,
        "fingerprint": fingerprint,
        "frame": frame,
        "files": dict(sorted(files.items())),
    }
    atomic_write_bytes(path, dumps_json(body).encode())


def _generate_task(recipe, frame: int, root: str, record: str, fingerprint: str) -> dict:
    """One (data set, frame) task: write the frame's files, then its record (both atomic)."""
    from hullsplat.datasets_synth.generate import generate_frame

    t0 = time.perf_counter()
    files = generate_frame(recipe, frame, root)
    _write_record(record, fingerprint, frame, files)
    return {"files": files, "seconds": time.perf_counter() - t0, "pid": os.getpid()}


def _relight_task(
    dataset_root: str,
    probe_root: str | None,
    mode: str,
    frame: int,
    root: str,
    record: str,
    fingerprint: str,
) -> dict:
    """One (relit sequence, frame) task: the relit EXR and its preview, then the record."""
    from hullsplat.datasets_synth.generate import FolderSink
    from hullsplat.hull.dataset import encode_png, linear_to_srgb8
    from hullsplat.lighting.hdr_io import write_exr
    from hullsplat.tools.pipeline import relight_frame

    t0 = time.perf_counter()
    image = relight_frame(dataset_root, frame, probe_root=probe_root, mode=mode)
    sink = FolderSink(root)
    sink.write_file(relit_frame_path(frame), lambda p: write_exr(p, image))
    sink.write_bytes(relit_preview_path(frame), encode_png(linear_to_srgb8(image)))
    _write_record(record, fingerprint, frame, sink.files)
    return {"files": sink.files, "seconds": time.perf_counter() - t0, "pid": os.getpid()}


def _worker_check(token: str) -> dict:
    """Run on every worker of an external cluster: can it run hullsplat and see ROOT?"""
    import importlib

    importlib.import_module("hullsplat.datasets_synth.generate")
    return {"sees_root": Path(token).is_file(), "python": sys.executable}


# ================================================================ client side
@dataclass(frozen=True)
class TaskFailure:
    """A task that failed after its retries (or an output that could not be finished).

    Attributes
    ----------
    output : str
        ``datasets/NAME`` or ``relit/NAME`` (relative to the output root).
    frame : int or None
        None: the output as a whole (its inputs or its manifest).
    error : str
        ``ExceptionType: first line of the message``.
    """

    output: str
    frame: int | None
    error: str

    def line(self) -> str:
        where = self.output if self.frame is None else f"{self.output} frame {self.frame}"
        return f"{where}: {self.error}"


@dataclass(frozen=True)
class RunResult:
    """What :func:`run_plan` did.

    Attributes
    ----------
    total : int
        Tasks in the plan (one per frame of every output).
    computed, skipped : int
        Tasks run now; tasks whose outputs were already there with the right sha256.
    failed : tuple[TaskFailure, ...]
    not_run : int
        Tasks left for a later run (``max_tasks``).
    blocked : int
        Relighting tasks that could not start: their data set is incomplete.
    complete, incomplete : tuple[str, ...]
        Outputs (``datasets/NAME``, ``relit/NAME``) with and without a finished manifest.
    seconds : float
        Wall time of the whole run.
    cluster_seconds : float
        Of which starting or connecting to the cluster (0 when none was needed).
    workers_used : int
        Distinct worker processes that returned a computed frame.
    """

    total: int
    computed: int
    skipped: int
    failed: tuple[TaskFailure, ...]
    not_run: int
    blocked: int
    complete: tuple[str, ...]
    incomplete: tuple[str, ...]
    seconds: float
    cluster_seconds: float
    workers_used: int

    @property
    def exit_status(self) -> int:
        """0 when every output is complete, else 1."""
        return 0 if not self.incomplete else 1

    def summary(self) -> str:
        text = (
            f"{self.total} tasks: {self.computed} computed, {self.skipped} skipped, "
            f"{len(self.failed)} failed"
        )
        if self.not_run:
            text += f", {self.not_run} not run"
        if self.blocked:
            text += f", {self.blocked} blocked"
        text += f"; {len(self.complete)} complete"
        if self.incomplete:
            text += f", {len(self.incomplete)} incomplete ({', '.join(self.incomplete)})"
        return text + f" ({self.seconds:.1f} s)"


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("hullsplat")
    except metadata.PackageNotFoundError:
        return "unknown"


def _sha256_json(doc) -> str:
    from hullsplat.hull.dataset import dumps_json

    return hashlib.sha256(dumps_json(doc).encode()).hexdigest()


def _record_files(path: Path, fingerprint: str, frame: int, root: Path) -> dict | None:
    """The files of a finished frame if its record matches and they hash right, else None."""
    from hullsplat.hull.dataset import sha256_file

    try:
        body = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not (
        isinstance(body, dict)
        and body.get("schema") == RECORD_SCHEMA
        and body.get("fingerprint") == fingerprint
        and body.get("frame") == frame
        and isinstance(body.get("files"), dict)
        and body["files"]
    ):
        return None
    for rel, digest in body["files"].items():
        p = root / rel
        try:
            if not p.is_file() or sha256_file(p) != digest:
                return None
        except OSError:
            return None
    return dict(body["files"])


def _prune_tmp(folder: Path) -> None:
    """Remove temporary files of interrupted atomic writes (``.NAME.*.tmp.EXT``)."""
    if folder.is_dir():
        for path in folder.glob(".*.tmp*"):
            if path.is_file():
                path.unlink(missing_ok=True)


class _Output:
    """One output folder (a data set or a relit sequence) and its per-frame tasks.

    Life: ``prepare`` (its inputs are finished: fingerprint and manifest body), ``scan``
    (read-only: finished frames), ``open`` (the old manifest goes), ``add`` per computed
    frame, ``finalize`` (manifest last) or ``write_incomplete``.
    """

    kind = ""

    def __init__(self, name: str, out: Path, num_frames: int, version: str):
        self.name = name
        self.label = f"{self.kind}/{name}"
        self.root = out / self.kind / name
        self.records = out / STATE_DIR / self.kind / name
        self.num_frames = num_frames
        self.version = version
        self.fingerprint: str | None = None
        self.body: dict | None = None
        self.scanned = False
        self.done: dict[int, dict] = {}
        self.failures: dict[int, str] = {}
        self.not_run: set[int] = set()
        self.error: str | None = None  # the output as a whole could not be prepared/finished
        self.complete = False
        self.writer = None

    # ---- per kind
    def inputs_ready(self) -> bool:
        return True

    def waiting_for(self) -> list[str]:
        return []

    def prepare(self) -> None:
        raise NotImplementedError

    def task(self, frame: int) -> tuple:
        """(function, *arguments) of the frame's task."""
        raise NotImplementedError

    def extra_files(self) -> None:
        """Files written by the client at the end, before the manifest."""

    # ---- common
    def record_path(self, frame: int) -> Path:
        return self.records / f"{frame:06d}.json"

    def scan(self, pool) -> None:
        """Read-only: is the output finished, and which frames are (they are skipped)?"""
        from hullsplat.hull.dataset import MANIFEST, DatasetError, read_manifest, verify_dataset

        self.scanned = True
        if (self.root / MANIFEST).is_file():
            try:
                m = read_manifest(self.root)
                same = {k: v for k, v in m.items() if k not in ("schema", "files")} == self.body
                if same and verify_dataset(self.root).ok:
                    self.complete = True
                    return
            except DatasetError:
                pass
        frames = range(self.num_frames)
        found = pool.map(
            lambda f: _record_files(self.record_path(f), self.fingerprint, f, self.root), frames
        )
        for f, files in zip(frames, found, strict=True):
            if files is not None:
                self.done[f] = files

    @property
    def pending(self) -> list[int]:
        if self.complete:
            return []
        return [f for f in range(self.num_frames) if f not in self.done]

    def open(self) -> None:
        """Start writing: the old manifest (if any) goes, so the folder stops claiming to be done."""
        from hullsplat.hull.dataset import DatasetWriter

        self.writer = DatasetWriter(self.root, overwrite=True)
        for files in self.done.values():
            self.writer.files.update(files)

    def add(self, frame: int, files: dict) -> None:
        self.done[frame] = files
        self.writer.files.update(files)

    def finalize(self) -> None:
        """Every frame done: the client's files, then ``dataset.json`` last (tmp files pruned)."""
        lost = sorted(rel for rel in self.writer.files if not (self.root / rel).is_file())
        if lost:  # a worker wrote somewhere the client cannot see
            raise ValueError(
                f"{self.root}: {len(lost)} files the workers reported are not there "
                f"(first: {lost[0]}); do the workers share this file system?"
            )
        self.extra_files()
        (self.root / INCOMPLETE).unlink(missing_ok=True)
        self.writer.finalize(self.body)
        _prune_tmp(self.records)
        self.complete = True

    def write_incomplete(self) -> None:
        """``incomplete.json``: which frames are missing and why (no manifest is written)."""
        from hullsplat.hull.dataset import atomic_write_bytes, dumps_json

        missing = [f for f in range(self.num_frames) if f not in self.done]
        body = {
            "schema": INCOMPLETE_SCHEMA,
            "name": self.name,
            "num_frames": self.num_frames,
            "frames_done": len(self.done),
            "missing_frames": missing,
            "failed": {str(f): self.failures[f] for f in missing if f in self.failures},
            "not_run": [f for f in missing if f in self.not_run],
            "waiting_for": self.waiting_for(),
            "error": self.error,
            "note": "no dataset.json: this output is not complete; rerun the same "
            "`hullsplat regenerate` to finish it (finished frames are kept)",
        }
        atomic_write_bytes(self.root / INCOMPLETE, dumps_json(body).encode())


class _DatasetOutput(_Output):
    kind = DATASETS_DIR

    def __init__(self, job: DatasetJob, out: Path, version: str):
        super().__init__(job.name, out, job.recipe.num_frames, version)
        self.recipe = job.recipe
        self.cameras = None

    def prepare(self) -> None:
        from hullsplat.datasets_synth.generate import manifest, setup
        from hullsplat.hull.dataset import dumps_json

        s = setup(self.recipe)
        self.cameras = s.cameras
        # The manifest body as it will be on disk (JSON round trip: tuples become lists).
        self.body = json.loads(dumps_json(manifest(self.recipe, s)))
        self.fingerprint = _sha256_json(
            {"recipe": self.recipe.to_dict(), "hullsplat_version": self.version}
        )

    def task(self, frame: int) -> tuple:
        return (
            _generate_task,
            self.recipe,
            frame,
            str(self.root),
            str(self.record_path(frame)),
            self.fingerprint,
        )

    def extra_files(self) -> None:
        from hullsplat.datasets_synth.generate import image_path, mask_path
        from hullsplat.hull.transforms import transforms_dict

        self.writer.write_json(
            "transforms.json",
            transforms_dict(self.cameras, self.num_frames, image_path, mask_path),
        )


class _RelitOutput(_Output):
    kind = RELIT_DIR

    def __init__(self, job: RelightJob, out: Path, version: str, plan_sets: dict):
        super().__init__(job.name, out, job.num_frames, version)
        self.job = job
        # Each input: the plan's data-set output, or None for a folder outside the plan.
        self.inputs = {
            "dataset": plan_sets.get(job.dataset),
            "probe": plan_sets.get(job.probe) if job.probe else None,
        }
        self.dataset_root = (
            self.inputs["dataset"].root if self.inputs["dataset"] else Path(job.dataset)
        )
        self.probe_root = None
        if job.probe:
            self.probe_root = self.inputs["probe"].root if self.inputs["probe"] else Path(job.probe)

    def inputs_ready(self) -> bool:
        return all(o is None or o.complete for o in self.inputs.values())

    def waiting_for(self) -> list[str]:
        return [o.label for o in self.inputs.values() if o is not None and not o.complete]

    def prepare(self) -> None:
        from hullsplat.hull.dataset import MANIFEST, read_manifest, sha256_file

        source = read_manifest(self.dataset_root)
        sources = {"dataset": sha256_file(self.dataset_root / MANIFEST)}
        if self.probe_root is not None:
            read_manifest(self.probe_root)
            sources["probe"] = sha256_file(self.probe_root / MANIFEST)
        self.body = {
            "kind": "relit",
            "name": self.name,
            "dataset": self.job.dataset,
            "probe": self.job.probe,
            "mode": self.job.mode,
            "num_frames": self.num_frames,
            "virtual_camera": source.get("virtual_camera"),
            "source_manifest_sha256": sources,
            "frames": {
                "exr": "frames/F.exr: float32 linear RGB of the virtual view",
                "png": "frames/F.png: 8-bit sRGB preview (linear values clipped to [0, 1])",
            },
            "hullsplat_version": self.version,
        }
        self.fingerprint = _sha256_json(self.body)

    def task(self, frame: int) -> tuple:
        return (
            _relight_task,
            str(self.dataset_root),
            None if self.probe_root is None else str(self.probe_root),
            self.job.mode,
            frame,
            str(self.root),
            str(self.record_path(frame)),
            self.fingerprint,
        )


def _prepare_root(out) -> Path:
    root = Path(out).absolute()
    try:
        if root.exists() and not root.is_dir():
            raise ValueError(f"--out {root}: exists and is not a folder")
        root.mkdir(parents=True, exist_ok=True)
        probe = root / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ValueError(f"--out {root}: cannot write there ({e.strerror or e})") from None
    return root


@contextmanager
def _root_lock(root: Path):
    """Hold an exclusive lock on ``root`` for the run (released by the system if killed)."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    path = root / STATE_DIR / "lock"
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            raise ValueError(
                f"--out {root}: another `hullsplat regenerate` is writing there ({holder}); "
                "wait for it to finish"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()}\n")
        f.flush()
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _dashboard(client) -> str | None:
    try:
        link = client.dashboard_link
    except (KeyError, AttributeError):
        return None
    return link or None


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return text[0] if text else ""


def local_cluster(n_workers: int, render_threads: int | None = None):
    """The embedded cluster: ``n_workers`` single-threaded worker processes on this machine.

    Parameters
    ----------
    n_workers : int
    render_threads : int, optional
        Threads of each worker's software renderer (Mesa llvmpipe, ``LP_NUM_THREADS``).
        Default: the worker's share of the cores (cores // n_workers), unless the user set
        ``LP_NUM_THREADS``; left to itself every process starts one render thread per
        core, and two workers on two cores fight over them. Numba's threads are shared
        out the same way, unless the user set ``NUMBA_NUM_THREADS``.

    A task survives ``ALLOWED_FAILURES`` deaths of its worker.

    Returns
    -------
    distributed.LocalCluster
        Started; the caller closes it.
    """
    import logging

    import dask
    from distributed import LocalCluster

    from .threads import worker_environment

    # numba's threads too: each worker's share of the cores (or the user's count), and the
    # layer that suits that count (tools.threads)
    share = max(1, _cpu_count() // n_workers)
    user = os.environ.get("NUMBA_NUM_THREADS", "").strip()
    env = worker_environment(int(user) if user.isdigit() and int(user) >= 1 else share)
    if render_threads is not None:
        env["LP_NUM_THREADS"] = str(render_threads)
    elif "LP_NUM_THREADS" not in os.environ:
        env["LP_NUM_THREADS"] = str(max(1, _cpu_count() // n_workers))
    with dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES}):
        return LocalCluster(
            n_workers=n_workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=logging.CRITICAL,  # task errors are reported by the run itself
            env=env,
        )


@contextmanager
def _dask_client(*, workers, scheduler, n_tasks: int, root: Path, say: Callable[[str], None]):
    """Yield a dask.distributed Client: an external cluster's or an embedded one's."""
    from distributed import Client

    if scheduler is not None:
        try:
            c = Client(scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError) as e:
            raise ValueError(
                f"--scheduler {scheduler}: no Dask scheduler answered within "
                f"{CONNECT_TIMEOUT_S:g} s ({_first_line(e) or type(e).__name__})"
            ) from None
        try:
            _check_workers(c, scheduler, root)
            link = _dashboard(c)
            if link:
                say(f"dask dashboard: {link}")
            yield c
        finally:
            c.close()
        return

    cluster = local_cluster(max(1, min(workers or _cpu_count(), n_tasks)))
    try:
        c = Client(cluster, set_as_default=False)
        try:
            import importlib.util

            link = _dashboard(c)
            if link:
                missing = importlib.util.find_spec("bokeh") is None
                say(f"dask dashboard: {link}" + (" (its pages need bokeh)" if missing else ""))
            yield c
        finally:
            c.close()
    finally:
        cluster.close()


def _check_workers(c, scheduler: str, root: Path) -> None:
    """External cluster: at least one worker, every worker runs hullsplat and sees ``root``."""
    try:
        c.wait_for_workers(1, timeout=WORKER_WAIT_S)
    except TimeoutError:
        raise ValueError(
            f"--scheduler {scheduler}: the scheduler has no workers (waited {WORKER_WAIT_S:g} s); "
            f"start some with `dask worker {scheduler}`"
        ) from None
    token = root / STATE_DIR / f"worker-check-{uuid.uuid4().hex}"
    token.parent.mkdir(parents=True, exist_ok=True)
    token.write_bytes(b"")
    try:
        answers = c.run(_worker_check, str(token))
    except Exception as e:  # whatever the worker raised while importing or running the check
        raise ValueError(
            f"--scheduler {scheduler}: a worker cannot run hullsplat ({type(e).__name__}: "
            f"{_first_line(e)}); start the workers in this Python environment"
        ) from None
    finally:
        token.unlink(missing_ok=True)
    for address, answer in sorted(answers.items()):
        if not answer["sees_root"]:
            raise ValueError(
                f"--scheduler {scheduler}: worker {address} cannot see {root} "
                "(the workers must share this file system and path)"
            )


def _describe(e: BaseException) -> str:
    line = _first_line(e)
    return f"{type(e).__name__}: {line}" if line else type(e).__name__


class _Runner:
    """One run of a plan: outputs, the cluster (started only when there is work), the bar."""

    def __init__(
        self, plan: Plan, root: Path, *, workers, scheduler, client, progress, max_tasks, echo
    ):
        from concurrent.futures import ThreadPoolExecutor

        version = _version()
        self.plan = plan
        self.root = root
        self.options = {"workers": workers, "scheduler": scheduler}
        self.client = client
        self.progress = progress
        self.budget = max_tasks
        self.echo = echo
        self.sets = {job.name: _DatasetOutput(job, root, version) for job in plan.datasets}
        self.relit = [_RelitOutput(job, root, version, self.sets) for job in plan.relights]
        self.outputs: list[_Output] = [*self.sets.values(), *self.relit]
        self.total = plan.num_tasks
        self.computed = 0
        self.skipped = 0
        self.pids: set[int] = set()
        self.failures: list[TaskFailure] = []
        self.in_flight: dict[str, int] = {}
        self.owner: dict = {}
        self.completed = None  # distributed.as_completed, made with the first task
        self.stack = ExitStack()
        self.pool = self.stack.enter_context(ThreadPoolExecutor(max_workers=4))
        self.bar = None
        self.started = False  # outputs on disk may have changed from here on
        self.cluster_seconds = 0.0
        self.run_id = uuid.uuid4().hex[:8]

    # ------------------------------------------------------------ messages
    def say(self, msg: str) -> None:
        if self.bar is not None and not self.bar.disable:
            self.bar.write(msg, file=sys.stderr)
        else:
            self.echo(msg)

    def fail(self, o: _Output, frame: int | None, error: str) -> None:
        failure = TaskFailure(o.label, frame, error)
        self.failures.append(failure)
        self.say(f"regenerate: failed: {failure.line()}")

    def count_skipped(self, n: int) -> None:
        self.skipped += n
        if self.bar is not None and not self.bar.disable and n:
            self.bar.initial += n  # the rate counts computed frames only
            self.bar.update(n)

    def remaining(self) -> int:
        """Tasks still to run, as far as is known (unscanned outputs: all their frames)."""
        return sum(len(o.pending) if o.scanned else o.num_frames for o in self.outputs)

    # ------------------------------------------------------------ cluster
    def connect(self):
        if self.client is None:
            t0 = time.perf_counter()
            self.client = self.stack.enter_context(
                _dask_client(
                    **self.options,
                    n_tasks=max(1, self.remaining()),
                    root=self.root,
                    say=self.say if self.progress else (lambda msg: None),
                )
            )
            self.cluster_seconds = time.perf_counter() - t0
        return self.client

    def submit(self, o: _Output, frame: int) -> None:
        from distributed import as_completed

        fn, *args = o.task(frame)
        fut = self.connect().submit(
            fn,
            *args,
            key=f"regenerate-{o.kind}-{o.name}-{frame:06d}-{self.run_id}",
            retries=self.plan.retries,
            pure=False,
        )
        self.owner[fut] = (o, frame)
        self.in_flight[o.label] = self.in_flight.get(o.label, 0) + 1
        if self.completed is None:
            self.completed = as_completed([fut], loop=self.client.loop)
        else:
            self.completed.add(fut)

    # ------------------------------------------------------------ outputs
    def examine(self, o: _Output) -> bool:
        """Prepare and scan (read-only); False when its inputs cannot be read."""
        try:
            o.prepare()
        except ValueError as e:  # a source manifest that is gone or broken
            o.scanned = True
            o.error = _first_line(e)
            self.fail(o, None, o.error)
            return False
        o.scan(self.pool)
        return True

    def start(self, o: _Output) -> None:
        """A scanned output: count what is done, open it, submit its frames (within budget)."""
        self.count_skipped(o.num_frames if o.complete else len(o.done))
        if o.complete:
            self.unblock()
            return
        o.open()
        pending = o.pending
        n = len(pending) if self.budget is None else min(self.budget, len(pending))
        if self.budget is not None:
            self.budget -= n
        o.not_run = set(pending[n:])
        if pending:
            o.write_incomplete()
        for f in pending[:n]:
            self.submit(o, f)
        if not n:
            self.settle(o)

    def settle(self, o: _Output) -> None:
        """Nothing of ``o`` is in flight any more: finish it if every frame is done."""
        if o.complete or o.pending:
            return
        try:
            o.finalize()
        except ValueError as e:
            o.error = _first_line(e)
            self.fail(o, None, o.error)
            return
        self.unblock()

    def unblock(self) -> None:
        """Start the relit sequences whose data sets are now finished."""
        for r in self.relit:
            if not r.scanned and r.inputs_ready() and self.examine(r):
                self.start(r)

    def drain(self) -> None:
        for fut in self.completed or ():
            o, f = self.owner.pop(fut)
            try:
                result = fut.result()
            except Exception as e:  # the task's own error, or KilledWorker past its retries
                o.failures[f] = _describe(e)
                self.fail(o, f, o.failures[f])
            else:
                o.add(f, result["files"])
                self.pids.add(result["pid"])
                self.computed += 1
            fut.release()
            self.bar.update(1)
            self.in_flight[o.label] -= 1
            if self.in_flight[o.label] == 0:
                self.settle(o)

    # ------------------------------------------------------------ the run
    def run(self) -> tuple[int, int]:
        """Returns (not run, blocked) task counts."""
        from tqdm import tqdm

        try:
            self.stack.enter_context(_root_lock(self.root))
            ready = [o for o in self.sets.values() if self.examine(o)]
            # Relit sequences whose data sets are finished already, or outside the plan.
            ready += [r for r in self.relit if r.inputs_ready() and self.examine(r)]
            if any(o.pending for o in ready) and self.budget != 0:
                self.connect()  # before anything on disk changes: a bad cluster costs nothing
            self.bar = tqdm(
                total=self.total,
                desc="regenerate",
                unit="frame",
                disable=not self.progress,
                dynamic_ncols=True,
                smoothing=0,
                file=sys.stderr,
            )
            self.started = True
            for o in ready:
                self.start(o)
            self.unblock()
            self.drain()
            self.bar.close()  # before the cluster shuts down (its rate is the tasks' own)
        finally:
            if self.bar is not None:
                self.bar.close()
            for o in self.outputs if self.started else ():  # what is missing, where
                if not o.complete and (o.writer is not None or not o.scanned or o.error):
                    try:
                        o.write_incomplete()
                    except OSError as e:
                        self.say(f"regenerate: {o.root / INCOMPLETE}: cannot write ({e})")
            self.stack.close()
        not_run = sum(len(o.not_run) for o in self.outputs if not o.complete)
        blocked = sum(o.num_frames - len(o.done) for o in self.outputs if not o.scanned or o.error)
        return not_run, blocked


def run_plan(
    plan: Plan,
    out,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    client=None,
    progress: bool = True,
    max_tasks: int | None = None,
    echo: Callable[[str], None] | None = None,
) -> RunResult:
    """Make every output of ``plan`` under ``out`` on Dask, skipping finished work.

    The embedded cluster spawns worker processes: a script that calls this without
    ``client`` or ``scheduler`` needs an ``if __name__ == "__main__":`` guard.

    Parameters
    ----------
    plan : Plan
    out : path
        The output root (created): ``out/datasets/NAME`` and ``out/relit/NAME``.
    workers : int, optional
        Worker processes of the embedded cluster. Default: one per core (never more than
        there are tasks).
    scheduler : str, optional
        ``tcp://HOST:PORT`` of an existing Dask scheduler, instead of an embedded cluster.
    client : distributed.Client, optional
        A client to use as is (the caller starts and closes its cluster).
    progress : bool
        One progress bar over all tasks (stderr), and the dashboard address.
    max_tasks : int, optional
        Run at most this many tasks, leaving the rest for a later run.
    echo : callable, optional
        Where messages (failures) go when there is no bar. Default: stderr.

    Returns
    -------
    RunResult
        Counts of computed, skipped, failed, not-run and blocked tasks; ``exit_status`` is 1
        when an output is left incomplete.

    Raises
    ------
    ValueError
        Before anything is written: ``workers`` and ``scheduler`` both given, a bad count, a
        malformed or unreachable scheduler (within ``CONNECT_TIMEOUT_S``), a cluster without
        workers or whose workers cannot run hullsplat or see ``out``, an output root that
        cannot be written.
    """
    t_start = time.perf_counter()
    if sum(x is not None for x in (workers, scheduler, client)) > 1:
        raise ValueError("--workers and --scheduler: give one or the other, not both")
    bad_count = isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
    if workers is not None and bad_count:
        raise ValueError(f"--workers: expected a whole number >= 1, got {workers!r}")
    if scheduler is not None and not _ADDRESS.fullmatch(str(scheduler)):
        raise ValueError(f"--scheduler: expected tcp://HOST:PORT, got {scheduler!r}")
    if max_tasks is not None and (not isinstance(max_tasks, int) or max_tasks < 0):
        raise ValueError(f"max_tasks: expected an integer >= 0, got {max_tasks!r}")

    def to_stderr(msg: str) -> None:
        print(msg, file=sys.stderr)

    runner = _Runner(
        plan,
        _prepare_root(out),
        workers=workers,
        scheduler=scheduler,
        client=client,
        progress=progress,
        max_tasks=max_tasks,
        echo=echo or to_stderr,
    )
    not_run, blocked = runner.run()
    return RunResult(
        total=runner.total,
        computed=runner.computed,
        skipped=runner.skipped,
        failed=tuple(runner.failures),
        not_run=not_run,
        blocked=blocked,
        complete=tuple(o.label for o in runner.outputs if o.complete),
        incomplete=tuple(o.label for o in runner.outputs if not o.complete),
        seconds=time.perf_counter() - t_start,
        cluster_seconds=runner.cluster_seconds,
        workers_used=len(runner.pids),
    )


# ================================================================ command line
def _cmd_regenerate(args) -> int:
    plan = load_plan(args.plan)
    result = run_plan(
        plan,
        args.out,
        workers=args.workers,
        scheduler=args.scheduler,
        progress=not args.quiet,
    )
    print(result.summary())
    if result.incomplete:
        print(
            f"incomplete outputs have {INCOMPLETE} (what is missing) and no dataset.json; "
            "rerun to finish them",
            file=sys.stderr,
        )
    return result.exit_status


def add_parser(subparsers) -> None:
    """Register ``hullsplat regenerate`` on an ``argparse`` subparsers object."""
    p = subparsers.add_parser(
        "regenerate",
        help="generate (and relight) many data sets from a plan on Dask (resumable)",
        description="Make the outputs of a plan (TOML), one Dask task per output frame; "
        "finished frames are skipped, so a rerun finishes an interrupted run.",
    )
    p.add_argument("plan", help="plan file (.toml): [[dataset]] and [[relight]] tables")
    p.add_argument("--out", required=True, metavar="ROOT", help="output root (created)")
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--workers", type=int, metavar="N", help="embedded cluster size (default: one per core)"
    )
    where.add_argument(
        "--scheduler", metavar="tcp://HOST:PORT", help="use an existing Dask scheduler"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_regenerate)
