"""Learning methods. Each is a ``train_<method>(config, task, data, run, resume, progress)`` function
that writes the run directory and returns the summary; a new method is a module here plus one line in
``METHODS``."""

from __future__ import annotations

from collections.abc import Callable

from vigor.methods.bc_trajectory import train_bc_trajectory
from vigor.methods.drex import train_drex
from vigor.methods.vigor import train_vigor

METHODS: dict[str, Callable[..., dict[str, object]]] = {
    "vigor": train_vigor,
    "drex": train_drex,
    "bc-t": train_bc_trajectory,
    "bcgmm-t": train_bc_trajectory,
}
