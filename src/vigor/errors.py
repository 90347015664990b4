"""The one exception type that the CLI turns into a one-line message and exit status 2."""


class UserError(Exception):
    """Bad input from the user: a missing or malformed file, a wrong shape, an unknown config key.

    The message names the file (or option) and the problem in one line.
    """
