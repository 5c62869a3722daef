"""Tangent solvers: the linear algebra of a Newton step K du = -dPi/dx, one interface for all.

A *tangent solver* is ``factor(K) -> factors`` and ``factors.solve(b, chord=False) -> du``
(``solvers.newton``); ``chord`` marks a solve with a tangent factorised at an earlier state or
design, which is an approximation already, so an iterative solver may stop sooner. Raising
``RuntimeError`` (from ``factor`` or ``solve``) says the tangent is unusable: singular, or
indefinite where the solver needs it definite; the Newton routine then tries its positive
semi-definite part. The solvers, chosen by ``solver.predictor_solver``:

* ``lu``: SuperLU (``assembly.factorize``), exact, every MPI rank the whole tangent's LU. What
  the pip-only install has; its fill grows faster than N.
* ``amg``: conjugate gradients preconditioned by pyamg's smoothed aggregation (``AmgSolve``),
  serial, memory linear in N: where an LU would not fit and PETSc is not installed.
* ``petsc``: PETSc through petsc4py (``PetscSolve``): conjugate gradients preconditioned by
  GAMG, set up for elasticity (``GAMG_OPTIONS``), the tangent distributed by rows over the MPI
  ranks, so that the solve's memory and work divide among them.
* ``mumps``: PETSc's MUMPS Cholesky (LDL^T), exact and distributed, where the PETSc at hand was
  built with MUMPS (``has_mumps``; the PyPI build without Fortran has not).

Every rank calls ``factor`` with the whole tangent (scipy, kN/mm), or under ``petsc`` and
``mumps`` on several ranks with its rows ``RowLayout.rows`` alone (``StiffnessAssembler(model, free, rows)``),
and ``solve`` with the whole right-hand side (kN), and gets the whole solution (mm) back, the
same bits on every rank; PETSc holds only its rank's rows. Stiffness kN/mm, forces kN, displacements mm.
"""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import scipy.sparse as sp

from deto_lammps.mechanics.rigid_modes import rigid_body_modes
from deto_lammps.solvers.assembly import factorize

TANGENT_SOLVERS = ("lu", "amg", "petsc", "mumps")
DISTRIBUTED = ("petsc", "mumps")
"""The solvers that share the tangent out over the MPI ranks."""
AMG_TOLERANCE = 1e-8  # relative residual of the conjugate gradients (the Newton step's, not the equilibrium's)
AMG_MAX_ITERATIONS = 300
PETSC_TOLERANCE = 1e-10
"""Relative (unpreconditioned) residual of a Newton step's CG under ``petsc``: tight, so that a
run on P ranks (whose GAMG aggregates differ from one rank's) takes the LU's Newton steps to
within 1e-9 and its c history follows a 1-rank run's."""
PETSC_CHORD_TOLERANCE = 1e-8
"""A chord step's: its tangent is of an earlier design, an approximation already (accepted only
where it lowers the residual and the potential; FIRE settles the rest): c as one rank's to 10
digits, in less time than at the Newton step's tolerance (docs/performance.md)."""
PETSC_MAX_ITERATIONS = 300
"""Past this a solve returns its last iterate (the predictor refuses a step that does not lower
the potential)."""
GAMG_OPTIONS = {
    "pc_gamg_type": "agg",
    # the default smoother (Chebyshev over Jacobi) made the preconditioner indefinite on 0-1
    # designs (void bonds 1e-9 of the solid's stiffness) after 6 iterations; SOR copes
    "mg_levels_ksp_type": "richardson",
    "mg_levels_pc_type": "sor",
    "pc_gamg_threshold": "0.0",
}
"""PETSc options of ``petsc``'s GAMG (under the prefix OPTIONS_PREFIX: a ``-deto_tangent_...``
option in PETSC_OPTIONS overrides one). With the rigid-body modes as its near null space
(without them CG did not converge: residual 0.13 after 300 iterations at 402,837 unknowns)."""
OPTIONS_PREFIX = "deto_tangent_"
PETSC_INSTALL = ("pip install mpich mpi4py && MPICC=$VIRTUAL_ENV/bin/mpicc PETSC_CONFIGURE_OPTIONS=--with-fc=0 "
                 "pip install petsc && pip install petsc4py  (docs/guides/mpi-and-clusters.md)")
