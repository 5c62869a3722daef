"""A DETO run: the design iterations of ``optim.loop`` and everything around them.

``optimize`` builds the problem and the engines (one per load case), opens the run folder (in
agreement over MPI ranks), then lets a ``Run`` iterate: after each design iteration it records
the history row, watches for a period-2 cycle, writes dumps and checkpoints and asks for stop
requests; at the end it solves the 0-1 design, writes the final dumps, the summary and the
pictures, and returns the ``Result``. Units: c in J, positions mm, reactions kN, seconds.
"""

from __future__ import annotations

import dataclasses
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from deto_lammps.io.checkpoints import CHECKPOINT, CheckpointError, Layout, load_checkpoint
from deto_lammps.io.locks import RunLocked
from deto_lammps.io.rundir import OutputExistsError, RunOutput
from deto_lammps.mechanics.model import SOLID_THRESHOLD
from deto_lammps.mechanics.reactions import support_reactions
from deto_lammps.mechanics.stress import bond_strain, equilibrium_stress_volume, stress_columns, tributary_volume
from deto_lammps.optim import accuracy
from deto_lammps.optim.goals import HOLDS_TOLERANCE, UNITS, history_columns, is_posed
from deto_lammps.optim.law_note import ElongationTracker
from deto_lammps.optim.loop import (DesignError, DesignStep, Evaluation, design_iteration, evaluate_all,
                                    evaluation_from, optimisation_of)
from deto_lammps.optim.objective import external_work
from deto_lammps.optim.oc import CYCLE_WINDOW, period_two_cycle
from deto_lammps.optim.projection import grey_fraction
from deto_lammps.optim.result import Result
from deto_lammps.optim.zero_one import zero_one_kept, zero_one_of
from deto_lammps.runtime import progress as reports
from deto_lammps.runtime.interrupts import NoStops, RunInterrupted
from deto_lammps.runtime.progress import phase
from deto_lammps.setup.case import Case
from deto_lammps.setup.problem import Problem, build_problem
from deto_lammps.setup.sections import ACCURACY_TARGET
from deto_lammps.setup.symmetry import unfold_equilibrium
from deto_lammps.solvers import Engine, Equilibrium, EquilibriumError, make_engine
from deto_lammps.solvers.assembly import factorisation_seconds
from deto_lammps.runtime.comm import any_rank, world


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
            state = _resume_state(out, problem, case) if resume else None
            if state:
                start -= state["elapsed"]
            engines = _engines_for(problem, engine)
            # The engines first: under MPI they start MPI in every rank, so that a refusal on rank 0 (a folder
            # in use, or not empty) can be agreed by all ranks instead of leaving them waiting in LAMMPS.
            if own_engines:
                for model in problem.models:
                    engines.append(make_engine(case, model, stops=stops, comm=comm, warned=warned))
            # The run's goals before its folder: a selector that picks nothing is refused with nothing written
            run = Run(case, problem, engines, None, stops or NoStops(), start, comm, warned)
            with phase("the run folder"):  # model.data: ~20 s at 1e6 particles
                run.output = output = _open_output(out, case, problem, engines, overwrite, state, comm)
        run.iterate(state, progress, callback)
        return run.finish()
    finally:
        for adjoint in (run.optimisation.adjoints or []) if run else []:
            adjoint.close()
        if own_engines:
            for e in engines:
                e.close()
        if output:
            output.close()


