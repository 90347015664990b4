"""The ``vigor`` program (the console script and ``python -m vigor``): SIGINT handling first, then the
command line, so that a Ctrl-C while the command line itself is imported is one line too
(vigor.interrupts)."""

from vigor import interrupts


def main() -> None:
    interrupts.install()
    from vigor.cli import main as command_line

    command_line()


if __name__ == "__main__":
    main()
