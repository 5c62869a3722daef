"""How large a case's model is and how much memory its run needs, known before anything is built.

A typo's worth of zeros (``geometry.nelx = 100000``) must end in a sentence naming the numbers,
not in numpy's ``ArrayMemoryError`` after minutes of allocation, and a model that cannot fit must
be refused before it takes the node down. The peak resident memory of a run grows about linearly
with its particle count, except a sparse LU's, whose fill grows faster (steeply in 3D); the
figures in ``PER_PARTICLE`` were fitted to the peaks of one-iteration runs
(``python benchmarks/memory.py``, docs/performance.md).

Every MPI rank holds the whole model today (positions, bonds, per-bond arrays), so most of the
peak per rank does not fall with the number of ranks (the filter's rows are the exception:
``ROW_LOCAL_BYTES``), and the ranks of one node together need that many
times the peak. The predictor is the exception on several ranks: ``petsc`` and ``mumps``
(``solvers.tangent``) have PETSc hold each rank's rows of the tangent and their share of the
hierarchy (factors).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from deto_lammps.errors import CaseError
from deto_lammps.mechanics.lattice import particle_count
from deto_lammps.solvers import tangent  # by module: the tests replace its petsc_installed
from deto_lammps.solvers.assembly import factorisation_seconds

BASE_BYTES = 150e6
"""Python, numpy, scipy and a LAMMPS instance before any model (docs/performance.md)."""
PER_PARTICLE = {
    # (engine, dim, what it holds): (bytes per particle at N_ref, N_ref, growth exponent), fitted
    # to the peaks of docs/performance.md, *Peak memory of a run*
    ("lammps", 2, "lu"): (10.95e3, 1_000_000, 0.092),
    ("lammps", 2, "fire"): (1.6e3, 1_000_000, 0.0),
    ("lammps", 3, "lu"): (106e3, 30_000, 0.68),
    ("lammps", 3, "fire"): (8.0e3, 100_000, 0.0),
    ("newton", 2, "lu"): (11.7e3, 100_000, 0.16),
    ("newton", 3, "lu"): (106e3, 30_000, 0.68),         # as the predictor's LU
}
"""Peak resident bytes per particle of a run above BASE_BYTES, by engine, dimension and what it
holds to solve with the tangent: ``lu`` a sparse LU (the Newton engine always; LAMMPS with
``solver.predictor`` and the harmonic law), ``amg`` a multigrid hierarchy (``AMG_BYTES`` more than
FIRE alone), ``fire`` nothing. As ``b (N / N_ref) ** e``, fitted through one-iteration runs
(``python benchmarks/memory.py``): the LU's fill grows faster than N, steeply in 3D."""
AMG_BYTES = {2: 2.6e3, 3: 4.0e3}
"""Bytes per particle of the predictor's multigrid hierarchy, the tangent's assembly and CG's
vectors, above FIRE alone: fitted to whole runs in 2D and 3D (docs/performance.md, *Peak memory
of a run* and *Three dimensions*)."""
FIRE_REPLICATED_BYTES = {2: 1.6e3, 3: 1.2e3}
"""Of FIRE's figure (``PER_PARTICLE``), the bytes per particle every rank holds whatever the
ranks; LAMMPS's atoms and bonds, the rest, are shared out among them. 3D fitted to FIRE alone on
one and two ranks (docs/performance.md, *Three dimensions*); 2D taken as all replicated (not
measured)."""
ROW_LOCAL_BYTES = {2: 90.0, 3: 240.0}
"""Of FIRE_REPLICATED_BYTES, the bytes per particle of which each rank holds only its share: the
filter's rows (``optim.filters.RowWeights``; 7 weights a row in 2D, 19 in 3D at rmin = 1.5 D,
12 bytes each, and the row pointers), divided among the ranks with LAMMPS's atoms."""
PETSC_REPLICATED_BYTES = {2: 1.45e3, 3: 11e3}
"""Bytes per particle of the whole model that ``petsc`` and ``mumps`` hold on every rank above
FIRE alone: the assembly pattern, the bond geometry and blocks of the Newton step, its whole
vectors and the near null space (each rank assembles only its rows of the tangent). 2D fitted to
whole runs on one and two ranks (``python benchmarks/ranks.py``, docs/performance.md, *The
tangent solvers side by side*). 3D a scaled estimate that bounds the measured runs: there the share that does not fall
with the ranks is larger than this split of it (what a rank-local loop would remove)."""
PETSC_BYTES = {2: 1.8e3, 3: 4.0e3}
"""Bytes per particle that PETSc holds for ``petsc`` (the tangent's rows, GAMG's hierarchy, CG's
vectors), divided among the ranks: 2D the larger of the one- and two-rank figures of
docs/performance.md (*The tangent solvers side by side*); 3D taken as ``AMG_BYTES``'s (not
measured)."""
HOLDS = ("lu", "amg", "petsc", "mumps", "fire")
MARGIN = 1.1
"""The estimate is the fit times this, so that it bounds the measurements it was fitted to."""
LATTICE_BYTES = 400.0
"""Peak bytes per particle of building the lattice alone (positions, k-d tree, bond pairs): what
the bounding lattice of a ``geometry.domain`` needs before the cut."""
WARN_SHARE = 0.8
"""A run estimated above this share of the available memory is warned about, above 1 refused."""


