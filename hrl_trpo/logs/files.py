"""Writing a run directory's files safely: whole or not at all, never through a symlink, and
never losing a log.

Run directories are shared between people, so anything in one may have been put there by
someone else. :func:`write_atomic` writes to a temporary file it creates itself (``mkstemp``:
``O_CREAT | O_EXCL``, so a symlink planted under any name is never opened) and renames it over
the target, which it refuses to do if the target is a symlink. :func:`set_aside` is how a log
stops being ``metrics.mcap`` when a run starts over or is continued: it gets another name,
``metrics.mcap.replaced-<n>``, and is never deleted. A file that cannot be written (a full disk)
is named in one line (:class:`WriteError`), and leaves what was there.
"""

from __future__ import annotations

import itertools
import os
import tempfile
from pathlib import Path

from hrl_trpo.shared import UserError

REPLACED = ".replaced-"
"""A log set aside is named ``<its name>.replaced-<n>``, ``n`` = 1, 2, ... (the first free)."""


class UnsafePathError(OSError):
    """A file we were to write is a symbolic link: writing through it would change whatever
    it points to."""


class WriteError(UserError):
    """A run's file that cannot be written (a full disk, a directory gone), or a log that is no
    longer the file the run writes (deleted or replaced): one line naming the path and what to
    do. The run stops as a killed run does, its files whole, so ``resume=true`` can go on."""

    def __init__(self, path: Path, error: OSError | None = None) -> None:
        self.path, self.errno = path, None if error is None else error.errno
        if error is None:
            message = (
                f"{path} was deleted or replaced while the run wrote it: the run stopped; "
                "resume=true starts it over"
            )
        else:
            message = (
                f"cannot write {path}: {error.strerror or error}; the run stopped, its files "
                "whole: put that right (room on the disk) and the same command with resume=true "
                "goes on from its last checkpoint"
            )
        super().__init__(message)

    def __reduce__(self) -> tuple[object, tuple[object, ...]]:
        """As its message says (a sweep's worker sends it to the main process pickled)."""
        return _write_error, (str(self), self.path, self.errno)


def _write_error(message: str, path: Path, errno: int | None) -> WriteError:
    error = WriteError.__new__(WriteError)
    UserError.__init__(error, message)
    error.path, error.errno = path, errno
    return error


def refuse_symlink(path: Path) -> None:
    """Raise :class:`UnsafePathError` if ``path`` is a symbolic link."""
    if path.is_symlink():
        raise UnsafePathError(
            f"{path} is a symbolic link (to {os.readlink(path)!r}): refusing to write through "
            "it; remove the link and run the command again"
        )


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that a kill at any moment leaves the old file or the new
    one: a temporary file in the same directory, ``fsync``, ``rename``, ``fsync`` of the
    directory. Raises :class:`UnsafePathError` if ``path`` is a symbolic link, and
    :class:`WriteError` if it cannot be written (the old file, if any, is left as it was)."""
    refuse_symlink(path)
    try:
        fd, temp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as e:
        raise WriteError(path, e) from e
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        refuse_symlink(path)  # planted while we wrote
        os.replace(temp, path)  # replaces a name, never writes through one
    except UnsafePathError:
        Path(temp).unlink(missing_ok=True)
        raise
    except OSError as e:
        Path(temp).unlink(missing_ok=True)  # our own temporary file, never the target
        raise WriteError(path, e) from e
    except BaseException:
        Path(temp).unlink(missing_ok=True)
        raise
    sync_directory(path.parent)


def sync_directory(directory: Path) -> None:
    """``fsync`` a directory: the renames in it survive a power cut."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def set_aside(path: Path, keep: bool = False) -> Path:
    """Give the file at ``path`` the first free name ``<path>.replaced-<n>`` and return it. With
    ``keep``, ``path`` still names it too (a hard link), for a caller about to replace ``path``
    atomically: at no moment is there no file at ``path``. Never overwrites anything."""
    for n in itertools.count(1):
        aside = path.with_name(f"{path.name}{REPLACED}{n}")
        try:
            os.link(path, aside, follow_symlinks=False)
        except FileExistsError:
            continue
        except OSError:  # a file system without hard links: a copy instead
            if aside.exists() or aside.is_symlink():
                continue
            _copy_new(path, aside)
        if not keep:
            path.unlink()  # the log lives on under its new name
        sync_directory(path.parent)
        return aside
    raise AssertionError("unreachable")


def _copy_new(source: Path, target: Path) -> None:
    """Copy ``source`` to ``target``, a name that must not exist yet (``O_EXCL``); a copy cut
    short (a full disk) is removed, never left as if whole."""
    with open(source, "rb") as f, open(target, "xb") as g:
        try:
            while chunk := f.read(1 << 20):
                g.write(chunk)
            g.flush()
            os.fsync(g.fileno())
        except OSError as e:
            target.unlink(missing_ok=True)  # our own partial copy
            raise WriteError(target, e) from e
