"""What the commands share: exit statuses, the one way a command fails, the case arguments.
Imports nothing heavy: ``python -m deto_lammps.cli`` loads it before it holds signals."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from deto_lammps.setup.case import Case

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class CommandError(Exception):
    """A command that cannot go on: ``deto`` prints ``deto: error: MESSAGE`` on stderr and exits
    with ``code`` (2: bad input or a folder in use; 1: ran and failed)."""

    def __init__(self, message: str, code: int = EXIT_BAD_INPUT):
        super().__init__(message)
        self.code = code


class _KeyValue(argparse._AppendAction):
    """``--set KEY=VALUE``, repeatable. ``--set optimizer.f 0.5`` would leave ``0.5`` over, which
    argparse reports as an unrecognised argument of the whole command line: say the form instead."""

    def __call__(self, parser, namespace, values, option_string=None):
        if "=" not in values:
            raise argparse.ArgumentError(self, f"--set takes KEY=VALUE, e.g. --set optimizer.f=0.5; got {values!r} "
                                               f"without '=' (write --set {values}=VALUE, no spaces around '=')")
        super().__call__(parser, namespace, values, option_string)


def add_case_arguments(sp: argparse.ArgumentParser, optional: bool = False) -> None:
    sp.add_argument("case", type=Path, nargs="?" if optional else None,
                    help="case file (TOML), e.g. cases/quick.toml (2D) or cases/cantilever3d.toml (3D)")
    sp.add_argument(
        "--set",
        dest="overrides",
        action=_KeyValue,
        default=[],
        metavar="KEY=VALUE",
        help="override a case value, e.g. --set optimizer.f=0.5 --set geometry.nelx=45 "
        "--set optimizer.rmin=off --set loads.0.force=[0,-2] (repeatable; values are TOML)",
    )


def read_case(path: Path, overrides: list[str]) -> Case:
    """The case file with its overrides, or a CommandError that says what is wrong in it."""
    from deto_lammps.setup.case import CaseError, load_case

    try:
        return load_case(path, overrides)
    except CaseError as err:
        raise CommandError(str(err)) from None


EXIT_CLOSED_STDOUT = 128 + 13  # as if stopped by SIGPIPE, like the shell's own commands


def quiet_on_closed_stdout(command) -> int:
    """``command()`` (an exit status), and EXIT_CLOSED_STDOUT without a traceback when whoever
    reads stdout stops reading (``deto schema | head``). Python turns SIGPIPE into
    BrokenPipeError; as its documentation recommends (signal, "Note on SIGPIPE"), stdout is
    pointed at devnull so that the flush at exit does not raise again. The output is flushed
    here, inside the guard, for the same reason."""
    import sys

    try:
        status = command()
        sys.stdout.flush()
        return status
    except BrokenPipeError:
        drop_stdout()
        return EXIT_CLOSED_STDOUT


def drop_stdout() -> None:
    """Point stdout at devnull after a BrokenPipeError, so that what is still printed (and the
    flush at exit) goes nowhere instead of raising again: a run whose reader went away can
    finish and write its results."""
    import os
    import sys

    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, sys.stdout.fileno())
    finally:
        os.close(devnull)
