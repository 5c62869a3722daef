"""Loading paths: an equilibrium reached in load increments, and the limit load where none exists.

Under force control a network of saturating bonds (tanh, exp-tension-soft, morse, ...) has a
limit load: above it there is no equilibrium on the branch that starts from the unloaded
lattice. A minimiser asked for the full load at once may then drift without converging, or
land on a remote equilibrium (a particle pulled through the lattice, bond strains near 100 %)
that is no state the structure could reach. Following the load in increments, each started
from the last, keeps to the loading path, and tells where it ends:

* a step that does not converge, or
* a step that jumps: a particle moves more than ``SNAP_RATE`` times faster per unit load than
  in the step before, and by more than ``SNAP_MIN_JUMP`` D (the tangent stiffness vanishes at
  the limit point, so the response runs away just before it), or
* a state with a solid bond strained beyond ``MAX_SOLID_STRAIN``.

``load_path`` is the one stepper: ``follow_load`` (an engine's equilibrium on the path) and
``apps.curves.trace`` (a load-displacement curve) walk it. Engines provide
``equilibrium_from(start_positions, bond_stiffness, load_fraction)``.
"""

from __future__ import annotations

import numpy as np

from deto_lammps.mechanics.model import SOLID_THRESHOLD
from deto_lammps.solvers.engine import Equilibrium, EquilibriumError

SNAP_RATE = 5.0
SNAP_MIN_JUMP = 0.05
MAX_SOLID_STRAIN = 0.5
REFINEMENTS = 4


class LimitLoadError(EquilibriumError):
    """No equilibrium on the loading path at the full load; ``reached`` and ``failed`` bracket
    the limit as fractions of the load."""

    def __init__(self, message: str, reached: float, failed: float):
        super().__init__(message)
        self.reached, self.failed = reached, failed


def solid_bonds(model, bond_stiffness: np.ndarray) -> np.ndarray:
    """Bonds at least as stiff as one between two particles of chi = SOLID_THRESHOLD (or the stiffest ones,
    on a design that has none): the bonds whose strain says whether a state is physical."""
    threshold = min(SOLID_THRESHOLD ** (2 * model.p) * model.k0, float(bond_stiffness.max()))
    return bond_stiffness >= threshold * (1 - 1e-12)


def beyond_strain_limit(model, bond_stiffness: np.ndarray, eq: Equilibrium) -> str | None:
    """What was measured when a solid bond of ``eq`` is strained beyond ``MAX_SOLID_STRAIN``
    (where a network of bonds no longer models a solid), or None. It says nothing about the
    loading path: whether the state lies on it takes following the load (``follow_load``)."""
    solid = solid_bonds(model, bond_stiffness)
    if not solid.any():
        return None
    strain = np.abs(eq.elongation[solid]) / model.lattice.diameter
    worst = int(np.argmax(strain))
    if strain[worst] > MAX_SOLID_STRAIN:
        i, j = model.lattice.bonds[np.flatnonzero(solid)[worst]] + 1
        return (f"a solid bond (atoms {i}-{j}) is strained {100 * strain[worst]:.0f} %, past the "
                f"{100 * MAX_SOLID_STRAIN:.0f} % up to which a bond network models the solid")
    return None


def _largest_move(a: np.ndarray, b: np.ndarray) -> float:
    """The largest distance a particle moved between two sets of positions, mm."""
    return float(np.max(np.linalg.norm(a - b, axis=1)))


class PathEnded(Exception):
    """A load path that stopped short: ``reached`` is the last scale in equilibrium, ``failed``
    the one the smallest step could not reach, ``why`` what that step found."""

    def __init__(self, reached: float, failed: float, why: str):
        super().__init__(why)
        self.reached, self.failed, self.why = reached, failed, why


def load_path(engine, model, bond_stiffness: np.ndarray, target: float, steps: int, start: np.ndarray | None = None,
              guess=None, step_text=lambda ds: f"a load step of {ds:.3g}"):
    """The equilibria along a load path, one per accepted step: yields ``(scale, Equilibrium)``
    from rest (positions ``start``, default the lattice) to ``target`` (a multiple of the case's
    loads, or of its imposed displacements) in ``steps`` equal steps.

    A step that fails, strains a solid bond beyond the limit or jumps (a particle moving more
    than ``SNAP_RATE`` times faster per unit load than in the step before, and by more than
    ``SNAP_MIN_JUMP`` D: the tangent stiffness vanishes at a limit point) is retried at half its
    size, down to 1/2^``REFINEMENTS`` of a full step; after a success the step grows back
    towards a full one. Raises ``PathEnded`` where even the smallest step fails. ``guess(scale,
    accepted)`` gives the positions a step starts from (default: the last equilibrium), with
    ``accepted`` the ``(scale, positions)`` reached so far; ``step_text(ds)`` names a step in
    messages.
    """
    d = model.lattice.diameter
    x = model.lattice.positions.copy() if start is None else start
    full = target / steps
    smallest = full / 2**REFINEMENTS
    s, ds, rate = 0.0, full, None
    accepted = [(s, x)]
    while s < target * (1 - 1e-12):
        s_next = min(target, s + ds)
        try:
            trial = engine.equilibrium_from(x if guess is None else guess(s_next, accepted), bond_stiffness,
                                            float(s_next), path=True)
            why = beyond_strain_limit(model, bond_stiffness, trial)
        except EquilibriumError as err:
            trial, why = None, str(err)
        if trial is not None and why is None:
            jump = _largest_move(trial.positions, x)
            new_rate = jump / (s_next - s)
            if rate is not None and new_rate > SNAP_RATE * rate and jump > SNAP_MIN_JUMP * d:
                why = (f"the equilibrium jumped by {jump / d:.2g} D in {step_text(s_next - s)}, "
                       f"{new_rate / rate:.0f}x the rate of the step before")
        if why is not None:
            if ds > smallest * (1 + 1e-9):
                ds /= 2
                continue
            raise PathEnded(s, s_next, why)
        rate, x, s = new_rate, trial.positions, s_next
        accepted.append((s, x))
        yield s, trial
        ds = min(full, ds * 2)  # back towards the full step after a refined one


