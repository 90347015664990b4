"""The figures of `vigor reproduce` from a sweep's own coordinates (issue 23, item 6): a method's label and
colour are its declaration (`vigor.names.METHOD_FACTS`), a task's extra panels and figures its
`TaskSpec`'s; Figure 7 draws any variant's VIGOR/EM+D-REX pair; a figure whose runs are off the paper's
settings says so in a footnote and in its CSV, one on the paper's settings does not.

The sweeps here are fake: a done run is its `config.yaml` and a `summary.json`, and Figure 7's
re-evaluation of a checkpoint is replaced by a made-up evaluation (the selection of its runs is what is
tested; tests/test_sweep.py draws it from real runs).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from types import SimpleNamespace

import matplotlib.pyplot as plt
import numpy as np
import pytest
import yaml
from matplotlib.colors import to_hex
from typer.testing import CliRunner

from vigor import names
from vigor.cli import app
from vigor.errors import UserError
from vigor.experiments import figures, records
from vigor.experiments.spec import SweepSpec, load_spec
from vigor.plots import plot_learning_curves
from vigor.runs import RunDirectory
from vigor.tasks import get_task


def write_spec(folder: Path, *grids: dict) -> Path:
    path = folder / "spec.yaml"
    values = {"name": "small", "out": str(folder / "out"), "grids": list(grids)}
    path.write_text(yaml.safe_dump(values, sort_keys=False))
    return path


def fake_done(spec: SweepSpec, skip: tuple[str, ...] = ()) -> None:
    """Every run of ``spec`` but those in ``skip`` done (its resolved config and a summary), the spec
    recorded for ``reproduce``."""
    for run in spec.runs:
        if run.id in skip:
            continue
        RunDirectory(run.directory).write_config(run.config())
        split = {"success_rate": 0.5, "success_rate_per_component": [0.5], "distance_to_target": 0.1}
        (run.directory / "summary.json").write_text(json.dumps({"train": split, "test": split}))
    records.record_spec(spec)


@pytest.fixture
def drawn(monkeypatch) -> list:
    """The matplotlib figures ``vigor reproduce`` finishes, kept for inspection after they are saved."""
    finished = []
    finish = figures._finish
    monkeypatch.setattr(figures, "_finish", lambda fig, *args: (finished.append(fig), finish(fig, *args)))
    return finished


def test_every_method_has_its_declaration_and_the_declarations_name_methods():
    assert set(names.METHOD_FACTS) == set(names.METHODS)
    assert names.method_facts("vigor").label == "VIGOR" and names.method_facts("drex").label == "EM+D-REX"
    assert names.method_facts("no-such-method") == names.MethodFacts("no-such-method", names.GREY)


def test_a_method_label_and_colour_come_from_its_declaration(tmp_path, monkeypatch, drawn):
    """A declared label is on the axis and a declared colour on the bar; an undeclared method is shown by
    its name in grey."""
    monkeypatch.setitem(names.METHOD_FACTS, "bc-t", names.MethodFacts("Declared BC", "#123456"))
    monkeypatch.delitem(names.METHOD_FACTS, "vigor")
    grid = {"tasks": ["planar-reacher"], "methods": ["vigor", "bc-t"], "seeds": [0]}
    spec = load_spec(write_spec(tmp_path, grid), resolve=False)
    done = {run.id: {"test": {"success_rate": 0.5}} for run in spec.runs}
    figures.draw_method_comparison(spec, done, figures.Figure(tmp_path / "f.png", tmp_path / "f.csv", []))
    (ax,) = drawn[0].axes
    assert [label.get_text() for label in ax.get_xticklabels()] == ["vigor", "Declared BC"]
    assert [to_hex(bar.get_facecolor()) for bar in ax.patches] == [names.GREY, "#123456"]


def test_the_box_pushers_extra_panel_is_its_declaration(tmp_path, drawn):
    """Figure 11 as drawn before the declarations: test success, then the Box Pusher's train distance."""
    grid = {"tasks": ["planar-reacher", "box-pusher"], "methods": ["vigor"], "seeds": [0]}
    spec = load_spec(write_spec(tmp_path, grid))
    fake_done(spec)
    figures.reproduce("figure6", spec.out, tmp_path / "fig")
    titles = [ax.get_title() for ax in drawn[0].axes]
    assert titles == [
        "planar-reacher: test success rate",
        "box-pusher: test success rate",
        "box-pusher: train distance to target",
    ]


def fake_evaluate_run(run: RunDirectory):  # noqa: ANN201 - evaluate_run's tuple
    """A made-up evaluation of ``run`` (2 components, 3 test contexts) in the shapes of a real one."""
    task = get_task("planar-reacher")
    rng = np.random.default_rng(0)
    contexts = task.sample_contexts(3, rng)
    evaluation = SimpleNamespace(
        component_metrics={"success_rate": np.full((3, 2), 0.5)},
        sample_paths=[rng.normal(size=(2, 4, 10, 2)) for _ in range(3)],  # [K, S, T, 2] per context
        mean_paths=rng.normal(size=(3, 2, 10, 2)),  # [C, K, T, 2]
    )
    return None, task, SimpleNamespace(test_contexts=contexts), {"test": evaluation}


