"""One equilibrium interface, several engines.

An engine is built once for a model and then asked, every design iteration, for the static
equilibrium under the model's dead loads with the given bond stiffnesses:

    engine = make_engine(case, model)
    eq = engine.solve(bond_stiffness)      # kN/mm per bond
    eq.positions, eq.elongation            # mm

``elongation`` is r_ij - r0 in the engine's own kinematics (the linear engine uses the
projection of the relative displacement on the undeformed bond).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np


class EquilibriumError(RuntimeError):
    """An equilibrium that could not be found; the message says why and what to change."""


@dataclass
class Equilibrium:
    positions: np.ndarray
    """``(N, dim)`` deformed positions, mm."""
    elongation: np.ndarray
    """``(M,)`` r_ij - r0 per bond, mm."""
    iterations: int
    """Minimiser or Newton iterations spent on this equilibrium."""
    residual: float
    """Norm of the out-of-balance force at the end, kN."""
    small_displacement: bool = False
    """Whether the equilibrium is of the small-displacement (linear) model: forces act along the
    undeformed bond directions."""


class Engine:
    """What every engine is: built once for a model, asked every design iteration for the
    equilibrium of a design, closed at the end (``with engine: ...`` closes it too).

    ``capabilities`` declares what an engine offers beyond that, instead of callers probing
    for methods: ``"log"`` (a LAMMPS log it writes: ``set_log``, ``new_warnings``),
    ``"collective"`` (its answers to ``any_rank`` and ``stop_requested`` are agreed over MPI
    ranks). Stress and reactions are not the engine's: they follow from an ``Equilibrium``
    (``mechanics.stress``, ``mechanics.reactions``).
    """

    name: str = "engine"
    capabilities: frozenset[str] = frozenset()

    def solve(self, bond_stiffness: np.ndarray) -> Equilibrium:
        """Equilibrium of one design (``bond_stiffness``: kN/mm per bond) at the full load."""
        raise NotImplementedError

    def equilibrium_from(self, start: np.ndarray | None, bond_stiffness: np.ndarray, load: float,
                         path: bool = False) -> Equilibrium:
        """Equilibrium under ``load`` x the dead loads from positions ``start`` (``(N, dim)`` mm;
        None: the engine's current state); ``path``: one step of a load path (``path.py``),
        where an engine may give up sooner."""
        raise NotImplementedError

    def set_positions(self, positions: np.ndarray) -> None:
        """Start the next solve from these positions (``(N, dim)`` mm), e.g. on resume."""

    def adjoint(self, bond_stiffness: np.ndarray, eq: Equilibrium, load: np.ndarray) -> np.ndarray:
        """``(N, dim)`` lambda with K_T lambda = ``load`` (``(N, dim)``, kN) on the free components
        and 0 on the held ones, K_T the tangent stiffness at ``eq``: the adjoint of a response
        whose derivative in u is ``load`` (mm per kN). This default solves with the exact tangent
        of the model's geometrically nonlinear network (``solvers.exact.NewtonEngine.adjoint``)."""
        from deto_lammps.solvers.exact import NewtonEngine

        tangent = self.__dict__.get("_tangent_engine")
        if tangent is None:
            tangent = self._tangent_engine = NewtonEngine(self.model)
        return tangent.adjoint(bond_stiffness, eq, load)

    def solver_state(self) -> dict[str, np.ndarray | int] | None:
        """Arrays beyond the positions that a checkpoint keeps so that a resumed run takes the
        same steps (the LAMMPS engine's chord factorisation), or None."""
        return None

    def restore_solver_state(self, state: dict | None) -> None:
        """Take back a checkpoint's ``solver_state`` (after ``set_positions``)."""

    def stop_requested(self, level: str = "soft") -> bool:
        """Whether a signal asked the run to stop (``runtime.interrupts``); under MPI the same
        answer on every rank, so call it on every rank at the same point."""
        return self.stops.requested(level)

    def any_rank(self, flag: bool) -> bool:
        """Whether ``flag`` holds on any MPI rank (collective; ``flag`` itself on one process)."""
        return flag

    def set_log(self, path) -> None:
        """Continue the engine's log in ``path`` (engines with the ``"log"`` capability)."""
        raise NotImplementedError(f"the {self.name} engine writes no log")

    def new_warnings(self) -> list[str]:
        """Warnings the engine's program wrote since the last call (none without a log)."""
        return []

    def close(self) -> None:
        """Release what the engine holds (a LAMMPS instance, temporary files)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def make_engine(case, model, log=None, stops=None, comm=None, warned: set[str] | None = None) -> Engine:
    """The engine a case asks for (``solver.engine``); ``log``: LAMMPS log file path; ``stops``:
    the run's ``interrupts.StopRequests``; ``comm``: the run's communicator (``runtime.comm``,
    default its ``world()``); ``warned``: the warnings the run has printed, one set for all its
    engines (``lammps.engine.coefficient_route``)."""
    s = case.solver
    if s.engine == "lammps":
        from deto_lammps.solvers.lammps.engine import LammpsEngine

        return LammpsEngine(
            model,
            log=log,
            min_style=s.min_style,
            ftol=s.ftol,
            max_iterations=s.max_iterations,
            dt=s.dt,
            dmax=s.dmax,
            warm_start=s.warm_start,
            load_steps=case.load_steps,
            stops=stops,
            coefficients=s.bond_coefficients,
            predictor=s.predictor,
            predictor_solver=predictor_solver(case, model, comm),
            comm=comm,
            warned=warned,
        )
    from deto_lammps.solvers.exact import LinearEngine, NewtonEngine

    if s.engine == "linear":
        return LinearEngine(model, stops=stops)
    return NewtonEngine(model, warm_start=s.warm_start, load_steps=case.load_steps, stops=stops)


def predictor_solver(case, model, comm=None) -> str:
    """``solver.predictor_solver`` resolved (``runtime.memory.predictor_holds``): ``auto`` takes
    PETSc (``petsc``) on several MPI ranks where petsc4py is installed and the model's LU would
    take seconds, else ``lu``; whichever of ``memory.predictor_preference`` first fits this node's
    memory, else ``amg``. Raises CaseError where the case asks for a solver
    this environment lacks, saying what installs it; on several ranks without a distributed
    solver rank 0 says so once, with the line that installs one."""
    from deto_lammps.errors import CaseError
    from deto_lammps.runtime.comm import world
    from deto_lammps.solvers.tangent import DISTRIBUTED, PETSC_INSTALL, PETSC_MISSING, has_mumps, petsc_installed

    asked = case.solver.predictor_solver
    if asked in DISTRIBUTED and not petsc_installed():
        raise CaseError(PETSC_MISSING.format(asked=asked))
    if asked == "mumps" and not has_mumps():
        raise CaseError("solver.predictor_solver = 'mumps': the installed PETSc has no MUMPS (configure PETSc with "
                        "--download-mumps --download-scalapack, which needs a Fortran compiler); or set "
                        "solver.predictor_solver = 'petsc'")
    if asked != "auto":
        return asked
    from deto_lammps.runtime.memory import predictor_holds, size_of_lattice

    comm = comm if comm is not None else world()
    ranks = comm.Get_size()
    held = predictor_holds(size_of_lattice(model.lattice), ranks)
    if ranks > 1 and not petsc_installed() and comm.Get_rank() == 0 and not _SAID:
        _SAID.append(True)
        print(f"deto: note: the predictor's tangent is solved whole on each of the {ranks} ranks "
              f"(solver.predictor_solver = '{held}'): no distributed solver is installed; {PETSC_INSTALL}",
              file=sys.stderr, flush=True)
    return held


_SAID: list = []
