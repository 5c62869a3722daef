"""The sections of a case file that pose the optimisation problem: what is minimised
(``[objective]``) and what must hold (``[[constraints]]``). Units: J for compliance, mm for
displacement, volume as a fraction of the whole structure's particles, bond strain dimensionless.

Without either section the problem is the paper's: minimise c subject to sum chi <= f N.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from pydantic import Field, model_validator

from deto_lammps.setup.conditions import SELECTOR_KEYS, Selector
from deto_lammps.setup.sections import Box, Circle, Name, Point, Section, Sphere

@dataclass(frozen=True)
class ResponseKind:
    """What the case schema knows of one response kind; its value and sensitivity are its module
    in ``optim.responses``, registered under ``name`` (tests/test_responses.py checks the two
    agree). The rules between sections (``Case._problem_fits``) read these, not the name.

    ``objective`` / ``constraint``: its description as an ``[objective]`` / ``[[constraints]]``
    kind (None: it cannot be one); ``limit``: the description of its limit, and ``limit_needed``
    what the error for a missing one asks for (a constraint's limit is required, the volume's
    alone defaulting to optimizer.f); ``reads_output``: its entry names output
    particles, a direction and a goal; ``shapes_aggregate``: it takes ``p_norm`` and
    ``relaxation``; ``is_volume``: the design's volume fraction itself (no load case; at most
    one; with OC the one constraint); ``bounds_volume``: a constraint under which minimum volume
    is a problem; ``filtered_sensitivity_of``: what Eq. 20's filtered sensitivity is not the
    gradient of (None: its sensitivity is not filtered), so that MMA, which follows it, needs the
    density filter for it as a constraint; ``oc_objective``: OC minimises it under the volume
    constraint; ``no_perturbed_adjoint``: why ``solver.adjoint = 'perturbed'`` cannot form its
    gradient (None: it can); ``limits_bond_strain``: its limit is a bond strain |r - r0| / r0,
    the critical strain ``deto fracture`` breaks bonds at."""

    name: str
    objective: str | None = None
    constraint: str | None = None
    limit: str | None = None
    limit_needed: str | None = None
    reads_output: bool = False
    shapes_aggregate: bool = False
    is_volume: bool = False
    bounds_volume: bool = False
    filtered_sensitivity_of: str | None = None
    oc_objective: bool = False
    no_perturbed_adjoint: str | None = None
    limits_bond_strain: bool = False


RESPONSE_KINDS: dict[str, ResponseKind] = {k.name: k for k in (
    ResponseKind("compliance",
                 objective="c = F.u - U of Eq. 9, J (sum_l w_l c_l over load cases)",
                 constraint="c (J) of one load case or of their weighted sum <= limit",
                 limit="the largest c in J (required)",
                 limit_needed="its limit in J (e.g. the c of a design you want to match)",
                 bounds_volume=True, filtered_sensitivity_of="c", oc_objective=True),
    ResponseKind("displacement",
                 objective="the mean displacement of the selected particles along direction, mm (a compliant "
                           "mechanism's output: give select/at/box/circle/sphere, direction and goal)",
                 reads_output=True, oc_objective=True),
    ResponseKind("volume",
                 objective="the volume fraction, under [[constraints]] of kind 'compliance' (needs "
                           "optimizer.method = 'mma')",
                 constraint="the volume fraction sum chi / N <= limit",
                 limit="the largest volume fraction (0 < limit < 1; default optimizer.f)",
                 is_volume=True),
    ResponseKind("strain",
                 constraint="the largest bond strain |r - r0| / r0 between solid particles of one load case <= "
                            "limit, as a relaxed p-norm (needs optimizer.method = 'mma')",
                 limit="the largest bond strain, dimensionless (required, e.g. 0.002)",
                 limit_needed="its limit, the largest bond strain |r - r0| / r0 (dimensionless, > 0, e.g. 0.002)",
                 shapes_aggregate=True, bounds_volume=True, filtered_sensitivity_of="the strains' aggregate",
                 no_perturbed_adjoint="the perturbed adjoint would load every particle of a strained bond with its "
                                      "own force vector, more than LAMMPS's groups hold",
                 limits_bond_strain=True),
)}
"""Every response kind a case may name, by name."""
DEFAULT_OBJECTIVE = "compliance"
"""The paper's objective, without an [objective] section."""


def _kinds(role: str, default) -> tuple[str, ...]:
    """The kinds that may be ``role``, the default one first, then in ``RESPONSE_KINDS``'s order."""
    names = [k for k, v in RESPONSE_KINDS.items() if getattr(v, role)]
    return tuple(sorted(names, key=lambda k: not default(RESPONSE_KINDS[k])))


OBJECTIVE_KINDS = _kinds("objective", lambda v: v.name == DEFAULT_OBJECTIVE)
CONSTRAINT_KINDS = _kinds("constraint", lambda v: v.is_volume)  # the volume: the constraint without [[constraints]]
STRAIN_P_NORM = 24.0
"""A strain constraint's default P of its p-norm (``optim.responses.strain``)."""
STRAIN_RELAXATION = 1.0
"""A strain constraint's default q of its weight (chi_i chi_j)^q."""


def _described(role: str) -> str:
    """The kinds' descriptions as one of the roles ("objective", "constraint", "limit"), for the
    schema's field description."""
    return "; ".join(f"{k!r}: {getattr(v, role)}" if role != "limit" else f"{k}: {v.limit}"
                     for k, v in RESPONSE_KINDS.items() if getattr(v, role))


