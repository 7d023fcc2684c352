"""Where ``hullsplat run`` writes: a staging folder beside ``--out``, a lock, one commit.

A run never damages what is already in its output folder. Beside ``OUT`` it holds::

    .OUT.lock                 while it runs: its pid and start (an exclusive ``flock``)
    .OUT.run-XXXXXXXX/        the staging folder: every output is written there, with an
                              incomplete.json saying so until the commit

and at the end it writes ``run.json`` (the files it wrote, their sizes and sha256) into the
staging folder and swaps the staging folder with ``OUT`` in one atomic step
(:func:`hull.dataset.swap_into_place`). A run that fails removes its staging folder; one
that is killed (or interrupted with Ctrl-C) leaves it, marked, and the next run into
``OUT`` removes it, or with ``--resume`` continues it where its key (:mod:`tools.resume`)
is the new run's. ``OUT`` is at every moment either the previous output, whole, or the new
one, whole; a rerun with fewer frames leaves no stale frames.

Files in ``OUT`` that no run wrote (not listed in its ``run.json``) are carried into the
new output (hard links) unless the new output has a file of the same name: the command
line refuses such a folder unless ``--overwrite`` (:func:`check_run_output`).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

from .resume import PROGRESS, key_difference, key_digest

RUN_MANIFEST = "run.json"
RUN_SCHEMA = "hullsplat.run/1"
INCOMPLETE = "incomplete.json"
INCOMPLETE_SCHEMA = "hullsplat.run.incomplete/1"
STAGING_TAG = "run"


class OutputError(OSError):
    """An output could not be written, committed or locked: one line naming the file."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "output error"


def resolve_out(out: str | os.PathLike) -> Path:
    """``out`` as an absolute path (a symbolic link to a folder: the folder it names)."""
    path = Path(os.path.abspath(out))
    return path.resolve() if path.is_symlink() else path


def _inside(a: Path, b: Path) -> bool:
    """Whether ``a`` is ``b`` or lies inside it (both resolved)."""
    return a == b or b in a.parents


def check_target(out: Path, inputs: Iterable[str | os.PathLike] = (), *, holds_inputs_ok=True):
    """Refuse an output folder that a run must not replace.

    ``out`` (resolved) must not be a file system's root, the home folder or a folder
    holding it, the current folder or one holding it, a file, or an input (``inputs``:
    e.g. the data set) or a folder inside one; with ``holds_inputs_ok`` False not a folder
    holding an input either. Raises ValueError naming ``out``.
    """
    real = out.resolve()
    if real.parent == real:
        raise ValueError(f"--out: {out}: a file system's root; give a folder of its own")
    for what, where in (("the home folder", Path.home), ("the current folder", Path.cwd)):
        try:
            folder = where().resolve()
        except (OSError, RuntimeError):  # no home, or the current folder is gone
            continue
        if _inside(folder, real):
            raise ValueError(
                f"--out: {out}: is {what}"
                + ("" if folder == real else f" ({folder}) or holds it")
                + "; give a folder of its own (the run replaces the whole folder)"
            )
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out: {out}: exists and is not a folder")
    for given in inputs:
        src = Path(given).resolve()
        if _inside(real, src):
            raise ValueError(
                f"--out: {out}: is the input {src} or inside it; give a folder outside it"
            )
        if not holds_inputs_ok and _inside(src, real):
            raise ValueError(f"--out: {out}: holds the input {src}; give a folder outside it")


