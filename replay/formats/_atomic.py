"""The one atomic file writer and the one JSON encoder of the replay package.

Every output (strain logs, estimate files, CSV, recordings, plots, FE caches, ring models, calibration
files) is written under a temporary name in the target's folder and renamed onto the target only when it
is complete, so a reader, a crash or an exception never sees a partial file and an existing target stays
untouched until the new one is finished. The temporary file is in the same folder because a rename is
atomic only within one file system.

A run killed outright (SIGKILL, power loss) cannot remove its temporary file, so the name records who
wrote it: ``.<name>.<pid>@<host>.<random>.partial``. The next writer of the same target removes the
partial files of that target whose process is gone (same host, ``os.kill(pid, 0)`` fails) and logs each
on the ``"flexbearing.replay.atomic"`` logger; a live writer's file, another host's, or another target's
is left alone.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import re
import socket
import tempfile
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

__all__ = ["AtomicFile", "AtomicWriter", "CommitOnExit", "atomic_write", "file_sha256", "json_default",
           "partial_prefix", "remove_stale_partials"]

logger = logging.getLogger("flexbearing.replay.atomic")


def _host() -> str:
    """This machine's name as it goes into a partial file's name (only ``[A-Za-z0-9_-]``, at most 32)."""
    return re.sub(r"[^A-Za-z0-9_-]", "_", socket.gethostname() or "host")[:32]


def partial_prefix(path: str | os.PathLike, pid: int | None = None) -> str:
    """The start of the temporary file names of ``path`` written by process ``pid`` (default: this one)."""
    return f".{Path(path).name}.{os.getpid() if pid is None else int(pid)}@{_host()}."


def _alive(pid: int) -> bool:
    """Whether process ``pid`` exists on this machine (a process of another user counts as alive)."""
    if pid <= 0:  # 0 and negative numbers address process groups, never a writer
        return True
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def remove_stale_partials(path: str | os.PathLike) -> list[Path]:
    """Remove the partial files that killed runs left for the target ``path``; return them.

    Only files named by this module for exactly this target (``.<name>.<pid>@<host>.<random>.partial``
    with an optional suffix) whose writer ran on this host and no longer exists are removed; each removal
    is logged as a warning. A folder that cannot be listed is left as it is (the write itself will say
    what is wrong with it)."""
    path = Path(path)
    folder = path.parent
    pattern = re.compile(rf"\.{re.escape(path.name)}\.(\d+)@([A-Za-z0-9_-]*)\.[A-Za-z0-9_]+\.partial"
                         rf"(\.[^/]*)?")
    host = _host()
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        m = pattern.fullmatch(entry.name)
        if not m or m.group(2) != host:
            continue
        pid = int(m.group(1))
        if _alive(pid):
            continue
        try:
            if not entry.is_file(follow_symlinks=False):
                continue
            os.unlink(entry.path)
        except FileNotFoundError:  # another writer removed it first
            continue
        except OSError as exc:
            logger.warning("%s: cannot remove the partial file of a killed run (pid %d): %s", entry.path,
                           pid, exc.strerror or exc)
            continue
        removed.append(Path(entry.path))
        logger.warning("%s: removed the partial file of a killed run (pid %d, no longer running)",
                       entry.path, pid)
    return removed


class CommitOnExit:
    """Context-manager protocol of the atomic writers: ``close()`` (finish, rename onto the target) when the
    block ends normally, ``abort()`` (discard the temporary file) when it raises."""

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            try:
                self.close()
            except OSError as e:  # a full disk shows at the last flush: name the file it was for
                if not e.filename and getattr(self, "path", None) is not None:
                    e.filename = str(self.path)
                raise
        else:
            self.abort()


def _usual_mode() -> int:
    """The mode a plain ``open()`` gives a new file under the current umask (mkstemp gives 0600).

    The umask can only be read by setting it, so it is set and restored at once."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _refuse_inputs(path: Path, inputs: Iterable) -> None:
    """Raise ValueError if ``path`` is one of ``inputs``: renaming onto a file still being read (or read
    from) would destroy the input."""
    from ._paths import same_file

    for inp in inputs:
        if inp is not None and same_file(path, Path(inp)):
            raise ValueError(f"{path}: is the input file {inp}; write the output to another path")


