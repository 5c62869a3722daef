"""The DETO loop (paper Fig. 3): equilibrium, objective, sensitivity, filter, OC update."""

from __future__ import annotations

import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import __version__
from .case import Case
from .filters import SensitivityFilter
from .interrupts import NoStops, RunInterrupted
from .lammps_runtime import world_rank
from .lattice import signed_areas
from .model import Model, build_model
from .objective import complementary_energy, external_work, sensitivity
from .oc import CYCLE_WINDOW, oc_update, period_two_cycle
from .locks import RunLocked
from .output import CHECKPOINT, OutputExistsError, RunOutput, load_checkpoint
from .postprocess import zero_one_design
from .solvers import Engine, Equilibrium, EquilibriumError, make_engine
from .stress import bond_strain, stress_columns, tributary_volume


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

    @property
    def status(self) -> str:
        if self.converged:
            return "converged"
        if self.interrupted:
            return "interrupted"
        return "failed" if self.error else "max_iterations"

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
    """Indices of triangles with all three particles solid (chi >= 0.5) that have flipped."""
    tri = lattice.triangles
    solid = np.all(chi[tri] >= 0.5, axis=1)
    return np.flatnonzero(solid & (signed_areas(positions, tri) <= 0))


def design_problem(lattice, chi: np.ndarray, eq: Equilibrium, c: float, dc: np.ndarray) -> str | None:
    """Why an evaluated design cannot drive the next OC step, or None when it can."""
    if not (np.isfinite(c) and np.all(np.isfinite(dc))):
        return "non-finite objective or sensitivity"
    inverted = inverted_solid_triangles(lattice, chi, eq.positions)
    if len(inverted):
        i, j, k = lattice.triangles[inverted[0]]
        return (f"the load turns {len(inverted)} solid triangle(s) inside out (e.g. particles {i + 1}, {j + 1}, "
                f"{k + 1}, atom IDs): bonds would pass through each other, which a network of central springs "
                "cannot represent; reduce the load")
    if c < 0:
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


