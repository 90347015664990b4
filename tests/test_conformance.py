"""vigor.testing's conformance checks on every registered task and every method: the built-in ones, a task
registered from a test, one from an installed package's entry point, and a method that lives in the
tests; and that each check catches the breach it names."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest
import torch
from extension.one_link_reacher import SPEC as ONE_LINK
from extension.random_method import RandomSearch

import vigor.methods as methods_registry
from vigor import names
from vigor.errors import UserError
from vigor.methods import METHODS, register_method, unregister_method
from vigor.runner import train
from vigor.runs import RunDirectory
from vigor.settings import PolicyConfig, method_names, read_run_config, resolve_config
from vigor.tasks import TASKS, register_task, unregister_task
from vigor.testing import QUICK_VIGOR, ConformanceError, check_method, check_task

#: the one-link reacher ships no configs, so its runs take the data layout of its small built-in dataset
ONE_LINK_SETTINGS = [
    *QUICK_VIGOR, "data.num_train_contexts=3", "data.num_test_contexts=2", "data.demos_per_context=4",
]  # fmt: skip
#: settings that make each method's planar run take seconds (at least two iterations each)
QUICK = {
    "vigor": [*QUICK_VIGOR, "policy.samples_per_component=352"],
    "drex": [
        "data.num_train_contexts=3", "data.num_test_contexts=2", "policy.num_components=2",
        "policy.samples_per_component=352", "evaluation.samples_per_component=8", "drex.num_samples=600",
        "discriminator.num_discriminators=2", "discriminator.channels=8", "discriminator.max_epochs=4",
        "discriminator.warmup=0", "discriminator.patience=2",
    ],
    "bc-t": ["bc.epochs=4", "bc.width=32", "evaluation.samples_per_component=8"],
    "bcgmm-t": ["bc.epochs=4", "bc.width=32", "evaluation.samples_per_component=8"],
    "bc-s": ["bc.epochs=4", "evaluation.samples_per_component=2"],
    "bcgmm-s": ["bc.epochs=4", "evaluation.samples_per_component=2"],
    "gail": [
        "gail.total_timesteps=960", "gail.n_steps=60", "gail.num_envs=4",
        "evaluation.samples_per_component=2",
    ],
}  # fmt: skip


@pytest.mark.parametrize("name", names.BUILTIN_TASKS)
def test_every_builtin_task_conforms(name, tmp_path):
    assert "resume" in check_task(TASKS[name], workdir=tmp_path)


def test_a_registered_task_conforms(tmp_path):
    register_task(ONE_LINK)
    try:
        assert "figures" in check_task(ONE_LINK, overrides=ONE_LINK_SETTINGS, workdir=tmp_path)
    finally:
        unregister_task(ONE_LINK.name)


def _installed(tmp_path: Path, group: str, entry: str) -> dict[str, str]:
    """The environment of a process that sees an installed package with the entry point ``entry`` of
    ``group`` (a dist-info folder on the path, as pip writes it) and the test suite's ``extension``."""
    info = tmp_path / "site" / "extension_package-1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: extension-package\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(f"[{group}]\n{entry}\n")
    path = f"{tmp_path / 'site'}:{Path(__file__).parent}"
    return {"PYTHONPATH": path, "OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}


def test_a_task_from_an_installed_entry_point_conforms_and_trains_from_the_command_line(tmp_path):
    """An installed package's ``vigor.tasks`` entry point (a dist-info folder on the path, as pip writes
    it) makes the task known to the registry and the command line without registering it in code."""
    env = _installed(tmp_path, names.TASK_ENTRY_POINTS, "one-link-reacher = extension.one_link_reacher:SPEC")
    program = (
        "from vigor.tasks import TASKS; from vigor.testing import check_task\n"
        f"print(check_task(TASKS['one-link-reacher'], overrides={ONE_LINK_SETTINGS!r}))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", program], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600
    )
    assert result.returncode == 0 and "resume" in result.stdout, result.stderr[-3000:]
    settings = [part for item in ONE_LINK_SETTINGS for part in ("--set", item)]
    train = [sys.executable, "-m", "vigor", "train", "one-link-reacher", "--iterations", "1", *settings]
    result = subprocess.run([*train, "--out", "run"], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    assert (tmp_path / "run" / "summary.json").is_file()


def test_a_registered_method_resolves_trains_and_resumes(tmp_path):
    """register_method makes a method of one's own known to config resolution (its sections and defaults),
    to the registry and so to runner.train and a run directory's resume; unregistering forgets it."""
    register_method(RandomSearch)
    try:
        assert METHODS["random"] is RandomSearch and "random" in method_names()
        config = resolve_config("planar-reacher", "random", overrides=["random.step_size=0.3"])
        assert config.iterations == 20 and config.section("random").step_size == 0.3
        assert config.policy.num_components == PolicyConfig().num_components
        with pytest.raises(UserError, match=r"random\.step_size"):  # its section's ranges are checked
            resolve_config("planar-reacher", "random", overrides=["random.step_size=-1"])
        run = RunDirectory(tmp_path / "run")
        quick = resolve_config(
            "planar-reacher", "random", overrides=["evaluation.samples_per_component=4"], iterations=2
        )
        run.write_config(quick)
        summary = train(quick, run)
        assert summary["iterations"] == 2 and summary["method"] == "random"
        assert read_run_config(run) == quick  # what --resume reads back
        with pytest.raises(ValueError, match="already registered"):
            register_method(type("Other", (RandomSearch,), {}))
        register_method(RandomSearch)  # the same class again is fine
    finally:
        unregister_method("random")
    assert "random" not in METHODS and "random" not in method_names()
    with pytest.raises(UserError, match="--method 'random': choose from"):
        resolve_config("planar-reacher", "random")


def test_the_driver_evaluates_every_evaluation_every_iterations_and_after_the_last(tmp_path):
    """``evaluation.every=3`` over 8 iterations: rows 0, 3 and 6 are evaluated, and row 7, the last."""
    register_method(RandomSearch)
    try:
        every = ["evaluation.samples_per_component=2", "evaluation.every=3"]
        config = resolve_config("planar-reacher", "random", overrides=every, iterations=8)
        run = RunDirectory(tmp_path / "run")
        run.write_config(config)
        train(config, run)
    finally:
        unregister_method("random")
    rows = run.read_rows()
    assert [int(row["iteration"]) for row in rows] == list(range(8))
    assert [int(row["iteration"]) for row in rows if row.get("test/success_rate")] == [0, 3, 6, 7]


@pytest.mark.parametrize(
    ("attributes", "error", "problem"),
    [
        ({"name": "vigor"}, ValueError, "built-in method's name"),
        ({"name": ""}, TypeError, "declares no name"),
        ({"sections": {"data": PolicyConfig}}, TypeError, "'data' cannot name a config section"),
        ({"sections": {"policy": dict}}, TypeError, "section 'policy' must be a vigor.config.Section"),
        ({"defaults": [("iterations", 3)]}, TypeError, "defaults must be a mapping"),
    ],
)
def test_register_method_refuses_what_cannot_be_a_method(attributes, error, problem):
    with pytest.raises(error, match=problem):
        register_method(type("Broken", (RandomSearch,), attributes))
    assert "Broken" not in METHODS
    with pytest.raises(TypeError, match="expects a vigor.methods.Method subclass"):
        register_method(PolicyConfig)


def test_an_entry_point_must_name_its_own_method():
    entry = EntryPoint("other", "extension.random_method:RandomSearch", names.METHOD_ENTRY_POINTS)
    with pytest.raises(ValueError, match="names the method 'random', not 'other'"):
        methods_registry._installed_method(entry)
    entry = EntryPoint("policy", "vigor.settings:PolicyConfig", names.METHOD_ENTRY_POINTS)
    with pytest.raises(TypeError, match="expects a vigor.methods.Method subclass"):
        methods_registry._installed_method(entry)


def test_a_method_from_an_installed_entry_point_runs_from_the_command_line_and_in_a_sweep(tmp_path):
    """An installed package's ``vigor.methods`` entry point makes the method known to ``vigor settings``,
    ``vigor train`` and a sweep, whose workers are processes of their own, without registering it in code."""
    env = _installed(tmp_path, names.METHOD_ENTRY_POINTS, "random = extension.random_method:RandomSearch")

    def vigor(*args: str) -> subprocess.CompletedProcess:
        command = [sys.executable, "-m", "vigor", *args]
        return subprocess.run(command, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600)

    result = vigor("settings", "planar-reacher", "--method", "random")
    assert result.returncode == 0 and "random.step_size" in result.stdout, result.stderr[-3000:]
    quick = ["--set", "evaluation.samples_per_component=4"]
    result = vigor("train", "planar-reacher", "--method", "random", "--iterations", "2", *quick, "--out", "r")
    assert result.returncode == 0, result.stderr[-3000:]
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["iterations"] == 2
    spec = tmp_path / "random.yaml"
    spec.write_text(
        "name: random-sweep\ngrids:\n  - tasks: [planar-reacher]\n    methods: [random]\n    seeds: [0]\n"
        "    set: [iterations=2, evaluation.samples_per_component=4]\n"
    )
    result = vigor("sweep", str(spec), "--jobs", "1", "--out", "sweep")
    assert result.returncode == 0, result.stderr[-3000:]
    result = vigor("sweep", "status", str(spec), "--out", "sweep")
    assert result.returncode == 0 and "done" in result.stdout, result.stdout + result.stderr[-3000:]


@pytest.mark.parametrize("name", names.METHODS)
def test_every_method_conforms(name, tmp_path):
    assert "resume" in check_method(METHODS[name], overrides=QUICK[name], workdir=tmp_path)


def test_a_method_of_ones_own_conforms(tmp_path):
    """Unregistered: check_method takes the sections and defaults its class declares."""
    checks = check_method(RandomSearch, overrides=["evaluation.samples_per_component=8"], workdir=tmp_path)
    assert checks == ("contract", "weights_only state", "policies", "state layout", "resume", "evaluation")


# ------------------------------------------------------------------------------------------ breaches
class ForgetsTheGenerator(RandomSearch):
    """Its checkpoint misses the generator, so a resumed run draws other steps."""

    def state_dict(self):
        return {"mixtures": self.mixtures.state_dict()}

    def load_state_dict(self, state):
        self.mixtures = type(self.mixtures).from_state_dict(state["mixtures"])


class PicklesAnObject(RandomSearch):
    def state_dict(self):
        return {**super().state_dict(), "log": Path("steps.txt")}  # a class the loader does not allow


class GrowsItsState(RandomSearch):
    def update(self, iteration, timer):
        metrics = super().update(iteration, timer)
        self.seen = torch.zeros(iteration + 1)
        return metrics

    def state_dict(self):
        return {**super().state_dict(), "seen": getattr(self, "seen", torch.zeros(0))}


class HandsOutFloat32(RandomSearch):
    def policies(self):
        return type(self.mixtures)(self.mixtures.means.float(), self.mixtures.chols.float())


@pytest.mark.parametrize(
    ("cls", "problem"),
    [
        (ForgetsTheGenerator, "resumed after its first iteration, iteration 1 has step_size="),
        (HandsOutFloat32, "policies() holds ['torch.float32'] tensors; the mixtures are float64"),
        (PicklesAnObject, "weights_only loader refuses"),
        (GrowsItsState, "seen is torch.float32 [2], this run's is torch.float32 [0]"),
    ],
)
def test_check_method_names_the_breach(cls, problem, tmp_path):
    with pytest.raises(ConformanceError) as error:
        check_method(cls, overrides=["evaluation.samples_per_component=4"], workdir=tmp_path)
    assert problem in str(error.value) and "\n" not in str(error.value), error.value


def test_check_method_names_what_a_method_leaves_unimplemented():
    from vigor.methods.driver import Method

    class NoState(Method):
        name = "no-state"

        def setup(self):
            pass

        def update(self, iteration, timer):
            return {}

    with pytest.raises(ConformanceError, match="implements no load_state_dict, state_dict"):
        check_method(NoState)


def test_check_task_names_the_breach(tmp_path):
    class LosesPrecision(ONE_LINK.make):
        def descriptors(self, trajectories, contexts):
            return super().descriptors(trajectories, contexts).double()

    class FailingExpert(ONE_LINK.make):
        def metrics(self, trajectories, contexts):
            metrics = super().metrics(trajectories, contexts)
            metrics["success_rate"] = torch.zeros_like(metrics["success_rate"])
            return metrics

    for make, problem in (
        (LosesPrecision, "descriptors are torch.float64: keep the input's precision torch.float32"),
        (FailingExpert, "the expert's demonstrations (raw trajectories) succeed 0.000 of the time"),
    ):
        with pytest.raises(ConformanceError) as error:
            check_task(
                dataclasses.replace(ONE_LINK, make=make), overrides=ONE_LINK_SETTINGS, workdir=tmp_path
            )
        assert problem in str(error.value), error.value