@dataclass(frozen=True)
class ModelSize:
    """Particles and bonds of a model, and whether each count is exact (``False``: an upper
    bound, e.g. the bounding lattice of a ``geometry.domain``)."""

    n_particles: int
    n_bonds: int
    dim: int
    particles_exact: bool = True
    bonds_exact: bool = True


def hex_bond_count(nelx: int, nely: int) -> int:
    """Nearest-neighbour bonds of the hexagonal lattice: ``nelx - 1`` along a long row, ``nelx - 2``
    along a short one, and two from every disk of a short row to each neighbouring long row."""
    long_rows = (nely + 1) // 2
    short_rows = nely - long_rows
    return long_rows * (nelx - 1) + short_rows * (nelx - 2) + (nely - 1) * 2 * (nelx - 1)


def size_of(geometry) -> ModelSize:
    """The model a case's ``[geometry]`` asks for, counted without building it. 3D bond counts
    are the upper bound 6 N (12 neighbours a sphere inside the packing)."""
    exact = not getattr(geometry, "domain", [])
    if getattr(geometry, "lattice", "hex") == "fcc":
        n = particle_count(geometry.nelx, geometry.nely, geometry.nelz)
        return ModelSize(n, 6 * n, 3, particles_exact=exact, bonds_exact=False)
    return ModelSize(particle_count(geometry.nelx, geometry.nely), hex_bond_count(geometry.nelx, geometry.nely),
                     2, particles_exact=exact, bonds_exact=exact)


def size_of_lattice(lattice) -> ModelSize:
    return ModelSize(lattice.n_particles, lattice.n_bonds, lattice.dim)


def _per_particle(engine: str, dim: int, holds: str, n: int) -> float:
    if engine != "lammps":
        holds = "lu"
    b, n_ref, e = PER_PARTICLE[(engine if engine == "lammps" else "newton", dim, "fire" if holds == "amg" else holds)]
    return MARGIN * (b * (max(n, 1) / n_ref) ** e + (AMG_BYTES[dim] if holds == "amg" else 0.0))


def peak_bytes_per_rank(size: ModelSize, engine: str, holds: str = "lu", ranks: int = 1) -> float:
    """Estimated peak resident memory of one rank of a run (bytes); ``holds``: what the LAMMPS
    engine's predictor solves with (``HOLDS``; the exact engines always hold an LU). ``petsc``
    and ``mumps`` hold the replicated model (FIRE's figure on ``ranks`` ranks), the whole tangent
    on every rank (PETSC_REPLICATED_BYTES) and their share of what PETSc holds (PETSC_BYTES, or
    the LU's fill for MUMPS's factors); FIRE shares LAMMPS's atoms out; the rest does not depend
    on ``ranks``."""
    n = size.n_particles
    if engine == "lammps" and holds in ("petsc", "mumps"):
        replicated = _fire_per_rank(size.dim, n, ranks) + MARGIN * PETSC_REPLICATED_BYTES[size.dim]
        if holds == "petsc":
            held = MARGIN * PETSC_BYTES[size.dim]
        else:  # MUMPS's factors: about SuperLU's fill, shared out
            held = _per_particle(engine, size.dim, "lu", n) - _per_particle(engine, size.dim, "fire", n)
        return BASE_BYTES + replicated * n + held * n / max(ranks, 1)
    if engine == "lammps" and holds == "fire":
        return BASE_BYTES + _fire_per_rank(size.dim, n, ranks) * n
    return BASE_BYTES + _per_particle(engine, size.dim, holds, n) * n


