"""Writing a file so that a reader sees the old content or the new, never a part of it: run files,
checkpoints, sweep records and datasets (a crash, a kill or a full disk mid-write leaves the old file)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def _umask() -> int:
    current = os.umask(0)  # the only portable way to read it; put back at once
    os.umask(current)
    return current


#: The mode a new file gets from ``open`` under this process's umask (a temporary file's is 0600).
FILE_MODE = 0o666 & ~_umask()


def write_atomically(target: str | Path, data: bytes | memoryview) -> None:
    """Write ``data`` to a temporary file beside ``target``, flush it and its folder to disk, then rename it
    over ``target``, which gets the mode of a file ``open`` would create (:data:`FILE_MODE`).

    A fresh temporary name per writer, so two processes writing one file never share one. ``OSError`` when
    it fails, with ``target`` untouched and the temporary file removed.
    """
    target = Path(target)
    descriptor, name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    os.close(descriptor)
    temporary = Path(name)
    try:
        os.chmod(temporary, FILE_MODE)
        with open(temporary, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, target)
        folder = os.open(target.parent, os.O_RDONLY)
        try:
            os.fsync(folder)
        finally:
            os.close(folder)
    except BaseException:  # also a Ctrl-C mid-write: no temporary file is left behind
        temporary.unlink(missing_ok=True)
        raise
