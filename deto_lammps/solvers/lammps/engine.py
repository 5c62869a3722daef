"""Equilibrium by LAMMPS energy minimisation through its Python module.

Each call rewrites the bond coefficients that changed (one include file) and minimises from the
previous equilibrium (warm start). The bond law's route (``laws.LammpsRoute``) names the bond
style: LAMMPS' harmonic or morse, or the package's ``bond_style deto`` plugin. Convergence is on the absolute force norm
(``ftol * max|F|``), never on ``etol``: ``fix addforce`` energy is -F.x in absolute
coordinates, which makes LAMMPS' relative energy test meaningless. FIRE's time step follows
the stiffest current bond (its tangent stiffness k g'', for a law that stiffens) and the stiffest
spring to ground, since FIRE stalls silently once dt * tmax exceeds about 0.5 sqrt(m / k_max).
"""

from __future__ import annotations

import shutil
import signal
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from deto_lammps.errors import CaseError
from deto_lammps.io.lammps_data import bond_coeff_commands, write_data
from deto_lammps.mechanics.model import Model
from deto_lammps.mechanics.potential import OutOfRange, Potential
from deto_lammps.runtime.interrupts import HARD, SOFT, NoStops, RunInterrupted
from deto_lammps.runtime.progress import THERMO_EVERY, MinimizerProgress, phase
from deto_lammps.solvers.engine import Engine, Equilibrium, EquilibriumError
from deto_lammps.solvers.lammps.build import check_supported, current_build
from deto_lammps.solvers.lammps.inputs import check_group_limit, load_commands, render_input
from deto_lammps.runtime.comm import any_rank, world
from deto_lammps.solvers.lammps.runtime import new_lammps
from deto_lammps.solvers.newton import LOAD_FLOOR
from deto_lammps.solvers.path import MAX_SOLID_STRAIN, beyond_strain_limit, solve_on_path

# FIRE starts every minimisation at dt and may grow it to tmax * dt. With warm starts most
# equilibria need only tens to hundreds of steps, so growing dt from dtmax/10 (LAMMPS' default
# tmax 10) wastes a large share of them: starting at the stable limit (tmax 1) took 2-3x fewer
# steps on the base case (benchmarks/equilibrium.py). Overridable for experiments.
FIRE_TMAX = 1.0
FIRE_ALPHA0 = 0.1  # LAMMPS default 0.25; 0.1 took ~15 % fewer steps from cold starts (docs/developer/design-notes.md, *FIRE settings*)
FIRE_SAFETY = 0.8  # fraction of the measured stability limit dtmax = 0.5 sqrt(m / k_max)


STOP_CHECK_EVERY = 50  # minimiser steps between checks for a stop request (fix halt)
RUNAWAY_CHECK_EVERY = 20  # minimiser steps between checks of the longest bond (fix halt bondmax)
EVALUATIONS_PER_ITERATION = 10  # minimize's cap on force evaluations (maxeval), per iteration of its cap

# Start from the Newton predictor (solvers/predictor.py) when the force residual at the start
# exceeds this fraction of the largest load on a particle: the cold start (ratio 1) and designs
# that moved far (the early iterations), where FIRE would need thousands of steps. The decision
# depends only on the start and the design, so a resumed run makes the same ones.
PREDICT_RESIDUAL = 0.1
PREDICT_TARGET = 3.0  # the predictor stops within this many force tolerances; FIRE settles the rest


def _stop_commands(stops) -> str:
    """A stop request of any rank, seen by LAMMPS: is_file() on this rank's flag files,
    reduced (max) over the atoms of every rank, so that all ranks halt at the same step."""
    lines = []
    for level in (SOFT, HARD):
        lines += [f"variable        deto_stop_{level}_f equal is_file({stops.flag(level)})",
                  f"variable        deto_stop_{level}_a atom v_deto_stop_{level}_f",
                  f"compute         deto_stop_{level} all reduce max v_deto_stop_{level}_a"]
    lines += [f"variable        deto_stop_now equal c_deto_stop_{HARD}",
              f"fix             deto_stop all halt {STOP_CHECK_EVERY} v_deto_stop_now > 0.5 error continue message no"]
    return "\n".join(lines)


COEFFICIENT_ROUTES = ("auto", "memory", "text")


