"""The accuracy of a run's figures (``optim.accuracy``): each design iteration's equilibria settled
to the preset's error target, the history row's ``refined`` and ``error_*`` columns, the final
design's figures refined to ``accuracy.ACCURATE``, and summary.json's ``error_estimates``."""

from __future__ import annotations

import numpy as np

from deto_lammps.optim import accuracy
from deto_lammps.optim.goals import is_posed
from deto_lammps.optim.loop import DesignStep, Evaluation, evaluation_from
from deto_lammps.optim.observers.protocol import FinalDesign, Observer, RunState
from deto_lammps.runtime.progress import phase
from deto_lammps.setup.case import Case
from deto_lammps.setup.sections import ACCURACY_TARGET


class Settling(Observer):
    """The settling of one run: ``settle`` is the loop's (``design_iteration``'s last argument)."""

    def __init__(self, run: RunState):
        self.run = run
        problem = run.problem
        self.target = ACCURACY_TARGET[run.case.solver.accuracy]
        """The estimated relative error of the objective (and c) a design iteration's equilibria are refined to."""
        self.fresh_estimates = accuracy.affordable(problem, accuracy.FRESH_SECONDS)
        self.newton_rounds = accuracy.affordable(problem, accuracy.REFINE_SECONDS)
        self.settled: tuple | None = None
        """The last design iteration's ``accuracy.settle``: (evaluation, errors, Settled)."""

    def settle(self, evaluation: Evaluation) -> Evaluation:
        """A design iteration's equilibria refined until the estimated relative error of its
        objective (and c) is at most the preset's target (``accuracy.settle``); the estimate is
        kept for the history row."""
        run = self.run
        self.settled = accuracy.settle(run.problem, run.optimisation.goals, run.engines, evaluation,
                                       len(run.case.supports), self.target, self.fresh_estimates,
                                       self.newton_rounds)
        return self.settled[0]

    def error_columns(self, step: DesignStep) -> dict:
        """The history row's ``refined`` (the refinement steps ``accuracy.settle`` took) and its
        estimated relative errors (``optim.accuracy``): those ``settle`` computed, solved on the
        factorisation the engines hold (two triangular solves), else on a fresh one where that is
        cheap (``accuracy.FRESH_SECONDS``); NaN where there is neither."""
        run = self.run
        if self.settled is not None and self.settled[0] is step.evaluation:
            errors, refined = self.settled[1], self.settled[2].steps
        else:  # an iteration that did not settle (none at present): estimated here
            errors, refined = None, 0
            for fresh in (False, True) if self.fresh_estimates else (False,):
                errors = errors or accuracy.estimate(run.problem, run.optimisation.goals, run.engines,
                                                     step.evaluation, step.objective, step.constraints,
                                                     len(run.case.supports), fresh=fresh)
        names = error_column_names(run.case, run.problem.names)
        if errors is None:
            return {"refined": refined} | dict.fromkeys(names, float("nan"))
        rel = errors.relative()
        values = [rel["c"]] + (rel["c_cases"] if run.several else [])
        if run.posed:
            values += [rel["objective"]] + rel["constraints"]
        values += [v for per_case in rel["reactions"] for v in per_case]
        return {"refined": refined} | dict(zip(names, values))

    def loop_accuracy(self) -> dict:
        """summary.json's ``error_estimates["loop"]``: the preset's ``target`` on the design
        iterations' estimated relative error of the objective (and c), how many iterations were
        ``refined`` to meet it, and those that still exceed it (``above_target``: what the engine
        could reach), from the history's ``refined`` and ``error_*`` columns."""
        def reached(row) -> float:
            values = [row.get("error_c", float("nan"))] + ([row.get("error_objective", float("nan"))] if posed else [])
            return max((v for v in values if np.isfinite(v)), default=float("nan"))

        rows, posed = self.run.history, self.run.posed
        return {"target": self.target, "refined": sum(1 for r in rows if r.get("refined", 0)),
                "refinement_steps": int(sum(r.get("refined", 0) for r in rows)),
                "above_target": sum(1 for r in rows if reached(r) > self.target),
                "unestimated": sum(1 for r in rows if not np.isfinite(reached(r)))}

    def finishing(self, run: RunState, final: FinalDesign) -> None:
        """The final design's figures refined (``accurate``), unless the run stopped or failed."""
        if not run.interrupted and run.last is not None and run.error is None:
            ev, final.objective, final.constraints, final.estimates = self.accurate(run.last.evaluation)
            final.eqs, final.c, final.c_cases = list(ev.equilibria), ev.c, list(ev.c_cases)

    def accurate(self, evaluation: Evaluation) -> tuple[Evaluation, float, list, dict | None]:
        """An evaluation's figures refined until the objective's estimated relative error is at
        most ``accuracy.ACCURATE`` (or what the engines reach): (evaluation, objective,
        constraints, its ``error_estimates`` entries: the relative estimates, and ``refined``
        with the rounds taken and the estimate reached). A model too large to factorise once
        (``accuracy.ONE_OFF_SECONDS``) is not refined: its figures carry the estimate on the
        factorisation its engines hold, or None where they hold none."""
        run = self.run
        problem, goals = run.problem, run.optimisation.goals
        fresh = accuracy.affordable(problem, accuracy.ONE_OFF_SECONDS)
        seen: dict[int, tuple] = {}

        def figures(eqs) -> float:
            ev = evaluation_from(problem, evaluation.chi, eqs, evaluation.seconds)
            objective = goals.objective.value(problem, ev)
            constraints = [c.value(problem, ev) for c in goals.constraints]
            errors = accuracy.estimate(problem, goals, run.engines, ev, objective, constraints,
                                       len(run.case.supports), fresh=fresh)
            seen[id(eqs)] = (ev, objective, constraints, errors, eqs)
            return accuracy.objective_error(errors)

        first = tuple(evaluation.equilibria)
        if fresh:
            with phase("refining the figures"):
                done = accuracy.refine(problem, run.engines, evaluation.chi, first, figures)
        else:  # too large to factorise even once: the figures carry their estimate (held factors) only
            done = accuracy.Refinement(reached=figures(first), equilibria=first)
        ev, objective, constraints, errors, _ = seen[id(done.equilibria)]
        if errors is None:
            return ev, objective, constraints, None
        rel = errors.relative()
        rel["reactions"] = seen[id(first)][3].relative()["reactions"]  # those summary.json reports: the loop's
        rel["refined"] = {"rounds": done.rounds, "reached": done.reached, "target": accuracy.ACCURATE}
        return ev, objective, constraints, rel


