"""The cycle watch of an OC run: the design iteration from which the design alternates between two
states at the move limit (``oc.period_two_cycle``, ``run.cycle_since``), and on stderr (rank 0)
the advice that converges such cases. A posed problem's cycle shows in its objective, not in c."""

from __future__ import annotations

import sys

from deto_lammps.optim.goals import UNITS
from deto_lammps.optim.oc import CYCLE_WINDOW, period_two_cycle
from deto_lammps.optim.observers.protocol import Observer, RunState


class Cycles(Observer):
    """Watches the history with the iteration that just went through; it comes before the
    history's own observer, so that its advice is on stderr before the row is written."""

    def iterated(self, run: RunState, iteration: int, step) -> None:
        case = run.case
        if case.optimizer.method != "oc" or run.cycle_since is not None:
            return
        recent, what = run.history[-CYCLE_WINDOW:], "objective" if run.posed else "c"
        values = [r[what] for r in recent] + [step.objective if run.posed else step.evaluation.c]
        changes = ([r["max_change"] for r in recent] + [step.change])[-CYCLE_WINDOW:]
        if not period_two_cycle(values, changes, case.optimizer.move):
            return
        run.cycle_since = iteration
        if run.rank0:
            low, high = sorted(values[-2:])
            what = "c" if not run.posed else "the objective"
            unit = "J" if not run.posed else UNITS[case.objective.kind]
            cure = ("a smaller optimizer.damping (0.3) converges such cases" if case.optimizer.damping > 0.3
                    else "optimizer.method = 'mma' converges such cases (mechanisms: cases/inverter.toml)")
            print(f"deto: design iteration {iteration}: the design alternates between two states at the OC "
                  f"move limit ({what} between {low:.6g} and {high:.6g} {unit}): it will not meet optimizer.tol; "
                  f"{cure}", file=sys.stderr, flush=True)
