"""The linearity check of a nonlinear bond law's run: did its bonds stay where harmonic gives
the same answer, and what would harmonic cost?

A nonlinear law costs about twice harmonic per FIRE step even where its bonds stay nearly
linear, so a run with one tracks the largest x = a |r - r0| its bonds reach and, at its end,
reports (stderr, and summary.json's ``law_note``) how far the law is from harmonic there.

``ElongationTracker`` takes the maximum over the bonds of every equilibrium the run evaluates
(every design iteration, every load case, the 0-1 design), void bonds included: they carry
nothing, but their energy is the void particles' sensitivity, which decides which of them turn
solid, so the solid bonds alone miss what changes the design (docs/guides/bond-laws.md). The
solid-bond maximum is kept for the record.

``deviation`` is the largest relative difference of the law's bond tension from harmonic's over
the range the bonds saw, both signs:

    deviation(x_max) = max over 0 < |x| <= x_max of |G'(x) - x| / |x|,     x = a (r - r0),

with G' the law's dimensionless tension (``laws.SHAPES``: k g'(delta) = (k/a) G'(a delta)); to
leading order x/2 for the exponential laws, 3x/2 for morse, x^2/3 for tanh, x^2/6 for sinh. The
tension, not the energy, because tensions set the equilibrium.

``THRESHOLD`` is the deviation up to which harmonic gives the same answer: c within 1e-3 (a
coarse FIRE tolerance's error) and the same 0-1 design up to a few particles, measured by
``benchmarks/linearity.py`` (docs/guides/bond-laws.md). ``cost_ratio`` reads constant measured
ratios (``benchmarks/law_cost.py``) rather than timing both laws in every run: the ratio of two
bond styles' costs carries from one machine to another far better than their times.
"""

from __future__ import annotations

import numpy as np

from deto_lammps.mechanics.laws import BondLaw
from deto_lammps.mechanics.model import SOLID_THRESHOLD

THRESHOLD = 0.03
"""Largest deviation (relative, of the bond tension) at which the note says harmonic gives the
same answer (docs/guides/bond-laws.md)."""

# Time per FIRE step over LAMMPS' bond_style harmonic, one core (benchmarks/law_cost.py,
# benchmarks/results/law_cost/law_cost.csv). "plugin" is bond_style deto (every law when
# solver.bond_coefficients is memory, the default where the plugin builds); "lammps" LAMMPS' own
# styles (the text route's harmonic and morse).
FIRE_STEP_COST = {
    "plugin": {"harmonic": 1.047, "tanh": 2.167, "exp-tension-soft": 1.924, "exp-compression-soft": 1.860,
               "sinh": 1.994, "morse": 1.879},
    "lammps": {"harmonic": 1.0, "morse": 1.743},
}

# Time in equilibria per design iteration over harmonic's on the Newton engine (benchmarks/linearity.py,
# docs/guides/bond-laws.md): a Newton step costs the same for every law (the factorisation
# dominates); the difference is the law's evaluation in the chord steps, line searches and the
# cold start's load path.
NEWTON_EQUILIBRIUM_COST = {"harmonic": 1.0, "tanh": 1.08, "exp-tension-soft": 1.13, "exp-compression-soft": 1.12,
                           "sinh": 1.07, "morse": 1.09}


def deviation(law: BondLaw, x_max: float, points: int = 257) -> float:
    """max over 0 < |x| <= x_max of |G'(x) - x| / |x| (module docstring): 0 for harmonic and
    for x_max = 0, inf where the law overflows."""
    if law.is_linear or not x_max > 0:
        return 0.0
    if not np.isfinite(x_max):
        return float("inf")
    x = x_max * np.linspace(-1.0, 1.0, points)
    x = x[x != 0]
    with np.errstate(over="ignore", invalid="ignore"):
        d = np.abs(law.shape.dG(x) - x) / np.abs(x)
    return float(np.where(np.isnan(d), np.inf, d).max())


