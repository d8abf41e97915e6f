"""Atomic writes: a temporary file in the target's folder, then ``os.replace``; whole result
folders written aside, locked, and swapped in (:class:`OutputFolder`)."""

from __future__ import annotations

import contextlib
import glob
import os
import shutil
import tempfile
import uuid
import weakref
from collections.abc import Callable, Iterator
from pathlib import Path

from dsreplay._swap import exchange
from dsreplay.errors import DsreplayError


class OutputError(DsreplayError):
    """An output path cannot hold results (a file, not writable, busy, the disk full)."""


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` at once, on
    error it is removed and ``path`` is left as it was."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    umask = os.umask(0)
    os.umask(umask)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o666 & ~umask)  # mkstemp makes 0600; give the usual mode
        os.replace(tmp_path, target)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_atomic(path: str | Path, write: Callable[[Path], object]) -> Path:
    with atomic_path(path) as tmp:
        write(tmp)
    return Path(path)


def write_text_atomic(path: str | Path, text: str) -> Path:
    return write_atomic(path, lambda p: p.write_text(text, encoding="utf-8"))


# --- whole result folders -------------------------------------------------------------------

#: What dsreplay writes into a result folder (anything else there is the user's).
RESULT_FILES = frozenset({
    "results.json", "streams.parquet", "theta.parquet", "recording.rrd", "report.html",
    "sweep.parquet", "sweep.csv", "compare.html"})

#: A folder holding one of these is a dsreplay result folder (replaced whole).
MARKERS = ("results.json", "sweep.parquet")

def _fsync_tree(root: Path) -> None:
    for p in sorted(root.rglob("*")):
        if p.is_file():
            with contextlib.suppress(OSError):
                fd = os.open(p, os.O_RDONLY)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)


class OutputFolder:
    """A result folder written aside and swapped in whole: after a crash (kill -9 included)
    the folder holds the old complete result set or the new one, never a mix.

    On creation the path is checked (not the current folder, not a file, not a folder of
    someone else's files, writable) and locked, so a second dsreplay writing the same folder
    at the same time is refused at once; outputs go to :attr:`stage`, a fresh hidden sibling
    folder; :meth:`commit` swaps it in (one atomic ``renameat2`` exchange on Linux, two
    renames elsewhere) and removes the old set. Leftovers of a killed run (hidden
    ``.NAME.new-*`` / ``.NAME.old-*`` siblings) are removed by the next run.

    ``create_parent``: make missing parent folders (dsreplay's own default paths); a path the
    user gave must have an existing parent, so a typo is not silently a new tree.

    Raises:
        OutputError: the path cannot hold results, or another run holds the lock.
    """

    def __init__(self, path: str | Path, *, keep: bool = False, option: str = "--out",
                 create_parent: bool = False) -> None:
        raw = str(path)
        if not raw.strip():
            raise OutputError(f"{option} is empty; give a folder for the results")
        self.path = Path(os.path.abspath(path))
        self.option = option
        cwd = Path.cwd().resolve()
        real = self.path.resolve()
        if real == cwd or real in cwd.parents or real == Path.home().resolve():
            raise OutputError(f"{option} {raw}: would replace the current, a parent or the "
                              "home folder; give a folder of its own for the results")
        if self.path.exists() and not self.path.is_dir():
            raise OutputError(f"{option} {raw} is a file, not a folder; give a folder for "
                              "the results")
        if self.path.is_dir() and not any((self.path / m).is_file() for m in MARKERS):
            try:
                foreign = sorted(p.name for p in self.path.iterdir()
                                 if p.name not in RESULT_FILES)
            except OSError as err:
                raise OutputError(f"{option} {raw}: cannot list it ({err.strerror})") from None
            if foreign:
                raise OutputError(
                    f"{option} {raw} holds files dsreplay did not write ({', '.join(foreign[:3])}"
                    f"{', ...' if len(foreign) > 3 else ''}); results replace the whole folder, "
                    "so give a new or empty one")
        parent = self.path.parent
        if not create_parent and not parent.is_dir():
            raise OutputError(f"{option} {raw}: its folder {parent} does not exist; create it "
                              "first (mkdir -p) or give another path")
        self._lock_path = parent / f".{self.path.name}.lock"
        self._lock_fd = self._lock(raw)
        self._cleanup_leftovers()
        tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
        self.stage = parent / f".{self.path.name}.new-{tag}"
        self._old = parent / f".{self.path.name}.old-{tag}"
        try:
            if keep and self.path.is_dir():
                shutil.copytree(self.path, self.stage)
            else:
                self.stage.mkdir()
        except OSError as err:
            self.release()
            raise OutputError(f"{option} {raw}: cannot write there ({err.strerror})") from None
        self.committed = False
        self._finalizer = weakref.finalize(self, _abandon, self.stage, self._lock_fd,
                                           self._lock_path)

    def _lock(self, raw: str) -> int:
        """The folder's lock (``.NAME.lock`` beside it, flock'ed; the file is removed when the
        lock is let go, :func:`_unlock`): its descriptor. A file another run removed between
        this one's open and its lock is no lock: opened again."""
        import fcntl

        parent = self.path.parent
        for _ in range(100):
            try:
                parent.mkdir(parents=True, exist_ok=True)
                fd = os.open(self._lock_path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as err:
                raise OutputError(f"{self.option} {raw}: cannot write there "
                                  f"({err.strerror})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise OutputError(f"{self.option} {raw}: another dsreplay is writing there "
                                  "now; wait for it or give another folder") from None
            held = os.fstat(fd)
            try:
                named = os.stat(self._lock_path)
            except OSError:
                named = None
            if named is not None and (named.st_ino, named.st_dev) == (held.st_ino,
                                                                        held.st_dev):
                return fd
            os.close(fd)  # the run before removed it as this one opened it: again
        raise OutputError(f"{self.option} {raw}: its lock file {self._lock_path} keeps "
                          "changing; is another program removing it?")

    def _cleanup_leftovers(self) -> None:
        parent, name = self.path.parent, self.path.name
        for p in parent.glob(f".{glob.escape(name)}.*-*"):
            if p.name.startswith((f".{name}.new-", f".{name}.old-")) and p.is_dir():
                if not self.path.exists() and p.name.startswith(f".{name}.old-"):
                    with contextlib.suppress(OSError):  # killed between two renames
                        os.rename(p, self.path)
                        continue
                shutil.rmtree(p, ignore_errors=True)

    def commit(self) -> Path:
        """Swap the new set in; the old one is removed. Returns the folder's path."""
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(self.stage, 0o777 & ~umask)
        _fsync_tree(self.stage)
        try:
            if not self.path.exists():
                os.rename(self.stage, self.path)
            elif exchange(self.stage, self.path):
                shutil.rmtree(self.stage, ignore_errors=True)  # now the old set
            else:
                os.rename(self.path, self._old)
                os.rename(self.stage, self.path)
                shutil.rmtree(self._old, ignore_errors=True)
        except OSError as err:
            raise OutputError(f"{self.option} {self.path}: cannot put the results in place "
                              f"({err.strerror})") from None
        self.committed = True
        self.release()
        return self.path

    def release(self) -> None:
        """Drop the lock (and the stage, if not committed)."""
        self._finalizer_call()

    def _finalizer_call(self) -> None:
        fin = getattr(self, "_finalizer", None)
        if fin is not None:
            fin()
        else:
            _unlock(self._lock_fd, self._lock_path)

    def __enter__(self) -> Path:
        return self.stage

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.release()


def _abandon(stage: Path, lock_fd: int, lock_path: Path | None = None) -> None:
    if stage.exists():
        shutil.rmtree(stage, ignore_errors=True)
    _unlock(lock_fd, lock_path)


def _unlock(lock_fd: int, lock_path: Path | None) -> None:
    """Let the folder's lock go: its file removed while still held (a run that opened it
    meanwhile finds it gone once it holds it, and opens a new one: OutputFolder._lock), then
    closed."""
    if lock_path is not None:
        with contextlib.suppress(OSError):
            os.unlink(lock_path)
    with contextlib.suppress(OSError):
        os.close(lock_fd)
