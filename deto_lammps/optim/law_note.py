"""The old name of ``optim.linearity``, kept only until ``optim.run`` imports that: then delete."""

from deto_lammps.optim.linearity import ElongationTracker

__all__ = ["ElongationTracker"]
