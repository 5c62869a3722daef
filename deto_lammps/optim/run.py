"""A DETO run: one loop over the design iterations of ``optim.loop``, and the observers it tells.

``optimize`` builds the problem and the engines (one per load case), opens the run folder (in
agreement over MPI ranks), then repeats ``design_iteration`` until convergence, the iteration cap,
a failure or a stop request agreed over the ranks, telling its observers (``optim.observers``, the
moments in ``observers.protocol``) in this order: the engines' warnings, the cycle watch, the
history row, the settling of the figures, the dumps, the caller's progress and callback, the
checkpoints, the 0-1 evaluation, the comparison with small displacements and the pictures. At
the end it builds the ``Result`` and writes summary.json. Units: c in J, positions mm, reactions
kN, seconds.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from deto_lammps.optim.goals import HOLDS_TOLERANCE
from deto_lammps.optim.loop import DesignError, design_iteration, evaluation_from
from deto_lammps.optim.observers import checkpoints, history
from deto_lammps.optim.observers.cycles import Cycles
from deto_lammps.optim.observers.dumps import Dumps
from deto_lammps.optim.observers.nonlinearity import Nonlinearity
from deto_lammps.optim.observers.pictures import Pictures
from deto_lammps.optim.observers.protocol import FinalDesign, Observer, RunState, notify
from deto_lammps.optim.observers.relay import EngineWarnings
from deto_lammps.optim.observers.settling import Settling, error_estimates
from deto_lammps.optim.observers.zero_one import ZeroOne
from deto_lammps.optim.result import Result
from deto_lammps.optim.run_folder import open_output
from deto_lammps.optim.zero_one import zero_one_kept
from deto_lammps.runtime.comm import any_rank, world
from deto_lammps.runtime.interrupts import NoStops, RunInterrupted
from deto_lammps.runtime.progress import phase
from deto_lammps.setup.case import Case
from deto_lammps.setup.problem import Problem, build_problem
from deto_lammps.solvers import Engine, Equilibrium, EquilibriumError, make_engine


def optimize(
    case: Case,
    out: str | Path | None = None,
    overwrite: bool = False,
    progress: Callable[[dict], None] | None = None,
    engine: Engine | list[Engine] | None = None,
    callback: Callable[[dict, np.ndarray, Equilibrium], None] | None = None,
    resume: bool = False,
    stops=None,
    comm=None,
) -> Result:
    """Run DETO on a case. Writes to ``out`` when given (rank 0 only); returns the Result.

    ``resume=True`` continues the run in ``out`` from its last checkpoint (``checkpoint.npz``,
    written every ``output.checkpoint_every`` iterations and whenever the design iterations
    end: at convergence, the cap, a stop or a failure): same design sequence as a run that was
    never interrupted. A checkpoint of a run whose design iterations are over (converged, or
    at a cap that is not raised) finishes it: 0-1 design, final dumps, summary, pictures.
    A damaged checkpoint raises ``CheckpointError`` before any engine starts.

    ``engine``: the engine to use, or one per load case (default: ``make_engine`` for each).

    ``callback(row, chi, eq)`` is called after every design iteration with the history row,
    the design just evaluated and its equilibrium (the first load case's) for benchmarks and
    scripted studies.

    ``stops`` (``runtime.interrupts.StopRequests``): signals that stop the run, at the end of the
    iteration or at once; the run then checkpoints its last finished iteration and returns a
    Result with ``interrupted`` set.

    ``comm``: the communicator of the run's MPI ranks (``runtime.comm``; default its ``world()``),
    handed to the engines it makes; rank 0 writes, and every stop and refusal is agreed on it.
    """
    comm = comm if comm is not None else world()
    start = time.perf_counter()
    engines: list[Engine] = []
    warned: set[str] = set()  # the warnings printed, once per run whatever the number of engines
    own_engines = engine is None
    output = run = None
    try:
        with phase("setup"):  # its long parts report inside it ("setup: LAMMPS: reading the data file ...")
            problem = build_problem(case)
            case.check_engine_fits()
            state = checkpoints.resume_state(out, problem, case) if resume else None
            if state:
                start -= state["elapsed"]
            engines = _engines_for(problem, engine)
            # The engines first: under MPI they start MPI in every rank, so that a refusal on rank 0 (a folder
            # in use, or not empty) can be agreed by all ranks instead of leaving them waiting in LAMMPS.
            if own_engines:
                for model in problem.models:
                    engines.append(make_engine(case, model, stops=stops, comm=comm, warned=warned))
            # The run's goals before its folder: a selector that picks nothing is refused with nothing written
            run = RunState(case, problem, engines, stops or NoStops(), start, comm, warned)
            settling = Settling(run)
            observers = [EngineWarnings(), Cycles(), history.History(settling), settling, Dumps(),
                         history.RowListeners(progress, callback), checkpoints.Checkpoints(), ZeroOne(settling),
                         Nonlinearity(), Pictures()]
            with phase("the run folder"):  # model.data: the longest part of the set-up at scale
                run.output = output = open_output(out, case, problem, engines, overwrite, state, comm)
        _iterate(run, observers, settling, state)
        return _finish(run, observers, settling)
    finally:
        for adjoint in (run.optimisation.adjoints or []) if run else []:
            adjoint.close()
        if own_engines:
            for e in engines:
                e.close()
        if output:
            output.close()


def _iterate(run: RunState, observers: list[Observer], settling: Settling, state: dict | None) -> None:
    """Design iterations until convergence, the iteration cap, a failure or a stop request."""
    first = checkpoints.resume(run, state) if state else 1
    if first is None:  # a checkpoint whose design iterations are over: the run only finishes
        return
    cap = run.case.optimizer.max_iterations
    for iteration in range(first, cap + 1):
        run.began = time.perf_counter()
        try:
            with phase(f"design iteration {iteration}", took=False):  # its own line says its time
                step = design_iteration(run.problem, run.engines, run.optimisation, run.chi, settling.settle)
        except (EquilibriumError, DesignError, RunInterrupted) as err:
            if isinstance(err, RunInterrupted):  # stopped at once: this iteration is dropped, the last one kept
                run.interrupted = err
            else:
                run.error = f"design iteration {iteration}: {err}"
            notify(observers, "failed", run, iteration, err)
            return
        run.last = step
        notify(observers, "iterated", run, iteration, step)
        # a posed problem converges only where its constraints hold (MMA may end outside them)
        met = step.change <= run.case.optimizer.tol and all(
            v <= limit * (1 + HOLDS_TOLERANCE) for v, limit in zip(step.constraints, run.optimisation.goals.limits))
        run.converged = not run.optimisation.updater.advance_beta(met) and met  # projection: only at beta_max
        run.chi, run.positions = step.chi_next, [eq.positions for eq in step.evaluation.equilibria]
        stop_now = not run.converged and any_rank(run.comm, run.stops.requested())  # the same answer on every rank
        if stop_now:
            run.interrupted = RunInterrupted(run.stops.signum or signal.SIGINT, immediate=False)
        over = run.converged or stop_now or iteration >= cap
        notify(observers, "advanced", run, iteration, over)
        if over:
            break


def _finish(run: RunState, observers: list[Observer], settling: Settling) -> Result:
    """The Result of the last design evaluated; unless stopped, its final dumps, the 0-1
    design and its equilibrium, summary.json and the pictures."""
    problem, rows, last = run.problem, run.history, run.last
    if last is not None:
        ev = last.evaluation
        final = FinalDesign(ev.chi, list(ev.equilibria), ev.c, list(ev.c_cases), last.objective, last.constraints)
    else:  # failed on the first design evaluated here
        final = FinalDesign(run.optimisation.design.chi(run.chi, run.optimisation.updater.beta),
                            [Equilibrium(p.copy(), np.zeros(problem.lattice.n_bonds), 0, float("nan"))
                             for p in run.positions], rows[-1]["c"] if rows else float("nan"), None,
                            rows[-1].get("objective") if rows else None, None)
    notify(observers, "finishing", run, final)
    extra = final.extra
    extra["error_estimates"] = error_estimates(final.estimates, extra.pop("estimates_01", None),
                                               settling.loop_accuracy())
    if "chi_01" in extra:
        extra["chi_01"] = problem.reported_chi(extra["chi_01"])
    chi, eqs = problem.reported_chi(final.chi), problem.reported_equilibria(final.eqs)
    objective_01 = extra.pop("objective_01", None)
    evaluation = evaluation_from(problem, final.chi, final.eqs) if last is not None else None
    summary_objective, summary_constraints = run.optimisation.goals.summary(
        run.case, final.objective, final.constraints, objective_01, problem=problem, evaluation=evaluation)
    final_beta = rows[-1].get("beta") if rows else None
    extra["zero_one_kept"] = zero_one_kept(run.case, final.objective, objective_01, final_beta)
    timed = [e.timings for e in run.engines if hasattr(e, "timings")]
    engine_seconds = {name: round(sum(t.get(name, 0.0) for t in timed), 3)
                      for name in ("minimize", "predict", "bond_coeff", "gather", "other")} if timed else None
    plugin = getattr(run.engines[0], "coefficients", "memory") in ("memory", "weights")
    result = Result(case=run.case, model=problem.reported.model, chi=chi, positions=eqs[0].positions, c=final.c,
                    converged=run.converged, iterations=len(rows), wall_seconds=time.perf_counter() - run.start,
                    history=rows, error=run.error, interrupted=run.interrupted, cycle_since=run.cycle_since,
                    problem=problem.reported, c_cases=final.c_cases, objective=summary_objective,
                    constraints=summary_constraints, law_note=run.elongations.note(
                        run.case.solver.engine, plugin, failed=run.error is not None),
                    engine_seconds=engine_seconds, **extra)
    if run.output:
        run.output.summary(result.summary())
    notify(observers, "finished", run, result)
    return result


def _engines_for(problem: Problem, engine) -> list[Engine]:
    if engine is None:
        return []
    engines = list(engine) if isinstance(engine, (list, tuple)) else [engine]
    if len(engines) != len(problem.models):
        raise ValueError(f"optimize: {len(engines)} engine(s) given for {len(problem.models)} load case(s); "
                         "pass one engine per load case (Problem.models), or none")
    return engines