def cost_ratio(law: BondLaw, engine: str, plugin: bool = True) -> float:
    """Cost of harmonic over ``law``'s: per FIRE step on the LAMMPS engine (``plugin``: bond
    stiffness from memory, every law on bond_style deto; else harmonic and morse on LAMMPS' own
    styles), per equilibrium on the exact engines."""
    if engine == "lammps":
        route = FIRE_STEP_COST["plugin"]
        if plugin:
            return route["harmonic"] / route[law.name]
        own = FIRE_STEP_COST["lammps"]
        return own["harmonic"] / own.get(law.name, route[law.name])
    return NEWTON_EQUILIBRIUM_COST["harmonic"] / NEWTON_EQUILIBRIUM_COST[law.name]


class ElongationTracker:
    """The largest |r - r0| over all bonds, and over the solid bonds, of the equilibria of a run,
    mm; ``add`` costs two gathers and two maxima over the bonds, small beside a design iteration."""

    def __init__(self, law: BondLaw, bonds: np.ndarray):
        self.law = law
        # a linear law tracks nothing, so keeps no copy of the bonds' ends
        self.ends = (None, None) if law.is_linear else (np.ascontiguousarray(bonds[:, 0]), np.ascontiguousarray(bonds[:, 1]))
        self.max_all, self.max_solid = 0.0, 0.0

    def add(self, chi: np.ndarray, equilibria) -> None:
        """Take in the equilibria (one per load case) of design ``chi`` (nothing for harmonic)."""
        if self.law.is_linear:
            return
        solid = np.minimum(np.take(chi, self.ends[0]), np.take(chi, self.ends[1])) >= SOLID_THRESHOLD * chi.max()
        for eq in equilibria:
            e = np.abs(eq.elongation)
            self.max_all = max(self.max_all, float(e.max(initial=0.0)))
            self.max_solid = max(self.max_solid, float((e * solid).max(initial=0.0)))

    def state(self) -> np.ndarray:
        """What a checkpoint keeps (``restore`` takes it back): the two maxima, mm."""
        return np.array([self.max_all, self.max_solid])

    def restore(self, state: np.ndarray | None) -> None:
        """Continue from a checkpoint's ``state`` (None: a checkpoint without it, so the maxima
        cover the resumed iterations only)."""
        if state is not None:
            self.max_all, self.max_solid = float(state[0]), float(state[1])

    def note(self, engine: str, plugin: bool = True, failed: bool = False) -> dict | None:
        """summary.json's ``law_note`` (None for harmonic). ``same_answer_as_harmonic`` is false
        for a run that ``failed`` (a saturating law's limit load, say, which harmonic has not) or
        evaluated no equilibrium. ``cost_ratio``: harmonic's cost over the law's per ``cost_of``
        on the run's engine."""
        if self.law.is_linear:
            return None
        x = self.law.a * self.max_all
        dev = deviation(self.law, x)
        note = {"law": self.law.name, "a": self.law.a, "max_a_elongation": x,
                "max_a_elongation_solid": self.law.a * self.max_solid, "deviation": dev, "threshold": THRESHOLD,
                "cost_ratio": cost_ratio(self.law, engine, plugin),
                "cost_of": "FIRE step" if engine == "lammps" else "equilibrium",
                "same_answer_as_harmonic": bool(dev <= THRESHOLD and x > 0 and not failed)}
        return {k: None if isinstance(v, float) and not np.isfinite(v) else v for k, v in note.items()}


def note_line(note: dict | None) -> str | None:
    """The end-of-run line of a note whose run stayed within the threshold, else None."""
    if not note or not note["same_answer_as_harmonic"]:
        return None
    cost = f"{note['cost_ratio']:.2f}x the cost per FIRE step"
    if note["cost_of"] != "FIRE step":
        fire = cost_ratio(BondLaw(note["law"], note["a"]), "lammps")
        cost = f"{note['cost_ratio']:.2f}x the time per equilibrium on this engine ({fire:.2f}x per FIRE step on LAMMPS)"
    return (f"deto: material.law = '{note['law']}' (a = {note['a']:g} 1/mm): the bonds stayed within "
            f"a|r - r0| <= {note['max_a_elongation']:.3g}, where the law differs from harmonic by "
            f"{note['deviation']:.1e} in tension (threshold {note['threshold']:g}): material.law = 'harmonic' would "
            f"give the same answer at {cost}")