def own_files(out: Path) -> set[str] | None:
    """The files a run wrote in ``out`` (its ``run.json``'s, and ``run.json``), or None
    where there is no readable ``run.json``."""
    try:
        body = json.loads((out / RUN_MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(body, dict) or body.get("schema") != RUN_SCHEMA:
        return None
    files = body.get("files")
    if not isinstance(files, dict):
        return None
    return {*files, RUN_MANIFEST}


def foreign_files(out: Path) -> Iterator[str]:
    """Relative paths of the files in ``out`` that no run wrote (lazily, sorted per folder)."""
    from hullsplat.hull.dataset import is_temporary

    if not out.is_dir():
        return
    own = own_files(out) or set()
    for dirpath, dirnames, filenames in os.walk(out):
        here = Path(dirpath)
        dirnames.sort()
        for name in sorted(filenames + [d for d in dirnames if (here / d).is_symlink()]):
            rel = (here / name).relative_to(out).as_posix()
            if rel not in own and not is_temporary(name):
                yield rel


def check_run_output(out, inputs: Iterable = (), *, overwrite: bool = False) -> Path:
    """The command line's guard on ``run --out``: :func:`check_target` (an input's folder
    neither inside nor around it), and a folder holding files no run wrote only with
    ``overwrite``. Returns ``out`` resolved; raises ValueError naming it."""
    path = resolve_out(out)
    check_target(path, inputs, holds_inputs_ok=False)
    if not overwrite:
        first = next(foreign_files(path), None)
        if first is not None:
            raise ValueError(
                f"--out: {out}: holds files hullsplat run did not write (e.g. {first!r}); "
                "use --overwrite to write there anyway (its own outputs are replaced, "
                "other files kept)"
            )
    return path


# ----------------------------------------------------------------------------- the lock
def _start_ticks(pid: int) -> int | None:
    """When process ``pid`` started, in clock ticks since boot (Linux), or None."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return int(stat[stat.rindex(")") + 2 :].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def _alive(pid: int, start: int | None) -> bool:
    """Whether process ``pid`` runs and is the one that started at ``start`` (where known)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    if start is not None:
        now = _start_ticks(pid)
        return now is None or now == start
    return True


class RunLock:
    """``.OUT.lock`` beside the output folder: held by one run at a time.

    The file holds the holder's pid and start time; the lock itself is an exclusive
    ``flock`` on it, which the system lets go of when the holder ends however it ends, so
    a file left by a killed run is simply taken over. On file systems without ``flock``,
    the file is made with ``O_EXCL`` and one whose pid no longer runs is taken over.
    """

    def __init__(self, out: Path):
        self.out = out
        self.path = out.parent / f".{out.name}.lock"
        self._fd: int | None = None
        self.stale: dict | None = None  # what a lock taken over said (a killed run)

    def _read(self) -> dict:
        try:
            body = json.loads(self.path.read_text() or "{}")
        except (OSError, ValueError):
            body = {}
        return body if isinstance(body, dict) else {}

    def _refuse(self, holder: dict):
        pid = holder.get("pid", "unknown")
        started = holder.get("started", "a moment ago")
        raise OutputError(
            f"{self.out}: another hullsplat run (pid {pid}, started {started}) is writing "
            f"there; wait for it to end or stop it (lock {self.path})"
        )

    def _body(self) -> bytes:
        pid = os.getpid()
        return (
            json.dumps(
                {
                    "pid": pid,
                    "start_ticks": _start_ticks(pid),
                    "started": time.strftime("%Y-%m-%d %H:%M:%S"),
                    "out": str(self.out),
                }
            ).encode()
            + b"\n"
        )

    def acquire(self) -> RunLock:
        import fcntl

        for _ in range(20):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                raise OutputError(f"{self.path}: cannot make the lock ({e.strerror})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                self._refuse(self._read())
            except OSError:  # no flock on this file system
                if os.fstat(fd).st_size == 0:  # made just now by the open above
                    with contextlib.suppress(OSError):
                        self.path.unlink()
                os.close(fd)
                return self._acquire_excl()
            try:  # the file may have been removed (and made again) between open and flock
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            previous = self._read()
            self.stale = previous or None
            os.ftruncate(fd, 0)
            os.write(fd, self._body())
            self._fd = fd
            return self
        raise OutputError(f"{self.path}: cannot take the lock (it keeps changing)")

    def _acquire_excl(self) -> RunLock:
        for _ in range(20):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                holder = self._read()
                pid = holder.get("pid")
                if isinstance(pid, int) and _alive(pid, holder.get("start_ticks")):
                    self._refuse(holder)
                if not holder and time.time() - self.path.stat().st_mtime < 5:
                    self._refuse(holder)  # being written this moment
                self.stale = holder or None
                self.path.unlink(missing_ok=True)
                continue
            os.write(fd, self._body())
            self._fd = fd
            return self
        raise OutputError(f"{self.path}: cannot take the lock (it keeps changing)")

    def release(self) -> None:
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            self.path.unlink()
        os.close(self._fd)
        self._fd = None


# ------------------------------------------------------------------------- the output
class RunOutput:
    """A run's output folder, written into a staging folder and committed at the end.

    Use as a context manager: entering checks ``out`` (:func:`check_target`), takes the
    lock (:class:`RunLock`), removes what killed runs left beside ``out`` and makes the
    staging folder :attr:`root`; :meth:`commit` puts the finished set in place; leaving
    without a commit removes the staging folder (and any folder made for ``out``'s
    parent), and lets go of the lock.

    Parameters
    ----------
    out : path
        The output folder.
    inputs : iterable of path
        Folders the run reads (the data set): ``out`` may not be one or lie inside one.
    key : dict, optional
        What the run makes (:func:`tools.resume.run_key`), written into ``incomplete.json``:
        a run with a key can be continued after a kill, and one interrupted with Ctrl-C
        keeps its staging folder for that.
    resume : bool
        Take over the newest staging folder a killed run of the same ``key`` left beside
        ``out`` (:attr:`adopted`), instead of removing it; :attr:`notes` says why none was.
    """

    def __init__(self, out, inputs: Iterable = (), *, key: dict | None = None, resume=False):
        self.given = Path(out)
        self.out = resolve_out(out)
        self.inputs = [Path(p) for p in inputs]
        self.key = key
        self.resume = bool(resume)
        self.root: Path | None = None
        self.committed = False
        self.existed = False
        self.adopted = False  # whether root is a killed run's staging folder, taken over
        self._lock: RunLock | None = None
        self._created: Path | None = None
        self.removed: list[Path] = []  # leftovers of killed runs removed on the way in
        self.notes: list[str] = []  # what was found beside out: a run taken over or not

    # -- entering and leaving
    def __enter__(self) -> RunOutput:
        from hullsplat.hull.dataset import (
            DatasetError,
            atomic_write_bytes,
            dumps_json,
            make_staging_folder,
            outermost_missing,
        )

        check_target(self.out, self.inputs)
        self._created = outermost_missing(self.out.parent)
        try:
            self.out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OutputError(f"{self.given}: cannot write there ({e.strerror})") from None
        try:
            self._lock = RunLock(self.out).acquire()
            adopt = self._resumable() if self.resume else None
            self._clean_leftovers(keep=adopt)
            self.existed = self.out.is_dir()
            if adopt is not None:
                self.root, self.adopted = adopt, True
                _remove_temporaries(adopt)  # writes the kill cut short
            else:
                try:
                    self.root, _ = make_staging_folder(self.out, STAGING_TAG)
                except DatasetError as e:
                    raise OutputError(str(e)) from None
            body = {
                "schema": INCOMPLETE_SCHEMA,
                "out": str(self.out),
                "pid": os.getpid(),
                "started": time.strftime("%Y-%m-%d %H:%M:%S"),
                "note": "an unfinished hullsplat run, not an output: the next run into "
                "the folder removes it, or continues it with --resume",
            }
            if self.key is not None:
                body["key"] = self.key
                body["key_sha256"] = key_digest(self.key)
            with self.writing(INCOMPLETE, shown=self.root / INCOMPLETE):
                atomic_write_bytes(self.root / INCOMPLETE, dumps_json(body).encode())
        except BaseException:
            self._leave()
            raise
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        keep = (
            exc_type is not None
            and issubclass(exc_type, KeyboardInterrupt)
            and self.key is not None
            and self.root is not None
            and not self.committed
        )
        if keep:  # Ctrl-C: kept, marked, for --resume
            exc.args = (f"{self.given} is left as it was; --resume continues the run",)
        self._leave(keep_staging=keep)

    def _leave(self, keep_staging: bool = False) -> None:
        try:
            if not self.committed and self.root is not None and not keep_staging:
                shutil.rmtree(self.root, ignore_errors=True)
        finally:
            if self._lock is not None:
                self._lock.release()
        if not self.committed and self._created is not None:
            # the folders made for out's parent, innermost first, while nothing else is there
            p = self.out.parent
            while True:
                try:
                    p.rmdir()
                except OSError:
                    break
                if p == self._created:
                    break
                p = p.parent

    def _staging_leftovers(self) -> list[Path]:
        """The staging folders killed runs left beside ``out``."""
        import glob

        name = glob.escape(self.out.name)
        found = self.out.parent.glob(f".{name}.{STAGING_TAG}-*")
        return sorted(p for p in found if p.is_dir() and not p.is_symlink())

    def _resumable(self) -> Path | None:
        """Under the lock: the newest staging folder a killed run of the same key left
        (None: none; :attr:`notes` says why)."""
        if self.key is None:
            return None
        digest = key_digest(self.key)
        best, why = None, []
        for p in self._staging_leftovers():
            try:
                body = json.loads((p / INCOMPLETE).read_text())
            except (OSError, ValueError):
                why.append(f"{p.name} has no readable {INCOMPLETE}")
                continue
            if not isinstance(body, dict) or "key" not in body:
                why.append(f"{p.name} was not a run that can be continued")
            elif body.get("key_sha256") != digest:
                diff = (
                    key_difference(body["key"], self.key) if isinstance(body["key"], dict) else ""
                )
                why.append(f"{p.name} was another run ({diff or 'its key differs'})")
            elif best is None or p.stat().st_mtime > best.stat().st_mtime:
                best = p
        if best is None:
            reason = "; ".join(why) if why else "no unfinished run is there"
            self.notes.append(
                f"--resume: nothing to continue beside {self.given} ({reason}): "
                "relighting every frame"
            )
        return best

    def _clean_leftovers(self, keep: Path | None = None) -> None:
        """Under the lock: what killed runs left beside ``out`` (staging folders but
        ``keep``, an old output renamed aside by a swap cut short, which is put back if
        ``out`` is gone)."""
        import glob

        from hullsplat.hull.dataset import restore_replaced

        restore_replaced(self.out)
        name = glob.escape(self.out.name)
        for p in [*self._staging_leftovers(), *self.out.parent.glob(f".{name}.replaced-*")]:
            if p != keep and p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
                self.removed.append(p)

    # -- writing
    def path(self, rel: str) -> Path:
        """Where the output ``rel`` is written now (in the staging folder)."""
        return self.root / rel

    @contextlib.contextmanager
    def writing(self, rel: str, shown: Path | None = None):
        """Around the writing of the output ``rel``: an error becomes one
        :class:`OutputError` naming the file where it belongs (``OUT/rel``, or ``shown``)."""
        shown = shown or self.given / rel
        try:
            yield self.root / rel
        except OutputError:
            raise
        except (OSError, RuntimeError) as e:
            raise OutputError(self._failed(shown, e)) from None
        except Exception as e:
            if type(e).__module__.split(".")[0] == "av":  # PyAV's errors (the video)
                raise OutputError(self._failed(shown, e)) from None
            raise

    def _failed(self, path: Path, e: BaseException) -> str:
        import errno

        text = str(e).strip()
        reason = getattr(e, "strerror", None) if isinstance(e, OSError) else None
        if not reason:  # a library's message (OpenEXR's names its temporary file): the cause
            codes = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EIO)
            reason = next((os.strerror(c) for c in codes if os.strerror(c) in text), None)
        if not reason:
            line = text.splitlines()[0] if text else type(e).__name__
            reason = line.replace(str(self.root), str(self.given))
        kept = f"{self.given} is left as it was" if self.existed else f"{self.given} was not made"
        return f"{path}: cannot write it ({reason}); {kept}"

    def commit(self, info: dict | None = None) -> Path:
        """Put the finished outputs in place: ``run.json`` (``info`` plus the files written,
        their sizes and sha256) into the staging folder, the files of the old ``out`` that
        no run wrote carried over, then the staging folder swapped with ``out``."""
        from hullsplat.hull.dataset import (
            atomic_write_bytes,
            carry_over,
            dumps_json,
            is_temporary,
            sha256_file,
            swap_into_place,
        )

        shutil.rmtree(self.root / PROGRESS, ignore_errors=True)  # what --resume would need
        _remove_temporaries(self.root)  # none of them is an output
        files = {}
        for p in sorted(self.root.rglob("*")):
            rel = p.relative_to(self.root).as_posix()
            if p.is_file() and rel not in (INCOMPLETE, RUN_MANIFEST) and not is_temporary(p.name):
                files[rel] = {"sha256": sha256_file(p), "bytes": p.stat().st_size}
        body = {
            "schema": RUN_SCHEMA,
            **(info or {}),
            "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
            "files": files,
        }
        with self.writing(RUN_MANIFEST):
            atomic_write_bytes(self.root / RUN_MANIFEST, dumps_json(body).encode())
        if self.out.is_dir():
            try:
                carry_over(self.out, self.root, own_files(self.out) or {RUN_MANIFEST})
            except OSError as e:
                raise OutputError(
                    f"{self.given}: cannot carry its other files into the new output "
                    f"({e.strerror or e}); it is left as it was"
                ) from None
        (self.root / INCOMPLETE).unlink()
        if self.out.is_dir():
            with contextlib.suppress(OSError):  # the folder keeps its permissions
                shutil.copymode(self.out, self.root)
        try:
            swap_into_place(self.root, self.out)
        except OSError as e:
            raise OutputError(
                f"{self.given}: cannot put the new output in place ({e.strerror or e}); "
                "it is left as it was"
            ) from None
        self.committed = True
        self.root = self.out
        return self.out


def _remove_temporaries(root: Path) -> None:
    """Remove the files of interrupted atomic writes (``.NAME.*.tmp.EXT``) under ``root``."""
    from hullsplat.hull.dataset import is_temporary

    for p in list(root.rglob(".*")):
        if is_temporary(p.name) and (p.is_file() or p.is_symlink()):
            p.unlink(missing_ok=True)


__all__ = [
    "INCOMPLETE",
    "RUN_MANIFEST",
    "OutputError",
    "RunLock",
    "RunOutput",
    "check_run_output",
    "check_target",
    "foreign_files",
    "own_files",
]
