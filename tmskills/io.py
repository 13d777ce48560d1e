"""Writing files so that nothing is ever half-written: every output of tmskills goes through here.

A file is written under a unique temporary name beside its destination, flushed to disk
and renamed over it (``os.replace`` is atomic on POSIX and Windows). A reader, an
interrupted run or a second writer therefore sees the old file or the new one, never a
mix; two writers of the same path never share a temporary file.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Callable

TMP_SUFFIX = ".tmp"


def atomic_write(path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TMP_SUFFIX)
    os.close(fd)
    try:
        write(Path(tmp))
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file ordinary permissions
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_bytes(path, payload: bytes) -> Path:
    return atomic_write(path, lambda tmp: tmp.write_bytes(payload))


def atomic_write_text(path, text: str) -> Path:
    return atomic_write(path, lambda tmp: tmp.write_text(text))


def atomic_write_json(path, obj) -> Path:
    """``obj`` as indented JSON with sorted keys (stable bytes for equal content)."""
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def remove_stale_temporaries(folder) -> int:
    """Delete what interrupted writes left in ``folder``; returns how many files."""
    stale = list(Path(folder).glob(f".*{TMP_SUFFIX}")) + list(Path(folder).glob(f"*{TMP_SUFFIX}"))
    for tmp in set(stale):
        tmp.unlink(missing_ok=True)
    return len(set(stale))


def check_writable(name: str, path, *, directory: bool = False) -> Path:
    """Refuse, before any work starts, an output ``path`` that could not be written.

    ``name`` is the flag or setting the path came from (the message names it). A file path
    must not be an existing folder; a folder path must not be an existing file; the nearest
    existing parent must be a writable folder.
    """
    from tmskills.errors import UserError

    path = Path(path)
    if directory and path.exists() and not path.is_dir():
        raise UserError(f"{name} {path} is a file; give a folder")
    if not directory and path.is_dir():
        raise UserError(f"{name} {path} is a folder; give a file name (e.g. {path / 'out.png'})")
    parent = path if directory else path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise UserError(f"{name} {path}: cannot write into {parent}")
    return path
