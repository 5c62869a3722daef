"""How far each reported figure may be from the exact one: error estimates by the dual-weighted
residual, and the refinement of an equilibrium until its objective's estimate meets a target.

An engine's equilibrium x_h leaves an out-of-balance force r = dPi/dx(x_h) on the free
components (kN; FIRE stops at |r| <= ftol max|F|). To first order its distance from the exact
equilibrium x* is e = x_h - x* = K_T^-1 r (``Engine.error_step``), so

* an output J = l . u (a mean displacement, a reaction) is off by l . e = lambda . r with
  K_T lambda = l: the adjoint the sensitivities solve, dotted with the residual (K_T is
  symmetric, so one solve with r serves every output at once);
* c, the complementary energy F . u - U_tot - the springs' energy, is -Pi(u): stationary at
  equilibrium, so its adjoint vanishes and its error is second order,
  c(x_h) - c(x*) = -(Pi(x_h) - Pi(x*)) = -1/2 e . K_T e = -1/2 r . e (never positive: a
  minimiser's c is low). (For c = F . u / 2, the linear work form, the adjoint would be u / 2
  and the error the first-order u . r / 2, far larger on void-dominated designs.)

Where particles are void, bonds of chi_min^2p k0 turn a residual of 1e-7 kN into displacements
of 0.1 mm (the inverter's 0-1 design: 50 % on its output), which is why a force tolerance alone
says little about an output. The estimates are relative, |error| / |value|; a figure that is
exactly 0 has none (NaN). Lengths mm, forces kN, energies J.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from deto_lammps.mechanics.reactions import support_reactions
from deto_lammps.solvers import Equilibrium, EquilibriumError
from deto_lammps.solvers.assembly import factorisation_seconds
from deto_lammps.solvers.newton import NewtonRules, newton

ACCURATE = 1e-5
"""The estimated relative error the final design's figures and the 0-1 evaluation are refined to."""
FRESH_SECONDS = 0.5
"""A design iteration's estimate factorises its own tangent where that is estimated to take at
most this long (``assembly.factorisation_seconds``); larger models solve with the factorisation
the engine holds (the predictor's chord), or go without an estimate."""
ONE_OFF_SECONDS = 120.0
"""The same for the final and the 0-1 figures, estimated once per run."""
INDEFINITE = 1e-9
"""r . e below -INDEFINITE |r| |e| marks a state whose tangent is indefinite along the step (not
round-off): FIRE stopped within its force tolerance on a saddle or a ridge (seen on a 3D 0-1
design at the fast preset: estimate 6e-6, the stable equilibrium's c 0.54 away)."""
UNBOUNDED = 1.0
"""The relative estimate written where the first-order estimate says nothing (``Errors.indefinite``):
as large as the figure itself, so that a refinement goes on and a reader does not trust it."""
REFINE_SECONDS = 5.0
"""A design iteration whose estimate stays above its target after the chord steps is refined by
Newton rounds (``refine``) where a factorisation of the tangent is estimated at most this long;
larger models keep what the chord steps reached."""
POINT_SECONDS = 5.0
"""The same for each point of a load-displacement curve (``apps.curves``; 20 points by default);
larger models solve with the factorisation the curve's engine holds, or go without an estimate."""
REFINE_ROUNDS = 6
"""Rounds at most to meet ``ACCURATE``: each ``NEWTON_STEPS`` Newton steps, then the engine's minimiser."""
NEWTON_STEPS = 3


