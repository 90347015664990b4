"""What resolving a config needs of the methods and the tasks, known without importing them (they import
torch, scikit-learn, MuJoCo): every method's config sections (:data:`METHOD_SECTIONS`), the facts of a task
its settings are checked against (:class:`TaskFacts`; :data:`BUILTIN_TASK_FACTS` for the built-in tasks),
and the resolution itself. So ``vigor settings``, ``vigor sweep SPEC --dry-run`` and the sweep's check of a
started run's ``config.yaml`` start without torch (issue 22); a task registered from elsewhere
(:func:`vigor.tasks.register_task`, an entry point) is imported for its facts.

Config resolution, in order (later wins): each section's dataclass defaults, the method's own defaults where
they differ (:data:`METHOD_DEFAULTS`), the task's data layout
(``vigor/tasks/<task>/configs/data.yaml``: the ``data`` section every method of the task shares), the task's
packaged config of the method (``configs/<method>.yaml``: the paper's tables; it holds no ``data``), a user
``--config`` file, the ``--set`` overrides and the explicit flags (``--seed``, ``--iterations``). Every value
is checked when it is set; the checks between fields and against the task (:func:`check_config`) run once
the config is complete, so bad settings fail before any work starts. The resolved config is saved as
``config.yaml`` in every run directory.

Example::

    from vigor.settings import resolve_config
    config = resolve_config("planar-reacher", "vigor", overrides=["policy.num_components=3"], seed=1)
"""

from __future__ import annotations

import copy
import dataclasses
import functools
from collections.abc import Mapping
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

from vigor import names
from vigor.config import Config, Range, Section, build_config, check_sections, parse_set, read_yaml
from vigor.discriminator.config import DiscriminatorConfig
from vigor.errors import UserError
from vigor.policy.config import PolicyConfig

if TYPE_CHECKING:
    from vigor.runs import RunDirectory
    from vigor.tasks.base import Task

#: How a state-action policy acts when it is evaluated: actions drawn from its Gaussians, or their means.
ActionChoice = Literal["sample", "mean"]
Width = Annotated[int, Range(1, 65_536)]
Rate = Annotated[float, Range(0.0, 10.0, low_open=True)]
#: The file of a task's data layout in its configs folder (``configs/data.yaml``).
DATA_LAYOUT = "data"


# ------------------------------------------------------------------------------ the methods' sections
@dataclass
class DrexConfig(Section):
    """EM+D-REX (paper B.1, Table 3): EM mixtures of the demonstrations, noise-ranked samples, a ranking
    reward network (the ``discriminator`` section sets its architecture and training), then VIPS/MORE on
    ``reward_alpha * R(O) - log q(w)``."""

    em_components: Annotated[int, Range(1, 256)] = 3  #: EM mixture components per training context
    base_noise: Annotated[float, Range(0.0, 1e6, low_open=True)] = 0.3  #: covariance multiplier, lowest level
    noise_levels: Annotated[int, Range(2, 1000)] = (
        5  #: levels: multipliers linspace(1, max_noise_multiplier, L)
    )
    max_noise_multiplier: Annotated[float, Range(1.0, 1e6)] = 5.0
    num_samples: Annotated[int, Range(2, 10_000_000)] = (
        8192  #: ranked samples, spread over levels and contexts
    )
    reward_alpha: Annotated[float, Range(0.0, 1e9, low_open=True)] = 100.0  #: scale of the learned return


@dataclass
class TrajectoryBCConfig(Section):
    """BC(T) and BC-GMM(T) (paper B.3, Tables 6 and 7): an MLP from the context to a Gaussian (mixture)
    over ProMP weights."""

    layers: Annotated[int, Range(0, 64)] = 4
    width: Annotated[int, Range(1, 65_536)] = 256
    num_components: Annotated[int, Range(1, 256)] = 1  #: 1 for BC(T); mixture components for BC-GMM(T)
    train_mixture_weights: bool = False  #: BC-GMM(T): learn the categorical weights (else uniform)
    learning_rate: Annotated[float, Range(0.0, 10.0, low_open=True)] = 3e-4
    batch_size: Annotated[int, Range(1, 1_000_000)] = 4  #: at most the number of demonstrations
    entropy_weight: Annotated[float, Range(0.0, 1e6)] = 1e-3
    epochs: Annotated[int, Range(1, 100_000_000)] = 30000  #: passes over the demonstrations (upper bound)
    #: epochs without a better loss before stopping (0: never)
    patience: Annotated[int, Range(0, 100_000_000)] = 0


