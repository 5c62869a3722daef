"""The 0-1 design: grey chi thresholded to solid or void, at the target volume fraction or, for
a projected design, at the projection's threshold."""

from __future__ import annotations

import numpy as np

from deto_lammps.mechanics.model import SOLID_THRESHOLD
from deto_lammps.optim.goals import RESPONSES
from deto_lammps.optim.projection import project


def zero_one_design(chi: np.ndarray, volume_fraction: float, chi_min: float,
                    weights: np.ndarray | None = None) -> np.ndarray:
    """The round(f N) particles of largest chi become solid (chi = 1), the rest void (chi_min).

    Void keeps chi_min rather than 0 so every engine still sees a connected network (its bonds
    carry chi_min^2p k0, negligible). Ties are broken by particle index, deterministically.
    ``weights``: the particles of the whole each particle stands for (``Problem.volume_weights``;
    None: 1 each); solid are then those of largest chi while they hold at most round(f N)
    particles of the whole (a half model's mirror pair is solid or void together, so the whole
    may hold one particle fewer than round(f N); all 1, exactly the round(f N) of largest chi).
    """
    order = np.lexsort((np.arange(len(chi)), -chi))
    out = np.full(len(chi), chi_min)
    if weights is None:
        out[order[:int(round(volume_fraction * len(chi)))]] = 1.0
        return out
    n_solid = int(round(volume_fraction * weights.sum()))
    out[order[np.cumsum(weights[order]) <= n_solid]] = 1.0
    return out


def fraction_differing(a: np.ndarray, b: np.ndarray, threshold: float = SOLID_THRESHOLD) -> float:
    """Share of particles whose solid/void state (chi >= threshold) differs between two designs."""
    return float(np.mean((a >= threshold) != (b >= threshold)))


def projected_threshold(beta: float, eta: float, chi_min: float) -> float:
    """The physical chi of a projected design at which its filtered chi~ is eta: the design
    that projection tends to as beta grows is solid where chi~ >= eta, so its 0-1 design is
    solid where chi >= this (chi_min + (1 - chi_min) / 2 at eta = 0.5, at every beta)."""
    return float(project(np.array([eta]), beta, eta, chi_min)[0])


def zero_one_of(problem, chi: np.ndarray, threshold: float | None = None) -> np.ndarray:
    """A problem's 0-1 design, the passive solid solid and the passive void void. ``threshold``
    None: the round(f N) particles of largest chi solid (``zero_one_design``); a number: the
    particles with chi >= threshold solid, however many (a projected design,
    ``projected_threshold``: a count would cut the particles of its thin members that stand
    just above the threshold, or keep some below it)."""
    ranked = np.where(problem.passive_solid, 2.0, np.where(problem.passive_void, -1.0, chi))
    if threshold is None:
        out = zero_one_design(ranked, problem.volume_fraction, problem.chi_min, problem.volume_weights)
    else:
        out = np.where(ranked >= threshold, 1.0, problem.chi_min)
    out[problem.passive_solid], out[problem.passive_void] = 1.0, problem.chi_min
    return out


KEPT_AT_LEAST = 0.8
"""The share of the continuous design's objective below which a run warns that its 0-1 design
does not keep its function (``zero_one_kept``)."""


def zero_one_kept(case, objective: float | None, objective_01: float | None, beta: float | None = None) -> dict | None:
    """summary.json's ``zero_one``: ``kept``, the share of the continuous design's objective that
    its 0-1 design keeps, and ``warning``, what to change when it is below KEPT_AT_LEAST (else
    None). Where the goal drives the value away from 0 (a mechanism's output: minimised and
    negative, or maximised and positive) kept is value_01 / value; where it drives it towards 0
    (a deflection made small) value / value_01, so that below 1 is worse either way; a value of the
    other sign gives a negative kept. None for a compliance objective (thresholding a stiff design
    keeps it stiff; c_01 says how stiff) and where either value is missing (no 0-1 evaluation, or
    it failed: ``error_01`` says why) or is 0. ``beta``: the projection's beta the final design
    was evaluated at, so that the advice for a design that already reached ``optimizer.beta_max``
    is not to raise it to where it is."""
    if RESPONSES[case.objective.kind].thresholding_keeps or objective is None or objective_01 is None:
        return None
    if not (np.isfinite(objective) and np.isfinite(objective_01)) or objective == 0 or objective_01 == 0:
        return None
    away_from_zero = (objective < 0) == (case.objective.goal == "minimize")
    kept = float(objective_01 / objective if away_from_zero else objective / objective_01)
    if kept >= KEPT_AT_LEAST:
        return {"kept": kept, "warning": None}
    opt = case.optimizer
    if not opt.projection:
        change = ("project it to black and white with beta continuation: optimizer.filter = \"density\", "
                  "optimizer.projection = true, optimizer.beta_every = 25 (and optimizer.beta_max = 32 or more)")
    elif beta is None or beta < opt.beta_max:
        change = (f"raise optimizer.beta_max (now {opt.beta_max:g}; cases/gripper.toml needs 256) so that the "
                  "projected design ends black and white")
    else:  # measured: cases/gripper.toml at beta 256 keeps 0.998 at solver.accuracy = "balanced", 0.03 at "fast"
        change = (f"the design ended at optimizer.beta_max = {opt.beta_max:g} with those particles still at the "
                  "projection's threshold, where no 0-1 design keeps them, and the design's path decides that: "
                  "run it again at a stricter solver.accuracy, or with another optimizer.rmin or a larger "
                  "optimizer.beta_max")
    unit = RESPONSES[case.objective.kind].unit
    unit = "" if unit == "1" else f" {unit}"
    warning = (f"the 0-1 design keeps {kept:.2f} of the continuous design's {case.objective.kind} "
               f"({objective_01:.4g} against {objective:.4g}{unit}; less than {KEPT_AT_LEAST:g}): the grey particles "
               f"that carry its function (a mechanism's hinges) are cut by thresholding; {change} "
               "(docs/guides/objectives.md)")
    return {"kept": kept, "warning": warning}
