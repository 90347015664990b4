"""Typed run configuration: dataclasses, loaded from YAML, overridable with ``--set key=value``.

Resolution order (later wins): the dataclass defaults, the packaged experiment file for the task and method
(``vigor/experiments/configs/<task>_<method>.yaml``, the paper's tables), a user ``--config`` file, the
``--set`` overrides, and the explicit CLI flags (``--seed``, ``--iterations``). The resolved config is saved
as ``config.yaml`` in every run directory.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from vigor.errors import UserError


@dataclass
class DataConfig:
    """Which demonstrations and contexts a run uses."""

    demos: str = "builtin"  #: ``builtin`` (synthetic expert) or the path of a dataset ``.npz``
    num_train_contexts: int = 6
    num_test_contexts: int = 6
    demos_per_context: int = 5
    #: ``promp``: expert descriptors from the ProMP fits (``weights``); ``raw``: from the demonstrated
    #: ``trajectories`` themselves (the paper's "Raw" ablation).
    demonstrations: str = "promp"


@dataclass
class PolicyConfig:
    """Per-context Gaussian mixtures over ProMP weights and their VIPS/MORE updates."""

    num_components: int = 5
    samples_per_component: int = 512
    kl_bound: float = 0.2
    init_mean_std: float = 1.0  #: initial means ~ N(0, init_mean_std^2 I)
    init_covariance: float = 1.0  #: initial covariances init_covariance * I


@dataclass
class DiscriminatorConfig:
    """The ensemble of discriminators (paper Table 2) and how it is trained."""

    architecture: str = "cnn"  #: ``cnn`` (1d-CNN), ``mlp`` (shared per-step MLP) or ``lstm``
    num_discriminators: int = 5
    layers: int = 2
    channels: int = 32  #: CNN channels, MLP width, LSTM hidden size
    kernel_size: int = 5
    dropout: float = 0.2
    batch_norm: bool = False
    loss: str = (
        "stepwise"  #: ``stepwise`` BCE on every step's logit or ``trajectory`` BCE on the summed logit
    )
    learning_rate: float = 3e-4
    batch_size: int = 64
    max_epochs: int = 50
    patience: int = 10
    warmup: int = 10
    validation_split: float = 0.1
    #: samples per chunk when the ensemble scores policy samples (speed only, results unchanged)
    chunk_size: int = 512
    #: precision of the reward pass over all policy samples: ``auto`` (bfloat16 on CPUs with AMX, else
    #: float32), ``float32`` or ``bfloat16``
    reward_precision: str = "auto"
    #: precision of the training passes, same choices: ``bfloat16`` is mixed precision (float32 weights,
    #: Adam and loss; bfloat16 convolutions via autocast), worth it for the large Box Pusher networks
    training_precision: str = "float32"


@dataclass
class EvaluationConfig:
    samples_per_component: int = 100
    every: int = 1  #: evaluate the policies every this many iterations (and always after the last)


@dataclass
class DrexConfig:
    """EM+D-REX (paper B.1, Table 3): EM mixtures of the demonstrations, noise-ranked samples, a ranking
    reward network (the ``discriminator`` section sets its architecture and training), then VIPS/MORE on
    ``reward_alpha * R(O) - log q(w)``."""

    em_components: int = 3  #: EM mixture components per training context
    base_noise: float = 0.3  #: covariance multiplier of the lowest noise level
    noise_levels: int = 5  #: levels with multipliers linspace(1, max_noise_multiplier, noise_levels)
    max_noise_multiplier: float = 5.0
    num_samples: int = 8192  #: ranked samples in total, spread over levels and training contexts
    reward_alpha: float = 100.0  #: scale of the learned return in the policy objective


@dataclass
class TrajectoryBCConfig:
    """BC(T) and BC-GMM(T) (paper B.3, Tables 6 and 7): an MLP from the context to a Gaussian (mixture)
    over ProMP weights."""

    layers: int = 4
    width: int = 256
    num_components: int = 1  #: 1 for BC(T); mixture components for BC-GMM(T)
    train_mixture_weights: bool = False  #: BC-GMM(T): learn the categorical weights (else uniform)
    learning_rate: float = 3e-4
    batch_size: int = 4
    entropy_weight: float = 1e-3
    epochs: int = 30000  #: passes over the demonstrations (upper bound with early stopping)
    patience: int = 0  #: epochs without a better training loss before stopping (0: never stop early)


@dataclass
class Config:
    """A whole run. ``descriptor`` selects the task's descriptor variant (``geometric`` by default)."""

    task: str = "planar-reacher"
    method: str = "vigor"
    seed: int = 0
    iterations: int = 301
    descriptor: str = "geometric"
    data: DataConfig = field(default_factory=DataConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    discriminator: DiscriminatorConfig = field(default_factory=DiscriminatorConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    drex: DrexConfig = field(default_factory=DrexConfig)
    bc: TrajectoryBCConfig = field(default_factory=TrajectoryBCConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _coerce(value: Any, target: Any, key: str, source: str) -> Any:
    """Check ``value`` against the annotation ``target``; ints are accepted for floats."""
    origin = typing.get_origin(target)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(target)
        if value is None and type(None) in options:
            return None
        target = next(t for t in options if t is not type(None))
    if target is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if target is float and isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            pass
    if (
        isinstance(target, type)
        and not isinstance(value, target)
        or (target is int and isinstance(value, bool))
    ):
        raise UserError(f"{source}: {key} must be {target.__name__}, got {value!r}")
    return value


def apply_overrides(config: Any, values: dict[str, Any], source: str, prefix: str = "") -> None:
    """Recursively set fields of a config dataclass from a (nested) dict; unknown keys are errors."""
    types_ = _field_types(type(config))
    for key, value in values.items():
        name = f"{prefix}{key}"
        if key not in types_:
            raise UserError(f"{source}: unknown config key {name!r}")
        current = getattr(config, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                raise UserError(f"{source}: {name} must be a mapping")
            apply_overrides(current, value, source, prefix=f"{name}.")
        else:
            setattr(config, key, _coerce(value, types_[key], name, source))


def parse_set(assignments: list[str]) -> dict[str, Any]:
    """Turn ``["a.b=1", "c=x"]`` into ``{"a": {"b": 1}, "c": "x"}`` (values parsed as YAML scalars)."""
    nested: dict[str, Any] = {}
    for assignment in assignments:
        if "=" not in assignment:
            raise UserError(f"--set {assignment!r}: expected key=value")
        key, raw = assignment.split("=", 1)
        try:
            value = yaml.safe_load(raw) if raw != "" else ""
        except yaml.YAMLError as error:
            raise UserError(
                f"--set {assignment!r}: cannot parse value ({error.__class__.__name__})"
            ) from None
        node = nested
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return nested


def read_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise UserError(f"{path}: config file not found")
    try:
        values = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise UserError(f"{path}: not valid YAML ({str(error).splitlines()[0]})") from None
    if values is None:
        return {}
    if not isinstance(values, dict):
        raise UserError(f"{path}: a config file must hold a mapping")
    return values


def packaged_defaults(task: str, method: str) -> dict[str, Any]:
    """The experiment file shipped for ``task`` x ``method`` (empty when there is none)."""
    file = resources.files("vigor.experiments") / "configs" / f"{task}_{method}.yaml"
    if not file.is_file():
        return {}
    return yaml.safe_load(file.read_text()) or {}


def resolve_config(
    task: str,
    method: str = "vigor",
    config_file: Path | None = None,
    overrides: list[str] | None = None,
    **flags: Any,
) -> Config:
    """Build the resolved config of a run (see the module docstring for the order)."""
    config = Config(task=task, method=method)
    apply_overrides(config, packaged_defaults(task, method), f"packaged {task}_{method}.yaml")
    if config_file is not None:
        apply_overrides(config, read_yaml(Path(config_file)), str(config_file))
    apply_overrides(config, parse_set(overrides or []), "--set")
    apply_overrides(config, {k: v for k, v in flags.items() if v is not None}, "command line")
    config.task, config.method = task, method
    return config


def config_from_dict(values: dict[str, Any], source: str) -> Config:
    """Rebuild a :class:`Config` from a saved ``config.yaml`` (version metadata is ignored)."""
    values = {k: v for k, v in values.items() if k != "vigor_version"}
    config = Config()
    apply_overrides(config, values, source)
    return config
