"""Sweeps: specs, the local process pool (a killed run resumes, finished runs never rerun, failures are
recorded) and the Slurm launcher against a real single-node cluster (scripts/local-slurm.sh)."""

from __future__ import annotations

import contextlib
import csv
import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from vigor.errors import NumericalFailure, UserError
from vigor.experiments import records
from vigor.experiments import sweep as sweeps
from vigor.experiments.spec import load_spec, shipped_specs
from vigor.machine import available_cores
from vigor.runs import RunBusy, RunDirectory

SMALL_VIGOR = [
    "policy.samples_per_component=400", "evaluation.samples_per_component=10", "data.num_train_contexts=3",
    "data.num_test_contexts=2", "policy.num_components=2", "discriminator.num_discriminators=2",
    "discriminator.max_epochs=5",
]  # fmt: skip
SMALL_BC = ["bc.epochs=200", "evaluation.samples_per_component=10", "data.num_train_contexts=3",
            "data.num_test_contexts=2"]  # fmt: skip


def write_spec(folder: Path, vigor_iterations: int = 8, **extra) -> Path:
    """2 methods x 2 seeds, a few iterations each."""
    spec = {
        "name": "small",
        "out": str(folder / "out"),
        "grids": [
            {"tasks": ["planar-reacher"], "methods": ["vigor"], "seeds": [0, 1],
             "set": [f"iterations={vigor_iterations}", *SMALL_VIGOR]},
            {"tasks": ["planar-reacher"], "methods": ["bc-t"], "seeds": [0, 1], "set": SMALL_BC},
        ],
        **extra,
    }  # fmt: skip
    path = folder / "small.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def vigor_cli(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "vigor.cli", *args], capture_output=True, text=True, **kwargs
    )


def summary_without_time(directory: Path) -> dict:
    summary = json.loads((directory / "summary.json").read_text())
    summary.pop("wall_time_s")
    return summary


def test_spec_names_every_run_by_its_coordinates(tmp_path):
    spec = load_spec(write_spec(tmp_path))
    assert [run.id for run in spec.runs] == [
        "planar-reacher/vigor/default/seed0", "planar-reacher/vigor/default/seed1",
        "planar-reacher/bc-t/default/seed0", "planar-reacher/bc-t/default/seed1",
    ]  # fmt: skip
    assert spec.runs[1].directory == tmp_path / "out" / "planar-reacher" / "vigor" / "default" / "seed1"
    config = spec.runs[1].config()
    assert (config.seed, config.iterations, config.policy.num_components) == (1, 8, 2)
    assert [run.directory for run in load_spec(write_spec(tmp_path)).runs] == [r.directory for r in spec.runs]


def test_shipped_specs_hold_the_papers_grids():
    specs = {name: load_spec(name) for name in shipped_specs()}
    assert set(specs) >= {"figure6", "figure11", "ablations-planar-vigor", "ablations-panda-vigor",
                          "ablations-planar-drex", "ablations-panda-drex"}  # fmt: skip
    assert len(specs["figure6"].runs) == 2 * 7 * 5
    assert len(specs["figure11"].runs) == 7 * 5
    variants = {run.variant for run in specs["ablations-planar-vigor"].runs}
    assert {"default", "angles", "jointwise", "raw", "mlp", "lstm", "trajectory-loss"} <= variants
    lstm = next(r for r in specs["ablations-planar-vigor"].runs if r.variant == "lstm").config()
    assert lstm.discriminator.architecture == "lstm"


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"grids": [{"tasks": ["planar-reacher"], "methods": ["vigor"], "seeds": [-1]}]}, "seeds"),
        (
            {"grids": [{"tasks": ["planar-reacher"], "methods": ["vigor"], "colour": 1}]},
            "unknown key 'colour'",
        ),
        ({"grids": [{"tasks": ["planar-reacher"], "methods": ["vigor"], "set": ["policy.nope=1"]}]}, "nope"),
        ({"grids": [{"tasks": ["no-such-task"], "methods": ["vigor"]}]}, "no-such-task"),
        ({"grids": []}, "grids"),
        ({"slurm": {"mem_gb": 0}}, "mem_gb"),
    ],
)
def test_bad_spec_is_one_line_naming_the_file(tmp_path, change, message):
    path = write_spec(tmp_path)
    values = {**yaml.safe_load(path.read_text()), **change}
    path.write_text(yaml.safe_dump(values))
    result = vigor_cli("sweep", str(path), "--dry-run")
    assert result.returncode == 2, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and str(path) in result.stderr
    assert message in result.stderr


