"""A start for FIRE from Newton steps: the predictor of far-from-equilibrium solves.

FIRE carries a disturbance across the lattice at about one bond per few steps, so an
equilibrium far from its start (the first, cold one: 1e4-1e5 steps on a large model; the
early design iterations, where every chi moves by the move limit) costs steps in proportion to
the model's size. A Newton step, K du = -dPi/dx with K the tangent stiffness of the harmonic
network at the current positions (k e e^T + (k delta / r)(I - e e^T) per bond, or its axial
part alone where the whole is not positive definite), lands on the equilibrium up to the
geometric nonlinearity; from rest the first step is exactly the linear solution, and the next
ones converge quadratically. The LAMMPS engine takes up to PREDICTOR_STEPS of them, until the
residual is within a few force tolerances, and FIRE settles the rest. Each step is one sparse
factorisation (SuperLU), replicated on every MPI rank: its cost against FIRE's is measured in
benchmarks/large_2d.py and docs/performance.md. Where the LU's fill would not fit in memory
(``solver.predictor_solver``, runtime/memory.py) the same steps are solved by multigrid-
preconditioned conjugate gradients (``assembly.AmgSolve``), memory linear in N. On several MPI
ranks ``schwarz`` shares the work out instead (``solvers.schwarz``): each rank factorises only
its part of the tangent, and CG preconditioned by those parts solves the whole.

Near equilibrium (every later design iteration) the engine takes one *chord step* instead:
the same Newton step on a tangent factorised up to CHORD_REFRESH design iterations earlier,
two triangular solves instead of a factorisation. On the base case it leaves FIRE about 4 steps
per iteration instead of 67, and since FIRE then stops far below its tolerance the designs
follow the exact optimisation (752 iterations, as the Newton engine, instead of 1,091). A chord
step is taken only where it lowers both the force residual and the total potential and moves no
particle further than CHORD_MAX_MOVE x D: a tangent factorised for another design can point far
off where the stiffness has changed by orders of magnitude since (a step of 11.6 mm was measured
without the bound, into another equilibrium with c 14 % lower). A refused step is tried once
more on a fresh factorisation. The factorisation a run relies on is part of its checkpoint
(``chord_state``), so a resumed run takes the same steps. Lengths mm, forces kN, stiffness kN/mm.
"""

from __future__ import annotations

import numpy as np

from deto_lammps.mechanics.model import Model
from deto_lammps.mechanics.network import bond_vectors, gradient, lengths
from deto_lammps.solvers.assembly import AmgSolve, StiffnessAssembler, factorize, free_dofs, near_null_space
from deto_lammps.solvers.schwarz import SCHWARZ_CHORD_TOLERANCE, SchwarzPartition, SchwarzSolve

LINEAR_SOLVERS = ("lu", "amg", "schwarz")
PREDICTOR_STEPS = 3  # Newton steps at most: from a linear start, quadratic convergence needs two
CHORD_REFRESH = 14  # chord steps on one factorisation before a fresh one (measured: docs/performance.md)
CHORD_MAX_MOVE = 0.05  # the largest move of a chord step, in disk diameters D


