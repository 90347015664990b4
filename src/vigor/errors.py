"""The exceptions the CLI turns into one line on stderr: bad input (exit status 2) and an interrupted run."""


class UserError(Exception):
    """Bad input from the user: a missing or malformed file, a wrong shape, an unknown config key.

    The message names the file (or option) and the problem in one line.
    """


class RunInterrupted(Exception):
    """A run stopped at a safe point on a signal (SIGTERM, SIGINT): its checkpoint and rows are consistent.

    Attributes:
        signal_number: the signal that asked for the stop.
    """

    def __init__(self, message: str, signal_number: int) -> None:
        super().__init__(message)
        self.signal_number = signal_number
