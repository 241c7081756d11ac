"""
Atomic file writes: a file is replaced whole or not at all.

:func:`atomic_write` writes to a temporary file in the target's own folder (so the final rename stays on one file
system), flushes it to disk (``fsync``) and renames it over the target with :func:`os.replace`, which POSIX and
Windows make atomic. A process killed at any moment (SIGKILL, an OOM kill, a pre-empted machine) leaves either the
previous file, whole, or the new one, whole.

The temporary file has one fixed name per target, ``.<name>.tmp`` (:func:`temp_path_for`): a killed save leaves at
most that one file beside its target, however often it is killed, and the next save to the target takes it over.
Saves to one target are serialised by an exclusive lock on the temporary file (``flock``, where the platform has it),
so two processes saving to one path at once each replace it whole, one after the other.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
from collections.abc import Iterator
from typing import BinaryIO

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: no locking (concurrent saves to one path are not serialised there)
    fcntl = None  # type: ignore[assignment]

#: What the temporary files of :func:`atomic_write` end with (their names start with ``.<target name>``).
TEMP_SUFFIX = ".tmp"


def temp_path_for(path: pathlib.Path) -> pathlib.Path:
    """The temporary path of ``path``: ``.<name>.tmp`` in the same folder (one per target)."""
    return path.with_name(f".{path.name}{TEMP_SUFFIX}")


def _open_locked(temp: pathlib.Path) -> int:
    """
    Open ``temp`` for writing, empty, holding its exclusive lock. A writer that waited for the lock checks that the
    file it locked is still the one at ``temp`` (the previous holder renamed its file over the target) and otherwise
    opens the new one.
    """
    while True:
        fd = os.open(temp, os.O_WRONLY | os.O_CREAT | getattr(os, "O_BINARY", 0), 0o666)
        try:
            if fcntl is None:  # pragma: no cover - Windows
                os.ftruncate(fd, 0)
                return fd
            fcntl.flock(fd, fcntl.LOCK_EX)
            try:
                current = os.stat(temp)
            except FileNotFoundError:
                current = None
            opened = os.fstat(fd)
            if current is not None and (current.st_ino, current.st_dev) == (opened.st_ino, opened.st_dev):
                os.ftruncate(fd, 0)
                return fd
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)


def _fsync_folder(folder: pathlib.Path) -> None:
    """Flush the folder entry of a rename to disk (POSIX; a no-op where folders cannot be opened, e.g. Windows)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - Windows
        return
    try:
        with contextlib.suppress(OSError):  # some file systems refuse fsync on folders
            os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str]) -> Iterator[BinaryIO]:
    """
    Open ``path`` for writing in binary mode, atomically: the caller writes to the yielded file, and only when the
    ``with`` block ends without an error does the file replace ``path``. On an error (or a kill) ``path`` is left
    as it was; the temporary file is removed on an error (a kill leaves it, and the next save takes it over).

    The new file gets the usual permissions of a new file (``0o666`` less the umask). The parent folder is created
    if it does not exist.

    :param path: the file to write
    :raises IsADirectoryError: if ``path`` is an existing folder
    """
    target = pathlib.Path(path)
    if target.is_dir():
        raise IsADirectoryError(f"cannot save to {str(target)!r}: it is a folder; give a file name")
    target.parent.mkdir(parents=True, exist_ok=True)
    temp = temp_path_for(target)
    # Everything below happens while this process holds the temporary file's lock (released when it is closed).
    with os.fdopen(_open_locked(temp), "wb") as file:
        try:
            yield file
            file.flush()
            os.fsync(file.fileno())
            os.replace(temp, target)
        except BaseException:
            with contextlib.suppress(OSError):
                temp.unlink()
            raise
    _fsync_folder(target.parent)
