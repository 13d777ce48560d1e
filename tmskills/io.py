"""Writing files so that nothing is ever half-written or lost: every output of tmskills goes
through here.

A file is written under a unique temporary name beside its destination, flushed to disk
and renamed over it (``os.replace`` is atomic on POSIX and Windows). A reader, an
interrupted run or a second writer therefore sees the old file or the new one, never a
mix; two writers of the same path never share a temporary file. A write that fails (a full
disk, a folder without write permission) leaves the old file as it was and raises an
``OSError`` naming the destination, which the command line prints as one line: the
operating system names no file when a disk fills up mid-write. A folder that one process at
a time may write (a dataset, a training run) is held with :func:`exclusive_folder`.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

TMP_SUFFIX = ".tmp"
# The temporary name of an atomic write: ".<destination name>.<mkstemp's 8 characters>.tmp".
_TEMPORARY = re.compile(r"\.(?P<name>.+)\.[a-z0-9_]{8}" + re.escape(TMP_SUFFIX))


def atomic_write(path, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it to ``path``
    (what ``write`` returns is ignored)."""
    path = Path(path)
    with _naming(path):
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


@contextmanager
def _naming(path: Path):
    """Re-raise an ``OSError`` that names no file, or only our temporary one, as one naming ``path``."""
    try:
        yield
    except OSError as exc:
        if exc.filename is not None and not _TEMPORARY.fullmatch(Path(str(exc.filename)).name):
            raise
        raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from None


def atomic_write_bytes(path, payload: bytes) -> Path:
    return atomic_write(path, lambda tmp: tmp.write_bytes(payload))


def atomic_write_text(path, text: str) -> Path:
    return atomic_write(path, lambda tmp: tmp.write_text(text))


def atomic_write_json(path, obj) -> Path:
    """``obj`` as indented JSON with sorted keys (stable bytes for equal content)."""
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def remove_stale_temporaries(folder, ours: Callable[[str], object]) -> int:
    """Delete what interrupted atomic writes of ours left in ``folder``; returns how many files.

    Only temporaries named as :func:`atomic_write` names them, of a destination for which
    ``ours(name)`` is true: a ``*.tmp`` file of the user's own is not ours to delete.
    """
    stale = [
        p for p in Path(folder).iterdir() if p.is_file() and (m := _TEMPORARY.fullmatch(p.name)) and ours(m["name"])
    ]
    for tmp in stale:
        tmp.unlink(missing_ok=True)
    return len(stale)


@contextmanager
def exclusive_folder(folder, lock_name: str, writer: str):
    """Hold an exclusive lock on ``folder`` (the file ``lock_name`` in it, which is created
    with the folder): one ``writer`` (e.g. "tmskills collect") at a time writes it.

    A second writer is refused at once with a :class:`UserError` naming the holder's pid.
    """
    from tmskills.errors import UserError

    folder = Path(folder)
    with _naming(folder / lock_name):
        folder.mkdir(parents=True, exist_ok=True)
        # Unbuffered: close() writes nothing. The handle outlives the block: it holds the lock until the finally.
        handle = open(folder / lock_name, "a+b", buffering=0)  # noqa: SIM115
    try:
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX: no lock
            fcntl = None  # type: ignore[assignment]  # no lock where the module does not exist
        if fcntl is not None:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                if not _still_named(handle, folder / lock_name):
                    # The holder removed the file as it finished, after we opened it: the lock
                    # we hold is on a file no one else sees; the folder may have a new writer.
                    raise BlockingIOError
            except BlockingIOError:
                handle.seek(0)
                holder = handle.read().decode(errors="replace").strip() or "?"
                raise UserError(
                    f"{folder} is being written by another {writer} (pid {holder}); "
                    f"wait for it to finish or choose another --out"
                ) from None
        with _naming(folder / lock_name):
            handle.seek(0)
            handle.truncate()
            handle.write(f"{os.getpid()}\n".encode())
        yield
        # Still holding the lock: a finished writer leaves no lock file (with a dead pid) behind.
        (folder / lock_name).unlink(missing_ok=True)
    finally:
        handle.close()  # releases the lock


def _still_named(handle, path: Path) -> bool:
    """Whether ``path`` still names the file ``handle`` has open."""
    try:
        return os.stat(path).st_ino == os.fstat(handle.fileno()).st_ino
    except FileNotFoundError:
        return False


def check_writable(name: str, path, *, directory: bool = False) -> Path:
    """Refuse, before any work starts, an output ``path`` that could not be written.

    ``name`` is the flag or setting the path came from (the message names it). A file path
    must not be an existing folder; a folder path must not be an existing file; the nearest
    existing parent must be a writable folder.
    """
    from tmskills.errors import UserError

    if not str(path).strip():
        raise UserError(f"{name} is empty; give a {'folder' if directory else 'file'} name")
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
