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

Where the smallest step still fails, ``PathEnded.kind`` says what was found, so that a caller
never takes a numerical failure for a physical one:

* ``"branch"``: Newton converged, but on an equilibrium far from the last (a snap-through under
  force control, a snap-back or collapse under displacement control);
* ``"stall"``: no equilibrium converged, even with the engine's whole iteration budget (an
  engine whose path steps give up sooner, ``path_gives_up``, retries the smallest step so);
* ``"strain"``: the equilibrium strains a solid bond beyond the limit.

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
MAX_SWITCHES = 4
"""Branch switches ``follow_load(through_limits=True)`` goes on past before it gives up."""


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


def largest_solid_strain(model, bond_stiffness: np.ndarray, eq: Equilibrium) -> float:
    """The largest |r - r0| / D over the solid bonds (``solid_bonds``) of ``eq`` (0 without any)."""
    solid = solid_bonds(model, bond_stiffness)
    return float(np.abs(eq.elongation[solid]).max()) / model.lattice.diameter if solid.any() else 0.0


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
    the one the smallest step could not reach, ``why`` what that step found, ``kind`` what it
    was (``"branch"``, ``"stall"`` or ``"strain"``, module docstring); ``landed``: the converged
    equilibrium at ``failed`` of a ``"branch"`` end (else None), ``at``: the last one reached."""

    def __init__(self, reached: float, failed: float, why: str, kind: str = "stall", landed: Equilibrium | None = None,
                 at: Equilibrium | None = None):
        super().__init__(why)
        self.reached, self.failed, self.why, self.kind, self.landed, self.at = reached, failed, why, kind, landed, at


def load_path(engine, model, bond_stiffness: np.ndarray, target: float, steps: int, start: np.ndarray | None = None,
              guess=None, step_text=lambda ds: f"a load step of {ds:.3g}", origin: float = 0.0):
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
    messages; ``origin``: the scale of ``start`` (a path resumed there).
    """
    d = model.lattice.diameter
    x = model.lattice.positions.copy() if start is None else start
    full = (target - origin) / steps
    smallest = full / 2**REFINEMENTS
    s, ds, rate, last = origin, full, None, None
    accepted = [(s, x)]
    while s < target * (1 - 1e-12):
        s_next = min(target, s + ds)
        at_smallest = ds <= smallest * (1 + 1e-9)
        kind = "stall"
        # the smallest step of an engine whose path steps give up early (Newton after STALL_LIMIT
        # iterations without progress) gets its whole iteration budget: a stall resolved there is
        # no end, and one that converges far away is told apart as a branch switch
        for path in (True, False) if at_smallest and getattr(engine, "path_gives_up", False) else (True,):
            try:
                trial = engine.equilibrium_from(x if guess is None else guess(s_next, accepted), bond_stiffness,
                                                float(s_next), path=path)
                why = beyond_strain_limit(model, bond_stiffness, trial)
                kind = "strain"
                break
            except EquilibriumError as err:
                trial, why = None, str(err)
        if trial is not None and why is None:
            jump = _largest_move(trial.positions, x)
            new_rate = jump / (s_next - s)
            if rate is not None and new_rate > SNAP_RATE * rate and jump > SNAP_MIN_JUMP * d:
                why, kind = (f"the equilibrium jumped by {jump / d:.2g} D in {step_text(s_next - s)}, "
                             f"{new_rate / rate:.0f}x the rate of the step before"), "branch"
        if why is not None:
            if not at_smallest:
                ds /= 2
                continue
            raise PathEnded(s, s_next, why, kind, trial if kind == "branch" else None, last)
        rate, x, s, last = new_rate, trial.positions, s_next, trial
        accepted.append((s, x))
        yield s, trial
        ds = min(full, ds * 2)  # back towards the full step after a refined one


def follow_load(engine, model, bond_stiffness: np.ndarray, steps: int, through_limits: bool = False) -> Equilibrium:
    """The equilibrium at the full load, reached along ``load_path`` from rest in ``steps``
    increments (its iterations: those of every step; ``route`` "followed"). Raises
    ``LimitLoadError`` with the last load fraction reached and the one that failed.

    ``through_limits``: where the path switches branch (``PathEnded.kind == "branch"``: past a
    limit point Newton converges on an equilibrium far from the last, the snap-through a dynamic
    relaxation such as FIRE takes too), go on from that equilibrium instead of ending there, up to
    ``MAX_SWITCHES`` times; ``route_note`` names each switch."""
    eq, iterations, origin, start, switches = None, 0, 0.0, None, []
    while True:
        try:
            for _, eq in load_path(engine, model, bond_stiffness, 1.0, steps, start=start, origin=origin):
                iterations += eq.iterations
            break
        except PathEnded as end:
            if not (through_limits and end.kind == "branch" and len(switches) < MAX_SWITCHES):
                message = limit_load_message(model, end.reached, end.failed, end.why)
                if switches:
                    message += f" (on the branch it switched to: {switch_text(model, switches)})"
                raise LimitLoadError(message, end.reached, end.failed) from None
            before = model.lattice.positions if end.at is None else end.at.positions
            eq = end.landed
            iterations += eq.iterations
            switches.append((end.reached, end.failed, _largest_move(eq.positions, before)))
            origin, start = end.failed, eq.positions
    eq.iterations, eq.route = iterations, "followed"
    if switches:
        eq.route_note = f"followed the load from rest in {steps} increments; {switch_text(model, switches)}"
    return eq


