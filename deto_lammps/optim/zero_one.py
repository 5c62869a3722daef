"""The 0-1 design: grey chi thresholded to solid or void at the target volume fraction."""

from __future__ import annotations

import numpy as np

from deto_lammps.mechanics.model import SOLID_THRESHOLD


def zero_one_design(chi: np.ndarray, volume_fraction: float, chi_min: float,
                    multiplicity: np.ndarray | None = None) -> np.ndarray:
    """The round(f N) particles of largest chi become solid (chi = 1), the rest void (chi_min).

    Void keeps chi_min rather than 0 so every engine still sees a connected network (its bonds
    carry chi_min^2p k0, negligible). Ties are broken by particle index, deterministically.
    ``multiplicity``: a half model's particles of the whole per particle; solid are then those
    of largest chi while they hold at most round(f N) particles of the whole (a mirror pair
    is solid or void together, so the whole may hold one particle fewer than round(f N)).
    """
    order = np.lexsort((np.arange(len(chi)), -chi))
    out = np.full(len(chi), chi_min)
    if multiplicity is None:
        out[order[:int(round(volume_fraction * len(chi)))]] = 1.0
        return out
    n_solid = int(round(volume_fraction * multiplicity.sum()))
    out[order[np.cumsum(multiplicity[order]) <= n_solid]] = 1.0
    return out


def fraction_differing(a: np.ndarray, b: np.ndarray, threshold: float = SOLID_THRESHOLD) -> float:
    """Share of particles whose solid/void state (chi >= threshold) differs between two designs."""
    return float(np.mean((a >= threshold) != (b >= threshold)))


def zero_one_of(problem, chi: np.ndarray) -> np.ndarray:
    """A problem's 0-1 design with round(f N) solid particles, the passive solid among them and
    the passive void not."""
    ranked = np.where(problem.passive_solid, 2.0, np.where(problem.passive_void, -1.0, chi))
    out = zero_one_design(ranked, problem.volume_fraction, problem.chi_min,
                          None if problem.symmetry is None else problem.multiplicity)
    out[problem.passive_solid], out[problem.passive_void] = 1.0, problem.chi_min
    return out
