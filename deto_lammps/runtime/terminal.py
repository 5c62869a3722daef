"""A run's design iterations as one live line on a terminal, or as one plain line each in a log.

On a terminal (stdout is a TTY) ``iteration_progress`` shows one line that rich redraws in place:
the iteration against the cap, the objective the run optimises with its unit, max|dchi| against
``optimizer.tol``, iterations per second, and an estimate of the iterations and the time left.
The estimate is the sooner of two: where the recent trend of max|dchi| meets the tolerance (a
least-squares line through log max|dchi| over the last ``TREND_WINDOW`` iterations: the change
of a converging run decays about geometrically), and the iteration cap; the line says which.
A run also converges only once its constraints hold (and, with projection, at beta_max), so the
trend's count is a lower bound there. Whatever else the run prints meanwhile (the ``deto:``
reports on stderr when it is the same terminal) appears above the line. The line ends when the
run does (finished, stopped or an error), so what follows starts on a line of its own.

Piped (a log file, SLURM output) the callback is the plain one, one greppable line per
iteration, and rich is not imported.
"""

from __future__ import annotations

import contextlib
import math
import signal
import sys
import time
from collections.abc import Callable, Sequence

import numpy as np

from deto_lammps.runtime.progress import duration

TREND_WINDOW = 10  # design iterations the trend of max|dchi| is fitted over
RATE_WINDOW = 10  # design iterations the iterations per second are measured over
REFRESH_PER_SECOND = 2  # the elapsed time ticks on between iterations


def iterations_left_by_trend(changes: Sequence[float], tol: float, window: int = TREND_WINDOW) -> int | None:
    """Design iterations after the last of ``changes`` (max|dchi| per iteration, oldest first)
    until the change is <= ``tol``, where a line through log(change) against the iteration, fitted
    to the last ``window`` changes, meets log(tol). Exact for a geometric decay c_i = c_0 r^i:
    the smallest k with c_last r^k <= tol. 0 when the last change or the fitted one is at or
    below ``tol`` already; None when there is no trend to follow (fewer than 3 positive changes, or a change
    that does not decrease)."""
    if len(changes) and changes[-1] <= tol:  # met: what holds the run on is not the change
        return 0
    recent = np.asarray(changes[-window:], dtype=float)
    recent = recent[np.isfinite(recent) & (recent > 0)]
    if len(recent) < 3 or not tol > 0:
        return None
    steps = np.arange(len(recent), dtype=float)
    slope, intercept = np.polyfit(steps, np.log(recent), 1)
    fitted_last = intercept + slope * steps[-1]
    if fitted_last <= math.log(tol) + 1e-12:
        return 0
    if not slope < -1e-12:
        return None
    # the rounding margin keeps an exact meeting (c_last r^3 == tol) at 3, not 4
    return max(1, math.ceil((math.log(tol) - fitted_last) / slope - 1e-9))


def iterations_left(changes: Sequence[float], tol: float, iteration: int, cap: int) -> tuple[int, str]:
    """(design iterations left, what bounds them): the trend of max|dchi| towards ``tol``
    (``iterations_left_by_trend``) or the iteration cap, whichever comes first; ``"trend"`` or
    ``"cap"``."""
    to_cap = max(0, cap - iteration)
    by_trend = iterations_left_by_trend(changes, tol)
    if by_trend is not None and by_trend < to_cap:
        return by_trend, "trend"
    return to_cap, "cap"


def objective_label(kind: str) -> tuple[str, str]:
    """(name, unit) of an objective on the line: c in J, an output displacement in mm, the volume
    fraction without a unit."""
    return {"compliance": ("c", "J"), "displacement": ("u_out", "mm"), "volume": ("V", "")}[kind]


