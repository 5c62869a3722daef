"""The ``deto`` command line: one module per command (run, check, sweep, plot, export, curve,
fracture, schema), each with ``add_parser(sub)`` and ``main(args, parser) -> exit status``. A command fails
by raising ``CommandError``; ``main`` prints it once, in one format."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

from deto_lammps import __version__
from deto_lammps.cli import check, curve, export, fracture, plot, run, schema, sweep
from deto_lammps.cli.common import EXIT_FAILED, CommandError
from deto_lammps.errors import UnsupportedLammps
from deto_lammps.runtime import early_signals

COMMANDS = {"run": run, "sweep": sweep, "plot": plot, "export": export, "curve": curve, "fracture": fracture, "check": check,
            "schema": schema}


def build_parser() -> argparse.ArgumentParser:
    """The ``deto`` argument parser (also read by the docs to generate the CLI reference)."""
    p = argparse.ArgumentParser(
        prog="deto",
        description="Discrete Element Topology Optimisation driven by LAMMPS. Units: mm, mg, us, kN (energy J).",
        epilog="Exit status: 0 converged, 1 ran but did not converge or failed, 2 bad input or a folder in use, "
        "128+N stopped by signal N (130 Ctrl-C, 143 SIGTERM, 138 SIGUSR1), resumable with deto run --resume DIR. "
        "An internal error (a bug) also exits with 1, one line on stderr naming deto-crash.txt (in the run "
        "folder, else the current directory), which holds the traceback to report; DETO_DEBUG=1 shows the "
        "traceback instead.",
    )
    p.add_argument("--version", action="version", version=f"deto_lammps {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    for command in COMMANDS.values():
        command.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    if threading.current_thread() is not threading.main_thread():
        return _main(argv)
    handlers = {signum: signal.getsignal(signum) for signum in (*early_signals.SIGNALS, signal.SIGINT)}
    try:
        return _main(argv)
    finally:  # called in-process (tests, scripts): leave the caller's handlers as they were
        early_signals.release()
        for signum, handler in handlers.items():
            signal.signal(signum, handler)


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "run":  # only a run turns signals into stop requests
            return run.main(args, parser, early_signals.hold())
        pending = list(early_signals.held)  # the others get their default action back
        early_signals.release()
        for signum in pending:
            os.kill(os.getpid(), signum)
        return COMMANDS[args.command].main(args, parser)
    except CommandError as err:
        print(f"deto: error: {err}", file=sys.stderr)
        return err.code
    except UnsupportedLammps as err:  # raised where any command first starts LAMMPS
        print(f"deto: error: {err}", file=sys.stderr)
        return EXIT_FAILED


def entry() -> int:
    """The console script (via ``console.entry``): ``main`` without a traceback for a Ctrl-C
    outside a run's iterations, nor for a bug (cli/crash.py; ``main`` itself lets both through)."""
    try:
        return main()
    except KeyboardInterrupt:
        return early_signals.interrupted()
    except BrokenPipeError:  # the reader of stdout went away: console.entry ends quietly (141)
        raise
    except Exception as err:
        from deto_lammps.cli import crash

        if crash.debugging():
            raise
        print(crash.report(err, sys.argv, build_parser), file=sys.stderr)
        return EXIT_FAILED
