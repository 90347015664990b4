"""Settings of a discriminator ensemble and its training (the ``discriminator`` section; paper Table 2)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from vigor.config import Range, Section
from vigor.errors import UserError

Precision = Literal["auto", "float32", "bfloat16"]


@dataclass
class DiscriminatorConfig(Section):
    """The ensemble of discriminators (paper Table 2) and how it is trained."""

    #: ``cnn`` (1d-CNN), ``mlp`` (shared per-step MLP) or ``lstm``
    architecture: Literal["cnn", "mlp", "lstm"] = "cnn"
    num_discriminators: Annotated[int, Range(1, 64)] = 5
    layers: Annotated[int, Range(0, 32)] = 2  #: hidden layers (LSTM: encoder blocks, may be 0)
    channels: Annotated[int, Range(1, 4096)] = 32  #: CNN channels, MLP width, LSTM hidden size
    kernel_size: Annotated[int, Range(1, 63)] = 5  #: odd, so that every step sees a centred window
    dropout: Annotated[float, Range(0.0, 0.95)] = 0.2
    batch_norm: bool = False
    #: ``stepwise`` BCE on every step's logit or ``trajectory`` BCE on the summed logit
    loss: Literal["stepwise", "trajectory"] = "stepwise"
    learning_rate: Annotated[float, Range(0.0, 10.0, low_open=True)] = 3e-4
    batch_size: Annotated[int, Range(1, 1_000_000)] = 64
    max_epochs: Annotated[int, Range(1, 1_000_000)] = 50
    patience: Annotated[int, Range(0, 1_000_000)] = 10
    warmup: Annotated[int, Range(0, 1_000_000)] = 10
    validation_split: Annotated[float, Range(0.0, 0.9)] = 0.1
    #: samples per chunk when the ensemble scores policy samples (speed only, results unchanged)
    chunk_size: Annotated[int, Range(1, 1_000_000)] = 512
    #: precision of the reward pass over all policy samples: ``auto`` (bfloat16 on CPUs with AMX or
    #: AVX-512 bfloat16, else float32), ``float32`` or ``bfloat16``
    reward_precision: Precision = "auto"
    #: precision of the training passes, same choices: ``bfloat16`` is mixed precision (float32 weights,
    #: Adam and loss; bfloat16 convolutions via autocast), worth it for the large Box Pusher networks
    training_precision: Precision = "float32"

    def check(self, where: str) -> None:
        if self.architecture == "cnn" and self.kernel_size % 2 == 0:
            raise UserError(f"{where}.kernel_size={self.kernel_size}: the 1d-CNN needs an odd kernel size")
        if self.architecture != "lstm" and self.layers < 1:
            raise UserError(f"{where}.layers=0: the {self.architecture} needs at least one layer")
