"""The case file: TOML in, a validated and fully resolved ``Case`` out (its tables:
``setup.sections`` and ``setup.conditions``).

Units are the paper's (Table 1): mm, mg, us, kN, so energy is kN mm = J and stress GPa.
Every default below is Table 1's value or the paper's setting. Validation happens before
anything runs; a bad value raises ``CaseError`` naming the key, the value and what is allowed.
"""

from __future__ import annotations

import difflib
import math
import os
import re
import stat
import tomllib
import typing
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, Field, ValidationError, field_validator, model_validator

from deto_lammps.errors import CaseError
from deto_lammps.setup.conditions import Load, LoadCase, Passive, Spring, Support
from deto_lammps.setup.goals import STRAIN_RELAXATION, Constraint, Objective, kinds_with
from deto_lammps.setup.sections import (
    IMPOSED_STEP,
    NONLINEAR_LOAD_STEPS,
    Geometry,
    Material,
    Optimizer,
    Output,
    Section,
    Solver,
)


# A case file is a page of settings: the largest shipped one is 3 kB. Read no more than this,
# so that /dev/zero or a mistyped path to a data file ends in a sentence, not in all memory.
CASE_FILE_LIMIT = 1 << 20  # bytes
DESCRIPTION_LIMIT = 1000  # characters: a title for summary.json and the pictures, not a document
NAME_PATTERN = r"^[A-Za-z0-9_.\-]+$"
# A load (total force of one entry) or an imposed displacement is refused outside these
# multiples of its natural scale: the force k0 D that stretches one bond of stiffness k0 by its
# length D, and D. Above LOAD_MOST k0 D a single bond would carry a million times its length
# (nothing the bond laws describe; LAMMPS loses its atoms to non-numeric coordinates near
# 1e300); below LOAD_LEAST k0 D the displacements are under 1e-12 of the positions, below
# what doubles resolve. An imposed displacement up to DISPLACEMENT_MOST D still needs
# DISPLACEMENT_MOST / IMPOSED_STEP load steps.
LOAD_LEAST, LOAD_MOST = 1e-12, 1e6
DISPLACEMENT_LEAST, DISPLACEMENT_MOST = 1e-12, 1e3


