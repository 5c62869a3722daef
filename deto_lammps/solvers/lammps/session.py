"""One LAMMPS instance holding one model: what the LAMMPS engine (``lammps.engine``) asks of LAMMPS.

The session writes the model's data file and input, starts LAMMPS on the communicator, hands it
the bond stiffness (``memory``: one ``bond_coeff * memory`` copy through ``bond_style deto``;
``text``: the changed bonds' lines in one include file; ``weights``: one bond type for all bonds
and the per-atom weights w = chi^p of the owned atoms, ``bond_style deto ... weights``), places the atoms and reads them back,
runs ``minimize`` (fix halt against runaways, FIRE's time step, the halving retries), reads its
log's warnings and LAMMPS' own stress, and closes. Convergence is on the absolute force norm
(``ftol * max|F|``), never on ``etol``: ``fix addforce`` energy is -F.x in absolute coordinates,
which makes LAMMPS' relative energy test meaningless. It knows nothing of load paths, predictors
or equilibria: the engine decides what to solve, the session how LAMMPS solves it.
"""

from __future__ import annotations

import shutil
import signal
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deto_lammps.errors import CaseError
from deto_lammps.io.lammps_data import bond_coeff_commands, write_data
from deto_lammps.mechanics.model import Model
from deto_lammps.runtime.comm import any_rank, world
from deto_lammps.runtime.interrupts import HARD, SOFT, NoStops, RunInterrupted
from deto_lammps.runtime.progress import THERMO_EVERY, MinimizerProgress, phase
from deto_lammps.solvers.engine import EquilibriumError
from deto_lammps.solvers.lammps.build import check_supported, current_build
from deto_lammps.solvers.lammps.inputs import check_group_limit, load_commands, mirror_particles, render_input
from deto_lammps.solvers.lammps.runtime import new_lammps
from deto_lammps.solvers.lammps.weights import PROPERTY, BondWeights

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


def fire_timestep(mass: float, k_max: float, tmax: float = FIRE_TMAX) -> float:
    """FIRE's initial time step (us) so that dtmax = tmax * dt stays stable for k_max (kN/mm)."""
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        dt = FIRE_SAFETY * 0.5 * np.sqrt(np.float64(mass) / np.float64(k_max)) / tmax
    if not (np.isfinite(dt) and dt > 0):  # a stiffness that underflows (material.k0 = 5e-324)
        raise CaseError(f"the stiffest bond, {k_max:g} kN/mm, with particle mass {mass:g} mg, leaves FIRE no "
                        "finite time step: raise material.k0 (kN/mm), or give solver.dt (us)")
    return float(dt)


COEFFICIENT_ROUTES = ("auto", "memory", "text", "weights")
PLUGIN_ROUTES = ("memory", "weights")
"""The routes that need the package's ``bond_style deto``."""


def coefficient_route(asked: str, warned: set[str] | None = None) -> str:
    """``memory``, ``text`` or ``weights``: how bond stiffness reaches LAMMPS (``solver.bond_coefficients``).

    ``weights`` (asked for by name only): one bond type and per-atom weights (``lammps.weights``). ``auto`` is ``memory`` where the package's plugin builds (a C++ compiler is present or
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


@dataclass(frozen=True)
class Minimizer:
    """How LAMMPS minimises (``solver.min_style``, ``max_iterations``, ``dt``, ``dmax``)."""

    style: str = "fire"
    max_iterations: int = 200000
    """minimize's cap on iterations (its cap on force evaluations: ``EVALUATIONS_PER_ITERATION`` x this)."""
    dt: float | str = "auto"
    """The time step, us, or ``auto``: from the stiffest bond at each start (``fire_timestep``)."""
    dmax: float = 0.01
    """The largest move of an atom in one line-search step (cg, sd), mm."""
    fire_tmax: float = FIRE_TMAX

    @property
    def halves_its_step(self) -> bool:
        """Whether a minimisation that stalls on its cap goes on with half, then a quarter, of the
        time step: FIRE's own (``dt = auto``) alone."""
        return self.dt == "auto" and self.style == "fire"

    def command(self, force_tol: float) -> str:
        """The ``minimize`` command down to ``force_tol`` (kN) on the absolute force norm."""
        return (f"minimize 0.0 {force_tol:.10g} {self.max_iterations} "
                f"{EVALUATIONS_PER_ITERATION * self.max_iterations}")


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


