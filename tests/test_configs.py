"""The packaged experiment configs: one per paper task and trajectory method, with the paper's Tables 2, 3,
6, 7; and the checks every setting gets when a config is resolved."""

from __future__ import annotations

import itertools

import pytest

from vigor import names
from vigor.errors import UserError
from vigor.runner import resolve_config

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
        ("drex.noise_levels=3", "unknown config key 'drex'"),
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