def switch_text(model, switches: list[tuple[float, float, float]]) -> str:
    """``switches`` ((reached, landed load fraction, largest move mm), ...) in words."""
    what = "snap-back" if model.displacement_controlled else "snap-through"
    return "; ".join(f"past a limit point between {lo:.4g} and {hi:.4g} of the load the path switched branch "
                     f"(a {what}: Newton converged on an equilibrium {move:.3g} mm away)" for lo, hi, move in switches)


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
                  fallback_steps: int = 8, check_strain: float | None = None,
                  through_limits: bool = False) -> Equilibrium:
    """An engine's equilibrium of one design at the full load.

    Warm (``cold`` False): from the engine's current state in one go. Cold: from the unloaded
    lattice, in ``steps`` increments. When one go fails or leaves the loading path and
    ``fallback`` is set, the load is followed from rest in ``fallback_steps`` increments, which
    either finds the equilibrium on the path or brackets the limit load (``LimitLoadError``).
    ``check_strain``: a cold solve in one go whose largest solid-bond strain exceeds it is not
    trusted to lie on the loading path and the load is followed as well; the result says so
    (``route``, ``route_note``). ``through_limits``: passed to ``follow_load``.
    """
    if cold and steps > 1:
        return follow_load(engine, model, bond_stiffness, steps, through_limits)
    start = model.lattice.positions if cold else None
    try:
        eq = engine.equilibrium_from(start, bond_stiffness, 1.0)
        why, first = beyond_strain_limit(model, bond_stiffness, eq), None
    except EquilibriumError as err:
        if not fallback:
            raise
        eq, why, first = None, str(err), err
    n = max(steps, fallback_steps)
    if why is None and cold and check_strain is not None:
        strain = largest_solid_strain(model, bond_stiffness, eq)
        if strain > check_strain:
            return _checked_on_path(engine, model, bond_stiffness, eq, strain, check_strain, n, through_limits)
    if why is None:
        return eq
    if not fallback:
        raise EquilibriumError(f"in the equilibrium found, {why}: the model is far outside small strains (its loading "
                               "path was not followed); lower the load, or stiffen the design (optimizer.f, optimizer.chi_min)")
    try:
        return follow_load(engine, model, bond_stiffness, n, through_limits)
    except LimitLoadError as err:
        head = f"{first}; with the load in {n} increments from rest: " if first and model.law.is_linear else ""
        raise LimitLoadError(head + str(err), err.reached, err.failed) from None


def _checked_on_path(engine, model, bond_stiffness: np.ndarray, direct: Equilibrium, strain: float, limit: float,
                     steps: int, through_limits: bool) -> Equilibrium:
    """The load followed from rest after a solve in one go (``direct``) that strained a solid bond
    by ``strain`` > ``limit``: the followed equilibrium, whose ``route_note`` says how it compares."""
    head = (f"the solve from rest strained a solid bond {100 * strain:.1f} %, beyond the {100 * limit:.0f} % up to "
            f"which it is taken to lie on the loading path")
    try:
        eq = follow_load(engine, model, bond_stiffness, steps, through_limits)
    except LimitLoadError as err:
        raise LimitLoadError(f"{head}; {err}", err.reached, err.failed) from None
    move = _largest_move(eq.positions, direct.positions)
    scale = max(_largest_move(eq.positions, model.lattice.positions), model.lattice.diameter)
    if move <= 1e-6 * scale:
        found = "it lies on the path (the load followed in increments ends there too)"
    else:
        found = (f"it lay off the path: the load followed in {steps} increments ends {move:.3g} mm away, at "
                 f"{100 * largest_solid_strain(model, bond_stiffness, eq):.1f} %, the equilibrium taken")
    eq.route_note = f"{head}; {found}" + (f"; {eq.route_note}" if eq.route_note else "")
    return eq
