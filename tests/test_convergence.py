"""``training.stop: converged``: the rule reads only the train contexts' metrics, a converged run is the
prefix of the fixed run of the same seed (so the rule can be judged on fixed runs offline), and it
resumes like any run."""

from __future__ import annotations

import csv

import pytest

from vigor.config import TrainingConfig
from vigor.methods import METHODS
from vigor.methods.stopping import converged, converged_at
from vigor.runner import resolve_config, train
from vigor.testing import QUICK_VIGOR, check_method


def _rows(success, distinct, every=1):
    """Rows as metrics.csv has them: evaluated every ``every`` iterations (the others empty), and a test
    column that the rule must never read."""
    return [
        {
            "iteration": str(i),
            "train/success_rate": str(s) if i % every == 0 else "",
            "train/distinct_solutions": str(d) if i % every == 0 else "",
            "test/success_rate": "nan",
        }
        for i, (s, d) in enumerate(zip(success, distinct, strict=True))
    ]


RULE = TrainingConfig(stop="converged", window=3, min_iterations=4)


@pytest.mark.parametrize(
    ("success", "distinct", "training", "stop"),
    [
        # success flat from iteration 1, distinct's best at 2: no new best in iterations 3-5, stop after 5
        ([0.5, 1, 1, 1, 1, 1, 1], [1, 2, 3, 3, 2, 3, 3], RULE, 5),
        # a new best of distinct at 5 restarts the window: stop after 8
        ([1] * 10, [1, 2, 3, 3, 3, 4, 4, 4, 4, 4], RULE, 8),
        # min_iterations: flat from the start, but not before 6 iterations
        ([1] * 8, [2] * 8, TrainingConfig(stop="converged", window=1, min_iterations=6), 5),
        # a rise within the tolerance is no new best: after 3, 0.96 beats 0.9 by more than 0.05; after 4,
        # 0.97 beats 0.95 by less
        ([0.5, 0.9, 0.95, 0.96, 0.97, 0.98], [1] * 6, TrainingConfig("converged", 2, 1, 0.05), 4),
        # fixed: never by the rule
        ([1] * 8, [2] * 8, TrainingConfig(stop="fixed", window=1, min_iterations=1), None),
        # still improving: never
        ([0.1 * i for i in range(10)], [1] * 10, RULE, None),
    ],
)
def test_the_rule_stops_after_window_iterations_without_a_new_best(success, distinct, training, stop):
    assert converged_at(_rows(success, distinct), training) == stop


def test_the_rule_stops_only_on_an_evaluated_iteration_and_needs_its_metrics():
    rows = _rows([1] * 9, [2] * 9, every=2)  # evaluated at 0, 2, 4, 6, 8
    assert converged_at(rows, TrainingConfig(stop="converged", window=2, min_iterations=4)) == 4
    without = [{k: v for k, v in row.items() if not k.startswith("train/")} for row in rows]
    assert converged_at(without, RULE) is None  # a method without train metrics stops by iterations only
    assert not converged([], RULE)


def test_a_window_of_nan_metrics_is_not_convergence():
    rows = _rows([1, 1, 1, 1, 1, 1], [2, 2, 2, 2, 2, 2])
    for row in rows[1:]:
        row["train/distinct_solutions"] = "nan"  # diverged: no new best, and no value at all
    assert converged_at(rows, RULE) is None


QUICK = [
    *QUICK_VIGOR,
    "policy.samples_per_component=352",
    "data.num_train_contexts=3",
    "data.num_test_contexts=2",
]
#: with a tolerance no metric can beat, the rule stops as soon as its window and minimum allow: after 2
STOPS_EARLY = [
    "training.stop=converged",
    "training.window=2",
    "training.min_iterations=3",
    "training.tolerance=10",
]


def _metrics(run):
    with (run / "metrics.csv").open(newline="") as handle:
        return [{k: v for k, v in row.items() if k != "wall_time_s"} for row in csv.DictReader(handle)]


def test_a_converged_run_is_the_prefix_of_the_fixed_run_of_its_seed(tmp_path):
    """Stopping changes nothing before the stop: the converged run's rows are the fixed run's first rows,
    and the rule applied to the fixed run's rows afterwards finds the same iteration (which is how
    benchmarks/convergence.py judges the rule on runs that ran their fixed iterations)."""
    fixed = train(
        resolve_config("planar-reacher", "vigor", overrides=QUICK, iterations=5, seed=2), tmp_path / "fixed"
    )
    config = resolve_config("planar-reacher", "vigor", overrides=[*QUICK, *STOPS_EARLY], iterations=5, seed=2)
    stopped = train(config, tmp_path / "converged")
    assert stopped["converged"] is True and stopped["iterations"] == 3 and fixed["iterations"] == 5
    assert "converged" not in fixed
    rows = _metrics(tmp_path / "converged")
    assert rows == _metrics(tmp_path / "fixed")[:3]
    assert converged_at(_metrics(tmp_path / "fixed"), config.training) == 2


def test_a_converged_run_stops_and_resumes_like_any_run(tmp_path):
    checks = check_method(METHODS["vigor"], overrides=[*QUICK, *STOPS_EARLY], iterations=6, workdir=tmp_path)
    assert "resume" in checks
    assert len(_metrics(tmp_path / "full")) == 3
