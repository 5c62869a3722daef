"""Progress of a long LAMMPS minimisation, read from its log while it runs.

LAMMPS holds the Python thread that calls ``minimize`` until it returns, so a cold equilibrium
of a large model (1e4-1e5 FIRE steps) would run silent. LAMMPS writes a thermo line every
``THERMO_EVERY`` steps to its log (flushed); a watcher thread reads those lines and, once a
minimisation has run longer than ``after`` seconds, prints its step, force norm against the
tolerance, and an estimate of the time left from the recent decay of log |f|. Reading the log
changes nothing in the minimisation.
"""

from __future__ import annotations

import math
import queue
import sys
import threading
import time
from pathlib import Path

THERMO_EVERY = 1000  # minimiser steps between thermo lines in the log
PROGRESS_AFTER = 10.0  # seconds of one minimisation before it reports
PROGRESS_EVERY = 10.0  # seconds between reports


def thermo_rows(text: str) -> list[tuple[int, float]]:
    """(step, fnorm) of the thermo lines in ``text`` (``step pe fnorm ...``)."""
    rows = []
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[0].isdigit():
            try:
                rows.append((int(parts[0]), float(parts[2])))
            except ValueError:
                continue
    return rows


class _Watcher:
    """One daemon thread per process that watches each minimisation in turn: starting a thread
    per minimisation cost ~0.3 ms (its start and the handshake with it), about 1 % of a design
    iteration of the base case; handing it a job costs a queue put. Minimisations of one
    process run one after another, so one thread serves them all."""

    def __init__(self):
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = None
        self._lock = threading.Lock()

    def submit(self, job: "MinimizerProgress") -> None:
        with self._lock:
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._serve, name="deto-progress", daemon=True)
                self._thread.start()
        self._jobs.put(job)

    def _serve(self) -> None:
        while True:
            job = self._jobs.get()
            try:
                job._watch()
            except Exception:  # a report that failed (e.g. a closed stream) must not end the watcher
                pass


_WATCHER = _Watcher()


class MinimizerProgress:
    """``with MinimizerProgress(log, tolerance):`` around one ``minimize`` (tolerance in kN)."""

    def __init__(self, log: Path | None, tolerance: float, label: str = "equilibrium",
                 after: float = PROGRESS_AFTER, every: float = PROGRESS_EVERY, out=None):
        self.log, self.tolerance, self.label = log, tolerance, label
        self.after, self.every = after, every
        self.out = out or sys.stderr
        self._done = threading.Event()
        self.reports = 0

    def __enter__(self):
        if self.log is not None and Path(self.log).exists():
            self._offset = Path(self.log).stat().st_size
            self._start = time.perf_counter()
            _WATCHER.submit(self)
        return self

    def __exit__(self, *exc):
        # no join: waiting for the watcher cost ~1 ms per minimisation (most design iterations
        # take ~50 ms); it sees the event and ends this job without another report
        self._done.set()
        return False

    def _watch(self) -> None:
        if self._done.wait(max(0.0, self.after - (time.perf_counter() - self._start))):
            return
        first = None  # (seconds, step, fnorm) at the first report
        text = ""
        while not self._done.is_set():
            try:
                with open(self.log, "rb") as fh:
                    fh.seek(self._offset)
                    text += fh.read().decode(errors="replace")
                    self._offset = fh.tell()
            except OSError:
                return
            rows = thermo_rows(text)
            text = text[text.rfind("\n") + 1:]  # keep a partial last line for the next read
            if rows:
                step, fnorm = rows[-1]
                now = time.perf_counter() - self._start
                estimate = ""
                if first is None:
                    first = (now, step, fnorm)
                elif fnorm > self.tolerance and 0 < fnorm < first[2] and now > first[0]:
                    rate = (math.log(first[2]) - math.log(fnorm)) / (now - first[0])
                    left = (math.log(fnorm) - math.log(self.tolerance)) / rate
                    estimate = f", about {left:.0f} s left at the recent rate"
                if self._done.is_set():
                    return
                print(f"deto: {self.label} in progress: minimiser step {step}, {now:.0f} s, |f| = {fnorm:.3g} kN "
                      f"(tolerance {self.tolerance:.3g} kN){estimate}", file=self.out, flush=True)
                self.reports += 1
            if self._done.wait(self.every):
                return
