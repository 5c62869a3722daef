"""The case file: TOML in, a validated and fully resolved ``Case`` out.

Units are the paper's (Table 1): mm, mg, us, kN, so energy is kN mm = J and stress GPa.
Every default below is Table 1's value or the paper's setting. Validation happens before
anything runs; a bad value raises ``CaseError`` naming the key, the value and what is allowed.
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from deto_lammps.errors import CaseError
from deto_lammps.mechanics.laws import LAW_NAMES, BondLaw

# The named points of a 2D (hex) lattice; both lattices also take the face names below.
NAMED_SELECTORS = (
    "bottom-left",
    "bottom-middle",
    "bottom-right",
    "top-left",
    "top-middle",
    "top-right",
    "left-mid",
    "right-mid",
    "center",
)
# Faces, edges and corners of the domain: up to one token per axis, joined by '-', each the
# axis and min, max or mid: 'xmin' (a face), 'xmax-ymin' (an edge), 'xmax-ymin-zmid' (the
# particles of that edge nearest the mid-plane z), 'xmid-ymax' (2D: the top particles nearest
# x = mid). min/max: the particles within a face depth of the extreme coordinate (D/2 along x,
# where rows start at D/2 or D; along y in fcc the offsets of the stacked layers); mid: those
# nearest the mid-plane of the domain.
FACE_PATTERN = r"^[xyz](min|max|mid)(-[xyz](min|max|mid)){0,2}$"


# solver.accuracy -> relative force tolerance, fixed by benchmarks/optimization.py on the base
# case (docs/performance.md, "Speed against accuracy"): fast, the fastest setting that converges with c within
# 1e-2 of the exact (Newton) optimum; balanced, within 1e-3 and a 0-1 design that differs from
# the exact one in < 5 % of the particles; accurate, within 1e-4. ftol 3e-3 no longer converges.
ACCURACY_FTOL = {"fast": 1e-3, "balanced": 3e-4, "accurate": 1e-5}

# solver.load_steps = 'auto' for the nonlinear laws: from rest at the full load at once, Newton
# and FIRE can land on an equilibrium off the loading path (measured on a 10 x 5 beam, a = 100:
# c 41 % off at a load just above the limit load of the path); in increments the path is kept
# and the limit load bracketed (solvers/path.py).
NONLINEAR_LOAD_STEPS = 10
# and under displacement control at least enough steps that each moves the displaced particles by no
# more than IMPOSED_STEP D: placed 3 mm (3 D) off in one go, the tip particles of a 45 x 15 cantilever
# start with their triangles inside out and FIRE does not untangle them (benchmarks/part2.py).
IMPOSED_STEP = 0.25




class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
# Points and vectors have one component per axis of the lattice (2 for hex, 3 for fcc); the
# case checks that they match (Case._dimensions).
Point = Annotated[list[Annotated[float, Field(allow_inf_nan=False)]], Field(min_length=2, max_length=3)]
Box = Annotated[list[Annotated[float, Field(allow_inf_nan=False)]], Field(min_length=4, max_length=6)]
Circle = Annotated[list[Annotated[float, Field(allow_inf_nan=False)]], Field(min_length=3, max_length=3)]
Sphere = Annotated[list[Annotated[float, Field(allow_inf_nan=False)]], Field(min_length=4, max_length=4)]
Name = Annotated[str, Field(min_length=1, max_length=40, pattern=r"^[A-Za-z][A-Za-z0-9_]*$")]


class Geometry(_Section):
    lattice: Annotated[
        Literal["hex", "fcc"],
        Field(description="'hex': disks on the paper's hexagonal lattice (2D); 'fcc': spheres in a face-centred "
              "cubic packing, nelz hexagonal layers stacked ABC along z (3D)"),
    ] = "hex"
    nelx: Annotated[int, Field(ge=2, description="particles in the long rows (along x)")] = 135
    nely: Annotated[int, Field(ge=1, description="number of rows (along y) in a layer")] = 45
    nelz: Annotated[int, Field(ge=1, description="number of close-packed layers along z (fcc only)")] = 1
    D: Annotated[PositiveFloat, Field(description="particle diameter = bond rest length, mm")] = 1.0

    @model_validator(mode="after")
    def _layers(self):
        if self.lattice == "hex" and self.nelz != 1:
            raise ValueError(f"nelz = {self.nelz}: layers along z are for lattice = 'fcc' (3D); the hex lattice "
                             "is one layer of disks (its thickness is material.tz)")
        return self

    @property
    def dim(self) -> int:
        """2 (hex) or 3 (fcc)."""
        return 3 if self.lattice == "fcc" else 2


class Material(_Section):
    k0: Annotated[PositiveFloat, Field(description="base bond stiffness, kN/mm")] = 100.0
    p: Annotated[float, Field(ge=1, le=10, description="penalisation exponent of Eq. 12")] = 2.0
    m: Annotated[PositiveFloat, Field(description="particle mass, mg")] = 1.0
    tz: Annotated[PositiveFloat, Field(description="out-of-plane thickness of a 2D (hex) model, mm")] = 1.0
    law: Annotated[
        Literal[LAW_NAMES],  # type: ignore[valid-type]
        Field(description="bond law U = k g(r - r0) (deto_lammps.laws): " + ", ".join(LAW_NAMES)),
    ] = "harmonic"
    a: Annotated[
        PositiveFloat | None,
        Field(description="nonlinearity parameter of the bond law, 1/mm: the law departs from linear at |r - r0| ~ 1/a"),
    ] = None

    @model_validator(mode="after")
    def _law_parameter(self):
        if self.law != "harmonic" and self.a is None:
            raise ValueError(
                f"law {self.law!r} needs its nonlinearity parameter a (1/mm), e.g. a = 10: the law departs "
                "from linear at bond elongations of about 1/a mm"
            )
        return self

    @property
    def bond_law(self) -> BondLaw:
        return BondLaw(self.law, 1.0 if self.a is None else float(self.a))


SELECTOR_KEYS = ("select", "at", "box", "circle", "sphere")


def face_tokens(name: str) -> list[str] | None:
    """'xmax-ymin' -> ['xmax', 'ymin']; None when ``name`` is not a face name."""
    if not re.fullmatch(FACE_PATTERN, name):
        return None
    tokens = name.split("-")
    return tokens if len({t[0] for t in tokens}) == len(tokens) else None


class Selector(_Section):
    """Particles picked by name, by the particle nearest a point, by a box, a circle (2D) or a
    sphere (3D), in mm."""

    select: Annotated[
        str | None,
        Field(description="a named point of the 2D lattice (" + ", ".join(NAMED_SELECTORS) + ") or a face, edge or "
              "corner: 'xmin', 'xmax-ymin', 'xmax-ymin-zmid' (tokens axis + min|max|mid joined by '-')"),
    ] = None
    at: Annotated[Point | None, Field(description="[x, y] (2D) or [x, y, z] (3D) in mm: the nearest particle(s)")] = None
    box: Annotated[Box | None, Field(description="[xmin, xmax, ymin, ymax] (2D) or [xmin, xmax, ymin, ymax, zmin, "
                                     "zmax] (3D) in mm")] = None
    circle: Annotated[Circle | None, Field(description="[x, y, radius] in mm (2D): the particles whose centre lies "
                                           "within radius of (x, y)")] = None
    sphere: Annotated[Sphere | None, Field(description="[x, y, z, radius] in mm (3D): the particles whose centre "
                                           "lies within radius of (x, y, z)")] = None

    @model_validator(mode="after")
    def _exactly_one(self):
        given = [k for k in SELECTOR_KEYS if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                f"give exactly one of 'select', 'at', 'box', 'circle' or 'sphere' (got {given or 'none'}); "
                f"select is one of {', '.join(NAMED_SELECTORS)} or a face such as 'xmin' or 'xmax-ymin'"
            )
        if self.select is not None and self.select not in NAMED_SELECTORS and face_tokens(self.select) is None:
            raise ValueError(
                f"select = {self.select!r} is not a name: use one of {', '.join(NAMED_SELECTORS)} (2D), or a face, "
                "edge or corner such as 'xmin', 'xmax-ymin', 'xmax-ymin-zmid' (axis x, y or z + min, max or mid, "
                "each axis at most once, joined by '-')")
        if self.box is not None:
            if len(self.box) not in (4, 6):
                raise ValueError(f"box must be [xmin, xmax, ymin, ymax] (2D) or [xmin, xmax, ymin, ymax, zmin, zmax] "
                                 f"(3D), got {len(self.box)} numbers")
            if not all(self.box[2 * a] <= self.box[2 * a + 1] for a in range(len(self.box) // 2)):
                raise ValueError(f"box must be [xmin, xmax, ymin, ymax(, zmin, zmax)] with min <= max, got {self.box}")
        if self.circle is not None and not self.circle[2] > 0:
            raise ValueError(f"circle must be [x, y, radius] with radius > 0, got {self.circle}")
        if self.sphere is not None and not self.sphere[3] > 0:
            raise ValueError(f"sphere must be [x, y, z, radius] with radius > 0, got {self.sphere}")
        return self

    def dimension_problems(self, dim: int) -> list[tuple[str, str]]:
        """(key, message) for each part of this selector that does not fit a ``dim``-D lattice."""
        out = []
        lattice = "the hex lattice is 2D" if dim == 2 else "the fcc lattice is 3D"
        if self.at is not None and len(self.at) != dim:
            out.append(("at", f"{len(self.at)} coordinates, but {lattice}: give [{', '.join('xyz'[:dim])}]"))
        if self.box is not None and len(self.box) != 2 * dim:
            out.append(("box", f"{len(self.box)} numbers, but {lattice}: give [xmin, xmax, ymin, ymax"
                        + (", zmin, zmax]" if dim == 3 else "]")))
        if self.circle is not None and dim == 3:
            out.append(("circle", "a circle selects in 2D; in 3D use sphere = [x, y, z, radius]"))
        if self.sphere is not None and dim == 2:
            out.append(("sphere", "a sphere selects in 3D; in 2D use circle = [x, y, radius]"))
        if self.select is not None:
            if dim == 3 and self.select in NAMED_SELECTORS:
                out.append(("select", f"{self.select!r} names a point of the 2D lattice; in 3D use faces, edges or "
                            "corners such as 'xmin', 'xmax-ymin' or 'xmax-ymin-zmid'"))
            if dim == 2 and "z" in self.select and self.select not in NAMED_SELECTORS:
                out.append(("select", f"{self.select!r} names z, but {lattice}"))
        return out


class Support(Selector):
    fix: Annotated[
        str,
        Field(pattern=r"^(x|y|z|xy|xz|yz|xyz)$",
              description="fixed displacement components, in order: 'y' roller on a horizontal surface, 'xy' "
              "hinge (2D); in 3D any of x, y, z ('xyz' clamps, 'z' holds a layer in its plane)"),
    ]
    displacement: Annotated[
        Point | None,
        Field(description="[ux, uy] (2D) or [ux, uy, uz] (3D) in mm imposed on the components this support "
              "holds (displacement control); a component it does not hold must be 0"),
    ] = None

    @model_validator(mode="after")
    def _displaced_components_are_held(self):
        if self.displacement is not None:
            for c, value in zip("xyz", self.displacement):
                if value != 0 and c not in self.fix:
                    raise ValueError(
                        f"displacement {self.displacement}: the {c} component is {value:g} mm but fix = {self.fix!r} "
                        f"does not hold {c}; add {c} to fix or set it to 0")
        return self


class Load(Selector):
    force: Annotated[Point, Field(description="total force [Fx, Fy] (2D) or [Fx, Fy, Fz] (3D) in kN, split evenly "
                                  "over the selected particles")]

    @model_validator(mode="after")
    def _nonzero(self):
        if not any(self.force):
            raise ValueError(f"force is {self.force}: a load must have a non-zero component")
        return self


class ImposedDisplacement(_Section):
    """A displacement one load case imposes on a support of the case, instead of the support's own."""

    support: Annotated[int, Field(ge=0, description="index of the [[supports]] entry (0-based)")]
    displacement: Annotated[Point, Field(description="[ux, uy] (2D) or [ux, uy, uz] (3D) in mm on the components "
                                         "that support holds")]


