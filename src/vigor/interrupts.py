"""Ctrl-C outside a run's safe points: one line on stderr and exit status 130, whenever it comes.

Inside a training run SIGINT only asks for a stop at the next safe point
(:func:`vigor.runtime.stop_at_safe_points`). Everywhere else Python's default turns it into
``KeyboardInterrupt`` at whatever bytecode runs next, and three places make that unreliable; all three
were seen by sending SIGINT to ``vigor train`` at 20 ms steps of its start-up on a loaded 2-core machine:

* inside the import system: an exception in a C extension's initialisation (torch's) aborted the process
  (SIGABRT, a traceback), or escaped a snippet the extension ran, which makes CPython end the process by
  SIGINT after our own exit status 130; raised in importlib's module-lock callback it was swallowed
  ("Exception ignored") and the run went on to the end;
* in any other callback that cannot raise (``__del__``, weak-reference callbacks): swallowed the same way;
* while the interpreter exits: killed by SIGINT after the command had finished;
* in code run from a string (``eval``/``exec``: typer evaluates the command line's annotations,
  dataclasses write their methods that way): a ``KeyboardInterrupt`` leaving such code sets CPython's
  own "unhandled KeyboardInterrupt" flag, which no later ``except`` clears, so the interpreter ends by
  SIGINT at exit (status -2) after printing our line and raising ``SystemExit(130)``.

So :func:`install` replaces the default handler: in the import system it reports and ends the process at
once (an import changes no file); elsewhere it raises ``KeyboardInterrupt`` as before, so that cleanups
run (a sweep kills its workers, a lock is released), and remembers that it did, so that a swallowed
interrupt still stops the command at the next place that asks (:func:`raise_if_interrupted`, at the
start of a run's safe points). :func:`finish` ignores SIGINT once the command is over, and
:func:`exit_interrupted` ends an interrupted command, once its cleanups ran, without the interpreter's
own exit (which would read that flag).
"""

from __future__ import annotations

import os
import signal
import sys
from types import FrameType

INTERRUPTED = "stopped: interrupted (Ctrl-C) outside a run's safe points"
EXIT_STATUS = 130  # 128 + SIGINT, the shell's convention

_interrupted = False
_reported = False


def _in_import_system(frame: FrameType | None) -> bool:
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back
    return False


def _flush() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed or broken pipe: what is left goes to stderr by os.write
            pass


def stop_now() -> None:
    """Print the one line and end the process with status 130, running no further Python code."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _flush()
    os.write(2, (INTERRUPTED + "\n").encode())
    os._exit(EXIT_STATUS)


def exit_interrupted() -> None:
    """End an interrupted command with status 130 after its cleanups ran (the ``finally`` blocks and
    context managers a ``KeyboardInterrupt`` passed through): the one line (once), the streams flushed,
    then ``os._exit``, since the interpreter's own exit may end the process by SIGINT instead (the
    module docstring's last case). The program's entry point calls it; the library never does."""
    report()
    _flush()
    os._exit(EXIT_STATUS)


def _on_sigint(number: int, frame: FrameType | None) -> None:
    global _interrupted
    _interrupted = True
    if frame is None or _in_import_system(frame):
        stop_now()
    raise KeyboardInterrupt


def install() -> None:
    """Handle SIGINT as the module docstring says (from the main thread; elsewhere nothing changes)."""
    try:
        signal.signal(signal.SIGINT, _on_sigint)
    except ValueError:  # not the main thread
        pass


def interrupted() -> bool:
    """Whether a SIGINT came since :func:`install` (also one whose ``KeyboardInterrupt`` was swallowed)."""
    return _interrupted


def raise_if_interrupted() -> None:
    """``KeyboardInterrupt`` when a SIGINT came whose exception something swallowed."""
    if _interrupted:
        raise KeyboardInterrupt


def report() -> None:
    """Print the one line (once), ignoring further Ctrl-C while the command ends."""
    global _reported
    finish()
    if not _reported:
        _reported = True
        print(INTERRUPTED, file=sys.stderr, flush=True)


def finish() -> None:
    """The command is over: a Ctrl-C while the interpreter exits changes nothing."""
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:
        pass
