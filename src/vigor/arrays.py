"""One bounded reader for every ``.npy`` and ``.npz`` file the project reads (datasets, the original
repository's folders).

Everything is decided from the zip directory and each member's ``.npy`` header before a byte of data is
decompressed or allocated: the member's name, its dtype (numbers or bounded strings; never Python objects,
complex, structured or date types), its shape against what the caller expects, and the bytes that shape
needs against what the archive declares for the member (a truncated file) and against a cap for the
member and for the whole file together. Only then is the member read; float arrays must then be finite.
A compressed archive of a few megabytes that would unpack gigabytes is therefore refused in one line,
using no more memory than its zip directory.

The cap is ``VIGOR_MAX_ARRAY_BYTES`` (uncompressed bytes per file, default 1 GiB): the paper's human
demonstrations take 1.9 MB, so real data 500 times larger passes, and a machine with less memory can
lower it.
"""

from __future__ import annotations

import math
import os
import zipfile
import zlib
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import IO

import numpy as np

from vigor.errors import UserError

MAX_BYTES_VARIABLE = "VIGOR_MAX_ARRAY_BYTES"
DEFAULT_MAX_BYTES = 1 << 30
#: Longest text (characters or bytes) of one string element.
MAX_TEXT = 100_000
#: dtype kinds a vigor array may have: booleans, integers, floats, byte and unicode strings.
ALLOWED_KINDS = "biufSU"
_NPY_MAGIC = b"\x93NUMPY"
_READ_ERRORS = (
    zipfile.BadZipFile,
    zlib.error,
    ValueError,
    OSError,
    EOFError,
    NotImplementedError,
    RuntimeError,
)

#: A shape pattern: per axis a size or a name (any size).
Pattern = Sequence[int | str]


def max_bytes() -> int:
    """The cap on the uncompressed bytes of one file: ``VIGOR_MAX_ARRAY_BYTES`` or 1 GiB."""
    text = os.environ.get(MAX_BYTES_VARIABLE, "").strip()
    if not text:
        return DEFAULT_MAX_BYTES
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise UserError(f"{MAX_BYTES_VARIABLE}: expected a positive number of bytes, got {text[:40]!r}")
    return value