def _fire_per_rank(dim: int, n: int, ranks: int) -> float:
    """FIRE's bytes per particle (of the whole model) on one of ``ranks`` ranks: the replicated
    share whole, LAMMPS's share and the filter's rows divided among the ranks (FIRE_REPLICATED_BYTES,
    ROW_LOCAL_BYTES)."""
    whole = _per_particle("lammps", dim, "fire", n)
    replicated = min(whole, MARGIN * (FIRE_REPLICATED_BYTES[dim] - ROW_LOCAL_BYTES[dim]))
    return replicated + (whole - replicated) / max(ranks, 1)


def _meminfo_available() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    return None


def _cgroup_available() -> float | None:
    """What a cgroup (SLURM's, a container's) still allows this process tree, or None."""
    for limit_file, usage_file in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                                   ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                                    "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            limit = Path(limit_file).read_text().strip()
            if limit == "max" or float(limit) >= 2.0**60:
                return None
            return float(limit) - float(Path(usage_file).read_text().strip())
        except (OSError, ValueError):
            continue
    return None


def available_bytes() -> float | None:
    """Memory this node can still give the run (bytes): the smaller of the kernel's MemAvailable
    and a cgroup limit; None where neither can be read."""
    known = [v for v in (_meminfo_available(), _cgroup_available()) if v is not None]
    return min(known) if known else None


def ranks_on_this_node() -> int:
    """MPI ranks of this job on this node (1 outside mpiexec)."""
    for var in ("MPI_LOCALNRANKS", "OMPI_COMM_WORLD_LOCAL_SIZE", "PMI_LOCAL_SIZE"):
        if var in os.environ:
            return max(1, int(os.environ[var]))
    from deto_lammps.runtime.comm import world

    return world().Get_size()


def gb(n_bytes: float) -> str:
    """Bytes as GB (TB from 1e4 GB on), three significant figures."""
    return f"{n_bytes / 1e9:.3g} GB" if n_bytes < 1e13 else f"{n_bytes / 1e12:.3g} TB"


def largest_fitting(budget: float, engine: str, dim: int, holds: str = "lu", ranks: int = 1) -> int:
    """The most particles whose run fits ``budget`` bytes on one rank (a bisection on the estimate)."""
    def fits(n: int) -> bool:
        return peak_bytes_per_rank(ModelSize(n, 0, dim), engine, holds, ranks) <= budget

    low, high = 0, 1
    while fits(high):
        low, high = high, 2 * high
    while high - low > 1:
        mid = (low + high) // 2
        low, high = (mid, high) if fits(mid) else (low, mid)
    return low


class ModelTooLarge(CaseError):
    """A model whose run cannot fit in the memory of this node."""


@dataclass(frozen=True)
class MemoryEstimate:
    size: ModelSize
    engine: str
    ranks: int
    per_rank: float
    available: float | None
    holds: str = "lu"

    @property
    def node_total(self) -> float:
        return self.per_rank * self.ranks

    @property
    def fits(self) -> bool:
        return self.available is None or self.node_total <= self.available

    @property
    def tight(self) -> bool:
        return self.available is not None and self.node_total > WARN_SHARE * self.available

    def describe(self) -> str:
        """One line: counts, the estimated peak per rank, and what the node has."""
        about = "" if self.size.particles_exact else "up to "
        bonds = "" if self.size.bonds_exact else "up to "
        shared = self.holds in ("petsc", "mumps") and self.ranks > 1
        between = f" shared between {self.ranks} ranks" if shared else ""
        held = ("" if self.engine != "lammps" else {
            "lu": ", the predictor by LU", "fire": ", FIRE alone", "amg": ", the predictor by AMG",
            "petsc": f", the predictor by PETSc's GAMG and CG{between}",
            "mumps": f", the predictor by MUMPS{between}"}[self.holds])
        text = (f"{about}{self.size.n_particles:,} particles, {bonds}{self.size.n_bonds:,} bonds; estimated peak "
                f"memory {gb(self.per_rank)} per rank (engine {self.engine}{held}; every rank holds the whole "
                f"model{'' if shared else ', the predictor too'})")
        if self.ranks > 1:
            text += f", {gb(self.node_total)} for the {self.ranks} ranks of this node"
        if self.available is not None:
            text += f"; this node has {gb(self.available)} available"
        return text

    def refusal(self, geometry=None) -> str:
        most = largest_fitting(self.available / self.ranks, self.engine, self.size.dim, self.holds, self.ranks)
        keys = "geometry.nelx, nely" + (", nelz" if self.size.dim == 3 else "")
        if geometry is not None and most > 0:
            scale = (most / self.size.n_particles) ** (1.0 / self.size.dim)
            shrunk = [("nelx", geometry.nelx), ("nely", geometry.nely)] + (
                [("nelz", geometry.nelz)] if self.size.dim == 3 else [])
            keys += " (e.g. " + ", ".join(f"{k} = {max(2, int(v * scale))}" for k, v in shrunk) + \
                " keeps the proportions)"
        return (f"the model does not fit in memory: {self.describe()}. At most about {most:,} particles fit "
                f"here on {self.ranks} rank(s): check {keys}, or run on a node with more memory")


