"""Equilibrium by LAMMPS energy minimisation through its Python module.

The engine holds a LAMMPS session (``lammps.session``: the instance, the bond coefficients, the
minimiser) and, optionally, a Newton predictor (``solvers.predictor``). Each call hands LAMMPS the
bond coefficients that changed and minimises from the previous equilibrium (warm start), from
the predictor's start where the atoms are far from equilibrium, after a chord step near it. The
bond law's route (``laws.LammpsRoute``) names the bond style: LAMMPS' harmonic or morse, or the
package's ``bond_style deto`` plugin. FIRE's time step follows the stiffest current bond (its
tangent stiffness k g'', for a law that stiffens) and the stiffest spring to ground, since FIRE
stalls silently once dt * tmax exceeds about 0.5 sqrt(m / k_max).
"""

from __future__ import annotations

import functools
import time
from collections import defaultdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from deto_lammps.mechanics.model import Model
from deto_lammps.mechanics.potential import OutOfRange, Potential
from deto_lammps.runtime.comm import any_rank
from deto_lammps.runtime.interrupts import SOFT
from deto_lammps.runtime.progress import phase
from deto_lammps.solvers.engine import Engine, Equilibrium, EquilibriumError
from deto_lammps.solvers.lammps.session import FIRE_TMAX, LammpsSession, Minimizer
from deto_lammps.solvers.newton import LOAD_FLOOR
from deto_lammps.solvers.path import MAX_SOLID_STRAIN, beyond_strain_limit, solve_on_path
from deto_lammps.solvers.tangent import DISTRIBUTED

if TYPE_CHECKING:
    from deto_lammps.solvers.predictor import NewtonPredictor

# Start from the Newton predictor (solvers/predictor.py) when the force residual at the start
# exceeds this fraction of the largest load on a particle: the cold start (ratio 1) and designs
# that moved far (the early iterations), where FIRE would need thousands of steps. The decision
# depends only on the start and the design, so a resumed run makes the same ones.
PREDICT_RESIDUAL = 0.1
PREDICT_TARGET = 3.0  # the predictor stops within this many force tolerances; FIRE settles the rest
RESCUE_STEPS = 100
"""Newton steps at most (line-searched) from where FIRE stopped on its iteration cap: on the
gripper at ``accurate``, FIRE crawled 600,000 steps along a grey hinge's soft valley at
|f| = 3e-7 kN, and its equilibrium lay 0.4 mm down that valley, 73 Newton steps away."""


def stiffest(model: Model, k_max: float) -> float:
    """The k_max of ``session.fire_timestep`` (kN/mm) with the model's springs to ground: the stiffest
    bond's k_max plus the stiffest spring. The limit 0.5 sqrt(m / k_max) holds with the
    stiffest bond's k_max, so it stands for the largest eigenvalue of the lattice's M^-1 K, some
    c k_max / m with c >= 1 (a bond to a held particle alone gives c = 1). A spring adds s to
    one diagonal entry of K, which raises that eigenvalue by at most s (Weyl), to at most
    (c k_max + s) / m <= c (k_max + s) / m: the sum is safe whatever the lattice, where the max
    would not be (a spring on the particle of the stiffest bond adds to it, it does not
    replace it). Springs are usually far softer than the solid bonds, so this costs little."""
    if model.springs is None:
        return k_max
    return k_max + float(model.springs.max())


def newton_predictor(model: Model, solver: str = "lu", comm=None) -> NewtonPredictor | None:
    """The Newton predictor of the engine's starts (``solvers.predictor``), its tangent solved
    with ``solver`` (lu, amg, petsc, mumps: ``solvers.predictor_solver``) on ``comm``; None for
    a law that is not linear."""
    if not model.law.is_linear:
        return None
    from deto_lammps.solvers.predictor import NewtonPredictor

    return NewtonPredictor(model, solver, comm=comm)