def coefficient_route(asked: str, warned: set[str] | None = None) -> str:
    """``memory`` or ``text``: how bond stiffness reaches LAMMPS (``solver.bond_coefficients``).

    ``auto`` is ``memory`` where the package's plugin builds (a C++ compiler is present or
    ``$DETO_LAMMPS_PLUGIN`` is set) on LAMMPS 23 Jun 2022 or newer, else ``text``, with one line
    on stderr saying why. ``warned``: the warnings already printed, which the caller keeps (a run
    keeps one for all its engines, so that it prints that line once); without it the line is printed.
    """
    if asked not in COEFFICIENT_ROUTES:
        raise ValueError(f"bond coefficients route {asked!r}: expected one of {', '.join(COEFFICIENT_ROUTES)}")
    if asked != "auto":
        return asked
    from deto_lammps.solvers.lammps.plugin import PluginBuildError, resolve_plugin

    try:
        resolve_plugin()
    except (PluginBuildError, OSError) as err:  # no compiler, or no writable cache folder
        _warn_text_route(str(err), set() if warned is None else warned)
        return "text"
    return "memory"


TEXT_ROUTE_WARNING = "text route"
"""The key of the text-route fallback's line in a ``warned`` set (``coefficient_route``)."""


def _warn_text_route(why: str, warned: set[str]) -> None:
    if TEXT_ROUTE_WARNING not in warned and world().Get_rank() == 0:
        import sys

        print(f"deto_lammps: bond stiffness goes to LAMMPS as text (slower; solver.bond_coefficients = 'text'): "
              f"{why.splitlines()[0].rstrip(':')}", file=sys.stderr)
    warned.add(TEXT_ROUTE_WARNING)


def fire_timestep(mass: float, k_max: float, tmax: float = FIRE_TMAX) -> float:
    """FIRE's initial time step (us) so that dtmax = tmax * dt stays stable for k_max (kN/mm)."""
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        dt = FIRE_SAFETY * 0.5 * np.sqrt(np.float64(mass) / np.float64(k_max)) / tmax
    if not (np.isfinite(dt) and dt > 0):  # a stiffness that underflows (material.k0 = 5e-324)
        raise CaseError(f"the stiffest bond, {k_max:g} kN/mm, with particle mass {mass:g} mg, leaves FIRE no "
                        "finite time step: raise material.k0 (kN/mm), or give solver.dt (us)")
    return float(dt)


