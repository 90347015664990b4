"""The command line answers at once (issue 22): importing it, its help and the commands that only read
import none of torch, scikit-learn, matplotlib, MuJoCo and gymnasium, and the others only what they run.

Each check runs the command in a fresh interpreter (``app(..., standalone_mode=False)``) and reports which
of those modules are in ``sys.modules`` afterwards. Timings are in BENCHMARKS.md, not here.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from vigor import names
from vigor.demos.builtin import builtin_dataset
from vigor.demos.dataset import save_dataset
from vigor.methods import METHODS
from vigor.settings import BUILTIN_TASK_FACTS, METHOD_SECTIONS, TaskFacts
from vigor.tasks import BUILTIN_SPECS, TASKS, get_task

HEAVY = ("torch", "sklearn", "matplotlib", "mujoco", "gymnasium")
#: Runs the command of argv[1:] through the CLI's app in this interpreter, then prints its exit status
#: and which of HEAVY are imported, as JSON.
RUN_COMMAND = f"""
import json, sys
from vigor.cli import app
try:
    status = app(sys.argv[1:], standalone_mode=False)
except SystemExit as stop:
    status = stop.code
loaded = [name for name in {HEAVY!r} if name in sys.modules]
print("\\n" + json.dumps({{"status": status or 0, "loaded": loaded}}))
"""


def run(*args: str, cwd: Path) -> tuple[int, set[str], str]:
    """``(exit status, heavy modules loaded, stdout and stderr)`` of ``vigor ARGS`` in a new interpreter."""
    done = subprocess.run(
        [sys.executable, "-c", RUN_COMMAND, *args], capture_output=True, text=True, cwd=cwd, timeout=300
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout.strip().splitlines()[-1])
    return report["status"], set(report["loaded"]), done.stdout + done.stderr


def test_importing_the_cli_imports_no_heavy_module(tmp_path):
    code = f"import sys, vigor.cli; print([m for m in {HEAVY!r} if m in sys.modules])"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_help_imports_no_heavy_module_and_names_the_tasks_and_methods(tmp_path):
    status, loaded, _ = run("--help", cwd=tmp_path)
    assert status == 0 and loaded == set()
    status, loaded, output = run("train", "--help", cwd=tmp_path)
    assert status == 0 and loaded == set()
    text = " ".join(output.replace("│", " ").split())  # the help's box, wrapped
    assert all(name in text for name in names.BUILTIN_TASKS)
    assert "|".join(names.METHODS) in text.replace(" ", "")


def test_sweep_status_reads_the_spec_and_the_runs_without_heavy_modules(tmp_path):
    status, loaded, output = run("sweep", "status", "figure6", "--out", str(tmp_path / "sweep"), cwd=tmp_path)
    assert status == 0 and loaded == set()
    assert "figure6: 70 pending" in output and "panda-reacher/gail/default/seed4" in output


def test_sweep_status_of_a_spec_naming_an_unknown_task_or_method_is_one_line(tmp_path):
    for key, value in (("tasks", "no-such-task"), ("methods", "no-such-method")):
        grid = {"tasks": ["planar-reacher"], "methods": ["vigor"], key: [value]}
        spec = tmp_path / "bad.yaml"
        spec.write_text(yaml.safe_dump({"name": "bad", "out": str(tmp_path / "out"), "grids": [grid]}))
        status, loaded, output = run("sweep", "status", str(spec), cwd=tmp_path)
        assert status == 2 and loaded == set()
        errors = [line for line in output.splitlines() if line.startswith("error:")]
        assert len(errors) == 1 and str(spec) in errors[0] and value in errors[0]


def test_dry_run_checks_every_config_without_heavy_modules(tmp_path):
    """The dry run resolves and checks every run's config (a bad key fails before a sweep starts) from
    vigor.settings, which knows the methods' sections and the built-in tasks' facts without importing them."""
    status, loaded, output = run(
        "sweep", "figure6", "--dry-run", "--out", str(tmp_path / "sweep"), cwd=tmp_path
    )
    assert status == 0, output
    assert "figure6: 70 runs, 70 to do" in " ".join(output.split())
    assert loaded == set()
    spec = tmp_path / "bad.yaml"
    grid = {"tasks": ["panda-reacher"], "methods": ["vigor"], "set": ["policy.samples_per_component=100"]}
    spec.write_text(yaml.safe_dump({"name": "bad", "out": str(tmp_path / "out"), "grids": [grid]}))
    status, loaded, output = run("sweep", str(spec), "--dry-run", cwd=tmp_path)  # a check against the task
    errors = [line for line in output.splitlines() if line.startswith("error:")]
    assert status == 2 and loaded == set() and len(errors) == 1 and "quadratic surrogate of 48" in errors[0]


@pytest.mark.parametrize(
    ("task", "method"), [("planar-reacher", method) for method in names.METHODS]
    + [(task, "gail") for task in names.BUILTIN_TASKS[1:]],
)  # fmt: skip
def test_settings_imports_no_heavy_module(tmp_path, task, method):
    status, loaded, output = run("settings", task, "--method", method, cwd=tmp_path)
    assert status == 0 and "evaluation.samples_per_component" in output
    assert loaded == set()


def test_demos_show_imports_only_what_it_computes_and_draws(tmp_path):
    """The expert metrics and the plot need torch (the task's kinematics) and matplotlib, nothing else."""
    task = get_task("planar-reacher")
    save_dataset(
        builtin_dataset(task, num_contexts=6, num_demo_contexts=2, demos_per_context=2), tmp_path / "d.npz"
    )
    status, loaded, output = run("demos", "show", "d.npz", "--plot", "d.png", cwd=tmp_path)
    assert status == 0 and "expert success_rate" in output and (tmp_path / "d.png").is_file()
    assert not loaded & {"sklearn", "mujoco", "gymnasium"}


@pytest.mark.parametrize("args", [("settings", "no-such-task"), ("sweep", "status", "no-such-spec")])
def test_a_deferred_command_still_ends_bad_input_in_one_error_line(tmp_path, args):
    status, _, output = run(*args, cwd=tmp_path)
    errors = [line for line in output.splitlines() if line.startswith("error:")]
    assert status == 2 and len(errors) == 1 and args[-1] in errors[0] and "Traceback" not in output


def test_the_names_agree_with_the_registries():
    assert names.BUILTIN_TASKS == tuple(spec.name for spec in BUILTIN_SPECS)
    assert tuple(TASKS)[: len(names.BUILTIN_TASKS)] == names.BUILTIN_TASKS
    assert tuple(METHODS) == names.METHODS
    assert all(METHODS[name].name == name for name in names.METHODS)
    assert tuple(METHOD_SECTIONS) == names.METHODS


@pytest.mark.parametrize("task", names.BUILTIN_TASKS)
def test_the_builtin_task_facts_are_the_tasks(task):
    """vigor.settings checks configs against facts it knows without importing the task: they must be the
    task's own, for every descriptor variant."""
    facts = BUILTIN_TASK_FACTS[task]
    for descriptor in facts.descriptors:
        assert TaskFacts.of(get_task(task, descriptor), TASKS[task].configs) == facts
