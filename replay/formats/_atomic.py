"""The one atomic file writer and the one JSON encoder of the replay package.

Every output (strain logs, estimate files, CSV, recordings, plots, FE caches, ring models, calibration
files) is written under a temporary name in the target's folder and renamed onto the target only when it
is complete, so a reader, a crash or an exception never sees a partial file and an existing target stays
untouched until the new one is finished. The temporary file is in the same folder because a rename is
atomic only within one file system.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

__all__ = ["AtomicFile", "AtomicWriter", "CommitOnExit", "atomic_write", "file_sha256", "json_default"]


class CommitOnExit:
    """Context-manager protocol of the atomic writers: ``close()`` (finish, rename onto the target) when the
    block ends normally, ``abort()`` (discard the temporary file) when it raises."""

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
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
    for inp in inputs:
        if inp is None:
            continue
        try:
            same = os.path.samefile(path, inp)  # also catches hard links
        except OSError:  # one of them does not exist
            same = path.resolve() == Path(inp).resolve()
        if same:
            raise ValueError(f"{path}: is the input file {inp}; write the output to another path")


class AtomicFile(CommitOnExit):
    """A temporary file ``.<name>.<random>.partial`` in the folder of ``path``, renamed onto ``path`` by
    :meth:`commit`.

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
        suffix = ".partial" + (self.path.suffix if mode is None else "")
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=suffix)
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
