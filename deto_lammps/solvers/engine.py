"""What every engine is (``Engine``) and what it answers (``Equilibrium``, or ``EquilibriumError``),
below the engines themselves; ``make_engine`` (the package) picks one."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deto_lammps.mechanics.potential import OutOfRange, Potential
from deto_lammps.solvers.assembly import StiffnessAssembler, factorize, free_dofs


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

    def set_positions(self, positions: np.ndarray) -> None:
        """Start the next solve from these positions (``(N, dim)`` mm), e.g. on resume."""

    def adjoint(self, bond_stiffness: np.ndarray, eq: Equilibrium, load: np.ndarray) -> np.ndarray:
        """``(N, dim)`` lambda with K_T lambda = ``load`` (``(N, dim)``, kN) on the free components
        and 0 on the held ones, K_T the tangent stiffness at ``eq``: the adjoint of a response
        whose derivative in u is ``load`` (mm per kN). This default solves with the exact tangent
        of the model's geometrically nonlinear network (``exact_adjoint``, as ``solvers.exact.NewtonEngine``)."""
        exact = self.__dict__.get("_exact_tangent")
        if exact is None:
            free = free_dofs(self.model)
            exact = self._exact_tangent = (Potential(self.model, free, StiffnessAssembler(self.model, free)), free)
        return exact_adjoint(*exact, bond_stiffness, eq, load)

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