def estimate(size: ModelSize, engine: str, ranks: int | None = None, holds: str = "lu") -> MemoryEstimate:
    ranks = ranks_on_this_node() if ranks is None else ranks
    return MemoryEstimate(size, engine, ranks, peak_bytes_per_rank(size, engine, holds, ranks), available_bytes(),
                          holds)


def ensure_fits(size: ModelSize, engine: str, ranks: int | None = None, geometry=None,
                holds: str = "lu") -> MemoryEstimate:
    """The estimate; raises ``ModelTooLarge`` (naming the numbers and what would fit, in
    ``geometry``'s keys when given) when the ranks of this node would need more than it has."""
    est = estimate(size, engine, ranks, holds)
    if not est.fits:
        raise ModelTooLarge(est.refusal(geometry))
    return est


def holds(case, size: ModelSize | None = None, ranks: int = 1) -> list[str]:
    """What a run of ``case`` may hold to solve with the tangent, preferred first: the exact
    engines an LU; LAMMPS's predictor (harmonic law only) what ``solver.predictor_solver`` names
    (``auto``: ``predictor_preference``), and FIRE alone as the last resort."""
    if case.solver.engine != "lammps":
        return ["lu"]
    if not case.solver.predictor or case.material.law != "harmonic":
        return ["fire"]
    asked = case.solver.predictor_solver
    if asked == "auto":
        return predictor_preference(size, ranks) + ["fire"]
    return [asked, "fire"]


PETSC_FROM_SECONDS = 2.0
"""On several ranks ``auto`` prefers PETSc once one LU of the whole tangent would take this long
(``assembly.factorisation_seconds``: about 6e4 particles in 2D, 7e3 spheres in 3D); below it the
LU on every rank costs little and its step is exact, also on an indefinite tangent, where CG
falls back on the tangent's positive semi-definite part. From this size on, sharing the tangent
out pays in time and memory per rank (docs/performance.md, *Several ranks*)."""


def predictor_preference(size: ModelSize | None, ranks: int) -> list[str]:
    """``solver.predictor_solver = "auto"``'s order. Where petsc4py is installed: on several ranks
    PETSc first once an LU of the whole costs PETSC_FROM_SECONDS (its solve's memory and work
    divide among the ranks; the LU on every rank does not), else the LU first, then PETSc; on one
    rank the LU, then PETSc (GAMG sets up and solves far faster than pyamg:
    benchmarks/tangent_solvers.py, docs/performance.md); then pyamg. Without it the LU, then pyamg."""
    if not tangent.petsc_installed():
        return ["lu", "amg"]
    costly = size is not None and factorisation_seconds(size.dim * size.n_particles, size.dim) >= PETSC_FROM_SECONDS
    return (["petsc", "lu"] if ranks >= 2 and costly else ["lu", "petsc"]) + ["amg"]


def predictor_holds(size: ModelSize, ranks: int) -> str:
    """What ``solver.predictor_solver = "auto"`` solves with: the first of ``predictor_preference``
    whose estimate fits this node's memory, else ``amg``."""
    for held in predictor_preference(size, ranks):
        if estimate(size, "lammps", ranks, held).fits:
            return held
    return "amg"