def stiffest(model: Model, k_max: float) -> float:
    """The k_max of ``fire_timestep`` (kN/mm) with the model's springs to ground: the stiffest
    bond's k_max plus the stiffest spring. The limit 0.5 sqrt(m / k_max) was measured against
    the stiffest bond, so it stands for the largest eigenvalue of the lattice's M^-1 K, some
    c k_max / m with c >= 1 (a bond to a held particle alone gives c = 1). A spring adds s to
    one diagonal entry of K, which raises that eigenvalue by at most s (Weyl), to at most
    (c k_max + s) / m <= c (k_max + s) / m: the sum is safe whatever the lattice, where the max
    would not be (a spring on the particle of the stiffest bond adds to it, it does not
    replace it). Springs are usually far softer than the solid bonds, so this costs little."""
    if model.springs is None:
        return k_max
    return k_max + float(model.springs.max())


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
        predictor: bool = True,
        predictor_solver: str = "lu",
        chord_steps: bool = True,
        fire_tmax: float = FIRE_TMAX,
        comm=None,
        warned: set[str] | None = None,
    ):
        """``chord_steps``: near equilibrium, one chord step on a recent factorisation before FIRE
        (``solvers.predictor``; base case 752 design iterations instead of 1,091, FIRE steps 3,191
        instead of 73,555). ``fire_tmax``: FIRE's tmax (``FIRE_TMAX``). ``comm``: the communicator
        LAMMPS, the predictor's PETSc and the engine's agreements run on (``runtime.comm``;
        default its ``world()``). ``warned``: the warnings this run has printed (``coefficient_route``)."""
        check_group_limit(model)
        self.comm = comm if comm is not None else world()
        check_supported(current_build())  # before anything else: one line on an unsupported LAMMPS
        self.model = model
        self.stops = stops or NoStops()
        self.load_steps = load_steps
        self.coefficients = coefficient_route(coefficients, warned)
        prefer_plugin = prefer_plugin or self.coefficients == "memory"
        self.route = model.law.lammps_route(model.lattice.diameter, prefer_plugin=prefer_plugin)
        plugin = None
        if self.route.plugin:
            from deto_lammps.solvers.lammps.plugin import resolve_plugin

            plugin = resolve_plugin()
        self.min_style = min_style
        self.chord_steps, self.fire_tmax = chord_steps, fire_tmax
        self.force_tol = ftol * model.load_scale
        self.max_iterations = max_iterations
        self.dt = dt
        self.warm_start = warm_start
        self._tmp = None if workdir is not None else tempfile.TemporaryDirectory(prefix="deto_lammps_")
        self.workdir = Path(workdir if workdir is not None else self._tmp.name)
        self.data_file = self.workdir / "model.data"
        self._write_data_file()
        # without a log of its own the engine logs into its work folder: set_log moves it later
        self.log = Path(log) if log else self.workdir / "lammps.log"
        self._log_offset = 0
        self._seen_warnings: set[str] = set()
        self.retries = 0
        min_modify = f"alpha0 {FIRE_ALPHA0} tmax {fire_tmax}" if min_style == "fire" else ""
        self.input = render_input(model, self.data_file, min_style, dmax, min_modify, prefer_plugin=prefer_plugin)
        self._start_lammps(plugin)
        self.report_progress = self.comm.Get_rank() == 0
        self.progress_options: dict = {}
        """Keyword arguments of progress.MinimizerProgress (after, every, out), e.g. for tests."""
        self._init_solve_state()
        self.predictor = None
        if predictor and model.law.is_linear:
            from deto_lammps.solvers.predictor import NewtonPredictor

            self.predictor = NewtonPredictor(model, predictor_solver, comm=self.comm)
        self.predictions = 0
        self._free_mask = ~model.fixed
        self._coeff_file = self.workdir / "bond_coeffs.in"
        self.bonds_sent = 0
        self.timings: dict[str, float] = defaultdict(float)
        """Seconds spent per phase, summed over calls: bond_coeff, predict (Newton steps), minimize, gather, other."""

    def _init_solve_state(self) -> None:
        """What the solves start from: the LAMMPS instance as its input leaves it, nothing sent or solved yet."""
        model = self.model
        self.last_dt = None
        self._stress_defined = False
        self._k_sent = np.zeros(model.lattice.n_bonds)  # the template sets every K to 0
        self._load_scale = 1.0
        self._imposed_scale = 0.0  # the atoms start on the lattice: no displacement imposed yet
        self._solved = False
        self._elongation = np.zeros(model.lattice.n_bonds)  # at the current atom positions
        self.potential = Potential(model)
        self._at = model.lattice.positions  # the current atom positions (for ``residual``)

    def _write_data_file(self) -> None:
        """LAMMPS reads a data file (read_data) and an include file on rank 0 alone and broadcasts
        what it reads, so the other ranks need not write them (N copies on N ranks: 39 s and ~1 GB
        of text each at 4e6 particles). read_data checks on every rank that its file is readable,
        so they leave an empty one at their own path."""
        lattice = self.model.lattice
        self.writes_files = self.comm.Get_rank() == 0
        if self.writes_files:
            with phase(f"LAMMPS: writing the data file ({lattice.n_particles:,} atoms, {lattice.n_regular_bonds:,} bonds)"):
                write_data(self.data_file, self.model)
        else:
            self.data_file.write_text("")

    def _start_lammps(self, plugin) -> None:
        """The LAMMPS instance with ``self.input`` read, the halt, stop and reduction fixes defined."""
        model = self.model
        self.lmp = new_lammps(log=self.log, comm=self.comm)
        if plugin is not None:
            from deto_lammps.solvers.lammps.plugin import register_bond_style

            register_bond_style(self.lmp, plugin)
        with phase("LAMMPS: reading the data file and the input"):
            self.lmp.commands_string(self.input)
        # a thermo line every THERMO_EVERY steps, flushed, for MinimizerProgress (short solves print none)
        self.lmp.commands_string(f"thermo {THERMO_EVERY}\nthermo_modify flush yes")
        natoms = self.lmp.get_natoms()
        if natoms != model.lattice.n_particles:
            raise EquilibriumError(f"LAMMPS read {natoms} atoms, expected {model.lattice.n_particles}")
        self.r0 = model.lattice.diameter
        self._halt = model.law.saturates
        self._halt_fix = (f"fix deto_halt all halt {RUNAWAY_CHECK_EVERY} "
                          f"bondmax > {(1 + MAX_SOLID_STRAIN) * self.r0!r} error continue message no")
        if self._halt:
            self.lmp.command(self._halt_fix)
        if self.stops.folder is not None:
            self.lmp.commands_string(_stop_commands(self.stops))
        # an equal-style variable, redefined per call: internal variables need
        # lammps.set_internal_variable, which the Python modules before 2024 do not have

    def _positions(self) -> np.ndarray:
        # gather_atoms orders by atom ID on every rank, whatever the domain decomposition
        x = np.ctypeslib.as_array(self.lmp.gather_atoms("x", 1, 3)).reshape(-1, 3)
        return x[:, : self.model.lattice.dim].copy()

    def _minimize(self) -> float:
        """One ``minimize`` on the absolute force norm; returns the final force norm (kN).

        For a law that saturates, ``fix halt`` stops a minimisation whose longest bond passes
        (1 + MAX_SOLID_STRAIN) r0: past the limit load the minimiser runs away, and would
        otherwise spend its whole iteration cap doing so. A halt caused by void bonds only
        (solid ones within the limit) is no runaway: the minimisation then continues without it.
        """
        cmd = (f"minimize 0.0 {self.force_tol:.10g} {self.max_iterations} "
               f"{EVALUATIONS_PER_ITERATION * self.max_iterations}")
        with MinimizerProgress(self.log if self.report_progress else None, self.force_tol, **self.progress_options):
            self.lmp.command(cmd)
        if self.stop_requested(HARD):  # fix deto_stop halted it: drop this equilibrium
            raise RunInterrupted(self.stops.signum or signal.SIGTERM, immediate=True)
        fnorm = float(self.lmp.get_thermo("fnorm"))
        if self._halt and fnorm > self.force_tol:
            positions = self._positions()
            elongation = self._elongations(positions)
            if elongation.max() > MAX_SOLID_STRAIN * self.r0:
                eq = Equilibrium(positions, elongation, 0, fnorm)
                why = beyond_strain_limit(self.model, self._k_sent, eq)
                if why is not None:
                    raise EquilibriumError(f"LAMMPS {self.min_style} ran away (stopped by fix halt): {why}")
                self.lmp.command("unfix deto_halt")
                self.lmp.command(cmd)
                self.lmp.command(self._halt_fix)
                fnorm = float(self.lmp.get_thermo("fnorm"))
        return fnorm

    def new_warnings(self) -> list[str]:
        """LAMMPS WARNING lines written to the log since the last call, each distinct one once."""
        if self.log is None or not self.log.exists():
            return []
        with open(self.log, "rb") as fh:
            fh.seek(self._log_offset)
            text = fh.read().decode(errors="replace")
            self._log_offset = fh.tell()
        found = []
        for line in text.splitlines():
            if line.startswith("WARNING") and line not in self._seen_warnings:
                self._seen_warnings.add(line)
                found.append(line)
        return found

    def _send_bond_coefficients(self, k: np.ndarray) -> None:
        """Hand LAMMPS the bond stiffness (kN/mm per bond) where it changed since the last call.

        ``memory`` (bond_style deto): one ``bond_coeff * memory ADDRESS COUNT R0`` copies the
        whole array from this process's memory, exactly and without text. ``text``: the changed
        bonds' lines through one include file (about twice as fast to parse as
        ``commands_string``); bonds between two particles held at a bound of chi keep exactly the
        same stiffness, so late in a run most lines need not be formatted or parsed.
        """
        changed = np.flatnonzero(k != self._k_sent)
        if len(changed) == 0:
            return
        m = self.model.lattice.n_regular_bonds
        if m < len(k):
            self._send_mirror_stiffness(k[m:])
            changed = changed[changed < m]
        if self.coefficients == "memory":
            values = np.ascontiguousarray(self.route.coefficient(k[:m]), dtype=np.float64)
            self.lmp.command(f"bond_coeff * memory {values.ctypes.data} {len(values)} {self.r0!r}")
        else:
            if self.writes_files:
                self._coeff_file.write_text(bond_coeff_commands(k[changed], self.r0, changed + 1, self.route))
            self.lmp.command(f"include {self._coeff_file}")
        self._k_sent = k.copy()
        self.bonds_sent += len(changed)

    def _send_mirror_stiffness(self, k_mirror: np.ndarray) -> None:
        """A half model's mirror bonds' stiffness (kN/mm) into the per-atom ``d_deto_kmir_X`` of
        their particles (``inputs.mirror_commands``), on every rank for the atoms it owns."""
        from deto_lammps.solvers.lammps.inputs import mirror_particles

        mirrors = self.model.lattice.mirrors
        ids = self.lmp.numpy.extract_atom("id")
        for axis in np.unique(mirrors.axes):
            per_particle = np.zeros(self.model.lattice.n_particles)
            per_particle[mirror_particles(self.model, axis)] = k_mirror[mirrors.axes == axis]
            target = self.lmp.numpy.extract_atom(f"d_deto_kmir_{'xyz'[axis]}")
            local = len(target)
            target[:] = per_particle[ids[:local] - 1]

    def set_positions(self, positions: np.ndarray) -> None:
        """Start the next solve from these positions (``(N, dim)`` mm, by particle index), e.g. on resume."""
        self._place(positions)
        self._solved = True
        self._imposed_scale = 1.0  # positions of a full-load equilibrium

    def _place(self, positions: np.ndarray) -> None:
        x = np.zeros((self.model.lattice.n_particles, 3))
        x[:, : positions.shape[1]] = positions
        self.lmp.scatter_atoms("x", 1, 3, np.ctypeslib.as_ctypes(x.ravel()))
        self._elongation = self._elongations(positions)

    def set_log(self, path: str | Path) -> None:
        """Continue LAMMPS' log in ``path``, with what it logged so far (rank 0 alone calls this)."""
        path = Path(path)
        self.lmp.command("log none")
        if self.log.exists():
            shutil.copyfile(self.log, path)
        self.lmp.command(f"log {path} append")
        self.log = path

    def any_rank(self, flag: bool) -> bool:
        """Whether ``flag`` holds on any MPI rank (collective, on the engine's communicator)."""
        return any_rank(self.comm, flag)

    def stop_requested(self, level: str = SOFT) -> bool:
        """Whether any MPI rank was asked to stop (collective, on the engine's communicator)."""
        return any_rank(self.comm, self.stops.requested(level))

    def _set_load_scale(self, scale: float) -> None:
        if scale != self._load_scale:
            self.lmp.commands_string(load_commands(self.model, scale))
            self._load_scale = scale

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
        return float(np.linalg.norm(gradient[self._free_mask]))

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
                start = self.predictor.predict(self._positions(), bond_stiffness, load, PREDICT_TARGET * tol)
            if start is not None:
                self._place(start)
                self.predictions += 1
        if self.chord_steps:
            with phase("predictor: chord step"):
                start = self.predictor.correct(self._positions(), bond_stiffness, load, tol)
            if start is not None:
                self._place(start)
        self.timings["predict"] += time.perf_counter() - t0

    def solver_state(self) -> dict | None:
        """What a checkpoint keeps so that a resumed run takes the same steps: the chord
        factorisation's basis (``NewtonPredictor.chord_state``), or None."""
        return None if self.predictor is None else self.predictor.chord_state()

    def restore_solver_state(self, state: dict | None) -> None:
        if self.predictor is not None:
            self.predictor.restore_chord_state(state)

    def solve(self, bond_stiffness: np.ndarray) -> Equilibrium:
        """Equilibrium of one design at the full load: from the previous equilibrium (warm start),
        or from the lattice in ``load_steps`` increments. A law that saturates falls back to
        following the load from rest when one go fails, to bracket its limit load."""
        cold = not (self.warm_start and self._solved)
        eq = solve_on_path(self, self.model, bond_stiffness, cold, self.load_steps,
                           fallback=self.model.law.saturates)
        self._solved = True
        return eq

    def equilibrium_from(self, start: np.ndarray | None, bond_stiffness: np.ndarray, load: float,
                         path: bool = False) -> Equilibrium:
        """Minimise under ``load`` x the dead loads from positions ``start`` (None: where the atoms
        are). ``path`` (a step of a load path) changes nothing here: fix halt already ends runaways."""
        if not np.all(np.isfinite(bond_stiffness)) or np.any(bond_stiffness < 0):
            raise EquilibriumError("bond stiffness must be finite and non-negative")
        lmp = self.lmp
        t0 = time.perf_counter()
        self._send_bond_coefficients(bond_stiffness)
        t1 = time.perf_counter()
        if self.model.displacement_controlled and (start is not None or load != self._imposed_scale):
            # the held components sit at load x the imposed displacement; fix setforce keeps them there
            x = (self._positions() if start is None else start).copy()
            held = self.model.fixed
            x[held] = (self.model.lattice.positions + load * self.model.imposed)[held]
            self._place(x)
            self._imposed_scale = load
        elif start is not None:
            self._place(start)
        self._set_load_scale(load)
        predicted_before = self.timings["predict"]
        self._predict(bond_stiffness, load)
        # the stiffest bond at the start, by its tangent k g'' for laws that stiffen with strain
        tangent = bond_stiffness if self.model.law.is_linear else (
            bond_stiffness * np.maximum(1.0, self.model.law.d2g(self._elongation)))
        if self.model.lattice.n_regular_bonds < len(tangent):  # a mirror bond holds its particle with 4 k, a bond 2 k
            tangent = np.concatenate([tangent[:self.model.lattice.n_regular_bonds],
                                      2.0 * tangent[self.model.lattice.n_regular_bonds:]])
        k_max = stiffest(self.model, float(tangent.max()))
        dt = fire_timestep(self.model.mass, k_max, self.fire_tmax) if self.dt == "auto" else float(self.dt)
        if dt != self.last_dt:
            lmp.command(f"timestep {dt:.10g}")
            self.last_dt = dt
        step0 = int(lmp.get_thermo("step"))
        t2 = time.perf_counter()
        residual = self._minimize()
        # FIRE that stalls on its iteration cap is usually a time step too large for the stiffest
        # bond: continue from where it stopped with half, then a quarter, of the time step.
        for _ in range(2):
            if residual <= self.force_tol or self.dt != "auto" or self.min_style != "fire":
                break
            self.retries += 1
            dt /= 2
            lmp.command(f"timestep {dt:.10g}")
            self.last_dt = dt
            residual = self._minimize()
        t3 = time.perf_counter()
        iterations = int(lmp.get_thermo("step")) - step0
        positions = self._positions()
        t4 = time.perf_counter()
        self.timings["bond_coeff"] += t1 - t0
        self.timings["minimize"] += t3 - t2
        self.timings["gather"] += t4 - t3
        self.timings["other"] += t2 - t1 - (self.timings["predict"] - predicted_before)
        if lmp.get_natoms() != self.model.lattice.n_particles:
            raise EquilibriumError(
                f"LAMMPS lost atoms ({lmp.get_natoms()} of {self.model.lattice.n_particles} left): the minimiser "
                "diverged; lower solver.dt or solver.dmax"
            )
        if not (np.all(np.isfinite(positions)) and np.isfinite(residual)):
            raise EquilibriumError("LAMMPS returned non-finite positions or forces: the minimiser diverged; "
                                   "lower solver.dt or solver.dmax")
        self._elongation = self._elongations(positions)
        if residual <= self.force_tol and self.predictor is not None:
            self.predictor.commit()
        if residual > self.force_tol:
            raise EquilibriumError(
                f"LAMMPS {self.min_style} stopped after {iterations} iterations with |f| = {residual:.3g} kN "
                f"> ftol * max|F| = {self.force_tol:.3g} kN"
                + (" (also with the time step halved twice)" if self.dt == "auto" and self.min_style == "fire" else "")
                + "; raise solver.max_iterations or solver.ftol"
                + ("" if self.dt == "auto" else ", or set solver.dt = 'auto'")
            )
        return Equilibrium(positions, self._elongation.copy(), iterations, residual)

    def lammps_stress_volume(self) -> np.ndarray:
        """LAMMPS' own ``compute stress/atom`` (bond part) at its current state, ``(N, 3)``
        [xx, yy, xy] (2D) or ``(N, 6)`` [xx, yy, zz, xy, xz, yz] (3D) in kN mm (stress x volume,
        tension positive), ordered by atom ID: an independent check of
        ``mechanics.stress.equilibrium_stress_volume``, which is what runs write.

        Built on first use: from then on thermo output references the compute, so LAMMPS
        tallies the per-atom virial on the last step of every minimisation (a case that never
        asks for stress never pays for it). The first call runs ``run 0`` to tally it now.
        """
        lmp = self.lmp
        if not self._stress_defined:
            lmp.commands_string(
                "compute deto_stress all stress/atom NULL bond\n"
                "variable deto_sxx atom c_deto_stress[1]\n"
                "compute deto_stress_sum all reduce sum v_deto_sxx\n"
                "thermo_style custom step pe fnorm fmax c_deto_stress_sum\n"
                "thermo_modify norm no flush yes\n"
                "run 0 post no"
            )
            self._stress_defined = True
            self._log_offset = self.log.stat().st_size if self.log and self.log.exists() else 0  # our own warnings
        s = np.ctypeslib.as_array(lmp.gather("c_deto_stress", 1, 6)).reshape(-1, 6)
        return (s[:, [0, 1, 3]] if self.model.lattice.dim == 2 else s).copy()

    def close(self) -> None:
        if self.lmp is not None:
            self.lmp.close()
            self.lmp = None
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
