"""What the run's loop and its observers share: the run's state and the moments they are told of.

``optim.run`` repeats ``optim.loop.design_iteration`` and tells each observer, in the order it
lists them, of these moments (an observer defines those it acts on; ``Observer``'s do nothing):

    iterated(run, iteration, step)   a design iteration went through (``run.last`` is its step)
    advanced(run, iteration, over)   the run took it in (next design, convergence, stop request);
                                     ``over``: the design iterations end with it
    failed(run, iteration, err)      it failed (EquilibriumError, DesignError) or was stopped at
                                     once (RunInterrupted): the run ends after iteration - 1
    finishing(run, final)            the design iterations are over: each refines or adds to the
                                     final design's figures and summary entries (``FinalDesign``)
    finished(run, result)            the Result is built and summary.json written
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from deto_lammps.optim.goals import is_posed
from deto_lammps.optim.linearity import ElongationTracker
from deto_lammps.optim.loop import DesignStep, optimisation_of
from deto_lammps.runtime.comm import world
from deto_lammps.setup.case import Case
from deto_lammps.setup.problem import Problem
from deto_lammps.solvers import Engine


class RunState:
    """A run between its design iterations: what they leave behind, and when it stops."""

    def __init__(self, case: Case, problem: Problem, engines: list[Engine], stops, start: float, comm=None,
                 warned: set[str] | None = None):
        self.case, self.problem, self.engines, self.stops = case, problem, engines, stops
        self.output = None
        """The run folder (``io.rundir.RunOutput``), None without one."""
        self.start = start
        self.comm = comm if comm is not None else world()
        self.rank0 = self.comm.Get_rank() == 0
        self.several = len(problem.names) > 1
        self.warned = set() if warned is None else warned
        """The warnings the run has printed, one set for all its engines (``make_engine``)."""
        self.optimisation = optimisation_of(case, problem, self.warned, self.comm)
        self.posed = is_posed(case)
        """Whether the history has the objective and constraint columns (a problem other than the paper's)."""
        self.history: list[dict] = []
        self.chi = problem.initial_chi()
        """The design variables the next (or the failed) iteration evaluates (chi itself unless
        optimizer.filter = 'density')."""
        self.last: DesignStep | None = None
        """The last design iteration that went through."""
        self.began = time.perf_counter()
        """When the current design iteration began (``time.perf_counter``)."""
        self.positions = [problem.lattice.positions] * len(problem.names)
        """Per load case, the equilibrium the next iteration starts from."""
        self.converged, self.error, self.interrupted, self.cycle_since = False, None, None, None
        self.elongations = ElongationTracker(problem.model.law, problem.lattice.bonds)
        """The largest a|r - r0| of the run's equilibria (``optim.linearity``)."""


@dataclass
class FinalDesign:
    """The last design evaluated and its figures as the Result will report them (``finishing``)."""

    chi: np.ndarray
    eqs: list
    c: float
    c_cases: list | None
    objective: float | None
    constraints: list | None
    estimates: dict | None = None
    """Its ``error_estimates`` entries (``observers.settling``), None where it was not refined."""
    extra: dict = field(default_factory=dict)
    """The Result's other fields (max_bond_strain, the 0-1 design's), and entries the run takes out
    before building it: ``estimates_01``, ``objective_01``."""


class Observer:
    """One part of what a run does around its design iterations; the moments are the module's."""

    def iterated(self, run: RunState, iteration: int, step: DesignStep) -> None:
        pass

    def advanced(self, run: RunState, iteration: int, over: bool) -> None:
        pass

    def failed(self, run: RunState, iteration: int, err: Exception) -> None:
        pass

    def finishing(self, run: RunState, final: FinalDesign) -> None:
        pass

    def finished(self, run: RunState, result) -> None:
        pass


def notify(observers: list[Observer], moment: str, run: RunState, *args) -> None:
    """Tells each observer, in order, of ``moment`` (a method name of ``Observer``)."""
    for observer in observers:
        getattr(observer, moment)(run, *args)