"""How petsc4py is installed beside the lammps wheel (PETSc built against the mpich wheel's MPI)."""
PETSC_MISSING = ("solver.predictor_solver = '{asked}' needs petsc4py, built against the MPI that LAMMPS runs on: "
                 + PETSC_INSTALL + "; or set solver.predictor_solver = 'lu' (or 'auto')")


def petsc_installed() -> bool:
    """Whether petsc4py can be imported (without importing it: that initialises MPI)."""
    return importlib.util.find_spec("petsc4py") is not None


def load_petsc(comm=None):
    """petsc4py's ``PETSc``, initialised on the process's communicator (``runtime.comm``: ``comm``,
    default its ``world()``), so that PETSc's world is the one LAMMPS and the loop run on: the
    wheel's libmpi first (libpetsc's RUNPATH may name the venv it was built in), then mpi4py where
    installed. The first call initialises; later ones return the module."""
    from deto_lammps.runtime.comm import Serial, preload_mpi, world

    preload_mpi()
    comm = comm if comm is not None else world()
    import petsc4py

    if "petsc4py.PETSc" not in sys.modules:  # the first call: PETSc starts on the communicator
        petsc4py.init(comm=None if isinstance(comm, Serial) else comm)
    from petsc4py import PETSc

    return PETSc



def has_mumps() -> bool:
    """Whether the installed PETSc has MUMPS (``mumps``'s direct solver)."""
    return petsc_installed() and bool(load_petsc().Sys.hasExternalPackage("mumps"))


def near_null_space(lattice, free: np.ndarray) -> np.ndarray:
    """``(len(free), modes)``: the lattice's rigid-body modes on the free components (about its
    reference positions: near enough for a multigrid hierarchy)."""
    return np.column_stack([m.ravel()[free] for m in rigid_body_modes(lattice).values()])


class LuFactors:
    """A sparse LU's ``solve(b, chord)`` (the same solve for a chord step)."""

    def __init__(self, matrix):
        self.lu = factorize(matrix)

    def solve(self, b: np.ndarray, chord: bool = False) -> np.ndarray:
        return self.lu.solve(b)


class LuSolver:
    """The tangent solver by sparse LU (``assembly.factorize``): exact."""

    def factor(self, matrix) -> LuFactors:
        return LuFactors(matrix)


def multigrid_hierarchy(matrix: sp.csr_matrix, near_null: np.ndarray):
    """Smoothed-aggregation multigrid (pyamg) of ``matrix`` with the near null space
    ``near_null`` (rows: the matrix's). A ``runtime.progress`` phase."""
    import pyamg

    from deto_lammps.runtime.progress import phase

    with phase(f"multigrid setup on {matrix.shape[0]:,} unknowns"):
        # every connection strong (strength=None: the matrix itself, as "symmetric" with
        # theta 0 keeps every entry too): the same aggregates and iterations without the scaled
        # copy, so faster and in less memory to set up (docs/developer/design-notes.md, *Smaller
        # measurements behind the code*)
        return pyamg.smoothed_aggregation_solver(matrix, B=near_null, symmetry="symmetric", strength=None,
                                                 max_coarse=500)


