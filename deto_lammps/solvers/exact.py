"""Exact equilibria of bond networks with scipy.sparse: the oracle, and a fast path.

``LinearEngine``: small displacements and the harmonic law, K u = F with K = sum_b k_b e_b e_b^T
on the undeformed bond directions. ``NewtonEngine``: geometrically nonlinear and any bond law,
Newton on the total potential Pi(x) = sum_b k_b g(|x_j - x_i| - r0) - F . u with the tangent
k g'' e e^T + (k g' / r)(I - e e^T) per bond and a backtracking line search. Lengths mm,
forces kN, stiffness kN/mm.

A free translation along an axis no load pushes along (two rollers, no x load) is pinned at the
particle nearest the centroid; it does no work, so c and the elongations are unaffected. Both
engines work in the lattice's dimension (2 or 3 degrees of freedom per particle).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from deto_lammps.mechanics.model import Model
from deto_lammps.mechanics.network import displacement_differences
from deto_lammps.mechanics.potential import OutOfRange, Potential
from deto_lammps.runtime.interrupts import NoStops
from deto_lammps.solvers.assembly import StiffnessAssembler, free_dofs, solve_spd
from deto_lammps.solvers.engine import Engine, Equilibrium, EquilibriumError, exact_adjoint
from deto_lammps.solvers.newton import LOAD_FLOOR, STALL_LIMIT, Chord, NewtonRules, newton
from deto_lammps.solvers.path import solve_on_path

# The largest solid-bond strain up to which Newton in one go from rest is taken to land on the
# loading path; beyond it the load is followed from rest in increments as well. It lies below the
# smallest strain at which the two were seen to differ (docs/developer/design-notes.md, *Smaller
# measurements behind the code*). A tangent check would not tell: both equilibria are stable.
PATH_CHECK_STRAIN = 0.10

# A chord step on the last factorised tangent (of an earlier state or design) is kept while it
# leaves at most this fraction of the residual; else a Newton step on a fresh factorisation follows.
CHORD_CONTRACTION = 0.1


class LinearEngine(Engine):
    name = "linear"

    def __init__(self, model: Model, stops=None):
        self.stops = stops or NoStops()
        if not model.law.is_linear:
            raise ValueError(
                f"the linear engine solves the small-displacement harmonic model; material.law = "
                f"{model.law.name!r} needs solver.engine = 'newton' or 'lammps'"
            )
        self.model = model
        self.free = free_dofs(model)
        self.f = model.force.ravel()[self.free]
        self.held = np.flatnonzero(model.fixed.ravel())
        self.u_held = model.imposed.ravel()[self.held]
        # under displacement control K_ff u_f = F_f - K_fh u_h: the whole matrix, then its free rows
        every = np.arange(model.lattice.dim * model.lattice.n_particles)
        on = every if model.displacement_controlled else self.free
        self.potential = Potential(model, on, StiffnessAssembler(model, on))

    def _stiffness(self, bond_stiffness: np.ndarray) -> sp.csc_matrix:
        """The small-displacement stiffness sum_b k_b e_b e_b^T on the undeformed bond directions
        (the potential's tangent at rest), on the potential's components."""
        return self.potential.tangent(self.model.lattice.positions, bond_stiffness, geometric=False)

    def solve(self, bond_stiffness: np.ndarray) -> Equilibrium:
        return self.equilibrium_from(None, bond_stiffness, 1.0)

    def adjoint(self, bond_stiffness: np.ndarray, eq: Equilibrium, load: np.ndarray) -> np.ndarray:
        """K lambda = ``load`` on the free components with the small-displacement stiffness (its
        own tangent), 0 on the held ones."""
        k = self._stiffness(bond_stiffness)
        if self.model.displacement_controlled:
            k = k.tocsr()[self.free][:, self.free].tocsc()
        out = np.zeros(load.size)
        out[self.free] = solve_spd(k, load.ravel()[self.free])
        return out.reshape(load.shape)

    def equilibrium_from(self, start, bond_stiffness: np.ndarray, load: float, path: bool = False) -> Equilibrium:
        """K u = load F with the held components at load x the imposed displacements (``start``
        and ``path`` mean nothing to a linear solve)."""
        u = np.zeros(self.model.lattice.dim * self.model.lattice.n_particles)
        rhs = load * self.f
        if self.model.displacement_controlled:
            full = self._stiffness(bond_stiffness).tocsr()
            k = full[self.free][:, self.free].tocsc()
            u[self.held] = load * self.u_held
            rhs = rhs - full[self.free][:, self.held] @ u[self.held]
        else:
            k = self._stiffness(bond_stiffness)
        try:
            u[self.free] = solve_spd(k, rhs)
        except RuntimeError as err:
            raise EquilibriumError(f"linear solve failed ({err}): the stiffness matrix is singular") from None
        if not np.all(np.isfinite(u)):
            raise EquilibriumError("linear solve gave non-finite displacements: the stiffness matrix is singular")
        u = u.reshape(-1, self.model.lattice.dim)
        lattice = self.model.lattice
        direction = lattice.bond_vectors / lattice.diameter
        elongation = np.einsum("mi,mi->m", direction, displacement_differences(u, lattice.bonds, lattice.mirrors))
        residual = float(np.linalg.norm(k @ u.ravel()[self.free] - rhs))  # springs are in k
        return Equilibrium(self.model.lattice.positions + u, elongation, 1, residual, small_displacement=True)

    def set_positions(self, positions: np.ndarray) -> None:
        """A linear solve has no starting point: nothing to do."""


class NewtonEngine(Engine):
    """Geometrically nonlinear equilibrium; converges when |residual| <= ftol * max|F|.

    Warm-started design iterations take chord steps on the last factorised tangent while each
    shrinks the residual tenfold (``CHORD_CONTRACTION``): below half, so that a chord step never
    counts as a stalled iteration, and the oracle still converges to ``ftol`` on the true residual."""

    name = "newton"
    path_gives_up = True
    """A load-path step gives up after ``STALL_LIMIT`` stalled iterations (``solvers.path``)."""

    def __init__(self, model: Model, ftol: float = 1e-10, max_iterations: int = 100, warm_start: bool = True,
                 load_steps: int = 1, stops=None, chord_contraction: float | None = CHORD_CONTRACTION):
        self.model = model
        self.stops = stops or NoStops()
        self.load_steps = load_steps
        self._solved = False
        self.free = free_dofs(model)
        self.potential = Potential(model, self.free, StiffnessAssembler(model, self.free))
        self.tol = ftol * model.load_scale
        # what double-precision positions resolve, 10 x 2^-52 max|x| k0 (kN, as
        # setup.problem.check_force_resolution): a residual at this floor is the round-off of a
        # tiny load's equilibrium (1e-9 kN on quick.toml stalls at 6e-13 kN), accepted as converged
        self.resolution = 10 * np.finfo(float).eps * float(np.abs(model.lattice.positions).max()) * model.k0
        self.max_iterations = max_iterations
        self.warm_start = warm_start
        self.chord_contraction = chord_contraction
        self.u = np.zeros_like(model.lattice.positions)
        self.chord = Chord()
        self.factorizations = 0
        self.route_notes: list[str] = []
        """What following the load found since the last ``new_warnings`` (``Equilibrium.route_note``)."""

    def set_positions(self, positions: np.ndarray) -> None:
        """Start the next solve from these positions (``(N, dim)`` mm)."""
        self.u = positions - self.model.lattice.positions
        self._solved = True

    def adjoint(self, bond_stiffness: np.ndarray, eq: Equilibrium, load: np.ndarray) -> np.ndarray:
        """K_T lambda = ``load`` on the free components (0 on the held ones), K_T the full tangent
        (geometric stiffness included) at ``eq``'s positions: the exact adjoint of a response at
        an exact equilibrium. Raises ``EquilibriumError`` where the tangent is singular."""
        return exact_adjoint(self.potential, self.free, bond_stiffness, eq, load)

    def rules(self, load: float, path: bool = False) -> NewtonRules:
        """The Newton rules of a solve at ``load``: ``path`` (a load-path step) gives up after
        STALL_LIMIT iterations without progress; a round-off floor below 1e-6 of the load is accepted."""
        scale = max(load, LOAD_FLOOR)
        return NewtonRules(tolerance=self.tol * scale, max_iterations=self.max_iterations,
                           chord_contraction=self.chord_contraction, stall_limit=STALL_LIMIT if path else None,
                           stall_floor=max(1e-6 * self.model.load_scale * load, self.resolution))

    def equilibrium_from(self, start: np.ndarray | None, bond_stiffness: np.ndarray, load: float,
                         path: bool = False) -> Equilibrium:
        """Newton at ``load`` (fraction of the dead loads) from positions ``start`` (None: the last
        equilibrium). ``path``: a step of a load path, which gives up after ``STALL_LIMIT``
        iterations without progress (a state near a limit point) instead of ``max_iterations``."""
        lattice = self.model.lattice
        u0 = self.u if start is None else start - lattice.positions
        if self.model.displacement_controlled:
            u0 = u0.copy()
            u0[self.model.fixed] = load * self.model.imposed[self.model.fixed]
        try:
            done = newton(self.potential, lattice.positions + u0, bond_stiffness, load, self.rules(load, path),
                          chord=self.chord, stops=self.stops)
        except OutOfRange as err:
            raise EquilibriumError(str(err)) from None
        self.factorizations += done.factorizations
        if not done.converged:
            raise EquilibriumError(done.why)
        state = done.state
        geometry = state.geometry or self.potential.geometry(state.positions, bond_stiffness)
        return Equilibrium(state.positions, geometry.elongation, done.iterations, done.residual)

    def solve(self, bond_stiffness: np.ndarray) -> Equilibrium:
        """Newton from the previous equilibrium (the first: in ``load_steps`` increments from
        rest); if that fails or leaves the loading path, from rest with the load in increments
        (continuation), which follows the stable branch or brackets the limit load. A first solve
        in one go that strains a solid bond beyond ``PATH_CHECK_STRAIN`` is followed in increments
        too, so that the engine is never silently off the loading path; past a limit point the
        path goes on from the equilibrium Newton converges on (a snap-through, as FIRE takes).
        ``eq.route`` says which it did, ``eq.route_note`` (and ``new_warnings``) what it found."""
        cold = not (self.warm_start and self._solved)
        eq = solve_on_path(self, self.model, bond_stiffness, cold, self.load_steps, fallback=True,
                           check_strain=PATH_CHECK_STRAIN, through_limits=True)
        if eq.route_note:
            self.route_notes.append(eq.route_note)
        self.u = eq.positions - self.model.lattice.positions
        self._solved = True
        return eq

    def new_warnings(self) -> list[str]:
        """What following the load found since the last call (``Equilibrium.route_note``)."""
        notes, self.route_notes = self.route_notes, []
        return notes