def error_column_names(case: Case, names) -> list[str]:
    """History columns of the estimated relative errors (``optim.accuracy``), after every other:
    error_c, error_c_NAME per load case when there are several, error_objective and
    error_constraint_I for a posed problem, error_reaction_S (of the support's resultant, suffixed
    _NAME per load case when there are several)."""
    several = len(names) > 1
    out = ["error_c"] + ([f"error_c_{n}" for n in names] if several else [])
    if is_posed(case):
        out += ["error_objective"] + [f"error_constraint_{i}" for i in range(len(case.constraint_list))]
    suffixes = [f"_{n}" for n in names] if several else [""]
    return out + [f"error_reaction_{s}{suffix}" for suffix in suffixes for s in range(len(case.supports))]


def error_estimates(final: dict | None, zero_one: dict | None, loop: dict | None = None) -> dict | None:
    """summary.json's ``error_estimates``: the relative estimates of the final design's figures
    (c, c_cases, objective, constraints, reactions) and of its 0-1 design's (c_01, c_01_cases,
    objective_01, constraints_01), how each was refined (``refined``, ``refined_01``), and the
    design iterations' (``loop``, ``Settling.loop_accuracy``)."""
    if final is None and zero_one is None and loop is None:
        return None
    out = {"c": None, "objective": None, "c_01": None, "objective_01": None, "constraints": None}
    if loop is not None:
        out["loop"] = loop
    if final is not None:
        out |= {k: final[k] for k in ("c", "objective", "constraints", "c_cases", "reactions", "refined")}
    if zero_one is not None:
        out |= {"c_01": zero_one["c"], "objective_01": zero_one["objective"],
                "constraints_01": zero_one["constraints"], "c_01_cases": zero_one["c_cases"],
                "refined_01": zero_one["refined"]}
    return _finite(out)


def _finite(value):
    """``value`` with every non-finite float as None (valid JSON)."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    return value