@dataclass
class Errors:
    """The estimated absolute errors (reported - exact, first order) of one design's figures:
    ``c`` (J), ``c_cases`` per load case (J), ``objective`` and ``constraints`` (their own
    units), ``reactions`` per load case (S, dim) kN; and their ``values`` to make them relative."""

    c: float
    c_cases: list[float]
    objective: float
    constraints: list[float]
    reactions: list[np.ndarray] = field(default_factory=list)
    values: dict = field(default_factory=dict)
    steps: list | None = None
    """Per load case the ``(r, e)`` of ``Engine.error_step`` they came from."""
    indefinite: bool = False
    """Whether some load case's r . e < 0: the tangent is indefinite along the step, so the state
    is not near a stable equilibrium and the first-order estimates say nothing (``UNBOUNDED``)."""

    def relative(self) -> dict:
        """summary.json's ``error_estimates``: each |error| / |value| (``UNBOUNDED`` for every
        figure but the volume where ``indefinite``)."""
        v = self.values
        bound = (lambda e, value: UNBOUNDED if e != 0.0 else 0.0) if self.indefinite else _relative
        return {"c": bound(self.c, v["c"]),
                "c_cases": [bound(e, c) for e, c in zip(self.c_cases, v["c_cases"])],
                "objective": bound(self.objective, v["objective"]),
                "constraints": [bound(e, c) for e, c in zip(self.constraints, v["constraints"])],
                "reactions": [[_relative(float(np.linalg.norm(e)), float(np.linalg.norm(r)))
                               for e, r in zip(err, value)] for err, value in zip(self.reactions, v["reactions"])]}


def relative(error: float, value: float) -> float:
    """|error| / |value|: 0 where the error is 0, NaN where either is not finite or the value is 0."""
    return _relative(error, value)


def _relative(error: float, value: float) -> float:
    if not (np.isfinite(error) and np.isfinite(value)):
        return float("nan")
    if error == 0.0:
        return 0.0
    return abs(error) / abs(value) if value != 0.0 else float("nan")


def affordable(problem, seconds: float) -> bool:
    """Whether a fresh factorisation of the problem's tangent is estimated to take <= ``seconds``."""
    lattice = problem.lattice
    return factorisation_seconds(lattice.dim * lattice.n_particles, lattice.dim) <= seconds


def steps_of(problem, engines, evaluation, fresh: bool) -> list | None:
    """Per load case ``Engine.error_step`` of the evaluation's equilibria (fresh factorisations,
    or the engines' held ones), or None where any load case has none."""
    steps = []
    for model, engine, eq in zip(problem.models, engines, evaluation.equilibria):
        step = engine.error_step(model.bond_stiffness(evaluation.chi), eq, held=not fresh)
        if step is None:
            return None
        steps.append(step)
    return steps


def corrected(model, bond_stiffness: np.ndarray, eq: Equilibrium, step: np.ndarray) -> Equilibrium:
    """``eq`` moved by -``step`` (one Newton step), its elongations recomputed."""
    positions = eq.positions - step
    if eq.small_displacement:
        lattice = model.lattice
        from deto_lammps.mechanics.network import displacement_differences

        direction = lattice.bond_vectors / lattice.diameter
        du = displacement_differences(positions - lattice.positions, lattice.bonds, lattice.mirrors)
        elongation = np.einsum("mi,mi->m", direction, du)
    else:
        from deto_lammps.mechanics.potential import Potential

        elongation = Potential(model).geometry(positions, check=False).elongation
    return replace(eq, positions=positions, elongation=elongation)


def errors_of(problem, goals, evaluation, steps, n_supports: int, values: dict) -> Errors:
    """The first-order errors of an evaluation's figures from its ``steps`` (``steps_of``);
    ``values``: the reported figures (c, c_cases, objective, constraints)."""
    chi = evaluation.chi
    dc_cases = [problem.reported_figure(-0.5 * float(np.sum(r * e))) for r, e in steps]
    indefinite = any(float(np.sum(r * e)) < -INDEFINITE * float(np.linalg.norm(r) * np.linalg.norm(e)) for r, e in steps)
    dc = float(np.dot(problem.weights, dc_cases))
    reactions, reaction_values = [], []
    for model, eq, (_, e) in zip(problem.models, evaluation.equilibria, steps):
        k = model.bond_stiffness(chi)
        now = support_reactions(model, k, eq, n_supports)
        reactions.append(now - support_reactions(model, k, corrected(model, k, eq, e), n_supports))
        reaction_values.append(now)

    def response_error(response) -> float:
        return response.first_order_error(problem, evaluation, steps, dc, dc_cases)

    return Errors(dc, dc_cases, response_error(goals.objective), [response_error(c) for c in goals.constraints],
                  reactions, values | {"reactions": reaction_values}, list(steps), indefinite)


