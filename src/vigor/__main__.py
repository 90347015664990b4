"""The ``vigor`` program (the console script and ``python -m vigor``): SIGINT handling first, then the
command line, so that a Ctrl-C while the command line itself is imported is one line too
(vigor.interrupts)."""

from vigor import interrupts


def main() -> None:
    interrupts.install()
    try:
        from vigor.cli import main as command_line

        command_line()
    except KeyboardInterrupt:  # between the handler and the command line's own try
        interrupts.exit_interrupted()
    except SystemExit as end:
        if interrupts.interrupted() and end.code == interrupts.EXIT_STATUS:
            interrupts.exit_interrupted()
        raise


if __name__ == "__main__":
    main()