class LoadCase(_Section):
    """One load case: its own dead loads (and support displacements), the supports of the case;
    c = sum_l weight_l c_l."""

    name: Annotated[Name, Field(description="names its history column c_NAME and its dump final.NAME.dump")]
    weight: Annotated[float, Field(ge=0, allow_inf_nan=False, description="weight w_l of c_l in c = sum w_l c_l")] = 1.0
    loads: Annotated[list[Load], Field(description="the load case's dead loads (may be empty under displacement control)")] = []
    displacements: Annotated[
        list[ImposedDisplacement],
        Field(description="support displacements of this load case, replacing those of the [[supports]] entries named"),
    ] = []


class Passive(Selector):
    """Particles that are not design variables: chi = 1 (solid) or chi_min (void) throughout."""

    value: Annotated[Literal["solid", "void"], Field(description="'solid': chi = 1; 'void': chi = optimizer.chi_min")]


class Optimizer(_Section):
    f: Annotated[float, Field(gt=0, lt=1, description="target volume fraction, sum chi = f N")] = 0.6
    rmin: Annotated[
        Union[Literal["off"], PositiveFloat],
        Field(description="filter radius of Eq. 20 in mm, or 'off'"),
    ] = 1.5
    chi_min: Annotated[float, Field(gt=0, lt=1, description="lower bound of chi")] = 1e-3
    move: Annotated[float, Field(gt=0, le=1, description="OC move limit on chi per iteration")] = 0.2
    damping: Annotated[float, Field(gt=0, le=1, description="OC exponent alpha of Eq. 5")] = 0.5
    tol: Annotated[float, Field(gt=0, lt=1, description="stop when max |chi_new - chi_old| <= tol")] = 4e-3
    max_iterations: Annotated[int, Field(ge=1, description="design iterations cap")] = 1000

    @model_validator(mode="after")
    def _bounds(self):
        if self.chi_min >= self.f:
            raise ValueError(f"chi_min ({self.chi_min}) must be below f ({self.f})")
        return self