@dataclass
class StateBCConfig(Section):
    """BC(S) and BC-GMM(S): an MLP from the observation to a Gaussian (mixture) over the action."""

    layers: Annotated[int, Range(0, 64)] = 2
    width: Annotated[int, Range(1, 65_536)] = 64
    num_components: Annotated[int, Range(1, 256)] = 1  #: 1 for BC(S); mixture components for BC-GMM(S)
    train_mixture_weights: bool = False  #: BC-GMM(S): learn the categorical weights (else uniform)
    learning_rate: Annotated[float, Range(0.0, 10.0, low_open=True)] = 3e-4
    batch_size: Annotated[int, Range(1, 1_000_000)] = 128  #: at most the number of transitions
    entropy_weight: Annotated[float, Range(0.0, 1e6)] = 1e-3
    #: the initial log standard deviation of the Gaussians (SB3's log_std_init; normalised action units)
    log_std_init: Annotated[float, Range(-20.0, 5.0)] = 0.0
    epochs: Annotated[int, Range(1, 100_000_000)] = 3000  #: passes over the expert transitions
    #: noise injection (DART, not the paper's): noisy replays of each demonstration by a tracking expert
    noisy_replays: Annotated[int, Range(0, 10_000)] = 0
    noise_std: Annotated[float, Range(0.0, 10.0)] = 0.1  #: their action noise (normalised action units)
    actions: ActionChoice = "sample"  #: evaluation: draw actions from the Gaussians, or take their means


@dataclass
class EnvConfig(Section):
    """The environment the state-action methods observe (``vigor.envs``): frames per observation, the
    reachers' one-hot of the target reached last, the Box Pusher's online descriptors."""

    frame_stack: Annotated[int, Range(1, 5)] = 1
    target_encoding: bool = False  #: reachers only
    joint_state: bool = False  #: reachers only: also observe q_t and the context (not the paper's)
    online: bool = False  #: Box Pusher only


@dataclass
class GailConfig(Section):
    """GAIL's generator (PPO) and discriminator (imitation's ``BasicRewardNet``)."""

    total_timesteps: Annotated[int, Range(1, 10**10)] = 1_000_000  #: environment steps of the generator
    n_steps: Annotated[int, Range(1, 1_000_000)] = 256  #: PPO rollout length per environment and round
    num_envs: Annotated[int, Range(1, 4096)] = 8  #: episodes in lockstep
    policy_layers: Annotated[int, Range(0, 64)] = 2
    policy_width: Width = 32
    policy_batch_size: Annotated[int, Range(2, 10**8)] = 128  #: PPO's minibatch (SB3 needs 2 or more)
    policy_epochs: Annotated[int, Range(1, 1000)] = 10
    policy_learning_rate: Rate = 3e-4
    discriminator_layers: Annotated[int, Range(0, 64)] = 2
    discriminator_width: Width = 32
    discriminator_batch_size: Annotated[int, Range(1, 10**8)] = 128
    discriminator_learning_rate: Rate = 1e-3  #: imitation's default (Adam's), which the paper's code kept
    discriminator_updates: Annotated[int, Range(1, 10_000)] = 2  #: discriminator steps per round
    contexts: Literal["train", "sampled"] = "train"  #: where the generator's episodes start
    #: SB3 VecNormalize around the generator: observations and rewards, observations only, or nothing
    normalize: Literal["none", "obs", "obs_reward"] = "obs_reward"
    #: the initial log standard deviation of PPO's Gaussian (SB3's log_std_init; normalised action units)
    log_std_init: Annotated[float, Range(-20.0, 5.0)] = 0.0
    actions: ActionChoice = "mean"  #: the headline evaluation: the policy's mean action, or samples