class AmgSolve:
    """A solve with ``matrix`` by conjugate gradients preconditioned with smoothed-aggregation
    algebraic multigrid (pyamg), whose near null space is the rigid-body modes of the lattice on
    the free components: the stand-in for ``factorize`` where an LU's fill would not fit in memory
    (the hierarchy holds about 1.5 x the matrix). ``solve(rhs)`` has ``factorize(...).solve``'s
    meaning, to a relative residual of AMG_TOLERANCE; a solve that does not get there returns its
    last iterate (the predictor's tests refuse a step that does not lower the potential). Setup
    and solves are ``runtime.progress`` phases."""

    def __init__(self, matrix: sp.spmatrix, lattice, free: np.ndarray, hierarchy=None):
        self.matrix = sp.csr_matrix(matrix)
        if hierarchy is None:
            hierarchy = multigrid_hierarchy(self.matrix, near_null_space(lattice, free))
        self.hierarchy = hierarchy
        """The V-cycle that preconditions CG: this matrix's own, or ``hierarchy`` (another
        ``AmgSolve``'s, of a nearby tangent: the Newton steps of one equilibrium share the first's)."""
        self.iterations: list[int] = []
        self.converged: list[bool] = []
        """Per solve: whether CG reached AMG_TOLERANCE within AMG_MAX_ITERATIONS."""

    def solve(self, rhs: np.ndarray, chord: bool = False) -> np.ndarray:
        from pyamg.krylov import cg

        from deto_lammps.runtime.progress import phase

        residuals: list[float] = []
        # what hierarchy.solve(rhs, accel="cg") does, with this matrix whichever hierarchy it has
        with phase(f"conjugate gradients on {self.matrix.shape[0]:,} unknowns"):
            x, info = cg(self.matrix, rhs, tol=AMG_TOLERANCE, maxiter=AMG_MAX_ITERATIONS,
                         M=self.hierarchy.aspreconditioner(cycle="V"), residuals=residuals)
        self.iterations.append(len(residuals) - 1)
        self.converged.append(info == 0)
        return x


def coordinate_bisection(points: np.ndarray, n_parts: int) -> np.ndarray:
    """The part (0 .. n_parts - 1) of every point (``(n, dim)``): recursive bisection across the
    longest extent, the counts in proportion to the parts on either side (equal within one)."""
    labels = np.zeros(len(points), dtype=np.int64)

    def split(index: np.ndarray, first: int, count: int) -> None:
        if count == 1 or len(index) == 0:
            labels[index] = first
            return
        left = count // 2
        sub = points[index]
        axis = int(np.argmax(np.ptp(sub, axis=0)))
        order = index[np.argsort(sub[:, axis], kind="stable")]
        cut = len(index) * left // count
        split(order[:cut], first, left)
        split(order[cut:], first + left, count - left)

    split(np.arange(len(points)), 0, n_parts)
    return labels


class RowLayout:
    """Which rows of the tangent each MPI rank of ``comm`` (mpi4py) owns in PETSc: the free
    components renumbered so that rank r owns the contiguous range ``bounds[r]:bounds[r + 1]``,
    the components of one particle on one rank and each rank's particles a compact region
    (recursive coordinate bisection of the particles, ``points``: one row per free component, mm),
    so that few rows couple to another rank's. Built once per model.

    With ``component`` (each free component's axis, 0 .. dim - 1) PETSc holds every component of
    each particle that has a free one (``blocked``): the held components of such particles as
    identity rows, decoupled, so that the matrix has PETSc's block size ``dim`` and GAMG
    aggregates particles, not single components (``n_blocked`` unknowns, ``blocked_bounds``)."""

    def __init__(self, points: np.ndarray, particle: np.ndarray, comm, component: np.ndarray | None = None,
                 dim: int = 1):
        self.comm = comm
        self.size, self.rank = comm.Get_size(), comm.Get_rank()
        self.n = len(particle)
        first = np.flatnonzero(np.r_[True, particle[1:] != particle[:-1]])  # each particle's first row
        if self.size == 1:
            self.order = np.arange(self.n)
            labels = np.zeros(self.n, dtype=np.int64)
        else:  # bisect the particles, not their components: a particle's rows stay together
            labels = np.repeat(coordinate_bisection(points[first], self.size), np.diff(np.r_[first, self.n]))
            self.order = np.argsort(labels, kind="stable")
        """The free component of each PETSc row (PETSc's numbering -> the tangent's)."""
        counts = np.bincount(labels, minlength=self.size)
        self.bounds = np.r_[0, np.cumsum(counts)]
        self.rows = self.order[self.bounds[self.rank]:self.bounds[self.rank + 1]]
        """This rank's rows, in the tangent's numbering."""
        self.renumber = np.empty(self.n, dtype=np.int64)
        self.renumber[self.order] = np.arange(self.n)
        self.block = dim if component is not None else 1
        if component is None:
            self.index, self.blocked_bounds, self.slot = self.renumber, self.bounds, np.arange(len(self.rows))
        else:
            # the particles in PETSc's order (a rank's particles contiguous), each dim unknowns
            sorted_particle = particle[self.order]
            starts = np.r_[True, sorted_particle[1:] != sorted_particle[:-1]]
            place = np.cumsum(starts) - 1  # each PETSc row's particle's place in that order
            self.index = np.empty(self.n, dtype=np.int64)
            self.index[self.order] = dim * place + component[self.order]
            """Each free component's unknown in PETSc's blocked numbering."""
            particles_per_rank = np.bincount(labels[first], minlength=self.size)
            self.blocked_bounds = dim * np.r_[0, np.cumsum(particles_per_rank)]
            self.slot = self.index[self.rows] - self.blocked_bounds[self.rank]
            """Where this rank's rows sit among its ``blocked_local`` unknowns."""

    @property
    def local(self) -> int:
        return len(self.rows)

    @property
    def n_blocked(self) -> int:
        return int(self.blocked_bounds[-1])

    @property
    def blocked_local(self) -> int:
        return int(self.blocked_bounds[self.rank + 1] - self.blocked_bounds[self.rank])

    def held_slots(self) -> np.ndarray:
        """This rank's unknowns that are held components (identity rows), among its ``blocked_local``."""
        held = np.ones(self.blocked_local, dtype=bool)
        held[self.slot] = False
        return np.flatnonzero(held)

    def spread(self, mine: np.ndarray) -> np.ndarray:
        """This rank's rows' values (``rows``' order) on its ``blocked_local`` unknowns, 0 on the held ones."""
        out = np.zeros((self.blocked_local,) + np.shape(mine)[1:])
        out[self.slot] = mine
        return out

    def gather(self, mine: np.ndarray) -> np.ndarray:
        """The whole vector (the tangent's numbering) from every rank's rows, on every rank."""
        every = np.empty(self.n)
        if self.size == 1:
            every[:] = mine
        else:
            self.comm.Allgatherv(np.ascontiguousarray(mine, dtype=np.float64), [every, np.diff(self.bounds)])
        whole = np.empty(self.n)
        whole[self.order] = every
        return whole


