"""The discriminator ensemble: ``E`` sequence classifiers (expert vs learner) as one batched model.

:class:`EnsembleDiscriminator` is the network (:mod:`.nets`), :class:`DiscriminatorEnsemble` owns it with its
optimiser and trains it once per VIGOR iteration (:mod:`.training`); the member-by-member training both it and
the D-REX ranking ensemble (:mod:`.ranking`) use lives in :mod:`.members`.
"""

from vigor.discriminator.members import default_device
from vigor.discriminator.nets import ARCHITECTURES, EnsembleDiscriminator
from vigor.discriminator.training import LOSSES, DiscriminatorEnsemble, interleave_order

__all__ = [
    "ARCHITECTURES",
    "LOSSES",
    "DiscriminatorEnsemble",
    "EnsembleDiscriminator",
    "default_device",
    "interleave_order",
]