class Case(Section):
    name: Annotated[str, Field(min_length=1, pattern=NAME_PATTERN,
                               description="the run's name: its default output folder ./NAME (default: the "
                               "case file's name)")] = "case"
    description: Annotated[str, Field(max_length=DESCRIPTION_LIMIT, description="free text, kept in summary.json "
                                      f"and case.toml (at most {DESCRIPTION_LIMIT} characters)")] = ""
    geometry: Annotated[Geometry, Field(description="the lattice: its kind (hex 2D, fcc 3D), size and disk "
                                        "diameter D")] = Geometry()
    material: Annotated[Material, Field(description="bond stiffness, penalisation, mass, thickness and the bond "
                                        "law (Table 1 by default)")] = Material()
    supports: Annotated[list[Support], Field(min_length=1, description="what holds the structure: each entry "
                                             "selects particles and the components it holds (and may impose a "
                                             "displacement)")]
    loads: Annotated[list[Load] | None, Field(min_length=1, description="the loads of a single load case")] = None
    load_cases: Annotated[list[LoadCase] | None, Field(min_length=1, description="several load cases")] = None
    passive: Annotated[list[Passive], Field(description="regions held solid (chi = 1) or void (chi_min) "
                                            "throughout")] = []
    springs: Annotated[list[Spring], Field(description="linear springs to ground on selected particles, along an "
                                           "axis (a mechanism's input and output springs)")] = []
    objective: Annotated[Objective, Field(description="what the design minimises: compliance (default), an output "
                                          "displacement, or the volume")] = Objective()
    constraints: Annotated[list[Constraint] | None, Field(
        description="what the design must satisfy, each value <= limit (default: one volume constraint at "
        "optimizer.f)")] = None
    optimizer: Annotated[Optimizer, Field(description="SIMP and optimality criteria: volume fraction, filter, "
                                          "move limit, damping, stop rule")] = Optimizer()
    solver: Annotated[Solver, Field(description="the engine that finds each equilibrium and its tolerances")] = Solver()
    output: Annotated[Output, Field(description="what a run writes: dumps, checkpoints, stress, the 0-1 design, "
                                    "pictures")] = Output()

    @field_validator("name", mode="before")
    @classmethod
    def _a_subfolder(cls, name):
        """The default output folder ./NAME is a subfolder of the current one: no path separator,
        not '.' or '..' (the current folder or its parent)."""
        if isinstance(name, str) and (not re.fullmatch(NAME_PATTERN, name) or not name.strip(".")):
            raise ValueError("the name is the default output folder ./NAME, a subfolder of the current one: "
                             "give letters, digits, _ . or - (not only dots, no / or \\)")
        return name

    @property
    def load_steps(self) -> int:
        """solver.load_steps resolved for this case's law and imposed displacements."""
        if self.solver.load_steps == "auto":
            steps = 1 if self.material.law == "harmonic" else NONLINEAR_LOAD_STEPS
            n = 1 if self.load_cases is None else len(self.load_cases)
            largest = max((abs(v) for l in range(n) for d in self.support_displacements(l) for v in (d or [])),
                          default=0.0)
            return max(steps, math.ceil(largest / (IMPOSED_STEP * self.geometry.D) - 1e-9))
        return int(self.solver.load_steps)

    def support_displacements(self, load_case: int = 0) -> list[list[float] | None]:
        """The displacement each [[supports]] entry imposes in one load case (None: none)."""
        out = [s.displacement for s in self.supports]
        if self.load_cases is not None:
            for d in self.load_cases[load_case].displacements:
                out[d.support] = d.displacement
        return out

    @property
    def displacement_controlled(self) -> bool:
        """Whether a support imposes a non-zero displacement (in any load case)."""
        n = 1 if self.load_cases is None else len(self.load_cases)
        return any(d is not None and any(d) for l in range(n) for d in self.support_displacements(l))

    def _load_case_displacements_fit(self) -> None:
        for l, lc in enumerate(self.load_cases or []):
            for j, d in enumerate(lc.displacements):
                key = f"load_cases[{l}].displacements[{j}]"
                if d.support >= len(self.supports):
                    raise ValueError(f"{key}.support = {d.support}: the case has supports 0 to {len(self.supports) - 1}")
                fix = self.supports[d.support].fix
                for c, value in zip("xyz", d.displacement):
                    if value != 0 and c not in fix:
                        raise ValueError(f"{key}.displacement {d.displacement}: the {c} component is {value:g} mm but "
                                         f"supports[{d.support}] (fix = {fix!r}) does not hold {c}")

    @model_validator(mode="after")
    def _one_way_to_load(self):
        if self.loads is not None and self.load_cases is not None:
            raise ValueError("give either [[loads]] (one load case) or [[load_cases]] each with its own "
                             "[[load_cases.loads]], not both")
        if self.loads is None and self.load_cases is None and not self.displacement_controlled:
            raise ValueError(
                "nothing loads the structure: give [[loads]] (one load case), [[load_cases]] each with its own "
                "[[load_cases.loads]], or a support displacement, not neither"
            )
        if self.load_cases is not None:
            self._load_case_displacements_fit()
            empty = [lc.name for l, lc in enumerate(self.load_cases) if not lc.loads
                     and not any(d is not None and any(d) for d in self.support_displacements(l))]
            if empty:
                raise ValueError(f"load_cases: {', '.join(empty)} has no [[load_cases.loads]] and no support "
                                 "displacement: nothing loads it")
            names = [lc.name for lc in self.load_cases]
            repeated = sorted({n for n in names if names.count(n) > 1})
            if repeated:
                raise ValueError(f"load_cases: names must differ; repeated: {', '.join(repeated)}")
            if not any(lc.weight > 0 for lc in self.load_cases):
                raise ValueError("load_cases: every weight is 0; at least one load case needs weight > 0")
        return self

    @model_validator(mode="after")
    def _dimensions(self):
        """Every point, box, vector and held component fits the lattice's dimension."""
        dim = self.geometry.dim
        lattice = "the hex lattice is 2D" if dim == 2 else "the fcc lattice is 3D"
        problems = []
        entries = [(f"supports[{i}]", s) for i, s in enumerate(self.supports)]
        entries += [(f"loads[{i}]", ld) for i, ld in enumerate(self.loads or [])]
        entries += [(f"load_cases[{l}].loads[{i}]", ld) for l, lc in enumerate(self.load_cases or [])
                    for i, ld in enumerate(lc.loads)]
        entries += [(f"passive[{i}]", p) for i, p in enumerate(self.passive)]
        for key, entry in entries:
            problems += [f"{key}.{k}: {msg}" for k, msg in entry.dimension_problems(dim)]
            for name in ("force", "displacement"):
                v = getattr(entry, name, None)
                if v is not None and len(v) != dim:
                    symbol = "F" if name == "force" else "u"
                    problems.append(f"{key}.{name} = {v}: {len(v)} components, but {lattice}: give "
                                    f"[{', '.join(symbol + c for c in 'xyz'[:dim])}]")
            fix = getattr(entry, "fix", "")
            if dim == 2 and "z" in fix:
                problems.append(f"{key}.fix = {fix!r}: {lattice}, it has no z component; use 'x', 'y' or 'xy'")
        for l, lc in enumerate(self.load_cases or []):
            for j, d in enumerate(lc.displacements):
                if len(d.displacement) != dim:
                    problems.append(f"load_cases[{l}].displacements[{j}].displacement = {d.displacement}: "
                                    f"{len(d.displacement)} components, but {lattice}")
        if dim == 3 and "tz" in self.material.model_fields_set:
            problems.append("material.tz: the out-of-plane thickness of a 2D model; a 3D (fcc) model has its own "
                            "thickness, geometry.nelz layers; remove tz")
        if problems:
            raise ValueError("; ".join(problems))
        return self

    @model_validator(mode="after")
    def _loads_in_range(self):
        """Every load and imposed displacement within LOAD_* k0 D and DISPLACEMENT_* D."""
        k0, d = self.material.k0, self.geometry.D
        problems = []
        loads = [(f"loads[{i}]", ld) for i, ld in enumerate(self.loads or [])]
        loads += [(f"load_cases[{l}].loads[{i}]", ld) for l, lc in enumerate(self.load_cases or [])
                  for i, ld in enumerate(lc.loads)]
        for key, load in loads:
            size = math.hypot(*load.force)
            if not LOAD_LEAST * k0 * d <= size <= LOAD_MOST * k0 * d:
                problems.append(
                    f"{key}.force = {load.force} kN: its magnitude {size:.4g} kN is outside {LOAD_LEAST:g} to "
                    f"{LOAD_MOST:g} k0 D = {LOAD_LEAST * k0 * d:.4g} to {LOAD_MOST * k0 * d:.4g} kN (k0 D = "
                    f"{k0 * d:.4g} kN stretches one bond of material.k0 by its length geometry.D); scale the load, "
                    "k0 or D")
        moves = [(f"supports[{i}].displacement", s.displacement) for i, s in enumerate(self.supports)]
        moves += [(f"load_cases[{l}].displacements[{j}].displacement", m.displacement)
                  for l, lc in enumerate(self.load_cases or []) for j, m in enumerate(lc.displacements)]
        for key, u in moves:
            size = math.hypot(*(u or []))
            if size and not DISPLACEMENT_LEAST * d <= size <= DISPLACEMENT_MOST * d:
                problems.append(
                    f"{key} = {u} mm: its magnitude {size:.4g} mm is outside {DISPLACEMENT_LEAST:g} to "
                    f"{DISPLACEMENT_MOST:g} geometry.D = {DISPLACEMENT_LEAST * d:.4g} to {DISPLACEMENT_MOST * d:.4g} mm "
                    "(0 holds the component where it is)")
        if problems:
            raise ValueError("; ".join(problems))
        return self

    @property
    def load_case_list(self) -> list[LoadCase]:
        """The load cases; a case with [[loads]] (or only support displacements) has one, named
        'load', of weight 1."""
        if self.load_cases is not None:
            return list(self.load_cases)
        return [LoadCase(name="load", weight=1.0, loads=self.loads or [])]

    @model_validator(mode="after")
    def _engine_runs_law(self):
        if self.solver.engine == "linear" and self.material.law != "harmonic":
            raise ValueError(
                f"solver.engine = 'linear' solves the small-displacement harmonic model; material.law = "
                f"{self.material.law!r} needs solver.engine = 'newton' or 'lammps'"
            )
        return self

    @model_validator(mode="after")
    def _problem_fits(self):
        """The objective, constraints, springs and optimiser make one problem the loop can solve."""
        names = [lc.name for lc in self.load_case_list]
        obj, method = self.objective, self.optimizer.method
        constraints = self.constraint_list
        problems = []
        if obj.traits.reads_output:
            if obj.load_case is not None and obj.load_case not in names:
                problems.append(f"objective.load_case = {obj.load_case!r}: the load cases are {', '.join(names)}")
            if obj.axis >= self.geometry.dim:
                problems.append("objective.direction = 'z': the hex lattice is 2D; use 'x' or 'y'")
            problems += [f"objective.{k}: {msg}" for k, msg in obj.selector.dimension_problems(self.geometry.dim)]
        volumes = [i for i, c in enumerate(constraints) if c.traits.is_volume]
        for i, c in enumerate(constraints):
            if c.load_case is not None and c.load_case not in names:
                problems.append(f"constraints[{i}].load_case = {c.load_case!r}: the load cases are {', '.join(names)}")
        if len(volumes) > 1:
            problems.append(f"constraints: {len(volumes)} volume constraints (entries {volumes}); give at most one")
        if obj.traits.is_volume:
            if volumes:
                problems.append(f"constraints: a volume constraint with objective.kind = {obj.kind!r} (the volume is "
                                "what is minimised); limit the compliance instead")
            if not any(c.traits.bounds_volume for c in constraints):
                problems.append(f"objective.kind = {obj.kind!r} needs at least one [[constraints]] of kind = "
                                f"{kinds_with('bounds_volume')} "
                                "(otherwise the least volume is no structure)")
        problems += self._constraint_rules(constraints, volumes)
        if volumes and constraints[volumes[0]].limit is not None and "f" in self.optimizer.model_fields_set \
                and constraints[volumes[0]].limit != self.optimizer.f:
            problems.append(f"constraints[{volumes[0]}].limit = {constraints[volumes[0]].limit:g} and optimizer.f = "
                            f"{self.optimizer.f:g} both set the volume fraction: give one")
        if volumes and not self.optimizer.chi_min < self.volume_fraction:
            problems.append(f"constraints[{volumes[0]}].limit = {self.volume_fraction:g} must be above "
                            f"optimizer.chi_min = {self.optimizer.chi_min:g}")
        for i, spring in enumerate(self.springs):
            problems += [f"springs[{i}].{k}: {msg}" for k, msg in spring.dimension_problems(self.geometry.dim)]
            if "xyz".index(spring.direction) >= self.geometry.dim:
                problems.append(f"springs[{i}].direction = 'z': the hex lattice is 2D; use 'x' or 'y'")
        if self.geometry.symmetry and (self.springs or not self.papers_problem):
            problems.append("geometry.symmetry takes today's problem only (compliance, one volume constraint, OC, "
                            "the sensitivity filter, no springs); model the whole structure for this one")
        if problems:
            raise ValueError("; ".join(problems))
        return self

    def _constraint_rules(self, constraints: list[Constraint], volumes: list[int]) -> list[str]:
        """What the constraints' kinds ask of the optimiser and the engine (``ResponseKind``)."""
        obj, opt, problems = self.objective, self.optimizer, []
        for i, c in enumerate(constraints):
            traits = c.traits
            if opt.method == "mma" and opt.filter == "sensitivity" and traits.filtered_sensitivity_of:
                # a min-volume beam follows the filtered dc to a near-empty design (docs/guides/objectives.md)
                problems.append(f"constraints[{i}]: a {c.kind} constraint with optimizer.method = 'mma' needs "
                                f"optimizer.filter = 'density': Eq. 20's filtered sensitivities are not the gradient "
                                f"of {traits.filtered_sensitivity_of}, and MMA follows them to a design that breaks "
                                "the constraint")
            if traits.shapes_aggregate and not (q := c.relaxation or STRAIN_RELAXATION) < self.material.p:
                problems.append(f"constraints[{i}].relaxation = {q:g} must be below material.p = {self.material.p:g}: "
                                "otherwise a strained grey bond escapes the constraint by turning void")
            if traits.no_perturbed_adjoint and self.solver.engine == "lammps" and self.solver.adjoint == "perturbed":
                problems.append(f"constraints[{i}]: a {c.kind} constraint takes solver.adjoint = 'tangent': "
                                f"{traits.no_perturbed_adjoint}")
        others = [i for i, c in enumerate(constraints) if not c.traits.is_volume]
        if opt.method == "oc" and others:
            problems.append(f"constraints[{others[0]}]: a {constraints[others[0]].kind} constraint needs "
                            "optimizer.method = 'mma' (optimizer.method = 'oc', optimality criteria, updates the "
                            "design under the volume constraint alone)")
        elif opt.method == "oc" and not (volumes and obj.traits.oc_objective):
            problems.append(f"optimizer.method = 'oc' takes one volume constraint and a "
                            f"{kinds_with('oc_objective', quoted=False)} objective (here: "
                            f"objective {obj.kind!r}, constraints {[c.kind for c in constraints]}); set "
                            "optimizer.method = 'mma'")
        return problems

    # What a half model (geometry.symmetry) takes, in one place. setup.symmetry folds the whole
    # onto the half (weights on particles and bonds, mirror bonds) and setup.problem.Problem
    # folds and unfolds the rest (multiplicities, c times 2^P, the filter's folded weights, the
    # reports of the whole), which covers the paper's problem: c and its sensitivity, the
    # sensitivity filter, OC under the volume constraint, the 0-1 design. The other responses
    # (a displacement objective's particles on a plane, the strain constraint's mirror bonds),
    # MMA, the density filter (its chain rule through folded weights) and springs (their
    # stiffness on a plane) have no folded form, so ``_problem_fits`` refuses them. On LAMMPS
    # the mirror bonds are ``fix addforce`` commands that apply the harmonic force alone
    # (``solvers.lammps.inputs.mirror_commands``): ``check_engine_fits``. The Newton engine
    # applies any law to them.

    def check_engine_fits(self) -> None:
        """Raise ``CaseError`` where the case's engine cannot run its model: today a half model on
        ``solver.engine = 'lammps'`` with a law other than the harmonic one. ``optimize`` checks it
        before it starts the engines: the problem itself (its potential, the Newton engine,
        ``deto check``) takes any law."""
        if self.geometry.symmetry and self.solver.engine == "lammps" and self.material.law != "harmonic":
            raise CaseError(f"geometry.symmetry on solver.engine = 'lammps' takes the harmonic law (the bonds across "
                            f"a plane are fixes there); material.law = {self.material.law!r} needs solver.engine = "
                            "'newton'")

    @property
    def papers_problem(self) -> bool:
        """Whether the case poses the paper's problem: compliance under the default volume
        constraint (no [[constraints]]) by OC with the sensitivity filter. Any other is posed
        (``optim.goals.is_posed``): its history has the objective's and constraints' columns,
        and a half model (geometry.symmetry) is refused for it."""
        opt = self.optimizer
        return (self.objective == Objective() and self.constraints is None and opt.method == "oc"
                and opt.filter == "sensitivity")

    @property
    def constraint_list(self) -> list[Constraint]:
        """The constraints, the default (sum chi <= f N) when none are given."""
        if self.constraints is None:
            return [Constraint(kind="volume")] if not self.objective.traits.is_volume else []
        return list(self.constraints)

    @property
    def volume_fraction(self) -> float:
        """The volume constraint's limit (optimizer.f unless the constraint gives its own); with
        no volume constraint optimizer.f, the uniform start."""
        for c in self.constraint_list:
            if c.traits.is_volume and c.limit is not None:
                return float(c.limit)
        return float(self.optimizer.f)

    def to_dict(self) -> dict[str, Any]:
        """Every parameter, defaults included, ready for JSON or TOML (no None values); a 3D case
        without material.tz, which only a 2D model has (so the dict validates again)."""
        data = self.model_dump(mode="json", exclude_none=True)
        if self.geometry.dim == 3:
            data["material"].pop("tz", None)
        if "f" not in self.optimizer.model_fields_set and any(
                c.traits.is_volume and c.limit is not None for c in self.constraint_list):
            data["optimizer"].pop("f", None)  # the constraint's limit is the volume fraction: one of the two
        return data

    @property
    def filter_radius(self) -> float | None:
        """Filter radius in mm, None when filtering is off."""
        return None if self.optimizer.rmin == "off" else float(self.optimizer.rmin)