#: Method name -> its config sections (``config.<section>`` in its code), in the order of
#: :data:`vigor.names.METHODS`; every method also has the ``data`` and ``evaluation`` sections.
METHOD_SECTIONS: dict[str, dict[str, type]] = {
    "vigor": {"policy": PolicyConfig, "discriminator": DiscriminatorConfig},
    "drex": {"policy": PolicyConfig, "discriminator": DiscriminatorConfig, "drex": DrexConfig},
    "bc-t": {"bc": TrajectoryBCConfig},
    "bcgmm-t": {"bc": TrajectoryBCConfig},
    "bc-s": {"bc": StateBCConfig, "env": EnvConfig},
    "bcgmm-s": {"bc": StateBCConfig, "env": EnvConfig},
    "gail": {"gail": GailConfig, "env": EnvConfig},
}


#: What a method's paper settings change from the sections' defaults (which are VIGOR's and the trajectory
#: BC's): the Planar Reacher's tables of the method, but for the reachers' ``env.target_encoding``, an option
#: of their environments only. A task without a packaged config of the method starts from these (a
#: BC-GMM with one component, or a BC(S) scored on sampled actions, would not be the method).
METHOD_DEFAULTS: dict[str, dict[str, Any]] = {
    "drex": {
        "iterations": 310,
        "discriminator": {"channels": 64, "batch_norm": True, "loss": "trajectory", "learning_rate": 3e-5,
                          "batch_size": 128, "max_epochs": 1000, "patience": 50},
    },
    "bcgmm-t": {"bc": {"width": 64, "num_components": 5}},
    "bc-s": {"bc": {"actions": "mean"}},
    "bcgmm-s": {
        "bc": {"num_components": 5, "train_mixture_weights": True, "batch_size": 64, "actions": "sample"},
        "env": {"frame_stack": 5},
    },
    "gail": {"evaluation": {"every": 8}, "env": {"frame_stack": 5}},
}  # fmt: skip


#: The keys of a config outside the method's sections, which no section may take as its name.
_RESERVED_KEYS = frozenset(f.name for f in dataclasses.fields(Config)) | {"vigor_version"}


def declare_method(
    name: str, sections: Mapping[str, type], defaults: Mapping[str, Any] | None = None
) -> None:
    """Make a method from outside this package known to config resolution: its config ``sections``
    (name -> a :class:`vigor.config.Section` dataclass) and ``defaults`` (what it changes from the
    sections' defaults, as :data:`METHOD_DEFAULTS`). :func:`vigor.methods.register_method` and an
    installed method's entry point call it; ``TypeError`` for sections that cannot be a config's,
    ``ValueError`` for a built-in method's name."""
    if name in names.METHODS:
        raise ValueError(f"{name!r} is a built-in method's name")
    if not isinstance(sections, Mapping):
        raise TypeError(f"method {name!r}: sections must be a mapping of names to dataclasses")
    for section, cls in sections.items():
        if not isinstance(section, str) or not section.isidentifier() or section in _RESERVED_KEYS:
            raise TypeError(
                f"method {name!r}: {section!r} cannot name a config section (a Python identifier, "
                f"letters, digits and underscores, and none of {sorted(_RESERVED_KEYS)})"
            )
        if not (isinstance(cls, type) and issubclass(cls, Section) and dataclasses.is_dataclass(cls)):
            raise TypeError(
                f"method {name!r}: section {section!r} must be a vigor.config.Section dataclass, got {cls!r}"
            )
    if defaults is not None and not isinstance(defaults, Mapping):
        raise TypeError(f"method {name!r}: defaults must be a mapping of config keys to values")
    METHOD_SECTIONS[name] = dict(sections)
    METHOD_DEFAULTS.pop(name, None)
    if defaults:
        METHOD_DEFAULTS[name] = copy.deepcopy(dict(defaults))