def estimate(problem, goals, engines, evaluation, objective: float, constraints, n_supports: int,
             fresh: bool = True) -> Errors | None:
    """``errors_of`` an evaluation, solving with fresh factorisations (``fresh``) or the engines'
    held ones; None where there is no solve."""
    steps = steps_of(problem, engines, evaluation, fresh)
    if steps is None:
        return None
    values = {"c": evaluation.c, "c_cases": list(evaluation.c_cases), "objective": objective,
              "constraints": list(constraints)}
    return errors_of(problem, goals, evaluation, steps, n_supports, values)


def objective_error(errors: Errors | None) -> float:
    """The larger relative estimate of the objective and of c (what a refinement aims below)."""
    if errors is None:
        return float("nan")
    rel = errors.relative()
    return max((v for v in (rel["objective"], rel["c"]) if np.isfinite(v)), default=0.0)


@dataclass
class Refinement:
    """What ``refine`` did: Newton rounds taken and the relative estimate reached."""

    rounds: int = 0
    reached: float = float("nan")
    equilibria: tuple = ()


def refine(problem, engines, chi: np.ndarray, equilibria, measure, target: float = ACCURATE) -> Refinement:
    """Newton steps on each load case's equilibrium (the exact tangent, from the current state),
    then the engine's own miniser from there, until ``measure(equilibria)`` (the relative
    estimate, ``objective_error``) is <= ``target`` or ``REFINE_ROUNDS`` are spent. Each round
    keeps the better of the Newton state and the minimiser's (FIRE may leave void particles
    where the Newton steps had them better); it ends where neither improves: what the engine
    can reach."""
    out = Refinement(equilibria=tuple(equilibria))
    out.reached = measure(out.equilibria)
    while out.rounds < REFINE_ROUNDS and np.isfinite(out.reached) and out.reached > target:
        stepped, settled = [], []
        for l, (model, engine, eq) in enumerate(zip(problem.models, engines, out.equilibria)):
            if eq.small_displacement:  # a linear solve is as exact as it gets
                stepped.append(eq)
                settled.append(eq)
                continue
            k = model.bond_stiffness(chi)
            potential, _, solver = engine.exact_tangent()
            done = newton(potential, eq.positions, k, 1.0,
                          NewtonRules(tolerance=0.0, max_iterations=NEWTON_STEPS, chord_contraction=None), solver)
            geometry = potential.geometry(done.state.positions, k, check=False)
            stepped.append(replace(eq, positions=done.state.positions, elongation=geometry.elongation,
                                   residual=done.residual))
            try:
                settled.append(engine.equilibrium_from(done.state.positions, k, 1.0))
            except EquilibriumError:
                settled.append(stepped[-1])
        out.rounds += 1
        best = min(((measure(c), c) for c in (tuple(settled), tuple(stepped))), key=lambda pair: pair[0])
        if not best[0] < out.reached:  # no progress: what the engine can reach
            break
        out.reached, out.equilibria = best
    return out


CHORD_STEPS = 3
"""Chord steps at most (x - e on the factorisation the run holds) before a design iteration's
equilibrium is refined by ``refine``."""


@dataclass
class Settled:
    """What ``settle`` did to one design iteration's equilibria: the estimate as the engines
    found them (``found``) and as reported (``reached``), both relative (``objective_error``),
    the chord steps and ``refine`` rounds taken, and whether ``reached`` meets ``target``."""

    found: float
    reached: float
    target: float
    chord_steps: int = 0
    rounds: int = 0

    @property
    def steps(self) -> int:
        """Refinement steps taken: chord steps plus Newton rounds (0: the equilibria met the target)."""
        return self.chord_steps + self.rounds

    @property
    def met(self) -> bool:
        return not self.reached > self.target