class PetscSolve:
    """``solve(rhs, chord)`` with ``matrix`` (the tangent on the free components, scipy, kN/mm:
    the whole, the same on every rank, or this rank's rows ``layout.rows``) by PETSc over the ranks of ``layout``, each holding its rows:
    conjugate gradients preconditioned by GAMG (``GAMG_OPTIONS``, the rigid-body modes
    ``near_null`` (n, modes) as its near null space) to an unpreconditioned relative residual of
    PETSC_TOLERANCE (PETSC_CHORD_TOLERANCE for a chord step), or with ``direct`` MUMPS's Cholesky
    (LDL^T: the tangent may be indefinite). Collective. ``reuse`` (another ``PetscSolve``'s, of a
    nearby tangent) preconditions instead of this matrix's own hierarchy: the Newton steps of one
    equilibrium share the first's. A solve that does not reach its tolerance returns its last
    iterate (``converged``); one whose tangent or preconditioner is indefinite, or whose
    factorisation fails, raises RuntimeError on every rank."""

    def __init__(self, matrix: sp.spmatrix, layout: RowLayout, near_null: np.ndarray | None = None,
                 reuse: PetscSolve | None = None, direct: bool = False):
        from deto_lammps.runtime.progress import phase

        PETSc = self.PETSc = load_petsc(layout.comm)
        self.layout, self.direct = layout, direct
        comm = PETSc.Comm(layout.comm) if layout.size > 1 else PETSc.COMM_SELF
        self.release(layout)
        self.matrix = self._distributed(matrix, layout, PETSc, comm)
        del matrix
        self.ksp = ksp = PETSc.KSP().create(comm)
        ksp.setOptionsPrefix(OPTIONS_PREFIX)
        ksp.setOperators(self.matrix)
        self._source = None if reuse is None else reuse.source
        """``reuse``'s source, or None for this solve's own hierarchy (not ``self``: a reference
        cycle would keep every hierarchy alive until Python's cyclic collector ran, and on
        several ranks let several pile up)."""
        pc = ksp.getPC()
        if direct:
            ksp.setType("preonly")
            pc.setType("cholesky")
            pc.setFactorSolverType("mumps")
        else:
            ksp.setType("cg")
            ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
            if reuse is None:
                self.matrix.setNearNullSpace(self._near_null_space(near_null, layout, PETSc, comm))
                pc.setType("gamg")
                options = PETSc.Options()
                for key, value in GAMG_OPTIONS.items():
                    if not options.hasName(OPTIONS_PREFIX + key):
                        options[OPTIONS_PREFIX + key] = value
            else:  # the earlier hierarchy applied as it stands: sharing its PC object with this
                # operator made the V-cycle mix the two tangents (indefinite on a 0-1 design)
                pc.setType("python")
                pc.setPythonContext(_Hierarchy(self.source.ksp.getPC()))
        ksp.setTolerances(rtol=PETSC_TOLERANCE, atol=0.0, max_it=PETSC_MAX_ITERATIONS)
        ksp.setFromOptions()
        what = "MUMPS factorisation" if direct else "GAMG setup"
        with phase(f"{what} on {layout.n:,} unknowns ({layout.size} rank{'s' if layout.size > 1 else ''})"):
            ksp.setUp()
        self.tolerance = PETSC_TOLERANCE
        """A Newton step's relative residual (a chord step's: PETSC_CHORD_TOLERANCE, if larger)."""
        self.iterations: list[int] = []
        self.converged: list[bool] = []
        """Per solve: whether it reached its tolerance within PETSC_MAX_ITERATIONS."""

    @staticmethod
    def release(layout: RowLayout) -> None:
        """Destroy the PETSc objects of the solves Python has dropped (collective on several ranks).

        petsc4py does not destroy a parallel object when Python drops it (destroying is
        collective, and the ranks drop theirs at different moments): it keeps it for a collective
        clean-up, which every new solve runs and the predictor runs where it drops a hierarchy,
        before it assembles the next tangent. Without it every dropped hierarchy would stay
        (docs/developer/design-notes.md)."""
        if layout.size > 1:
            from deto_lammps.runtime.heap import release_free_heap

            PETSc = load_petsc(layout.comm)
            PETSc.garbage_cleanup(PETSc.Comm(layout.comm))
            release_free_heap()  # so that the next tangent and hierarchy do not land above what was freed

    @property
    def source(self) -> PetscSolve:
        """The solve whose GAMG hierarchy preconditions this one: itself, or ``reuse``'s source."""
        return self if self._source is None else self._source

    @staticmethod
    def _distributed(matrix: sp.spmatrix, layout: RowLayout, PETSc, comm):
        """This rank's rows of ``matrix`` (the whole tangent, or its rows ``layout.rows`` alone) in
        PETSc's numbering, as an MPIAIJ (SeqAIJ) matrix; blocked (``layout.block``), with the
        held components' identity rows scaled by the largest entry (a diagonal one: the tangent
        is positive definite, or nearly). Allocates little beside the entries PETSc copies."""
        int_type = PETSc.IntType
        if layout.size > 1 and matrix.shape[0] == layout.n:
            matrix = sp.csr_matrix(matrix)[layout.rows]
        if matrix.format == "csc" and matrix.shape[0] == matrix.shape[1]:
            data, indices, indptr = matrix.data, matrix.indices, matrix.indptr  # symmetric: CSC reads as CSR
        else:
            rows = sp.csr_matrix(matrix)
            data, indices, indptr = rows.data, rows.indices, rows.indptr
        local, n = layout.blocked_local, layout.n_blocked
        columns = layout.index.astype(int_type)[indices]
        if layout.block > 1:
            held = layout.held_slots()
            at = indptr[np.searchsorted(layout.slot, held)]  # each identity row before the next free row
            scale = float(data.max()) if len(data) else 1.0
            data = np.insert(data, at, scale)
            columns = np.insert(columns, at, (held + layout.blocked_bounds[layout.rank]).astype(int_type))
            length = np.ones(local, dtype=np.int64)  # a held row's one entry
            length[layout.slot] = np.diff(indptr)
            indptr = np.r_[0, np.cumsum(length)]
        rows = sp.csr_matrix((data, columns, np.asarray(indptr, dtype=int_type)), shape=(local, n), copy=False)
        del data, columns
        rows.sort_indices()
        mat = PETSc.Mat().createAIJ(size=((local, n), (local, n)), bsize=layout.block, comm=comm,
                                    csr=(np.asarray(rows.indptr, dtype=int_type), np.asarray(rows.indices, dtype=int_type),
                                         rows.data))
        mat.setOption(PETSc.Mat.Option.SYMMETRIC, True)
        mat.assemble()
        return mat

    @staticmethod
    def _near_null_space(near_null: np.ndarray, layout: RowLayout, PETSc, comm):
        # orthonormal (what MatNullSpace asks of its vectors), from the whole: the same on every
        # rank; 0 on the held components' identity rows
        basis, _ = np.linalg.qr(np.asarray(near_null, dtype=np.float64))
        mine = layout.spread(basis[layout.rows])
        vectors = [PETSc.Vec().createWithArray(np.ascontiguousarray(mine[:, j]),
                                               size=(layout.blocked_local, layout.n_blocked), comm=comm)
                   for j in range(mine.shape[1])]
        return PETSc.NullSpace().create(constant=False, vectors=vectors, comm=comm)

    def solve(self, rhs: np.ndarray, chord: bool = False) -> np.ndarray:
        from deto_lammps.runtime.progress import phase

        PETSc, layout, ksp = self.PETSc, self.layout, self.ksp
        if not self.direct:
            ksp.setTolerances(rtol=max(PETSC_CHORD_TOLERANCE, self.tolerance) if chord else self.tolerance)
        b, x = self.matrix.createVecs()
        b.setArray(layout.spread(np.asarray(rhs, dtype=np.float64)[layout.rows]))
        what = "MUMPS solve" if self.direct else "conjugate gradients"
        with phase(f"{what} on {layout.n:,} unknowns ({layout.size} rank{'s' if layout.size > 1 else ''})"):
            ksp.solve(b, x)
        reason = ksp.getConvergedReason()
        self.iterations.append(int(ksp.getIterationNumber()))
        self.converged.append(reason > 0)
        failed = PETSc.KSP.ConvergedReason
        if reason in (failed.DIVERGED_INDEFINITE_PC, failed.DIVERGED_INDEFINITE_MAT, failed.DIVERGED_PCSETUP_FAILED,
                      failed.DIVERGED_NANORINF, failed.DIVERGED_BREAKDOWN):
            raise RuntimeError(f"PETSc's {'MUMPS' if self.direct else 'CG'} solve failed ({_reason_name(reason, PETSc)})")
        du = layout.gather(x.getArray()[layout.slot])
        b.destroy()
        x.destroy()
        return du

    def destroy(self) -> None:
        self.ksp.destroy()
        self.matrix.destroy()