def forget_method(name: str) -> None:
    """Undo :func:`declare_method` (``vigor.methods.unregister_method``); the built-in methods stay."""
    if name not in names.METHODS:
        METHOD_SECTIONS.pop(name, None)
        METHOD_DEFAULTS.pop(name, None)


def method_entry_point(name: str) -> EntryPoint | None:
    """The installed packages' entry point of the method ``name`` (:data:`vigor.names.METHOD_ENTRY_POINTS`),
    or None."""
    return next((e for e in entry_points(group=names.METHOD_ENTRY_POINTS) if e.name == name), None)


def installed_methods() -> tuple[str, ...]:
    """The names of the installed packages' methods (their entry points), none imported."""
    return tuple(entry.name for entry in entry_points(group=names.METHOD_ENTRY_POINTS))


def method_names() -> tuple[str, ...]:
    """Every method known by name, none imported: the built-in ones, the declared ones, the installed
    packages' entry points."""
    return tuple(dict.fromkeys((*names.METHODS, *METHOD_SECTIONS, *installed_methods())))


def method_sections(method: str) -> dict[str, type]:
    """The config sections of ``method`` (``UserError`` naming the known methods when unknown). An
    installed method's class is imported here, the first time, for the ``sections`` and ``defaults`` it
    declares (:class:`vigor.methods.Method`)."""
    if method not in METHOD_SECTIONS:
        entry = method_entry_point(method)
        if entry is None:
            raise UserError(f"--method {method!r}: choose from {sorted(method_names())}")
        cls = entry.load()
        declare_method(method, getattr(cls, "sections", {}), getattr(cls, "defaults", None))
    return METHOD_SECTIONS[method]


# ------------------------------------------------------------------------------ the tasks' facts
@dataclass(frozen=True)
class TaskFacts:
    """What the settings of a task are checked against.

    Attributes:
        name: the task's name; descriptors: its descriptor variants (``Task.descriptor_variants``).
        promp_parameters: ``D``, the ProMP parameters of a trajectory (``Task.promp.num_params``).
        env_options: the options of the ``env`` section its environment takes (``Task.env_options``).
        configs: the folder of its packaged configs (``TaskSpec.configs``), or None.
    """

    name: str
    descriptors: tuple[str, ...]
    promp_parameters: int
    env_options: tuple[str, ...] = ()
    configs: Path | None = None

    @classmethod
    def of(cls, task: Task, configs: Path | None) -> TaskFacts:
        """The facts of a task object (the tests check :data:`BUILTIN_TASK_FACTS` against them)."""
        env_options = tuple(task.env_options)
        return cls(task.name, tuple(task.descriptor_variants), task.promp.num_params, env_options, configs)

    def config_file(self, name: str) -> Path | None:
        """The packaged ``<name>.yaml`` (a method's, or :data:`DATA_LAYOUT`), or None when there is none."""
        if self.configs is None:
            return None
        file = Path(self.configs) / f"{name}.yaml"
        return file if file.is_file() else None


def _builtin_configs(task: str) -> Path:
    return Path(__file__).resolve().parent / "tasks" / task.replace("-", "_") / "configs"


_REACHER_OPTIONS = ("target_encoding", "joint_state")
#: The built-in tasks' facts, known without importing them (tests/test_configs.py checks them against the
#: tasks); a new built-in task adds its line here.
BUILTIN_TASK_FACTS: dict[str, TaskFacts] = {
    "planar-reacher": TaskFacts(
        "planar-reacher",
        ("geometric", "angles", "linkwise"),
        25,
        _REACHER_OPTIONS,
        _builtin_configs("planar-reacher"),
    ),
    "panda-reacher": TaskFacts(
        "panda-reacher",
        ("geometric", "angles", "jointwise"),
        48,
        _REACHER_OPTIONS,
        _builtin_configs("panda-reacher"),
    ),
    "box-pusher": TaskFacts(
        "box-pusher", ("geometric", "online"), 14, ("online",), _builtin_configs("box-pusher")
    ),
}