def settle(problem, goals, engines, evaluation, n_supports: int, target: float, fresh: bool,
           newton_rounds: bool = True):
    """A design iteration's evaluation with its estimated relative error (``objective_error``) at
    most ``target``: ``(evaluation, errors, Settled)``. The estimate solves with the factorisation
    the engines hold (two triangular solves per load case), else with a fresh one where ``fresh``
    (a cheap factorisation, ``FRESH_SECONDS``); without either it goes unchecked (errors None).
    Above the target: up to ``CHORD_STEPS`` chord steps x - e on the same factorisation (each
    re-estimated, kept while it lowers the estimate), then, with ``newton_rounds`` (a model cheap
    to factorise, ``REFINE_SECONDS``), ``refine`` (Newton steps on the exact tangent, then the
    engine's minimiser) down to the target or what the engine can reach; the engines then start
    their next solve from the equilibria kept."""
    from deto_lammps.optim.loop import evaluation_from

    chi = evaluation.chi

    def estimated(ev):
        objective = goals.objective.value(problem, ev)
        constraints = [c.value(problem, ev) for c in goals.constraints]
        errors = estimate(problem, goals, engines, ev, objective, constraints, n_supports, fresh=False)
        if errors is None and fresh:
            errors = estimate(problem, goals, engines, ev, objective, constraints, n_supports, fresh=True)
        return errors

    agreed = engines[0].any_rank  # under MPI every rank takes the same branch (collective solves follow)
    errors = estimated(evaluation)
    found = objective_error(errors)
    out = Settled(found, found, target)
    if not agreed(not out.met and bool(np.isfinite(found))):  # NaN: nothing to estimate with, nothing to refine on
        return evaluation, errors, out
    while out.chord_steps < CHORD_STEPS and agreed(not out.met):
        eqs = []
        for model, eq, (_, e) in zip(problem.models, evaluation.equilibria, errors.steps):
            eqs.append(eq if eq.small_displacement else corrected(model, model.bond_stiffness(chi), eq, e))
        trial = evaluation_from(problem, chi, eqs, evaluation.seconds)
        trial_errors = estimated(trial)
        reached = objective_error(trial_errors)
        if agreed(not reached < out.reached):  # the held factorisation no longer contracts: Newton's turn
            break
        out.chord_steps += 1
        evaluation, errors, out.reached = _with_residuals(trial, trial_errors), trial_errors, reached
    if agreed(not out.met) and newton_rounds:
        seen: dict[int, tuple] = {}

        def measure(eqs) -> float:
            ev = evaluation_from(problem, chi, eqs, evaluation.seconds)
            seen[id(eqs)] = (ev, estimated(ev))
            return objective_error(seen[id(eqs)][1])

        first = tuple(evaluation.equilibria)
        seen[id(first)] = (evaluation, errors)
        done = refine(problem, engines, chi, first, measure, target)
        out.rounds = done.rounds
        if done.reached < out.reached:
            evaluation, errors = seen[id(done.equilibria)]
            evaluation, out.reached = _with_residuals(evaluation, errors), done.reached
    for engine, eq in zip(engines, evaluation.equilibria):
        engine.set_positions(eq.positions)
    return evaluation, errors, out


def _with_residuals(evaluation, errors):
    """The evaluation with each equilibrium's ``residual`` the norm of the r its estimate found (kN)."""
    if errors is None or errors.steps is None:
        return evaluation
    eqs = tuple(replace(eq, residual=float(np.linalg.norm(r))) for eq, (r, _) in zip(evaluation.equilibria, errors.steps))
    return replace(evaluation, equilibria=eqs)
