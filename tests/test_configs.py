"""The packaged experiment configs: one per paper task and trajectory method, with the paper's Tables 2, 3,
6, 7; and the checks every setting gets when a config is resolved."""

from __future__ import annotations

import dataclasses
import itertools
import math
import typing

import pytest
from typer.testing import CliRunner

from vigor import names
from vigor.cli import app
from vigor.config import DataConfig, EvaluationConfig, Range, TrainingConfig
from vigor.errors import UserError
from vigor.runner import resolve_config
from vigor.settings import METHOD_SECTIONS

METHODS = ("vigor", "drex", "bc-t", "bcgmm-t")
PAPER_TASKS = list(names.PAPER_TASKS)  # the paper's tables; a task added or registered has its own values


@pytest.mark.parametrize(("task", "method"), list(itertools.product(PAPER_TASKS, METHODS)))
def test_every_task_has_a_config_for_every_trajectory_method(task: str, method: str) -> None:
    config = resolve_config(task, method)
    demos_per_context = {"planar-reacher": 5, "panda-reacher": 5, "box-pusher": 3}[task]  # Table 1
    assert config.data.num_train_contexts == 6 and config.data.demos_per_context == demos_per_context


# (layers, channels, kernel) of the VIGOR discriminators (Table 2) and the D-REX reward nets (Table 3);
# D-REX: (EM components, total samples, noise levels, maximum multiplier, reward scale)
VIGOR = {"planar-reacher": (2, 32, 5), "panda-reacher": (3, 64, 7), "box-pusher": (4, 128, 7)}
DREX_NET = {"planar-reacher": (2, 64, 5), "panda-reacher": (2, 64, 7), "box-pusher": (4, 64, 7)}
DREX = {
    "planar-reacher": (3, 8192, 5, 5.0, 100.0),
    "panda-reacher": (1, 16384, 10, 10.0, 1000.0),
    "box-pusher": (1, 16384, 5, 2.0, 1000.0),
}
# (layers, width) of BC(T) (Table 6) and BC-GMM(T) (Table 7)
BC_T = {"planar-reacher": (4, 256), "panda-reacher": (4, 64), "box-pusher": (3, 128)}
BCGMM_T = {"planar-reacher": (4, 64), "panda-reacher": (3, 64), "box-pusher": (3, 128)}


@pytest.mark.parametrize("task", PAPER_TASKS)
def test_paper_hyperparameters_are_the_defaults(task: str) -> None:
    vigor = resolve_config(task, "vigor").discriminator
    assert (vigor.layers, vigor.channels, vigor.kernel_size, vigor.batch_size) == (*VIGOR[task], 64)
    assert (vigor.num_discriminators, vigor.dropout, vigor.batch_norm) == (5, 0.2, False)

    drex = resolve_config(task, "drex")
    net = drex.discriminator
    assert (net.layers, net.channels, net.kernel_size, net.batch_size) == (*DREX_NET[task], 128)
    assert (net.learning_rate, net.batch_norm, net.dropout, net.validation_split) == (3e-5, True, 0.2, 0.1)
    d = drex.drex
    drex_values = (d.em_components, d.num_samples, d.noise_levels, d.max_noise_multiplier, d.reward_alpha)
    assert drex_values == DREX[task]
    assert d.base_noise == 0.3 and drex.policy.kl_bound == 0.2

    for method, table, components in (("bc-t", BC_T, 1), ("bcgmm-t", BCGMM_T, 5)):
        bc = resolve_config(task, method).bc
        assert (bc.layers, bc.width, bc.num_components, bc.batch_size) == (*table[task], components, 4)
        assert (bc.learning_rate, bc.entropy_weight, bc.epochs, bc.train_mixture_weights) == (
            3e-4,
            1e-3,
            30000,
            False,
        )


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("policy.num_components=0", "must be in [1, 256]"),
        ("policy.kl_bound=0", "must be in (0, 100]"),
        ("policy.kl_bound=nan", "finite"),
        ("policy.kl_bound=.inf", "finite"),
        ("discriminator.dropout=1.5", "must be in [0, 0.95]"),
        ("discriminator.architecture=transformer", "choose from ['cnn', 'mlp', 'lstm']"),
        ("discriminator.reward_precision=float16", "choose from ['auto', 'float32', 'bfloat16']"),
        ("discriminator.kernel_size=4", "odd kernel size"),
        ("evaluation.every=0", "must be in [1, inf)"),
        ("policy.samples_per_component=10", "quadratic surrogate"),
        ("method=drex", "cannot change the run's method"),
        ("drex.noise_levels=3", "unknown config key 'drex' (the keys: data, descriptor, discriminator,"),
        ("policy.samples=3", "unknown config key 'policy.samples' (the keys of policy: init_covariance,"),
    ],
)
def test_bad_settings_are_refused_when_the_config_is_resolved(override: str, message: str) -> None:
    with pytest.raises(UserError) as error:
        resolve_config("planar-reacher", "vigor", overrides=[override])
    assert message in str(error.value) and "\n" not in str(error.value)


