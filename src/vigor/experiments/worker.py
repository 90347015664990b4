"""One attempt at one run of a sweep, as its own process (what the local launcher starts)::

    python -m vigor.experiments.worker SPEC OUT RUN_ID

Exit status 0 when this attempt finished the run (or resumed it to the end), 3 when it was already done
(``skipped``), 4 when another process holds it (``running elsewhere``; ``sweep.NOTHING_TO_DO``), 2 with
one line on stderr for bad input (recorded as the run's failure), 128 + the signal's number when a signal
stopped it at a safe point (its checkpoint on disk), 130 with one line for a Ctrl-C before the run reached
its safe points (in the terminal, Ctrl-C reaches every worker of the sweep's process group, also one still
importing torch).

Like the program's entry (``vigor.__main__``), the worker installs its SIGINT handler before it imports the
library, so its imports are inside :func:`main` (named in tests/test_architecture.py).
"""

from __future__ import annotations

import sys

from vigor import interrupts


def main(argv: list[str] | None = None) -> int:
    interrupts.install()
    try:
        return _attempt(argv if argv is not None else sys.argv[1:])
    except KeyboardInterrupt:  # ends the process itself: see vigor.interrupts on code run from strings
        interrupts.exit_interrupted()
        raise  # not reached


def _attempt(argv: list[str]) -> int:
    from pathlib import Path

    from vigor.errors import ONE_LINE_ERRORS, RunInterrupted, UserError, exit_status
    from vigor.experiments.spec import load_spec
    from vigor.experiments.sweep import NOTHING_TO_DO, attempt_in_process
    from vigor.runtime import configure_threads

    spec_path, out, run_id = argv
    try:
        configure_threads()
        spec = load_spec(spec_path, Path(out))
        runs = {run.id: run for run in spec.runs}
        if run_id not in runs:
            raise UserError(f"{spec_path}: has no run {run_id}")
        outcome = attempt_in_process(spec.out, runs[run_id])
    except ONE_LINE_ERRORS as error:
        print(f"error: {error}", file=sys.stderr)
        return exit_status(error)
    except RunInterrupted as stop:
        print(str(stop), file=sys.stderr)
        return 128 + stop.signal_number
    print(f"{run_id}: {outcome}")
    return next((status for status, quiet in NOTHING_TO_DO.items() if quiet == outcome), 0)


if __name__ == "__main__":
    sys.exit(main())
