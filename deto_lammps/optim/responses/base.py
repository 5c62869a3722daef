"""The response registry and base class (re-exported by ``optim.responses``): the response
modules import them from here, so that the package can import its modules without a circle."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

# A constraint holds when its value is within this relative margin of its limit: OC meets the
# volume to round-off, MMA approaches an active constraint from either side by ~1e-5.
HOLDS_TOLERANCE = 1e-4

RESPONSES: dict[str, type[Response]] = {}
"""The response classes by kind, filled by ``@register``."""


def register(kind: str):
    """Class decorator: the class is the response of ``kind``."""

    def add(cls):
        cls.kind = kind
        RESPONSES[kind] = cls
        return cls

    return add


def response_of(spec, problem, names, key: str) -> Response:
    """The registered response of ``spec.kind`` on the problem; ``names`` the load cases' names,
    ``key`` ('objective', 'constraints[i]') for error messages."""
    if spec.kind not in RESPONSES:
        raise ValueError(f"{key}.kind = {spec.kind!r} is not a registered response; registered: "
                         f"{', '.join(sorted(RESPONSES))}")
    return RESPONSES[spec.kind].from_spec(spec, problem, names, key)


@dataclass(frozen=True)
class Response:
    """One response of a design's equilibria: its value, d value / d chi and its summary entry."""

    kind: ClassVar[str] = ""
    unit: ClassVar[str] = "1"
    filtered: ClassVar[bool] = True
    """Whether the Eq. 20 sensitivity filter applies to its sensitivity."""

    load_case: int | None = None
    """The load case it reads (None: all, weighted)."""

    @classmethod
    def from_spec(cls, spec, problem, names, key: str) -> Response:
        raise NotImplementedError

    def value(self, problem, evaluation) -> float:
        raise NotImplementedError

    def gradient(self, problem, engines, evaluation) -> np.ndarray:
        """``(N,)`` d value / d chi per particle (per particle of the whole in a half model)."""
        raise NotImplementedError

    def limit_of(self, case, spec) -> float:
        return float(spec.limit)

    def report(self, problem, evaluation, value: float, limit: float) -> dict:
        """summary.json's figures of this constraint beyond kind, load_case, limit and unit."""
        return {"value": value, "holds": None if value is None else bool(value <= limit * (1 + HOLDS_TOLERANCE))}