def test_figure7_draws_the_pair_of_a_variant_not_called_default(tmp_path, monkeypatch, drawn):
    """The sweep's only VIGOR/EM+D-REX pair is in the variant `short`: Figure 7 draws each method's
    lowest done seed of it, and notes that the runs train shorter than the paper's."""
    monkeypatch.setattr(figures, "evaluate_run", fake_evaluate_run)
    grid = {"tasks": ["planar-reacher"], "methods": ["vigor", "drex"], "seeds": [0, 1, 2],
            "variants": {"short": ["iterations=5"]}}  # fmt: skip
    spec = load_spec(write_spec(tmp_path, grid))
    not_done = ("planar-reacher/vigor/short/seed0", "planar-reacher/drex/short/seed0")
    fake_done(spec, skip=(*not_done, "planar-reacher/drex/short/seed1"))
    figure = figures.reproduce("figure7", spec.out, tmp_path / "fig")
    assert figure.png.stat().st_size > 10_000 and figure.missing == []
    with figure.csv.open() as handle:
        rows = list(csv.DictReader(handle))
    drawn_runs = list(dict.fromkeys(row["run"] for row in rows if row["run"]))
    assert drawn_runs == ["planar-reacher/vigor/short/seed1", "planar-reacher/drex/short/seed2"]
    assert drawn[0].axes[0].get_title().startswith("VIGOR (short), planar-reacher, seed 1")
    assert figure.note == (
        "runs differ from the paper's settings: planar-reacher/vigor/short iterations 5 (paper 301); "
        "planar-reacher/drex/short iterations 5 (paper 310)"
    )
    assert [row["settings_note"] for row in rows if row["settings_note"]] == [figure.note]


def test_figure7_without_a_vigor_or_drex_run_is_one_line(tmp_path):
    spec = load_spec(write_spec(tmp_path, {"tasks": ["planar-reacher"], "methods": ["bc-t"], "seeds": [0]}))
    fake_done(spec)
    with pytest.raises(UserError, match="no VIGOR or EM[+]D-REX run") as error:
        figures.reproduce("figure7", spec.out, tmp_path / "fig")
    assert "\n" not in str(error.value)


def test_runs_off_the_paper_settings_get_a_footnote(tmp_path, drawn):
    """Fewer iterations than the packaged config: a footnote on the figure and a row of its CSV, four
    groups of runs named compactly (three, then "and 1 more")."""
    grid = {"tasks": ["planar-reacher", "panda-reacher"], "methods": ["vigor", "drex"], "seeds": [0, 1],
            "set": ["iterations=100"]}  # fmt: skip
    spec = load_spec(write_spec(tmp_path, grid))
    fake_done(spec)
    figure = figures.reproduce("figure6", spec.out, tmp_path / "fig")
    assert figure.note == (
        "runs differ from the paper's settings: planar-reacher/vigor iterations 100 (paper 301); "
        "planar-reacher/drex iterations 100 (paper 310); panda-reacher/vigor iterations 100 (paper 301); "
        "and 1 more"
    )
    assert figure.note in [text.get_text().replace("\n", " ") for text in drawn[0].texts]
    with figure.csv.open() as handle:
        notes = [row["settings_note"] for row in csv.DictReader(handle) if row["settings_note"]]
    assert notes == [figure.note]
    result = CliRunner().invoke(
        app, ["reproduce", "figure6", "--sweep-dir", str(spec.out), "--out", str(tmp_path)]
    )
    assert result.exit_code == 0 and f"note: {figure.note}" in result.output.replace("\n", " "), result.output


@pytest.mark.parametrize(
    "variants", [{"default": []}, {"default": [], "contexts-2": ["data.num_train_contexts=2"]}]
)
def test_runs_on_the_paper_settings_get_no_footnote(tmp_path, drawn, variants):
    """The packaged settings, and an ablation's variant that changes what the variants vary (its label
    shows it), are no difference."""
    grid = {"tasks": ["planar-reacher"], "methods": ["vigor", "bc-t"], "seeds": [0], "variants": variants}
    spec = load_spec(write_spec(tmp_path, grid))
    fake_done(spec)
    figure = figures.reproduce("figure6", spec.out, tmp_path / "fig")
    assert figure.note == ""
    assert not any("paper's settings" in text.get_text() for text in drawn[0].texts)
    with figure.csv.open() as handle:
        assert "settings_note" not in next(csv.reader(handle))


def test_a_behaviour_cloning_run_is_compared_by_its_epochs(tmp_path):
    grid = {"tasks": ["planar-reacher"], "methods": ["bc-t"], "seeds": [0], "set": ["bc.epochs=200"]}
    spec = load_spec(write_spec(tmp_path, grid))
    fake_done(spec)
    note = figures.reproduce("figure6", spec.out, tmp_path / "fig").note
    assert note == "runs differ from the paper's settings: planar-reacher/bc-t bc.epochs 200 (paper 30000)"


def test_learning_curves_leave_out_values_whose_span_overflows_an_axis(tmp_path, monkeypatch):
    """A column with 1e308 beside -1e308 (a diverged run, a damaged table) made matplotlib's axis layout
    fail; such values are left out of the curve, and the panel's title counts them."""
    rows = [
        {"iteration": str(i), "train/success_rate": value, "test/success_rate": "0.5"}
        for i, value in enumerate(["1e308", "-1e308", "0.25", "inf"])
    ]
    titles = []
    original = plt.Figure.savefig

    def keep_titles(figure, *args, **kwargs):
        titles.extend(ax.get_title() for ax in figure.axes)
        return original(figure, *args, **kwargs)

    monkeypatch.setattr(plt.Figure, "savefig", keep_titles)
    plot_learning_curves(rows, tmp_path / "curves.png")
    assert (tmp_path / "curves.png").stat().st_size > 1000
    assert titles[0] == "success rate (best component) (3 value(s) beyond +-1e300 not drawn)"
