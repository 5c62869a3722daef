"""SIGTERM and SIGUSR1 held from the first moment of a ``deto`` process.

A batch system may send its warning (``--signal=B:USR1@N``) or a quick ``scancel`` before the
run listens for signals (``interrupts.StopRequests``, set up once LAMMPS is imported and the
model built); their default action would kill the process with nothing written. ``hold()``
records them instead, and the run replays them as stop requests when it starts listening.
A Ctrl-C before then ends the process with one line (``interrupted``), never a traceback.
"""

from __future__ import annotations

import signal
import sys
import threading

SIGNALS = (signal.SIGTERM, signal.SIGUSR1)
held: list[int] = []
_installed = False


def hold() -> list[int]:
    """Record SIGTERM/SIGUSR1 in ``held`` from now on (main thread only; ignored signals stay ignored)."""
    global _installed
    if not _installed and threading.current_thread() is threading.main_thread():
        for signum in SIGNALS:
            if signal.getsignal(signum) is not signal.SIG_IGN:
                signal.signal(signum, lambda s, _frame: held.append(s))
        _installed = True
    return held


def release() -> None:
    """Back to the default actions (for in-process callers of ``cli.main``), forgetting what was held."""
    global _installed
    if _installed and threading.current_thread() is threading.main_thread():
        for signum in SIGNALS:
            if signal.getsignal(signum) is not signal.SIG_IGN:
                signal.signal(signum, signal.SIG_DFL)
    held.clear()
    _installed = False


def interrupted() -> int:
    """Report a Ctrl-C that reached the top of ``deto`` (a KeyboardInterrupt: the run was not yet
    listening for signals) in one line; returns its exit status, 130."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not cut this report
    command = next((a for a in sys.argv[1:] if not a.startswith("-")), "run")
    where = ("before a design iteration began; no run folder was changed" if command == "run"
             else f"during deto {command}")  # sweep, export, plot, curve may have written files
    print(f"deto: interrupted (SIGINT) {where}", file=sys.stderr, flush=True)
    return 128 + signal.SIGINT
