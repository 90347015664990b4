"""Sweep specs and sweep directories (issue 24, item 4): a spec outside its schema is one line naming the file
and the field; a spec of 10,000 runs lists and reports them without a config per run, one above the cap is
refused before any run is made; `reproduce` refuses a missing or empty `--sweep-dir`; a damaged run is
`damaged` in `vigor sweep status`, never done, and `reproduce` refuses a damaged result.

Each refusal: exit status 2, one `error:` line naming the spec (or file), no traceback. Timings belong in
BENCHMARKS.md; the timeouts here only catch a hang.
"""

from __future__ import annotations

import csv
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from vigor.cli import app
from vigor.errors import UserError
from vigor.experiments import records
from vigor.experiments import spec as specs
from vigor.experiments import sweep as sweeps
from vigor.experiments.spec import MAX_RUNS, load_spec
from vigor.runs import RunDirectory

#: A grid every case starts from: one task, one method, two seeds.
GRID = {"tasks": ["planar-reacher"], "methods": ["bc-t"], "seeds": [0, 1]}


def write_spec(folder: Path, top: dict | None = None, grid: dict | None = None) -> Path:
    values = {"name": "small", "out": str(folder / "out"), "grids": [{**GRID, **(grid or {})}], **(top or {})}
    path = folder / "spec.yaml"
    path.write_text(yaml.safe_dump(values, sort_keys=False))
    return path


def vigor_cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "vigor", *args], capture_output=True, text=True, timeout=timeout
    )


def assert_one_line_error(code: int, stderr: str, *fragments: str) -> str:
    assert code == 2, stderr
    assert "Traceback" not in stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


def invoke(*args: str) -> tuple[int, str]:
    """``(exit status, stdout and stderr)`` of ``vigor ARGS`` in this process (no traceback allowed)."""
    result = CliRunner().invoke(app, list(args))
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return result.exit_code, result.output