def follow_load(engine, model, bond_stiffness: np.ndarray, steps: int) -> Equilibrium:
    """The equilibrium at the full load, reached along ``load_path`` from rest in ``steps``
    increments (its iterations: those of every step). Raises ``LimitLoadError`` with the last
    load fraction reached and the one that failed."""
    eq, iterations = None, 0
    try:
        for _, eq in load_path(engine, model, bond_stiffness, 1.0, steps):
            iterations += eq.iterations
    except PathEnded as end:
        raise LimitLoadError(limit_load_message(model, end.reached, end.failed, end.why), end.reached,
                             end.failed) from None
    eq.iterations = iterations
    return eq


def limit_load_bracket(engine, model, bond_stiffness: np.ndarray, steps: int = 10) -> tuple[float, float] | None:
    """Load fractions bracketing the limit load of a design, by following its load from rest;
    None when the full load is reached."""
    try:
        follow_load(engine, model, bond_stiffness, steps)
    except LimitLoadError as err:
        return err.reached, err.failed
    return None


def total_load(model) -> float:
    """Magnitude of the resultant dead load, kN."""
    return float(np.linalg.norm(model.force.sum(axis=0)))


def limit_load_message(model, lo: float, hi: float, why: str) -> str:
    law = model.law
    if model.displacement_controlled:
        d = float(np.abs(model.imposed).max())
        return (f"no equilibrium on the loading path beyond {lo * d:.4g} mm of the {d:.4g} mm imposed displacement "
                f"(fraction {lo:.3g} to {hi:.3g}; there: {why}): under displacement control of {law.label} bonds "
                "this is a snap-back or a collapse; impose a smaller displacement")
    total = total_load(model)
    if law.saturates:
        advice = (f"lower the load, or choose a smaller material.a (a {law.name} bond carries at most "
                  f"{law.strength}: the smaller a, the stronger the bond) or a law that does not saturate")
    else:
        advice = "lower the load, or stiffen the design (optimizer.f, optimizer.chi_min)"
    return (
        f"no equilibrium on the loading path: under force control this design of {law.label} bonds carries "
        f"{lo * total:.3g} kN of the {total:.3g} kN load and fails below {hi * total:.3g} kN (its limit load; "
        f"load fraction {lo:.3g} to {hi:.3g}; there: {why}); {advice}"
    )


def solve_on_path(engine, model, bond_stiffness: np.ndarray, cold: bool, steps: int, fallback: bool,
                  fallback_steps: int = 8) -> Equilibrium:
    """An engine's equilibrium of one design at the full load.

    Warm (``cold`` False): from the engine's current state in one go. Cold: from the unloaded
    lattice, in ``steps`` increments. When one go fails or leaves the loading path and
    ``fallback`` is set, the load is followed from rest in ``fallback_steps`` increments, which
    either finds the equilibrium on the path or brackets the limit load (``LimitLoadError``).
    """
    if cold and steps > 1:
        return follow_load(engine, model, bond_stiffness, steps)
    start = model.lattice.positions if cold else None
    try:
        eq = engine.equilibrium_from(start, bond_stiffness, 1.0)
        why, first = beyond_strain_limit(model, bond_stiffness, eq), None
    except EquilibriumError as err:
        if not fallback:
            raise
        eq, why, first = None, str(err), err
    if why is None:
        return eq
    if not fallback:
        raise EquilibriumError(f"in the equilibrium found, {why}: the model is far outside small strains (its loading "
                               "path was not followed); lower the load, or stiffen the design (optimizer.f, optimizer.chi_min)")
    n = max(steps, fallback_steps)
    try:
        return follow_load(engine, model, bond_stiffness, n)
    except LimitLoadError as err:
        head = f"{first}; with the load in {n} increments from rest: " if first and model.law.is_linear else ""
        raise LimitLoadError(head + str(err), err.reached, err.failed) from None
