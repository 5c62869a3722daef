"""checkpoint.npz: written every ``output.checkpoint_every`` design iterations and whenever they
end (convergence, the cap, a stop, a failure: then of the last one that went through), and read
back by a resume (``resume``): the same design sequence as a run that was never interrupted. When
the design iterations are over it also keeps the last one's design and equilibria (``final``), so
that a resume only finishes the run."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from deto_lammps.io.checkpoints import CHECKPOINT, CheckpointError, Layout, load_checkpoint
from deto_lammps.optim.loop import DesignStep, Evaluation
from deto_lammps.optim.observers.protocol import Observer, RunState
from deto_lammps.runtime.progress import phase
from deto_lammps.setup.case import Case
from deto_lammps.setup.problem import Problem
from deto_lammps.solvers import Equilibrium


class Checkpoints(Observer):
    def advanced(self, run: RunState, iteration: int, over: bool) -> None:
        cap, every = run.case.optimizer.max_iterations, run.case.output.checkpoint_every
        if over:  # converged, at the cap or stopped after an iteration: the last one is kept
            checkpoint(run, iteration, final=run.converged or iteration >= cap)
        elif every and iteration % every == 0:
            checkpoint(run, iteration)

    def failed(self, run: RunState, iteration: int, err: Exception) -> None:
        checkpoint(run, iteration - 1)  # a resume tries this iteration again


def checkpoint(run: RunState, iteration: int, final: bool = False) -> None:
    """checkpoint.npz after design iteration ``iteration``; ``final``: the design iterations
    are over, and it keeps the last one's design and equilibria for the finish."""
    if run.output:
        with phase("writing checkpoint.npz"):
            run.output.checkpoint(iteration, run.chi, np.stack(run.positions), run.history,
                                  time.perf_counter() - run.start, [e.solver_state() for e in run.engines],
                                  law_elongation=run.elongations.state(),
                                  optimizer_state=run.optimisation.updater.state(),
                                  final=_final_state(run) if final else None)


def resume_state(out, problem: Problem, case: Case) -> dict:
    """The checkpoint in ``out``, checked against the problem (``CheckpointError`` when it cannot
    be resumed from): read before any engine starts."""
    lattice = problem.lattice
    state = load_checkpoint(Path(out), Layout(len(problem.initial_chi()), len(problem.names), lattice.n_particles,
                                              lattice.dim, lattice.n_bonds, int(problem.design.sum())))
    cap = case.optimizer.max_iterations
    if state["final"] is None and state["iteration"] >= cap:
        raise CheckpointError(f"{out}/{CHECKPOINT} holds design iteration {state['iteration']}, at the cap "
                              f"(optimizer.max_iterations = {cap}), without the design it evaluated (it was written "
                              f"by an earlier version): --set optimizer.max_iterations={state['iteration'] + 1} "
                              "or more continues it")
    return state


def resume(run: RunState, state: dict) -> int | None:
    """The run as its checkpoint ``state`` left it (engines included): the design iteration to go
    on from, or None where its design iterations are over (it only finishes)."""
    run.chi, run.history = state["next_chi"], state["history"]
    run.positions = list(state["positions"])
    run.elongations.restore(state.get("law_elongation"))
    run.optimisation.updater.restore(state.get("optimizer_state") or {})
    if state["iteration"] > 0:  # a checkpoint of iteration 0 holds the lattice: start cold
        for e, positions, solver in zip(run.engines, run.positions, state.get("solver_states") or
                                         [None] * len(run.engines)):
            e.set_positions(positions)
            e.restore_solver_state(solver)
    final = state.get("final")
    if final is not None and (final["step"]["converged"] or state["iteration"] >= run.case.optimizer.max_iterations):
        _restore_final(run, final)  # nothing left to iterate: the run only finishes
        return None
    return state["iteration"] + 1


def _restore_final(run: RunState, final: dict) -> None:
    """The last design iteration of a checkpoint whose design iterations are over, as the
    run had it when it ended (``save_checkpoint``'s ``final``)."""
    step = final["step"]
    eqs = tuple(Equilibrium(p, e, int(i), float(r), bool(s)) for p, e, i, r, s in zip(
        run.positions, final["elongation"], final["iterations"], final["residual"], final["small_displacement"]))
    evaluation = Evaluation(final["chi"], eqs, (), tuple(step["c_cases"]), step["c"], 0.0)
    run.last = DesignStep(evaluation, np.zeros(0), run.chi, float("nan"), step["objective"],
                          tuple(step["constraints"]))
    run.converged, run.cycle_since = bool(step["converged"]), step.get("cycle_since")


def _final_state(run: RunState) -> dict:
    """What a resume needs of the last design iteration to finish the run (``_restore_final``)."""
    ev = run.last.evaluation
    eqs = ev.equilibria
    return {"chi": ev.chi, "elongation": np.stack([eq.elongation for eq in eqs]),
            "residual": np.array([eq.residual for eq in eqs], dtype=float),
            "iterations": np.array([eq.iterations for eq in eqs], dtype=np.int64),
            "small_displacement": np.array([eq.small_displacement for eq in eqs], dtype=bool),
            "step": {"c": float(ev.c), "c_cases": [float(c) for c in ev.c_cases],
                     "objective": float(run.last.objective), "converged": run.converged,
                     "constraints": [float(v) for v in run.last.constraints], "cycle_since": run.cycle_since}}