def task_facts(task: str) -> TaskFacts:
    """The facts of the task called ``task``: a built-in task's from :data:`BUILTIN_TASK_FACTS`, any other's
    from its spec and task object (``UserError`` naming the known tasks when it is unknown)."""
    if task in BUILTIN_TASK_FACTS:
        return BUILTIN_TASK_FACTS[task]
    from vigor.tasks import get_task, task_spec  # a task from elsewhere: its package is imported anyway

    spec = task_spec(task)
    first = getattr(spec.make, "descriptor_variants", ("geometric",))[0]  # any variant has the same facts
    return TaskFacts.of(get_task(task, first), spec.configs)


# ------------------------------------------------------------------------------ checks and resolution
def check_surrogate_samples(num_samples: int, dim: int) -> None:
    """Raise ``UserError`` unless ``num_samples`` per component determine a quadratic surrogate in ``dim``
    dimensions: it has ``dim (dim + 3) / 2`` coefficients besides the constant, and fewer samples than that
    leave the fit to the ridge term alone."""
    coefficients = dim * (dim + 3) // 2
    if num_samples <= coefficients:
        raise UserError(
            f"policy.samples_per_component={num_samples}: the quadratic surrogate of {dim} parameters has "
            f"{coefficients + 1} coefficients; use more than {coefficients} samples per component"
        )


def check_drex(config: Config) -> None:
    """EM+D-REX's checks between sections: its ranking network learns from pairs of samples and stops
    early on held-out pairs, and every noise level of every train context gets a ranked sample."""
    drex, disc = config.drex, config.discriminator
    if disc.batch_size < 2:
        raise UserError(f"discriminator.batch_size={disc.batch_size}: D-REX ranks pairs; use at least 2")
    if disc.validation_split == 0:
        raise UserError("discriminator.validation_split=0: D-REX stops early on held-out pairs; use > 0")
    if drex.num_samples < drex.noise_levels * config.data.num_train_contexts:
        raise UserError(
            f"drex.num_samples={drex.num_samples} is fewer than one sample per noise level and train "
            f"context ({drex.noise_levels} x {config.data.num_train_contexts})"
        )


def check_env_options(env: EnvConfig, task: TaskFacts) -> None:
    """``UserError`` when ``env`` turns on an option that ``task``'s environment does not take."""
    for option in ("target_encoding", "joint_state", "online"):
        if getattr(env, option) and option not in task.env_options:
            takes = ", ".join(task.env_options) or "none"
            raise UserError(f"env.{option}: not an option of {task.name} (its options: {takes})")


def check_config(config: Config, source: str) -> None:
    """The checks of a complete config: each section's own (:func:`vigor.config.check_sections`), then
    those between fields and against the task, before anything is written."""
    check_sections(config, source)
    task = task_facts(config.task)
    if config.descriptor not in task.descriptors:
        raise UserError(
            f"unknown descriptor {config.descriptor!r} for {task.name}; choose from {list(task.descriptors)}"
        )
    method = config.method
    if method in ("vigor", "drex"):
        check_surrogate_samples(config.policy.samples_per_component, task.promp_parameters)
    if method == "drex":
        check_drex(config)
    if method in ("bc-t", "bc-s") and config.bc.num_components != 1:
        mixture = method.replace("bc-", "bcgmm-")
        raise UserError(
            f"bc.num_components={config.bc.num_components}: {method} has one Gaussian; use {mixture}"
        )
    if method in ("bc-s", "bcgmm-s") and config.bc.noisy_replays and config.bc.noise_std == 0:
        raise UserError(
            f"bc.noisy_replays={config.bc.noisy_replays} with bc.noise_std=0: replays without noise"
        )
    if method == "gail" and config.gail.n_steps * config.gail.num_envs < 2:
        raise UserError(
            f"gail.n_steps={config.gail.n_steps} with gail.num_envs={config.gail.num_envs}: PPO's rollout "
            "of a round (their product) must hold 2 or more steps"
        )
    if "env" in config.sections:
        check_env_options(config.env, task)


