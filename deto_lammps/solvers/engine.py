"""What every engine is (``Engine``) and what it answers (``Equilibrium``, or ``EquilibriumError``),
below the engines themselves; ``make_engine`` (the package) picks one."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deto_lammps.mechanics.network import gradient as network_gradient
from deto_lammps.mechanics.potential import OutOfRange, Potential
from deto_lammps.solvers.assembly import StiffnessAssembler, factorize, free_dofs
from deto_lammps.solvers.tangent import LuSolver


class EquilibriumError(RuntimeError):
    """An equilibrium that could not be found; the message says why and what to change."""


@dataclass
class Equilibrium:
    positions: np.ndarray
    """``(N, dim)`` deformed positions, mm."""
    elongation: np.ndarray
    """``(M,)`` r_ij - r0 per bond, mm."""
    iterations: int
    """Minimiser or Newton iterations spent on this equilibrium."""
    residual: float
    """Norm of the out-of-balance force at the end, kN."""
    small_displacement: bool = False
    """Whether the equilibrium is of the small-displacement (linear) model: forces act along the
    undeformed bond directions."""
    route: str = "direct"
    """How it was reached: ``"direct"`` (one solve from its start) or ``"followed"`` (the load
    followed from rest in increments, ``solvers.path.follow_load``)."""
    route_note: str | None = None
    """What following the load found, one line for the run's log (why it was followed, whether
    the solve in one go had landed elsewhere, branch switches), or None."""


class Engine:
    """What every engine is: built once for a model, asked every design iteration for the
    equilibrium of a design, closed at the end (``with engine: ...`` closes it too).

    ``capabilities`` declares what an engine offers beyond that, instead of callers probing
    for methods: ``"log"`` (a LAMMPS log it writes: ``set_log``, ``new_warnings``),
    ``"collective"`` (its answers to ``any_rank`` and ``stop_requested`` are agreed over MPI
    ranks). Stress and reactions are not the engine's: they follow from an ``Equilibrium``
    (``mechanics.stress``, ``mechanics.reactions``).
    """

    name: str = "engine"
    capabilities: frozenset[str] = frozenset()

    def solve(self, bond_stiffness: np.ndarray) -> Equilibrium:
        """Equilibrium of one design (``bond_stiffness``: kN/mm per bond) at the full load."""
        raise NotImplementedError

    def equilibrium_from(self, start: np.ndarray | None, bond_stiffness: np.ndarray, load: float,
                         path: bool = False) -> Equilibrium:
        """Equilibrium under ``load`` x the dead loads from positions ``start`` (``(N, dim)`` mm;
        None: the engine's current state); ``path``: one step of a load path (``path.py``),
        where an engine may give up sooner."""
        raise NotImplementedError

    def offer_weights(self, weights: np.ndarray) -> None:
        """The per-particle factors w (``(N,)``, chi^p) of the stiffness of the next ``solve``,
        k_ij = k0 w_i w_j (Eq. 12), where the caller knows them: an engine that hands its bond
        stiffness over as per-atom weights uses them. Ignored by the others."""

    def set_positions(self, positions: np.ndarray) -> None:
        """Start the next solve from these positions (``(N, dim)`` mm), e.g. on resume."""

    def adjoint(self, bond_stiffness: np.ndarray, eq: Equilibrium, load: np.ndarray) -> np.ndarray:
        """``(N, dim)`` lambda with K_T lambda = ``load`` (``(N, dim)``, kN) on the free components
        and 0 on the held ones, K_T the tangent stiffness at ``eq``: the adjoint of a response
        whose derivative in u is ``load`` (mm per kN). This default solves with the exact tangent
        of the model's geometrically nonlinear network (``exact_adjoint``, as ``solvers.exact.NewtonEngine``)."""
        potential, free, _ = self._whole_tangent()
        return exact_adjoint(potential, free, bond_stiffness, eq, load)

    def error_step(self, bond_stiffness: np.ndarray, eq: Equilibrium, held: bool = False, load: float = 1.0):
        """``(r, e)``, both ``(N, dim)`` and 0 on the held components: the out-of-balance force
        r = dPi/dx of ``eq`` (kN) and e = K_T^-1 r (mm), so that ``eq.positions - e`` is its exact
        equilibrium to first order (one Newton step) and l . e the error of any output l . u
        (``optim.accuracy``). K_T is the tangent at ``eq`` (geometric stiffness included; of a
        small-displacement equilibrium its own stiffness at rest), solved by ``exact_tangent``'s
        solver. ``held``: solve with the factorisation the engine already holds (``held_factors``,
        possibly of an earlier design: e is then approximate) instead of a fresh one; None where it
        holds none, or where no solve succeeds (a singular tangent). ``load``: the multiple of the
        dead loads ``eq`` balances (a point of a load path). Collective under MPI."""
        factors = self.held_factors() if held else None
        if held and factors is None:  # nothing to solve with: not a reason to build the exact tangent's tools
            return None
        potential, free, solver = self.exact_tangent()
        return residual_step(potential, free, bond_stiffness, eq, factors, held, solver, load)

    def linear_compliance(self, bond_stiffness: np.ndarray) -> float | None:
        """c of the design at small displacements, J: K u = F with K the stiffness at rest
        (springs to ground included), c = F . u / 2; solved as the error step of the unloaded
        lattice (``error_step``: there r = -F and e = -u), with ``exact_tangent``'s solver. None
        under displacement control (c is not a load's work there) or where the solve fails.
        Collective under MPI."""
        model = self.model
        if model.displacement_controlled:
            return None
        rest = Equilibrium(model.lattice.positions, np.zeros(model.lattice.n_bonds), 0, float("nan"))
        step = self.error_step(bond_stiffness, rest)
        if step is None:
            return None
        return -0.5 * float(np.sum(model.force * step[1]))

    def exact_tangent(self):
        """``(potential, free, solver)``: the model's ``Potential`` on its free components, those
        components (flat indices) and the tangent solver (``factor(K) -> factors``,
        ``solvers.tangent``) of this engine's error steps and refinements. By default the whole
        tangent and its LU; an engine with a tangent solver of its own gives that one."""
        return self._whole_tangent()

    _whole_tools: tuple | None = None

    def _whole_tangent(self):
        """The whole tangent's ``(potential, free, LuSolver())``, built once per engine: the adjoint's and,
        by default, ``exact_tangent``'s (one sparse pattern, not one each)."""
        if self._whole_tools is None:
            free = free_dofs(self.model)
            self._whole_tools = (Potential(self.model, free, StiffnessAssembler(self.model, free)), free, LuSolver())
        return self._whole_tools

    def held_factors(self):
        """The factorised tangent the engine keeps between solves (its chord, ``solve(b, chord)``), or None."""
        chord = getattr(self, "chord", None)
        return None if chord is None else chord.factors

    def solver_state(self) -> dict[str, np.ndarray | int] | None:
        """Arrays beyond the positions that a checkpoint keeps so that a resumed run takes the
        same steps (the LAMMPS engine's chord factorisation), or None."""
        return None

    def restore_solver_state(self, state: dict | None) -> None:
        """Take back a checkpoint's ``solver_state`` (after ``set_positions``)."""

    def stop_requested(self, level: str = "soft") -> bool:
        """Whether a signal asked the run to stop (``runtime.interrupts``); under MPI the same
        answer on every rank, so call it on every rank at the same point."""
        return self.stops.requested(level)

    def any_rank(self, flag: bool) -> bool:
        """Whether ``flag`` holds on any MPI rank (collective; ``flag`` itself on one process)."""
        return flag

    def set_log(self, path) -> None:
        """Continue the engine's log in ``path`` (engines with the ``"log"`` capability)."""
        raise NotImplementedError(f"the {self.name} engine writes no log")

    def new_warnings(self) -> list[str]:
        """Warnings the engine's program wrote since the last call (none without a log)."""
        return []

    def close(self) -> None:
        """Release what the engine holds (a LAMMPS instance, temporary files)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def exact_adjoint(potential: Potential, free: np.ndarray, bond_stiffness: np.ndarray, eq: Equilibrium,
                  load: np.ndarray) -> np.ndarray:
    """K_T lambda = ``load`` (``(N, dim)``, kN) on the ``free`` components (0 on the held ones),
    K_T ``potential``'s full tangent (geometric stiffness included) at ``eq``'s positions: the
    exact adjoint of a response at an exact equilibrium. Raises ``EquilibriumError`` where the
    tangent is singular."""
    try:
        tangent = potential.tangent(eq.positions, bond_stiffness)
        solution = factorize(tangent).solve(load.ravel()[free])
    except OutOfRange as err:
        raise EquilibriumError(str(err)) from None
    except RuntimeError as err:
        raise EquilibriumError(f"the adjoint solve failed ({err}): the tangent stiffness is singular") from None
    if not np.all(np.isfinite(solution)):
        raise EquilibriumError("the adjoint solve gave non-finite values: the tangent stiffness is singular")
    out = np.zeros(load.size)
    out[free] = solution
    return out.reshape(load.shape)


def residual_step(potential: Potential, free: np.ndarray, bond_stiffness: np.ndarray, eq: Equilibrium,
                  factors=None, held: bool = False, solver=None, load: float = 1.0):
    """``Engine.error_step`` on ``potential`` (its model's) and its ``free`` components under
    ``load`` x the dead loads: ``factors`` solve with a held factorisation (``held``; None then:
    nothing held, no step)."""
    model = potential.model
    lattice = model.lattice
    u = eq.positions - lattice.positions
    try:
        if eq.small_displacement:  # the linear model's residual: tensions k (e0 . du) along the lattice's bonds
            e0 = lattice.bond_vectors / lattice.diameter
            tension = model.bond_tension(bond_stiffness, eq.elongation)[:, None] * e0
            gradient = (network_gradient(lattice.bonds, tension, lattice.n_particles, lattice.mirrors)
                        + model.spring_gradient(u) - load * model.force)
        else:
            gradient = potential.gradient(eq.positions, bond_stiffness, load)
    except OutOfRange:
        return None
    r = gradient.ravel()[free]
    if held and factors is None:
        return None
    try:
        if factors is not None:
            solution = factors.solve(r, chord=True)
        else:
            x = lattice.positions if eq.small_displacement else eq.positions
            solution = (solver or LuSolver()).factor(
                potential.tangent(x, bond_stiffness, geometric=not eq.small_displacement)).solve(r)
    except (RuntimeError, OutOfRange):
        return None
    if not np.all(np.isfinite(solution)):
        return None
    residual, step = np.zeros(u.size), np.zeros(u.size)
    residual[free], step[free] = r, solution
    return residual.reshape(u.shape), step.reshape(u.shape)
