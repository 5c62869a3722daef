"""The sections of a case file that are plain settings: geometry, material, optimizer, solver,
output (the supports, loads, load cases and passive regions: ``setup.conditions``).

Units are the paper's (Table 1): mm, mg, us, kN. Every default is Table 1's value or the paper's
setting.
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, model_validator

from deto_lammps.mechanics.laws import LAW_NAMES, BondLaw

# solver.accuracy -> relative force tolerance, fixed by benchmarks/optimization.py on the base
# case (docs/performance.md, "Speed against accuracy"): fast, the fastest setting that converges with c within
# 1e-2 of the exact (Newton) optimum; balanced, within 1e-3 and a 0-1 design that differs from
# the exact one in < 5 % of the particles; accurate, within 1e-4. ftol 3e-3 no longer converges.
ACCURACY_FTOL = {"fast": 1e-3, "balanced": 3e-4, "accurate": 1e-5}
# solver.accuracy -> the largest estimated relative error of a design iteration's objective (and
# c) that the loop accepts (``optim.accuracy.settle`` refines an equilibrium above it): the same
# 1e-2 / 1e-3 / 1e-4 the presets hold c to. On the quick case no iteration's estimate reaches it
# at any preset (largest 3.3e-5); the inverter's output, held by void-dominated regions, exceeds it
# in about 1 iteration in 10 at balanced (docs/performance.md, "Error estimates").
ACCURACY_TARGET = {"fast": 1e-2, "balanced": 1e-3, "accurate": 1e-4}

# solver.load_steps = 'auto' for the nonlinear laws: from rest at the full load at once, Newton
# and FIRE can land on an equilibrium off the loading path (docs/developer/design-notes.md,
# *Smaller measurements behind the code*); in increments the path is kept
# and the limit load bracketed (solvers/path.py).
NONLINEAR_LOAD_STEPS = 10
# and under displacement control at least enough steps that each moves the displaced particles by no
# more than IMPOSED_STEP D: placed 3 mm (3 D) off in one go, the tip particles of a 45 x 15 cantilever
# start with their triangles inside out and FIRE does not untangle them (benchmarks/part2.py).
IMPOSED_STEP = 0.25


class Section(BaseModel):
    """A table of the case file: unknown keys and values of the wrong type are refused."""

    model_config = ConfigDict(extra="forbid", strict=True)


PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]

# The ranges in which the model's arithmetic means something. Lengths (D, tz) from 1 nm to 1 km
# and coordinates within 1e15 mm, so that squared distances (the neighbour search, the
# selectors) stay far from overflow and 1e-9 D, the tolerance of every "on the boundary" test,
# far from underflow. With chi_min >= CHI_MIN_LEAST, p <= 10 and k0 >= 1e-9 kN/mm the void's
# bond stiffness chi_min^2p k0 stays above 1e-189 kN/mm, a normal double with room for the
# products of small elongations the sensitivities take.
LENGTH_RANGE = (1e-6, 1e6)
COORDINATE_LIMIT = 1e15
STIFFNESS_RANGE = (1e-9, 1e12)
MASS_RANGE = (1e-12, 1e12)
CHI_MIN_LEAST = 1e-9
# A bond law's parameter a (1/mm) sets the elongation 1/a at which it departs from linear: a length
# of the same range as D, so that g(delta) ~ f(a delta)/a neither overflows (a -> 0) nor saturates
# within round-off of the rest length (a -> inf).
NONLINEARITY_RANGE = (1 / LENGTH_RANGE[1], 1 / LENGTH_RANGE[0])
Length = Annotated[float, Field(ge=LENGTH_RANGE[0], le=LENGTH_RANGE[1], allow_inf_nan=False)]
Coordinate = Annotated[float, Field(ge=-COORDINATE_LIMIT, le=COORDINATE_LIMIT, allow_inf_nan=False)]
# Points and vectors have one component per axis of the lattice (2 for hex, 3 for fcc); the
# case checks that they match (Case._dimensions).
Point = Annotated[list[Coordinate], Field(min_length=2, max_length=3)]
# Forces and imposed displacements: finite here, their magnitude bounded against k0 D and D by
# the case (Case._loads_in_range).
Vector = Annotated[list[Annotated[float, Field(allow_inf_nan=False)]], Field(min_length=2, max_length=3)]
Box = Annotated[list[Coordinate], Field(min_length=4, max_length=6)]
Circle = Annotated[list[Coordinate], Field(min_length=3, max_length=3)]
Sphere = Annotated[list[Coordinate], Field(min_length=4, max_length=4)]
Name = Annotated[str, Field(min_length=1, max_length=40, pattern=r"^[A-Za-z][A-Za-z0-9_]*$")]
Vertex = Annotated[list[Coordinate], Field(min_length=2, max_length=2)]

DOMAIN_SHAPES = ("box", "circle", "polygon", "sphere", "mesh")


class DomainShape(Section):
    """One shape of the design domain, added to or cut from what the entries before it leave
    (in order; a first entry that cuts cuts from the whole lattice). Coordinates in mm."""

    box: Annotated[list[Coordinate] | None,
                   Field(min_length=4, max_length=6, description="[xmin, xmax, ymin, ymax] (2D) or [xmin, xmax, "
                         "ymin, ymax, zmin, zmax] (3D) in mm")] = None
    circle: Annotated[Circle | None, Field(description="[x, y, radius] in mm (2D)")] = None
    polygon: Annotated[list[Vertex] | None, Field(min_length=3, description="[[x, y], ...] vertices in mm, in "
                                                  "order (2D; closed automatically)")] = None
    sphere: Annotated[Sphere | None, Field(description="[x, y, z, radius] in mm (3D)")] = None
    mesh: Annotated[str | None, Field(min_length=1, description="a closed triangle mesh file, STL or OBJ, in mm "
                                      "(3D; a path relative to the case file)")] = None
    cut: Annotated[bool, Field(description="false: add the shape to the domain; true: cut it out (a hole)")] = False

    @model_validator(mode="after")
    def _exactly_one(self):
        given = [k for k in DOMAIN_SHAPES if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of {', '.join(DOMAIN_SHAPES)} per domain entry (got {given or 'none'})")
        if self.box is not None:
            if len(self.box) not in (4, 6) or not all(self.box[2 * a] < self.box[2 * a + 1] for a in range(len(self.box) // 2)):
                raise ValueError(f"box must be [xmin, xmax, ymin, ymax(, zmin, zmax)] with min < max, got {self.box}")
        for name, n in (("circle", 2), ("sphere", 3)):
            value = getattr(self, name)
            if value is not None and not value[n] > 0:
                raise ValueError(f"{name} radius must be > 0, got {value}")
        if self.mesh is not None and not self.mesh.lower().endswith((".stl", ".obj")):
            raise ValueError(f"mesh = {self.mesh!r}: give an .stl or .obj file")
        return self

    @property
    def kind(self) -> str:
        return next(k for k in DOMAIN_SHAPES if getattr(self, k) is not None)

    def dimension_problem(self, dim: int) -> str | None:
        if self.box is not None and len(self.box) != 2 * dim:
            return f"box has {len(self.box)} numbers, but the lattice is {dim}D: give {2 * dim}"
        if dim == 3 and self.kind in ("circle", "polygon"):
            return f"{self.kind} is a 2D shape; a 3D (fcc) domain takes box, sphere and mesh"
        if dim == 2 and self.kind in ("sphere", "mesh"):
            return f"{self.kind} is a 3D shape; a 2D (hex) domain takes box, circle and polygon"
        return None


class Geometry(Section):
    lattice: Annotated[
        Literal["hex", "fcc"],
        Field(description="'hex': disks on the paper's hexagonal lattice (2D); 'fcc': spheres in a face-centred "
              "cubic packing, nelz hexagonal layers stacked ABC along z (3D)"),
    ] = "hex"
    nelx: Annotated[int, Field(ge=2, description="particles in the long rows (along x)")] = 135
    nely: Annotated[int, Field(ge=1, description="number of rows (along y) in a layer")] = 45
    nelz: Annotated[int, Field(ge=1, description="number of close-packed layers along z (fcc only)")] = 1
    D: Annotated[Length, Field(description="particle diameter = bond rest length, mm (1e-6 to 1e6)")] = 1.0
    domain: Annotated[
        list[DomainShape],
        Field(description="the design domain as shapes added and cut in order ([[geometry.domain]]: box, circle, "
              "polygon in 2D; box, sphere, mesh in 3D; cut = true for a hole): particles of the nelx x nely (x nelz) "
              "lattice exist only inside it, bonds only between them. Empty: the whole lattice"),
    ] = []
    symmetry: Annotated[
        list[Annotated[str, Field(pattern=r"^\s*[xyz]\s*=\s*([-+0-9.eE]+|mid)\s*$")]],
        Field(description="mirror planes of the structure, e.g. ['x = 67.5'] or ['x = mid'] (the mid-plane of the "
              "particles): only the part on the low side of "
              "each plane is modelled, with the exact symmetric conditions, and every report (c, volume, "
              "reactions, dumps, pictures) is of the whole structure; supports, loads and passive regions are "
              "given for the whole and must be symmetric"),
    ] = []

    @model_validator(mode="after")
    def _layers(self):
        if self.lattice == "hex" and self.nelz != 1:
            raise ValueError(f"nelz = {self.nelz}: layers along z are for lattice = 'fcc' (3D); the hex lattice "
                             "is one layer of disks (its thickness is material.tz)")
        problems = [f"domain[{i}]: {why}" for i, shape in enumerate(self.domain)
                    if (why := shape.dimension_problem(self.dim))]
        if problems:
            raise ValueError("; ".join(problems))
        planes = [plane_of(text) for text in self.symmetry]
        for axis, _ in planes:
            if axis >= self.dim:
                raise ValueError("symmetry: a plane z = c needs a 3D (fcc) lattice; the hex lattice is 2D")
        if len({a for a, _ in planes}) != len(planes):
            raise ValueError(f"symmetry = {self.symmetry}: at most one plane per axis")
        return self

    @property
    def planes(self) -> list[tuple[int, float | None]]:
        """The symmetry planes as (axis index, coordinate in mm; None: the particles' mid-plane)."""
        return [plane_of(text) for text in self.symmetry]

    @property
    def dim(self) -> int:
        """2 (hex) or 3 (fcc)."""
        return 3 if self.lattice == "fcc" else 2


def plane_of(text: str) -> tuple[int, float | None]:
    """'x = 67.5' -> (0, 67.5); 'y = mid' -> (1, None), the particles' mid-plane."""
    axis, value = text.split("=")
    return "xyz".index(axis.strip()), None if value.strip() == "mid" else float(value)


class Material(Section):
    k0: Annotated[float, Field(ge=STIFFNESS_RANGE[0], le=STIFFNESS_RANGE[1], allow_inf_nan=False,
                               description="base bond stiffness, kN/mm (1e-9 to 1e12)")] = 100.0
    p: Annotated[float, Field(ge=1, le=10, description="penalisation exponent of Eq. 12")] = 2.0
    m: Annotated[float, Field(ge=MASS_RANGE[0], le=MASS_RANGE[1], allow_inf_nan=False,
                              description="particle mass, mg (1e-12 to 1e12)")] = 1.0
    tz: Annotated[Length, Field(description="out-of-plane thickness of a 2D (hex) model, mm (1e-6 to 1e6)")] = 1.0
    law: Annotated[
        Literal[LAW_NAMES],  # type: ignore[valid-type]
        Field(description="bond law U = k g(r - r0) (deto_lammps.laws): " + ", ".join(LAW_NAMES)),
    ] = "harmonic"
    a: Annotated[
        Annotated[float, Field(ge=NONLINEARITY_RANGE[0], le=NONLINEARITY_RANGE[1], allow_inf_nan=False)] | None,
        Field(description="nonlinearity parameter of the bond law, 1e-6 to 1e6 1/mm: the law departs from linear "
              "at |r - r0| ~ 1/a"),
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


class Optimizer(Section):
    f: Annotated[float, Field(gt=0, lt=1, description="target volume fraction, sum chi = f N")] = 0.6
    rmin: Annotated[
        Union[Literal["off"], PositiveFloat],
        Field(description="filter radius of Eq. 20 in mm, or 'off'"),
    ] = 1.5
    chi_min: Annotated[float, Field(ge=CHI_MIN_LEAST, lt=1, description="lower bound of chi, 1e-9 to below f (a "
                                    "void bond's stiffness is chi_min^2p k0)")] = 1e-3
    move: Annotated[float, Field(gt=0, le=1, description="OC move limit on chi per iteration")] = 0.2
    damping: Annotated[float, Field(ge=0.01, le=1, description="OC exponent alpha of Eq. 5, 0.01 to 1")] = 0.5
    tol: Annotated[float, Field(gt=0, lt=1, description="stop when max |chi_new - chi_old| <= tol")] = 4e-3
    max_iterations: Annotated[int, Field(ge=1, description="design iterations cap")] = 1000
    method: Annotated[
        Literal["oc", "mma"],
        Field(description="'oc': optimality criteria (Eq. 5; one volume constraint); 'mma': the method of moving "
              "asymptotes (Svanberg), any objective and several constraints, move limit optimizer.move"),
    ] = "oc"
    filter: Annotated[
        Literal["sensitivity", "density"],
        Field(description="'sensitivity': Eq. 20 on dc (the paper's); 'density': Eq. 20's weights applied to the "
              "design variables, the particles' chi being their weighted mean (exact sensitivities)"),
    ] = "sensitivity"
    projection: Annotated[
        bool,
        Field(description="Heaviside projection of the density-filtered design (Wang, Lazarov and Sigmund 2011), "
              "with beta doubled every beta_every iterations (or on convergence) up to beta_max: black-and-white "
              "designs without thresholding; needs filter = 'density'"),
    ] = False
    beta: Annotated[float, Field(ge=0.1, le=1000, description="projection sharpness at the start")] = 1.0
    beta_max: Annotated[float, Field(ge=0.1, le=1000, description="projection sharpness at the end")] = 32.0
    beta_every: Annotated[int, Field(ge=1, description="double beta every N design iterations, or sooner when "
                                     "the design meets optimizer.tol")] = 50
    eta: Annotated[float, Field(gt=0, lt=1, description="projection threshold")] = 0.5

    @model_validator(mode="after")
    def _bounds(self):
        if self.chi_min >= self.f:
            raise ValueError(f"chi_min ({self.chi_min}) must be below f ({self.f})")
        if self.projection and self.filter != "density":
            raise ValueError("projection = true projects the density-filtered design: set filter = 'density'")
        if self.beta_max < self.beta:
            raise ValueError(f"beta_max ({self.beta_max:g}) must be >= beta ({self.beta:g})")
        return self


class Solver(Section):
    engine: Annotated[
        Literal["lammps", "newton", "linear"],
        Field(description="'lammps' (energy minimisation), 'newton' (exact, geometrically nonlinear), 'linear' (exact, small displacements)"),
    ] = "lammps"
    min_style: Annotated[Literal["fire", "cg"], Field(description="LAMMPS minimiser")] = "fire"
    accuracy: Annotated[
        Literal["fast", "balanced", "accurate"],
        Field(description="preset for ftol, fixed by benchmarks/optimization.py (docs/performance.md): fast 1e-3, "
              "balanced 3e-4, accurate 1e-5 of the largest load; and for the estimated relative error of each "
              "design iteration's objective (and c) above which its equilibrium is refined: fast 1e-2, "
              "balanced 1e-3, accurate 1e-4 (the final and 0-1 figures: 1e-5 whatever the preset)"),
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
              "tolerances (the cold start, the early design iterations), and every other one from a chord "
              "step on a recent factorisation of it; FIRE settles the rest (base case: the exact loop's 752 "
              "design iterations, 3,191 FIRE steps; without: 995 iterations, 147,267 steps)"),
    ] = True
    predictor_solver: Annotated[
        Literal["auto", "lu", "amg", "petsc", "mumps"],
        Field(description="how the predictor solves with the tangent: 'lu' (a sparse LU, exact, on every MPI rank; "
              "its fill grows faster than N: 11 GB at 1e6 particles in 2D, 3.3 GB at 3e4 spheres), 'amg' "
              "(conjugate gradients preconditioned by smoothed-aggregation multigrid, pyamg: memory linear in N, "
              "slower per solve, serial: on several MPI ranks each rank holds the whole hierarchy), 'petsc' (PETSc "
              "through petsc4py: conjugate gradients preconditioned by GAMG with the rigid-body modes, the tangent's "
              "rows shared out between the MPI ranks, so its memory and work divide), 'mumps' (PETSc's MUMPS "
              "Cholesky over the ranks, exact, where PETSc has MUMPS), 'auto' (on several ranks petsc where "
              "petsc4py is installed once an LU of the whole would take 2 s, about 6e4 particles in 2D; else lu "
              "where its estimated peak fits this node's memory, then petsc where installed, then amg); deto "
              "check says which and why"),
    ] = "auto"
    bond_coefficients: Annotated[
        Literal["auto", "memory", "text", "weights"],
        Field(description="how bond stiffness reaches LAMMPS each iteration: 'memory' (copied from the "
              "array by the package's bond_style deto plugin, exact), 'text' (bond_coeff lines through "
              "an include file), 'weights' (one bond type for all bonds and a per-atom weight w = chi^p: "
              "the plugin forms k0 w_i w_j, equal to each bond's stiffness to a few units in the last "
              "place; no per-bond coefficient), 'auto' (memory where the plugin builds, else text)"),
    ] = "auto"
    adjoint: Annotated[
        Literal["tangent", "perturbed"],
        Field(description="LAMMPS engine, the adjoint of a displacement objective: 'tangent' (a sparse solve with "
              "the exact tangent at LAMMPS's equilibrium, on one process), 'perturbed' (central differences of two "
              "equilibria under the dead loads +- 0.1 x the largest load along the adjoint load, each minimised by "
              "LAMMPS from the current one at 0.1 x ftol); accuracy and cost: docs/guides/objectives.md"),
    ] = "tangent"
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


class Output(Section):
    dump_every: Annotated[int, Field(ge=0, description="write a dump every N design iterations (0: final only)")] = 50
    progress: Annotated[bool, Field(description="print one line per design iteration")] = True
    checkpoint_every: Annotated[
        int, Field(ge=0, description="write checkpoint.npz every N design iterations for --resume (0: only where "
                   "the design iterations end or stop)")
    ] = 10
    stress: Annotated[bool, Field(description="add per-particle stress (GPa) to the dumps and a stress map")] = False
    zero_one: Annotated[
        bool, Field(description="also threshold the final design to 0-1 (round(f N) solid; projected: filtered chi >= eta), re-solve and report its c")
    ] = True
    pictures: Annotated[bool, Field(description="write design.png, convergence.png (and stress.png) at the end")] = True
