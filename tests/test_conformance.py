"""vigor.testing's conformance checks on every registered task and every method: the built-in ones, a task
registered from a test, one from an installed package's entry point, and a method that lives in the
tests; and that each check catches the breach it names."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from extension.one_link_reacher import SPEC as ONE_LINK
from extension.random_method import RandomSearch

from vigor import names
from vigor.methods import METHODS
from vigor.settings import PolicyConfig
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


def test_a_task_from_an_installed_entry_point_conforms_and_trains_from_the_command_line(tmp_path):
    """An installed package's ``vigor.tasks`` entry point (a dist-info folder on the path, as pip writes
    it) makes the task known to the registry and the command line without registering it in code."""
    site = tmp_path / "site"
    info = site / "one_link_package-1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: one-link-package\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(
        f"[{names.TASK_ENTRY_POINTS}]\none-link-reacher = extension.one_link_reacher:SPEC\n"
    )
    tests = Path(__file__).parent
    env = {"PYTHONPATH": f"{site}:{tests}", "OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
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


@pytest.mark.parametrize("name", names.METHODS)
def test_every_method_conforms(name, tmp_path):
    assert "resume" in check_method(METHODS[name], overrides=QUICK[name], workdir=tmp_path)


def test_a_method_of_ones_own_conforms(tmp_path):
    checks = check_method(
        RandomSearch, sections={"policy": PolicyConfig}, overrides=["evaluation.samples_per_component=8"],
        workdir=tmp_path,
    )  # fmt: skip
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


@pytest.mark.parametrize(
    ("cls", "problem"),
    [
        (ForgetsTheGenerator, "resumed after its first iteration, iteration 1 has step_size="),
        (PicklesAnObject, "weights_only loader refuses"),
        (GrowsItsState, "seen is torch.float32 [2], this run's is torch.float32 [0]"),
    ],
)
def test_check_method_names_the_breach(cls, problem, tmp_path):
    with pytest.raises(ConformanceError) as error:
        check_method(
            cls, sections={"policy": PolicyConfig}, overrides=["evaluation.samples_per_component=4"],
            workdir=tmp_path,
        )  # fmt: skip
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
