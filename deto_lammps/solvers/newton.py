"""Newton and chord steps on a model's total potential (``mechanics.potential``): the one
routine the Newton engine and the predictor run, under one set of rules (``NewtonRules``).

A step solves K du = -dPi/dx on the free components with a tangent stiffness K:

* a *chord step* reuses the last factorised tangent (``Chord``: possibly of an earlier state or
  design; two triangular solves instead of a factorisation). It is taken whole, and only where
  it lowers the potential (``sufficient_decrease``), moves no component more than ``max_move``
  and shrinks the residual to at most ``chord_contraction`` of what it was; a refused one drops
  the factorisation, and a *Newton step* on a fresh one follows at the same state. After
  ``chord_refresh`` steps on one factorisation the next is fresh.
* a *Newton step* factorises the tangent at the current state (its positive semi-definite part
  where the tangent's step is unusable: singular, not a descent direction, or, without a line
  search, not lowering the potential). With ``line_search`` it is halved until the potential
  falls enough (backtracking); without, it is taken whole within ``max_move`` or refused.

Convergence is judged on the true residual |dPi/dx| <= ``tolerance``. The linear algebra is a
*tangent solver* (``factor(K) -> factors``, ``factors.solve(b, chord)``; ``solvers.tangent``):
the LU by default, the predictor's ``solver.predictor_solver`` through its solver. Lengths mm, forces kN, energies J.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from deto_lammps.mechanics.potential import OutOfRange, Potential, State
from deto_lammps.numerics import TINY
from deto_lammps.runtime.interrupts import HARD, RunInterrupted
from deto_lammps.solvers.tangent import LuSolver

LOAD_FLOOR = TINY
"""The least load fraction that scales a force tolerance: at load 0 a tolerance of 0 would ask
for an exactly vanishing residual."""
STALL_LIMIT = 15
"""Newton iterations without halving the residual after which a load-path step gives up: near a
limit point Newton creeps."""
STALLS_BEFORE_FLOOR = 5
"""Iterations without halving the residual after which a residual below ``stall_floor`` is accepted."""
SMALLEST_STEP = 1e-12
"""The line search's shortest step, as a fraction of the Newton step."""


@dataclass(frozen=True)
class NewtonRules:
    """When a step is taken and when the iteration ends."""

    tolerance: float
    """Residual |dPi/dx| on the free components that counts as equilibrium, kN."""
    max_iterations: int = 100
    """Steps at most."""
    line_search: bool = True
    """Backtrack a Newton step by halving; without, take it whole or refuse it."""
    sufficient_decrease: float = 1e-4
    """Armijo's constant: a step t du must lower the potential by this fraction of t du . grad
    (within ``energy_round_off`` of its magnitude)."""
    energy_round_off: float = 1e-14
    max_move: float = np.inf
    """The largest move of one component in a step taken whole (a chord step, or a Newton step
    without a line search), mm."""
    chord_contraction: float | None = 0.1
    """A chord step must leave at most this fraction of the residual; None: no chord steps."""
    chord_refresh: int | None = None
    """Steps on one factorisation before a fresh one (None: while they qualify)."""
    stall_limit: int | None = None
    """Iterations without halving the residual after which the iteration ends, not converged."""
    stall_floor: float = 0.0
    """A residual accepted after ``STALLS_BEFORE_FLOOR`` such iterations (a round-off floor), kN."""


@dataclass
class Chord:
    """The factorised tangent chord steps reuse, kept between solves (engine-held)."""

    factors: object | None = None
    basis: tuple | None = None
    """(positions (N, dim) mm, stiffness (M,) kN/mm) it was factorised at."""
    geometric: bool = True
    """Whether it is the whole tangent (else its positive semi-definite part)."""
    age: int = 0
    """Steps taken on it."""
    on_drop: object | None = None
    """Called after ``drop`` (the predictor's PETSc: destroy the dropped hierarchy before the next
    tangent is assembled beside it)."""

    def drop(self) -> None:
        self.factors, self.basis, self.age = None, None, 0
        if self.on_drop is not None:
            self.on_drop()


@dataclass
class NewtonResult:
    state: State
    """The last state reached (the start where no step was taken)."""
    iterations: int
    residual: float
    converged: bool
    why: str = ""
    """Why the iteration ended unconverged."""
    steps: int = 0
    """Steps taken (chord and Newton)."""
    chord_steps: int = 0
    factorizations: int = 0
    solves: int = 0
    """Solves of a Newton step (fresh factors)."""