def kinds_with(trait: str, quoted: bool = True) -> str:
    """The kinds that have ``trait``, as words for a message: "'compliance' or 'strain'"."""
    return " or ".join(repr(k) if quoted else k for k, v in RESPONSE_KINDS.items() if getattr(v, trait))


class _Kinded(Section):
    """A section naming a response kind: its ``ResponseKind`` as ``traits``."""

    @property
    def traits(self) -> ResponseKind:
        return RESPONSE_KINDS[self.kind]


class Objective(_Kinded):
    """What the design minimises (or, for a displacement, maximises)."""

    kind: Annotated[
        Literal[OBJECTIVE_KINDS],  # type: ignore[valid-type]
        Field(description=_described("objective")),
    ] = DEFAULT_OBJECTIVE
    goal: Annotated[Literal["minimize", "maximize"],
                    Field(description="displacement only: 'minimize' (e.g. an inverter's output, negative) or "
                          "'maximize'; compliance and volume are minimised")] = "minimize"
    direction: Annotated[Literal["x", "y", "z"] | None,
                         Field(description="displacement only: the component of the output displacement")] = None
    load_case: Annotated[Name | None, Field(description="displacement only: the load case whose equilibrium it "
                                            "reads (default: the first)")] = None
    select: Annotated[str | None, Field(description="displacement only: the output particles, as a selector's "
                                        "select (a named point or face)")] = None
    at: Annotated[Point | None, Field(description="displacement only: the output particle nearest [x, y(, z)] mm")] = None
    box: Annotated[Box | None, Field(description="displacement only: the output particles in a box, mm")] = None
    circle: Annotated[Circle | None, Field(description="displacement only: the output particles in a circle, mm (2D)")] = None
    sphere: Annotated[Sphere | None, Field(description="displacement only: the output particles in a sphere, mm (3D)")] = None

    @model_validator(mode="after")
    def _kind_fits(self):
        given = [k for k in SELECTOR_KEYS if getattr(self, k) is not None]
        if self.traits.reads_output:
            if self.direction is None:
                raise ValueError(f"kind = {self.kind!r} needs direction = 'x', 'y' or 'z' (the output component)")
            if not given:
                raise ValueError(f"kind = {self.kind!r} needs the output particles: one of select, at, box, circle "
                                 "or sphere (e.g. select = 'right-mid')")
            _ = self.selector  # validates the selector
        else:
            extra = given + [k for k in ("direction", "load_case") if getattr(self, k) is not None]
            if "goal" in self.model_fields_set and self.goal != "minimize":
                extra.append("goal")
            if extra:
                raise ValueError(f"kind = {self.kind!r} takes no {', '.join(extra)} (those describe a displacement "
                                 f"objective); remove them or set kind = {kinds_with('reads_output')}")
        return self

    @property
    def selector(self) -> Selector:
        """The output particles as a ``Selector`` (displacement objectives)."""
        return Selector(**{k: getattr(self, k) for k in SELECTOR_KEYS if getattr(self, k) is not None})

    @property
    def sense(self) -> float:
        """+1 minimised, -1 maximised."""
        return -1.0 if self.goal == "maximize" else 1.0

    @property
    def axis(self) -> int:
        return "xyz".index(self.direction) if self.direction else 0


class Constraint(_Kinded):
    """One inequality the design must satisfy: value <= limit."""

    kind: Annotated[
        Literal[CONSTRAINT_KINDS],  # type: ignore[valid-type]
        Field(description=_described("constraint")),
    ]
    limit: Annotated[float | None, Field(gt=0, allow_inf_nan=False,
                                         description=_described("limit"))] = None
    load_case: Annotated[Name | None, Field(description="compliance: the load case whose c_l it limits (default: "
                                            "c = sum_l w_l c_l); strain: the load case whose strains it limits "
                                            "(default: the first)")] = None
    p_norm: Annotated[float | None, Field(ge=2, le=100, allow_inf_nan=False,
                                          description="strain only: P of the p-norm (sum_b (w_b |eps_b|)^P)^(1/P) "
                                          "that aggregates the bonds' strains (2 to 100, default 24; larger reads the "
                                          "largest strain more closely and is less smooth)")] = None
    relaxation: Annotated[float | None, Field(gt=0, le=10, allow_inf_nan=False,
                                              description="strain only: q of the weight w_b = (chi_i chi_j)^q that "
                                              "makes a void bond's strain vanish (default 1; below material.p)")] = None

    @model_validator(mode="after")
    def _limit_fits(self):
        traits = self.traits
        aggregate_keys = [k for k in ("p_norm", "relaxation") if getattr(self, k) is not None]
        if not traits.shapes_aggregate and aggregate_keys:
            raise ValueError(f"kind = {self.kind!r} takes no {', '.join(aggregate_keys)} (those shape a strain "
                             f"constraint's aggregate); remove them or set kind = {kinds_with('shapes_aggregate')}")
        if traits.is_volume:
            if self.limit is not None and not self.limit < 1:
                raise ValueError(f"kind = {self.kind!r}: limit = {self.limit:g} is a volume fraction, it must be < 1")
            if self.load_case is not None:
                raise ValueError(f"kind = {self.kind!r} takes no load_case (the volume is the design's, not a load "
                                 "case's)")
        elif self.limit is None:
            raise ValueError(f"kind = {self.kind!r} needs {traits.limit_needed or 'its limit'}")
        return self
