"""Input protection: a command never writes over one of its inputs, never writes two outputs to one path, and
finds an unwritable output folder before the work starts, not after an hour of replay.

:func:`check_paths` is called by every command that writes, with its inputs and outputs named by their option
(``--out``, ``--csv``, ``FILE``), so that the one-line error says which argument to change. Paths are compared
after resolving symbolic links, and existing files also by (device, inode), so a hard link or another spelling
of the same file is caught too.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Iterable

__all__ = ["OutputPathError", "check_paths"]


class OutputPathError(ValueError):
    """An output path that would overwrite an input, repeats another output, or cannot be written."""


def _key(p: Path) -> tuple:
    try:
        st = p.stat()
        return ("inode", st.st_dev, st.st_ino)
    except OSError:
        return ("path", os.path.normcase(os.path.realpath(p)))


def same_file(a: Path, b: Path) -> bool:
    """One file: the same (device, inode) when both exist (hard links too), else the same resolved path."""
    return _key(a) == _key(b) or os.path.realpath(a) == os.path.realpath(b)


def _writable_folder(label: str, p: Path, folder: Path) -> None:
    """The nearest existing ancestor of ``folder`` must be a folder in which a file can be created."""
    f = folder
    while not f.exists():
        if f.parent == f:
            break
        f = f.parent
    if not f.is_dir():
        raise OutputPathError(f"{label} {p}: {f} is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".flexbearing-probe-", dir=f)
    except OSError as e:
        raise OutputPathError(f"{label} {p}: cannot write in {f} ({e.strerror or e})") from None
    os.close(fd)
    os.unlink(probe)


def check_paths(inputs: Iterable[tuple[str, object]], outputs: Iterable[tuple[str, object]],
                folders: Iterable[tuple[str, object]] = ()) -> None:
    """Refuse, before any work, outputs that are inputs, outputs named twice, file outputs that are existing
    folders, folder outputs that are existing files, and outputs whose folder cannot be written.

    ``inputs``, ``outputs`` (files) and ``folders`` (output folders) are ``(label, path)`` pairs; ``None``
    paths are skipped. Raises :class:`OutputPathError` (one line naming the option and the path).
    """
    ins = [(lab, Path(p)) for lab, p in inputs if p is not None]
    outs = [(lab, Path(p)) for lab, p in outputs if p is not None]
    dirs = [(lab, Path(p)) for lab, p in folders if p is not None]
    for lab, p in outs + dirs:
        for ilab, ip in ins:
            if same_file(p, ip):
                raise OutputPathError(f"{lab} {p}: is the input {ilab} {ip}; write the output to another path")
    for i, (lab, p) in enumerate(outs):
        for lab2, p2 in outs[i + 1:]:
            if same_file(p, p2):
                raise OutputPathError(f"{lab} and {lab2} both name {p}: give each output its own path")
    for lab, p in outs:
        if p.is_dir():
            raise OutputPathError(f"{lab} {p}: is a folder; give a file name")
        _writable_folder(lab, p, p.parent if str(p.parent) else Path("."))
    for lab, p in dirs:
        if p.exists() and not p.is_dir():
            raise OutputPathError(f"{lab} {p}: is a file; give a folder")
        _writable_folder(lab, p, p)