def read_npz(
    path: Path, where: str, keys: Collection[str] | None = None, patterns: dict[str, Pattern] | None = None
) -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` archive, each checked before it is read (module docstring).

    Args:
        path: the archive.
        where: how errors name the file.
        keys: the member names allowed (without ``.npy``); ``None`` allows any.
        patterns: expected shapes of some members.

    Raises:
        UserError: one line naming the file and the problem.
    """
    return _read_npz(path, where, keys, patterns or {}, name_members=True)


def _read_npz(
    path: Path, where: str, keys: Collection[str] | None, patterns: dict[str, Pattern], name_members: bool
) -> dict[str, np.ndarray]:
    archive = _open_archive(path, where)
    cap, total = max_bytes(), 0
    arrays: dict[str, np.ndarray] = {}
    with archive:
        members, seen = archive.infolist(), set()
        for info in members:  # every name first: a foreign or repeated member is found before any is read
            key = info.filename.removesuffix(".npy")
            if (keys is not None and key not in keys) or not info.filename.endswith(".npy"):
                known = f" (expected {', '.join(sorted(keys))})" if keys is not None else ""
                raise UserError(f"{where}: unknown key {key!r}{known}")
            if key in seen:
                raise UserError(f"{where}: key {key!r} appears twice")
            seen.add(key)
        labelled = []  # (member, key, how errors name it)
        for info in members:
            key = info.filename.removesuffix(".npy")
            labelled.append((info, key, f"{key} " if name_members else ""))
        try:
            for info, key, label in labelled:  # every header, and the members together, before any is read
                with archive.open(info) as member:
                    total += _check_header(member, info.file_size, label, where, patterns.get(key), cap)
                if total > cap:
                    raise UserError(_too_large(where, f"its arrays need {total} bytes together", cap))
            for info, key, label in labelled:
                with archive.open(info) as member:
                    arrays[key] = _read_member(member, label, where)
        except UserError:
            raise
        except _READ_ERRORS:
            raise UserError(f"{where}: not a valid .npz file (truncated or wrong format)") from None
    return arrays


def read_single_array(path: Path, where: str, pattern: Pattern | None = None) -> np.ndarray:
    """The array of an ``.npy`` file or of a single-array ``.npz`` archive (key ``arr_0``), checked as
    :func:`read_npz` checks each member."""
    if not path.is_file():
        raise UserError(f"{where}: not found" if not path.exists() else f"{where}: not a file")
    try:
        with open(path, "rb") as handle:
            magic = handle.read(len(_NPY_MAGIC))
    except OSError as error:
        raise UserError(f"{where}: cannot read ({error.strerror or error})") from None
    if magic != _NPY_MAGIC and not magic.startswith(b"PK"):  # neither an .npy nor a zip archive
        raise UserError(f"{where}: not a valid {path.suffix or 'numpy'} file (truncated or wrong format)")
    if magic != _NPY_MAGIC:
        with _open_archive(path, where) as archive:
            names = archive.namelist()
        if "arr_0.npy" not in names:
            present = ", ".join(name.removesuffix(".npy") for name in names) or "no arrays"
            raise UserError(f"{where}: missing key 'arr_0' (has {present})")
        only = {"arr_0": pattern} if pattern is not None else {}
        return _read_npz(path, where, ["arr_0"], only, name_members=False)["arr_0"]
    try:
        with open(path, "rb") as handle:
            size = os.fstat(handle.fileno()).st_size
            _check_header(handle, size, "", where, pattern, max_bytes())
            handle.seek(0)
            return _read_member(handle, "", where)
    except UserError:
        raise
    except _READ_ERRORS:
        raise UserError(f"{where}: not a valid .npy file (truncated or wrong format)") from None


def _open_archive(path: Path, where: str) -> zipfile.ZipFile:
    try:
        return zipfile.ZipFile(path)
    except _READ_ERRORS:  # NotImplementedError: a zip version or feature zipfile does not read
        if path.is_file() and _starts_with(path, _NPY_MAGIC):
            raise UserError(f"{where}: not a valid .npz file (it holds a single .npy array)") from None
        raise UserError(f"{where}: not a valid .npz file (truncated or wrong format)") from None


def _starts_with(path: Path, magic: bytes) -> bool:
    try:
        with open(path, "rb") as handle:
            return handle.read(len(magic)) == magic
    except OSError:
        return False


def _too_large(where: str, need: str, cap: int) -> str:
    return f"{where}: {need}, more than the {cap} bytes a file may hold ({MAX_BYTES_VARIABLE})"


def _check_header(
    stream: IO[bytes], declared_size: int, label: str, where: str, pattern: Pattern | None, cap: int
) -> int:
    """Parse and check the ``.npy`` header at the stream's position (``label``: the member's name and a
    space, or empty for a file of one array); the array's bytes."""
    try:
        version = np.lib.format.read_magic(stream)
        read = (
            np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        )
        shape, _, dtype = read(stream, max_header_size=10_000)
    except Exception as error:  # numpy parses the untrusted header text: any failure means "not an .npy"
        raise UserError(f"{where}: {label}is not a .npy array ({error.__class__.__name__})") from None
    if dtype.hasobject:
        raise UserError(f"{where}: {label}holds pickled Python objects, which are not allowed")
    if dtype.kind not in ALLOWED_KINDS or dtype.fields is not None or dtype.subdtype is not None:
        raise UserError(f"{where}: {label}has dtype {dtype}, expected numbers or text")
    if dtype.kind in "SU" and dtype.itemsize > MAX_TEXT * (4 if dtype.kind == "U" else 1):
        raise UserError(f"{where}: {label}holds strings of {dtype.itemsize} bytes, longer than {MAX_TEXT}")
    if pattern is not None and (
        len(shape) != len(pattern)
        or any(isinstance(want, int) and size != want for size, want in zip(shape, pattern, strict=True))
    ):
        expected = ", ".join(str(entry) for entry in pattern)
        raise UserError(f"{where}: {label}has shape {list(shape)}, expected [{expected}]")
    count = math.prod(shape)
    if count == 0:
        raise UserError(f"{where}: {label}is empty (shape {list(shape)})")
    nbytes = count * dtype.itemsize
    if nbytes > cap:
        raise UserError(_too_large(where, f"{label}claims shape {list(shape)} ({nbytes} bytes)", cap))
    if nbytes > declared_size:
        raise UserError(
            f"{where}: {label}claims shape {list(shape)}, more data than the file holds (truncated?)"
        )
    return nbytes


def _read_member(stream: IO[bytes], label: str, where: str) -> np.ndarray:
    """Read the checked array; floats must be finite."""
    try:
        array = np.lib.format.read_array(stream, allow_pickle=False)
    except ValueError as error:
        if "Object arrays" in str(error) or "allow_pickle" in str(error):
            raise UserError(f"{where}: {label}holds pickled Python objects, which are not allowed") from None
        raise
    if array.dtype.kind == "f" and not np.isfinite(array).all():
        raise UserError(f"{where}: {label}contains NaN or infinite values")
    return array
