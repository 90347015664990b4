"""What a run directory survives: crafted checkpoints, signals, a full disk, concurrent starts, damaged
tables and mismatched files; and datasets checked before they are unpacked."""

from __future__ import annotations

import errno
import io
import json
import os
import re
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from vigor.cli import app
from vigor.demos.dataset import load_dataset
from vigor.errors import UserError
from vigor.files import file_mode, write_atomically
from vigor.runner import resolve_config, train
from vigor.runs import RunDirectory, framed_checkpoint

SMALL = [
    "policy.samples_per_component=400", "evaluation.samples_per_component=10", "data.num_train_contexts=3",
    "data.num_test_contexts=2", "policy.num_components=2", "discriminator.num_discriminators=2",
    "discriminator.max_epochs=5",
]  # fmt: skip
SET = [item for assignment in SMALL for item in ("--set", assignment)]


COMMANDS = {"evaluate": ["evaluate"], "resume": ["train", "--resume"], "plot": ["plot"]}


def vigor(*args: str, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "vigor.cli", *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, env={**os.environ, "OMP_NUM_THREADS": "1"},
    )  # fmt: skip


def one_line(text: str) -> str:
    """The one message line of ``text``, ignoring the progress bar's line (a run that had started)."""
    lines = [line for line in text.splitlines() if line.strip() and "test success" not in line]
    assert len(lines) == 1, text
    return lines[0]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "done"
    train(resolve_config("planar-reacher", "vigor", overrides=SMALL, iterations=2), out)
    return out