class AtomicFile(CommitOnExit):
    """A temporary file ``.<name>.<pid>@<host>.<random>.partial`` in the folder of ``path``, renamed onto
    ``path`` by :meth:`commit`. Opening one first removes the partial files of the same target left by
    killed runs (:func:`remove_stale_partials`).

    ``mode`` ``"w"`` opens it as text (``encoding``, ``newline``, ``buffering`` as for ``open``; UTF-8 by
    default, so the bytes do not depend on the locale), ``"wb"`` as binary, None not at all: the caller
    (a library that wants a file name) writes to :attr:`tmp`, whose name then also ends in the target's
    suffix (NumPy appends ``.npz``/``.npy`` to other names, Matplotlib infers the format from it).

    As a context manager it commits when the block ends normally and discards when it raises
    (:class:`CommitOnExit`); :meth:`write` and :attr:`file` reach the open file. A target that is one of
    ``inputs`` is refused with a ValueError before anything is created.
    """

    def __init__(self, path: str | os.PathLike, mode: str | None = "w", *, inputs: Iterable = (),
                 encoding: str | None = "utf-8", newline: str | None = None, buffering: int = -1):
        if mode not in ("w", "wb", None):
            raise ValueError(f"mode must be 'w', 'wb' or None, got {mode!r}")
        self.path = Path(path)
        _refuse_inputs(self.path, inputs)
        remove_stale_partials(self.path)
        suffix = ".partial" + (self.path.suffix if mode is None else "")
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=partial_prefix(self.path), suffix=suffix)
        self.tmp = Path(tmp)
        self.file = None
        self.done = False
        try:
            if mode is None:
                os.close(fd)
            elif mode == "wb":
                self.file = os.fdopen(fd, "wb", buffering=buffering)
            else:
                self.file = os.fdopen(fd, "w", buffering=buffering, encoding=encoding, newline=newline)
        except BaseException:
            if mode is not None and self.file is None:
                with contextlib.suppress(OSError):
                    os.close(fd)
            self.discard()
            raise

    def write(self, data):
        """Write to the open temporary file."""
        return self.file.write(data)

    def commit(self) -> None:
        """Flush and fsync (the data is on disk before the name is), give the usual permissions, rename onto
        the target. On any error the temporary file is removed and the error raised."""
        if self.done:
            return
        try:
            if self.file is not None:
                self.file.flush()
                os.fsync(self.file.fileno())
                self.file.close()
            else:
                with open(self.tmp, "rb+") as f:
                    os.fsync(f.fileno())
            os.chmod(self.tmp, _usual_mode())
            os.replace(self.tmp, self.path)
        except BaseException:
            self.discard()
            raise
        self.done = True

    def discard(self) -> None:
        """Close and remove the temporary file; the target is not touched."""
        self.done = True
        if self.file is not None:
            with contextlib.suppress(Exception):
                self.file.close()
        with contextlib.suppress(FileNotFoundError):
            self.tmp.unlink()

    close = commit
    abort = discard


def atomic_write(path: str | os.PathLike, write: Callable[[str], object], *, inputs: Iterable = ()) -> Path:
    """Call ``write(tmp_path)`` to write a temporary file (for libraries that want a file name: NumPy,
    Matplotlib, Rerun), then commit it onto ``path`` (see :class:`AtomicFile`); returns ``path``."""
    with AtomicFile(path, None, inputs=inputs) as f:
        write(str(f.tmp))
    return f.path


class AtomicWriter(CommitOnExit):
    """Base of the streaming file writers (strain logs, estimates, recordings): :meth:`close` finishes the
    file (:meth:`_finish`) and commits ``self._out`` (an :class:`AtomicFile`); any error, or :meth:`abort`,
    discards it, leaving a file already at ``self.path`` untouched."""

    path: Path
    _out: AtomicFile
    _closed: bool

    def _finish(self) -> None:
        """Write the end of the file (before fsync and rename)."""

    def close(self) -> None:
        """Finish the file, fsync and rename it onto the target path."""
        if self._closed:
            return
        try:
            self._finish()
            self._out.commit()
        except BaseException:
            self.abort()
            raise
        self._closed = True

    def abort(self) -> None:
        """Discard the temporary file; any file already at the target path is left untouched."""
        if self._closed:
            return
        self._closed = True
        self._out.discard()

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: writer is closed")


def _finite_or_none(x):
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, list):
        return [_finite_or_none(y) for y in x]
    return x


def json_default(v, *, fallback: Callable | None = None):
    """``default=`` of ``json.dumps``: NumPy scalars and arrays as numbers and lists, paths as strings, and
    non-finite floats as null (NaN and Infinity are not JSON). Any other object goes to ``fallback`` (e.g.
    ``str``); without one it is a TypeError, as ``json`` itself would raise.

    ``json`` encodes a Python float (and ``np.float64``, a float subclass) itself without calling
    ``default``: pass ``allow_nan=False`` to refuse a non-finite one of those."""
    if isinstance(v, np.ndarray):
        out = v.tolist()
        return _finite_or_none(out) if v.dtype.kind == "f" else out
    if isinstance(v, (np.generic, float)):
        return _finite_or_none(v.item() if isinstance(v, np.generic) else v)
    if isinstance(v, os.PathLike):
        return os.fspath(v)
    if fallback is not None:
        return fallback(v)
    raise TypeError(f"Object of type {type(v).__name__} is not JSON serializable")


def file_sha256(path) -> str:
    """SHA-256 of a file's bytes (hex), read in 1 MiB pieces."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
