"""The DETO loop (paper Fig. 3): equilibrium, objective, sensitivity, filter, OC update."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import __version__
from .case import Case
from .filters import SensitivityFilter
from .lammps_runtime import world_rank
from .model import Model, build_model
from .objective import bond_energy, complementary_energy, external_work, sensitivity
from .oc import oc_update
from .output import RunOutput
from .solvers import Engine, EquilibriumError, make_engine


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

    def summary(self) -> dict:
        last = self.history[-1] if self.history else {}
        return {
            "case": self.case.name,
            "status": "converged" if self.converged else ("failed" if self.error else "max_iterations"),
            "converged": self.converged,
            "error": self.error,
            "n_particles": self.model.lattice.n_particles,
            "n_bonds": self.model.lattice.n_bonds,
            "iterations": self.iterations,
            "c": self.c,
            "strain_energy": last.get("strain_energy"),
            "external_work": last.get("external_work"),
            "volume_fraction": float(self.chi.mean()),
            "max_change": last.get("max_change"),
            "minimizer_iterations": int(sum(r["minimizer_iterations"] for r in self.history)),
            "wall_seconds": self.wall_seconds,
            "engine": self.case.solver.engine,
            "deto_lammps_version": __version__,
            "resolved_case": self.case.to_dict(),
        }


def print_progress(row: dict) -> None:
    print(
        f"it {row['iteration']:5d}  c = {row['c']:.6e} J  V = {row['volume_fraction']:.4f}  "
        f"max|dchi| = {row['max_change']:.4f}  min_it = {row['minimizer_iterations']:6d}  "
        f"{row['seconds']:.2f} s",
        flush=True,
    )


def optimize(
    case: Case,
    out: str | Path | None = None,
    overwrite: bool = False,
    progress: Callable[[dict], None] | None = None,
    engine: Engine | None = None,
) -> Result:
    """Run DETO on a case. Writes to ``out`` when given (rank 0 only); returns the Result."""
    start = time.perf_counter()
    model = build_model(case)
    opt = case.optimizer
    rank0 = world_rank() == 0
    output = RunOutput(out, case, model, overwrite=overwrite, enabled=rank0) if out is not None else None
    lattice = model.lattice
    x0 = lattice.positions
    own_engine = engine is None
    try:
        engine = engine or make_engine(case, model, log=output.dir / "lammps.log" if output and rank0 else None)
        filter_ = SensitivityFilter(lattice, case.filter_radius)
        chi = np.full(lattice.n_particles, opt.f)
        history: list[dict] = []
        converged, error = False, None
        positions, c = x0, float("nan")
        dump_every = case.output.dump_every
        for iteration in range(1, opt.max_iterations + 1):
            t0 = time.perf_counter()
            k = model.bond_stiffness(chi)
            try:
                eq = engine.solve(k)
            except EquilibriumError as err:
                error = f"design iteration {iteration}: {err}"
                break
            t1 = time.perf_counter()
            u = eq.positions - x0
            energy = bond_energy(k, eq.elongation)
            c = complementary_energy(model.force, u, energy)
            dc = filter_(chi, sensitivity(chi, lattice.bonds, energy, model.p))
            if not (np.isfinite(c) and np.all(np.isfinite(dc))):
                error = f"design iteration {iteration}: non-finite objective or sensitivity"
                break
            chi_new = oc_update(chi, dc, opt.f, opt.chi_min, opt.move, opt.damping)
            change = float(np.abs(chi_new - chi).max())
            positions = eq.positions
            row = {
                "iteration": iteration,
                "c": c,
                "strain_energy": float(energy.sum()),
                "external_work": external_work(model.force, u),
                "volume_fraction": float(chi.mean()),
                "max_change": change,
                "minimizer_iterations": eq.iterations,
                "residual": eq.residual,
                "minimizer_seconds": t1 - t0,
                "seconds": time.perf_counter() - t0,
            }
            history.append(row)
            if output:
                output.history_row(row)
                if dump_every and (iteration == 1 or iteration % dump_every == 0):
                    output.dump(iteration, chi, positions)
            if progress and rank0:
                progress(row)
            if change <= opt.tol:
                converged = True
                break
            chi = chi_new
        result = Result(
            case, model, chi, positions, c, converged, len(history), time.perf_counter() - start, history, error
        )
        if output:
            output.dump(result.iterations, chi, positions, final=True)
            output.summary(result.summary())
        return result
    finally:
        if own_engine and engine is not None:
            engine.close()
        if output:
            output.close()