class LammpsLog:
    """LAMMPS' log file and the WARNING lines in it that were not yet reported."""

    def __init__(self, path: Path):
        self.path = path
        self._offset = 0  # bytes already read
        self._seen: set[str] = set()

    def new_warnings(self) -> list[str]:
        """WARNING lines written since the last call, each distinct one once."""
        if not self.path.exists():
            return []
        with open(self.path, "rb") as fh:
            fh.seek(self._offset)
            text = fh.read().decode(errors="replace")
            self._offset = fh.tell()
        found = []
        for line in text.splitlines():
            if line.startswith("WARNING") and line not in self._seen:
                self._seen.add(line)
                found.append(line)
        return found

    def skip(self) -> None:
        """Report none of what the log holds so far (warnings the session caused itself)."""
        self._offset = self.path.stat().st_size if self.path.exists() else 0


class LammpsSession:
    """A LAMMPS instance that has read ``model``'s data file and input, on ``comm`` (``runtime.comm``;
    default its ``world()``), minimising as ``minimizer`` says.

    ``coefficients``: how bond stiffness reaches LAMMPS, ``auto``, ``memory``, ``text`` or
    ``weights`` (``coefficient_route``; ``warned``: the warnings the run has printed);
    ``prefer_plugin``: ``bond_style deto`` even on the text route (the memory and weights routes
    are on it). ``halt_bondmax``:
    the bond length (mm) past which ``fix halt`` stops a minimisation (a law that saturates runs
    away past its limit load), or None. ``stops``: the run's ``interrupts.StopRequests``, which
    halt a minimisation on every rank at the same step. ``workdir``: where the data file and the
    include file go (default: a temporary folder, removed on ``close``); ``log``: LAMMPS' log
    file (default: ``lammps.log`` in the work folder; ``move_log`` moves it).
    """

    def __init__(self, model: Model, minimizer: Minimizer, coefficients: str = "auto", prefer_plugin: bool = False,
                 halt_bondmax: float | None = None, stops=None, comm=None, workdir: str | Path | None = None,
                 log: str | Path | None = None, warned: set[str] | None = None):
        check_group_limit(model)
        self.comm = comm if comm is not None else world()
        check_supported(current_build())  # before anything else: one line on an unsupported LAMMPS
        self.model, self.minimizer, self.stops = model, minimizer, stops or NoStops()
        self.coefficients = coefficient_route(coefficients, warned)
        """``memory``, ``text`` or ``weights`` (``coefficient_route``)."""
        prefer_plugin = prefer_plugin or self.coefficients in PLUGIN_ROUTES
        self.weights = BondWeights(model) if self.coefficients == "weights" else None
        """The per-atom weights' bond types and factorisation (``lammps.weights``), on the weights route."""
        self.route = model.law.lammps_route(model.lattice.diameter, prefer_plugin=prefer_plugin)
        plugin = None
        if self.route.plugin:  # built (or found) before anything is written
            from deto_lammps.solvers.lammps.plugin import resolve_plugin

            plugin = resolve_plugin()
        self._tmp = None if workdir is not None else tempfile.TemporaryDirectory(prefix="deto_lammps_")
        self.workdir = Path(workdir if workdir is not None else self._tmp.name)
        self.log = LammpsLog(Path(log) if log else self.workdir / "lammps.log")
        min_modify = f"alpha0 {FIRE_ALPHA0} tmax {minimizer.fire_tmax}" if minimizer.style == "fire" else ""
        self.input = render_input(model, self.workdir / "model.data", minimizer.style, minimizer.dmax, min_modify,
                                  prefer_plugin=prefer_plugin, weights=None if self.weights is None else PROPERTY)
        """The input LAMMPS read after the data file (``templates/model.in``)."""
        self._halt_fix = None if halt_bondmax is None else (
            f"fix deto_halt all halt {RUNAWAY_CHECK_EVERY} bondmax > {halt_bondmax!r} error continue message no")
        self._k_sent = np.zeros(model.lattice.n_bonds)  # the template sets every K to 0
        self._type_coefficients_sent = False  # the weights route's K_t, sent with the first weights
        self._offered_weights: np.ndarray | None = None
        """chi^p of the next stiffness, where the caller knows it (``offer_weights``)."""
        self._load_scale = 1.0
        self._timestep = None
        self._stress_defined = False
        self.bonds_sent = 0
        """Bonds whose stiffness changed and went to LAMMPS, summed over the calls (``send_bond_stiffness``)."""
        self.retries = 0
        """Minimisations continued with a halved time step (``minimize``)."""
        self.rescues = 0
        """Minimisations that Newton steps took on from FIRE's iteration cap (``minimize``)."""
        self.progress_options: dict = {}
        """Keyword arguments of progress.MinimizerProgress (after, every, out), e.g. for tests."""
        self._write_data_file()
        self.lmp = self._start(plugin)
        """The LAMMPS instance (``lammps.lammps``); None once closed."""

    @property
    def _writes_files(self) -> bool:
        # LAMMPS reads a data file (read_data) and an include file on rank 0 alone and broadcasts
        # what it reads, so the other ranks need not write them
        return self.comm.Get_rank() == 0

    def _write_data_file(self) -> None:
        """The data file on rank 0 (not N copies on N ranks: each would cost the whole file's time
        and text, docs/performance.md); read_data checks on every rank that its file is readable, so the other ranks
        leave an empty one at their own path."""
        lattice, path = self.model.lattice, self.workdir / "model.data"
        if self._writes_files:
            with phase(f"LAMMPS: writing the data file ({lattice.n_particles:,} atoms, {lattice.n_regular_bonds:,} bonds)"):
                write_data(path, self.model, bond_types=None if self.weights is None else self.weights.types)
        else:
            path.write_text("")

    def _start(self, plugin):
        """A LAMMPS instance with ``bond_style deto`` registered (``plugin``, or None), the input
        read, the halt and stop fixes defined."""
        n = self.model.lattice.n_particles
        lmp = new_lammps(log=self.log.path, comm=self.comm)
        if plugin is not None:
            from deto_lammps.solvers.lammps.plugin import register_bond_style

            register_bond_style(lmp, plugin)
        with phase("LAMMPS: reading the data file and the input"):
            lmp.commands_string(self.input)
        # a thermo line every THERMO_EVERY steps, flushed, for MinimizerProgress (short solves print none)
        lmp.commands_string(f"thermo {THERMO_EVERY}\nthermo_modify flush yes")
        if lmp.get_natoms() != n:
            raise EquilibriumError(f"LAMMPS read {lmp.get_natoms()} atoms, expected {n}")
        if self._halt_fix is not None:
            lmp.command(self._halt_fix)
        if self.stops.folder is not None:
            lmp.commands_string(_stop_commands(self.stops))
        return lmp

    def command(self, text: str) -> None:
        """Run LAMMPS commands (one, or several on separate lines)."""
        if "\n" in text:
            self.lmp.commands_string(text)
        else:
            self.lmp.command(text)

    def thermo(self, keyword: str) -> float:
        """A thermo keyword's value at the last step (``step``, ``pe``, ``fnorm``, ``ebond``...)."""
        return float(self.lmp.get_thermo(keyword))

    def global_fix(self, fix: str, index: int | None = None) -> float:
        """A fix's global scalar, or element ``index`` of its global vector (``fix spring/self``'s
        energy, ``fix setforce``'s removed force)."""
        from lammps import LMP_STYLE_GLOBAL, LMP_TYPE_SCALAR, LMP_TYPE_VECTOR

        if index is None:
            return float(self.lmp.extract_fix(fix, LMP_STYLE_GLOBAL, LMP_TYPE_SCALAR))
        return float(self.lmp.extract_fix(fix, LMP_STYLE_GLOBAL, LMP_TYPE_VECTOR, index))

    def _gather(self, name: str) -> np.ndarray:
        # gather_atoms orders by atom ID on every rank, whatever the domain decomposition
        x = np.ctypeslib.as_array(self.lmp.gather_atoms(name, 1, 3)).reshape(-1, 3)
        return x[:, : self.model.lattice.dim].copy()

    def positions(self) -> np.ndarray:
        """The atoms' positions, ``(N, dim)`` mm by particle index (collective)."""
        return self._gather("x")

    def forces(self) -> np.ndarray:
        """The forces on the atoms at the last force evaluation, ``(N, dim)`` kN by particle index."""
        return self._gather("f")

    def place(self, positions: np.ndarray) -> None:
        """Move the atoms to ``positions`` (``(N, dim)`` mm by particle index)."""
        x = np.zeros((self.model.lattice.n_particles, 3))
        x[:, : positions.shape[1]] = positions
        self.lmp.scatter_atoms("x", 1, 3, np.ctypeslib.as_ctypes(x.ravel()))

    def check_atoms(self) -> None:
        """Raise ``EquilibriumError`` where LAMMPS lost atoms (a minimiser that diverged)."""
        n, left = self.model.lattice.n_particles, self.lmp.get_natoms()
        if left != n:
            raise EquilibriumError(f"LAMMPS lost atoms ({left} of {n} left): the minimiser "
                                   "diverged; lower solver.dt or solver.dmax")

    def send_bond_stiffness(self, k: np.ndarray) -> None:
        """Hand LAMMPS the bond stiffness (kN/mm per bond) where it changed since the last call.

        ``memory`` (bond_style deto): one ``bond_coeff * memory ADDRESS COUNT R0`` copies the
        whole array from this process's memory, exactly and without text. ``text``: the changed
        bonds' lines through one include file (about twice as fast to parse as
        ``commands_string``); bonds between two particles held at a bound of chi keep exactly the
        same stiffness, so late in a run most lines need not be formatted or parsed. ``weights``:
        the per-atom weights w with k = k0 w_i w_j (read back from ``k``, ``lammps.weights``) into
        the owned atoms' ``d_deto_w``; LAMMPS hands them to the ghosts at the next minimisation.
        """
        changed = np.flatnonzero(k != self._k_sent)
        if len(changed) == 0:
            return
        m, r0 = self.model.lattice.n_regular_bonds, self.model.lattice.diameter
        if m < len(k):
            self._send_mirror_stiffness(k[m:])
            changed = changed[changed < m]
        if self.weights is not None:
            self._send_weights(k)
        elif self.coefficients == "memory":
            values = np.ascontiguousarray(self.route.coefficient(k[:m]), dtype=np.float64)
            self.lmp.command(f"bond_coeff * memory {values.ctypes.data} {len(values)} {r0!r}")
        else:
            include = self.workdir / "bond_coeffs.in"
            if self._writes_files:
                include.write_text(bond_coeff_commands(k[changed], r0, changed + 1, self.route))
            self.lmp.command(f"include {include}")
        self._k_sent = k.copy()
        self.bonds_sent += len(changed)

    def offer_weights(self, weights: np.ndarray) -> None:
        """The per-particle factors w (``(N,)``, chi^p) of the stiffness the next
        ``send_bond_stiffness`` hands over, k = k0 w_i w_j: the weights route sends them as they
        are when their products give that stiffness exactly, instead of reading them back."""
        self._offered_weights = np.asarray(weights, dtype=np.float64)

    def _send_weights(self, k: np.ndarray) -> None:
        """The per-atom weights of stiffness ``k`` (kN/mm per bond) into the owned atoms' ``d_deto_w``
        (every rank, by atom ID), and the bond types' coefficients K_t = share x k0 once."""
        w = self.weights.of(k, self._offered_weights)
        if not self._type_coefficients_sent:
            r0 = self.model.lattice.diameter
            values = self.route.coefficient(self.weights.type_stiffness)
            self.lmp.commands_string("\n".join(f"bond_coeff {t} {float(c)!r} {r0!r}"
                                                for t, c in enumerate(values.tolist(), start=1)))
            self._type_coefficients_sent = True
        ids = self.lmp.numpy.extract_atom("id")
        target = self.lmp.numpy.extract_atom(PROPERTY)
        local = len(target)
        target[:] = w[ids[:local] - 1]

    def _send_mirror_stiffness(self, k_mirror: np.ndarray) -> None:
        """A half model's mirror bonds' stiffness (kN/mm) into the per-atom ``d_deto_kmir_X`` of
        their particles (``inputs.mirror_commands``), on every rank for the atoms it owns."""
        mirrors = self.model.lattice.mirrors
        ids = self.lmp.numpy.extract_atom("id")
        for axis in np.unique(mirrors.axes):
            per_particle = np.zeros(self.model.lattice.n_particles)
            per_particle[mirror_particles(self.model, axis)] = k_mirror[mirrors.axes == axis]
            target = self.lmp.numpy.extract_atom(f"d_deto_kmir_{'xyz'[axis]}")
            local = len(target)
            target[:] = per_particle[ids[:local] - 1]

    def set_load_scale(self, scale: float) -> None:
        """Apply ``scale`` x the model's dead loads."""
        if scale != self._load_scale:
            # an equal-style variable, redefined per call: internal variables need
            # lammps.set_internal_variable, which the Python modules before 2024 do not have
            self.lmp.commands_string(load_commands(self.model, scale))
            self._load_scale = scale

    def _set_timestep(self, dt: float) -> None:
        if dt != self._timestep:
            self.lmp.command(f"timestep {dt:.10g}")
            self._timestep = dt

    def minimize(self, force_tol: float, k_max: float,
                 halted: Callable[[np.ndarray, float], bool] | None = None,
                 rescue: Callable[[], bool] | None = None) -> tuple[float, int]:
        """Minimise from where the atoms are down to ``force_tol`` (kN), FIRE's time step from the
        stiffest bond ``k_max`` (kN/mm; ``fire_timestep``) unless the minimizer's ``dt`` is given.
        Returns the final force norm (kN) and the minimiser's steps.

        A minimisation that ends on its iteration cap above the tolerance first gets
        ``rescue()``, if given: Newton steps from where it stopped (the engine's predictor), which
        moves the atoms and returns True when they took any; it then settles from there. FIRE
        crawls along the soft modes of grey hinges (a mechanism's at high projection beta) for
        hundreds of thousands of steps that a Newton step crosses at once. What still stalls is
        usually a time step too large for the stiffest bond: it continues from where it stopped
        with half, then a quarter, of the time step.
        ``halted(positions, fnorm)``: where ``fix halt`` stopped a minimisation above the
        tolerance, whether it goes on without the halt (it raises where the state ran away).
        """
        m = self.minimizer
        dt = fire_timestep(self.model.mass, k_max, m.fire_tmax) if m.dt == "auto" else float(m.dt)
        self._set_timestep(dt)
        step0 = int(self.lmp.get_thermo("step"))
        residual = self._minimize(force_tol, halted)
        if residual > force_tol and rescue is not None and rescue():
            self.rescues += 1
            residual = self._minimize(force_tol, halted)
        for _ in range(2):
            if residual <= force_tol or not m.halves_its_step:
                break
            self.retries += 1
            dt /= 2
            self._set_timestep(dt)
            residual = self._minimize(force_tol, halted)
        return residual, int(self.lmp.get_thermo("step")) - step0

    def _minimize(self, force_tol: float, halted) -> float:
        """One ``minimize``; returns the final force norm (kN).

        ``fix halt`` stops a minimisation whose longest bond passes ``halt_bondmax``: past the
        limit load the minimiser runs away, and would otherwise spend its whole iteration cap
        doing so. A halt that ``halted`` finds no runaway continues without the fix.
        """
        cmd = self.minimizer.command(force_tol)
        reports = self.log.path if self.comm.Get_rank() == 0 else None
        with MinimizerProgress(reports, force_tol, **self.progress_options):
            self.lmp.command(cmd)
        if self.stop_requested(HARD):  # fix deto_stop halted it: drop this equilibrium
            raise RunInterrupted(self.stops.signum or signal.SIGTERM, immediate=True)
        fnorm = float(self.lmp.get_thermo("fnorm"))
        if self._halt_fix is not None and fnorm > force_tol and halted is not None and halted(self.positions(), fnorm):
            self.lmp.command("unfix deto_halt")
            self.lmp.command(cmd)
            self.lmp.command(self._halt_fix)
            fnorm = float(self.lmp.get_thermo("fnorm"))
        return fnorm

    def stop_requested(self, level: str = SOFT) -> bool:
        """Whether any MPI rank was asked to stop (collective, on the session's communicator)."""
        return any_rank(self.comm, self.stops.requested(level))

    def new_warnings(self) -> list[str]:
        """LAMMPS WARNING lines written to the log since the last call, each distinct one once."""
        return self.log.new_warnings()

    def move_log(self, path: str | Path) -> None:
        """Continue LAMMPS' log in ``path``, with what it logged so far (rank 0 alone calls this)."""
        path = Path(path)
        self.lmp.command("log none")
        if self.log.path.exists():
            shutil.copyfile(self.log.path, path)
        self.lmp.command(f"log {path} append")
        self.log.path = path

    def stress_volume(self) -> np.ndarray:
        """LAMMPS' own ``compute stress/atom`` (bond part) at its current state, ``(N, 3)``
        [xx, yy, xy] (2D) or ``(N, 6)`` [xx, yy, zz, xy, xz, yz] (3D) in kN mm (stress x volume,
        tension positive), ordered by atom ID.

        Built on first use: from then on thermo output references the compute, so LAMMPS
        tallies the per-atom virial on the last step of every minimisation (a case that never
        asks for stress never pays for it). The first call runs ``run 0`` to tally it now.
        """
        if not self._stress_defined:
            self.lmp.commands_string(
                "compute deto_stress all stress/atom NULL bond\n"
                "variable deto_sxx atom c_deto_stress[1]\n"
                "compute deto_stress_sum all reduce sum v_deto_sxx\n"
                "thermo_style custom step pe fnorm fmax c_deto_stress_sum\n"
                "thermo_modify norm no flush yes\n"
                "run 0 post no"
            )
            self._stress_defined = True
            self.log.skip()  # our own warnings
        s = np.ctypeslib.as_array(self.lmp.gather("c_deto_stress", 1, 6)).reshape(-1, 6)
        return (s[:, [0, 1, 3]] if self.model.lattice.dim == 2 else s).copy()

    def close(self) -> None:
        if self.lmp is not None:
            self.lmp.close()
            self.lmp = None
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