class LiveLine:
    """The callback of the design iterations on a terminal: ``with LiveLine(...) as line:``, then
    ``line(row)`` per history row; the line ends with the block (``stops``: the run's
    ``StopRequests``, whose signal the last line names)."""

    def __init__(self, kind: str, tol: float, cap: int, stops=None, file=None):
        self.name, self.unit = objective_label(kind)
        self.kind, self.tol, self.cap, self.stops = kind, tol, cap, stops
        self.file = file or sys.stdout
        self.changes: list[float] = []
        self.times: list[float] = []  # perf_counter at each row
        self.row: dict | None = None
        self.start = time.perf_counter()
        self.ended: str | None = None
        self._live = None
        self._drawn = 0.0  # perf_counter of the last redraw made here

    def __enter__(self) -> "LiveLine":
        from rich.console import Console
        from rich.live import Live

        console = Console(file=self.file, highlight=False, soft_wrap=False)
        # stderr into the live display only when it is a terminal too (then it is the screen the
        # line is on); redirected to a file it stays there
        self._live = Live(console=console, get_renderable=self._render, auto_refresh=True,
                          refresh_per_second=REFRESH_PER_SECOND, transient=False,
                          redirect_stdout=True, redirect_stderr=_isatty(sys.stderr))
        self.start = time.perf_counter()
        self._live.start()
        return self

    def __exit__(self, kind, err, tb) -> bool:
        if kind is not None:
            self.ended = "stopped" if issubclass(kind, KeyboardInterrupt) else "error"
        elif self.stops is not None and getattr(self.stops, "signum", None) is not None:
            self.ended = f"stopped by {signal.Signals(self.stops.signum).name}"
        else:
            self.ended = "finished"
        if self._live is not None:
            self._live.stop()  # a last refresh, then the cursor on the next line
        return False

    def __call__(self, row: dict) -> None:
        now = time.perf_counter()
        first = self.row is None
        self.changes.append(float(row["max_change"]))
        self.times.append(now)
        self.row = row
        # at once for the first row (a short run may end before the next tick), then at the ticks
        if self._live is not None and (first or now - self._drawn >= 1.0 / REFRESH_PER_SECOND):
            self._drawn = now
            self._live.refresh()

    def rate(self) -> float | None:
        """Design iterations per second over the last RATE_WINDOW iterations (the first: its own time)."""
        if len(self.times) >= 2:
            recent = self.times[-RATE_WINDOW - 1:]
            return (len(recent) - 1) / max(recent[-1] - recent[0], 1e-9)
        if self.row is not None and self.row.get("seconds", 0) > 0:
            return 1.0 / self.row["seconds"]
        return None

    def text(self) -> str:
        """The line as it stands (without the bar)."""
        elapsed = time.perf_counter() - self.start
        row = self.row
        if row is None:
            return f"design iteration 1/{self.cap}: starting, {duration(elapsed)}"
        it = row["iteration"]
        value = row.get("objective", row["c"])  # a posed problem's objective; the paper's problem minimises c
        unit = f" {self.unit}" if self.unit else ""
        rate = self.rate()
        parts = [f"it {it}/{self.cap}", f"{self.name} = {value:.6e}{unit}",
                 f"max|dchi| = {row['max_change']:.4f} (tol {self.tol:g})"]
        if rate is not None:
            parts.append(f"{rate:.2f} it/s")
        if self.ended:
            parts.append(f"{self.ended}, {duration(elapsed)} elapsed")
        else:
            left, why = iterations_left(self.changes, self.tol, it, self.cap)
            if left == 0:
                parts.append("at the iteration cap" if why == "cap" else "max|dchi| at tol")
            else:
                reason = "trend of max|dchi| to tol" if why == "trend" else "iteration cap"
                eta = f", {_seconds(left / rate)}" if rate else ""
                parts.append(f"~{left} it left ({reason}){eta}")
            parts.append(f"{duration(elapsed)} elapsed")
        return "  ".join(parts)

    def _render(self):
        from rich.progress_bar import ProgressBar
        from rich.table import Table
        from rich.text import Text

        grid = Table.grid(padding=(0, 1))
        grid.add_column(width=20)
        grid.add_column(no_wrap=True, overflow="ellipsis")
        done = self.row["iteration"] if self.row else 0
        total = self.cap
        if self.row is not None and not self.ended:
            total = done + iterations_left(self.changes, self.tol, done, self.cap)[0]
        elif self.ended == "finished":
            total = max(done, 1)  # a stopped or failed run keeps its bar against the cap
        grid.add_row(ProgressBar(total=max(total, 1), completed=done, width=20), Text(self.text()))
        return grid


def _seconds(seconds: float) -> str:
    return "< 1 s" if seconds < 1 else f"~{duration(seconds)}"


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # a replaced or closed stream
        return False


@contextlib.contextmanager
def iteration_progress(case, plain: Callable[[dict], None], quiet: bool, stops=None):
    """The design iterations' callback for ``optimize(progress=...)``: None when ``quiet``, a
    ``LiveLine`` while stdout is a terminal, ``plain`` (one line per iteration) otherwise."""
    if quiet:
        yield None
    elif not _isatty(sys.stdout):
        yield plain
    else:
        with LiveLine(case.objective.kind, case.optimizer.tol, case.optimizer.max_iterations, stops) as line:
            yield line
