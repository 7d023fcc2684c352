"""What a run has finished, recorded as it goes, so that a killed run can be continued.

A run's staging folder (:class:`tools.outputs.RunOutput`) holds, besides the outputs
being written, a folder ``.resume/``::

    .resume/video/000000.mp4     the video's closed segments (tools.video.SegmentedVideo)
    .resume/segment-000000.json  written once its segment is closed: the frames' timings
                                 entries, the segment's and the frames' EXR files' sha256

A segment is the unit of resumption: ``hullsplat run --resume`` takes the segments whose
record, video and EXR files all check, in order from the first, and relights the frames
after them, the lights sampled again from frame 0 on (the ball tracker and the temporal
sampler carry state from frame to frame) without relighting the frames already done. The
frames, the segments and so the joined video are the same bytes as an uninterrupted
run's. ``.resume/`` is removed before the outputs are committed.

Which unfinished run may be continued is decided by its *key* (:func:`run_key`): the data
set's manifest, the frames, the settings, the light, the view, the version and a hash of
the code; another key's staging folder is not taken.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path

PROGRESS = ".resume"
#: hullsplat's sub-packages (the repository's folders, installed under ``hullsplat.``)
SUBPACKAGES = ("hull", "splat", "lighting", "datasets_synth", "tools")
RECORD_SCHEMA = "hullsplat.run.segment/1"


def key_digest(key: dict) -> str:
    """The sha256 of ``key`` written as canonical JSON."""
    text = json.dumps(key, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def run_key(**fields) -> dict:
    """A run's key: the JSON-able ``fields`` (sorted), hullsplat's version and a hash of
    its code (:func:`code_stamp`), so that a run is never continued by other code; see the
    module's docstring."""
    import hullsplat

    return {
        "hullsplat": getattr(hullsplat, "__version__", "unknown"),
        "code": code_stamp(),
        **dict(sorted(fields.items())),
    }


def code_stamp() -> str:
    """sha256 (32 hex digits) of every Python file of hullsplat's packages, by path.

    Every file, not only those ``tools.relight`` imports (:func:`hullsplat.jit.source_stamp`
    follows the imports, parsing each module: 0.6 s a run against 4 ms here); a change
    anywhere only costs the resumption.
    """
    import importlib

    digest = hashlib.sha256()
    for name in ("hullsplat", *(f"hullsplat.{p}" for p in SUBPACKAGES)):
        for folder in importlib.import_module(name).__path__:
            root = Path(folder)
            files = root.glob("*.py") if name == "hullsplat" else root.rglob("*.py")
            for path in sorted(files):
                digest.update(f"{name}/{path.relative_to(root).as_posix()}".encode() + b"\0")
                digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()[:32]


def key_difference(a: dict, b: dict) -> str:
    """Words naming the first field where the keys ``a`` and ``b`` differ."""
    for name in sorted(set(a) | set(b)):
        if json.dumps(a.get(name), sort_keys=True, default=str) != json.dumps(
            b.get(name), sort_keys=True, default=str
        ):
            return f"its {name} differs"
    return "its key differs"


@dataclass
class RunProgress:
    """The finished segments of a run in the staging folder ``root``.

    Attributes
    ----------
    root : Path
        The staging folder.
    segment : int
        Frames per segment.
    done : int
        Frames finished and checked (a multiple of ``segment``, or the run's total): the
        run continues from this frame.
    entries : list of dict
        The ``timings.json`` entries of frames ``0 .. done - 1``.
    notes : list of str
        What checking the records found (a record or file that did not check).
    """

    root: Path
    segment: int
    done: int = 0
    entries: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    _pending: list = field(default_factory=list)  # (entry, {rel: sha256}) of the open segment

    @property
    def folder(self) -> Path:
        return self.root / PROGRESS

    @property
    def video_folder(self) -> Path:
        return self.folder / "video"

    def _record_path(self, number: int) -> Path:
        return self.folder / f"segment-{number:06d}.json"

    @classmethod
    def start(cls, root: Path, segment: int) -> RunProgress:
        """A run starting from frame 0: ``.resume/`` made empty in ``root``."""
        progress = cls(Path(root), int(segment))
        shutil.rmtree(progress.folder, ignore_errors=True)
        progress.video_folder.mkdir(parents=True)
        return progress

    @classmethod
    def load(cls, root: Path, segment: int, total: int) -> RunProgress:
        """The finished segments of a killed run's staging folder ``root``: each record,
        its video segment and its frames' EXR files checked by sha256, in order, up to the
        first that does not check (it and those after it are removed; their frames are
        done again)."""
        from hullsplat.hull.dataset import sha256_file

        progress = cls(Path(root), int(segment))
        progress.video_folder.mkdir(parents=True, exist_ok=True)
        number = 0
        while progress.done < total:
            path = progress._record_path(number)
            problem = None
            try:
                body = json.loads(path.read_text())
            except FileNotFoundError:
                break
            except (OSError, ValueError) as e:
                body, problem = None, f"{path.name} cannot be read ({e})"
            first = number * progress.segment
            if problem is None:
                count = min(progress.segment, total - first)
                if (
                    not isinstance(body, dict)
                    or body.get("schema") != RECORD_SCHEMA
                    or body.get("first") != first
                    or len(body.get("entries", ())) != count
                ):
                    problem = f"{path.name} is not the record of frames {first}-{first + count - 1}"
            if problem is None:
                files = {f"{PROGRESS}/video/{number:06d}.mp4": body.get("video"), **body["files"]}
                for rel, digest in files.items():
                    try:
                        same = sha256_file(progress.root / rel) == digest
                    except OSError:
                        same = False
                    if not same:
                        problem = f"{rel} is missing or differs from its record"
                        break
            if problem is not None:
                progress.notes.append(f"{problem}: frames from {first} on are relit again")
                break
            progress.entries.extend(body["entries"])
            progress.done = first + len(body["entries"])
            number += 1
        # what comes after the last good segment is done again; a write cut short goes
        keep = {progress._record_path(s).name for s in range(number)}
        keep |= {f"{s:06d}.mp4" for s in range(number)}
        for folder in (progress.folder, progress.video_folder):
            for p in folder.iterdir():
                if p.name not in keep and p.name != "video":
                    if p.is_dir() and not p.is_symlink():
                        shutil.rmtree(p)
                    else:
                        p.unlink()
        return progress

    def frame_done(self, entry: dict, files: dict[str, str]) -> None:
        """A frame of the open segment is written: its timings entry, and its files
        (relative path: sha256) in the staging folder."""
        self._pending.append((entry, files))

    def segment_closed(self, video: Path) -> None:
        """The open segment's video ``video`` is closed: its record is written (atomically),
        and its frames count as done."""
        from hullsplat.hull.dataset import atomic_write_bytes, dumps_json, sha256_file

        number = self.done // self.segment
        entries = [e for e, _ in self._pending]
        files = {rel: digest for _, f in self._pending for rel, digest in f.items()}
        body = {
            "schema": RECORD_SCHEMA,
            "first": self.done,
            "video": sha256_file(video),
            "files": files,
            "entries": entries,
        }
        atomic_write_bytes(self._record_path(number), dumps_json(body).encode())
        self.entries.extend(entries)
        self.done += len(entries)
        self._pending.clear()

    def remove(self) -> None:
        """``.resume/`` removed (before the outputs are committed)."""
        shutil.rmtree(self.folder, ignore_errors=True)


__all__ = ["PROGRESS", "RunProgress", "key_difference", "key_digest", "run_key"]