@functools.lru_cache(maxsize=256)
def _packaged_values(file: Path, stamp: tuple[int, int]) -> dict[str, Any]:
    """A packaged config's values, read once per process and version of the file (``stamp``: its
    modification time and size): a sweep of 100 config groups would otherwise parse 200 files."""
    return read_yaml(file)


def _read_packaged(file: Path) -> dict[str, Any]:
    status = file.stat()
    return copy.deepcopy(_packaged_values(file, (status.st_mtime_ns, status.st_size)))


def packaged_layers(task: str, method: str) -> list[tuple[dict[str, Any], str]]:
    """The method's defaults (:data:`METHOD_DEFAULTS`), the task's data layout, then its packaged config of
    ``method``, each with its source for error messages. The layout holds only the ``data`` section and a
    method's config none, so that every method of a task sees the same train/test split for a seed
    (``--config`` or ``--set`` may still change it)."""
    facts, layers = task_facts(task), []
    if method in METHOD_DEFAULTS:
        layers.append((copy.deepcopy(METHOD_DEFAULTS[method]), f"{method}'s defaults"))
    data, packaged = facts.config_file(DATA_LAYOUT), facts.config_file(method)
    if data is not None:
        values, where = _read_packaged(data), f"packaged {task}/configs/{data.name}"
        if set(values) - {"data"}:
            raise UserError(
                f"{where}: holds only the data section, not {', '.join(sorted(set(values) - {'data'}))}"
            )
        layers.append((values, where))
    if packaged is not None:
        values, where = _read_packaged(packaged), f"packaged {task}/configs/{packaged.name}"
        if "data" in values:
            raise UserError(
                f"{where}: a method's config holds no data section (the task's is configs/data.yaml)"
            )
        layers.append((values, where))
    return layers


def resolve_config(
    task: str,
    method: str = "vigor",
    config_file: Path | str | None = None,
    overrides: list[str] | None = None,
    **flags: Any,
) -> Config:
    """The resolved config of a run of ``method`` on ``task`` (module docstring); ``UserError`` naming
    the source and key of the first bad value."""
    sections = method_sections(method)
    layers = packaged_layers(task, method)
    if config_file is not None:
        layers.append((read_yaml(Path(config_file)), str(config_file)))
    layers.append((parse_set(overrides or []), "--set"))
    layers.append(({k: v for k, v in flags.items() if v is not None}, "command line"))
    config = build_config(task, method, sections, layers)
    check_config(config, "settings")
    return config


def read_run_config(run: RunDirectory) -> Config:
    """The resolved config a run directory was started with (its ``config.yaml``, checked again)."""
    values = run.read_config_values()
    where = str(run.path / "config.yaml")
    task, method = values.get("task"), values.get("method")
    if not isinstance(task, str) or not isinstance(method, str):
        raise run.damaged("config.yaml", "names no task and method")
    values = {k: v for k, v in values.items() if k != "vigor_version"}
    config = build_config(task_facts(task).name, method, method_sections(method), [(values, where)])
    check_config(config, where)
    return config


def packaged_config(task: str, method: str) -> Path | None:
    """The task's packaged config file of ``method`` (None when the task ships none: then the method's
    defaults apply, which are the Planar Reacher's paper values, :data:`METHOD_DEFAULTS`)."""
    return task_facts(task).config_file(method)


__all__ = [
    "BUILTIN_TASK_FACTS", "DATA_LAYOUT", "METHOD_DEFAULTS", "METHOD_SECTIONS", "ActionChoice",
    "DiscriminatorConfig", "DrexConfig", "EnvConfig", "GailConfig", "PolicyConfig", "StateBCConfig",
    "TaskFacts", "TrajectoryBCConfig", "check_config", "check_env_options", "check_surrogate_samples",
    "declare_method", "forget_method", "installed_methods", "method_entry_point", "method_names",
    "method_sections", "packaged_config", "packaged_layers", "read_run_config", "resolve_config",
    "task_facts",
]  # fmt: skip
