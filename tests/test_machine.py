"""The thread count a run takes: ``--threads``, else ``OMP_NUM_THREADS``, else every core it may use."""

from __future__ import annotations

import os

import pytest
import torch

from vigor.errors import UserError
from vigor.machine import (
    THREADS_VARIABLE,
    WAIT_POLICY_VARIABLE,
    available_cores,
    thread_count,
    wait_passively,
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


def test_openmp_waits_passively_unless_the_user_chose(monkeypatch):
    monkeypatch.delenv(WAIT_POLICY_VARIABLE, raising=False)
    wait_passively()
    assert os.environ[WAIT_POLICY_VARIABLE] == "PASSIVE"
    monkeypatch.setenv(WAIT_POLICY_VARIABLE, "ACTIVE")
    wait_passively()
    assert os.environ[WAIT_POLICY_VARIABLE] == "ACTIVE"
