"""The responses an optimisation minimises or limits, one module per kind, each a block with its
value and its sensitivity per particle (d/dchi of the particles' stiffness variables), as
pyMOTO's modules are. ``@register("kind")`` enters a class in ``RESPONSES`` when its module is
imported; ``load_all`` imports every module of this package (``optim.goals`` calls it: this
package's ``__init__`` cannot import them as it loads, its modules import it); ``response_of``
builds the one a case's ``[objective]`` or ``[[constraints]]`` entry names.

Adding a response: its module here (a ``Response`` subclass under ``@register``), its kind in the
case schema (``setup.goals``) and a finite-difference test of its gradient; nothing lists the
modules (docs/developer/adding-a-response.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

# A constraint holds when its value is within this relative margin of its limit: OC meets the
# volume to round-off, MMA approaches an active constraint from either side by ~1e-5.
HOLDS_TOLERANCE = 1e-4

RESPONSES: dict[str, type[Response]] = {}
"""kind -> its Response class, in the order registered."""


def register(kind: str):
    """Class decorator: enter a ``Response`` subclass in ``RESPONSES`` under ``kind`` (its
    ``kind`` class attribute is set to it)."""
    def enter(cls: type[Response]) -> type[Response]:
        if kind in RESPONSES and RESPONSES[kind] is not cls:
            raise ValueError(f"response kind {kind!r} is registered twice ({RESPONSES[kind].__name__} and {cls.__name__})")
        cls.kind = kind
        RESPONSES[kind] = cls
        return cls
    return enter


def load_all() -> dict[str, type[Response]]:
    """Import every response module of this package, each registering its kind: ``RESPONSES``
    then holds them all."""
    import importlib
    import pkgutil

    for info in pkgutil.iter_modules(__path__):
        importlib.import_module(f"{__name__}.{info.name}")
    return RESPONSES


def response_of(spec, problem, names, key: str) -> Response:
    """The registered response of ``spec.kind`` (``spec``: the case's ``[objective]`` or one
    ``[[constraints]]`` entry) on ``problem``; ``names`` its load-case names, ``key``
    ("objective", "constraints[i]") for error messages."""
    cls = RESPONSES.get(spec.kind)
    if cls is None:
        raise ValueError(f"{key}.kind = {spec.kind!r} is no registered response; registered: {', '.join(RESPONSES)}")
    return cls.from_spec(spec, problem, list(names), key)


def load_case_of(spec, names) -> int | None:
    """The index in ``names`` of the load case ``spec.load_case`` names (None: all, weighted)."""
    name = getattr(spec, "load_case", None)
    return None if name is None else list(names).index(name)


@dataclass(frozen=True)
class Response:
    """One response of a design: its value and d value / d chi per particle.

    ``kind``: the case's name for it (set by ``register``); ``unit``: of its value ("J", "mm",
    "1"); ``filtered``: whether Eq. 20's sensitivity filter applies to its sensitivity (False for
    the volume, whose gradient is not a mesh-dependent field). ``load_case``: the load case it
    reads (None: all load cases, weighted)."""

    kind: ClassVar[str] = ""
    unit: ClassVar[str] = "1"
    filtered: ClassVar[bool] = True
    solves_adjoint: ClassVar[bool] = False
    """Whether its gradient solves an adjoint (``engines[l].adjoint``): an objective that does
    uses the perturbed adjoint where solver.adjoint = 'perturbed' (``optim.loop``)."""
    oc_floor: ClassVar[float] = 0.0
    """The least drive of OC's update as an objective (``optim.oc.oc_update``'s ``floor``)."""
    thresholding_keeps: ClassVar[bool] = False
    """Whether a 0-1 design keeps this objective by construction (compliance: a thresholded stiff
    design stays stiff), so that ``optim.zero_one.zero_one_kept`` need not judge it."""
    label: ClassVar[str] = ""
    """Its name on a figure's axis (summary.json's ``label``; default: its kind)."""
    log_axis: ClassVar[bool] = False
    """Whether a figure plots its history on a log axis (summary.json's ``log_axis``)."""
    is_c: ClassVar[bool] = False
    """Whether its value is the compliance c itself, which the history and the closing line report
    whatever the objective."""
    is_volume: ClassVar[bool] = False
    """Whether it is the design's volume itself: a 0-1 design of a run that minimises it keeps as
    many solid particles as the design holds, there being no volume limit to threshold to."""

    load_case: int | None

    @classmethod
    def from_spec(cls, spec, problem, names, key: str) -> Response:
        return cls(load_case_of(spec, names))

    def value(self, problem, evaluation) -> float:
        raise NotImplementedError

    def gradient(self, problem, engines, evaluation) -> np.ndarray:
        """``(N,)`` d value / d chi per particle (per particle of the whole in a half model)."""
        raise NotImplementedError

    def limit_of(self, case, spec) -> float:
        """Its limit as the constraint ``spec`` of ``case``."""
        return float(spec.limit)

    def report(self, problem, evaluation, value: float, limit: float) -> dict:
        """summary.json's figures of it as a constraint beyond kind, load_case, limit and unit."""
        return {"value": value, "holds": bool(value <= limit * (1 + HOLDS_TOLERANCE))}

    def objective_report(self, case) -> dict:
        """summary.json's objective keys of it beyond kind, goal, unit, value and value_01."""
        return {}

    @property
    def figure_label(self) -> str:
        """Its name on a figure's axis."""
        return self.label or self.kind

    @property
    def output(self) -> tuple[np.ndarray, int] | None:
        """The particles and axis whose mean displacement it is, what a load curve traces
        (``apps.curves``); None for a response that is no output displacement."""
        return None

    def first_order_error(self, problem, evaluation, steps, dc: float, dc_cases) -> float:
        """Its first-order error at ``evaluation`` from the Newton steps ``steps``
        (``optim.accuracy.steps_of``: per load case (residual, step)) and c's (``dc``,
        ``dc_cases``), in its unit; NaN where it has no estimate."""
        return float("nan")