def _model_in(annotation) -> type[BaseModel] | None:
    """The table (a pydantic model) a field's type holds, through list, Optional and unions."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        if (model := _model_in(arg)) is not None:
            return model
    return None


def _keys_beside(parts: list) -> list[str]:
    """The keys the table that holds the last of ``parts`` (an error's location) takes."""
    model: type[BaseModel] = Case
    for part in parts[:-1]:
        if isinstance(part, int) or part not in model.model_fields:  # a list index, a union branch
            continue
        inner = _model_in(model.model_fields[part].annotation)
        if inner is None:
            return []
        model = inner
    return list(model.model_fields)


def _format_errors(err: ValidationError, source: str) -> str:
    """One line per offending key; the branches of a union (e.g. 'off' or a number) merged."""
    by_key: dict[str, list[str]] = {}
    given: dict[str, str] = {}
    for e in err.errors():
        # pydantic adds the union branch tried ("literal['off']", "constrained-float") to the path
        parts = [p for p in e["loc"] if isinstance(p, int) or re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", str(p))]
        key = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in parts).lstrip(".") or "<top level>"
        if e["type"] == "extra_forbidden":
            guess = difflib.get_close_matches(str(parts[-1]), _keys_beside(parts), n=1) if parts else []
            msg = (f"unknown key{f'; did you mean {guess[0]!r}?' if guess else ''} (check the spelling: deto schema "
                   "lists every key, and so does the case-file reference of the documentation)")
        elif e["type"] == "missing":
            msg = "required key is missing"
        else:
            msg = e["msg"].removeprefix("Value error, ")
            if e["type"] not in ("extra_forbidden", "missing") and len(repr(e.get("input"))) <= 80:
                given[key] = f" (got {e['input']!r})"
        by_key.setdefault(key, [])
        if msg not in by_key[key]:
            by_key[key].append(msg)
    lines = [f"invalid case {source}:"]
    for key, msgs in by_key.items():
        merged = msgs[0] + "".join(" or " + m.removeprefix("Input should be ") for m in msgs[1:])
        lines.append(f"  {key}: {merged}{given.get(key, '')}")
    return "\n".join(lines)


def parse_override(text: str) -> tuple[list[str], Any]:
    """``'optimizer.f=0.5'`` -> (['optimizer', 'f'], 0.5). Values are TOML; bare words are strings."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise CaseError(f"--set {text!r}: expected KEY=VALUE, e.g. optimizer.f=0.5")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return key.split("."), parsed


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Set dotted keys in the raw case dict; list items by index: ``loads.0.force=[0,-2]``."""
    for text in overrides:
        path, value = parse_override(text)
        node: Any = data
        for depth, part in enumerate(path[:-1]):
            where = ".".join(path[: depth + 1])
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise CaseError(f"--set {text!r}: {where} is not an index of a list of {len(node)}")
                node = node[int(part)]
            elif isinstance(node, dict):
                node = node.setdefault(part, {})
                if not isinstance(node, (dict, list)):
                    raise CaseError(f"--set {text!r}: {where} is a value, not a section")
            else:
                raise CaseError(f"--set {text!r}: {where} is a value, not a section")
        last = path[-1]
        if isinstance(node, list):
            if not last.isdigit() or int(last) >= len(node):
                raise CaseError(f"--set {text!r}: {last} is not an index of a list of {len(node)}")
            node[int(last)] = value
        else:
            node[last] = value
    return data


def case_from_dict(data: dict[str, Any], source: str = "<dict>") -> Case:
    try:
        return Case.model_validate(data)
    except ValidationError as err:
        raise CaseError(_format_errors(err, source)) from None


def load_case(path: str | Path, overrides: list[str] | None = None) -> Case:
    """Read a TOML case file, apply ``KEY=VALUE`` overrides, validate. Raises ``CaseError``."""
    path = Path(path)
    text = read_case_text(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise CaseError(f"case file {path} is not valid TOML: {err}") from None
    if "name" not in data and not re.fullmatch(NAME_PATTERN, path.stem):
        data["name"] = path.stem
        if not any(parse_override(o)[0] == ["name"] for o in overrides or []):
            raise CaseError(
                f"name: the case gives no name, and its default, the case file's name {path.stem!r}, is not a run "
                "name (letters, digits, '_', '.' and '-' only: it names the output folder); set name = \"...\" in "
                f"{path} (e.g. name = \"{re.sub(r'[^A-Za-z0-9_.-]+', '_', path.stem).strip('_') or 'case'}\") or "
                "rename the file")
    data.setdefault("name", path.stem)
    apply_overrides(data, overrides or [])
    _meshes_relative_to(data, path.parent)
    return case_from_dict(data, str(path))


def read_case_text(path: Path) -> str:
    """The text of a case file: a regular file of at most CASE_FILE_LIMIT bytes, UTF-8, read
    once. Raises ``CaseError`` for anything else (a FIFO, which would block, a device such as
    /dev/zero, which has no end, a folder, a file too large)."""
    try:
        kind = path.stat().st_mode
    except OSError as err:
        raise CaseError(f"cannot read case file {path}: {err.strerror or err}") from None
    if not stat.S_ISREG(kind):
        what = "a folder" if stat.S_ISDIR(kind) else "a FIFO" if stat.S_ISFIFO(kind) else \
            "a device" if stat.S_ISCHR(kind) or stat.S_ISBLK(kind) else "a socket" if stat.S_ISSOCK(kind) else "special"
        raise CaseError(f"case file {path} is not a regular file ({what}): give a TOML file")
    try:
        # O_NONBLOCK: should the path have become a FIFO since the stat, opening it does not wait
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as stream:
            if not stat.S_ISREG(os.fstat(stream.fileno()).st_mode):
                raise CaseError(f"case file {path} is not a regular file: give a TOML file")
            raw = stream.read(CASE_FILE_LIMIT + 1)
    except OSError as err:
        raise CaseError(f"cannot read case file {path}: {err.strerror or err}") from None
    if len(raw) > CASE_FILE_LIMIT:
        raise CaseError(f"case file {path} is larger than {CASE_FILE_LIMIT:,} bytes (1 MiB), the most a case file "
                        "may hold (a case is a page of settings; meshes go in their own files, geometry.domain)")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise CaseError(f"case file {path} is not UTF-8 text: byte {raw[err.start]:#04x} at offset {err.start} "
                        "(TOML files are UTF-8)") from None


def _meshes_relative_to(data: dict[str, Any], folder: Path) -> None:
    """Domain mesh files named relative to the case file, made absolute (so the run folder's
    case.toml still finds them)."""
    domain = data.get("geometry", {}).get("domain") if isinstance(data.get("geometry"), dict) else None
    for shape in domain if isinstance(domain, list) else []:
        if isinstance(shape, dict) and isinstance(shape.get("mesh"), str) and not Path(shape["mesh"]).is_absolute():
            shape["mesh"] = str((folder / shape["mesh"]).resolve())