class NewtonPredictor:
    """``predict(x, k, load)``: positions one linear step from ``x`` (N, dim) towards equilibrium
    under ``load`` x the dead loads, or None when the step would not lower the total potential."""

    def __init__(self, model: Model, solver: str = "lu", shared: bool | None = None):
        if solver not in LINEAR_SOLVERS:
            raise ValueError(f"predictor solver {solver!r}: expected one of {', '.join(LINEAR_SOLVERS)}")
        self.model = model
        self.solver = solver
        if shared is None:
            from deto_lammps.solvers.lammps.runtime import mpi4py_installed, world_size

            shared = solver == "schwarz" or (solver == "amg" and world_size() > 1 and mpi4py_installed())
        self.shared = shared
        """Whether the tangent is shared out over the ranks' parts (``solvers.schwarz``): always for
        ``schwarz`` (its parts' LUs), and for ``amg`` on several ranks (its parts' multigrid
        hierarchies, where each rank held the whole's: no faster on 2 ranks than on one)."""
        self.free = free_dofs(model)
        self.assembler = StiffnessAssembler(model, self.free)
        self.solves = 0
        self.factorizations = 0
        self.chord_steps = 0
        self._lu = None  # the tangent that chord steps solve with
        self._basis: tuple[np.ndarray, np.ndarray] | None = None  # (positions, stiffness) it was factorised at
        self._age = 0  # chord steps taken on it
        self._committed: tuple | None = None  # (basis, age) after the last equilibrium that completed
        self._partition = None  # schwarz: the parts of the free components, built on first use
        self._reuse = None  # schwarz, amg: the solve whose factors (hierarchy) precondition the next Newton step

    def _potential(self, x: np.ndarray, k: np.ndarray, load: float):
        """Total potential (J), its gradient (N, dim) and the bond geometry at positions x."""
        model = self.model
        bonds, mirrors = model.lattice.bonds, model.lattice.mirrors
        d = bond_vectors(x, bonds, mirrors)
        r = lengths(d)
        elongation = r - model.lattice.diameter
        e = d / r[:, None]
        te = model.bond_tension(k, elongation)[:, None] * e
        n = model.lattice.n_particles
        u = x - model.lattice.positions
        grad = gradient(bonds, te, n, mirrors) + model.spring_gradient(u) - load * model.force
        energy = (float(np.sum(model.bond_energy(k, elongation))) + model.spring_energy(u)
                  - load * float(np.sum(model.force * u)))
        return energy, grad, e, r, elongation

    def _local(self, k, e, r, elongation) -> tuple:
        """The bond geometry the tangent is assembled from (``_potential``'s ``e, r, elongation``
        and the stiffness ``k``), of the bonds the assembler takes alone: under schwarz, those with
        an entry in this rank's block, so that the callers drop the whole arrays (~20 MB
        replicated at 201,420 particles) before the factorisation."""
        if self.shared:
            self.partition()  # restricts the assembler to this rank's block, before any block is built
        bonds = self.assembler.bonds
        return bonds(k), bonds(e), bonds(r), bonds(elongation)

    def _tangents(self, local: tuple):
        """The tangent stiffness (kN/mm, assembled) from the ``_local`` geometry, then that of its
        axial part alone: the tangent (its miss is quadratic in the nonlinearity), or where that is
        not positive definite (bonds in compression) the axial part. Each matrix is assembled from
        bond blocks that are freed before it is yielded, so that no (M, dim, dim) array is held
        beside a factorisation or a multigrid setup (the tangent's and the axial part's were
        0.77 GB at 4e6 particles)."""
        k, e, r, elongation = local
        ee = np.einsum("mi,mj->mij", e, e)
        axial = k[:, None, None] * ee
        tangent = axial + (k * elongation / r)[:, None, None] * (np.eye(e.shape[1]) - ee)
        del ee, axial
        matrix = self.assembler.matrix(tangent)
        del tangent
        yield matrix
        del matrix
        yield self.assembler.matrix(k[:, None, None] * np.einsum("mi,mj->mij", e, e))

    def predict(self, x: np.ndarray, k: np.ndarray, load: float, target: float = 0.0,
                max_steps: int = PREDICTOR_STEPS) -> np.ndarray | None:
        """Up to ``max_steps`` Newton steps from ``x``, until the force residual is <= ``target`` (kN)."""
        best = None
        self._reuse = None  # each equilibrium's first Newton step factorises afresh
        if self.solver in ("schwarz", "amg"):
            # the chord's parts (hierarchy) would be held beside the new ones (twice the memory: at
            # 201,420 particles the multigrid run's peak); the chord step after these Newton steps
            # takes their factors instead (``correct``)
            self._lu, self._basis, self._age = None, None, 0
        energy, grad, *geometry = self._potential(x, k, load)
        local = self._local(k, *geometry)
        del geometry
        for _ in range(max_steps):
            for matrix in self._tangents(local):
                trial = self._step(x, grad, matrix, k, load, energy)
                if trial is not None:
                    break
                self._reuse = None  # a refused step: the next one factorises afresh
            if trial is None:
                break
            x, best = trial, trial
            del local
            energy, grad, *geometry = self._potential(x, k, load)
            local = self._local(k, *geometry)
            del geometry
            if float(np.linalg.norm(grad.ravel()[self.free])) <= target:
                break
        return best

    def correct(self, x: np.ndarray, k: np.ndarray, load: float, target: float) -> np.ndarray | None:
        """One chord step from ``x`` (N, dim) under ``load`` x the dead loads, or None: where the
        residual is already <= ``target`` (kN), or no step lowers residual and potential within
        CHORD_MAX_MOVE. Refactorises every CHORD_REFRESH steps, and once when a step is refused."""
        try:
            return self._correct(x, k, load, target)
        finally:
            self._reuse = None  # the factors of this equilibrium's Newton steps are no longer needed

    def _correct(self, x: np.ndarray, k: np.ndarray, load: float, target: float) -> np.ndarray | None:
        energy, grad, *geometry = self._potential(x, k, load)
        g = grad.ravel()[self.free]
        residual = float(np.linalg.norm(g))
        if residual <= target:
            return None
        local = self._local(k, *geometry)
        del geometry
        fresh = self._lu is None or self._age >= CHORD_REFRESH
        if fresh and not self._refactorize(x, k, local):
            return None
        self._age += 1
        limit = CHORD_MAX_MOVE * self.model.lattice.diameter
        while True:
            du = self._lu.solve(-g, SCHWARZ_CHORD_TOLERANCE) if self.shared else self._lu.solve(-g)
            trial = x.ravel().copy()
            trial[self.free] += du
            trial = trial.reshape(x.shape)
            if np.all(np.isfinite(du)) and float(np.abs(du).max()) <= limit:
                with np.errstate(all="ignore"):
                    energy_trial, grad_trial = self._potential(trial, k, load)[:2]
                if float(np.linalg.norm(grad_trial.ravel()[self.free])) < residual and energy_trial < energy:
                    self.chord_steps += 1
                    return trial
            if fresh or not self._refactorize(x, k, local):
                return None
            fresh, self._age = True, 1

    def _refactorize(self, x, k, local: tuple) -> bool:
        """Factorise the tangent at ``x`` (``_local`` geometry there) for chord steps (its axial
        part where it is singular)."""
        for matrix in self._tangents(local):
            try:
                # schwarz: preconditioned by this equilibrium's Newton factors where there are any
                self._lu = self._factorize(matrix, self._reuse)
            except RuntimeError:
                continue
            self.factorizations += 1
            self._basis, self._age = (x.copy(), k.copy()), 0
            return True
        self._lu, self._basis = None, None
        return False

    def commit(self) -> None:
        """Mark the chord state as that of the last equilibrium that completed (what a checkpoint keeps)."""
        self._committed = (self._basis, self._age)

    def chord_state(self) -> dict | None:
        """The committed chord factorisation's basis: ``positions`` (N, dim) mm, ``stiffness`` (M,)
        kN/mm and ``age``; None before the first chord step."""
        if self._committed is None or self._committed[0] is None:
            return None
        (positions, stiffness), age = self._committed
        return {"positions": positions, "stiffness": stiffness, "age": age}

    def restore_chord_state(self, state: dict | None) -> None:
        """Refactorise at a checkpoint's ``chord_state``: the same matrix, so the same steps follow."""
        if state is None:
            self._lu, self._basis, self._age = None, None, 0
        else:
            x, k = np.asarray(state["positions"]), np.asarray(state["stiffness"])
            _, _, *geometry = self._potential(x, k, 0.0)
            self._refactorize(x, k, self._local(k, *geometry))
            self._age = int(state["age"])
        self.commit()

    def _factorize(self, matrix, reuse=None):
        """The solve with ``matrix`` (the tangent from ``_tangents``): an LU (``lu``, exact),
        multigrid-preconditioned CG (``amg``, for models whose LU would not fit in memory), or CG
        over the ranks' parts (``schwarz``: ``matrix`` is this rank's block), whose parts
        (hierarchy) ``reuse``'s factors precondition when given (a ``SchwarzSolve``, an ``AmgSolve``)."""
        if self.shared:
            near_null = near_null_space(self.model.lattice, self.free) if self.solver == "amg" and reuse is None else None
            return SchwarzSolve(matrix, self.partition(), None if reuse is None else reuse.factors, near_null)
        if self.solver == "amg":
            return AmgSolve(matrix, self.model.lattice, self.free, None if reuse is None else reuse.hierarchy)
        return factorize(matrix)

    def partition(self, n_parts: int | None = None):
        """Shared solvers: one part per MPI rank (``n_parts`` parts in this process where there is
        one rank, as in tests), cut once from the reference positions of the free components;
        the assembler then keeps the columns of this process's parts alone."""
        if self._partition is None:
            from deto_lammps.solvers.lammps.runtime import world_comm

            lattice = self.model.lattice
            points = lattice.positions[self.free // lattice.dim]
            comm = world_comm()
            self._partition = SchwarzPartition(points, self.assembler.pattern(), comm, n_parts=n_parts or 1)
            self.assembler.restrict(self._partition.columns)
        return self._partition

    def _step(self, x, grad, matrix, k, load, energy) -> np.ndarray | None:
        rhs = -grad.ravel()[self.free]
        try:
            solve = self._factorize(matrix, self._reuse)
            du = solve.solve(rhs)
            if self._reuse is not None and not solve.converged[-1]:
                # the earlier step's factors no longer precondition this tangent (a 0-1 design whose
                # void regions rotated: CG stalled at a residual 100x the LU step's, and the step
                # after it was refused); drop them first, so that two sets are never held at once
                solve = self._reuse = None
                solve = self._factorize(matrix)
                du = solve.solve(rhs)
        except RuntimeError:
            return None  # singular: a mechanism the minimiser may still hold by geometry
        self.solves += 1
        # schwarz, amg: the later Newton steps of this equilibrium are preconditioned by these
        # parts' factors, this hierarchy (the tangent moves little between them; CG still solves
        # each step's own)
        self._reuse = solve if self.solver in ("schwarz", "amg") else None
        if not (np.all(np.isfinite(du)) and du @ grad.ravel()[self.free] < 0):
            return None
        trial = x.ravel().copy()
        trial[self.free] += du
        trial = trial.reshape(x.shape)
        with np.errstate(all="ignore"):
            better = self._potential(trial, k, load)[0] < energy
        return trial if better else None
