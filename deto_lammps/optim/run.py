"""The DETO loop (paper Fig. 3): equilibrium, objective, sensitivity, filter, OC update."""

from __future__ import annotations

import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from deto_lammps import __version__
from deto_lammps.io.locks import RunLocked
from deto_lammps.io.rundir import CHECKPOINT, OutputExistsError, RunOutput, load_checkpoint
from deto_lammps.mechanics.lattice import signed_measures
from deto_lammps.mechanics.reactions import support_reactions
from deto_lammps.mechanics.stress import bond_strain, stress_columns, tributary_volume
from deto_lammps.optim.filters import SensitivityFilter
from deto_lammps.optim.objective import complementary_energy, external_work, sensitivity
from deto_lammps.optim.oc import CYCLE_WINDOW, period_two_cycle
from deto_lammps.runtime.interrupts import NoStops, RunInterrupted
from deto_lammps.setup.case import Case
from deto_lammps.setup.model import Model
from deto_lammps.setup.problem import Problem, build_problem
from deto_lammps.solvers import Engine, Equilibrium, EquilibriumError, make_engine
from deto_lammps.solvers.lammps.runtime import world_rank


@dataclass
class Result:
    case: Case
    model: Model
    chi: np.ndarray
    """Final design: chi per particle (the last design evaluated)."""
    positions: np.ndarray
    """Its equilibrium positions, mm."""
    c: float
    """Its complementary energy, J."""
    converged: bool
    iterations: int
    wall_seconds: float
    history: list[dict] = field(default_factory=list)
    error: str | None = None
    chi_01: np.ndarray | None = None
    """The 0-1 design (output.zero_one), and its c in J."""
    c_01: float | None = None
    error_01: str | None = None
    """Why the 0-1 design could not be solved (e.g. its solid part is not connected to the supports)."""
    max_bond_strain: float | None = None
    """Largest abs((r - r0) / r0) over bonds between solid particles (chi >= 0.5)."""
    interrupted: RunInterrupted | None = None
    """The signal that stopped the run (its folder then resumes from checkpoint.npz)."""
    cycle_since: int | None = None
    """First design iteration at which the design was seen alternating between two states."""
    problem: Problem | None = None
    """The load cases and passive regions the run solved."""
    c_cases: list[float] | None = None
    """c_l of each load case (``problem.names``) for the final design, J; c = sum_l w_l c_l."""
    c_01_cases: list[float] | None = None

    @property
    def status(self) -> str:
        if self.converged:
            return "converged"
        if self.interrupted:
            return "interrupted"
        return "failed" if self.error else "max_iterations"

    def _reaction_summary(self, last: dict) -> list[dict]:
        """The reaction of each [[supports]] entry (and load case) on the final design, kN."""
        out = []
        for key in last:
            if key.startswith("reaction_") and key.split("_")[2] == "x":
                s, _, *name = key.split("_")[1:]
                suffix = f"_{'_'.join(name)}" if name else ""
                entry = {"support": int(s), "load_case": "_".join(name) or (self.problem.names[0] if self.problem else "load")}
                for c in self.model.lattice.axes:
                    entry[f"f{c}"] = last[f"reaction_{s}_{c}{suffix}"]
                out.append(entry)
        return out

    def _load_case_summary(self) -> list[dict]:
        if self.problem is None:
            return []
        cases = []
        for l, (name, weight) in enumerate(zip(self.problem.names, self.problem.weights)):
            c = None if self.c_cases is None else self.c_cases[l]
            c_01 = None if self.c_01_cases is None else self.c_01_cases[l]
            cases.append({"name": name, "weight": float(weight),
                          "c": c if c is not None and np.isfinite(c) else None,
                          "c_01": c_01 if c_01 is not None and np.isfinite(c_01) else None})
        return cases

    def summary(self) -> dict:
        """Everything summary.json holds; non-finite numbers become null (valid JSON, no NaN)."""
        last = self.history[-1] if self.history else {}
        summary = {
            "case": self.case.name,
            "status": self.status,
            "interrupted_by": self.interrupted and signal.Signals(self.interrupted.signum).name,
            "converged": self.converged,
            "error": self.error,
            "n_particles": self.model.lattice.n_particles,
            "n_bonds": self.model.lattice.n_bonds,
            "iterations": self.iterations,
            "c": self.c,
            "c_01": self.c_01,
            "error_01": self.error_01,
            "strain_energy": last.get("strain_energy"),
            "external_work": last.get("external_work"),
            "volume_fraction": float(self.chi.mean()),
            "volume_fraction_01": None if self.chi_01 is None else float(np.mean(self.chi_01 == 1.0)),
            "volume_fraction_design": (None if self.problem is None
                                       else float(self.chi[self.problem.design].mean())),
            "n_passive_solid": 0 if self.problem is None else int(self.problem.passive_solid.sum()),
            "n_passive_void": 0 if self.problem is None else int(self.problem.passive_void.sum()),
            "load_cases": self._load_case_summary(),
            "reactions": self._reaction_summary(last),
            "max_change": last.get("max_change"),
            "cycle_since_iteration": self.cycle_since,
            "max_bond_strain": self.max_bond_strain,
            "minimizer_iterations": int(sum(r["minimizer_iterations"] for r in self.history)),
            "wall_seconds": self.wall_seconds,
            "engine": self.case.solver.engine,
            "deto_lammps_version": __version__,
            "resolved_case": self.case.to_dict(),
        }
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in summary.items()}


