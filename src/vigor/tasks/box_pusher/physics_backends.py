"""The stage simulator's stepping backends: three interchangeable ways of running a batch of episodes
from start states and a plan, returning the states at the schedule's sample steps.

* ``run_batch``: ``mujoco.batch.Batch``, stepped in segments (bounded memory);
* ``run_rollout``: ``mujoco.rollout``, the paths in chunks;
* ``run_threads``: one ``MjData`` per path stepped from Python on a thread pool.

All three give bit-identical states for any thread count and batch composition, so ``physics.simulate``
can pick any of them (``RUNNERS`` by name).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING

import mujoco
import mujoco.rollout
import numpy as np
from mujoco.batch import Batch

if TYPE_CHECKING:  # physics imports this module, so its types are imported for annotations only
    from vigor.tasks.box_pusher.physics import _Plan, _Schedule

# state samples are gathered in segments of this many physics steps (bounded memory)
_SEGMENT_STEPS = 250


def run_batch(
    model: mujoco.MjModel, qpos0: np.ndarray, schedule: _Schedule, plan: _Plan, nthread: int
) -> np.ndarray:
    """States ``[N, W, nq]`` (``qpos`` at ``schedule.sample_steps``) from a ``mujoco.batch.Batch``, stepped
    in segments so that only ``N x _SEGMENT_STEPS`` controls and records exist at a time."""
    n = len(plan)
    batch = Batch(model, n, nthread=nthread)
    batch.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
    batch.bind("qpos")[:] = qpos0
    samples = np.empty((n, len(schedule.sample_steps), model.nq))
    samples[:, 0] = qpos0  # sample_steps[0] is 0
    for first in range(0, schedule.num_steps, _SEGMENT_STEPS):
        count = min(_SEGMENT_STEPS, schedule.num_steps - first)
        record = batch.rollout(count, plan.controls(schedule, first, count), record=("qpos",))["qpos"]
        _gather(samples, schedule.sample_steps, record, first)
    return samples


def _gather(samples: np.ndarray, steps: np.ndarray, record: np.ndarray, first: int) -> None:
    """Copy the recorded states of the sample steps in ``first+1 ... first+len`` into ``samples``
    (``record[:, j]`` is the state after physics step ``first + j``, i.e. at step count ``first + j + 1``)."""
    wanted = np.flatnonzero((steps > first) & (steps <= first + record.shape[1]))
    samples[:, wanted] = record[:, steps[wanted] - first - 1]


def run_rollout(
    model: mujoco.MjModel, qpos0: np.ndarray, schedule: _Schedule, plan: _Plan, nthread: int
) -> np.ndarray:
    """As ``run_batch`` with ``mujoco.rollout``: it records the whole horizon, so the paths go in chunks
    (the solver's warm start is not part of the state it takes, so the horizon cannot be split). The
    ``mjSTATE_FULLPHYSICS`` state is time, qpos, qvel (the scene has no actuator or plugin state)."""
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate = mujoco.mj_stateSize(model, spec)
    data = mujoco.MjData(model)
    initial = np.empty((len(plan), nstate))
    for i, q in enumerate(qpos0):
        mujoco.mj_resetData(model, data)
        data.qpos[:] = q
        mujoco.mj_getState(model, data, initial[i], spec)
    chunk = max(nthread, int(2**25 // (schedule.num_steps * (nstate + 4) * 8)))  # ~32 MiB of records
    datas = [mujoco.MjData(model) for _ in range(nthread)]
    samples = np.empty((len(plan), len(schedule.sample_steps), model.nq))
    samples[:, 0] = qpos0
    with mujoco.rollout.Rollout(nthread=nthread) as pool:
        for start in range(0, len(plan), chunk):
            part = slice(start, start + chunk)
            control = plan[part].controls(schedule, 0, schedule.num_steps)
            state, _ = pool.rollout(model, datas, initial[part], control)
            _gather(samples[part], schedule.sample_steps, state[:, :, 1 : 1 + model.nq], 0)
    return samples


def run_threads(
    model: mujoco.MjModel, qpos0: np.ndarray, schedule: _Schedule, plan: _Plan, nthread: int
) -> np.ndarray:
    """As ``run_batch`` with one ``MjData`` per path stepped from Python on a thread pool."""
    steps = schedule.sample_steps
    samples = np.empty((len(plan), len(steps), model.nq))

    def run(i: int) -> None:
        data = mujoco.MjData(model)
        data.qpos[:] = qpos0[i]
        samples[i, 0] = qpos0[i]
        control = plan[i : i + 1].controls(schedule, 0, schedule.num_steps)[0]
        done, hold = 0, schedule.control_period
        for j, target in enumerate(steps[1:], start=1):
            while done < target:  # step hold by hold, stopping at the sample steps
                count = min(hold - done % hold, target - done)
                data.ctrl[:] = control[done]
                mujoco.mj_step(model, data, nstep=count)
                done += count
            samples[i, j] = data.qpos

    with ThreadPoolExecutor(max_workers=nthread) as pool:
        list(pool.map(run, range(len(plan))))
    return samples


RUNNERS = {"batch": run_batch, "rollout": run_rollout, "threads": run_threads}