class Run:
    """A run between its design iterations: what they leave behind, and when it stops."""

    def __init__(self, case: Case, problem: Problem, engines: list[Engine], output: RunOutput | None, stops,
                 start: float, comm=None, warned: set[str] | None = None):
        self.case, self.problem, self.engines, self.output, self.stops = case, problem, engines, output, stops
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
        self.positions = [problem.lattice.positions] * len(problem.names)
        """Per load case, the equilibrium the next iteration starts from."""
        self.converged, self.error, self.interrupted, self.cycle_since = False, None, None, None
        self.elongations = ElongationTracker(problem.model.law, problem.lattice.bonds)
        """The largest a|r - r0| of the run's equilibria (``optim.law_note``)."""
        self.target = ACCURACY_TARGET[case.solver.accuracy]
        """The estimated relative error of the objective (and c) a design iteration's equilibria are refined to."""
        self.fresh_estimates = accuracy.affordable(problem, accuracy.FRESH_SECONDS)
        self.newton_rounds = accuracy.affordable(problem, accuracy.REFINE_SECONDS)
        self.settled: tuple | None = None
        """The last design iteration's ``accuracy.settle``: (evaluation, errors, Settled)."""

    def iterate(self, state: dict | None, progress=None, callback=None) -> None:
        """Design iterations until convergence, the iteration cap, a failure or a stop request."""
        opt, out = self.case.optimizer, self.case.output
        first = 1
        if state:
            self.chi, self.history, first = state["next_chi"], state["history"], state["iteration"] + 1
            self.positions = list(state["positions"])
            self.elongations.restore(state.get("law_elongation"))
            self.optimisation.updater.restore(state.get("optimizer_state") or {})
            if state["iteration"] > 0:  # a checkpoint of iteration 0 holds the lattice: start cold
                for e, positions, solver in zip(self.engines, self.positions, state.get("solver_states") or
                                                 [None] * len(self.engines)):
                    e.set_positions(positions)
                    e.restore_solver_state(solver)
            final = state.get("final")
            if final is not None and (final["step"]["converged"] or state["iteration"] >= opt.max_iterations):
                self._restore_final(final)  # nothing left to iterate: the run only finishes
                return
        iteration = first - 1
        for iteration in range(first, opt.max_iterations + 1):
            t0 = time.perf_counter()
            try:
                with phase(f"design iteration {iteration}", took=False):  # its own line says its time
                    step = design_iteration(self.problem, self.engines, self.optimisation, self.chi, self._settle)
            except EquilibriumError as err:
                self.error = f"design iteration {iteration}: {err}"
                self._checkpoint(iteration - 1)  # a resume tries this iteration again
                return
            except DesignError as err:
                self._relay_warnings(iteration)
                self.error = f"design iteration {iteration}: {err}"
                self._checkpoint(iteration - 1)
                return
            except RunInterrupted as stop:  # stopped at once: this iteration is dropped, the last one kept
                self.interrupted = stop
                self._checkpoint(iteration - 1)
                return
            self._relay_warnings(iteration)
            self.last = step
            self._record(iteration, step, t0, progress, callback)
            # a posed problem converges only where its constraints hold (MMA may end outside them)
            met = step.change <= opt.tol and all(
                v <= limit * (1 + HOLDS_TOLERANCE) for v, limit in zip(step.constraints, self.optimisation.goals.limits))
            self.converged = not self.optimisation.updater.advance_beta(met) and met  # projection: only at beta_max
            self.chi, self.positions = step.chi_next, [eq.positions for eq in step.evaluation.equilibria]
            if self.converged:
                break
            stop_now = any_rank(self.comm, self.stops.requested())  # the same answer on every MPI rank
            if stop_now:
                self.interrupted = RunInterrupted(self.stops.signum or signal.SIGINT, immediate=False)
                break
            if iteration < opt.max_iterations and out.checkpoint_every and iteration % out.checkpoint_every == 0:
                self._checkpoint(iteration)
        if iteration >= first:  # converged, at the cap or stopped after an iteration: the last one is kept
            self._checkpoint(iteration, final=self.converged or iteration >= opt.max_iterations)

    def _restore_final(self, final: dict) -> None:
        """The last design iteration of a checkpoint whose design iterations are over, as the
        run had it when it ended (``save_checkpoint``'s ``final``)."""
        step = final["step"]
        eqs = tuple(Equilibrium(p, e, int(i), float(r), bool(s)) for p, e, i, r, s in zip(
            self.positions, final["elongation"], final["iterations"], final["residual"], final["small_displacement"]))
        evaluation = Evaluation(final["chi"], eqs, (), tuple(step["c_cases"]), step["c"], 0.0)
        self.last = DesignStep(evaluation, np.zeros(0), self.chi, float("nan"), step["objective"],
                               tuple(step["constraints"]))
        self.converged, self.cycle_since = bool(step["converged"]), step.get("cycle_since")

    def _final_state(self) -> dict:
        """What a resume needs of the last design iteration to finish the run (``_restore_final``)."""
        ev = self.last.evaluation
        eqs = ev.equilibria
        return {"chi": ev.chi, "elongation": np.stack([eq.elongation for eq in eqs]),
                "residual": np.array([eq.residual for eq in eqs], dtype=float),
                "iterations": np.array([eq.iterations for eq in eqs], dtype=np.int64),
                "small_displacement": np.array([eq.small_displacement for eq in eqs], dtype=bool),
                "step": {"c": float(ev.c), "c_cases": [float(c) for c in ev.c_cases],
                         "objective": float(self.last.objective), "converged": self.converged,
                         "constraints": [float(v) for v in self.last.constraints], "cycle_since": self.cycle_since}}

    def _record(self, iteration: int, step: DesignStep, t0: float, progress, callback) -> None:
        """The history row of one design iteration, the cycle watch, its dump, progress and callback."""
        problem, ev = self.problem, step.evaluation
        weights, x0 = problem.weights, problem.lattice.positions
        eqs = ev.equilibria
        mult = problem.multiplicity
        row = {
            "iteration": iteration,
            "c": ev.c,
            "strain_energy": problem.factor * float(sum(w * energy.sum() for w, energy in zip(weights, ev.energies))),
            "external_work": problem.factor * float(sum(w * external_work(m.force, eq.positions - x0)
                                                        for w, m, eq in zip(weights, problem.models, eqs))),
            "volume_fraction": float(ev.chi.mean()) if problem.symmetry is None else float(np.dot(mult, ev.chi) / mult.sum()),
            "max_change": step.change,
            "minimizer_iterations": int(sum(eq.iterations for eq in eqs)),
            "residual": max(eq.residual for eq in eqs),
            "minimizer_seconds": ev.seconds,
            "seconds": time.perf_counter() - t0,
        }
        if self.posed:
            row["objective"] = step.objective
            row.update({f"constraint_{i}": v for i, v in enumerate(step.constraints)})
            if self.case.optimizer.projection:
                row["beta"] = self.optimisation.updater.beta
                row["grey_fraction"] = grey_fraction(ev.chi, problem.chi_min)
        if self.several:
            row.update({f"c_{n}": c_l for n, c_l in zip(problem.names, ev.c_cases)})
        row.update(reaction_columns(problem.reported, *self._whole(ev.chi, eqs), len(self.case.supports)))
        row.update(self._error_columns(step))
        self.history.append(row)
        self.elongations.add(ev.chi, eqs)
        self._watch_cycle(iteration)
        if self.output:
            try:
                self.output.history_row(row)
            except OSError as err:  # a write to an open file names none
                raise OSError(err.errno, err.strerror, err.filename or str(self.output.dir / "history.csv")) from err
            every = self.case.output.dump_every
            if every and (iteration == 1 or iteration % every == 0):
                self._dump(f"dumps/iter_{iteration:06d}.dump", iteration, ev.chi, eqs)
        if progress and self.rank0:
            progress(row)
        if callback:
            callback(row, ev.chi, eqs[0])

    def _settle(self, evaluation: Evaluation) -> Evaluation:
        """A design iteration's equilibria refined until the estimated relative error of its
        objective (and c) is at most the preset's target (``accuracy.settle``); the estimate is
        kept for the history row."""
        self.settled = accuracy.settle(self.problem, self.optimisation.goals, self.engines, evaluation,
                                       len(self.case.supports), self.target, self.fresh_estimates,
                                       self.newton_rounds)
        return self.settled[0]

    def _error_columns(self, step: DesignStep) -> dict:
        """The history row's ``refined`` (the refinement steps ``accuracy.settle`` took) and its
        estimated relative errors (``optim.accuracy``): those ``_settle`` computed, solved on the
        factorisation the engines hold (two triangular solves), else on a fresh one where that is
        cheap (``accuracy.FRESH_SECONDS``); NaN where there is neither."""
        if self.settled is not None and self.settled[0] is step.evaluation:
            errors, refined = self.settled[1], self.settled[2].steps
        else:  # an iteration that did not settle (none at present): estimated here
            errors, refined = None, 0
            for fresh in (False, True) if self.fresh_estimates else (False,):
                errors = errors or accuracy.estimate(self.problem, self.optimisation.goals, self.engines,
                                                     step.evaluation, step.objective, step.constraints,
                                                     len(self.case.supports), fresh=fresh)
        names = error_column_names(self.case, self.problem.names)
        if errors is None:
            return {"refined": refined} | dict.fromkeys(names, float("nan"))
        rel = errors.relative()
        values = [rel["c"]] + (rel["c_cases"] if self.several else [])
        if self.posed:
            values += [rel["objective"]] + rel["constraints"]
        values += [v for per_case in rel["reactions"] for v in per_case]
        return {"refined": refined} | dict(zip(names, values))

    def _loop_accuracy(self) -> dict:
        """summary.json's ``error_estimates["loop"]``: the preset's ``target`` on the design
        iterations' estimated relative error of the objective (and c), how many iterations were
        ``refined`` to meet it, and those that still exceed it (``above_target``: what the engine
        could reach), from the history's ``refined`` and ``error_*`` columns."""
        def reached(row) -> float:
            values = [row.get("error_c", float("nan"))] + ([row.get("error_objective", float("nan"))] if self.posed else [])
            return max((v for v in values if np.isfinite(v)), default=float("nan"))

        rows = self.history
        return {"target": self.target, "refined": sum(1 for r in rows if r.get("refined", 0)),
                "refinement_steps": int(sum(r.get("refined", 0) for r in rows)),
                "above_target": sum(1 for r in rows if reached(r) > self.target),
                "unestimated": sum(1 for r in rows if not np.isfinite(reached(r)))}

    def _accurate(self, evaluation: Evaluation) -> tuple[Evaluation, float, list, dict | None]:
        """An evaluation's figures refined until the objective's estimated relative error is at
        most ``accuracy.ACCURATE`` (or what the engines reach): (evaluation, objective,
        constraints, its ``error_estimates`` entries: the relative estimates, and ``refined``
        with the rounds taken and the estimate reached). A model too large to factorise once
        (``accuracy.ONE_OFF_SECONDS``) is not refined: its figures carry the estimate on the
        factorisation its engines hold, or None where they hold none."""
        problem, goals = self.problem, self.optimisation.goals
        fresh = accuracy.affordable(problem, accuracy.ONE_OFF_SECONDS)
        seen: dict[int, tuple] = {}

        def figures(eqs) -> float:
            ev = evaluation_from(problem, evaluation.chi, eqs, evaluation.seconds)
            objective = goals.objective.value(problem, ev)
            constraints = [c.value(problem, ev) for c in goals.constraints]
            errors = accuracy.estimate(problem, goals, self.engines, ev, objective, constraints,
                                       len(self.case.supports), fresh=fresh)
            seen[id(eqs)] = (ev, objective, constraints, errors, eqs)
            return accuracy.objective_error(errors)

        first = tuple(evaluation.equilibria)
        if fresh:
            with phase("refining the figures"):
                done = accuracy.refine(problem, self.engines, evaluation.chi, first, figures)
        else:  # too large to factorise even once: the figures carry their estimate (held factors) only
            done = accuracy.Refinement(reached=figures(first), equilibria=first)
        ev, objective, constraints, errors, _ = seen[id(done.equilibria)]
        if errors is None:
            return ev, objective, constraints, None
        rel = errors.relative()
        rel["reactions"] = seen[id(first)][3].relative()["reactions"]  # those summary.json reports: the loop's
        rel["refined"] = {"rounds": done.rounds, "reached": done.reached, "target": accuracy.ACCURATE}
        return ev, objective, constraints, rel

    def _watch_cycle(self, iteration: int) -> None:
        h, move = self.history, self.case.optimizer.move
        if self.case.optimizer.method != "oc":
            return
        if self.posed:  # a mechanism's cycle shows in its objective, not in c
            h = [{"c": r["objective"], "max_change": r["max_change"]} for r in h]
        if self.cycle_since is None and period_two_cycle([r["c"] for r in h[-CYCLE_WINDOW - 1:]],
                                                         [r["max_change"] for r in h[-CYCLE_WINDOW:]], move):
            self.cycle_since = iteration
            if self.rank0:
                low, high = sorted(r["c"] for r in h[-2:])
                what = "c" if not self.posed else "the objective"
                unit = "J" if not self.posed else UNITS[self.case.objective.kind]
                cure = ("a smaller optimizer.damping (0.3) converges such cases" if self.case.optimizer.damping > 0.3
                        else "optimizer.method = 'mma' converges such cases (mechanisms: cases/inverter.toml)")
                print(f"deto: design iteration {iteration}: the design alternates between two states at the OC "
                      f"move limit ({what} between {low:.6g} and {high:.6g} {unit}): it will not meet optimizer.tol; "
                      f"{cure}", file=sys.stderr, flush=True)

    def _relay_warnings(self, iteration: int) -> None:
        if not self.rank0:
            return
        for name, e in zip(self.problem.names, self.engines):
            for line in e.new_warnings():
                where = f", load case {name!r}" if self.several else ""
                who = "LAMMPS" if e.name == "lammps" else f"{e.name} engine"
                print(f"deto: {who}, design iteration {iteration}{where}: {line}", file=sys.stderr, flush=True)

    def _checkpoint(self, iteration: int, final: bool = False) -> None:
        """checkpoint.npz after design iteration ``iteration``; ``final``: the design iterations
        are over, and it keeps the last one's design and equilibria for the finish."""
        if self.output:
            with phase("writing checkpoint.npz"):
                self._write_checkpoint(iteration, final)

    def _write_checkpoint(self, iteration: int, final: bool = False) -> None:
        if self.output:
            self.output.checkpoint(iteration, self.chi, np.stack(self.positions), self.history,
                                   time.perf_counter() - self.start, [e.solver_state() for e in self.engines],
                                   law_elongation=self.elongations.state(),
                                   optimizer_state=self.optimisation.updater.state(),
                                   final=self._final_state() if final else None)

    def _whole(self, chi: np.ndarray, eqs) -> tuple[np.ndarray, list]:
        """A design and its equilibria as the whole structure's (a half model's unfolded)."""
        symmetry = self.problem.symmetry
        if symmetry is None:
            return chi, list(eqs)
        return symmetry.unfold(chi), [unfold_equilibrium(symmetry, eq) for eq in eqs]

    def _dump(self, name: str, iteration: int, chi: np.ndarray, eqs, load_case: int | None = None) -> None:
        """One dump of the whole structure: on the deformed positions of ``load_case`` (default the
        first), with the displacements of every load case as ux_NAME, uy_NAME when there are several."""
        with phase(f"writing {name}"):
            self._write_dump(name, iteration, chi, eqs, load_case)

    def _write_dump(self, name: str, iteration: int, chi: np.ndarray, eqs, load_case: int | None) -> None:
        problem = self.problem.reported
        chi, eqs = self._whole(chi, eqs)
        l = load_case or 0
        model = problem.models[l]
        extra = {}
        if self.case.output.stress:
            volume = tributary_volume(problem.lattice, self.case.material.tz)
            extra = stress_columns(equilibrium_stress_volume(model, model.bond_stiffness(chi), eqs[l]), volume)
        if self.several and load_case is None:
            for n, eq in zip(problem.names, eqs):
                for c, u in zip(problem.lattice.axes, (eq.positions - problem.lattice.positions).T):
                    extra[f"u{c}_{n}"] = u
        self.output.dump(name, iteration, chi, eqs[l].positions, extra)

    def _dumps_of_each(self, stem: str, iteration: int, chi: np.ndarray, eqs) -> None:
        self._dump(f"{stem}.dump", iteration, chi, eqs)
        if self.several:
            for l, n in enumerate(self.problem.names):
                self._dump(f"{stem}.{n}.dump", iteration, chi, eqs, load_case=l)

    def finish(self) -> Result:
        """The Result of the last design evaluated; unless stopped, its final dumps, the 0-1
        design and its equilibrium, summary.json and the pictures."""
        problem, lattice, history = self.problem, self.problem.lattice, self.history
        if self.last is not None:
            ev = self.last.evaluation
            chi, eqs, c, c_cases = ev.chi, list(ev.equilibria), ev.c, list(ev.c_cases)
            objective, constraints = self.last.objective, self.last.constraints
        else:  # failed on the first design evaluated here
            chi, c_cases = self.optimisation.design.chi(self.chi, self.optimisation.updater.beta), None
            objective, constraints = (history[-1].get("objective") if history else None), None
            eqs = [Equilibrium(p.copy(), np.zeros(lattice.n_bonds), 0, float("nan")) for p in self.positions]
            c = history[-1]["c"] if history else float("nan")
        extra: dict = {}
        estimates = None
        final = self.last.evaluation if self.last is not None else None  # what the summary's constraints report
        if not self.interrupted and self.last is not None and self.error is None:
            ev, objective, constraints, estimates = self._accurate(self.last.evaluation)
            eqs, c, c_cases = list(ev.equilibria), ev.c, list(ev.c_cases)
            final = ev
        if not self.interrupted:  # a stopped run's folder stays resumable: no final dump, 0-1 design or pictures
            solid_bond = (chi[lattice.bonds] >= SOLID_THRESHOLD).all(axis=1)
            if self.last is not None and solid_bond.any():
                extra["max_bond_strain"] = float(max(np.abs(bond_strain(eq.elongation[solid_bond], lattice.diameter)).max()
                                                     for eq in eqs))
            if self.output:
                self._dumps_of_each("final", len(history), chi, eqs)
            if self.case.output.zero_one and history:
                extra.update(self._zero_one(chi))
        extra["error_estimates"] = error_estimates(estimates, extra.pop("estimates_01", None), self._loop_accuracy())
        if "chi_01" in extra and problem.symmetry is not None:
            extra["chi_01"] = problem.symmetry.unfold(extra["chi_01"])
        chi, eqs = self._whole(chi, eqs)
        objective_01 = extra.pop("objective_01", None)
        summary_objective, summary_constraints = self.optimisation.goals.summary(
            self.case, objective, constraints, objective_01, problem, final)
        extra["zero_one_kept"] = zero_one_kept(self.case, objective, objective_01)
        result = Result(case=self.case, model=problem.reported.model, chi=chi, positions=eqs[0].positions, c=c,
                        converged=self.converged, iterations=len(history), wall_seconds=time.perf_counter() - self.start,
                        history=history, error=self.error, interrupted=self.interrupted, cycle_since=self.cycle_since,
                        problem=problem.reported, c_cases=c_cases, objective=summary_objective,
                        constraints=summary_constraints, law_note=self.elongations.note(
                            self.case.solver.engine, getattr(self.engines[0], "coefficients", "memory") in ("memory", "weights"),
                            failed=self.error is not None), engine_seconds=self._engine_seconds(), **extra)
        if self.output:
            self.output.summary(result.summary())
            if not self.interrupted and self.case.output.pictures and history:
                self._pictures()
        return result

    def _pictures(self) -> None:
        from deto_lammps.io.pictures import plot_run

        try:
            with phase("drawing the pictures"):
                plot_run(self.output.dir, self.problem.lattice.diameter, self.case.name)
        except OSError as err:
            raise PicturesUnwritten(err.errno, err.strerror or str(err), err.filename) from err

    def _engine_seconds(self) -> dict | None:
        timed = [e.timings for e in self.engines if hasattr(e, "timings")]
        if not timed:
            return None
        return {phase: round(sum(t.get(phase, 0.0) for t in timed), 3)
                for phase in ("minimize", "predict", "bond_coeff", "gather", "other")}

    def _zero_one(self, chi: np.ndarray) -> dict:
        """The 0-1 design (``Problem.zero_one``), its c per load case and its dumps."""
        problem = self.problem
        if self.case.objective.kind == "volume":  # as many solid particles as the design holds
            m = problem.multiplicity
            problem = dataclasses.replace(problem, volume_fraction=float(np.dot(m, chi) / m.sum()))
        chi_01 = zero_one_of(problem, chi)
        out = {"chi_01": chi_01}
        try:
            # its reports name it: "deto: 0-1 evaluation: equilibrium in progress: ... about 7631 s left"
            with phase("0-1 evaluation", announce=self._zero_one_announcement()):
                if self.rank0 and (why := self._far_zero_one(chi, chi_01)):
                    reports.say(why)
                evaluation = evaluate_all(self.problem, self.engines, chi_01)
        except EquilibriumError as err:
            return out | {"error_01": str(err)}
        except RunInterrupted as stop:  # the checkpoint holds the last design iteration: a resume finishes
            stop.during = "the 0-1 evaluation"
            self.interrupted = stop
            return out
        try:
            evaluation, objective_01, _, estimates = self._accurate(evaluation)
        except RunInterrupted as stop:
            stop.during = "the 0-1 evaluation"
            self.interrupted = stop
            return out
        self.elongations.add(chi_01, evaluation.equilibria)
        if self.output:
            self._dumps_of_each("final_01", len(self.history), chi_01, evaluation.equilibria)
        return out | {"c_01_cases": list(evaluation.c_cases), "c_01": evaluation.c, "objective_01": objective_01,
                      "estimates_01": estimates}

    def _zero_one_announcement(self) -> str | None:
        """What the 0-1 evaluation says as it starts on a large model (None on a small one): one
        whose equilibria took PROGRESS_AFTER or longer in the run, or whose predictor
        factorisation is estimated to (``assembly.factorisation_seconds``)."""
        lattice = self.problem.lattice
        slowest = max((row["minimizer_seconds"] for row in self.history), default=0.0)
        factorisation = factorisation_seconds(lattice.dim * lattice.n_particles, lattice.dim)
        if max(slowest, factorisation) < reports.PROGRESS_AFTER:
            return None
        return (f"the equilibrium of the 0-1 design, {lattice.n_particles:,} particles (the run's equilibria took "
                f"up to {slowest:.0f} s)")

    def _far_zero_one(self, chi: np.ndarray, chi_01: np.ndarray) -> str | None:
        """Why the 0-1 design's equilibrium lies out of any solver's reach, or None: a loaded
        particle that it makes void hangs on bonds of chi_min^p k0 or less (1e-12 k0 between two
        void particles at the defaults), so the load moves it ~F / (chi_min^2p k0) (~1e10 mm for
        1 kN at the defaults: the Newton engine's c of such a design is ~1e9 J). The predictor
        refuses that Newton step (the potential rises there) and FIRE pulls the particle along at
        |f| = the load until its cap. It happens where the thresholded design is uniform (a run
        of one design iteration: particle order alone then picks the solid particles)."""
        void = chi_01 < SOLID_THRESHOLD
        loaded = np.zeros(len(chi_01), dtype=bool)
        for model in self.problem.models:
            loaded |= np.abs(model.force).sum(axis=1) > 0
        n_void = int((loaded & void).sum())
        if not n_void:
            return None
        design = chi[self.problem.design]
        uniform = len(design) > 0 and float(design.max()) == float(design.min())
        why = (" (the design is uniform, as after one design iteration: particle order alone picked its solid "
               "particles)") if uniform else ""
        n_loaded = int(loaded.sum())
        which = ("the loaded particle is void" if n_loaded == 1 else
                 f"{n_void} of the {n_loaded} loaded particles are void")
        return (f"{which} in the 0-1 design{why}: held by bonds of chi_min^p k0 or less, its equilibrium lies far "
                "out (FIRE may run to its cap, 3 x solver.max_iterations steps; an exact engine's c of it means "
                "little); output.zero_one = false skips it")


