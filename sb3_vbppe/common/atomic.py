"""
Atomic file writes: a file is replaced whole or not at all.

:func:`atomic_write` writes to a temporary file in the target's own folder (so the final rename stays on one file
system), flushes it to disk (``fsync``) and renames it over the target with :func:`os.replace`, which POSIX and
Windows make atomic. A process killed at any moment (SIGKILL, an OOM kill, a pre-empted machine) leaves either the
previous file, whole, or the new one, whole; at worst a hidden ``.<name>.<random>.tmp`` file is left beside it, which
nothing reads and which may be deleted.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import secrets
from collections.abc import Iterator
from typing import BinaryIO

#: What the temporary files of :func:`atomic_write` end with (their names start with ``.<target name>.``).
TEMP_SUFFIX = ".tmp"


def temp_path_for(path: pathlib.Path) -> pathlib.Path:
    """A fresh temporary path beside ``path``: ``.<name>.<16 hex digits>.tmp`` in the same folder."""
    return path.with_name(f".{path.name}.{secrets.token_hex(8)}{TEMP_SUFFIX}")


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
    as it was; the temporary file is removed on an error.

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
    fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    try:
        with os.fdopen(fd, "wb") as file:
            yield file
            file.flush()
            os.fsync(file.fileno())
        os.replace(temp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            temp.unlink()
        raise
    _fsync_folder(target.parent)
