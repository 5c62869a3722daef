"""Optimality-criteria update of Eq. 5 with the volume constraint of Eq. 10."""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq


def oc_update(
    chi: np.ndarray,
    dc: np.ndarray,
    volume_fraction: float,
    chi_min: float,
    move: float,
    damping: float = 0.5,
    weights: np.ndarray | None = None,
    floor: float = 0.0,
    volume_of=None,
) -> np.ndarray:
    """chi_new = chi (-dc / lambda)^damping, within chi +- move and [chi_min, 1], with lambda
    chosen so that sum chi_new = f N (``weights``: sum w chi_new = f sum w, the particles of
    the whole a half model's particle stands for; ``dc`` then per particle of the whole; all 1
    or None: the plain sum chi_new).

    sum chi_new is continuous and non-increasing in lambda, so a bracketing root finder on
    log(lambda) converges; the bracket is exact: at lambda_lo every particle sits at its upper
    bound, at lambda_hi at its lower one.

    ``floor``: the least drive, max(floor, -dc) (a mechanism's sensitivities change sign; the
    classic mechanism OC uses 1e-10). ``volume_of(chi_new)``: the volume the target is met on
    when it is not sum w chi_new (the density filter's, of the filtered design), non-decreasing
    in every chi_new.
    """
    w = np.ones(len(chi)) if weights is None else np.asarray(weights, dtype=float)
    plain = weights is None or bool(np.all(w == 1.0))  # sum chi_new: a whole model's bits, not a dot product's
    target = volume_fraction * w.sum()
    lower = np.maximum(chi_min, chi - move)
    upper = np.minimum(1.0, chi + move)
    volume = (lambda c: np.dot(w, c)) if volume_of is None else volume_of
    if target <= volume(lower):
        return lower
    if target >= volume(upper):
        return upper
    drive = np.maximum(-dc, floor)
    if not np.any(drive > 0):
        raise ValueError("all sensitivities are zero: no bond carries load")
    # B_i = (-dc_i/lambda)^damping scales chi_i; these lambdas put every particle on a bound.
    # In logarithms: (chi / chi_min)^(1 / damping) overflows a double for chi_min = 1e-9 and
    # damping below 0.03, and the drive may span hundreds of decades (void bonds hold chi_min^2p k0).
    active = drive > 0
    log_drive = np.log(drive[active])
    log_chi = np.log(chi[active])
    lo = float(np.min(log_drive + (log_chi - np.log(upper[active])) / damping)) - 1.0
    hi = float(np.max(log_drive + (log_chi - np.log(lower[active])) / damping)) + 1.0
    log_drive_all = np.full(len(chi), -np.inf)
    log_drive_all[active] = log_drive

    def candidate(log_lambda: float) -> np.ndarray:
        with np.errstate(over="ignore"):  # an overflow lands on the upper bound, as it should
            return np.clip(chi * np.exp(damping * (log_drive_all - log_lambda)), lower, upper)

    def excess(log_lambda: float) -> float:
        chi_new = candidate(log_lambda)
        if volume_of is not None:
            return float(volume_of(chi_new) - target)
        return float((chi_new.sum() if plain else np.dot(w, chi_new)) - target)

    if excess(lo) <= 0:
        # Particles with zero sensitivity sit on their lower bound and the rest cannot make up
        # the volume within the move limit: take the largest volume reachable this step.
        return candidate(lo)
    log_lambda = brentq(excess, lo, hi, xtol=1e-14, rtol=4 * np.finfo(float).eps, maxiter=500)
    return candidate(log_lambda)


CYCLE_WINDOW = 10


def period_two_cycle(c: list[float], change: list[float], move: float, window: int = CYCLE_WINDOW) -> bool:
    """Whether the last ``window`` designs alternate between two states: c goes up and down every
    iteration and comes back within 1 % of its value two iterations before, while the update
    stays at the move limit (max |dchi| >= move / 2), so that the stop rule is never met.

    With p = 2 and damping 0.5, cantilevers, displacement-controlled and multi-load cases fall
    into such a cycle; damping 0.3 converges them, to a lower c (docs/developer/design-notes.md,
    *OC damping and period-2 cycles*). A damped
    oscillation whose steps shrink (max |dchi| falling towards tol) is not a cycle.
    """
    if len(c) <= window or len(change) < window:
        return False
    recent = np.asarray(c[-(window + 1):], dtype=float)
    steps = np.diff(recent)
    alternating = bool(np.all(steps[1:] * steps[:-1] < 0))
    returning = float(np.max(np.abs(recent[2:] - recent[:-2]))) <= 1e-2 * float(np.max(np.abs(recent)))
    at_limit = float(np.min(change[-window:])) >= 0.5 * move
    return alternating and returning and at_limit


def oc_step(problem, chi: np.ndarray, dc: np.ndarray, move: float, damping: float, floor: float = 0.0,
            physical=None, volume_fraction: float | None = None) -> np.ndarray:
    """The OC step (Eq. 5) on a problem's design particles (``Problem.design``); the passive ones
    keep their value, and the design ones share the volume the passive ones leave.
    ``physical(x)``: the particles' chi of design variables x when they differ (density filter),
    whose volume then meets the target. ``volume_fraction``: the volume constraint's limit (the
    loop's ``Goals.limits``; by default the problem's)."""
    design = problem.design
    out = chi.copy()
    weights = problem.volume_weights[design]
    volume_of = None
    if physical is not None:
        trial = chi.copy()

        def volume_of(x_design):
            trial[design] = x_design
            return float(physical(trial)[design].sum())

    out[design] = oc_update(chi[design], dc[design], problem.design_volume_fraction(volume_fraction), problem.chi_min, move, damping,
                            weights, floor, volume_of)
    return out