def test_only_selects_runs_by_glob(tmp_path):
    path = write_spec(tmp_path)
    result = vigor_cli("sweep", str(path), "--dry-run", "--only", "*/bc-t/*", "--only", "*/vigor/*/seed1")
    assert result.returncode == 0, result.stderr
    listed = [line.split()[0] for line in result.stderr.splitlines() if line.startswith("  ")]  # the console
    assert listed == [
        "planar-reacher/vigor/default/seed1", "planar-reacher/bc-t/default/seed0",
        "planar-reacher/bc-t/default/seed1",
    ]  # fmt: skip
    assert "3 runs, 3 to do" in " ".join(result.stderr.split())
    result = vigor_cli("sweep", "status", str(path), "--only", "*/gail/*")
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert str(path) in result.stderr and "'*/gail/*' matches none of its 4 runs" in result.stderr


def _wait_for(condition, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.2)


def _worker_pid(run_id: str) -> int | None:
    found = subprocess.run(
        ["pgrep", "-f", f"vigor.experiments.worker .* {run_id}$"], capture_output=True, text=True
    )
    pids = [int(pid) for pid in found.stdout.split()]
    return pids[0] if pids else None


def test_local_pool_survives_a_killed_run_and_resumes_it(tmp_path):
    path = write_spec(tmp_path, vigor_iterations=12)
    spec = load_spec(path)
    victim = spec.runs[0]
    sweep = subprocess.Popen([sys.executable, "-m", "vigor.cli", "sweep", str(path), "--jobs", "2"],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    metrics = victim.directory / "metrics.csv"
    _wait_for(lambda: metrics.is_file() and len(metrics.read_text().splitlines()) >= 4, 120, "3 iterations")
    pid = _worker_pid(victim.id)
    assert pid is not None
    os.kill(pid, signal.SIGKILL)
    output, _ = sweep.communicate(timeout=300)
    assert sweep.returncode == 2, output  # one run failed
    states = sweeps.states(spec)
    assert states[victim.id] == "failed"
    assert all(state == "done" for run_id, state in states.items() if run_id != victim.id), states
    assert (victim.directory / "checkpoints" / "state.pt").is_file()
    record = records.read_failure(spec.out, victim)
    assert record["returncode"] == -signal.SIGKILL
    finished = {run.id: (run.directory / "summary.json").stat().st_mtime_ns for run in spec.runs[1:]}
    killed_rows = len(RunDirectory(victim.directory).read_rows())
    assert 3 <= killed_rows < 12

    again = vigor_cli("sweep", str(path), "--jobs", "2")
    assert again.returncode == 0, again.stderr
    assert f"{victim.id}: resumed" in again.stderr
    assert again.stderr.count(": started") == 1  # nothing that finished ran again
    assert {run.id: (run.directory / "summary.json").stat().st_mtime_ns for run in spec.runs[1:]} == finished
    assert set(sweeps.states(spec).values()) == {"done"}
    assert records.read_failure(spec.out, victim) is None
    assert [int(row["iteration"]) for row in RunDirectory(victim.directory).read_rows()] == list(range(12))
    status = vigor_cli("sweep", "status", str(path))
    assert status.returncode == 0 and "4 done" in status.stdout


@pytest.mark.parametrize("delay", [0.2, 1.0])
def test_ctrl_c_reaching_a_worker_while_it_imports_is_one_line(tmp_path, delay):
    """In a terminal Ctrl-C reaches every worker of the sweep's process group, also one still importing
    torch: the worker ends with 130 and one line (its log is the sweep's record), never a traceback."""
    from vigor import interrupts

    spec = load_spec(write_spec(tmp_path, vigor_iterations=2))
    worker = subprocess.Popen(sweeps.worker_command(spec, spec.runs[0]), stderr=subprocess.PIPE, text=True)
    time.sleep(delay)
    worker.send_signal(signal.SIGINT)
    _, stderr = worker.communicate(timeout=120)
    assert worker.returncode == interrupts.EXIT_STATUS, stderr
    assert stderr == interrupts.INTERRUPTED + "\n"


def test_failed_run_is_recorded_and_the_others_finish(tmp_path):
    path = write_spec(tmp_path, vigor_iterations=2)
    values = yaml.safe_load(path.read_text())
    values["grids"][1]["demos"] = str(tmp_path / "missing.npz")
    path.write_text(yaml.safe_dump(values))
    spec = load_spec(path)
    result = vigor_cli("sweep", str(path), "--jobs", "2")
    assert result.returncode == 2
    states = sweeps.states(spec)
    assert [states[run.id] for run in spec.runs] == ["done", "done", "failed", "failed"]
    # each of the 2 workers got its share of the cores as torch threads
    threads = {json.loads((run.directory / "summary.json").read_text())["threads"] for run in spec.runs[:2]}
    assert threads == {max(1, available_cores() // 2)}
    record = records.read_failure(spec.out, spec.runs[2])
    assert "missing.npz" in record["error"] and Path(record["log"]).is_file()
    status = vigor_cli("sweep", "status", str(path))
    assert "2 done, 2 failed" in status.stdout and "missing.npz" in status.stdout

    # the figures draw what is done and name what is not (the sweep noted its spec under its root)
    for figure in ("figure6", "ablations-planar-vigor"):
        drawn = vigor_cli("reproduce", figure, "--sweep-dir", str(spec.out), "--out", str(tmp_path / "fig"))
        assert drawn.returncode == 0, drawn.stderr
        assert "2 runs are not done" in drawn.stderr
        assert (tmp_path / "fig" / f"{figure}.png").stat().st_size > 10_000
        with (tmp_path / "fig" / f"{figure}.csv").open() as handle:
            rows = list(csv.DictReader(handle))
        assert [row["missing_run"] for row in rows if row["missing_run"]] == [r.id for r in spec.runs[2:]]
        vigor_row = next(row for row in rows if row["method"] == "vigor")
        assert vigor_row["runs_done"] == "2"
        best = [
            sweeps.RunDirectory(r.directory).read_summary()["test"]["success_rate"] for r in spec.runs[:2]
        ]
        column = "mean" if figure == "figure6" else "best"
        assert float(vigor_row[column]) == pytest.approx(sum(best) / 2, abs=1e-4)
    # Figure 7 re-evaluates VIGOR's lowest done seed and names EM+D-REX, which this sweep lacks
    drawn = vigor_cli("reproduce", "figure7", "--sweep-dir", str(spec.out), "--out", str(tmp_path / "fig"))
    assert drawn.returncode == 0, drawn.stderr
    assert "planar-reacher/drex/default (not in the sweep)" in drawn.stderr
    with (tmp_path / "fig" / "figure7.csv").open() as handle:
        rows = [row for row in csv.DictReader(handle) if row["run"]]
    assert {row["run"] for row in rows} == {spec.runs[0].id}
    final = sweeps.RunDirectory(spec.runs[0].directory).read_summary()["test"]["success_rate_per_component"]
    success = np.array(
        [[float(r["success_rate"]) for r in rows if r["context"] == c] for c in "01"]
    )  # [C, K]
    ranked = np.sort(success, axis=1)[:, ::-1].mean(axis=0)  # per context best first, mean over contexts
    np.testing.assert_allclose(ranked, final, atol=1e-12)  # the run's own final evaluation, re-evaluated


def test_an_ablation_bar_shows_every_ranked_component():
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_rgb

    from vigor.experiments.figures import draw_ranked_bar

    fig, ax = plt.subplots()
    per_rank = np.array([0.95, 0.8, 0.5, 0.2])  # best first
    draw_ranked_bar(ax, 0.0, per_rank, "#1f77b4")
    # drawn back to front: each segment's bar is in front of every taller one, so no rank is hidden
    heights = [patch.get_height() for patch in ax.patches]
    assert heights == sorted(per_rank, reverse=True)
    shades = [to_rgb(patch.get_facecolor()) for patch in ax.patches]
    assert shades[0] == pytest.approx(to_rgb("#1f77b4")) and len(set(shades)) == len(per_rank)
    assert all(sum(a) < sum(b) for a, b in itertools.pairwise(shades))  # lighter to the front
    (line,) = ax.collections
    assert line.get_segments()[0][0][1] == pytest.approx(0.95)  # the best component's black line
    plt.close(fig)


def test_method_comparison_shows_both_evaluation_modes_of_the_state_action_methods(tmp_path):
    """Figures 6 and 11: a state-action method reports its mean-action and its sampled episodes, and both
    get a bar (the sampled one hatched) and a CSV row; a trajectory method has one."""
    from vigor.experiments.figures import Figure, draw_method_comparison

    path = tmp_path / "spec.yaml"
    grid = {"tasks": ["planar-reacher"], "methods": ["vigor", "gail", "bcgmm-s"], "seeds": [0, 1]}
    path.write_text(yaml.safe_dump({"name": "modes", "out": str(tmp_path / "out"), "grids": [grid]}))
    spec = load_spec(path, resolve=False)
    value = {"vigor": (0.9, None), "gail": (0.6, ("sampled", 0.2)), "bcgmm-s": (0.3, ("mean_action", 0.5))}
    done = {}
    for run in spec.runs:
        headline, other = value[run.method]
        test = {"success_rate": headline + 0.01 * run.seed}
        if other:
            test[f"success_rate_{other[0]}"] = other[1] + 0.01 * run.seed
        done[run.id] = {"test": test}
    figure = Figure(tmp_path / "modes.png", tmp_path / "modes.csv", [])
    draw_method_comparison(spec, done, figure)
    with figure.csv.open() as handle:
        rows = {(row["method"], row["metric"]): float(row["mean"]) for row in csv.DictReader(handle)}
    assert rows == pytest.approx({
        ("vigor", "success_rate"): 0.905, ("gail", "success_rate"): 0.605,
        ("gail", "success_rate_sampled"): 0.205, ("bcgmm-s", "success_rate"): 0.305,
        ("bcgmm-s", "success_rate_mean_action"): 0.505,
    })  # fmt: skip
    assert figure.png.stat().st_size > 10_000


def test_a_run_of_another_config_is_never_overwritten(tmp_path):
    path = write_spec(tmp_path, vigor_iterations=2)
    spec = load_spec(path)
    sweeps.execute(spec.out, spec.runs[2])
    values = yaml.safe_load(path.read_text())
    values["grids"][1]["set"] = [*SMALL_BC[1:], "bc.epochs=100"]
    path.write_text(yaml.safe_dump(values))
    changed = load_spec(path)
    assert sweeps.run_state(changed.out, changed.runs[2]) == "stale"
    assert changed.runs[2] not in sweeps.todo(changed)
    with pytest.raises(sweeps.UserError, match="another config"):
        sweeps.execute(changed.out, changed.runs[2])


# ------------------------------------------------------------------------------------------- Slurm
def _slurm_available() -> str | None:
    """Why the Slurm test cannot run, or None."""
    if shutil.which("sbatch") is None:
        return "no sbatch: start a local cluster with `sudo scripts/local-slurm.sh start`"
    if importlib_missing("submitit"):
        return "submitit is not installed (pip install 'vigor[slurm]')"
    try:
        states = subprocess.run(["sinfo", "-h", "-o", "%T"], capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired) as error:
        return f"sinfo failed: {error}"
    if states.returncode != 0 or not any(s in states.stdout for s in ("idle", "mixed", "allocated")):
        return f"no Slurm node is up (sinfo: {states.stdout.strip() or states.stderr.strip()})"
    return None


def importlib_missing(name: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(name) is None


def _job_log(spec, job_id: str) -> str:
    """submitit's logs of a job (every start of it)."""
    return "".join(p.read_text() for p in (spec.out / ".sweep" / "slurm").rglob(f"{job_id}_*_log.*"))


def test_slurm_sweep_survives_a_preemption(tmp_path, monkeypatch):
    reason = _slurm_available()
    if reason:
        pytest.skip(reason)
    from vigor.experiments import slurm

    path = write_spec(tmp_path, vigor_iterations=20)
    spec = load_spec(path)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")  # the submitting shell's, which sbatch passes on
    jobs = slurm.submit_slurm(spec, slurm.slurm_settings(spec, {"mem_gb": 2, "time_min": 20}))
    assert len(jobs) == 4
    victim, job = spec.runs[0], jobs[0]
    metrics = victim.directory / "metrics.csv"
    _wait_for(lambda: metrics.is_file() and len(metrics.read_text().splitlines()) >= 4, 180, "3 iterations")
    # the notice before a preemption; scancel may report "can not be altered now" for the batch step
    # while it signals the job step, so the test checks for the requeue instead of the exit status
    subprocess.run(["scancel", "--signal=USR1", job.job_id], capture_output=True)
    _wait_for(lambda: "Requeued job" in _job_log(spec, job.job_id), 120, "the requeue")
    assert not (victim.directory / "summary.json").exists()
    stopped_rows = len(RunDirectory(victim.directory).read_rows())
    # Slurm holds a requeued job for about two minutes; release it now (fails if it already started)
    subprocess.run(["scontrol", "update", f"JobId={job.job_id}", "StartTime=now"], capture_output=True)
    _wait_for(lambda: set(sweeps.states(spec).values()) == {"done"}, 300, "every run")
    assert 3 <= stopped_rows < 20
    # each job ran with its cpus_per_task (1) as threads, not the submitting shell's OMP_NUM_THREADS
    assert {RunDirectory(run.directory).read_summary()["threads"] for run in spec.runs} == {1}

    reference = load_spec(path, tmp_path / "uninterrupted")
    sweeps.execute(reference.out, reference.runs[0])
    assert summary_without_time(victim.directory) == summary_without_time(reference.runs[0].directory)


def test_box_pusher_figures_9_and_10_from_a_sweep(tmp_path):
    small = ["iterations=2", "policy.samples_per_component=200", "evaluation.samples_per_component=2",
             "data.num_train_contexts=2", "data.num_test_contexts=2", "policy.num_components=2",
             "discriminator.num_discriminators=1", "discriminator.max_epochs=2"]  # fmt: skip
    path = tmp_path / "box.yaml"
    grid = {"tasks": ["box-pusher"], "methods": ["vigor"], "seeds": [0], "set": small}
    path.write_text(yaml.safe_dump({"name": "box", "out": str(tmp_path / "out"), "grids": [grid]}))
    assert vigor_cli("sweep", str(path), "--jobs", "1").returncode == 0
    spec = load_spec(path)
    for figure, files in (("figure9", ["figure9.png"]), ("figure10", ["figure10.png", "figure10-panda.png"])):
        drawn = vigor_cli("reproduce", figure, "--sweep-dir", str(spec.out), "--out", str(tmp_path / "fig"))
        assert drawn.returncode == 0, drawn.stderr
        for name in files:
            assert (tmp_path / "fig" / name).stat().st_size > 10_000
        with (tmp_path / "fig" / f"{figure}.csv").open() as handle:
            rows = [row for row in csv.DictReader(handle) if row["run"]]
        assert len(rows) == 2 * 2 and all(float(row["distance_to_target"]) >= 0 for row in rows)
    assert sorted(p.name for p in (tmp_path / "fig").iterdir()) == [
        "figure10-panda.png",
        "figure10.csv",
        "figure10.png",
        "figure9.csv",
        "figure9.png",
    ]
    missing = vigor_cli("reproduce", "figure7", "--sweep-dir", str(spec.out))
    assert missing.returncode == 2 and "no VIGOR or EM+D-REX run" in missing.stderr


@contextlib.contextmanager
def held_by_another_process(directory: Path, seconds: float = 120.0):
    """A run directory's lock held by another process (as another sweep's worker holds it) for at most
    ``seconds``, or until the block ends."""
    directory.mkdir(parents=True, exist_ok=True)
    code = (
        "import fcntl, sys, time\nf = open(sys.argv[1], 'a')\nfcntl.flock(f, fcntl.LOCK_EX)\n"
        "print('held', flush=True)\ntime.sleep(float(sys.argv[2]))"
    )
    holder = subprocess.Popen(
        [sys.executable, "-c", code, str(directory / ".lock"), str(seconds)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        yield holder
    finally:
        holder.kill()
        holder.wait()


def test_a_run_another_process_holds_is_left_to_it(tmp_path, monkeypatch):
    spec = load_spec(write_spec(tmp_path, vigor_iterations=2))
    run = spec.runs[2]
    with held_by_another_process(run.directory):
        assert sweeps.run_state(spec.out, run) == "running"
        assert run not in sweeps.todo(spec)
        assert sweeps.execute(spec.out, run) == "running elsewhere"
        # a sweep that listed the run as to do just before the other process took it: its worker finds
        # the lock taken, leaves the run, and the sweep reports that rather than "finished"
        monkeypatch.setattr(sweeps, "todo", lambda spec, known=None: [run])
        assert sweeps.run_local(spec, jobs=1) == {run.id: "running elsewhere"}
    assert records.read_failure(spec.out, run) is None
    assert sweeps.run_state(spec.out, run) == "pending"


def test_the_lock_waits_out_a_status_test_but_not_a_run(tmp_path):
    """`vigor sweep status` takes a run's lock for a moment (sweeps.is_locked): an attempt starting then
    waits for it, where a run holding it is another process's to finish."""
    directory = RunDirectory(tmp_path / "run")
    with held_by_another_process(directory.path, seconds=0.3):
        with pytest.raises(RunBusy, match="another vigor process"):
            with directory.lock():
                pass
        started = time.monotonic()  # held a moment ago (RunBusy); how long is left depends on the load
        with directory.lock(patience_s=30):
            assert time.monotonic() - started < 20
            assert not sweeps.is_locked(directory.path)  # this process's own hold is no other's run


def test_a_numerical_failure_is_recorded_as_its_one_line(tmp_path, monkeypatch):
    spec = load_spec(write_spec(tmp_path, vigor_iterations=2))
    run = spec.runs[1]

    def diverge(config, directory, resume=False):
        raise NumericalFailure("the discriminators' training diverged: member(s) [2] ended with NaN")

    monkeypatch.setattr("vigor.runner.train", diverge)
    with pytest.raises(NumericalFailure):
        sweeps.attempt_in_process(spec.out, run)
    error = records.read_failure(spec.out, run)["error"]
    assert error == "the discriminators' training diverged: member(s) [2] ended with NaN"  # no traceback


def test_an_attempt_replaces_the_failure_record_of_the_last(tmp_path, monkeypatch):
    """A failure record always describes the last attempt: an attempt removes the old one before it
    trains, and the launcher writes one for a worker that ended before it could record its own."""
    spec = load_spec(write_spec(tmp_path, vigor_iterations=2))
    run = spec.runs[2]
    records.record_failure(spec.out, run, "an earlier attempt's error")

    def crash(config, directory, resume=False):
        assert records.read_failure(spec.out, run) is None  # removed before the training starts
        raise RuntimeError("this attempt's error")

    monkeypatch.setattr("vigor.runner.train", crash)
    with pytest.raises(RuntimeError):
        sweeps.attempt_in_process(spec.out, run)
    assert records.read_failure(spec.out, run)["error"].startswith("RuntimeError: this attempt's error")

    records.record_failure(spec.out, run, "an earlier attempt's error")
    monkeypatch.setattr(sweeps, "todo", lambda spec, known=None: [run])
    monkeypatch.setattr(
        sweeps, "worker_command", lambda spec, run: [sys.executable, "-c", "raise SystemExit(9)"]
    )
    assert sweeps.run_local(spec, jobs=1) == {run.id: "failed (exit status 9)"}
    record = records.read_failure(spec.out, run)
    assert record["error"] == "the worker ended with exit status 9" and record["returncode"] == 9


def test_a_slurm_job_takes_its_threads_from_its_cpus_and_records_a_run_it_cannot_find(tmp_path, monkeypatch):
    """sbatch passes the submitting shell's environment on: a job's threads are its cpus_per_task
    whatever OMP_NUM_THREADS that shell had, and a job whose run the edited spec no longer holds leaves a
    failure record (not a run that looks pending forever)."""
    from vigor.experiments import slurm

    spec = load_spec(write_spec(tmp_path, vigor_iterations=2))
    run = spec.runs[2]
    RunDirectory(run.directory).write_config(run.config())
    (run.directory / "summary.json").write_text(
        json.dumps({s: {"success_rate": 1.0, "success_rate_per_component": [1.0]} for s in ("train", "test")})
    )
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setenv("SLURM_CPUS_PER_TASK", "2")
    before = torch.get_num_threads()
    try:
        assert slurm.SweepJob(spec.file, spec.out, run.id)() == "skipped"
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    gone = "planar-reacher/vigor/default/seed7"
    with pytest.raises(UserError, match="has no run planar-reacher/vigor/default/seed7"):
        slurm.SweepJob(spec.file, spec.out, gone)()
    assert "has no run" in json.loads(records.failure_file(spec.out, gone).read_text())["error"]
    assert any(line.startswith("export OMP_NUM_THREADS=") for line in slurm.JOB_SETUP)

    def unwritable(*args) -> None:
        raise UserError("the failure record cannot be written")

    monkeypatch.setattr(slurm, "record_failure", unwritable)
    with pytest.raises(UserError, match="has no run"):  # the job's own error, not the record's
        slurm.SweepJob(spec.file, spec.out, gone)()