class Solver(_Section):
    engine: Annotated[
        Literal["lammps", "newton", "linear"],
        Field(description="'lammps' (energy minimisation), 'newton' (exact, geometrically nonlinear), 'linear' (exact, small displacements)"),
    ] = "lammps"
    min_style: Annotated[Literal["fire", "cg"], Field(description="LAMMPS minimiser")] = "fire"
    accuracy: Annotated[
        Literal["fast", "balanced", "accurate"],
        Field(description="preset for ftol, fixed by benchmarks/optimization.py (docs/performance.md): fast 1e-3, balanced 3e-4, accurate 1e-5 of the largest load"),
    ] = "balanced"
    ftol: Annotated[
        float | None,
        Field(gt=0, lt=1, description="force tolerance relative to the largest load on a particle: "
              "|f| <= ftol * max|F|; overrides the accuracy preset"),
    ] = None
    max_iterations: Annotated[int, Field(ge=1, description="minimiser iterations cap per equilibrium")] = 200000
    dt: Annotated[
        Union[Literal["auto"], PositiveFloat],
        Field(description="FIRE time step in us, or 'auto' to follow the stiffest bond every iteration"),
    ] = "auto"
    dmax: Annotated[PositiveFloat, Field(description="largest move of a particle per minimiser step, mm")] = 0.01
    warm_start: Annotated[bool, Field(description="start each equilibrium from the previous one")] = True
    predictor: Annotated[
        bool,
        Field(description="harmonic law on LAMMPS: start an equilibrium whose force residual exceeds 0.1 x the "
              "largest load from up to three Newton steps on the tangent (sparse LU), to within a few force "
              "tolerances (the cold start, the early design iterations); FIRE settles the rest"),
    ] = True
    bond_coefficients: Annotated[
        Literal["auto", "memory", "text"],
        Field(description="how bond stiffness reaches LAMMPS each iteration: 'memory' (copied from the "
              "array by the package's bond_style deto plugin, exact), 'text' (bond_coeff lines through "
              "an include file), 'auto' (memory where the plugin builds, else text)"),
    ] = "auto"
    load_steps: Annotated[
        Union[Literal["auto"], Annotated[int, Field(ge=1)]],
        Field(description="reach the load of a cold-started equilibrium (the first one) in N equal increments, "
              "each started from the last, so that nonlinear laws follow their stable branch; 'auto': "
              f"1 for the harmonic law, {NONLINEAR_LOAD_STEPS} for the others, and at least one step per "
              f"{IMPOSED_STEP:g} D of imposed displacement"),
    ] = "auto"

    @model_validator(mode="after")
    def _resolve_ftol(self):
        if self.ftol is None:
            self.ftol = ACCURACY_FTOL[self.accuracy]
        return self


