"""The bounded array reader (vigor.arrays): every .npy/.npz the project reads is checked from its zip
directory and headers before any data is decompressed (issue 24, item 1)."""

from __future__ import annotations

import io
import json
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from vigor.arrays import DEFAULT_MAX_BYTES, MAX_BYTES_VARIABLE, read_npz, read_single_array
from vigor.demos.dataset import load_dataset
from vigor.errors import UserError

SHARED = Path(__file__).resolve().parents[2] / "shared"
HUMAN_PLANAR = SHARED / "datasets" / "vigor-human-demos" / "planar_reacher"
#: A member of 1.25 GiB of zeros: above the default cap, and about 5 MB once compressed.
BOMB_BYTES = 5 << 28


def _header(shape: tuple[int, ...], dtype: str = "<f8") -> bytes:
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(buffer, {"descr": dtype, "fortran_order": False, "shape": shape})
    return buffer.getvalue()


def _archive(path: Path, members: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return path


def _bomb(path: Path, *members: str, size: int = BOMB_BYTES) -> Path:
    """An honest archive (header and data agree) whose members unpack to ``size`` bytes of zeros each."""
    chunk = bytes(1 << 24)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as archive:
        for member in members:
            with archive.open(member, "w", force_zip64=True) as handle:
                handle.write(_header((size // 8,)))
                for _ in range(size // len(chunk)):
                    handle.write(chunk)
    return path


@pytest.fixture(scope="module")
def bombs(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("bombs")
    return {
        "dataset": _bomb(folder / "dataset.npz", "contexts.npy"),
        "original": _bomb(folder / "promp_weights.npz", "arr_0.npy"),
        # two members of 640 MiB each: each under the default cap of 1 GiB, 1.25 GiB together
        "pair": _bomb(folder / "pair.npz", "contexts.npy", "trajectories.npy", size=5 << 27),
    }


@pytest.mark.parametrize("kind", ["dataset", "original"])
def test_a_compressed_bomb_is_refused_before_it_is_unpacked(bombs, kind):
    """A few megabytes that unpack to 1.25 GiB: one line, and the reader's peak memory grows by < 50 MB."""
    path = bombs[kind]
    assert path.stat().st_size < 20 << 20
    read = "load_dataset(path)" if kind == "dataset" else "read_array(path)"
    program = (
        "import json, resource, sys; from pathlib import Path\n"
        "from vigor.demos.dataset import load_dataset\n"
        "from vigor.tasks.original_format import read_array\n"
        "from vigor.errors import UserError\n"
        f"path = Path({str(path)!r})\n"
        "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "try:\n"
        f"    {read}\n"
        "    message = None\n"
        "except UserError as error:\n"
        "    message = str(error)\n"
        "after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "print(json.dumps({'message': message, 'grown_kb': after - before}))\n"
    )
    result = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    outcome = json.loads(result.stdout)
    assert outcome["message"] is not None and "\n" not in outcome["message"]
    assert "bytes a file may hold (VIGOR_MAX_ARRAY_BYTES)" in outcome["message"], outcome
    assert outcome["grown_kb"] < 50_000, outcome


@pytest.mark.parametrize(
    ("members", "message"),
    [
        ({"contexts.npy": _header((250_000_000,), "<c16")}, "has dtype complex128, expected numbers or text"),
        ({"source.npy": _header((33_440,), "|S100000")}, "bytes a file may hold"),  # 3.3 GB of byte strings
        ({"source.npy": _header((), "|S100001")}, "longer than 100000"),
        ({"contexts.npy": _header((10, 0, 3))}, "contexts is empty (shape [10, 0, 3])"),
        ({"contexts.npy": _header((4,), "|V8") + bytes(32)}, "has dtype |V8"),
        ({"contexts.npy": _header((4,), "<M8[s]") + bytes(32)}, "has dtype datetime64[s]"),
        ({"contexts.npy": _header((3,)) + np.array([0.0, np.nan, 1.0]).tobytes()}, "contains NaN"),
        ({"contexts.npy": _header((2,)) + bytes(16), "other.npy": b""}, "unknown key 'other'"),
    ],
)
def test_dataset_members_are_refused_by_dtype_size_emptiness_and_values(tmp_path, members, message):
    with pytest.raises(UserError, match=re.escape(message)) as error:
        load_dataset(_archive(tmp_path / "bad.npz", members))
    assert "\n" not in str(error.value)


def _original_folder(root: Path) -> Path:
    """A planar ``promp_fits/`` folder whose files have the shapes the importer reads (5 of 9 contexts with
    3 demonstrations); its weights and rollouts need not agree: the tests below replace one file by a bomb,
    refused when it is read."""
    folder = root / "planar" / "promp_fits"
    folder.mkdir(parents=True)
    np.savez(folder / "promp_weights.npz", np.zeros((5, 3, 25)))
    np.savez(folder / "angles.npz", np.zeros((5, 3, 30, 9)))
    np.save(folder / "contexts.npy", np.zeros((9, 4)))
    return root / "planar"


def _header_only_npz(path: Path, members: dict[str, tuple[tuple[int, ...], str]]) -> Path:
    return _archive(path, {f"{name}.npy": _header(shape, dtype) for name, (shape, dtype) in members.items()})


#: the bad inputs of issue 24's first class, each as the command that met it: (file to write or None, what
#: it holds, the command's arguments, the error's fragment); FOLDER is an original layout holding the file
CLI_BOMBS = {
    "complex-contexts": ("d.npz", {"contexts": ((250_000_000,), "<c16")}, ["--demos"], "complex128"),
    "byte-strings": ("d.npz", {"source": ((33_440,), "|S100000")}, ["--demos"], "bytes a file may hold"),
    "two-members": ("d.npz", "pair", ["--demos"], "its arrays need 1342177280 bytes together"),
    "compressed-dataset": ("d.npz", "dataset", ["--demos"], "bytes a file may hold"),
    "contexts-1e9": ("promp_fits/contexts.npy", ((10**9, 4), "<f8"), ["import"], "claims shape"),
    "weights-1e8": ("promp_fits/promp_weights.npz", {"arr_0": ((10**8, 10, 25), "<f8")}, ["import"],
                    "bytes a file may hold"),
    "compressed-weights": ("promp_fits/promp_weights.npz", "original", ["import"], "promp_weights.npz: "),
    "zero-size-weights": ("promp_fits/promp_weights.npz", {"arr_0": ((0, 10, 25), "<f8")}, ["import"],
                          "empty"),
    "generate-contexts": (None, None, ["generate", "--contexts", "100000000"], "--contexts"),
    "generate-demos": (None, None, ["generate", "--demos", "100000000"], "--demos"),
}  # fmt: skip


@pytest.mark.parametrize("case", CLI_BOMBS.values(), ids=CLI_BOMBS.keys())
def test_the_bombs_are_one_line_from_the_command_line_before_500_mb(tmp_path, bombs, vigor_with_peak, case):
    """Each as ``vigor`` met it (``train --demos``, ``demos import-original``, ``demos generate``): exit
    status 2, one ``error:`` line, under 60 s, and the command's peak memory (start-up included) < 500 MB."""
    file, content, args, fragment = case
    folder = _original_folder(tmp_path / "original")
    if file is not None:
        target = (folder if args == ["import"] else tmp_path) / file
        if isinstance(content, str):  # a compressed bomb of the fixture
            target.write_bytes(bombs[content].read_bytes())
        elif isinstance(content, dict):
            _header_only_npz(target, content)
        else:
            target.write_bytes(_header(*content) + bytes(64))
    command = {
        "--demos": ["train", "planar-reacher", "--demos", str(tmp_path / "d.npz"), "--out", "run"],
        "import": ["demos", "import-original", str(folder), "--task", "planar-reacher", "--out", "out.npz"],
        "generate": ["demos", "generate", "planar-reacher", "--out", "out.npz", *args[1:]],
    }[args[0]]
    code, stderr, seconds, peak_mb = vigor_with_peak(*command, cwd=tmp_path)
    assert code == 2, stderr
    assert stderr.count("\n") == 1 and stderr.startswith("error: "), stderr
    assert fragment in stderr and "Traceback" not in stderr
    assert seconds < 60 and peak_mb < 500, (seconds, peak_mb)
    assert not (tmp_path / "out.npz").exists()


@pytest.mark.parametrize(
    ("shape", "message"),
    [
        ((10**9, 4), "claims shape [1000000000, 4]"),
        ((10**8, 10, 25), "bytes a file may hold"),
        ((0, 50), "empty"),
    ],
)
def test_an_original_file_is_refused_from_its_header(tmp_path, shape, message):
    """``demos import-original`` reads `.npy` headers claiming billions of elements, or none."""
    path = tmp_path / "weights.npy"
    path.write_bytes(_header(shape) + bytes(64))
    from vigor.tasks.original_format import read_array

    with pytest.raises(UserError, match=re.escape(message)) as error:
        read_array(path)
    assert str(error.value).startswith(f"{path}: ") and "\n" not in str(error.value)


def test_the_cap_holds_for_the_members_together(tmp_path, monkeypatch):
    monkeypatch.setenv(MAX_BYTES_VARIABLE, str(1_000_000))
    half = _header((75_000,)) + bytes(600_000)  # 600 kB each, 1.2 MB together
    path = _archive(tmp_path / "two.npz", {"a.npy": half, "b.npy": half})
    with pytest.raises(UserError, match="its arrays need 1200000 bytes together, more than the 1000000"):
        read_npz(path, str(path))
    monkeypatch.setenv(MAX_BYTES_VARIABLE, str(2_000_000))
    assert set(read_npz(path, str(path))) == {"a", "b"}


@pytest.mark.parametrize("value", ["0", "-5", "lots", "1e9"])
def test_a_bad_cap_setting_is_one_line(tmp_path, monkeypatch, value):
    path = tmp_path / "a.npy"
    np.save(path, np.ones(3))
    monkeypatch.setenv(MAX_BYTES_VARIABLE, value)
    with pytest.raises(UserError, match=f"{MAX_BYTES_VARIABLE}: expected a positive number of bytes"):
        read_single_array(path, str(path))


def test_generate_refuses_a_dataset_larger_than_its_reader_takes(tmp_path):
    env = {**os.environ, MAX_BYTES_VARIABLE: "100000"}
    command = [sys.executable, "-m", "vigor", "demos", "generate", "planar-reacher", "--out", "d.npz"]
    result = subprocess.run(
        [*command, "--contexts", "10", "--demo-contexts", "10", "--demos", "10"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    assert result.stderr.startswith("error: --demo-contexts 10 x --demos 10: the dataset would need ")
    assert result.stderr.count("\n") == 1 and not (tmp_path / "d.npz").exists()


@pytest.mark.skipif(not HUMAN_PLANAR.is_dir(), reason="needs ../shared/datasets (the paper's human data)")
def test_the_default_cap_takes_the_human_data_a_hundred_times_over():
    unpacked = 0
    for file in HUMAN_PLANAR.rglob("*.np[yz]"):
        if file.suffix == ".npz":
            with zipfile.ZipFile(file) as archive:
                unpacked += sum(info.file_size for info in archive.infolist())
        else:
            unpacked += file.stat().st_size
    assert unpacked > 0 and 100 * unpacked < DEFAULT_MAX_BYTES


arrays = hnp.arrays(
    dtype=st.sampled_from([np.float64, np.float32, np.int64, np.uint8, np.bool_]),
    shape=hnp.array_shapes(min_dims=0, max_dims=3, min_side=1, max_side=5),
    elements={"allow_nan": False, "allow_infinity": False},
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(members=st.dictionaries(st.from_regex(r"[a-z]{1,6}", fullmatch=True), arrays, min_size=1, max_size=3))
def test_what_numpy_writes_reads_back_unchanged(tmp_path, members):
    path = tmp_path / "round.npz"
    np.savez_compressed(path, **members)
    read = read_npz(path, str(path))
    assert set(read) == set(members)
    for key, array in members.items():
        assert read[key].dtype == array.dtype and np.array_equal(read[key], array)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.integers(min_value=0, max_value=2000), flip=st.integers(min_value=0, max_value=2000))
def test_a_truncated_or_damaged_archive_is_one_line(tmp_path, cut, flip):
    path = tmp_path / "damaged.npz"
    np.savez_compressed(path, a=np.arange(50.0), b=np.ones((4, 5)))
    data = bytearray(path.read_bytes())
    data[flip % len(data)] ^= 0xFF
    path.write_bytes(bytes(data[: max(1, len(data) - cut)]))
    try:
        read = read_npz(path, str(path))
    except UserError as error:
        assert "\n" not in str(error) and str(error).startswith(str(path))
    else:  # a flip in a part no reader checks (a timestamp, a comment): the arrays are still intact
        assert np.array_equal(read["a"], np.arange(50.0)) and np.array_equal(read["b"], np.ones((4, 5)))
