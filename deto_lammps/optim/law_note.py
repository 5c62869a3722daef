"""Whether a nonlinear bond law's run stayed where harmonic gives the same answer (issue 24, item 3).

A nonlinear law costs about 2x harmonic per FIRE step even where its bonds stay in the nearly
linear range. A run with a nonlinear law therefore tracks the largest x = a |r - r0| its bonds
reach, and says at its end (stderr, and summary.json's ``law_note``) how far the law is from
harmonic there and what harmonic would cost, so that the user can choose.

What is tracked (``ElongationTracker``): the largest |r - r0| over the bonds of every equilibrium
the run evaluates (every design iteration, every load case, and the 0-1 design), times a. All
bonds, void ones included: measured (``benchmarks/law_note.py``), the maximum over the solid bonds
alone (both particles at chi >= half the design's largest chi) misses what changes the design.
On the displacement-controlled cantilever (cases/cantilever_displacement.toml) the solid bonds
stay 3-4x less strained than the void ones at the free end; at a solid-bond deviation of 0.014
(exp-tension-soft, a = 5) c still agrees with harmonic's to 3e-4, but the run takes another path
(504 design iterations, not 408) to a 0-1 design 23 % different, where the deviation over all
bonds is 0.056. Void bonds carry nothing in the equilibrium (stiffness <= chi_min^p k0), but
their energy is the sensitivity of the void particles, which decides which of them turn solid.
Counting them is the cautious side: a run whose void bonds stretch far gets no note (on the
30 x 10 beam of cases/quick.toml they stretched up to 1.9x the solid ones in runs that kept the
harmonic design, and 4-7x in the runs whose design changed). The solid-bond maximum is kept too, for
the record (``max_a_elongation_solid``). On the force-controlled beams the maximum of a run is
that of its first design: the uniform start chi = f has bonds of stiffness f^2p k0 (0.13 k0 at
f = 0.6, p = 2) and strains about 6x more than the optimum.

The deviation (``deviation``): the largest relative difference of the law's bond tension from
harmonic's over the range the bonds saw, both signs (bonds are stretched and compressed),

    deviation(x_max) = max over 0 < |x| <= x_max of |G'(x) - x| / |x|,     x = a (r - r0),

with G' the law's dimensionless tension (``laws.SHAPES``: k g'(delta) = (k/a) G'(a delta)). To
leading order it is x/2 for the two exponential laws, 3x/2 for morse, x^2/3 for tanh, x^2/6 for
sinh. The tension rather than the energy because tensions set the equilibrium; the energy's
relative deviation is smaller (x/3, x^2/6, ...), and c's much smaller again: most bonds are
strained less than the most strained one, and the optimum less than the uniform start.

The threshold (``THRESHOLD``): the note says harmonic gives the same answer when the deviation
stays <= 0.03 (x <= 0.059 for the exponential laws, 0.020 for morse, 0.31 for tanh, 0.42 for
sinh). The aim: c within 1e-3 of the harmonic optimum (the error of a coarse FIRE tolerance,
docs/performance.md) with the same 0-1 design up to a few particles. Measured on the Newton
engine (``python benchmarks/law_note.py``; the table is in docs/guides/bond-laws.md): the beam of
cases/quick.toml at 30 x 10 and 60 x 20, the base case (135 x 45) and the displacement-controlled
cantilever, every law at a = 0.3 to 50. c follows the deviation: |dc|/c ~ deviation / 140 for the
exponential laws and morse on the beams, ~ deviation / 800 for tanh and sinh; the first c beyond
1e-3 came at a deviation of 0.11 (base case, exp-tension-soft at a = 5), the first changed design
at 0.056 (the cantilever above; that design also changes by 40 % when chi_min goes from 1e-3 to
1.01e-3, c by 2e-6: its optimum is flat). At deviations <= 0.03 every run's c was within 1.7e-4
of harmonic's and its 0-1 design within 4 particles. For tanh and sinh the threshold is
conservative.

The cost (``cost_ratio``): per FIRE step on the LAMMPS engine, the ratios ``benchmarks/law_cost.py``
measured (``FIRE_STEP_COST``): a constant, as timing both laws in every run would cost more than
the note saves, and the ratio of two bond styles' costs carries from one machine to another far
better than their times. On the Newton engine the law's evaluation is a small part of a step
beside the sparse factorisation: harmonic takes ~0.9x the time per equilibrium
(``NEWTON_EQUILIBRIUM_COST``); the note gives that figure and the FIRE one.
"""

from __future__ import annotations

import numpy as np

from deto_lammps.mechanics.laws import BondLaw
from deto_lammps.mechanics.model import SOLID_THRESHOLD

THRESHOLD = 0.03
"""Largest deviation (relative, of the bond tension) at which the note says harmonic gives the
same answer (measured: module docstring, docs/guides/bond-laws.md)."""

# us per FIRE step over LAMMPS' bond_style harmonic, the base lattice (17,800 bonds), one core:
# benchmarks/law_cost.py, benchmarks/results/law_cost/law_cost.csv (2026-12-13). "plugin" is
# bond_style deto (every law when solver.bond_coefficients is memory, the default where the
# plugin builds); "lammps" LAMMPS' own styles (the text route's harmonic and morse).
FIRE_STEP_COST = {
    "plugin": {"harmonic": 1.047, "tanh": 2.167, "exp-tension-soft": 1.924, "exp-compression-soft": 1.860,
               "sinh": 1.994, "morse": 1.879},
    "lammps": {"harmonic": 1.0, "morse": 1.743},
}

# Seconds in equilibria per design iteration over harmonic's on the Newton engine: a = 0.3, the
# 60 x 20 beam of benchmarks/law_note.py, best of five, laws and harmonic taking turns
# (2026-12-17). One Newton step costs the same for every law (0.99-1.03x on the base lattice: the
# factorisation dominates); the rest is the law's evaluation in the chord steps and line searches
# and the cold start's load path (10 increments). Larger lattices gave 0.9-1.3x, within the
# machine's drift.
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
    mm; ``add`` costs two gathers and two maxima over the bonds (0.1 ms per design iteration on the
    base case's 17,800 bonds, against ~40 ms for the iteration)."""

    def __init__(self, law: BondLaw, bonds: np.ndarray):
        self.law = law
        # harmonic (every linear law) tracks nothing: no copy of the bonds' ends (9.6 MB at 2e5)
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
        """Continue from a checkpoint's ``state`` (None: a checkpoint written before it was kept:
        the maxima then cover the resumed iterations only)."""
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
