"""The sections of a case file that pose the optimisation problem: what is minimised
(``[objective]``) and what must hold (``[[constraints]]``). Units: J for compliance, mm for
displacement, volume as a fraction of the whole structure's particles, bond strain dimensionless.

Without either section the problem is the paper's: minimise c subject to sum chi <= f N.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from deto_lammps.setup.conditions import SELECTOR_KEYS, Selector
from deto_lammps.setup.sections import Box, Circle, Name, Point, Section, Sphere

# The kinds a case may name; each has its module in optim.responses (registered under the same
# name; tests/test_responses.py checks the two agree).
OBJECTIVE_KINDS = ("compliance", "displacement", "volume")
CONSTRAINT_KINDS = ("volume", "compliance", "strain")
DEFAULT_OBJECTIVE = "compliance"
"""The paper's objective, without an [objective] section."""
STRAIN_P_NORM = 24.0
"""A strain constraint's default P of its p-norm (``optim.responses.strain``)."""
STRAIN_RELAXATION = 1.0
"""A strain constraint's default q of its weight (chi_i chi_j)^q."""


class Objective(Section):
    """What the design minimises (or, for a displacement, maximises)."""

    kind: Annotated[
        Literal[OBJECTIVE_KINDS],  # type: ignore[valid-type]
        Field(description="'compliance': c = F.u - U of Eq. 9, J (sum_l w_l c_l over load cases); 'displacement': "
              "the mean displacement of the selected particles along direction, mm (a compliant mechanism's "
              "output: give select/at/box/circle/sphere, direction and goal); 'volume': the volume fraction, "
              "under [[constraints]] of kind 'compliance' (needs optimizer.method = 'mma')"),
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
        if self.kind == "displacement":
            if self.direction is None:
                raise ValueError("kind = 'displacement' needs direction = 'x', 'y' or 'z' (the output component)")
            if not given:
                raise ValueError("kind = 'displacement' needs the output particles: one of select, at, box, circle "
                                 "or sphere (e.g. select = 'right-mid')")
            _ = self.selector  # validates the selector
        else:
            extra = given + [k for k in ("direction", "load_case") if getattr(self, k) is not None]
            if "goal" in self.model_fields_set and self.goal != "minimize":
                extra.append("goal")
            if extra:
                raise ValueError(f"kind = {self.kind!r} takes no {', '.join(extra)} (those describe a displacement "
                                 "objective); remove them or set kind = 'displacement'")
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


class Constraint(Section):
    """One inequality the design must satisfy: value <= limit."""

    kind: Annotated[
        Literal[CONSTRAINT_KINDS],  # type: ignore[valid-type]
        Field(description="'volume': the volume fraction sum chi / N <= limit; 'compliance': c (J) of one load case "
              "or of their weighted sum <= limit; 'strain': the largest bond strain |r - r0| / r0 between solid "
              "particles of one load case <= limit, as a relaxed p-norm (needs optimizer.method = 'mma')"),
    ]
    limit: Annotated[float | None, Field(gt=0, allow_inf_nan=False,
                                         description="volume: the largest volume fraction (0 < limit < 1; default "
                                         "optimizer.f); compliance: the largest c in J (required); strain: the "
                                         "largest bond strain, dimensionless (required, e.g. 0.002)")] = None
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
        strain_keys = [k for k in ("p_norm", "relaxation") if getattr(self, k) is not None]
        if self.kind != "strain" and strain_keys:
            raise ValueError(f"kind = {self.kind!r} takes no {', '.join(strain_keys)} (those shape a strain "
                             "constraint's aggregate); remove them or set kind = 'strain'")
        if self.kind == "volume":
            if self.limit is not None and not self.limit < 1:
                raise ValueError(f"kind = 'volume': limit = {self.limit:g} is a volume fraction, it must be < 1")
            if self.load_case is not None:
                raise ValueError("kind = 'volume' takes no load_case (the volume is the design's, not a load case's)")
        elif self.kind == "strain" and self.limit is None:
            raise ValueError("kind = 'strain' needs its limit, the largest bond strain |r - r0| / r0 (dimensionless, "
                             "> 0, e.g. 0.002)")
        elif self.limit is None:
            raise ValueError("kind = 'compliance' needs its limit in J (e.g. the c of a design you want to match)")
        return self