def optimize(
    case: Case,
    out: str | Path | None = None,
    overwrite: bool = False,
    progress: Callable[[dict], None] | None = None,
    engine: Engine | None = None,
    callback: Callable[[dict, np.ndarray, Equilibrium], None] | None = None,
    resume: bool = False,
    stops=None,
) -> Result:
    """Run DETO on a case. Writes to ``out`` when given (rank 0 only); returns the Result.

    ``resume=True`` continues the run in ``out`` from its last checkpoint (``checkpoint.npz``,
    written every ``output.checkpoint_every`` iterations): same design sequence as a run that
    was never interrupted.

    ``callback(row, chi, eq)`` is called after every design iteration with the history row,
    the design just evaluated and its equilibrium (for benchmarks and scripted studies).

    ``stops`` (``interrupts.StopRequests``): signals that stop the run, at the end of the
    iteration or at once; the run then checkpoints its last finished iteration and returns a
    Result with ``interrupted`` set (see interrupts.py).
    """
    stops = stops or NoStops()
    start = time.perf_counter()
    model = build_model(case)
    opt = case.optimizer
    rank0 = world_rank() == 0
    state = None
    if resume:
        if out is None or not (Path(out) / CHECKPOINT).exists():
            raise FileNotFoundError(f"nothing to resume: {out}/{CHECKPOINT} does not exist")
        state = load_checkpoint(Path(out))
        start -= state["elapsed"]
    output = None
    lattice = model.lattice
    x0 = lattice.positions
    volume = tributary_volume(lattice.area, case.material.tz, lattice.n_particles)
    own_engine = engine is None

    def dump(name: str, iteration: int, chi: np.ndarray, eq: Equilibrium) -> None:
        extra = {}
        if case.output.stress:
            extra = stress_columns(engine.stress_volume(model.bond_stiffness(chi), eq), volume)
        output.dump(name, iteration, chi, eq.positions, extra)

    try:
        # The engine first: under MPI it starts MPI in every rank, so that a refusal on rank 0 (a folder
        # in use, or not empty) can be agreed by all ranks instead of leaving them waiting in LAMMPS.
        engine = engine or make_engine(case, model, stops=stops)
        refused = None
        if out is not None:
            try:
                output = RunOutput(out, case, model, overwrite=overwrite, enabled=rank0,
                                   resume_history=state["history"] if state else None)
            except (OutputExistsError, RunLocked) as err:
                refused = err
        if engine.any_rank(refused is not None):
            raise refused or RunLocked(f"{out}: refused by MPI rank 0 (its message says why)")
        if output and rank0 and hasattr(engine, "set_log"):
            engine.set_log(output.dir / "lammps.log")
        filter_ = SensitivityFilter(lattice, case.filter_radius)
        chi = np.full(lattice.n_particles, opt.f)
        history: list[dict] = []
        first = 1
        last_positions = x0
        if state:
            chi, history, first = state["next_chi"], state["history"], state["iteration"] + 1
            last_positions = state["positions"]
            if state["iteration"] > 0:  # a checkpoint of iteration 0 holds the lattice: start cold
                engine.set_positions(state["positions"])
        converged, error, interrupted, cycle_since = False, None, None, None
        eq, c = None, float("nan")
        dump_every = case.output.dump_every
        checkpoint_every = case.output.checkpoint_every
        for iteration in range(first, opt.max_iterations + 1):
            t0 = time.perf_counter()
            try:
                eq_new, energy, c_new = evaluate(model, engine, chi)
            except EquilibriumError as err:
                error = f"design iteration {iteration}: {err}"
                break
            except RunInterrupted as stop:
                # stopped at once: this iteration is dropped, the state after the last one is kept
                interrupted = stop
                if output:
                    output.checkpoint(iteration - 1, chi, last_positions, history, time.perf_counter() - start)
                break
            t1 = time.perf_counter()
            if rank0 and hasattr(engine, "new_warnings"):
                for line in engine.new_warnings():
                    print(f"deto: LAMMPS, design iteration {iteration}: {line}", file=sys.stderr, flush=True)
            dc = filter_(chi, sensitivity(chi, lattice.bonds, energy, model.p))
            problem = design_problem(lattice, chi, eq_new, c_new, dc)
            if problem:
                error = f"design iteration {iteration}: {problem}"
                break
            eq, c, evaluated = eq_new, c_new, chi
            chi_new = oc_update(chi, dc, opt.f, opt.chi_min, opt.move, opt.damping)
            change = float(np.abs(chi_new - chi).max())
            row = {
                "iteration": iteration,
                "c": c,
                "strain_energy": float(energy.sum()),
                "external_work": external_work(model.force, eq.positions - x0),
                "volume_fraction": float(chi.mean()),
                "max_change": change,
                "minimizer_iterations": eq.iterations,
                "residual": eq.residual,
                "minimizer_seconds": t1 - t0,
                "seconds": time.perf_counter() - t0,
            }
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
                    dump(f"dumps/iter_{iteration:06d}.dump", iteration, chi, eq)
            if progress and rank0:
                progress(row)
            if callback:
                callback(row, chi, eq)
            if change <= opt.tol:
                converged = True
                break
            chi, last_positions = chi_new, eq.positions
            stop_now = engine.stop_requested()  # the same answer on every MPI rank
            if output and (stop_now or (checkpoint_every and iteration % checkpoint_every == 0)):
                output.checkpoint(iteration, chi, eq.positions, history, time.perf_counter() - start)
            if stop_now:
                interrupted = RunInterrupted(stops.signum or signal.SIGINT, immediate=False)
                break
        solved = eq is not None
        if solved:
            chi = evaluated  # the last design evaluated, whose equilibrium and c are reported, not the next one
        else:  # failed on the first design evaluated here
            positions = state["positions"] if state else x0.copy()
            eq = Equilibrium(positions, np.zeros(lattice.n_bonds), 0, float("nan"))
            c = history[-1]["c"] if history else c
        result = Result(case, model, chi, eq.positions, c, converged, len(history), 0.0, history, error)
        result.interrupted, result.cycle_since = interrupted, cycle_since
        if interrupted:  # the folder stays as a resumable run: no final dump, 0-1 design or pictures
            result.wall_seconds = time.perf_counter() - start
            if output:
                output.summary(result.summary())
            return result
        solid_bond = (chi[lattice.bonds] >= 0.5).all(axis=1)
        if solved and solid_bond.any():
            result.max_bond_strain = float(np.abs(bond_strain(eq.elongation[solid_bond], lattice.diameter)).max())
        if output:
            dump("final.dump", result.iterations, chi, eq)
        if case.output.zero_one and history:
            result.chi_01 = zero_one_design(chi, opt.f, opt.chi_min)
            try:
                eq01, _, result.c_01 = evaluate(model, engine, result.chi_01)
                if output:
                    dump("final_01.dump", result.iterations, result.chi_01, eq01)
            except EquilibriumError as err:
                result.error_01 = str(err)
            except RunInterrupted:
                result.error_01 = "interrupted before its equilibrium was found"
        result.wall_seconds = time.perf_counter() - start
        if output:
            output.summary(result.summary())
            if case.output.pictures and history:
                from .plots import plot_run

                plot_run(output.dir, lattice.diameter, case.name)
        return result
    finally:
        if own_engine and engine is not None:
            engine.close()
        if output:
            output.close()
