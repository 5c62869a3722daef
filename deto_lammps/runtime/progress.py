"""Progress of the long parts of a run on stderr: phases, and the LAMMPS minimisation.

A run at 1e5-1e6 particles spends minutes in single calls that print nothing of their own: the
set-up (the lattice, the LAMMPS data file, ``read_data``, the plugin's compile), the predictor's
sparse factorisations (minutes at 2e6 unknowns: docs/performance.md) and the
minimisation. ``phase(label)`` around such a call prints ``deto: LABEL in progress, N s`` every
``PROGRESS_EVERY`` seconds once it has run ``PROGRESS_AFTER`` seconds, and ``deto: LABEL took N s``
at its end if it ran that long; a phase whose cost is known beforehand (``estimate``, e.g. from
``solvers.predictor.factorisation_seconds``) and passes the threshold says so when it starts.
Phases nest: a phase's label prefixes every report made inside it (``deto: 0-1 evaluation:
equilibrium in progress: ...``), and an outer phase stays quiet while an inner one reports.
Everything prints on MPI rank 0 alone.

LAMMPS holds the Python thread that calls ``minimize`` until it returns, so a cold equilibrium
of a large model (1e4-1e5 FIRE steps) would run silent. LAMMPS writes a thermo line every
``THERMO_EVERY`` steps to its log (flushed); ``MinimizerProgress`` reads those lines and, once a
minimisation has run longer than ``after`` seconds, prints its step, force norm against the
tolerance, and an estimate of the time left from the recent decay of log |f|. Reading the log
changes nothing in the minimisation.

Both report from one watcher thread, which runs while the main thread is in LAMMPS (ctypes
releases the GIL) or in SuperLU (scipy's ``splu`` releases it too, so the watcher reports on
time during a long factorisation).
"""

from __future__ import annotations

import collections
import math
import sys
import threading
import time
from pathlib import Path


THERMO_EVERY = 1000  # minimiser steps between thermo lines in the log
PROGRESS_AFTER = 10.0  # seconds of one minimisation or phase before it reports
PROGRESS_EVERY = 10.0  # seconds between reports


def duration(seconds: float) -> str:
    """An estimate as people read it: ``40 s``, ``2.5 min``, ``21 min``, ``2.1 h``, ``35 h``."""
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 600:
        return f"{seconds / 60:.1f} min"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h" if seconds < 36000 else f"{seconds / 3600:.0f} h"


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


_is_rank0: bool | None = None  # this process's answer, once


def _rank0() -> bool:
    global _is_rank0
    if _is_rank0 is None:
        from deto_lammps.runtime.comm import is_root

        _is_rank0 = is_root()
    return _is_rank0


_context = threading.local()
_writing = threading.Lock()


def _emit(out, line: str) -> None:
    """One whole line on ``out``: the watcher and the main thread both report, and ``print``'s
    separate write of the newline would let their lines run into each other."""
    with _writing:
        out.write(line + "\n")
        out.flush()


def _labels() -> list[str]:
    if not hasattr(_context, "labels"):
        _context.labels = []
    return _context.labels


def context_prefix() -> str:
    """The labels of the phases this thread is in, outermost first, as ``"A: B: "``."""
    return "".join(f"{label}: " for label in _labels())


def say(text: str, out=None) -> None:
    """``deto: PHASES: TEXT`` on stderr (or ``out``), on MPI rank 0 alone, as one whole line."""
    if _rank0():
        _emit(out or sys.stderr, f"deto: {context_prefix()}{text}")


IDLE_POLL = 1.0  # seconds: how late the watcher may notice a job that reports after at least this long


class _Job:
    """What the watcher serves: started at ``_start`` (perf_counter), reports every ``every`` s
    after ``after`` s until ``done``."""

    after: float
    every: float
    _start: float
    done = False
    _last: float | None = None  # perf_counter of its last report

    def _report(self, elapsed: float) -> bool:
        """One report at ``elapsed`` s; whether it printed."""
        raise NotImplementedError


class _Watcher:
    """One daemon thread per process that watches every running job (phases and minimisations).
    Handing it a job is a list append: it looks for new jobs at least every IDLE_POLL seconds, and
    is woken only for a job that reports sooner than that (tests). Starting a thread per
    minimisation cost ~0.3 ms, and waking one per job ~30 us, against a design iteration of
    ~30 ms on the base case. Jobs nest (a minimisation inside a phase): a job that is due reports
    unless a job started after it (inside it) has reported within its interval or is about to
    report for the first time, so about one line per interval tells where the run is, from the
    innermost job that has something to say."""

    def __init__(self):
        self._pending: collections.deque = collections.deque()
        self._wake = threading.Event()
        self._thread = None
        self._lock = threading.Lock()

    def submit(self, job: _Job) -> None:
        if self._thread is None or not self._thread.is_alive():
            with self._lock:
                if self._thread is None or not self._thread.is_alive():
                    self._thread = threading.Thread(target=self._serve, name="deto-progress", daemon=True)
                    self._thread.start()
        self._pending.append(job)
        if job.after < IDLE_POLL:
            self._wake.set()

    def _serve(self) -> None:
        active: list[list] = []  # [when it is due, job], in the order submitted
        while True:
            while self._pending:
                job = self._pending.popleft()
                active.append([job._start + job.after, job])
            active = [entry for entry in active if not entry[1].done]
            now = time.perf_counter()
            # of the jobs inside the one looked at: their latest report, and the first report due
            # of those that have not reported yet (about to speak)
            spoke, first = -math.inf, math.inf
            for entry in reversed(active):
                due, job = entry
                if due <= now:
                    if now - spoke >= job.every and first >= now + job.every:
                        try:
                            if job._report(now - job._start):
                                job._last = time.perf_counter()
                        except Exception:  # a report that failed (e.g. a closed stream) must not end the watcher
                            pass
                    entry[0] = now + max(job.every, 0.01)
                if job._last is not None:
                    spoke = max(spoke, job._last)
                else:
                    first = min(first, entry[0])
            horizon = min([due for due, _ in active] + [now + IDLE_POLL])
            self._wake.wait(max(0.0, horizon - time.perf_counter()))
            self._wake.clear()


