"""The run's dumps of the whole structure: dumps/iter_NNNNNN.dump every ``output.dump_every``
design iterations (and the first), final.dump (final.NAME.dump per load case when there are
several) with the final design's largest solid bond strain; per-particle stress columns with
``output.stress``. Units: positions and displacements mm, stress as ``mechanics.stress``."""

from __future__ import annotations

import numpy as np

from deto_lammps.mechanics.model import SOLID_THRESHOLD
from deto_lammps.mechanics.stress import bond_strain, equilibrium_stress_volume, stress_columns, tributary_volume
from deto_lammps.optim.observers.protocol import FinalDesign, Observer, RunState
from deto_lammps.runtime.progress import phase


class Dumps(Observer):
    def iterated(self, run: RunState, iteration: int, step) -> None:
        every = run.case.output.dump_every
        if run.output and every and (iteration == 1 or iteration % every == 0):
            dump(run, f"dumps/iter_{iteration:06d}.dump", iteration, step.evaluation.chi, step.evaluation.equilibria)

    def finishing(self, run: RunState, final: FinalDesign) -> None:
        """The final design's max_bond_strain and final dumps, unless the run was stopped."""
        if run.interrupted:  # a stopped run's folder stays resumable: no final dump
            return
        lattice = run.problem.lattice
        solid_bond = (final.chi[lattice.bonds] >= SOLID_THRESHOLD).all(axis=1)
        if run.last is not None and solid_bond.any():
            final.extra["max_bond_strain"] = float(max(
                np.abs(bond_strain(eq.elongation[solid_bond], lattice.diameter)).max() for eq in final.eqs))
        if run.output:
            dumps_of_each(run, "final", len(run.history), final.chi, final.eqs)


def dumps_of_each(run: RunState, stem: str, iteration: int, chi: np.ndarray, eqs) -> None:
    """STEM.dump, and STEM.NAME.dump on each load case's positions when there are several."""
    dump(run, f"{stem}.dump", iteration, chi, eqs)
    if run.several:
        for l, n in enumerate(run.problem.names):
            dump(run, f"{stem}.{n}.dump", iteration, chi, eqs, load_case=l)


def dump(run: RunState, name: str, iteration: int, chi: np.ndarray, eqs, load_case: int | None = None) -> None:
    """One dump of the whole structure: on the deformed positions of ``load_case`` (default the
    first), with the displacements of every load case as ux_NAME, uy_NAME when there are several."""
    with phase(f"writing {name}"):
        chi, eqs = run.problem.reported_chi(chi), run.problem.reported_equilibria(eqs)
        problem = run.problem.reported
        l = load_case or 0
        model = problem.models[l]
        extra = {}
        if run.case.output.stress:
            volume = tributary_volume(problem.lattice, run.case.material.tz)
            extra = stress_columns(equilibrium_stress_volume(model, model.bond_stiffness(chi), eqs[l]), volume)
        if run.several and load_case is None:
            for n, eq in zip(problem.names, eqs):
                for c, u in zip(problem.lattice.axes, (eq.positions - problem.lattice.positions).T):
                    extra[f"u{c}_{n}"] = u
        run.output.dump(name, iteration, chi, eqs[l].positions, extra)