# ------------------------------------------------------------------------------------------ checkpoints
class _Payload:
    """Unpickling this runs a shell command (the attack a weights_only load refuses)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_flipped_byte_anywhere_in_a_checkpoint_is_refused(tmp_path, finished_run):
    """torch keeps no checksum (a flipped byte in a tensor loads silently); the digest header does: 100
    random offsets, header and payload alike, each refused in one line naming the file."""
    run = RunDirectory(tmp_path / "run")
    subprocess.run(["cp", "-r", str(finished_run), str(run.path)], check=True)
    file = run.path / "checkpoints" / "state.pt"
    original = file.read_bytes()
    rng = np.random.default_rng(0)
    offsets = [0, 30, len(original) - 1, *rng.integers(0, len(original), 97).tolist()]
    for offset in offsets:
        damaged = bytearray(original)
        damaged[offset] ^= 1 << int(rng.integers(8))
        file.write_bytes(bytes(damaged))
        with pytest.raises(UserError, match="state.pt: damaged checkpoint"):
            run.load_checkpoint()
    file.write_bytes(original)
    assert run.load_checkpoint()["iteration"] == 2


@pytest.mark.parametrize("command", list(COMMANDS))
def test_a_flipped_byte_is_one_line_in_every_command(tmp_path, finished_run, command):
    """The commands that loaded it silently with exit status 0 (issue 24): evaluate, plot and resume."""
    run = tmp_path / "run"
    subprocess.run(["cp", "-r", str(finished_run), str(run)], check=True)
    file = run / "checkpoints" / "state.pt"
    damaged = bytearray(file.read_bytes())
    damaged[len(damaged) // 2] ^= 0x10  # inside a tensor's data
    file.write_bytes(bytes(damaged))
    result = CliRunner().invoke(app, [*COMMANDS[command], str(run)])
    assert result.exit_code == 2, result.output
    assert "state.pt: damaged checkpoint (its sha256 digest does not match" in one_line(result.output)


@pytest.mark.parametrize("command", ["evaluate", "resume"])
def test_a_plain_pickle_checkpoint_is_one_line_without_torchs_warning(tmp_path, finished_run, command):
    """A plain pickle behind a valid digest reaches torch's weights-only unpickler, which warns in two lines
    about its pickle protocol before refusing it; stderr holds the one error line alone (a child process:
    pytest would catch the warning itself)."""
    import pickle

    run = tmp_path / "run"
    subprocess.run(["cp", "-r", str(finished_run), str(run)], check=True)
    payload = pickle.dumps({"iteration": 2, "policies": {"means": [0.0, 1.0]}})
    (run / "checkpoints" / "state.pt").write_bytes(framed_checkpoint(payload))
    process = vigor(*COMMANDS[command], str(run), cwd=tmp_path)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 2, stderr
    assert stderr.count("\n") == 1 and stderr.startswith("error: ") and "state.pt: holds objects" in stderr


@pytest.mark.parametrize(
    ("change", "problem"),
    [
        ("nan", "holds NaN or infinite values"),
        ("iteration=abc", "iteration 'abc' is no non-negative integer"),
        ("iteration=-5", "iteration -5 is no non-negative integer"),
        ("chols=0", "chols: a covariance factor has a diagonal entry <= 0"),
        ("chols=upper", "chols: a covariance factor is not lower triangular"),
    ],
)
@pytest.mark.parametrize("command", ["evaluate", "resume", "plot"])
def test_a_checkpoint_with_a_valid_digest_but_nonsense_values_is_refused(
    tmp_path, finished_run, change, problem, command
):  # noqa: E501
    run = tmp_path / "run"
    subprocess.run(["cp", "-r", str(finished_run), str(run)], check=True)
    state = RunDirectory(run).load_checkpoint()
    if change == "nan":
        for key, value in state["policies"].items():
            if torch.is_tensor(value) and value.is_floating_point():
                state["policies"][key] = torch.full_like(value, float("nan"))
    elif change.startswith("chols"):  # finite, but no Cholesky factor: the update would fail on it
        chols = state["policies"]["chols"]
        state["policies"]["chols"] = torch.zeros_like(chols) if change == "chols=0" else chols + chols.mT
    else:
        state["iteration"] = int(change.split("=")[1]) if change.endswith("5") else change.split("=")[1]
    buffer = io.BytesIO()
    torch.save(state, buffer)
    (run / "checkpoints" / "state.pt").write_bytes(framed_checkpoint(buffer.getvalue()))
    args = {"evaluate": ["evaluate", str(run)], "resume": ["train", "--resume", str(run)],
            "plot": ["plot", str(run)]}[command]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, result.output
    assert "state.pt: damaged checkpoint" in one_line(result.output) and problem in result.output


@pytest.mark.parametrize("command", ["evaluate", "resume"])
def test_a_crafted_checkpoint_is_refused_and_its_code_never_runs(tmp_path, finished_run, command):
    run = tmp_path / "run"
    subprocess.run(["cp", "-r", str(finished_run), str(run)], check=True)
    marker = tmp_path / "pwned"
    state = RunDirectory(run).load_checkpoint()
    state["generator"] = _Payload(marker)
    buffer = io.BytesIO()
    torch.save(state, buffer)  # pickles the payload's os.system call; with a valid digest, so that the
    # weights-only unpickler is what refuses it
    (run / "checkpoints" / "state.pt").write_bytes(framed_checkpoint(buffer.getvalue()))
    args = ["evaluate", str(run)] if command == "evaluate" else ["train", "--resume", str(run)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2
    assert "state.pt" in one_line(result.output)
    assert not marker.exists()


def test_checkpoint_of_another_run_is_refused(tmp_path, finished_run):
    run = tmp_path / "run"
    subprocess.run(["cp", "-r", str(finished_run), str(run)], check=True)
    config = (run / "config.yaml").read_text().replace("num_components: 2", "num_components: 3")
    (run / "config.yaml").write_text(config)
    for args in (["evaluate", str(run)], ["plot", str(run)], ["train", "--resume", str(run)]):
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 2
        assert "policy.num_components=2, config.yaml says 3" in one_line(result.output)


# ------------------------------------------------------------------------------------------ tables
@pytest.mark.parametrize(
    ("damage", "outcome"),
    [
        (lambda text: text + "2,0.51,0.6", "resumes"),  # a row cut off mid-write after the checkpoint
        (lambda text: text[: text.rindex("\n", 0, -1) + 20], "missing"),  # a checkpointed row cut
        (lambda text: text[:30], "missing"),  # cut inside the header
        (lambda text: "", "missing"),  # emptied
        (lambda text: text.replace(",", ";", 40), "damaged"),  # a mangled header
    ],
)
def test_damaged_metrics_are_repaired_or_refused_in_one_line(tmp_path, finished_run, damage, outcome):
    run = tmp_path / "run"
    subprocess.run(["cp", "-r", str(finished_run), str(run)], check=True)
    (run / "summary.json").unlink()
    metrics = run / "metrics.csv"
    metrics.write_text(damage(metrics.read_text()))
    result = CliRunner().invoke(app, ["train", "--resume", str(run)])
    if outcome == "resumes":
        assert result.exit_code == 0, result.output
        assert len(RunDirectory(run).read_rows()) == 2 and (run / "summary.json").is_file()
    else:
        assert result.exit_code == 2
        assert "metrics.csv" in one_line(result.output) and outcome in result.output


def test_resume_without_a_checkpoint_says_so(tmp_path):
    config = resolve_config("planar-reacher", "vigor", overrides=SMALL, iterations=1)
    RunDirectory(tmp_path / "run").write_config(config)
    result = CliRunner().invoke(app, ["train", "--resume", str(tmp_path / "run")])
    assert result.exit_code == 0, result.output
    assert "has no checkpoint yet" in result.output


# ------------------------------------------------------------------------------------------ signals
@pytest.mark.parametrize("number", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_at_a_safe_point_and_the_run_resumes(tmp_path, number):
    out = tmp_path / "run"
    process = vigor("train", "planar-reacher", "--iterations", "40", "--out", str(out), *SET, cwd=tmp_path)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(RunDirectory(out).read_rows()) < 2:
        time.sleep(0.2)
    process.send_signal(number)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 128 + number, stderr
    line = one_line(stderr)
    assert line.startswith("stopped:") and signal.Signals(number).name in line
    assert f"vigor train --resume {out}" in line
    run = RunDirectory(out)
    rows, checkpoint = run.read_rows(), run.load_checkpoint()
    assert 2 <= len(rows) < 40 and checkpoint["iteration"] == len(rows)  # rows and checkpoint agree
    resumed = vigor("train", "--resume", str(out), cwd=tmp_path)
    _, stderr = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, stderr
    assert [int(r["iteration"]) for r in run.read_rows()] == list(range(40))


# ------------------------------------------------------------------------------------------ disk, locks
def test_a_full_disk_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    config = resolve_config("planar-reacher", "vigor", overrides=SMALL, iterations=4)
    out = tmp_path / "run"
    calls = {"checkpoints": 0}

    class FullDisk:
        """A file whose writes stop after 100 bytes with ENOSPC, as on a full disk."""

        def __init__(self, handle) -> None:
            self.handle = handle

        def __enter__(self):
            return self

        def __exit__(self, *exc) -> None:
            self.handle.close()

        def write(self, data) -> int:
            self.handle.write(bytes(data)[:100])
            raise OSError(errno.ENOSPC, "No space left on device")

    def open_on_full_disk(file, mode="r", *args, **kwargs):
        handle = open(file, mode, *args, **kwargs)
        if Path(file).name.startswith(".state.pt.") and str(file).endswith(".tmp"):
            calls["checkpoints"] += 1
            if calls["checkpoints"] == 3:  # the third checkpoint finds the disk full
                return FullDisk(handle)
        return handle

    monkeypatch.setattr("vigor.files.open", open_on_full_disk, raising=False)
    with pytest.raises(UserError) as error:
        train(config, out)
    assert "no space left on device" in str(error.value) and "\n" not in str(error.value)
    monkeypatch.undo()
    assert RunDirectory(out).load_checkpoint()["iteration"] == 2  # the previous checkpoint, intact
    result = CliRunner().invoke(app, ["train", "--resume", str(out)])
    assert result.exit_code == 0, result.output
    assert [int(r["iteration"]) for r in RunDirectory(out).read_rows()] == [0, 1, 2, 3]


def test_writes_report_enospc_in_one_line(tmp_path, monkeypatch):
    run = RunDirectory(tmp_path)

    def no_space(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", no_space)
    for write in (
        lambda: run.save_checkpoint({"x": 1}),
        lambda: run.append_row("metrics.csv", {"iteration": 0}),
    ):
        with pytest.raises(UserError, match="no space left on device") as error:
            write()
        assert "\n" not in str(error.value) and "resume" in str(error.value)
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary file left behind


def test_two_runs_on_one_directory_the_second_refuses(tmp_path):
    args = ("train", "planar-reacher", "--iterations", "3", "--out", str(tmp_path / "run"), *SET)
    first, second = vigor(*args, cwd=tmp_path), vigor(*args, cwd=tmp_path)
    results = [(p.wait(timeout=300), p.stderr.read()) for p in (first, second)]
    codes = sorted(code for code, _ in results)
    assert codes == [0, 2], results
    refused = next(err for code, err in results if code == 2)
    assert "another vigor process" in one_line(refused) or "already holds a run" in one_line(refused)
    rows = RunDirectory(tmp_path / "run").read_rows()
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2]


# ------------------------------------------------------------------------------------------ datasets
def _npz_with(path: Path, members: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w") as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return path


def _npy_header(shape: tuple[int, ...], dtype: str = "<f8") -> bytes:
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(buffer, {"descr": dtype, "fortran_order": False, "shape": shape})
    return buffer.getvalue()


def test_an_archive_of_a_zip_version_zipfile_cannot_read_is_one_line(tmp_path):
    """A fuzz find: a central directory claiming zip version 10.9 made zipfile raise NotImplementedError."""
    path = _npz_with(tmp_path / "v.npz", {"contexts.npy": _npy_header((1,)) + b"\0" * 8})
    data = bytearray(path.read_bytes())
    entry = data.index(b"PK\x01\x02")  # the central directory entry; its extract version at +6
    data[entry + 6 : entry + 8] = (109).to_bytes(2, "little")
    path.write_bytes(bytes(data))
    with pytest.raises(UserError, match="not a valid .npz file") as error:
        load_dataset(path)
    assert "\n" not in str(error.value)


@pytest.mark.parametrize(
    ("members", "message"),
    [
        ({"contexts.npy": _npy_header((10**13,)) + b"\0" * 64}, "bytes a file may hold"),
        ({"contexts.npy": _npy_header((1000, 4)) + b"\0" * 64}, "more data than the file holds"),
        ({"contexts.npy": b"just some bytes, not an array"}, "contexts is not a .npy array"),
        (
            {"contexts.npy": b"\x93NUMPY\x01\x00\x0a\x00{'descr': ("},
            "contexts is not a .npy array",
        ),  # fuzz find
        ({"payload.npy": b"\0" * 10}, "unknown key 'payload'"),
        ({"contexts.npy": _npy_header((3,), "|O") + b"\0" * 64}, "pickled Python objects"),
    ],
)
def test_dataset_members_are_checked_before_they_are_read(tmp_path, members, message):
    with pytest.raises(UserError, match=message) as error:
        load_dataset(_npz_with(tmp_path / "bad.npz", members))
    assert "\n" not in str(error.value)


def test_summary_is_written_atomically(finished_run):
    assert json.loads((finished_run / "summary.json").read_text())["iterations"] == 2
    assert not list(finished_run.glob(".*.tmp"))
    for name in ("summary.json", "config.yaml", "metrics.csv", "checkpoints/state.pt"):
        assert (finished_run / name).stat().st_mode & 0o777 == file_mode(), name  # not a temporary's 0600


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o077])
def test_an_atomic_write_gets_the_mode_of_the_umask_and_leaves_no_temporary_file(tmp_path, umask):
    previous = os.umask(umask)
    try:
        assert file_mode() == 0o666 & ~umask
        write_atomically(tmp_path / "new", b"one")
        write_atomically(tmp_path / "new", b"two")
        with pytest.raises(OSError):
            write_atomically(tmp_path / "missing-folder" / "file", b"three")
    finally:
        os.umask(previous)
    assert (tmp_path / "new").read_bytes() == b"two"
    assert (tmp_path / "new").stat().st_mode & 0o777 == 0o666 & ~umask
    assert [p.name for p in tmp_path.iterdir()] == ["new"]


# ------------------------------------------------------------------------------------------ settings
BAD_SETTINGS = (
    "policy.num_components=0", "evaluation.every=0", "data.num_train_contexts=0",
    "data.demos_per_context=0", "evaluation.samples_per_component=0",
    "policy.samples_per_component=100000000", "policy.kl_bound=0", "policy.kl_bound=-1",
    "policy.kl_bound=nan", "policy.kl_bound=.inf", "discriminator.learning_rate=-1",
    "discriminator.dropout=1.5", "policy.samples_per_component=1", "method=drex",
    "discriminator.layers=0", "discriminator.channels=0", "discriminator.num_discriminators=0",
    "discriminator.batch_size=0", "discriminator.kernel_size=0", "discriminator.validation_split=1.0",
    "discriminator.architecture=transformer", "discriminator.reward_precision=float16",
)  # fmt: skip
REFUSED = [
    ["--iterations", "0"],
    ["--iterations", "-1"],
    ["--seed", "-1"],
    *(["--set", s] for s in BAD_SETTINGS),
]


@pytest.mark.parametrize("args", REFUSED, ids=lambda args: args[-1])
def test_bad_settings_end_in_one_line_before_any_progress(tmp_path, args):
    result = CliRunner().invoke(app, ["train", "planar-reacher", "--out", str(tmp_path / "run"), *args])
    assert result.exit_code == 2, result.output
    assert one_line(result.output).startswith("error: ") and "test success" not in result.output  # no bar
    assert not (tmp_path / "run" / "metrics.csv").exists()


@pytest.mark.parametrize(
    "args",
    [
        ["panda-reacher", "--set", "policy.samples_per_component=100000"],
        ["planar-reacher", "--method", "bc-t", "--set", "bc.width=65536"],  # 13 G parameters
        ["planar-reacher", "--method", "gail", "--set", "gail.num_envs=4096", "--set", "gail.n_steps=100000"],
    ],
    ids=["vigor", "bc-t", "gail"],
)
def test_a_run_too_large_for_the_machine_is_refused(tmp_path, args):
    result = CliRunner().invoke(app, ["train", *args, "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "GiB it may use (--max-memory, default 80% of the memory available)" in one_line(result.output)


@pytest.mark.parametrize(
    ("args", "env", "problem"),
    [
        (["--max-memory", "0.05"], {}, "more than the 0.0 GiB it may use"),  # the interpreter alone is more
        (["--max-memory", "-1"], {}, "--max-memory: -1.0 GiB; give a positive number"),
        ([], {"VIGOR_MAX_MEMORY_GIB": "0.05"}, "more than the 0.0 GiB it may use"),
        ([], {"VIGOR_MAX_MEMORY_GIB": "lots"}, "VIGOR_MAX_MEMORY_GIB: expected a number of GiB"),
    ],
)
def test_max_memory_refuses_a_run_before_it_starts(tmp_path, monkeypatch, args, env, problem):
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    result = CliRunner().invoke(app, ["train", "planar-reacher", *args, "--out", str(tmp_path / "run"), *SET])
    assert result.exit_code == 2, result.output
    assert one_line(result.output).startswith("error: ") and problem in result.output
    assert not (tmp_path / "run" / "metrics.csv").exists()


def test_a_run_whose_peak_passes_its_limit_stops_with_its_checkpoint(tmp_path):
    """The limit holds during the run too: past it, the run ends after the iteration's checkpoint, in one
    line, and resumes with a larger limit."""
    from vigor.methods import method_class
    from vigor.methods.driver import train as run_method
    from vigor.runner import prepare

    config = resolve_config("planar-reacher", "vigor", overrides=SMALL, iterations=3)
    run = RunDirectory(tmp_path / "run")
    run.write_config(config)
    method = method_class("vigor")(config, *prepare(config))
    over = r"used \d+\.\d+ GiB by iteration 0, more than the 0\.00 GiB"
    with pytest.raises(UserError, match=over) as error:
        run_method(method, run, memory_limit=1)
    assert "\n" not in str(error.value) and "--resume" in str(error.value)
    assert [int(row["iteration"]) for row in run.read_rows()] == [0]
    summary = train(config, run, resume=True)
    assert summary["iterations"] == 3


#: what a damaged table field holds
DAMAGES = {"word": "abc", "long-field": "1" * 200_000, "carriage-return": "1\r2"}


def _with_damaged_field(finished_run: Path, tmp_path: Path, table: str, column: int, damage: str) -> Path:
    """A copy of ``finished_run`` whose ``table`` holds ``DAMAGES[damage]`` in ``column`` of its first row."""
    run = tmp_path / "run"
    subprocess.run(["cp", "-r", str(finished_run), str(run)], check=True)
    file = run / table
    lines = file.read_text().splitlines()
    fields = lines[1].split(",")
    fields[column] = DAMAGES[damage]
    lines[1] = ",".join(fields)
    file.write_text("\n".join(lines) + "\n")
    return run


@pytest.mark.parametrize("damage", DAMAGES)
@pytest.mark.parametrize("command", ["resume", "plot"])
def test_a_damaged_metrics_table_is_one_line_before_any_work(tmp_path, finished_run, damage, command):
    run = _with_damaged_field(finished_run, tmp_path, "metrics.csv", 2, damage)
    args = ["train", "--resume", str(run), "--iterations", "3"] if command == "resume" else ["plot", str(run)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, result.output
    assert "metrics.csv" in one_line(result.output)
    assert RunDirectory(run).load_checkpoint()["iteration"] == 2  # refused before training an iteration


def _resumed_with_progress_at_every_call(run: Path, iterations: int, cwd: Path) -> str:
    """``vigor train --resume RUN`` reporting progress at every call (an interval of 0 s) that must fail in
    one ``error:`` line; returns its stderr."""
    result = subprocess.run(
        [sys.executable, "-m", "vigor.cli", "train", "--resume", str(run), "--iterations", str(iterations)],
        capture_output=True, text=True, timeout=60, cwd=cwd,
        env={**os.environ, "OMP_NUM_THREADS": "1", "VIGOR_PROGRESS_INTERVAL_S": "0"},
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and result.stderr.startswith("error: "), result.stderr
    return result.stderr


@pytest.mark.parametrize("damage", DAMAGES)
def test_a_damaged_timings_table_is_one_line_before_any_progress(tmp_path, finished_run, damage):
    """It printed the progress report before its error line (issue 24): with a report at every call (an
    interval of 0 s), stderr holds the error line alone, and no iteration was trained."""
    run = _with_damaged_field(finished_run, tmp_path, "timings.csv", 1, damage)
    stderr = _resumed_with_progress_at_every_call(run, 3, tmp_path)
    assert "timings.csv" in stderr and "progress" not in stderr
    assert RunDirectory(run).load_checkpoint()["iteration"] == 2


#: an EM+D-REX run of seconds (reward learning of a few epochs)
TINY_DREX = [
    "data.num_train_contexts=3", "data.num_test_contexts=2", "policy.num_components=2",
    "policy.samples_per_component=352", "evaluation.samples_per_component=8", "drex.num_samples=600",
    "discriminator.num_discriminators=2", "discriminator.channels=8", "discriminator.max_epochs=4",
    "discriminator.warmup=0", "discriminator.patience=2",
]  # fmt: skip


def test_a_damaged_table_of_a_method_is_one_line_before_any_progress(tmp_path):
    """A method's own table (EM+D-REX's reward_learning.csv, declared in ``Method.tables``) is checked with
    metrics.csv and timings.csv before the run starts, not when the method first reads it."""
    run = tmp_path / "run"
    train(resolve_config("planar-reacher", "drex", overrides=TINY_DREX, iterations=1), run)
    table = run / "reward_learning.csv"
    lines = table.read_text().splitlines()
    lines[1] = lines[1].replace(",", ",abc", 1)
    table.write_text("\n".join(lines) + "\n")
    assert "reward_learning.csv" in _resumed_with_progress_at_every_call(run, 2, tmp_path)
    assert RunDirectory(run).load_checkpoint()["iteration"] == 1


#: settings inside the declared ranges that passed the memory check and grew past 3.6 GB (issue 24; the
#: evaluation's samples reached 23 GB on a 23 GB machine before it was killed)
GROWN = {
    "num-components": ["--set", "policy.num_components=256"],
    "evaluation-samples": ["--set", "evaluation.samples_per_component=100000"],
    "channels": ["--set", "discriminator.channels=4096"],
    "bc-width": ["--method", "bc-t", "--set", "bc.width=65536"],
    "noisy-replays": ["--method", "bc-s", "--set", "bc.noisy_replays=10000", "--set", "bc.noise_std=0.1"],
}


@pytest.mark.parametrize("args", GROWN.values(), ids=GROWN.keys())
def test_a_run_the_estimate_missed_is_refused_under_a_limit(tmp_path, vigor_with_peak, args):
    """Under a limit of 1.5 GiB each is refused before it starts: one line, well under the limit itself."""
    code, stderr, seconds, peak_mb = vigor_with_peak(
        "train", "planar-reacher", *args, "--max-memory", "1.5", "--out", "run", cwd=tmp_path
    )
    assert code == 2, stderr
    assert stderr.count("\n") == 1 and stderr.startswith("error: ") and "Traceback" not in stderr
    assert "more than the 1.5 GiB it may use" in stderr
    assert seconds < 60 and peak_mb < 1500, (seconds, peak_mb)
    assert not (tmp_path / "run" / "metrics.csv").exists()


def test_summary_json_stays_json_when_a_metric_is_not_finite(tmp_path):
    """A diverged metric is ``null`` in summary.json with its path under ``non_finite``, never the
    ``NaN``/``Infinity`` tokens that JSON does not have."""
    run = RunDirectory(tmp_path / "run")
    run.path.mkdir()
    summary = {"test": {"success_rate": 0.5, "total_reward": float("-inf"), "per": [1.0, np.float32("nan")]},
               "iterations": np.int64(3), "wall_time_s": np.float64(2.5)}  # fmt: skip
    run.write_summary(summary)
    text = (run.path / "summary.json").read_text()
    strict = json.loads(text, parse_constant=lambda name: pytest.fail(f"{name} in summary.json"))
    assert strict["test"] == {"success_rate": 0.5, "total_reward": None, "per": [1.0, None]}
    assert strict["non_finite"] == ["test.total_reward", "test.per[1]"]
    assert strict["iterations"] == 3 and strict["wall_time_s"] == 2.5
    assert run.read_summary() == strict


@pytest.mark.parametrize(
    ("text", "problem"),
    [("[1, 2]", "a JSON list, not a mapping"), ('{"test": NaN}', "not JSON"), ("{", "not JSON"),
     ('"done"', "a JSON str, not a mapping"), ("[" * 100_000, "not JSON")],
)  # fmt: skip
def test_a_damaged_summary_is_refused_in_one_line(tmp_path, text, problem):
    run = RunDirectory(tmp_path / "run")
    run.path.mkdir()
    (run.path / "summary.json").write_text(text)
    with pytest.raises(UserError, match=re.escape(problem)) as error:
        run.read_summary()
    assert "summary.json" in str(error.value) and "\n" not in str(error.value)


def test_an_unreadable_summary_is_one_line(tmp_path, monkeypatch):
    """No permission to read it (root reads anything, so the read is made to fail as it would)."""
    run = RunDirectory(tmp_path / "run")
    run.path.mkdir()
    (run.path / "summary.json").write_text("{}")

    def refuse(self, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "read_text", refuse)
    with pytest.raises(UserError, match="summary.json: cannot read \\(Permission denied\\)"):
        run.read_summary()