class LammpsEngine(Engine):
    name = "lammps"
    capabilities = frozenset({"log", "collective"})

    def __init__(
        self,
        model: Model,
        workdir: str | Path | None = None,
        min_style: str = "fire",
        ftol: float = 1e-5,
        max_iterations: int = 200000,
        dt: float | str = "auto",
        dmax: float = 0.01,
        warm_start: bool = True,
        log: str | Path | None = None,
        load_steps: int = 1,
        prefer_plugin: bool = False,
        stops=None,
        coefficients: str = "auto",
        predictor: NewtonPredictor | str | None = "lu",
        chord_steps: bool = True,
        fire_tmax: float = FIRE_TMAX,
        comm=None,
        warned: set[str] | None = None,
        exact_solver: str = "lu",
    ):
        """``predictor``: the Newton predictor the solves start from (``make_engine`` builds it
        for a case: ``newton_predictor``), None for FIRE alone, or the name of its tangent solver
        (the engine then builds it on its communicator). ``chord_steps``: near equilibrium, one
        chord step on a recent factorisation before FIRE (base case 752 design iterations instead
        of 1,091, FIRE steps 3,191 instead of 73,555). ``ftol``: the force tolerance, a fraction of
        the largest load on a particle. The others go to the session (``lammps.session``):
        ``min_style``, ``max_iterations``, ``dt``, ``dmax``, ``fire_tmax`` (its ``Minimizer``),
        ``workdir``, ``log``, ``coefficients``, ``prefer_plugin``, ``stops``, ``comm`` (the
        communicator of LAMMPS and the engine's agreements, ``runtime.comm``) and ``warned``.
        ``exact_solver``: the tangent solver (lu, amg, petsc, mumps) of the error steps and
        refinements where there is no predictor (``exact_tangent``; ``make_engine`` passes the
        one ``solver.predictor_solver`` gives the predictor)."""
        halt = (1 + MAX_SOLID_STRAIN) * model.lattice.diameter if model.law.saturates else None
        self.session = LammpsSession(model, Minimizer(min_style, max_iterations, dt, dmax, fire_tmax), coefficients,
                                     prefer_plugin, halt, stops, comm, workdir, log, warned)
        if isinstance(predictor, str):
            predictor = newton_predictor(model, predictor, self.session.comm)
        self.predictor = predictor
        self.exact_solver = exact_solver
        self._exact_tools = None  # exact_tangent's without a predictor, built on first use
        self.model, self.load_steps, self.warm_start, self.chord_steps = model, load_steps, warm_start, chord_steps
        self.force_tol = ftol * model.load_scale
        """The force tolerance of every equilibrium, kN."""
        self.potential = Potential(model)
        self._at = model.lattice.positions  # the atoms' positions (for ``residual``)
        self._elongation = np.zeros(model.lattice.n_bonds)  # at those positions, mm
        self._imposed_scale = 0.0  # the atoms start on the lattice: no displacement imposed yet
        self._solved = False
        self.predictions = 0
        """Solves that started from the Newton predictor's positions."""
        self.timings: dict[str, float] = defaultdict(float)
        """Seconds spent per phase, summed over calls: bond_coeff, predict (Newton steps), minimize, gather, other."""

    @property
    def coefficients(self) -> str:
        """How bond stiffness reaches LAMMPS: ``memory``, ``text`` or ``weights`` (``session.coefficient_route``)."""
        return self.session.coefficients

    @property
    def stops(self):
        """The run's ``interrupts.StopRequests`` (every engine's; LAMMPS halts on them too)."""
        return self.session.stops

    def exact_tangent(self):
        """The tangent of the error steps and refinements: the predictor's potential, free
        components and tangent solver where there is a predictor; else, for a linear law, the
        same built for ``exact_solver`` (``predictor.TangentTools``, once, on first use), so that
        on several ranks under petsc or mumps an error step is solved by PETSc over their rows,
        not by an LU of the whole on every rank. The whole tangent's LU (shared with the adjoint)
        under lu, for a law that is not linear (no predictor solves its tangent), and on several
        ranks with a solver that is not distributed (amg: each rank would solve the whole)."""
        if self.predictor is not None:
            p = self.predictor
            return p.potential, p.free, p.tangent_solver
        if self._exact_tools is None:
            ranks = self.session.comm.Get_size()
            if (self.exact_solver == "lu" or not self.model.law.is_linear
                    or (ranks > 1 and self.exact_solver not in DISTRIBUTED)):
                self._exact_tools = super().exact_tangent()
            else:
                from deto_lammps.solvers.predictor import SolveOnce, TangentTools

                tools = TangentTools(self.model, self.exact_solver, self.session.comm)
                self._exact_tools = (tools.potential, tools.free, SolveOnce(tools))
        return self._exact_tools

    def held_factors(self):
        """The predictor's chord factorisation (of an earlier design, possibly), or None."""
        return None if self.predictor is None else self.predictor.chord.factors

    def new_warnings(self) -> list[str]:
        """LAMMPS WARNING lines written to the log since the last call, each distinct one once."""
        return self.session.new_warnings()

    def set_positions(self, positions: np.ndarray) -> None:
        """Start the next solve from these positions (``(N, dim)`` mm, by particle index), e.g. on resume."""
        self._place(positions)
        self._solved = True
        self._imposed_scale = 1.0  # positions of a full-load equilibrium

    def _place(self, positions: np.ndarray) -> None:
        self.session.place(positions)
        self._elongation = self._elongations(positions)

    def set_log(self, path: str | Path) -> None:
        """Continue LAMMPS' log in ``path``, with what it logged so far (rank 0 alone calls this)."""
        self.session.move_log(path)

    def any_rank(self, flag: bool) -> bool:
        """Whether ``flag`` holds on any MPI rank (collective, on the engine's communicator)."""
        return any_rank(self.session.comm, flag)

    def stop_requested(self, level: str = SOFT) -> bool:
        """Whether any MPI rank was asked to stop (collective, on the engine's communicator)."""
        return self.session.stop_requested(level)

    def _elongations(self, positions: np.ndarray) -> np.ndarray:
        """Bond elongations (mm) at ``positions``, which ``residual`` then takes as the atoms'."""
        self._at = positions
        return self.potential.geometry(positions, check=False).elongation

    def residual(self, bond_stiffness: np.ndarray, load: float) -> float:
        """|dPi/dx| over the components no support holds at the atoms' current positions, kN (the
        model's ``Potential``: bonds, springs to ground, ``load`` x the dead loads)."""
        try:
            gradient = self.potential.gradient(self._at, bond_stiffness, load)
        except OutOfRange as err:  # bonded atoms on top of each other, or a law past its range
            raise EquilibriumError(f"LAMMPS left a state the bond law cannot take: {err}") from None
        return float(np.linalg.norm(gradient[~self.model.fixed]))

    def _predict(self, bond_stiffness: np.ndarray, load: float) -> None:
        """Move the atoms to the Newton predictor's start when the current one is far from
        equilibrium, then take a chord step from wherever they are (``solvers.predictor``)."""
        if self.predictor is None:
            return
        t0 = time.perf_counter()
        scale = max(load, LOAD_FLOOR)
        tol = self.force_tol * scale
        if self.residual(bond_stiffness, load) > PREDICT_RESIDUAL * self.model.load_scale * scale:
            # to within a few force tolerances: FIRE then only settles what the steps left
            with phase("predictor: Newton steps"):  # its factorisations report inside it
                start = self.predictor.predict(self.session.positions(), bond_stiffness, load, PREDICT_TARGET * tol)
            if start is not None:
                self._place(start)
                self.predictions += 1
        if self.chord_steps:
            with phase("predictor: chord step"):
                start = self.predictor.correct(self.session.positions(), bond_stiffness, load, tol)
            if start is not None:
                self._place(start)
        self.timings["predict"] += time.perf_counter() - t0

    def _rescue(self, bond_stiffness: np.ndarray, load: float) -> bool:
        """Newton steps with a line search from where FIRE stopped on its cap, to half the force
        tolerance (so that LAMMPS' own force norm meets it, whatever the rounding), at most
        ``RESCUE_STEPS``; whether they moved the atoms (False without a predictor, or where no
        step lowers the potential). Each step lowers the potential, so the state they reach is
        down the slope FIRE was on; like every Newton step, they converge on any stationary point,
        and nothing here tells a minimum from a saddle (docs/performance.md, the gripper's rows)."""
        if self.predictor is None:
            return False
        t0 = time.perf_counter()
        with phase("predictor: Newton steps after the minimiser's cap"):
            start = self.predictor.predict(self.session.positions(), bond_stiffness, load, 0.5 * self.force_tol,
                                           max_steps=RESCUE_STEPS, line_search=True)
        self.timings["predict"] += time.perf_counter() - t0
        if start is None:
            return False
        self._place(start)
        return True

    def solver_state(self) -> dict | None:
        """What a checkpoint keeps so that a resumed run takes the same steps: the chord
        factorisation's basis (``NewtonPredictor.chord_state``), or None."""
        return None if self.predictor is None else self.predictor.chord_state()

    def restore_solver_state(self, state: dict | None) -> None:
        if self.predictor is not None:
            self.predictor.restore_chord_state(state)

    def offer_weights(self, weights: np.ndarray) -> None:
        self.session.offer_weights(weights)

    def solve(self, bond_stiffness: np.ndarray) -> Equilibrium:
        """Equilibrium of one design at the full load: from the previous equilibrium (warm start),
        or from the lattice in ``load_steps`` increments. A law that saturates falls back to
        following the load from rest when one go fails, to bracket its limit load."""
        cold = not (self.warm_start and self._solved)
        eq = solve_on_path(self, self.model, bond_stiffness, cold, self.load_steps,
                           fallback=self.model.law.saturates)
        self._solved = True
        return eq

    def _start_from(self, start: np.ndarray | None, load: float) -> None:
        """Place the atoms at ``start`` (None: where they are); under displacement control the
        held components at ``load`` x the imposed displacement, where fix setforce keeps them."""
        model = self.model
        if model.displacement_controlled and (start is not None or load != self._imposed_scale):
            x = (self.session.positions() if start is None else start).copy()
            held = model.fixed
            x[held] = (model.lattice.positions + load * model.imposed)[held]
            self._place(x)
            self._imposed_scale = load
        elif start is not None:
            self._place(start)

    def _k_max(self, bond_stiffness: np.ndarray) -> float:
        """The stiffest bond at the start (kN/mm), by its tangent k g'' for laws that stiffen with
        strain, with the springs to ground (``stiffest``): what FIRE's time step follows."""
        model, m = self.model, self.model.lattice.n_regular_bonds
        tangent = bond_stiffness if model.law.is_linear else (
            bond_stiffness * np.maximum(1.0, model.law.d2g(self._elongation)))
        if m < len(tangent):  # a mirror bond holds its particle with 4 k, a bond 2 k
            tangent = np.concatenate([tangent[:m], 2.0 * tangent[m:]])
        return stiffest(model, float(tangent.max()))

    def _halted(self, bond_stiffness: np.ndarray, positions: np.ndarray, fnorm: float) -> bool:
        """Whether a minimisation that fix halt stopped goes on without it: its longest bond
        passed (1 + MAX_SOLID_STRAIN) r0 in void bonds alone. Raises EquilibriumError where a
        solid bond did: past the limit load the minimiser runs away."""
        elongation = self._elongations(positions)
        if elongation.max() <= MAX_SOLID_STRAIN * self.model.lattice.diameter:
            return False
        why = beyond_strain_limit(self.model, bond_stiffness, Equilibrium(positions, elongation, 0, fnorm))
        if why is not None:
            raise EquilibriumError(f"LAMMPS {self.session.minimizer.style} ran away (stopped by fix halt): {why}")
        return True

    def equilibrium_from(self, start: np.ndarray | None, bond_stiffness: np.ndarray, load: float,
                         path: bool = False) -> Equilibrium:
        """Minimise under ``load`` x the dead loads from positions ``start`` (None: where the atoms
        are). ``path`` (a step of a load path) changes nothing here: fix halt already ends runaways."""
        if not np.all(np.isfinite(bond_stiffness)) or np.any(bond_stiffness < 0):
            raise EquilibriumError("bond stiffness must be finite and non-negative")
        session, timings = self.session, self.timings
        t0 = time.perf_counter()
        session.send_bond_stiffness(bond_stiffness)
        t1 = time.perf_counter()
        self._start_from(start, load)
        session.set_load_scale(load)
        predicted_before = timings["predict"]
        self._predict(bond_stiffness, load)
        k_max = self._k_max(bond_stiffness)
        t2 = time.perf_counter()
        residual, iterations = session.minimize(self.force_tol, k_max, functools.partial(self._halted, bond_stiffness),
                                                functools.partial(self._rescue, bond_stiffness, load))
        t3 = time.perf_counter()
        positions = session.positions()
        t4 = time.perf_counter()
        timings["bond_coeff"] += t1 - t0
        timings["minimize"] += t3 - t2
        timings["gather"] += t4 - t3
        timings["other"] += t2 - t1 - (timings["predict"] - predicted_before)
        session.check_atoms()
        if not (np.all(np.isfinite(positions)) and np.isfinite(residual)):
            raise EquilibriumError("LAMMPS returned non-finite positions or forces: the minimiser diverged; "
                                   "lower solver.dt or solver.dmax")
        self._elongation = self._elongations(positions)
        if residual <= self.force_tol and self.predictor is not None:
            self.predictor.commit()
        if residual > self.force_tol:
            raise EquilibriumError(self._unconverged(iterations, residual))
        return Equilibrium(positions, self._elongation.copy(), iterations, residual)

    def _unconverged(self, iterations: int, residual: float) -> str:
        minimizer = self.session.minimizer
        return (f"LAMMPS {minimizer.style} stopped after {iterations} iterations with |f| = {residual:.3g} kN "
                f"> ftol * max|F| = {self.force_tol:.3g} kN"
                + (" (also with the time step halved twice)" if minimizer.halves_its_step else "")
                + "; raise solver.max_iterations or solver.ftol"
                + ("" if minimizer.dt == "auto" else ", or set solver.dt = 'auto'"))

    def lammps_stress_volume(self) -> np.ndarray:
        """LAMMPS' own ``compute stress/atom`` (bond part) at its current state, ``(N, 3)``
        [xx, yy, xy] (2D) or ``(N, 6)`` [xx, yy, zz, xy, xz, yz] (3D) in kN mm, ordered by atom
        ID (``LammpsSession.stress_volume``): an independent check of
        ``mechanics.stress.equilibrium_stress_volume``, which is what runs write."""
        return self.session.stress_volume()

    def close(self) -> None:
        self.session.close()