class Output(_Section):
    dump_every: Annotated[int, Field(ge=0, description="write a dump every N design iterations (0: final only)")] = 50
    progress: Annotated[bool, Field(description="print one line per design iteration")] = True
    checkpoint_every: Annotated[
        int, Field(ge=0, description="write checkpoint.npz every N design iterations for --resume (0: never)")
    ] = 10
    stress: Annotated[bool, Field(description="add per-particle stress (GPa) to the dumps and a stress map")] = False
    zero_one: Annotated[
        bool, Field(description="also threshold the final design to 0-1 (round(f N) solid), re-solve and report its c")
    ] = True
    pictures: Annotated[bool, Field(description="write design.png, convergence.png (and stress.png) at the end")] = True


class Case(_Section):
    name: Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_.\-]+$",
                               description="the run's name: its default output folder ./NAME (default: the "
                               "case file's name)")] = "case"
    description: Annotated[str, Field(description="free text, kept in summary.json and case.toml")] = ""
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
    optimizer: Annotated[Optimizer, Field(description="SIMP and optimality criteria: volume fraction, filter, "
                                          "move limit, damping, stop rule")] = Optimizer()
    solver: Annotated[Solver, Field(description="the engine that finds each equilibrium and its tolerances")] = Solver()
    output: Annotated[Output, Field(description="what a run writes: dumps, checkpoints, stress, the 0-1 design, "
                                    "pictures")] = Output()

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

    def to_dict(self) -> dict[str, Any]:
        """Every parameter, defaults included, ready for JSON or TOML (no None values); a 3D case
        without material.tz, which only a 2D model has (so the dict validates again)."""
        data = self.model_dump(mode="json", exclude_none=True)
        if self.geometry.dim == 3:
            data["material"].pop("tz", None)
        return data

    @property
    def filter_radius(self) -> float | None:
        """Filter radius in mm, None when filtering is off."""
        return None if self.optimizer.rmin == "off" else float(self.optimizer.rmin)


def _format_errors(err: ValidationError, source: str) -> str:
    """One line per offending key; the branches of a union (e.g. 'off' or a number) merged."""
    by_key: dict[str, list[str]] = {}
    given: dict[str, str] = {}
    for e in err.errors():
        # pydantic adds the union branch tried ("literal['off']", "constrained-float") to the path
        parts = [p for p in e["loc"] if isinstance(p, int) or re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", str(p))]
        key = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in parts).lstrip(".") or "<top level>"
        if e["type"] == "extra_forbidden":
            msg = "unknown key (check the spelling: deto schema lists every key, and so does the case-file reference of the documentation)"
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
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise CaseError(f"cannot read case file {path}: {err}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise CaseError(f"case file {path} is not valid TOML: {err}") from None
    data.setdefault("name", path.stem)
    apply_overrides(data, overrides or [])
    return case_from_dict(data, str(path))