class PicturesUnwritten(OSError):
    """The pictures of a run could not be written (``filename`` is None where PIL or matplotlib
    do not name it); the results before them (summary.json, the final dumps) are whole, and
    ``deto plot DIR`` draws them again."""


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
    design iterations' (``loop``, ``Run._loop_accuracy``)."""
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


def _resume_state(out, problem: Problem, case: Case) -> dict:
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


def _engines_for(problem: Problem, engine) -> list[Engine]:
    if engine is None:
        return []
    engines = list(engine) if isinstance(engine, (list, tuple)) else [engine]
    if len(engines) != len(problem.models):
        raise ValueError(f"optimize: {len(engines)} engine(s) given for {len(problem.models)} load case(s); "
                         "pass one engine per load case (Problem.models), or none")
    return engines


def _open_output(out, case: Case, problem: Problem, engines: list[Engine], overwrite: bool,
                 state: dict | None, comm) -> RunOutput | None:
    """The run folder (rank 0 writes, the other ranks hold a disabled one), refused on every MPI
    rank when rank 0 refuses it (not empty, or in use); the engines' logs moved into it."""
    if out is None:
        return None
    names, rank0 = problem.names, comm.Get_rank() == 0
    output, refused = None, None
    try:
        output = RunOutput(out, case, problem.reported.model, overwrite=overwrite, enabled=rank0,
                           resume_history=state["history"] if state else None,
                           columns=([f"c_{n}" for n in names] if len(names) > 1 else [])
                           + reaction_column_names(names, len(case.supports), problem.lattice.axes)
                           + history_columns(case) + ["refined"] + error_column_names(case, names),
                           atom_types=problem.reported.atom_types)
    except Exception as err:  # noqa: BLE001 - any failure here must reach the other ranks, not leave them waiting
        refused = err
    if any_rank(comm, refused is not None):
        if output:
            output.close()
        raise refused or RunLocked(f"{out}: refused by MPI rank 0 (its message says why)")
    if rank0:
        for n, e in zip(names, engines):
            if "log" in e.capabilities:
                e.set_log(output.dir / ("lammps.log" if e is engines[0] else f"lammps.{n}.log"))
    return output
