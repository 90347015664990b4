"""Writing a file so that a reader sees the old content or the new, never a part of it: run files,
checkpoints, sweep records and datasets (a crash, a kill or a full disk mid-write leaves the old file)."""

from __future__ import annotations

import os
import secrets
from pathlib import Path


def file_mode() -> int:
    """The mode a new file gets from ``open`` under this process's umask now (which this reads and puts
    back at once: the only portable way to read it)."""
    current = os.umask(0o077)
    os.umask(current)
    return 0o666 & ~current


def write_atomically(target: str | Path, data: bytes | memoryview) -> None:
    """Write ``data`` to a temporary file beside ``target``, flush it to disk, then rename it over
    ``target``, which so gets the mode of a file ``open`` would create (:func:`file_mode`: the temporary
    file is created with the umask applied, not with ``tempfile``'s 0600), and flush the folder where
    the file system allows.

    A fresh random temporary name per writer, so two processes writing one file never share one.
    ``OSError`` when the write fails, with ``target`` untouched and the temporary file removed.
    """
    target = Path(target)
    while True:
        temporary = target.parent / f".{target.name}.{secrets.token_hex(6)}.tmp"
        try:
            os.close(os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            break
        except FileExistsError:  # another writer's name: draw again
            continue
    try:
        with open(temporary, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, target)
    except BaseException:  # also a Ctrl-C mid-write: no temporary file is left behind
        temporary.unlink(missing_ok=True)
        raise
    _flush_folder(target.parent)


def _flush_folder(folder: Path) -> None:
    """Make the rename durable; some file systems (network and FUSE mounts) refuse to sync a folder, and
    the file is in place by then, so that is no failure of the write."""
    try:
        handle = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(handle)
    except OSError:
        pass
    finally:
        os.close(handle)
