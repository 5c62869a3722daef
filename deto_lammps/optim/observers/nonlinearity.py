"""How far the final design and its 0-1 design are from their small-displacement selves:
summary.json's ``nonlinearity``, and a warning where a design softens under its load (buckles).

For harmonic bonds under dead loads, c of a design's equilibrium against c_linear of the same
design at small displacements (K u = F with K the stiffness at rest, c = F . u / 2;
``Engine.linear_compliance``). The shipped cases' designs, continuous and 0-1, stay within
1.5 % of it. A design well above it softens under its own load: a compressed member buckles or is
close to it (a column loaded to 0.1 kN beside 0.01 kN across: 1.36 x). Past buckling a design has
several equilibria; the figure reported is the one the solver reached from where it started (a 0-1
design: from the continuous design's equilibrium), and its error estimate (``optim.accuracy``)
measures only how far the reported state is from *that* equilibrium. Seen on a small 3D
cantilever: its 0-1 design at 2.1 x, and three equilibria to 1e-11 kN with c 0.00687, 0.00693 and
0.00714 J. A design below it stiffens (tension, large rotations); that is reported, not warned of.
"""

from __future__ import annotations

import numpy as np

from deto_lammps.optim import accuracy
from deto_lammps.optim.observers.protocol import FinalDesign, Observer, RunState

SOFTENING = 0.1
"""c above (1 + SOFTENING) x the small-displacement c warns (docs/guides/outputs.md)."""
BUDGET_SECONDS = 10.0
"""The comparison is made where a factorisation of the model's tangent is estimated at most this
long (``accuracy.affordable``): two per load case, one for each design."""


class Nonlinearity(Observer):
    """summary.json's ``nonlinearity``: ``c`` and ``c_01``, each design's c over its small-displacement
    c, and ``warning`` (None unless one of them exceeds 1 + ``SOFTENING``)."""

    def finishing(self, run: RunState, final: FinalDesign) -> None:
        if not applies(run, final):
            return
        ratios = {"c": c_over_linear(run, final.chi, final.c), "c_01": None}
        if final.extra.get("chi_01") is not None and final.extra.get("c_01") is not None:
            ratios["c_01"] = c_over_linear(run, final.extra["chi_01"], final.extra["c_01"])
        final.extra["nonlinearity"] = ratios | {"warning": softening_warning(ratios)}


def compared(case, problem) -> bool | None:
    """Whether a run of ``case`` compares its designs' c with their small-displacement c: None
    where the comparison means nothing (a law that is not linear, displacement control, the
    linear engine), else whether the model's factorisation takes at most ``BUDGET_SECONDS``."""
    if (case.solver.engine == "linear" or not problem.model.law.is_linear
            or any(m.displacement_controlled for m in problem.models)):
        return None
    return accuracy.affordable(problem, BUDGET_SECONDS)


def applies(run: RunState, final: FinalDesign) -> bool:
    """Whether the run compares (``compared``) and has a final design to compare: not stopped
    or failed, its equilibria not themselves small-displacement ones, its c finite."""
    return (bool(compared(run.case, run.problem)) and not run.interrupted and run.error is None
            and run.last is not None and not any(eq.small_displacement for eq in final.eqs)
            and np.isfinite(final.c))


def c_over_linear(run: RunState, chi: np.ndarray, c: float) -> float | None:
    """``c`` (J, the reported figure of design ``chi``, weighted over the load cases) over the same
    design's small-displacement c, weighted alike; None where a linear solve fails or gives 0.
    Collective under MPI (every rank solves)."""
    problem = run.problem
    linear = []
    for model, engine in zip(problem.models, run.engines):
        value = engine.linear_compliance(model.bond_stiffness(chi))
        if value is None:
            return None
        linear.append(problem.reported_figure(value))
    total = float(np.dot(problem.weights, linear))
    return float(c / total) if total > 0 and np.isfinite(c) else None


def softening_warning(ratios: dict) -> str | None:
    """What a run says where a design's c exceeds (1 + SOFTENING) x its small-displacement c, else None."""
    worst = max(((key, r) for key, r in ratios.items() if r is not None and r > 1 + SOFTENING),
                key=lambda item: item[1], default=None)
    if worst is None:
        return None
    key, ratio = worst
    which = "0-1 design" if key == "c_01" else "final design"
    return (f"the {which}'s {key} is {ratio:.2f} x its small-displacement c (the same design with K u = F): "
            "under the design load it softens, as a compressed member does near buckling; past buckling a design "
            f"has several equilibria, and {key} is the one the solver reached from where it started (its accuracy "
            "estimate measures only the distance to that one); where final_01.dump moves away from final.dump "
            "(in OVITO) are the members that buckle (docs/guides/outputs.md#designs-that-soften-under-their-load)")
