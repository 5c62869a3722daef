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

from deto_lammps.solvers.engine import Engine, Equilibrium, EquilibriumError

__all__ = ["Engine", "Equilibrium", "EquilibriumError", "make_engine", "predictor_solver"]


def make_engine(case, model, log=None, stops=None, comm=None, warned: set[str] | None = None) -> Engine:
    """The engine a case asks for (``solver.engine``); ``log``: LAMMPS log file path; ``stops``:
    the run's ``interrupts.StopRequests``; ``comm``: the run's communicator (``runtime.comm``,
    default its ``world()``); ``warned``: the warnings the run has printed, one set for all its
    engines (``lammps.session.coefficient_route``). The LAMMPS engine gets the Newton predictor
    the case asks for (``solver.predictor``, ``solver.predictor_solver``), built here; without
    one, its error steps and refinements solve with the tangent solver the predictor would have
    had (``LammpsEngine.exact_tangent``)."""
    s = case.solver
    if s.engine == "lammps":
        from deto_lammps.solvers.lammps.engine import LammpsEngine, newton_predictor

        solver = predictor_solver(case, model, comm)  # checked whether or not the predictor is on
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
            predictor=newton_predictor(model, solver, comm) if s.predictor else None,
            comm=comm,
            warned=warned,
            exact_solver=solver,  # the error steps' and refinements' without a predictor
        )
    from deto_lammps.solvers.exact import LinearEngine, NewtonEngine

    if s.engine == "linear":
        return LinearEngine(model, stops=stops)
    return NewtonEngine(model, warm_start=s.warm_start, load_steps=case.load_steps, stops=stops)


def predictor_solver(case, model, comm=None) -> str:
    """``solver.predictor_solver`` resolved (``solvers.memory.predictor_holds``): ``auto`` takes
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
    from deto_lammps.solvers.memory import predictor_holds, size_of_lattice

    comm = comm if comm is not None else world()
    ranks = comm.Get_size()
    # rank 0's answer for all: each rank reads the node's free memory at its own moment, and ranks
    # that chose different solvers would wait in different collectives
    held = comm.bcast(predictor_holds(size_of_lattice(model.lattice), ranks) if comm.Get_rank() == 0 else None, root=0)
    if ranks > 1 and not petsc_installed() and comm.Get_rank() == 0 and not _SAID:
        _SAID.append(True)
        print(f"deto: note: the predictor's tangent is solved whole on each of the {ranks} ranks "
              f"(solver.predictor_solver = '{held}'): no distributed solver is installed; {PETSC_INSTALL}",
              file=sys.stderr, flush=True)
    return held


_SAID: list = []
