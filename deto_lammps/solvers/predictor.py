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
(``solver.predictor_solver``, solvers/memory.py) the same steps are solved by multigrid-
preconditioned conjugate gradients (``tangent.AmgSolve``), memory linear in N. On several MPI
ranks ``petsc`` shares the work out instead (``tangent.PetscSolve``): PETSc holds each rank's
rows of the tangent, and CG preconditioned by GAMG solves the whole.

Near equilibrium (every later design iteration) the engine takes one *chord step* instead:
the same Newton step on a tangent factorised up to CHORD_REFRESH design iterations earlier,
two triangular solves instead of a factorisation. It leaves FIRE a few steps per iteration, and
since FIRE then stops far below its tolerance the designs follow the exact optimisation (as many
iterations as the Newton engine's: docs/performance.md). A chord
step is taken only where it lowers both the force residual and the total potential and moves no
particle further than CHORD_MAX_MOVE x D: a tangent factorised for another design can point far
off where the stiffness has changed by orders of magnitude since (without the bound, a step can
jump into another equilibrium: docs/performance.md). A refused step is tried once
more on a fresh factorisation (on its axial part where the tangent's step is refused too). Both
kinds of step are ``solvers.newton``'s, on the model's ``mechanics.potential.Potential``. The factorisation a run relies on is part of its checkpoint
(``chord_state``), so a resumed run takes the same steps. Lengths mm, forces kN, stiffness kN/mm.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from deto_lammps.mechanics.model import Model
from deto_lammps.mechanics.potential import OutOfRange, Potential
from deto_lammps.solvers.assembly import StiffnessAssembler, free_dofs
from deto_lammps.solvers.newton import Chord, NewtonRules, newton, refactor
from deto_lammps.solvers.tangent import (DISTRIBUTED, TANGENT_SOLVERS, AmgSolve, LuFactors, PetscSolve, RowLayout,
                                         near_null_space)

LINEAR_SOLVERS = TANGENT_SOLVERS
ITERATIVE = ("amg", "petsc")
"""The solvers whose Newton steps of one equilibrium share the first step's preconditioner."""
PREDICTOR_STEPS = 3  # Newton steps at most: from a linear start, quadratic convergence needs two
CHORD_REFRESH = 14  # chord steps on one factorisation before a fresh one (measured: docs/performance.md)
CHORD_MAX_MOVE = 0.05  # the largest move of a chord step, in disk diameters D


class PredictorSolver:
    """The predictor's tangent solver (``newton``'s ``factor(K) -> factors``, ``solvers.tangent``):
    an LU (``lu``, exact), multigrid-preconditioned CG (``amg``, for models whose LU would not fit
    in memory), or PETSc's GAMG-preconditioned CG or MUMPS over the ranks' rows (``petsc``,
    ``mumps``).

    Under amg and petsc, while ``keep`` is set, each Newton step's factors (its hierarchy) become ``reuse``, which preconditions the next factorisation: the later Newton steps of one
    equilibrium then cost a CG solve each, not a factorisation as well (the tangent moves little
    between them; CG still solves each step's own)."""

    def __init__(self, predictor: NewtonPredictor):
        self.predictor = predictor
        self.reuse = None
        self.keep = False

    def factor(self, matrix) -> _PredictorFactors:
        return _PredictorFactors(self, matrix)


class _PredictorFactors:
    def __init__(self, owner: PredictorSolver, matrix):
        self.owner, self.matrix = owner, matrix
        self.reused = owner.reuse is not None
        self.inner = owner.predictor.factorize(matrix, owner.reuse)

    def solve(self, b: np.ndarray, chord: bool = False) -> np.ndarray:
        if chord:  # a tangent factorised designs ago: an approximation already
            return self.inner.solve(b, chord=True)
        try:
            du = self.inner.solve(b)
            stale = self.reused and not self.inner.converged[-1]
        except RuntimeError:  # the earlier hierarchy, indefinite for this tangent
            if not self.reused:
                raise
            stale = True
        if stale:
            # the earlier step's factors no longer precondition this tangent (a 0-1 design whose
            # void regions rotated: CG stalled at a residual 100x the LU step's, and the step
            # after it was refused); drop them first, so that two sets are never held at once
            self.inner = self.owner.reuse = None
            self.inner = self.owner.predictor.factorize(self.matrix)
            du = self.inner.solve(b)
        self.matrix = None
        if self.owner.keep:
            # the hierarchy's owner, not this step's solve (a PetscSolve that reuses one applies
            # its source's): the next step's tangent is then not assembled beside this one's
            source = getattr(self.inner, "source", self.inner)
            self.owner.reuse = source
            if source is not self.inner and isinstance(source, PetscSolve):  # a Newton step's solve: used once
                self.inner.destroy()  # collective: every rank takes the same steps
                self.inner = None
                PetscSolve.release(source.layout)
        return du


class TangentTools:
    """What solves with one model's tangent on its free components by one tangent solver
    (``solver``: lu, amg, petsc, mumps; ``solvers.tangent``) on the MPI ranks of ``comm``:
    ``free`` (flat indices), the ``potential`` (under petsc and mumps on several ranks assembling
    this rank's rows of the tangent alone, from a pattern of those rows), ``factorize`` and
    ``layout``. The Newton predictor's (``NewtonPredictor``), and the LAMMPS engine's error steps
    and refinements where it has no predictor (``LammpsEngine.exact_tangent``, through
    ``SolveOnce``)."""

    def __init__(self, model: Model, solver: str = "lu", comm=None):
        if solver not in LINEAR_SOLVERS:
            raise ValueError(f"predictor solver {solver!r}: expected one of {', '.join(LINEAR_SOLVERS)}")
        from deto_lammps.runtime.comm import world

        self.model = model
        self.solver = solver
        self.comm = comm if comm is not None else world()
        """The ranks that share the tangent under petsc and mumps (``runtime.comm``)."""
        self.free = free_dofs(model)
        self._layout = None  # petsc, mumps: the ranks' rows
        self.shared = solver in DISTRIBUTED and self.layout().size > 1
        """Whether each rank holds its rows of the tangent alone (petsc, mumps on several ranks)."""
        self.assembler = StiffnessAssembler(model, self.free, self.layout().rows if self.shared else None)
        self.potential = Potential(model, self.free, self.assembler)
        self._near_null = None  # petsc: the near null space of every fresh GAMG hierarchy

    def factorize(self, matrix, reuse=None):
        """The solve (``solvers.tangent``: ``solve(b, chord)``) with ``matrix``, the whole tangent
        on the free components: an LU, multigrid-preconditioned CG, or PETSc's CG or MUMPS over
        the ranks' rows, whose hierarchy ``reuse``'s (an ``AmgSolve``, a ``PetscSolve``)
        preconditions when given."""
        if self.solver in DISTRIBUTED:
            if reuse is None and self._near_null is None:  # the lattice's rigid-body modes, once per model
                self._near_null = near_null_space(self.model.lattice, self.free)
            return PetscSolve(matrix, self.layout(), None if reuse is not None else self._near_null, reuse,
                              direct=self.solver == "mumps")
        if self.solver == "amg":
            return AmgSolve(matrix, self.model.lattice, self.free, None if reuse is None else reuse.hierarchy)
        return LuFactors(matrix)

    def layout(self) -> RowLayout:
        """petsc, mumps: the rows of the tangent each MPI rank holds in PETSc, built once."""
        if self._layout is None:
            lattice = self.model.lattice
            particle = self.free // lattice.dim
            self._layout = RowLayout(lattice.positions[particle], particle, self.comm, component=self.free % lattice.dim,
                                     dim=lattice.dim)
        return self._layout


class SolveOnce:
    """A tangent solver (``factor(K) -> factors``) on ``tools`` (``TangentTools``) whose factors
    solve once: an error step's, a refinement's Newton step's (``optim.accuracy``). Under petsc
    and mumps each solve's PETSc objects are destroyed right after it (collective: every rank
    takes the same solves), not held until the next solve is set up, after the next tangent's
    assembly."""

    def __init__(self, tools: TangentTools):
        self.tools = tools

    def factor(self, matrix) -> _Once:
        return _Once(self.tools.factorize(matrix))


class _Once:
    def __init__(self, inner):
        self.inner = inner

    def solve(self, b: np.ndarray, chord: bool = False) -> np.ndarray:
        if self.inner is None:
            raise RuntimeError("these factors have solved once already (SolveOnce)")
        try:
            return self.inner.solve(b, chord)
        finally:
            if isinstance(self.inner, PetscSolve):
                layout = self.inner.layout
                self.inner.destroy()
                PetscSolve.release(layout)
            self.inner = None


class NewtonPredictor(TangentTools):
    """``predict(x, k, load)``: positions a few Newton steps from ``x`` (N, dim) towards
    equilibrium under ``load`` x the dead loads; ``correct``: one chord step. Both run
    ``solvers.newton`` on the model's ``Potential`` (``TangentTools``), taking each step whole: a
    Newton step only where it lowers the total potential, a chord step also only where it moves
    no particle more than ``chord_max_move`` x D and lowers the residual."""

    def __init__(self, model: Model, solver: str = "lu",
                 chord_refresh: int = CHORD_REFRESH, chord_max_move: float = CHORD_MAX_MOVE, comm=None):
        super().__init__(model, solver, comm)
        self.tangent_solver = PredictorSolver(self)
        self.chord_rules = dict(chord_contraction=1.0, chord_refresh=chord_refresh,
                                max_move=chord_max_move * model.lattice.diameter)
        self.solves = 0
        self.factorizations = 0
        self.chord_steps = 0
        # the tangent that chord steps solve with; on several ranks PETSc destroys it where it is dropped
        self.chord = Chord(on_drop=partial(PetscSolve.release, self.layout()) if self.shared else None)
        self._committed: tuple | None = None  # (basis, age, geometric) after the last equilibrium that completed

    def _run(self, x, k, load, rules, chord=None):
        try:
            return newton(self.potential, x, k, load, rules, self.tangent_solver, chord)
        except OutOfRange:
            return None

    def predict(self, x: np.ndarray, k: np.ndarray, load: float, target: float = 0.0,
                max_steps: int = PREDICTOR_STEPS, line_search: bool = False) -> np.ndarray | None:
        """Up to ``max_steps`` Newton steps from ``x``, until the force residual is <= ``target``
        (kN), each taken whole (or with ``line_search``, backtracked until the total potential
        falls); None when no step lowers the total potential."""
        if self.solver in ITERATIVE:
            # the chord's hierarchy would be held beside the new one (twice the memory, the
            # multigrid run's peak); the chord step after these Newton steps
            # takes their factors instead (``correct``)
            self.chord.drop()
        solver = self.tangent_solver
        solver.reuse, solver.keep = None, self.solver in ITERATIVE  # the first step factorises afresh
        try:
            rules = NewtonRules(tolerance=target, max_iterations=max_steps, line_search=line_search,
                                chord_contraction=None)
            done = self._run(x, k, load, rules)
        finally:
            solver.keep = False
        if done is None:
            return None
        self.solves += done.solves
        return done.state.positions if done.steps else None

    def correct(self, x: np.ndarray, k: np.ndarray, load: float, target: float) -> np.ndarray | None:
        """One chord step from ``x`` (N, dim) under ``load`` x the dead loads, or None: where the
        residual is already <= ``target`` (kN), or no step lowers residual and potential within
        the move bound. Refactorises every ``chord_refresh`` steps, and once when a step is refused
        (amg, petsc: preconditioned by this equilibrium's Newton factors where there are any)."""
        try:
            done = self._run(x, k, load, NewtonRules(tolerance=target, max_iterations=1, line_search=False,
                                                     **self.chord_rules), self.chord)
        finally:
            self.tangent_solver.reuse = None  # the factors of this equilibrium's Newton steps are no longer needed
        self._release()
        if done is None:
            return None
        self.factorizations += done.factorizations
        self.chord_steps += done.steps
        return done.state.positions if done.steps else None

    def commit(self) -> None:
        """Mark the chord state as that of the last equilibrium that completed (what a checkpoint keeps)."""
        self._committed = (self.chord.basis, self.chord.age, self.chord.geometric)

    def chord_state(self) -> dict | None:
        """The committed chord factorisation's basis: ``positions`` (N, dim) mm, ``stiffness`` (M,)
        kN/mm, ``age`` and ``geometric`` (1: the whole tangent, 0: its axial part); None before
        the first chord step."""
        if self._committed is None or self._committed[0] is None:
            return None
        (positions, stiffness), age, geometric = self._committed
        return {"positions": positions, "stiffness": stiffness, "age": age, "geometric": int(geometric)}

    def restore_chord_state(self, state: dict | None) -> None:
        """Refactorise at a checkpoint's ``chord_state``: the same matrix, so the same steps follow."""
        if state is None:
            self.chord.drop()
        else:
            x, k = np.asarray(state["positions"]), np.asarray(state["stiffness"])
            geometric = bool(int(state.get("geometric", 1)))
            if refactor(self.potential, x, k, self.tangent_solver, self.chord, geometric):
                self.factorizations += 1
            self.chord.age = int(state["age"])
        self.commit()

    def _release(self) -> None:
        """petsc, mumps on several ranks: destroy the hierarchies just dropped now, not when the
        next solve is set up, after the next tangent's assembly (collective: every rank calls
        ``predict`` and ``correct`` together). At 112,723 spheres on 2 ranks the chord's hierarchy
        was still held while the next design's first tangent was assembled: the run's peak."""
        if self.shared:
            PetscSolve.release(self.layout())
