"""The thread count a run takes: ``--threads``, else ``OMP_NUM_THREADS``, else every core it may use."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch

from vigor.errors import UserError
from vigor.experiments.slurm import JOB_SETUP
from vigor.machine import (
    SPIN_COUNT,
    SPIN_COUNT_VARIABLE,
    THREADS_VARIABLE,
    WAIT_POLICY_VARIABLE,
    available_cores,
    thread_count,
    wait_briefly,
    wait_settings,
)
from vigor.runtime import configure_threads


def test_threads_come_from_the_option_then_the_variable_then_the_cores(monkeypatch):
    monkeypatch.setenv(THREADS_VARIABLE, "3")
    assert thread_count(2) == 2
    assert thread_count() == 3
    monkeypatch.setenv(THREADS_VARIABLE, " 4,2 ")  # OpenMP's nested form: the outer level
    assert thread_count() == 4
    monkeypatch.delenv(THREADS_VARIABLE)
    monkeypatch.delenv("SLURM_CPUS_PER_TASK", raising=False)
    assert thread_count() == available_cores()
    if hasattr(os, "sched_getaffinity"):
        assert available_cores() == len(os.sched_getaffinity(0))
    monkeypatch.setenv("SLURM_CPUS_PER_TASK", "3")  # a Slurm job: its allocation, not the node's cores
    assert available_cores() == 3 and thread_count() == 3


@pytest.mark.parametrize("text", ["0", "-1", "two", "1.5", "100000"])
def test_a_bad_thread_variable_is_a_user_error(monkeypatch, text):
    monkeypatch.setenv(THREADS_VARIABLE, text)
    with pytest.raises(UserError, match=THREADS_VARIABLE):
        thread_count()


@pytest.mark.parametrize("requested", [0, -2, 5000])
def test_a_bad_thread_option_is_a_user_error(requested):
    with pytest.raises(UserError, match="--threads"):
        thread_count(requested)


def test_configure_threads_sets_torch():
    before = torch.get_num_threads()
    try:
        assert configure_threads(2) == 2 and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


BRIEF_SPIN = {WAIT_POLICY_VARIABLE: "PASSIVE", SPIN_COUNT_VARIABLE: str(SPIN_COUNT)}


def test_openmp_spins_briefly_then_sleeps_unless_the_user_chose(monkeypatch):
    assert wait_settings({}) == BRIEF_SPIN
    assert wait_settings({WAIT_POLICY_VARIABLE: "ACTIVE"}) == {}
    assert wait_settings({SPIN_COUNT_VARIABLE: "0"}) == {}
    monkeypatch.delenv(WAIT_POLICY_VARIABLE, raising=False)
    monkeypatch.delenv(SPIN_COUNT_VARIABLE, raising=False)
    wait_briefly()
    assert {name: os.environ[name] for name in BRIEF_SPIN} == BRIEF_SPIN
    monkeypatch.setenv(WAIT_POLICY_VARIABLE, "ACTIVE")
    monkeypatch.delenv(SPIN_COUNT_VARIABLE)
    wait_briefly()
    assert os.environ[WAIT_POLICY_VARIABLE] == "ACTIVE" and SPIN_COUNT_VARIABLE not in os.environ


def _openmp_settings(environ: dict[str, str]) -> dict[str, str]:
    """What torch's OpenMP runtime reports it uses, started after :func:`wait_briefly` in ``environ``."""
    code = "import vigor.machine; vigor.machine.wait_briefly(); import torch; torch.ones(4).sum()"
    environ = {**environ, "OMP_DISPLAY_ENV": "VERBOSE"}
    shown = subprocess.run([sys.executable, "-c", code], env=environ, capture_output=True, text=True)
    assert shown.returncode == 0, shown.stderr
    if "OPENMP DISPLAY ENVIRONMENT" not in shown.stdout + shown.stderr:
        pytest.skip("torch's OpenMP runtime does not display its settings (not GNU OpenMP)")
    settings = {}
    for line in (shown.stdout + shown.stderr).splitlines():
        name, equals, value = line.strip().partition(" = ")
        if equals:
            settings[name] = value.strip("'")
    return settings


def test_torchs_openmp_runs_with_the_brief_spin_or_the_users_choice():
    environ = {key: value for key, value in os.environ.items() if key not in BRIEF_SPIN}
    shown = _openmp_settings(environ)
    if SPIN_COUNT_VARIABLE not in shown:
        pytest.skip("torch's OpenMP runtime is not GNU OpenMP, which alone reads the spin count")
    assert (shown[WAIT_POLICY_VARIABLE], shown[SPIN_COUNT_VARIABLE]) == ("PASSIVE", str(SPIN_COUNT))
    assert _openmp_settings({**environ, SPIN_COUNT_VARIABLE: "7"})[SPIN_COUNT_VARIABLE] == "7"
    shown = _openmp_settings({**environ, WAIT_POLICY_VARIABLE: "ACTIVE"})  # spins for minutes
    assert (shown[WAIT_POLICY_VARIABLE], shown[SPIN_COUNT_VARIABLE]) == ("ACTIVE", "30000000000")


@pytest.mark.parametrize(
    ("chosen", "expected"),
    [
        ({}, ("PASSIVE", str(SPIN_COUNT))),
        ({WAIT_POLICY_VARIABLE: "ACTIVE"}, ("ACTIVE", "")),
        ({SPIN_COUNT_VARIABLE: "0"}, ("", "0")),
    ],
)
def test_a_slurm_job_script_sets_the_same_unless_the_user_chose(chosen, expected):
    environ = {key: value for key, value in os.environ.items() if key not in BRIEF_SPIN}
    script = "\n".join([*JOB_SETUP, f'echo "${WAIT_POLICY_VARIABLE},${SPIN_COUNT_VARIABLE}"'])
    shown = subprocess.run(["bash", "-c", script], env={**environ, **chosen}, capture_output=True, text=True)
    assert shown.returncode == 0 and tuple(shown.stdout.strip().split(",")) == expected
