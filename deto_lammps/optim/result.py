"""What a run returns (``optimize``) and what its summary.json holds. Units: c in J, positions
in mm, reactions in kN, seconds of wall time."""

from __future__ import annotations

import signal
from dataclasses import dataclass, field

import numpy as np

from deto_lammps import __version__
from deto_lammps.mechanics.model import Model
from deto_lammps.runtime.interrupts import RunInterrupted
from deto_lammps.setup.case import Case
from deto_lammps.setup.problem import Problem, volume_fraction_of


@dataclass(kw_only=True)
class Result:
    """A finished (or stopped) run: built once, at its end."""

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
    """Largest abs((r - r0) / r0) over bonds between solid particles (chi >= 0.5,
    ``mechanics.model.SOLID_THRESHOLD``)."""
    interrupted: RunInterrupted | None = None
    """The signal that stopped the run (its folder then resumes from checkpoint.npz)."""
    cycle_since: int | None = None
    """First design iteration at which the design was seen alternating between two states."""
    problem: Problem | None = None
    """The load cases and passive regions the run solved."""
    c_cases: list[float] | None = None
    """c_l of each load case (``problem.names``) for the final design, J; c = sum_l w_l c_l."""
    c_01_cases: list[float] | None = None
    objective: dict | None = None
    """summary.json's objective: kind, goal, unit, value of the last design evaluated (and of its 0-1 design)."""
    constraints: list[dict] | None = None
    """summary.json's constraints: kind, load_case, value, limit, unit, holds."""
    zero_one_kept: dict | None = None
    """For an objective other than compliance, the 0-1 design's objective over the continuous
    design's (``kept``) and, below ``optim.zero_one.KEPT_AT_LEAST``, what to change (``warning``)."""
    nonlinearity: dict | None = None
    """Harmonic bonds under dead loads: the final and the 0-1 design's c over their small-displacement
    c (``c``, ``c_01``) and, where one softens beyond ``optim.observers.nonlinearity.SOFTENING``,
    what that means (``warning``)."""
    law_note: dict | None = None
    """For a nonlinear law, how far its bonds were from harmonic over the run (``optim.linearity``)."""
    error_estimates: dict | None = None
    """summary.json's estimated relative errors of the reported figures
    (``optim.observers.settling.error_estimates``)."""
    engine_seconds: dict | None = None
    """LAMMPS engines: seconds of the run (rank 0's, summed over load cases) in ``minimize`` (inside
    LAMMPS), ``predict`` (the Newton predictor), ``bond_coeff`` (sending the stiffness), ``gather``
    (positions back) and ``other`` (the rest of the equilibria); the loop's own work is the rest of
    ``wall_seconds``. A resumed run counts since its resume."""

    @property
    def volume_fraction(self) -> float:
        """The final design's volume fraction (of the whole structure: ``chi`` is the whole's)."""
        return volume_fraction_of(self.chi)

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

    def _lammps_version(self) -> int | None:
        """The LAMMPS release the run drove, as YYYYMMDD (None for the exact engines)."""
        if self.case.solver.engine != "lammps":
            return None
        from deto_lammps.solvers.lammps.build import current_build

        return current_build().version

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
            "objective": self.objective,
            "constraints": self.constraints,
            "error_01": self.error_01,
            "error_estimates": self.error_estimates,
            "zero_one": self.zero_one_kept,
            "nonlinearity": self.nonlinearity,
            "strain_energy": last.get("strain_energy"),
            "external_work": last.get("external_work"),
            "volume_fraction": self.volume_fraction,
            "volume_fraction_01": None if self.chi_01 is None else float(np.mean(self.chi_01 == 1.0)),
            "volume_fraction_design": (None if self.problem is None
                                       else volume_fraction_of(self.chi[self.problem.design])),
            "n_passive_solid": 0 if self.problem is None else int(self.problem.passive_solid.sum()),
            "n_passive_void": 0 if self.problem is None else int(self.problem.passive_void.sum()),
            "load_cases": self._load_case_summary(),
            "reactions": self._reaction_summary(last),
            "max_change": last.get("max_change"),
            "cycle_since_iteration": self.cycle_since,
            "max_bond_strain": self.max_bond_strain,
            "law_note": self.law_note,
            "minimizer_iterations": int(sum(r["minimizer_iterations"] for r in self.history)),
            "wall_seconds": self.wall_seconds,
            "engine_seconds": self.engine_seconds,
            "engine": self.case.solver.engine,
            "lammps_version": self._lammps_version(),
            "deto_lammps_version": __version__,
            "resolved_case": self.case.to_dict(),
        }
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in summary.items()}
