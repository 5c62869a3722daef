"""The ``deto`` command line (``cli/dispatch.py`` dispatches to one module per command).

This package's face imports nothing heavy: ``python -m deto_lammps.cli`` runs it before
``__main__`` can hold a batch system's signals (runtime/early_signals.py)."""

from __future__ import annotations

from deto_lammps.cli.common import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, CommandError

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "EXIT_OK", "CommandError", "build_parser", "entry", "main"]


def build_parser():
    """The ``deto`` argument parser (also read by the docs to generate the CLI reference)."""
    from deto_lammps.cli.dispatch import build_parser

    return build_parser()


def main(argv: list[str] | None = None) -> int:
    """``deto ARGS`` in this process; returns the exit status."""
    from deto_lammps.cli.dispatch import main

    return main(argv)


def entry() -> int:
    from deto_lammps.cli.dispatch import entry

    return entry()