def test_a_run_carries_only_its_methods_sections() -> None:
    assert set(resolve_config("planar-reacher", "vigor").sections) == {"policy", "discriminator"}
    assert set(resolve_config("planar-reacher", "drex").sections) == {"policy", "discriminator", "drex"}
    assert set(resolve_config("planar-reacher", "bc-t").to_dict()) >= {"bc", "data", "evaluation"}
    assert "policy" not in resolve_config("planar-reacher", "bc-t").to_dict()


# ------------------------------------------------------------------------------------------ data layout
@pytest.mark.parametrize("task", PAPER_TASKS)
def test_a_task_declares_its_data_layout_once(task: str) -> None:
    """Only the task's configs/data.yaml holds a data section, and every method resolves to it."""
    from vigor.config import read_yaml
    from vigor.methods import METHODS as ALL_METHODS
    from vigor.settings import task_facts
    from vigor.tasks import task_spec

    spec = task_spec(task)
    with_data = sorted(path.name for path in spec.configs.glob("*.yaml") if "data" in read_yaml(path))
    assert with_data == ["data.yaml"]
    layout = read_yaml(task_facts(task).config_file("data"))["data"]
    for method in ALL_METHODS:
        data = resolve_config(task, method).data
        assert {key: getattr(data, key) for key in layout} == layout, method


def test_the_methods_of_a_sweep_share_one_split_per_seed(tmp_path) -> None:
    """A two-method sweep of one seed gives both runs the same train and test contexts; a spec whose
    methods of one variant would use different splits is refused when it is loaded (as --dry-run does)."""
    import json  # YAML without aliases (safe_dump writes aliases for repeated lists, which specs refuse)

    from vigor.experiments.spec import load_spec
    from vigor.runner import prepare

    grid = {"tasks": ["planar-reacher"], "methods": ["vigor", "bc-t"], "seeds": [3]}
    spec_file = tmp_path / "two.yaml"
    spec_file.write_text(json.dumps({"name": "two", "out": str(tmp_path / "out"), "grids": [grid]}))
    splits = []
    for run in load_spec(spec_file).runs:
        data = prepare(run.config())[1]
        splits.append((data.train_ids.tolist(), data.test_ids.tolist()))
    assert len(splits) == 2 and splits[0] == splits[1]
    other = {**grid, "methods": ["bc-t"], "set": ["data.demos_per_context=3"]}
    spec_file.write_text(
        json.dumps(
            {"name": "two", "out": str(tmp_path / "out"), "grids": [{**grid, "methods": ["vigor"]}, other]}
        )
    )
    with pytest.raises(UserError, match=r"different train/test splits \(data.demos_per_context\)"):
        load_spec(spec_file)


