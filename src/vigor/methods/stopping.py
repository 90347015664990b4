"""When a run stops early: ``training.stop: converged`` (:class:`~vigor.config.TrainingConfig`).

The paper trains "until convergence"; this rule reads only the train contexts' metrics of the evaluated
iterations, never a test-context one, so stopping cannot select on the test split. The driver asks
:func:`converged` after every row; ``benchmarks/convergence.py`` replays it over a finished run with
:func:`converged_at` (the rule's validation is in ``docs/decisions.md``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from vigor.config import TrainingConfig

#: The train-context metrics that ``training.stop: converged`` watches (both larger-is-better).
CONVERGENCE_METRICS = ("train/success_rate", "train/distinct_solutions")


def converged(rows: Sequence[Mapping[str, Any]], training: TrainingConfig) -> bool:
    """Whether a run whose ``metrics.csv`` rows so far are ``rows`` (numbers or their text) stops now by
    ``training`` (:class:`~vigor.config.TrainingConfig`): with ``stop: converged``, the last row is an
    evaluated iteration ``i`` with ``i + 1 >= min_iterations``, and no metric of
    :data:`CONVERGENCE_METRICS` rose above its best before the last ``window`` iterations by more than
    ``tolerance`` within them. No test-context metric is read. A run that logs none of the metrics only
    stops by its ``iterations``."""
    if training.stop != "converged" or not rows:
        return False
    last = int(float(rows[-1]["iteration"]))
    if last + 1 < training.min_iterations or rows[-1].get(CONVERGENCE_METRICS[0]) in (None, ""):
        return False
    for metric in CONVERGENCE_METRICS:
        values = [
            (int(float(row["iteration"])), float(row[metric]))
            for row in rows
            if row.get(metric) not in (None, "")
        ]
        before = [v for i, v in values if i <= last - training.window and math.isfinite(v)]
        recent = [v for i, v in values if i > last - training.window and math.isfinite(v)]
        if not before or not recent or max(recent) > max(before) + training.tolerance:  # NaN: not converged
            return False
    return True


def converged_at(rows: Sequence[Mapping[str, Any]], training: TrainingConfig) -> int | None:
    """The iteration after which :func:`converged` stops a run whose rows are ``rows`` (None: never): what
    the rule would have saved on a run that ran its fixed ``iterations`` (benchmarks/convergence.py)."""
    for end in range(1, len(rows) + 1):
        if converged(rows[:end], training):
            return int(float(rows[end - 1]["iteration"]))
    return None
