"""A method of one's own, in one file: random search over mixtures (``tests/test_conformance.py``).

Written only from the documented method contract (README, "A new method"; ``docs/new-method.md``): every
iteration draws one candidate mixture per context around the current one and keeps it. It learns nothing,
which is the point: :func:`vigor.testing.check_method` checks the contract, not the learning. It declares
its config sections on the class (the paper's initial mixtures from the ``policy`` section, and one section
of its own), so :func:`vigor.methods.register_method` or an installed package's ``vigor.methods`` entry
point makes it a method of the command line, config resolution and sweeps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any

from vigor.config import Range, Section
from vigor.methods import Method
from vigor.methods.policy_search import initial_policies
from vigor.policy.config import PolicyConfig
from vigor.policy.gmm import GaussianMixtures
from vigor.runtime import PhaseTimer, seed_everything


@dataclass
class RandomSearchConfig(Section):
    """The ``random`` section: how far the means move per iteration."""

    step_size: Annotated[float, Range(0.0, 10.0)] = 0.1  #: standard deviation of a step of every mean


class RandomSearch(Method):
    name = "random"
    sections = {"policy": PolicyConfig, "random": RandomSearchConfig}
    defaults = {"iterations": 20}  # a short search unless the run asks for more

    def setup(self) -> None:
        self.generator = seed_everything(self.config.seed)
        self.mixtures = initial_policies(self.config, self.task, len(self.data.contexts), self.generator)

    def update(self, iteration: int, timer: PhaseTimer) -> dict[str, float]:
        step_size = self.config.section("random").step_size
        with timer("sampling"):
            step = step_size * self.mixtures.means.new_empty(self.mixtures.means.shape).normal_(
                generator=self.generator
            )
        self.mixtures = GaussianMixtures(self.mixtures.means + step, self.mixtures.chols)
        return {"step_size": float(step.norm(dim=-1).mean())}

    def policies(self) -> GaussianMixtures:
        return self.mixtures

    def state_dict(self) -> dict[str, Any]:
        return {"mixtures": self.mixtures.state_dict(), "generator": self.generator.get_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.mixtures = GaussianMixtures.from_state_dict(state["mixtures"])
        self.generator.set_state(state["generator"])