@pytest.mark.parametrize(
    ("file", "text", "problem"),
    [
        (
            "data.yaml",
            "data:\n  demos_per_context: 4\npolicy:\n  num_components: 2\n",
            "holds only the data section",
        ),
        ("vigor.yaml", "data:\n  demos_per_context: 4\n", "a method's config holds no data section"),
    ],
)
def test_a_misplaced_data_section_is_one_line(tmp_path, monkeypatch, file, text, problem) -> None:
    import dataclasses
    import shutil

    from vigor import settings
    from vigor.tasks import task_spec

    spec = task_spec("planar-reacher")
    configs = tmp_path / "configs"
    shutil.copytree(spec.configs, configs)
    (configs / file).write_text(text)
    facts = dataclasses.replace(settings.task_facts("planar-reacher"), configs=configs)
    monkeypatch.setattr(settings, "task_facts", lambda name: facts)
    with pytest.raises(UserError, match=problem):
        resolve_config("planar-reacher", "vigor")


def _range_fields():
    import dataclasses
    import typing

    from vigor.config import DataConfig, EvaluationConfig, Range
    from vigor.settings import METHOD_SECTIONS

    classes = {DataConfig, EvaluationConfig} | {
        c for sections in METHOD_SECTIONS.values() for c in sections.values()
    }
    found = []
    for cls in sorted(classes, key=lambda c: c.__name__):
        hints = typing.get_type_hints(cls, include_extras=True)
        for f in dataclasses.fields(cls):
            base, *extras = typing.get_args(hints[f.name]) or (hints[f.name],)
            bounds = next((e for e in extras if isinstance(e, Range)), None)
            if bounds is not None:
                found.append((cls, f.name, base, bounds))
    return found


RANGE_FIELDS = _range_fields()


def test_every_section_checks_its_fields_when_built_and_when_set() -> None:
    """Whichever path builds a section (a library call, --set, a run's config.yaml), an out-of-range or
    mistyped value is a UserError naming the field, when built and when assigned; a valid one is kept."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    assert len(RANGE_FIELDS) > 40
    values = st.one_of(st.integers(-(10**11), 10**11), st.floats(allow_nan=True, allow_infinity=True))

    @settings(max_examples=400, deadline=None)
    @given(st.sampled_from(RANGE_FIELDS), values)
    def check(case, value):
        cls, name, base, bounds = case
        valid = (
            (base is float or isinstance(value, int))
            and (not isinstance(value, float) or math.isfinite(value))
            and value in bounds
        )
        if valid:
            assert getattr(cls(**{name: value}), name) == value
            section = cls()
            setattr(section, name, value)
            assert getattr(section, name) == value
        else:
            with pytest.raises(UserError, match=name):
                cls(**{name: value})
            with pytest.raises(UserError, match=name):
                setattr(cls(), name, value)

    check()


# ------------------------------------------------------------------ every field of every method, refused
def _invalid_value(annotation) -> str:
    """A ``--set`` value that the field's annotation refuses: outside its range, no choice, a wrong type."""
    bounds = None
    if typing.get_origin(annotation) is typing.Annotated:
        annotation, *extras = typing.get_args(annotation)
        bounds = next((extra for extra in extras if isinstance(extra, Range)), None)
    if bounds is not None and bounds.low is not None:
        low = bounds.low if bounds.low_open else bounds.low - 1
        return str(int(low) if float(low).is_integer() else low)
    if bounds is not None and bounds.high is not None:
        return str(bounds.high * 10 + 1)
    if typing.get_origin(annotation) is typing.Literal:
        return "no-such-choice"
    return "[1, 2]"  # a list, which no scalar or string field takes


def _every_field():
    for method, sections in METHOD_SECTIONS.items():
        every = {"data": DataConfig, "evaluation": EvaluationConfig, "training": TrainingConfig, **sections}
        for section, cls in every.items():
            hints = typing.get_type_hints(cls, include_extras=True)
            for field in dataclasses.fields(cls):
                yield method, f"{section}.{field.name}", _invalid_value(hints[field.name])


@pytest.mark.parametrize(("method", "key", "value"), list(_every_field()))
def test_an_invalid_setting_of_any_method_leaves_no_run_directory(tmp_path, method, key, value) -> None:
    out = tmp_path / "run"
    args = ["train", "planar-reacher", "--method", method, "--set", f"{key}={value}", "--out", str(out)]
    result = CliRunner().invoke(app, args)
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error: "), result.output
    assert key.split(".")[-1] in lines[0], result.output
    assert not out.exists(), sorted(p.name for p in out.iterdir())
