"""The discriminator ensemble: ``E`` sequence classifiers (expert vs learner) as one batched model.

:class:`~.nets.EnsembleDiscriminator` is the network (:mod:`.nets`), :class:`~.training.DiscriminatorEnsemble`
owns it with its optimiser and trains it once per VIGOR iteration (:mod:`.training`); the member-by-member
training both it and the D-REX ranking ensemble (:mod:`.ranking`) use lives in :mod:`.members`. Its settings
(:mod:`.config`) import no torch, so that resolving a config does not (:mod:`vigor.settings`): import the
pieces from their modules.
"""