def print_progress(row: dict) -> None:
    print(
        f"it {row['iteration']:5d}  c = {row['c']:.6e} J  V = {row['volume_fraction']:.4f}  "
        f"max|dchi| = {row['max_change']:.4f}  min_it = {row['minimizer_iterations']:6d}  "
        f"{row['seconds']:.2f} s",
        flush=True,
    )


def inverted_solid_triangles(lattice, chi: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Indices of the lattice's simplices (triangles in 2D, tetrahedra in 3D) with every particle
    solid (chi >= 0.5) that have turned inside out."""
    tri = lattice.simplices
    solid = np.flatnonzero((chi >= 0.5)[tri].all(axis=1))
    return solid[signed_measures(positions, tri[solid]) <= 0]


def design_problem(lattice, chi: np.ndarray, eq: Equilibrium, c: float, dc: np.ndarray,
                   displacement_controlled: bool = False) -> str | None:
    """Why an evaluated design cannot drive the next OC step, or None when it can. Under
    displacement control c = F.u - U_tot may be negative (-U_tot without dead loads)."""
    if not (np.isfinite(c) and np.all(np.isfinite(dc))):
        return "non-finite objective or sensitivity"
    inverted = inverted_solid_triangles(lattice, chi, eq.positions)
    if len(inverted):
        ids = ", ".join(str(int(i) + 1) for i in lattice.simplices[inverted[0]])
        shape = "triangle" if lattice.dim == 2 else "tetrahedr"
        return (f"the load turns {len(inverted)} solid {shape}{'(s)' if lattice.dim == 2 else 'a'} inside out (e.g. "
                f"particles {ids}, atom IDs): bonds would pass through each other, which a network of central "
                "springs cannot represent; reduce the load")
    if c < 0 and not displacement_controlled:
        # Along a stable loading path c = integral of F.u >= 0: a negative c is a folded,
        # metastable state (collapse or snap-through), where Eq. 13 no longer drives the design.
        return (f"c = {c:.4g} J < 0, the equilibrium found lies above the unloaded state (the design collapsed "
                "or snapped through under this load); reduce the load, or raise optimizer.f or optimizer.chi_min")
    return None


def evaluate(model: Model, engine: Engine, chi: np.ndarray) -> tuple[Equilibrium, np.ndarray, float]:
    """Equilibrium of design ``chi``, its bond energies (J) and c (J)."""
    k = model.bond_stiffness(chi)
    eq = engine.solve(k)
    energy = model.bond_energy(k, eq.elongation)
    return eq, energy, complementary_energy(model.force, eq.positions - model.lattice.positions, energy)


class LoadCaseError(EquilibriumError):
    """An equilibrium of one load case that could not be found; the message names the load case."""


def evaluate_all(problem: Problem, engines: list[Engine], chi: np.ndarray) -> list[tuple[Equilibrium, np.ndarray, float]]:
    """``evaluate`` for every load case, each on its own engine (warm-started from its own last
    equilibrium)."""
    out = []
    for name, model, engine in zip(problem.names, problem.models, engines):
        try:
            out.append(evaluate(model, engine, chi))
        except EquilibriumError as err:
            if len(engines) == 1:
                raise
            raise LoadCaseError(f"load case {name!r}: {err}") from None
    return out


def reaction_column_names(names, n_supports: int, axes: str = "xy") -> list[str]:
    """History columns of the support reactions: reaction_S_x, reaction_S_y (, reaction_S_z) per
    [[supports]] entry S (0-based), suffixed _NAME per load case when there are several."""
    suffixes = [""] if len(names) == 1 else [f"_{n}" for n in names]
    return [f"reaction_{s}_{c}{suffix}" for suffix in suffixes for s in range(n_supports) for c in axes]


def reaction_columns(problem: Problem, chi: np.ndarray, eqs: list[Equilibrium], n_supports: int) -> dict:
    out = {}
    names = problem.names
    for l, (m, eq) in enumerate(zip(problem.models, eqs)):
        r = support_reactions(m, m.bond_stiffness(chi), eq, n_supports)
        suffix = "" if len(names) == 1 else f"_{names[l]}"
        for s in range(n_supports):
            for a, c in enumerate(m.lattice.axes):
                out[f"reaction_{s}_{c}{suffix}"] = float(r[s, a])
    return out


def _engines_for(problem: Problem, engine) -> list[Engine]:
    if engine is None:
        return []
    engines = list(engine) if isinstance(engine, (list, tuple)) else [engine]
    if len(engines) != len(problem.models):
        raise ValueError(f"optimize: {len(engines)} engine(s) given for {len(problem.models)} load case(s); "
                         "pass one engine per load case (Problem.models), or none")
    return engines


def optimize(
    case: Case,
    out: str | Path | None = None,
    overwrite: bool = False,
    progress: Callable[[dict], None] | None = None,
    engine: Engine | list[Engine] | None = None,
    callback: Callable[[dict, np.ndarray, Equilibrium], None] | None = None,
    resume: bool = False,
    stops=None,
) -> Result:
    """Run DETO on a case. Writes to ``out`` when given (rank 0 only); returns the Result.

    ``resume=True`` continues the run in ``out`` from its last checkpoint (``checkpoint.npz``,
    written every ``output.checkpoint_every`` iterations): same design sequence as a run that
    was never interrupted.

    ``engine``: the engine to use, or one per load case (default: ``make_engine`` for each).

    ``callback(row, chi, eq)`` is called after every design iteration with the history row,
    the design just evaluated and its equilibrium (the first load case's) for benchmarks and
    scripted studies.

    ``stops`` (``interrupts.StopRequests``): signals that stop the run, at the end of the
    iteration or at once; the run then checkpoints its last finished iteration and returns a
    Result with ``interrupted`` set (see interrupts.py).
    """
    stops = stops or NoStops()
    start = time.perf_counter()
    problem = build_problem(case)
    model = problem.model
    names, weights = problem.names, problem.weights
    several = len(names) > 1
    opt = case.optimizer
    rank0 = world_rank() == 0
    state = None
    if resume:
        if out is None or not (Path(out) / CHECKPOINT).exists():
            raise FileNotFoundError(f"nothing to resume: {out}/{CHECKPOINT} does not exist")
        state = load_checkpoint(Path(out))
        if len(state["positions"]) != len(names):
            raise ValueError(f"{out}/{CHECKPOINT} holds {len(state['positions'])} load case(s), the case has "
                             f"{len(names)}: it belongs to another case")
        start -= state["elapsed"]
    output = None
    lattice = model.lattice
    x0 = lattice.positions
    volume = tributary_volume(lattice, case.material.tz)
    engines = _engines_for(problem, engine)
    own_engine = not engines
    n_supports = len(case.supports)

    def dump(name: str, iteration: int, chi: np.ndarray, eqs: list[Equilibrium], load_case: int | None = None) -> None:
        """One dump: on the deformed positions of ``load_case`` (default the first), with the
        displacements of every load case as ux_NAME, uy_NAME when there are several."""
        l = load_case or 0
        extra = {}
        if case.output.stress:
            extra = stress_columns(engines[l].stress_volume(model.bond_stiffness(chi), eqs[l]), volume)
        if several and load_case is None:
            for n, eq_l in zip(names, eqs):
                for c, u in zip(lattice.axes, (eq_l.positions - x0).T):
                    extra[f"u{c}_{n}"] = u
        output.dump(name, iteration, chi, eqs[l].positions, extra)

    def dumps_of_each(stem: str, iteration: int, chi: np.ndarray, eqs: list[Equilibrium]) -> None:
        dump(f"{stem}.dump", iteration, chi, eqs)
        if several:
            for l, n in enumerate(names):
                dump(f"{stem}.{n}.dump", iteration, chi, eqs, load_case=l)

    try:
        # The engines first: under MPI they start MPI in every rank, so that a refusal on rank 0 (a folder
        # in use, or not empty) can be agreed by all ranks instead of leaving them waiting in LAMMPS.
        if own_engine:
            for m in problem.models:
                engines.append(make_engine(case, m, stops=stops))
        lead = engines[0]  # collective questions (stops, refusals) go through the first engine
        refused = None
        if out is not None:
            try:
                output = RunOutput(out, case, model, overwrite=overwrite, enabled=rank0,
                                   resume_history=state["history"] if state else None,
                                   columns=([f"c_{n}" for n in names] if several else [])
                                   + reaction_column_names(names, n_supports, lattice.axes),
                                   atom_types=problem.atom_types)
            except (OutputExistsError, RunLocked) as err:
                refused = err
        if lead.any_rank(refused is not None):
            raise refused or RunLocked(f"{out}: refused by MPI rank 0 (its message says why)")
        if output and rank0:
            for n, e in zip(names, engines):
                if hasattr(e, "set_log"):
                    e.set_log(output.dir / ("lammps.log" if e is lead else f"lammps.{n}.log"))
        filter_ = SensitivityFilter(lattice, case.filter_radius)
        chi = problem.initial_chi()
        history: list[dict] = []
        first = 1
        last_positions = [x0] * len(names)
        if state:
            chi, history, first = state["next_chi"], state["history"], state["iteration"] + 1
            last_positions = list(state["positions"])
            if state["iteration"] > 0:  # a checkpoint of iteration 0 holds the lattice: start cold
                for e, positions in zip(engines, last_positions):
                    e.set_positions(positions)
        converged, error, interrupted, cycle_since = False, None, None, None
        eqs, c, c_cases = None, float("nan"), None
        dump_every = case.output.dump_every
        checkpoint_every = case.output.checkpoint_every
        for iteration in range(first, opt.max_iterations + 1):
            t0 = time.perf_counter()
            try:
                evaluated_cases = evaluate_all(problem, engines, chi)
            except EquilibriumError as err:
                error = f"design iteration {iteration}: {err}"
                break
            except RunInterrupted as stop:
                # stopped at once: this iteration is dropped, the state after the last one is kept
                interrupted = stop
                if output:
                    output.checkpoint(iteration - 1, chi, np.stack(last_positions), history, time.perf_counter() - start)
                break
            t1 = time.perf_counter()
            if rank0:
                for n, e in zip(names, engines):
                    for line in (e.new_warnings() if hasattr(e, "new_warnings") else []):
                        where = f", load case {n!r}" if several else ""
                        print(f"deto: LAMMPS, design iteration {iteration}{where}: {line}", file=sys.stderr, flush=True)
            eqs_new = [eq for eq, _, _ in evaluated_cases]
            c_new_cases = [c_l for _, _, c_l in evaluated_cases]
            c_new = float(np.dot(weights, c_new_cases))
            # Eq. 13 per load case, summed with the weights: the filter of Eq. 20 is linear in dc
            dc = filter_(chi, sum(w * sensitivity(chi, lattice.bonds, energy, model.p)
                                  for w, (_, energy, _) in zip(weights, evaluated_cases)))
            problem_found = None
            for n, m, eq_l, c_l in zip(names, problem.models, eqs_new, c_new_cases):
                why = design_problem(lattice, chi, eq_l, c_l, dc, m.displacement_controlled)
                if why:
                    problem_found = f"load case {n!r}: {why}" if several else why
                    break
            if problem_found:
                error = f"design iteration {iteration}: {problem_found}"
                break
            eqs, c, c_cases, evaluated = eqs_new, c_new, c_new_cases, chi
            chi_new = problem.update(chi, dc, opt.move, opt.damping)
            change = float(np.abs(chi_new - chi).max())
            row = {
                "iteration": iteration,
                "c": c,
                "strain_energy": float(sum(w * energy.sum() for w, (_, energy, _) in zip(weights, evaluated_cases))),
                "external_work": float(sum(w * external_work(m.force, eq_l.positions - x0)
                                           for w, m, eq_l in zip(weights, problem.models, eqs))),
                "volume_fraction": float(chi.mean()),
                "max_change": change,
                "minimizer_iterations": int(sum(eq_l.iterations for eq_l in eqs)),
                "residual": max(eq_l.residual for eq_l in eqs),
                "minimizer_seconds": t1 - t0,
                "seconds": time.perf_counter() - t0,
            }
            if several:
                row.update({f"c_{n}": c_l for n, c_l in zip(names, c_cases)})
            row.update(reaction_columns(problem, chi, eqs, n_supports))
            history.append(row)
            if cycle_since is None and period_two_cycle([r["c"] for r in history[-CYCLE_WINDOW - 1:]],
                                                          [r["max_change"] for r in history[-CYCLE_WINDOW:]], opt.move):
                cycle_since = iteration
                if rank0:
                    low, high = sorted(r["c"] for r in history[-2:])
                    print(f"deto: design iteration {iteration}: the design alternates between two states at the OC "
                          f"move limit (c between {low:.6g} and {high:.6g} J): it will not meet optimizer.tol; "
                          f"a smaller optimizer.damping (0.3) converges such cases", file=sys.stderr, flush=True)
            if output:
                output.history_row(row)
                if dump_every and (iteration == 1 or iteration % dump_every == 0):
                    dump(f"dumps/iter_{iteration:06d}.dump", iteration, chi, eqs)
            if progress and rank0:
                progress(row)
            if callback:
                callback(row, chi, eqs[0])
            if change <= opt.tol:
                converged = True
                break
            chi, last_positions = chi_new, [eq_l.positions for eq_l in eqs]
            stop_now = lead.stop_requested()  # the same answer on every MPI rank
            if output and (stop_now or (checkpoint_every and iteration % checkpoint_every == 0)):
                output.checkpoint(iteration, chi, np.stack(last_positions), history, time.perf_counter() - start)
            if stop_now:
                interrupted = RunInterrupted(stops.signum or signal.SIGINT, immediate=False)
                break
        solved = eqs is not None
        if solved:
            chi = evaluated  # the last design evaluated, whose equilibrium and c are reported, not the next one
        else:  # failed on the first design evaluated here
            eqs = [Equilibrium(p.copy(), np.zeros(lattice.n_bonds), 0, float("nan")) for p in last_positions]
            c = history[-1]["c"] if history else c
        result = Result(case, model, chi, eqs[0].positions, c, converged, len(history), 0.0, history, error)
        result.interrupted, result.cycle_since, result.problem = interrupted, cycle_since, problem
        result.c_cases = c_cases if solved else None
        if interrupted:  # the folder stays as a resumable run: no final dump, 0-1 design or pictures
            result.wall_seconds = time.perf_counter() - start
            if output:
                output.summary(result.summary())
            return result
        solid_bond = (chi[lattice.bonds] >= 0.5).all(axis=1)
        if solved and solid_bond.any():
            result.max_bond_strain = float(max(np.abs(bond_strain(eq_l.elongation[solid_bond], lattice.diameter)).max()
                                               for eq_l in eqs))
        if output:
            dumps_of_each("final", result.iterations, chi, eqs)
        if case.output.zero_one and history:
            result.chi_01 = problem.zero_one(chi)
            try:
                evaluated_01 = evaluate_all(problem, engines, result.chi_01)
                result.c_01_cases = [c_l for _, _, c_l in evaluated_01]
                result.c_01 = float(np.dot(weights, result.c_01_cases))
                if output:
                    dumps_of_each("final_01", result.iterations, result.chi_01, [eq_l for eq_l, _, _ in evaluated_01])
            except EquilibriumError as err:
                result.error_01 = str(err)
            except RunInterrupted:
                result.error_01 = "interrupted before its equilibrium was found"
        result.wall_seconds = time.perf_counter() - start
        if output:
            output.summary(result.summary())
            if case.output.pictures and history:
                from deto_lammps.apps.plots import plot_run

                plot_run(output.dir, lattice.diameter, case.name)
        return result
    finally:
        if own_engine:
            for e in engines:
                e.close()
        if output:
            output.close()