# ------------------------------------------------------------------------------------------ the schema
BAD_SPECS = {
    "seeds from text": ({}, {"seeds": {"from": "a", "to": 3}}, "seeds.from"),
    "seeds from a list": ({}, {"seeds": {"from": [1], "to": 3}}, "seeds.from"),
    "seeds to a fraction": ({}, {"seeds": {"from": 0, "to": 2.5}}, "seeds.to"),
    "a fractional seed": ({}, {"seeds": [0, 1.5]}, "seeds"),
    "a whole float seed": ({}, {"seeds": [2.0]}, "seeds"),
    "a boolean seed": ({}, {"seeds": [True]}, "seeds"),
    "a negative seed": ({}, {"seeds": [-1]}, "seeds"),
    "a seed above 2^32 - 1": ({}, {"seeds": [2**32]}, "seeds"),
    "a backwards range": ({}, {"seeds": {"from": 3, "to": 1}}, "seeds"),
    "a range without to": ({}, {"seeds": {"from": 0}}, "seeds"),
    "out null": ({"out": None}, {}, "out"),
    "out a list": ({"out": ["a", "b"]}, {}, "out"),
    "out empty": ({"out": ""}, {}, "out"),
    "demos of an unknown task": ({}, {"demos": {"no-such-task": "x.npz"}}, "demos"),
    "demos of a task not in the grid": ({}, {"demos": {"panda-reacher": "x.npz"}}, "demos"),
    "demos file null": ({}, {"demos": {"planar-reacher": None}}, "demos.planar-reacher"),
    "demos a number": ({}, {"demos": 5}, "demos"),
    "a name with a slash": ({"name": "a/b"}, {}, "name"),
    "a name ending in a newline": ({"name": "small\n"}, {}, "name"),
    "a variant ending in a newline": ({}, {"variants": {"default\n": []}}, "variants"),
    "a variant named ..": ({}, {"variants": {"..": []}}, "variants"),
    "a variant named by a number": ({}, {"variants": {1: []}}, "variants"),
    "a variant of no overrides": ({}, {"variants": {"v": None}}, "variants.v"),
    "a task with a space": ({}, {"tasks": ["planar reacher"]}, "tasks"),
    "set as text": ({"set": "iterations=3"}, {}, "set"),
    "a Slurm partition list": ({"slurm": {"partition": ["a"]}}, {}, "slurm.partition"),
    "a numeric description": ({"description": 5}, {}, "description"),
    "an unknown numeric key": ({1: "x"}, {}, "unknown key 1"),
    "more runs than the cap": (
        {},
        {"methods": ["vigor", "bc-t"], "seeds": {"from": 0, "to": MAX_RUNS // 2}},
        f"{MAX_RUNS + 2} runs, more than the {MAX_RUNS}",
    ),
    "ten million runs": ({}, {"seeds": {"from": 0, "to": 9_999_999}}, "10000000 runs"),
}


@pytest.mark.parametrize(("top", "grid", "field"), BAD_SPECS.values(), ids=BAD_SPECS.keys())
def test_a_spec_outside_the_schema_is_one_line_naming_the_file_and_the_field(tmp_path, top, grid, field):
    path = write_spec(tmp_path, top, grid)
    for args in (("sweep", str(path), "--dry-run"), ("sweep", "status", str(path))):
        result = vigor_cli(*args)
        assert_one_line_error(result.returncode, result.stderr, str(path), field)
    with pytest.raises(UserError, match="^" + str(path)):
        load_spec(path, resolve=False)
    assert not (tmp_path / "out").exists()


def test_the_run_count_is_checked_before_any_run_is_made(tmp_path, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("expanded a spec above the cap")

    monkeypatch.setattr(specs, "expand", refuse)
    path = write_spec(tmp_path, grid={"seeds": {"from": 0, "to": 2**32 - 1}})
    with pytest.raises(UserError, match=f"4294967296 runs, more than the {MAX_RUNS}"):
        load_spec(path)


def test_the_schema_keeps_what_it_checks(tmp_path):
    path = write_spec(tmp_path, grid={"seeds": {"from": 3, "to": 5}, "demos": {"planar-reacher": "d.npz"}})
    spec = load_spec(path, resolve=False)
    assert [run.seed for run in spec.runs] == [3, 4, 5]
    assert {run.demos for run in spec.runs} == {str((tmp_path / "d.npz").resolve())}


# ------------------------------------------------------------------------------------------ scale
def test_a_spec_resolves_one_config_per_group_of_runs(tmp_path, monkeypatch):
    """Runs that differ in their seed alone share one resolution, and their configs are what resolving
    each on its own gives; two variants of the same overrides share theirs."""
    import vigor.experiments.spec

    calls = []
    resolve = vigor.experiments.spec.resolve_config
    monkeypatch.setattr(
        vigor.experiments.spec, "resolve_config", lambda *a, **k: calls.append(a) or resolve(*a, **k)
    )
    variants = {"default": [], "same": [], "three": ["iterations=3"]}
    grid = {"tasks": ["planar-reacher", "panda-reacher"], "methods": ["vigor", "bc-t"], "seeds": [0, 4, 9],
            "variants": variants}  # fmt: skip
    spec = load_spec(write_spec(tmp_path, {"set": ["evaluation.every=5"]}, grid))
    assert len(spec.runs) == 2 * 2 * 3 * 3
    assert len(calls) == 2 * 2 * 2
    for run in spec.runs:
        own = resolve(run.task, run.method, overrides=list(run.overrides), seed=run.seed).to_dict()
        assert run.resolved_values == own, run.id


def test_a_10000_run_spec_lists_and_reports_every_run(tmp_path):
    variants = {f"v{i}": [f"iterations={10 + i}"] for i in range(25)}
    grid = {"tasks": ["planar-reacher", "panda-reacher"], "methods": ["vigor", "drex"],
            "seeds": {"from": 0, "to": 99}, "variants": variants}  # fmt: skip
    path = write_spec(tmp_path, {"name": "big"}, grid)
    dry = vigor_cli("sweep", str(path), "--dry-run")  # past 60 s before (issue 24); 1.5 s now
    assert dry.returncode == 0, dry.stderr
    assert "big: 10000 runs, 10000 to do" in " ".join(dry.stderr.split())
    listed = [line.split() for line in dry.stderr.splitlines() if line.startswith("  ")]
    assert len(listed) == 10_000 and listed[-1] == ["panda-reacher/drex/v24/seed99", "(pending)"]
    status = vigor_cli("sweep", "status", str(path))
    assert status.returncode == 0, status.stderr
    assert status.stdout.startswith("big: 10000 pending\n")
    rows = [line.split() for line in status.stdout.splitlines()[3:]]
    assert len(rows) == 10_000 and all(row[1:] == ["pending", "-"] for row in rows)
    assert not (tmp_path / "out").exists()


def fake_done(run, summary: dict | None = None) -> None:
    """A finished run's files (its config and a summary) without training it."""
    directory = RunDirectory(run.directory)
    directory.write_config(run.config())
    test = {"success_rate": 0.25 + 0.01 * run.seed, "success_rate_per_component": [0.25 + 0.01 * run.seed]}
    summary = summary or {"train": {"success_rate": 0.5, "success_rate_per_component": [0.5]}, "test": test}
    (run.directory / "summary.json").write_text(json.dumps(summary))


def test_done_runs_of_a_group_read_one_config_in_full(tmp_path, monkeypatch):
    spec = load_spec(write_spec(tmp_path, grid={"seeds": [0, 1, 2, 3]}))
    for run in spec.runs:
        fake_done(run)
    edited = spec.runs[3].directory / "config.yaml"
    edited.write_text(re.sub(r"(?m)^iterations: \d+$", "iterations: 7", edited.read_text()))  # valid, other
    reads = []
    read = sweeps.read_run_config
    monkeypatch.setattr(sweeps, "read_run_config", lambda d: reads.append(d) or read(d))
    spec = load_spec(spec.file)
    assert sweeps.states(spec) == {run.id: "done" for run in spec.runs[:3]} | {spec.runs[3].id: "stale"}
    assert len(reads) == 2  # the group's first run and the edited one


def test_a_run_of_another_seed_in_the_directory_is_stale(tmp_path):
    spec = load_spec(write_spec(tmp_path))
    fake_done(spec.runs[0])
    other = spec.runs[1].directory
    other.mkdir(parents=True)
    for name in ("config.yaml", "summary.json"):
        (other / name).write_bytes((spec.runs[0].directory / name).read_bytes())
    assert sweeps.states(spec) == {spec.runs[0].id: "done", spec.runs[1].id: "stale"}


# ------------------------------------------------------------------------------------------ reproduce
@pytest.mark.parametrize("kind", ["missing", "file"])
def test_reproduce_refuses_a_sweep_dir_that_is_no_folder(tmp_path, kind):
    sweep_dir = tmp_path / "no" / "such" if kind == "missing" else tmp_path / "file"
    if kind == "file":
        sweep_dir.write_text("x")
    result = vigor_cli("reproduce", "figure6", "--sweep-dir", str(sweep_dir))
    assert_one_line_error(result.returncode, result.stderr, f"--sweep-dir {sweep_dir}")
    assert not (tmp_path / "no").exists() and sweep_dir.exists() == (kind == "file")


def test_reproduce_refuses_an_out_that_is_a_file(tmp_path):
    (tmp_path / "file").write_text("x")
    result = vigor_cli("reproduce", "figure6", "--sweep-dir", str(tmp_path), "--out", str(tmp_path / "file"))
    assert_one_line_error(result.returncode, result.stderr, f"--out {tmp_path / 'file'}")


@pytest.mark.parametrize("where", ["out-is-a-file", "bookkeeping-is-a-file", "logs-is-a-file"])
def test_a_file_where_the_sweep_writes_a_folder_is_one_line(tmp_path, where):
    """The sweep's output root, its bookkeeping folder and its log folder are created before any run
    starts: a file in their place is one line naming it, and no worker runs."""
    out = tmp_path / "out"
    blocked = {"out-is-a-file": out, "bookkeeping-is-a-file": out / ".sweep"}.get(
        where, out / ".sweep" / "logs"
    )
    blocked.parent.mkdir(parents=True, exist_ok=True)
    blocked.write_text("x")
    spec = write_spec(tmp_path, grid={"seeds": [0]})
    code, output = invoke("sweep", str(spec), "--jobs", "1")
    assert code == 2 and "Traceback" not in output
    assert f"error: {blocked}" in output and "cannot write (" in output
    assert not (out / "planar-reacher").exists()


@pytest.mark.parametrize("where", ["inside-a-file", "png-is-a-folder"])
def test_reproduce_into_an_unwritable_place_is_one_line(tmp_path, where):
    spec = load_spec(write_spec(tmp_path))
    fake_done(spec.runs[0])
    records.record_spec(spec)
    (tmp_path / "file").write_text("x")
    out = tmp_path / "file" / "figures" if where == "inside-a-file" else tmp_path / "figures"
    if where == "png-is-a-folder":
        (out / "figure6.png").mkdir(parents=True)  # the figure's own file cannot be written
    result = vigor_cli("reproduce", "figure6", "--sweep-dir", str(spec.out), "--out", str(out))
    assert_one_line_error(result.returncode, result.stderr, "cannot write")
    assert str(out) in result.stderr


@pytest.mark.parametrize("content", ["empty", "unrelated"])
def test_reproduce_from_a_folder_without_runs_is_one_line(tmp_path, content):
    """An empty or unrelated --sweep-dir would draw an empty chart with exit status 0 (a missing one is
    refused above)."""
    sweep_dir = tmp_path / "sweep"
    sweep_dir.mkdir()
    if content == "unrelated":
        (sweep_dir / "unrelated.txt").write_text("x")
    result = vigor_cli("reproduce", "figure6", "--sweep-dir", str(sweep_dir), "--out", str(tmp_path / "f"))
    assert_one_line_error(result.returncode, result.stderr, "holds none of the 70 runs of figure6")
    assert not (tmp_path / "f").exists()


# ------------------------------------------------------------------------------------------ damage
SPLIT = {"success_rate": 0.5, "success_rate_per_component": [0.5, 0.25]}
SUMMARY = {"train": SPLIT, "test": SPLIT}
DAMAGED = {
    "a summary list": ("summary.json", "[1, 2]"),
    "an empty summary": ("summary.json", "{}"),
    "a NaN summary": ("summary.json", "NaN"),
    "a summary of no JSON": ("summary.json", "{not json"),
    "a text success rate": (
        "summary.json",
        json.dumps({**SUMMARY, "test": {**SPLIT, "success_rate": "abc"}}),
    ),
    "a NaN success rate": ("summary.json", json.dumps(SUMMARY).replace("0.5", "NaN", 1)),
    "a null success rate": ("summary.json", json.dumps({**SUMMARY, "test": {**SPLIT, "success_rate": None}})),
    "a list success rate": ("summary.json", json.dumps({**SUMMARY, "test": {**SPLIT, "success_rate": []}})),
    "a success rate of a list of numbers": (
        "summary.json",
        json.dumps({**SUMMARY, "train": {**SPLIT, "success_rate": [0.5, 0.5]}}),
    ),
    "no per-component rates": ("summary.json", json.dumps({**SUMMARY, "train": {"success_rate": 0.5}})),
    "a text per-component rate": (
        "summary.json",
        json.dumps({**SUMMARY, "test": {"success_rate": 0.5, "success_rate_per_component": ["a"]}}),
    ),
    "an empty per-component list": (
        "summary.json",
        json.dumps({**SUMMARY, "test": {"success_rate": 0.5, "success_rate_per_component": []}}),
    ),
    "a list where a number belongs": (
        "summary.json",
        json.dumps({**SUMMARY, "train": {**SPLIT, "distance_to_center": [0.1, 0.2]}}),
    ),
    "a failure record list": ("failure", "[1]"),
    "a failure record of no JSON": ("failure", "{oops"),
    "a failure record without an error": ("failure", '{"returncode": 1}'),
}


@pytest.mark.parametrize(("damaged", "content"), DAMAGED.values(), ids=DAMAGED.keys())
def test_a_damaged_run_is_reported_never_done_and_reproduce_refuses_its_result(tmp_path, damaged, content):
    spec = load_spec(write_spec(tmp_path))
    run = spec.runs[0]
    if damaged == "summary.json":
        fake_done(run)
        file = run.directory / "summary.json"
    else:
        file = records.failure_file(spec.out, run)
        file.parent.mkdir(parents=True)
    file.write_text(content)
    records.record_spec(spec)  # reproduce draws this spec's runs

    code, output = invoke("sweep", "status", str(spec.file))
    assert code == 0, output
    assert "small: 1 damaged, 1 pending" in output
    row = next(line for line in output.splitlines() if run.id in line)
    assert "damaged" in row and "done" not in row
    assert sweeps.run_state(spec.out, run) == "damaged"
    assert run not in sweeps.todo(spec)
    with pytest.raises(UserError, match=file.name):
        sweeps.execute(spec.out, run)

    code, output = invoke(
        "reproduce", "figure6", "--sweep-dir", str(spec.out), "--out", str(tmp_path / "fig")
    )
    if damaged == "summary.json":  # a finished run's result is never dropped from a figure silently
        assert_one_line_error(code, output, str(file), "damaged")
    else:  # a damaged failure record is a run that did not finish, missing like the others
        assert code == 0, output
        assert "2 runs are not done" in output


def test_a_non_finite_metric_flagged_by_the_run_is_done_and_drawn_as_nan(tmp_path):
    """A run whose metric diverged writes it as null and lists it under non_finite (RunDirectory's
    summary): done, shown as n/a, and a figure's mean over it is NaN in the CSV."""
    spec = load_spec(write_spec(tmp_path, grid={"seeds": [0]}))
    test = {"success_rate": None, "success_rate_per_component": [None, 0.5]}
    flagged = ["test.success_rate", "test.success_rate_per_component[0]"]
    fake_done(spec.runs[0], {**SUMMARY, "test": test, "non_finite": flagged})
    assert sweeps.inspect_run(spec.out, spec.runs[0]) == sweeps.RunReport("done", success=None)
    code, output = invoke("sweep", "status", str(spec.file))
    assert code == 0 and "n/a" in next(line for line in output.splitlines() if spec.runs[0].id in line)
    records.record_spec(spec)
    for figure in ("figure6", "ablations-planar-vigor"):
        code, output = invoke("reproduce", figure, "--sweep-dir", str(spec.out), "--out", str(tmp_path / "f"))
        assert code == 0, output
        with (tmp_path / "f" / f"{figure}.csv").open() as handle:
            row = next(csv.DictReader(handle))
        assert row["mean" if figure == "figure6" else "best"] == "nan"


def test_a_started_run_with_a_damaged_metrics_table_is_listed(tmp_path):
    spec = load_spec(write_spec(tmp_path))
    run = spec.runs[1]
    (run.directory / "checkpoints").mkdir(parents=True)
    (run.directory / "checkpoints" / "state.pt").write_bytes(b"\0")
    (run.directory / "metrics.csv").write_bytes(b"iteration,x\n0,\x00\r\r1\n2,abc\n")
    code, output = invoke("sweep", "status", str(spec.file))
    assert code == 0, output
    assert "resumable" in next(line for line in output.splitlines() if run.id in line)


def test_each_variant_of_a_sweep_is_its_own_bar(tmp_path):
    """Two variants of one method are two bars of Figure 6 (and two CSV rows), each the mean over its own
    seeds, never pooled into one bar with a spread that mixes them."""
    variants = {"default": [], "wide": ["bc.width=512"]}
    spec = load_spec(write_spec(tmp_path, grid={"variants": variants, "seeds": [0, 1]}))
    for run in spec.runs:
        success = (0.2 if run.variant == "default" else 0.6) + 0.1 * run.seed
        test = {"success_rate": success, "success_rate_per_component": [success]}
        fake_done(run, {"train": {"success_rate": 1.0, "success_rate_per_component": [1.0]}, "test": test})
    records.record_spec(spec)
    code, output = invoke(
        "reproduce", "figure6", "--sweep-dir", str(spec.out), "--out", str(tmp_path / "fig")
    )
    assert code == 0, output
    with (tmp_path / "fig" / "figure6.csv").open() as handle:
        rows = {row["variant"]: row for row in csv.DictReader(handle)}
    assert set(rows) == {"default", "wide"}
    assert float(rows["default"]["mean"]) == pytest.approx(0.25)
    assert float(rows["wide"]["mean"]) == pytest.approx(0.65)
    assert all(row["runs_done"] == "2" and row["method"] == "bc-t" for row in rows.values())


def test_a_done_run_without_a_panels_metric_is_missing_from_that_bar(tmp_path):
    """Figure 11's Box Pusher panel of the train distance to target counts a done run that lacks the
    metric as missing, as it counts a run that is not done: never silently left out of the bar."""
    spec = load_spec(write_spec(tmp_path, grid={"tasks": ["box-pusher"]}))
    test = {"success_rate": 0.5, "success_rate_per_component": [0.5]}
    without = {"success_rate": 1.0, "success_rate_per_component": [1.0]}
    fake_done(spec.runs[0], {"train": {**without, "distance_to_target": 0.02}, "test": test})
    fake_done(spec.runs[1], {"train": without, "test": test})  # a done run without the panel's metric
    records.record_spec(spec)
    code, output = invoke("reproduce", "figure11", "--sweep-dir", str(spec.out), "--out", str(tmp_path / "f"))
    assert code == 0, output
    with (tmp_path / "f" / "figure11.csv").open() as handle:
        rows = {row["metric"]: row for row in csv.DictReader(handle) if row["metric"]}
    assert (rows["success_rate"]["runs_done"], rows["success_rate"]["runs_missing"]) == ("2", "0")
    distance = rows["distance_to_target"]
    assert (distance["runs_done"], distance["runs_missing"]) == ("1", "1")
    assert float(distance["mean"]) == pytest.approx(0.02)


def test_a_spec_that_no_longer_resolves_is_its_error_not_stale_runs(tmp_path):
    """Done runs of a spec edited to a bad override: ``sweep status`` says what is wrong with the spec
    (naming it) rather than calling the runs stale, which would ask the user to remove valid results."""
    path = write_spec(tmp_path)
    spec = load_spec(path)
    for run in spec.runs:
        fake_done(run)
    values = yaml.safe_load(path.read_text())
    values["grids"][0]["set"] = ["bc.num_componentz=3"]
    path.write_text(yaml.safe_dump(values))
    code, output = invoke("sweep", "status", str(path))
    line = assert_one_line_error(code, output, str(path), "planar-reacher/bc-t/default", "num_componentz")
    assert "stale" not in line


def test_sweeps_sharing_an_output_root_each_draw_their_own_spec(tmp_path):
    """Two specs run under one root (Figures 6 and 11 have different tasks, so different folders): the
    root records both, and a figure draws the spec of its name, not whichever ran last."""
    first = load_spec(write_spec(tmp_path))
    values = yaml.safe_load(first.file.read_text())
    second_file = tmp_path / "figure11.yaml"
    second_file.write_text(
        yaml.safe_dump({**values, "name": "figure11", "grids": [{**GRID, "tasks": ["box-pusher"]}]})
    )
    second = load_spec(second_file)
    assert second.out == first.out
    records.record_spec(first)
    assert (
        records.recorded_spec(first.out, "figure6") == first.file.resolve()
    )  # the only one: whatever its name
    records.record_spec(second)
    records.record_spec(second)  # again: recorded once
    assert len(json.loads((records.bookkeeping(first.out) / "sweep.json").read_text())["specs"]) == 2
    assert records.recorded_spec(first.out, "figure11") == second_file.resolve()
    assert records.recorded_spec(first.out, "small") == first.file.resolve()
    with pytest.raises(UserError, match="2 specs ran under") as error:
        records.recorded_spec(first.out, "figure6")
    assert "\n" not in str(error.value)
    for run in second.runs:
        fake_done(run)
    code, output = invoke(
        "reproduce", "figure11", "--sweep-dir", str(first.out), "--out", str(tmp_path / "f")
    )
    assert code == 0, output
    with (tmp_path / "f" / "figure11.csv").open() as handle:
        assert {row["task"] for row in csv.DictReader(handle) if row["task"]} == {"box-pusher"}
    # the one-spec record of earlier versions still names its spec
    (records.bookkeeping(first.out) / "sweep.json").write_text(
        json.dumps({"spec": str(first.file), "name": "small"})
    )
    assert records.recorded_spec(first.out, "figure6") == first.file