@dataclass
class _Run:
    """One ``newton`` call's context."""

    potential: Potential
    k: np.ndarray
    load: float
    solver: object
    rules: NewtonRules
    chord: Chord | None
    result: NewtonResult | None = None
    free: np.ndarray = field(init=False)

    def __post_init__(self):
        self.free = self.potential.free

    def trial(self, state: State, du: np.ndarray, t: float = 1.0) -> State | None:
        x = state.positions.ravel().copy()
        x[self.free] += t * du
        try:
            return self.potential.state(x.reshape(state.positions.shape), self.k, self.load)
        except OutOfRange:
            return None

    def lowers(self, state: State, trial: State | None, slope: float, t: float = 1.0) -> bool:
        """Armijo: the trial's potential at most state's + c t slope (slope = du . grad < 0)."""
        rules = self.rules
        return trial is not None and trial.energy <= (state.energy + rules.sufficient_decrease * t * slope
                                                      + rules.energy_round_off * abs(state.energy))

    def whole(self, state: State, du: np.ndarray, g: np.ndarray, contraction: float | None) -> State | None:
        """The step ``du`` taken whole, where it is a finite descent within ``max_move`` that
        lowers the potential (and leaves at most ``contraction`` of the residual)."""
        if not (np.all(np.isfinite(du)) and du @ g < 0 and float(np.abs(du).max(initial=0.0)) <= self.rules.max_move):
            return None
        trial = self.trial(state, du)
        if not self.lowers(state, trial, float(du @ g)):
            return None
        if contraction is not None and self.potential.residual(trial) > contraction * float(np.linalg.norm(g)):
            return None
        return trial

    def chord_step(self, state: State, g: np.ndarray) -> State | None:
        chord = self.chord
        chord.age += 1
        try:
            du = chord.factors.solve(-g, chord=True)
        except RuntimeError:
            return None
        return self.whole(state, du, g, self.rules.chord_contraction)

    def newton_step(self, state: State, g: np.ndarray) -> State | None:
        """A step on the tangent factorised at ``state`` (its PSD part where that one's is
        unusable); None where neither gives one."""
        local = self.potential.local(state.geometry)
        state.geometry = None  # the whole arrays are not held beside the factorisation
        for geometric in (True, False):
            matrix = self.potential.tangent_of(local, geometric)
            try:
                factors = self.solver.factor(matrix)
                del matrix
                self.result.factorizations += 1
                du = factors.solve(-g)
            except RuntimeError:
                continue
            self.result.solves += 1
            nxt = self.searched(state, du, g) if self.rules.line_search else self.whole(state, du, g, None)
            if nxt is not None:
                if self.chord is not None and nxt is not state:
                    self.chord.factors, self.chord.geometric, self.chord.age = factors, geometric, 1
                    self.chord.basis = (state.positions.copy(), self.k.copy())
                return nxt
        return None

    def searched(self, state: State, du: np.ndarray, g: np.ndarray) -> State | None:
        """Backtracking along a finite descent direction ``du`` to sufficient decrease."""
        if not (np.all(np.isfinite(du)) and du @ g < 0):
            return None
        slope, t = float(du @ g), 1.0
        while t >= SMALLEST_STEP:
            trial = self.trial(state, du, t)
            if self.lowers(state, trial, slope, t):
                return trial
            t *= 0.5
        self.result.why = "Newton line search failed: the load may exceed what the bonds can carry"
        return state  # no step: the caller ends here


def newton(potential: Potential, x0: np.ndarray, k: np.ndarray, load: float, rules: NewtonRules,
           solver=None, chord: Chord | None = None, stops=None) -> NewtonResult:
    """Steps from positions ``x0`` (N, dim) mm towards the equilibrium of ``potential`` with
    bond stiffness ``k`` (M,) kN/mm under ``load`` x the dead loads, by ``rules``; ``solver``
    the tangent solver (default ``LuSolver``), ``chord`` the factorisation kept between calls
    (None: none, and no chord steps). Raises ``OutOfRange`` where the potential is undefined at
    ``x0``, ``RunInterrupted`` on a hard stop request."""
    run = _Run(potential, k, load, solver or LuSolver(), rules, chord)
    state = potential.state(x0, k, load)
    run.result = result = NewtonResult(state, 0, np.inf, False)
    best, stalled = np.inf, 0
    for it in range(rules.max_iterations + 1):
        if stops is not None and stops.requested(HARD):
            raise RunInterrupted(stops.signum, immediate=True)
        result.state, result.iterations = state, it
        result.residual = residual = potential.residual(state)
        if residual <= rules.tolerance:
            result.converged = True
            return result
        # ill-conditioned designs (stiffness ratios ~1e12, mechanisms held by void bonds) hit a
        # round-off floor above the tolerance
        stalled = stalled + 1 if residual > 0.5 * best else 0
        best = min(best, residual)
        if stalled >= STALLS_BEFORE_FLOOR and residual <= rules.stall_floor:
            result.converged = True
            return result
        if rules.stall_limit is not None and stalled >= rules.stall_limit:
            result.why = (f"Newton stalled at |f| = {residual:.3g} kN after {it} iterations (no halving of the "
                          f"residual in {rules.stall_limit}): no equilibrium near this state")
            return result
        if it == rules.max_iterations:
            break
        g = state.gradient.ravel()[run.free]
        nxt = None
        if chord is not None and rules.chord_refresh is not None and chord.age >= rules.chord_refresh:
            chord.drop()  # due for a fresh one: not held beside it
        if chord is not None and rules.chord_contraction is not None and chord.factors is not None:
            nxt = run.chord_step(state, g)
            if nxt is None:
                chord.drop()
            else:
                result.chord_steps += 1
        if nxt is None:
            if state.geometry is None:  # dropped by an earlier step's factorisation attempt
                state = potential.state(state.positions, k, load)
            nxt = run.newton_step(state, g)
        if nxt is None or nxt is state:
            result.why = result.why or "Newton found no descent direction: the structure is unstable under this load"
            return result
        state = nxt
        result.steps += 1
    result.why = (f"Newton did not reach |f| <= {rules.tolerance:.3g} kN in {rules.max_iterations} iterations "
                  f"(|f| = {result.residual:.3g} kN)")
    return result


def refactor(potential: Potential, x: np.ndarray, k: np.ndarray, solver, chord: Chord, geometric: bool = True) -> bool:
    """Factorise the tangent at ``x`` (``geometric``: the whole one, else its PSD part; the PSD
    part also where the whole is singular) into ``chord``, as a checkpoint's chord state was."""
    local = potential.local(potential.geometry(x, k))
    for g in (True, False) if geometric else (False,):
        try:
            chord.factors = solver.factor(potential.tangent_of(local, g))
        except RuntimeError:
            continue
        chord.basis, chord.geometric, chord.age = (x.copy(), k.copy()), g, 0
        return True
    chord.drop()
    return False
