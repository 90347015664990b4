"""A method of one's own, in one file: random search over mixtures (``tests/test_conformance.py``).

Written only from the documented method contract (README, "A new method"): every iteration draws one
candidate mixture per context around the current one and keeps it. It learns nothing, which is the point:
:func:`vigor.testing.check_method` checks the contract, not the learning.
"""

from __future__ import annotations

from typing import Any

from vigor.methods import Method
from vigor.methods.policy_search import initial_policies
from vigor.policy.gmm import GaussianMixtures
from vigor.runtime import PhaseTimer, seed_everything


class RandomSearch(Method):
    name = "random"

    def setup(self) -> None:
        self.generator = seed_everything(self.config.seed)
        self.mixtures = initial_policies(self.config, self.task, len(self.data.contexts), self.generator)

    def update(self, iteration: int, timer: PhaseTimer) -> dict[str, float]:
        with timer("sampling"):
            step = 0.1 * self.mixtures.means.new_empty(self.mixtures.means.shape).normal_(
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
