"""Atomic file writes that honour the umask: a temp file in the same folder, fsync, rename.

Every file the package writes for others to read (pseudo-label cache entries, simtown datasets,
metric reports, predictions, pictures) goes through here, so that a killed job never leaves a
truncated file under the final name and every file gets the mode an ordinary ``open(path, "w")``
would give it.

Why not :func:`tempfile.mkstemp`: it creates the file with mode 0600 whatever the umask, and
``os.replace`` keeps that mode, so caches and datasets became unreadable to other users and to
containers running under another UID. Here the temp file is created by
``os.open(..., O_CREAT | O_EXCL, 0o666)``, so the kernel applies the process umask (0644 under
the usual 022) without reading or changing the process-global umask.

This module imports nothing from the rest of ``queryocc_pl`` so that any layer can use it.
"""

from __future__ import annotations

import contextlib
import errno
import glob
import os
import secrets
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Final

#: Mode requested for new files; the kernel removes the umask bits (0o666 & ~umask).
NEW_FILE_MODE: Final[int] = 0o666
#: Suffix of temp files unless the caller needs another (e.g. a library that appends ``.npz``).
TEMP_SUFFIX: Final[str] = ".tmp"
_CREATE_FLAGS: Final[int] = (
    os.O_CREAT | os.O_EXCL | os.O_WRONLY | getattr(os, "O_BINARY", 0) | getattr(os, "O_CLOEXEC", 0)
)
_NAME_ATTEMPTS: Final[int] = 100


def _create_temp(path: Path, suffix: str) -> tuple[int, Path]:
    """Create a new, empty temp file beside ``path``; returns its open fd and path."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except FileExistsError as err:  # the folder's name is taken by a file
        raise NotADirectoryError(
            errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(path.parent)
        ) from err
    for _ in range(_NAME_ATTEMPTS):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}{suffix}")
        try:
            return os.open(tmp, _CREATE_FLAGS, NEW_FILE_MODE), tmp
        except FileExistsError:
            continue
        except OSError as err:
            # Name the file being written, not its random temp name (same errno, same subclass).
            raise OSError(err.errno, err.strerror, str(path)) from err
    raise FileExistsError(
        f"{path}: could not create a temp file beside it in {_NAME_ATTEMPTS} attempts"
    )


def remove_stale_temps(path: str | os.PathLike[str], suffix: str = TEMP_SUFFIX) -> list[Path]:
    """Remove the temp files that atomic writes of ``path`` leave when their writer is killed
    mid-write (``.<name>.<8 hex digits><suffix>`` beside it); returns the removed paths.

    Only where no other writer of ``path`` can be running (e.g. under the lock that serialises
    its writers): a live writer's temp file would go too.
    """
    path = Path(path)
    removed = []
    for tmp in path.parent.glob(f".{glob.escape(path.name)}.{'[0-9a-f]' * 8}{suffix}"):
        _remove_quietly(tmp)
        removed.append(tmp)
    return removed


def _fsync_path(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_BINARY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _remove_quietly(path: Path) -> None:
    with contextlib.suppress(OSError):
        path.unlink(missing_ok=True)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (parents created); returns ``path``.

    The file appears complete under its final name or not at all; an existing file is replaced
    only once the new content is on disk. The new file's mode is ``0o666 & ~umask``.

    Raises:
        OSError: the folder cannot be created or written (the temp file is removed, and an
            existing file at ``path`` is left as it was).
    """
    path = Path(path)
    fd, tmp = _create_temp(path, TEMP_SUFFIX)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        _remove_quietly(tmp)
        raise
    return path


def atomic_write_text(path: str | os.PathLike[str], text: str, encoding: str = "utf-8") -> Path:
    """:func:`atomic_write_bytes` of ``text`` encoded with ``encoding``."""
    return atomic_write_bytes(path, text.encode(encoding))


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = TEMP_SUFFIX) -> Iterator[Path]:
    """Yield a new, empty temp file beside ``path`` for a library that writes to a file name.

    When the block exits normally the temp file is fsynced and renamed to ``path``; when it
    raises, the temp file is removed and ``path`` is left as it was. The file is created before
    the block (mode ``0o666 & ~umask``); a writer that opens it for writing keeps that mode.

    Args:
        path: the final file name (parents are created).
        suffix: end of the temp file's name, for writers that insist on an extension (numpy's
            ``savez`` appends ``.npz`` to any other name).

    Example:
        >>> with atomic_path(out / "log.db") as tmp:  # doctest: +SKIP
        ...     sqlite3.connect(tmp).close()
    """
    path = Path(path)
    fd, tmp = _create_temp(path, suffix)
    os.close(fd)
    try:
        yield tmp
        _fsync_path(tmp)
        os.replace(tmp, path)
    except BaseException:
        _remove_quietly(tmp)
        raise


def folder_write_problem(folder: str | os.PathLike[str]) -> str | None:
    """Why files cannot be written into ``folder`` (to be created if missing), or None.

    For a command to check its output folder before the slow work, and to name the folder in a
    one-line error. Creates nothing that stays: the folder is probed with an anonymous temp file
    when it exists, else its nearest existing ancestor (where the folder would be created).
    A real write, not :func:`os.access`, so that it also holds for root and read-only mounts.

    Returns:
        e.g. ``"cannot write into this folder (Permission denied)"``, ``"is not a folder"`` or
        ``"lies below the file /data/x, cannot create a folder there"``; None when writable.
    """
    folder = Path(folder)
    existing = folder
    try:
        while not existing.exists():
            existing = existing.parent
    except OSError as err:  # e.g. an ancestor that cannot be searched
        return f"cannot be reached ({err.strerror})"
    if not existing.is_dir():
        if existing == folder:
            return "is not a folder"
        return f"lies below the file {existing}, cannot create a folder there"
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as err:
        target = "this folder" if existing == folder else f"its parent {existing}"
        return f"cannot write into {target} ({err.strerror or err})"
    return None