_WATCHER = _Watcher()


class phase(_Job):
    """``with phase("predictor: factorising the tangent of 402,837 unknowns"):`` around one long
    call: ``deto: LABEL in progress, N s`` every ``every`` s once it has run ``after`` s (default
    ``PROGRESS_AFTER``, ``PROGRESS_EVERY``), ``deto: LABEL took N s`` at its end if it ran that
    long. ``estimate`` (s): a known cost; at or above ``after`` the phase announces itself,
    ``deto: LABEL (about N s)``, before it starts (and before any call that might hold the GIL).
    ``announce``: a line printed as it starts whatever its estimate, ``deto: LABEL: ANNOUNCE``.
    ``took=False``: no closing line (a design iteration, whose own line says its time).
    Reports made inside the phase (nested phases, ``MinimizerProgress``) carry its label as a
    prefix. Prints on MPI rank 0 alone; costs a few microseconds."""

    def __init__(self, label: str, estimate: float | None = None, announce: str | None = None,
                 after: float | None = None, every: float | None = None, out=None, took: bool = True):
        self.label, self.estimate, self.announce, self.took = label, estimate, announce, took
        # read when built, so that a test or a benchmark may change the module's constants
        self.after = PROGRESS_AFTER if after is None else after
        self.every = PROGRESS_EVERY if every is None else every
        self.out = out
        self._active = False
        self.reports = 0
        self.seconds = 0.0

    def _print(self, text: str) -> None:
        _emit(self.out or sys.stderr, f"deto: {self._full}{text}")
        self.reports += 1

    def __enter__(self):
        self._full = context_prefix() + self.label
        _labels().append(self.label)
        self._active = _rank0()
        self._start = time.perf_counter()
        if self._active:
            if self.announce:
                self._print(f": {self.announce}")
            if self.estimate is not None and self.estimate >= self.after:
                self._print(f" (about {duration(self.estimate)})")
            _WATCHER.submit(self)
        return self

    def __exit__(self, kind, *exc):
        self.done = True
        labels = _labels()
        if labels and labels[-1] == self.label:
            labels.pop()
        self.seconds = time.perf_counter() - self._start
        if self._active and self.took and kind is None and self.seconds >= self.after:
            self._print(f" took {self.seconds:.0f} s")
        return False

    def _report(self, elapsed: float) -> bool:
        if self.done:
            return False
        self._print(f" in progress, {elapsed:.0f} s")
        return True



class MinimizerProgress(_Job):
    """``with MinimizerProgress(log, tolerance):`` around one ``minimize`` (tolerance in kN)."""

    def __init__(self, log: Path | None, tolerance: float, label: str = "equilibrium",
                 after: float | None = None, every: float | None = None, out=None):
        self.log, self.tolerance, self.label = log, tolerance, label
        self.after = PROGRESS_AFTER if after is None else after
        self.every = PROGRESS_EVERY if every is None else every
        self.out = out or sys.stderr
        self.reports = 0
        self._first = None  # (seconds, step, fnorm) at the first report
        self._text = ""

    def __enter__(self):
        if self.log is not None and Path(self.log).exists():
            self.label = context_prefix() + self.label
            self._offset = Path(self.log).stat().st_size
            self._start = time.perf_counter()
            _WATCHER.submit(self)
        return self

    def __exit__(self, *exc):
        # no join: waiting for the watcher cost ~1 ms per minimisation (most design iterations
        # take ~50 ms); it sees the flag and ends this job without another report
        self.done = True
        return False

    def _report(self, elapsed: float) -> bool:
        try:
            with open(self.log, "rb") as fh:
                fh.seek(self._offset)
                self._text += fh.read().decode(errors="replace")
                self._offset = fh.tell()
        except OSError:
            return False
        rows = thermo_rows(self._text)
        self._text = self._text[self._text.rfind("\n") + 1:]  # keep a partial last line for the next read
        if not rows:
            return False
        step, fnorm = rows[-1]
        now = time.perf_counter() - self._start
        estimate = ""
        first = self._first
        if first is None:
            self._first = (now, step, fnorm)
        elif fnorm > self.tolerance and 0 < fnorm < first[2] and now > first[0]:
            rate = (math.log(first[2]) - math.log(fnorm)) / (now - first[0])
            left = (math.log(fnorm) - math.log(self.tolerance)) / rate
            estimate = f", about {duration(left)} left at the recent rate"
        if self.done:
            return False
        _emit(self.out, f"deto: {self.label} in progress: minimiser step {step}, {now:.0f} s, |f| = {fnorm:.3g} kN "
                        f"(tolerance {self.tolerance:.3g} kN){estimate}")
        self.reports += 1
        return True