class _Hierarchy:
    """An earlier solve's set-up preconditioner as a PCPYTHON context: y = M^-1 x."""

    def __init__(self, pc):
        self.pc = pc

    def apply(self, pc, x, y) -> None:
        self.pc.apply(x, y)


def _reason_name(reason: int, PETSc) -> str:
    names = {v: k for k, v in vars(PETSc.KSP.ConvergedReason).items() if isinstance(v, int)}
    return names.get(reason, str(reason))


_PROBE = """
import re, sys
from deto_lammps.solvers.tangent import load_petsc
load_petsc()
found = set()
for line in open("/proc/self/maps"):
    path = line.split()[-1]
    if re.search(r"/libmpi(ch)?\\.so", path):
        found.add(path)
print("\\n".join(sorted(found)))
"""


def petsc_mpi_mismatch() -> str | None:
    """Why petsc4py cannot share a process with LAMMPS here, or None where it can: loaded (in a
    child process: a mismatch may crash it) after LAMMPS's libmpi, it must load no other MPI
    library. Linux (``/proc/self/maps``); elsewhere None."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    if not Path("/proc/self/maps").exists():
        return None
    done = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or [f"exit status {done.returncode}"])[-1]
        return f"petsc4py does not load beside LAMMPS's MPI ({last})"
    libraries = sorted({Path(p).resolve() for p in done.stdout.split()})
    if len(libraries) > 1:
        return ("petsc4py runs on another MPI than LAMMPS (" + ", ".join(map(str, libraries)) + "): build PETSc "
                "against LAMMPS's MPI (docs/guides/mpi-and-clusters.md)")
    return None
