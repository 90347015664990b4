"""The discriminator ensemble: ``E`` sequence classifiers (expert vs learner) as one batched model.

:class:`EnsembleDiscriminator` is the network (:mod:`.nets`), :class:`DiscriminatorEnsemble` owns it with its
optimiser and trains it once per VIGOR iteration (:mod:`.training`).
"""

from vigor.discriminator.nets import ARCHITECTURES, EnsembleDiscriminator
from vigor.discriminator.training import (
    LOSSES,
    DiscriminatorEnsemble,
    MaskedAdam,
    default_device,
    interleave_order,
)

__all__ = [
    "ARCHITECTURES",
    "LOSSES",
    "DiscriminatorEnsemble",
    "EnsembleDiscriminator",
    "MaskedAdam",
    "default_device",
    "interleave_order",
]
