"""The exceptions the CLI turns into one line on stderr: bad input (exit status 2) and an interrupted run."""

from __future__ import annotations

import contextlib
import errno
from collections.abc import Iterator
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pathlib import Path


class UserError(Exception):
    """Bad input from the user: a missing or malformed file, a wrong shape, an unknown config key.

    The message names the file (or option) and the problem in one line.
    """


class NumericalFailure(Exception):
    """Values turned NaN or infinite where a run cannot go on: a discriminator's inputs, weights or optimiser
    state, or the state a checkpoint would hold. The message names what and where; the last checkpoint
    stays as it was. (A failure one component can skip, a surrogate or a dual, is counted in the metrics
    instead, docs/decisions.md.)"""


#: the exceptions whose message is all a user needs: one ``error:`` line, no traceback (:func:`exit_status`)
ONE_LINE_ERRORS = (UserError, NumericalFailure)


def exit_status(error: Exception) -> int:
    """The exit status of one of :data:`ONE_LINE_ERRORS`: 2 for bad input, 1 for non-finite values."""
    return 2 if isinstance(error, UserError) else 1


class RunInterrupted(Exception):
    """A run stopped at a safe point on a signal (SIGTERM, SIGINT): its checkpoint and rows are consistent.

    Attributes:
        signal_number: the signal that asked for the stop.
    """

    def __init__(self, message: str, signal_number: int) -> None:
        super().__init__(message)
        self.signal_number = signal_number


def write_problem(error: OSError) -> str:
    """Why a write failed, in a few words (``no space left on device``, ``Is a directory``, ...)."""
    reasons = {
        errno.ENOSPC: "no space left on device",
        errno.EEXIST: "a file is where a folder belongs",  # mkdir(exist_ok=True) over a file
        errno.ENOTDIR: "a part of the path is a file, not a folder",
    }
    return reasons.get(error.errno) or error.strerror or str(error)


@contextlib.contextmanager
def writing(target: str | Path, hint: str = "") -> Iterator[None]:
    """An ``OSError`` in the block (no permission, a file where a folder belongs or the other way round, a
    full disk) becomes a :class:`UserError` naming the file it concerns (else ``target``) and the problem;
    ``hint`` is appended after a semicolon. Wrap the creation of outputs, not work that writes them
    somewhere deeper."""
    try:
        yield
    except OSError as error:
        where = error.filename if error.filename is not None else target
        suffix = f"; {hint}" if hint else ""
        raise UserError(f"{where}: cannot write ({write_problem(error)}){suffix}") from None
