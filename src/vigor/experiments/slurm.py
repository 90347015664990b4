"""The Slurm launcher: one submitit job per run (in a job array), preempted runs checkpoint and requeue.

Each job runs :func:`vigor.experiments.sweep.attempt_in_process` for its run. Slurm sends SIGUSR1
``signal_delay_s`` seconds before the time limit (``sbatch --signal=USR1@90``), and a preemption or
``scancel --signal=USR1`` sends it at any time; SIGTERM (``scontrol requeue``, a preemption without notice)
is treated alike. The training stops at its next safe point with its checkpoint written
(:func:`vigor.runtime.stop_at_safe_points`), then hands over to submitit's own handler, which calls
:meth:`SweepJob.checkpoint` and requeues the job. The requeued job attempts the run again, which resumes
from that checkpoint: training is deterministic across resumes, so a run preempted any number of times
ends with the summary of an uninterrupted one. Only time-limit requeues count against
``max_num_timeout``; preemptions are unlimited.

submitit writes its own job files and logs to ``OUT/.sweep/slurm/``.
"""

from __future__ import annotations

import contextlib
import os
import signal
from pathlib import Path
from typing import Any

from vigor.errors import RunInterrupted, UserError, writing
from vigor.experiments.records import bookkeeping, record_failure, record_spec
from vigor.experiments.spec import SweepRun, SweepSpec, load_spec
from vigor.experiments.sweep import attempt_in_process, todo
from vigor.machine import SPIN_COUNT_VARIABLE, WAIT_POLICY_VARIABLE, available_cores, wait_settings
from vigor.runtime import configure_threads

#: Defaults of the Slurm settings (a spec's ``slurm`` mapping and the command line override them).
SLURM_DEFAULTS = {"time_min": 240, "mem_gb": 8, "cpus_per_task": 1, "array_parallelism": 256}
#: The job script's lines before the run (submitit's ``slurm_setup``): OpenMP's threads from the job's
#: CPUs, and the brief spin and passive waiting unless the user chose either (vigor.machine.wait_settings),
#: all set before Python starts.
JOB_SETUP = [
    'export OMP_NUM_THREADS="${SLURM_CPUS_PER_TASK:-1}" MKL_NUM_THREADS="${SLURM_CPUS_PER_TASK:-1}"',
    f'[ -n "${{{WAIT_POLICY_VARIABLE}+set}}${{{SPIN_COUNT_VARIABLE}+set}}" ] || export '
    + " ".join(f"{name}={value}" for name, value in wait_settings({}).items()),
]
#: The signal submitit asks Slurm to send before the time limit; set before submitit is imported.
PREEMPT_SIGNAL = "USR1"


class SweepJob:
    """The callable a Slurm job runs: one attempt at one run of a sweep (picklable: the spec file, the
    output root and the run's id).

    submitit treats a callable with a ``checkpoint`` method as checkpointable: on the preemption signal it
    calls it and requeues the job with what it returns.
    """

    def __init__(self, spec_file: Path, out: Path, run_id: str) -> None:
        self.spec_file, self.out, self.run_id = Path(spec_file), Path(out), run_id

    def __call__(self) -> str:
        # the job's cpus_per_task, whatever OMP_NUM_THREADS the submitting shell exported (sbatch passes
        # the submitter's environment on; the job script also sets it, :data:`JOB_SETUP`)
        configure_threads(available_cores())
        try:
            spec = load_spec(self.spec_file, self.out)
            run = next((run for run in spec.runs if run.id == self.run_id), None)
            if run is None:
                raise UserError(
                    f"{spec.file}: has no run {self.run_id} (was the spec changed after submission?)"
                )
        except UserError as error:  # recorded, so that `vigor sweep status` shows it (not a pending run)
            with contextlib.suppress(UserError):  # a root it cannot write to: the job's log still says why
                record_failure(self.out, self.run_id, str(error))
            raise
        try:
            return attempt_in_process(spec.out, run)
        except RunInterrupted:
            # the checkpoint is written; submitit's handler (restored when training left its safe-point
            # block) checkpoints this callable and requeues the job, then exits
            signal.raise_signal(_submitit_signal())
            raise

    def checkpoint(self) -> Any:
        """What submitit resubmits on requeue: the same attempt (it resumes from the run's checkpoint)."""
        import submitit  # the slurm extra

        return submitit.helpers.DelayedSubmission(self)


def _submitit_signal() -> signal.Signals:
    from submitit.core.job_environment import JobEnvironment  # the slurm extra

    return getattr(signal, f"SIG{JobEnvironment.USR_SIG}")


def slurm_settings(spec: SweepSpec, overrides: dict[str, Any]) -> dict[str, Any]:
    """The Slurm settings of a submission: the defaults, then the spec's, then the command line's."""
    return {**SLURM_DEFAULTS, **spec.slurm, **{k: v for k, v in overrides.items() if v is not None}}


def submit_slurm(spec: SweepSpec, settings: dict[str, Any], runs: list[SweepRun] | None = None) -> list[Any]:
    """Submit every run still to do (or ``runs``) as one job array; returns submitit's jobs."""
    os.environ.setdefault("SUBMITIT_PREEMPT_SIGNAL", PREEMPT_SIGNAL)  # read when submitit is imported
    try:
        import submitit  # the slurm extra: only this launcher needs it
    except ImportError as error:
        raise UserError(f"--launcher slurm needs submitit (pip install 'vigor[slurm]'): {error}") from None
    runs = todo(spec) if runs is None else runs
    record_spec(spec)
    if not runs:
        return []
    folder = bookkeeping(spec.out) / "slurm" / "%j"
    # only time-limit requeues count against max_num_timeout; preemptions are unlimited
    executor = submitit.AutoExecutor(folder=folder, cluster="slurm", slurm_max_num_timeout=100)
    parameters: dict[str, Any] = {
        "timeout_min": settings["time_min"],
        "mem_gb": settings["mem_gb"],
        "cpus_per_task": settings["cpus_per_task"],
        "slurm_array_parallelism": settings["array_parallelism"],
        "name": f"vigor-{spec.name}",
        "slurm_setup": JOB_SETUP,
    }
    if settings.get("partition"):
        parameters["slurm_partition"] = settings["partition"]
    executor.update_parameters(**parameters)
    spec_file, out = spec.file.resolve(), spec.out.resolve()
    with executor.batch():  # one job array; each job's function is the checkpointable SweepJob itself
        pending = [executor.submit(SweepJob(spec_file, out, run.id)) for run in runs]
    jobs = list(pending)
    record = bookkeeping(spec.out) / "slurm" / "jobs.tsv"
    with writing(record, "the jobs were submitted: see squeue"), record.open("a") as handle:
        for job, run in zip(jobs, runs, strict=True):
            handle.write(f"{job.job_id}\t{run.id}\n")
    return jobs
