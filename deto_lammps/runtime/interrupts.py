"""Signals turned into stop requests that a run obeys between (or inside) design iterations.

=============  ==========================================================================
signal         what the run does
=============  ==========================================================================
SIGINT         Ctrl-C: finish the current design iteration, checkpoint it, stop.
SIGINT again   stop at once: the current iteration is dropped, the last finished one kept.
SIGUSR1        as the first Ctrl-C (``#SBATCH --signal=USR1@120`` warns ahead of a time limit).
SIGTERM        as the second Ctrl-C: SLURM sends it at the time limit and on ``scancel``,
               then kills after KillWait (30 s by default).
=============  ==========================================================================

Python's handlers only run when the main thread returns to the interpreter, which it does not
while inside LAMMPS (a minimisation can last minutes at scale). So the handlers do nothing
themselves: the interpreter's C-level handler writes every signal to a wakeup socket
(``signal.set_wakeup_fd``), and a thread reading it records the request at once, in memory and
as files of a private folder; no exception is ever raised at a random point of the loop. LAMMPS reads them through ``is_file()`` in a
``fix halt`` every ``HALT_EVERY`` minimiser steps, reduced over MPI ranks (every rank stops at
the same step whichever rank saw the signal first), and the loop reads the same reduced
value at the end of each iteration (``Engine.stop_requested``).
"""

from __future__ import annotations

import shutil
import signal
import socket
import tempfile
import threading
from pathlib import Path

SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1)
SOFT, HARD = "soft", "hard"


class RunInterrupted(Exception):
    """A run stopped by a signal; ``signum`` the first signal received; ``during``: what it
    stopped other than a design iteration (``"the 0-1 evaluation"``), or None."""

    def __init__(self, signum: int, immediate: bool, during: str | None = None):
        self.signum, self.immediate, self.during = signum, immediate, during
        super().__init__(f"stopped by {signal.Signals(signum).name}")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class StopRequests:
    """Context manager: while inside, SIGINT/SIGTERM/SIGUSR1 become stop requests.

    ``requested(level)``: whether a stop of that level (``soft``: at the end of the iteration,
    ``hard``: now) was asked for in this process. Files ``flag(level)`` exist from then on.
    """

    def __init__(self):
        self.folder = Path(tempfile.mkdtemp(prefix="deto_stop_"))
        self.signum: int | None = None
        self._level: str | None = None
        self._interrupts = 0
        self._done = threading.Event()
        self._thread: threading.Thread | None = None
        self._handled: list[int] = []

    def flag(self, level: str) -> Path:
        return self.folder / level

    def requested(self, level: str = SOFT) -> bool:
        return self._level == HARD or (level == SOFT and self._level == SOFT)

    def request(self, signum: int) -> None:
        """What the receiving thread does for each signal (also callable directly, e.g. in tests)."""
        if self.signum is None:
            self.signum = signum
        if signum == signal.SIGINT:
            self._interrupts += 1
        hard = signum == signal.SIGTERM or self._interrupts >= 2
        self._level = HARD if hard else (self._level or SOFT)
        self.flag(SOFT).touch()
        if hard:
            self.flag(HARD).touch()

    def _receive(self) -> None:
        while True:
            try:
                data = self._reader.recv(64)
            except OSError:
                return
            if not data or self._done.is_set():
                return
            for signum in data:
                if signum in self._handled:
                    self.request(signum)

    def __enter__(self) -> "StopRequests":
        if threading.current_thread() is not threading.main_thread():
            return self  # signals reach the main thread only: nothing to listen for here
        # a background job of a non-interactive shell ignores SIGINT: keep it ignored, as Python does
        self._handled = [s for s in SIGNALS if signal.getsignal(s) is not signal.SIG_IGN]
        self._reader, self._writer = socket.socketpair()
        self._writer.setblocking(False)
        self._old_handlers = {s: signal.signal(s, lambda *_: None) for s in self._handled}
        self._old_wakeup = signal.set_wakeup_fd(self._writer.fileno(), warn_on_full_buffer=False)
        self._thread = threading.Thread(target=self._receive, name="deto-signals", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        if self._thread is not None:
            signal.set_wakeup_fd(self._old_wakeup)
            for signum, handler in self._old_handlers.items():
                # once stopping, a further signal must not kill the process while it reports
                signal.signal(signum, signal.SIG_IGN if self.signum is not None else handler)
            self._done.set()
            self._writer.send(b"\0")  # wake the reader
            self._thread.join()
            self._reader.close()
            self._writer.close()
        shutil.rmtree(self.folder, ignore_errors=True)


class NoStops:
    """Stand-in when nobody listens for signals (library use without ``StopRequests``)."""

    folder = None
    signum = None

    def requested(self, level: str = SOFT) -> bool:
        return False
