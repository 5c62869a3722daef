"""The history: one row a design iteration (c, energies, volume, change, minimiser effort, seconds;
the objective and constraints of a posed problem, c per load case, the support reactions, the
error columns), kept in ``run.history`` and written to history.csv; then handed to the caller's
progress and callback. Units: c in J, reactions kN, seconds."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from deto_lammps.mechanics.reactions import support_reactions
from deto_lammps.optim.goals import history_columns
from deto_lammps.optim.loop import DesignStep
from deto_lammps.optim.objective import external_work
from deto_lammps.optim.observers.protocol import Observer, RunState
from deto_lammps.optim.observers.settling import Settling, error_column_names
from deto_lammps.optim.projection import grey_fraction
from deto_lammps.setup.case import Case
from deto_lammps.setup.problem import Problem


class History(Observer):
    """The row of each design iteration; its ``refined`` and error columns are ``settling``'s."""

    def __init__(self, settling: Settling):
        self.settling = settling

    def iterated(self, run: RunState, iteration: int, step: DesignStep) -> None:
        run.history.append(self.row(run, iteration, step))
        run.elongations.add(step.evaluation.chi, step.evaluation.equilibria)
        if run.output:
            try:
                run.output.history_row(run.history[-1])
            except OSError as err:  # a write to an open file names none
                raise OSError(err.errno, err.strerror, err.filename or str(run.output.dir / "history.csv")) from err

    def row(self, run: RunState, iteration: int, step: DesignStep) -> dict:
        problem, ev = run.problem, step.evaluation
        weights, x0 = problem.weights, problem.lattice.positions
        eqs = ev.equilibria
        row = {
            "iteration": iteration,
            "c": ev.c,
            "strain_energy": problem.reported_figure(float(sum(w * energy.sum()
                                                               for w, energy in zip(weights, ev.energies)))),
            "external_work": problem.reported_figure(float(sum(w * external_work(m.force, eq.positions - x0)
                                                               for w, m, eq in zip(weights, problem.models, eqs)))),
            "volume_fraction": problem.volume_of(ev.chi),
            "max_change": step.change,
            "minimizer_iterations": int(sum(eq.iterations for eq in eqs)),
            "residual": max(eq.residual for eq in eqs),
            "minimizer_seconds": ev.seconds,
            "seconds": time.perf_counter() - run.began,
        }
        if run.posed:
            row["objective"] = step.objective
            row.update({f"constraint_{i}": v for i, v in enumerate(step.constraints)})
            if run.case.optimizer.projection:
                row["beta"] = run.optimisation.updater.beta
                row["grey_fraction"] = grey_fraction(ev.chi, problem.chi_min)
        if run.several:
            row.update({f"c_{n}": c_l for n, c_l in zip(problem.names, ev.c_cases)})
        row.update(reaction_columns(problem.reported, problem.reported_chi(ev.chi), problem.reported_equilibria(eqs),
                                    len(run.case.supports)))
        row.update(self.settling.error_columns(step))
        return row


class RowListeners(Observer):
    """The caller's ``progress(row)`` (rank 0) and ``callback(row, chi, eq)`` (``optimize``'s)."""

    def __init__(self, progress: Callable[[dict], None] | None, callback: Callable | None):
        self.progress, self.callback = progress, callback

    def iterated(self, run: RunState, iteration: int, step: DesignStep) -> None:
        if self.progress and run.rank0:
            self.progress(run.history[-1])
        if self.callback:
            self.callback(run.history[-1], step.evaluation.chi, step.evaluation.equilibria[0])


def columns(case: Case, problem: Problem) -> list[str]:
    """history.csv's columns after the fixed ones (``io.rundir.RunOutput``'s ``columns``)."""
    names = problem.names
    return (([f"c_{n}" for n in names] if len(names) > 1 else [])
            + reaction_column_names(names, len(case.supports), problem.lattice.axes)
            + history_columns(case) + ["refined"] + error_column_names(case, names))


def reaction_column_names(names, n_supports: int, axes: str = "xy") -> list[str]:
    """History columns of the support reactions: reaction_S_x, reaction_S_y (, reaction_S_z) per
    [[supports]] entry S (0-based), suffixed _NAME per load case when there are several."""
    suffixes = [""] if len(names) == 1 else [f"_{n}" for n in names]
    return [f"reaction_{s}_{c}{suffix}" for suffix in suffixes for s in range(n_supports) for c in axes]


def reaction_columns(problem: Problem, chi: np.ndarray, eqs, n_supports: int) -> dict:
    out = {}
    names = problem.names
    for l, (m, eq) in enumerate(zip(problem.models, eqs)):
        r = support_reactions(m, m.bond_stiffness(chi), eq, n_supports)
        suffix = "" if len(names) == 1 else f"_{names[l]}"
        for s in range(n_supports):
            for a, c in enumerate(m.lattice.axes):
                out[f"reaction_{s}_{c}{suffix}"] = float(r[s, a])
    return out