@dataclass(frozen=True)
class MemoryPlan:
    """What a run of a case will hold: its estimate, and when what the case asks would not fit,
    the ``overrides`` that make it fit (``--set`` items) with the ``asked`` estimate."""

    estimate: MemoryEstimate
    overrides: tuple[str, ...] = ()
    asked: MemoryEstimate | None = None

    @property
    def changed(self) -> bool:
        return bool(self.overrides)

    def note(self) -> str:
        what = {"amg": "the predictor solves by multigrid (solver.predictor_solver = 'amg')",
                "petsc": "the predictor solves by PETSc's GAMG and CG over the ranks (solver.predictor_solver = 'petsc')",
                "mumps": "the predictor solves by MUMPS over the ranks (solver.predictor_solver = 'mumps')",
                "fire": "solver.predictor turned off"}[self.estimate.holds]
        return (f"{what}: its LU would need {gb(self.asked.per_rank)} per rank ({gb(self.asked.node_total)} on "
                f"this node, which has {gb(self.asked.available)}); this run needs {gb(self.estimate.per_rank)} "
                f"({', '.join(self.overrides)} in its case.toml; or run on a node with more memory)")


def plan(case, size: ModelSize, ranks: int | None = None) -> MemoryPlan:
    """The memory a run of ``case`` (on ``size``) will hold on this node, or ``ModelTooLarge``:
    the first of ``holds(case)`` that fits."""
    ranks = ranks_on_this_node() if ranks is None else ranks
    options = holds(case, size, ranks)
    estimates = [estimate(size, case.solver.engine, ranks, h) for h in options]
    for i, est in enumerate(estimates):
        if est.fits:
            if i == 0:
                return MemoryPlan(est)
            change = {"amg": ("solver.predictor_solver=amg",),
                      "petsc": ("solver.predictor_solver=petsc",), "mumps": ("solver.predictor_solver=mumps",),
                      "lu": ("solver.predictor_solver=lu",), "fire": ("solver.predictor=false",)}[est.holds]
            return MemoryPlan(est, change, estimates[0])
    raise ModelTooLarge(estimates[-1].refusal(case.geometry))


def ensure_lattice_fits(geometry) -> None:
    """Before building the bounding lattice of a ``geometry.domain``: refuse a box whose lattice
    alone would not fit (the run's own check follows on the cut model's exact counts)."""
    size = size_of(geometry)
    available = available_bytes()
    need = BASE_BYTES + LATTICE_BYTES * size.n_particles
    if available is not None and need > available:
        raise ModelTooLarge(
            f"the lattice that geometry.domain is cut from does not fit in memory: {size.n_particles:,} particles "
            f"need about {gb(need)} to build, this node has {gb(available)} available; check geometry.nelx, nely"
            f"{', nelz' if size.dim == 3 else ''}")


def predictor_choice(case, plan: MemoryPlan) -> str | None:
    """What the LAMMPS engine's predictor solves with, and why, in one line (``deto check``);
    None where no predictor runs (another engine, ``solver.predictor`` off, a nonlinear law)."""
    held, ranks = plan.estimate.holds, plan.estimate.ranks
    if case.solver.engine != "lammps" or held == "fire" and not plan.changed:
        return None
    name = {"lu": "SuperLU on every rank", "amg": "pyamg's smoothed aggregation and CG, serial",
            "petsc": "PETSc's CG with GAMG, the tangent's rows shared out between the ranks",
            "mumps": "PETSc's MUMPS Cholesky, the tangent's rows shared out between the ranks",
            "fire": "none (FIRE alone)"}[held]
    asked = case.solver.predictor_solver
    if plan.changed:
        why = "what the case asks would not fit in memory (above)"
    elif asked != "auto":
        why = f"solver.predictor_solver = '{asked}'"
    elif held == "petsc" and ranks > 1:
        why = (f"auto on {ranks} ranks with petsc4py installed, a model whose LU would take "
               f"{PETSC_FROM_SECONDS:g} s or more")
    elif ranks > 1 and not tangent.petsc_installed():
        why = (f"auto on {ranks} ranks without petsc4py: every rank solves the whole tangent; to share it out, "
               f"{tangent.PETSC_INSTALL}")
    elif ranks > 1 and held == "lu":
        why = (f"auto on {ranks} ranks: a model whose LU takes under {PETSC_FROM_SECONDS:g} s, exact and cheap on "
               "every rank (solver.predictor_solver = 'petsc' shares it out)")
    elif held == "lu":
        why = "auto on one rank: the LU's estimated peak fits this node's memory"
    else:
        why = "auto: the LU's estimated peak would not fit this node's memory"
    if held in ("petsc", "mumps"):
        mismatch = tangent.petsc_mpi_mismatch()
        if mismatch is not None:
            why += f"; but {mismatch}"
    return f"{held} ({name}): {why}"
