"""The 0-1 evaluation at a run's end (``output.zero_one``): the thresholded design
(``optim.zero_one``), its equilibrium per load case with its figures refined, its dumps
(final_01.dump, final_01.NAME.dump), and what it says as it starts: an announcement on a large
model, a warning where a loaded particle is void."""

from __future__ import annotations

import dataclasses

import numpy as np

from deto_lammps.mechanics.model import SOLID_THRESHOLD
from deto_lammps.optim.loop import evaluate_all
from deto_lammps.optim.observers.dumps import dumps_of_each
from deto_lammps.optim.observers.protocol import FinalDesign, Observer, RunState
from deto_lammps.optim.observers.settling import Settling
from deto_lammps.optim.zero_one import projected_threshold, zero_one_of
from deto_lammps.runtime import progress as reports
from deto_lammps.runtime.interrupts import RunInterrupted
from deto_lammps.runtime.progress import phase
from deto_lammps.solvers import EquilibriumError
from deto_lammps.solvers.assembly import factorisation_seconds


class ZeroOne(Observer):
    """Its figures are refined as the final design's are (``settling.accurate``)."""

    def __init__(self, settling: Settling):
        self.settling = settling

    def finishing(self, run: RunState, final: FinalDesign) -> None:
        if not run.interrupted and run.case.output.zero_one and run.history:
            final.extra.update(self.evaluate(run, final.chi))

    def evaluate(self, run: RunState, chi: np.ndarray) -> dict:
        """The 0-1 design (``optim.zero_one.zero_one_of``: a projected design thresholded at the
        projection's threshold, any other with round(f N) solid particles), its c per load case and
        its dumps."""
        problem, threshold = run.problem, zero_one_threshold(run)
        if threshold is None and run.optimisation.goals.objective.is_volume:  # as many solid as the design holds
            problem = dataclasses.replace(problem, volume_fraction=problem.volume_of(chi))
        chi_01 = zero_one_of(problem, chi, threshold)
        out = {"chi_01": chi_01}
        try:
            # its reports name it: "deto: 0-1 evaluation: equilibrium in progress: ... about 7631 s left"
            with phase("0-1 evaluation", announce=announcement(run)):
                if run.rank0 and (why := far_zero_one(run, chi, chi_01)):
                    reports.say(why)
                evaluation = evaluate_all(run.problem, run.engines, chi_01)
        except EquilibriumError as err:
            return out | {"error_01": str(err)}
        except RunInterrupted as stop:  # the checkpoint holds the last design iteration: a resume finishes
            stop.during = "the 0-1 evaluation"
            run.interrupted = stop
            return out
        try:
            evaluation, objective_01, _, estimates = self.settling.accurate(evaluation)
        except RunInterrupted as stop:
            stop.during = "the 0-1 evaluation"
            run.interrupted = stop
            return out
        run.elongations.add(chi_01, evaluation.equilibria)
        if run.output:
            dumps_of_each(run, "final_01", len(run.history), chi_01, evaluation.equilibria)
        return out | {"c_01_cases": list(evaluation.c_cases), "c_01": evaluation.c, "objective_01": objective_01,
                      "estimates_01": estimates}


def zero_one_threshold(run: RunState) -> float | None:
    """The physical chi at which a projected run's final design is thresholded (at the beta it
    was evaluated at: the history's, since beta may double after the last iteration), None for a
    run without projection."""
    opt = run.case.optimizer
    if not opt.projection:
        return None
    beta = run.history[-1].get("beta", run.optimisation.updater.beta) if run.history else run.optimisation.updater.beta
    return projected_threshold(beta, opt.eta, run.problem.chi_min)


def announcement(run: RunState) -> str | None:
    """What the 0-1 evaluation says as it starts on a large model (None on a small one): one
    whose equilibria took PROGRESS_AFTER or longer in the run, or whose predictor
    factorisation is estimated to (``assembly.factorisation_seconds``)."""
    lattice = run.problem.lattice
    slowest = max((row["minimizer_seconds"] for row in run.history), default=0.0)
    factorisation = factorisation_seconds(lattice.dim * lattice.n_particles, lattice.dim)
    if max(slowest, factorisation) < reports.PROGRESS_AFTER:
        return None
    return (f"the equilibrium of the 0-1 design, {lattice.n_particles:,} particles (the run's equilibria took "
            f"up to {slowest:.0f} s)")


def far_zero_one(run: RunState, chi: np.ndarray, chi_01: np.ndarray) -> str | None:
    """Why the 0-1 design's equilibrium lies out of any solver's reach, or None: a loaded
    particle that it makes void hangs on bonds of chi_min^p k0 or less (1e-12 k0 between two
    void particles at the defaults), so the load moves it ~F / (chi_min^2p k0) (~1e10 mm for
    1 kN at the defaults: the Newton engine's c of such a design is ~1e9 J). The predictor
    refuses that Newton step (the potential rises there) and FIRE pulls the particle along at
    |f| = the load until its cap. It happens where the thresholded design is uniform (a run
    of one design iteration: particle order alone then picks the solid particles)."""
    void = chi_01 < SOLID_THRESHOLD
    loaded = np.zeros(len(chi_01), dtype=bool)
    for model in run.problem.models:
        loaded |= np.abs(model.force).sum(axis=1) > 0
    n_void = int((loaded & void).sum())
    if not n_void:
        return None
    design = chi[run.problem.design]
    uniform = len(design) > 0 and float(design.max()) == float(design.min())
    why = (" (the design is uniform, as after one design iteration: particle order alone picked its solid "
           "particles)") if uniform else ""
    n_loaded = int(loaded.sum())
    which = ("the loaded particle is void" if n_loaded == 1 else
             f"{n_void} of the {n_loaded} loaded particles are void")
    return (f"{which} in the 0-1 design{why}: held by bonds of chi_min^p k0 or less, its equilibrium lies far "
            "out (FIRE may run to its cap, 3 x solver.max_iterations steps; an exact engine's c of it means "
            "little); output.zero_one = false skips it")
