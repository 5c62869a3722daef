"""``deto fracture RUN``: a run's 0-1 design broken in a LAMMPS bonded-particle (BPM) run.

The network is the 0-1 design's solid part: the particles at chi >= 0.5 and the bonds between
them, each with the run's solid bond stiffness k (kN/mm); solid pieces that reach no support and
no loaded particle are left out (they carry nothing and would only float). Each bond is a
``bond_style bpm/spring`` bond with ``smooth no`` and ``normalize no``: its force is
F = k (r - r0), exactly the run's harmonic bond U = k/2 (r - r0)^2 (LAMMPS' ``bond_style
harmonic`` K = k/2), until |r - r0| / r0 exceeds the critical strain, where LAMMPS breaks it for
good (in tension and in compression alike). ``pair_style bpm/spring`` pushes unbonded particles
apart below one diameter, so that broken pieces do not pass through each other; it acts on no
pair of the intact lattice (its nearest unbonded pairs are sqrt(3) D (hex) or sqrt(2) D (fcc) apart).

A fracture run is damped dynamics, not a minimisation (LAMMPS breaks bonds during ``run`` only),
and it loads the design as the run did. Under force control the loaded particles carry the run's
loads scaled by one load factor, each its own share (``fix addforce``), and a stiff control spring
drives that factor so that the load's work-conjugate displacement s = sum F_i . u_i / |sum F|
grows at a constant speed: displacement control of the load as a whole, so the curve passes its
peak, without gripping the loaded particles together (which would load each by what holding it
costs rather than by its share). Under displacement control the supports move at a constant speed
(``fix move``) along the run's imposed displacements. The supports hold what they hold in the run,
and the other particles move under ``fix nve``. Two dampers keep it quasi-static: the bonds' own
damping (gamma, a fraction ``BOND_DAMPING`` of a bond's critical damping, which kills the
particle-scale ringing) and ``fix viscous`` at ``VISCOUS_DAMPING`` of critical for the structure's
lowest mode, estimated from the linear response (Rayleigh quotient). The default ramp speed
reaches the linear estimate of the first break after ``PERIODS_TO_BREAK`` periods of that mode;
the viscous drag then biases the force by about 2 zeta / (omega t) ~ 1 %, which the two-rate check
(the chosen speed and half of it, peaks within ``RATE_TOLERANCE``) measures.

The force is the load's magnitude, the load factor times |sum F| (kN), and the displacement s
(mm), both averaged over each output interval; under displacement control the force is the one
conjugate to the ramp, -sum f . p over the driven particles with p the unit ramp direction of
each, and the displacement the ramp's, v t. The run stops once the force has fallen below
``STOP_FRACTION`` of its peak after a break, or at the displacement cap.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from deto_lammps.io.files import atomic_write
from deto_lammps.mechanics.model import SOLID_THRESHOLD, Model
from deto_lammps.setup.goals import RESPONSE_KINDS

BOND_DAMPING = 0.5
"""The bonds' gamma as a fraction of a bond's critical damping sqrt(2 k m) (two particles of mass m)."""
VISCOUS_DAMPING = 0.5
"""``fix viscous``'s damping ratio for the structure's lowest mode (gamma_v = 2 zeta m omega_1)."""
PERIODS_TO_BREAK = 20
"""The default ramp reaches the linear estimate of the first break after this many periods of the
lowest mode."""
TIMESTEP_FRACTION = 0.1
"""dt = this x sqrt(m / k_max): velocity Verlet on a lattice of k_max is stable to ~0.5 of it."""
ROWS_TO_BREAK = 200
"""Output rows (curve.csv lines) up to the linear estimate of the first break."""
STOP_FRACTION = 0.2
"""The run stops once the force, after a bond broke, falls below this fraction of its peak."""
CAP_FACTOR = 5.0
"""The default displacement cap: this x the linear estimate of the first break's displacement."""
RATE_TOLERANCE = 0.03
"""The two-rate check holds when the peaks differ by at most this fraction."""
FRAMES = 60
"""Dump frames of the chosen rate's run, about, up to the cap."""
MAX_MOVE_GROUPS = 24
"""Distinct (held, driven) patterns of the supports and loads, each a ``fix move`` group (LAMMPS
allows 32 groups); as many distinct load vectors, each an ``fix addforce`` group."""
CONTROL_STIFFNESS = 100.0
"""The control spring on the load's displacement s: this x the design's own stiffness in s
(|sum F| / s at the linear response), capped where it would bind the time step."""

CURVE_COLUMNS = ("time", "displacement", "force", "bonds_broken", "bonds_intact")


class FractureError(ValueError):
    """A fracture run that cannot be posed; the message says which input and why."""


@dataclass(frozen=True)
class Network:
    """A BPM network: particles (mm), bonds between them, their stiffness (kN/mm), and how each
    displacement component is treated: ``held`` (not moved by the dynamics) and, of those,
    ``pattern`` the ramp's displacement per unit ramp (0 where held still)."""

    positions: np.ndarray
    """``(n, dim)`` mm, the reference (stress-free) state."""
    bonds: np.ndarray
    """``(m, 2)`` particle indices into ``positions``."""
    stiffness: np.ndarray
    """``(m,)`` kN/mm: F = k (r - r0)."""
    diameter: float
    mass: float
    """mg per particle."""
    held: np.ndarray
    """``(n, dim)`` bool: the component follows the ramp (``pattern`` x s), else moves freely."""
    pattern: np.ndarray
    """``(n, dim)`` displacement per mm of ramp (0 on a held-still component, and on free ones)."""
    types: np.ndarray
    """``(n,)`` atom types for the dumps: 1 free, 2 supported, 3 loaded (``io.dumps``)."""
    particles: np.ndarray | None = None
    """``(n,)`` each particle's index in the run's lattice (None: a network built directly)."""
    load: np.ndarray | None = None
    """``(n, dim)`` the run's load per particle over its magnitude |sum F| (1/1: a load factor of
    1 kN puts load x 1 kN on each), ramped by the control spring; None: the ramp is ``pattern``'s."""

    @property
    def dim(self) -> int:
        return int(self.positions.shape[1])

    @property
    def driven(self) -> np.ndarray:
        return self.held & (self.pattern != 0)

    @property
    def loaded(self) -> np.ndarray:
        """``(n,)`` bool: the particles the ramp acts on (loaded, or moved along the ramp)."""
        if self.load is not None:
            return (self.load != 0).any(axis=1)
        return (self.pattern != 0).any(axis=1)


def critical_strain_of(case) -> float | None:
    """The limit of the case's constraint on bond strains (``[[constraints]] kind = "strain"``),
    or None where it has none (read defensively: a case-like object without those has none)."""
    for c in getattr(case, "constraints", None) or []:
        traits = RESPONSE_KINDS.get(getattr(c, "kind", None))
        if traits is not None and traits.limits_bond_strain and getattr(c, "limit", None) is not None:
            return float(c.limit)
    return None


def check_law(model: Model) -> None:
    """Refuse a law that ``bond_style bpm/spring`` does not reproduce: its force is linear in
    r - r0 up to the break, so only the harmonic law maps exactly."""
    if not model.law.is_linear:
        raise FractureError(
            f"material.law = {model.law.name!r}: bond_style bpm/spring's bond force is linear, F = k (r - r0), up "
            f"to its critical strain, which reproduces the harmonic law alone; the run's {model.law.label} law "
            f"({model.law.shape.behaviour}) has no exact BPM counterpart, so its design cannot be broken here")


def network_of_design(model: Model, chi: np.ndarray) -> tuple[Network, dict]:
    """The solid part of design ``chi`` under ``model``'s supports and load (or imposed
    displacement) as a BPM network, and what was left out: solid particles that reach no
    support and no load (``floating_particles``), supported and loaded particles the design
    leaves void (``void_supported_particles``, ``void_loaded_particles``)."""
    lattice = model.lattice
    if lattice.folded:
        raise FractureError("a folded model's network (a part standing for the whole): fracture runs on the whole "
                            "structure")
    solid = chi >= SOLID_THRESHOLD
    held = model.fixed.copy()
    load = None
    if model.displacement_controlled:
        prescribed = model.imposed
        driven = model.fixed & (prescribed != 0)
        pattern = np.where(driven, prescribed / np.abs(prescribed).max(), 0.0)
        driven_particles = (pattern != 0).any(axis=1)
    else:
        from deto_lammps.solvers.path import total_load

        force = np.where(held, 0.0, model.applied_force)
        driven_particles = (force != 0).any(axis=1)
        if not driven_particles.any():
            raise FractureError("the case loads no free component and imposes no displacement: nothing to ramp")
        pattern = np.zeros_like(force)
        load = force / total_load(model)
    # supported or loaded particles the design left void are simply not there (a support's edge
    # wider than the design's foot); a load none of whose particles is solid cannot be ramped
    if not (driven_particles & solid).any():
        raise FractureError(f"every loaded particle ({int(driven_particles.sum())}) is void in the 0-1 design "
                            f"(chi < {SOLID_THRESHOLD}): the design does not reach its load")
    used = held.any(axis=1) & solid
    solid_bond = solid[lattice.bonds].all(axis=1)
    bonds = lattice.bonds[solid_bond]
    keep = solid & _reaches(bonds, lattice.n_particles, used)
    if not driven_particles[keep].any():
        raise FractureError("no loaded particle is connected to the design's solid part")
    index = np.full(lattice.n_particles, -1)
    index[keep] = np.arange(int(keep.sum()))
    kept_bonds = (index[bonds] >= 0).all(axis=1)
    k = model.bond_stiffness(np.where(solid, chi, 0.0))[solid_bond][kept_bonds]
    types = np.ones(lattice.n_particles, dtype=np.int64)
    types[model.fixed.any(axis=1)] = 2
    types[driven_particles] = 3
    net = Network(positions=lattice.positions[keep], bonds=index[bonds[kept_bonds]], stiffness=k,
                  diameter=lattice.diameter, mass=model.mass, held=held[keep], pattern=pattern[keep],
                  types=types[keep], particles=np.flatnonzero(keep), load=None if load is None else load[keep])
    return net, {"floating_particles": int((solid & ~keep).sum()),
                 "void_supported_particles": int((model.fixed.any(axis=1) & ~driven_particles & ~solid).sum()),
                 "void_loaded_particles": int((driven_particles & ~solid).sum())}


def _reaches(bonds: np.ndarray, n: int, seeds: np.ndarray) -> np.ndarray:
    """``(n,)`` bool: the particles connected through ``bonds`` to a particle of ``seeds``."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(len(bonds)), (bonds[:, 0], bonds[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    return np.isin(label, np.unique(label[seeds]))


def linear_estimate(net: Network, critical_strain: float) -> dict:
    """The small-displacement response of the intact network along its ramp: the force per mm of
    ramp displacement (kN/mm), the ramp displacement at which the most strained bond reaches
    ``critical_strain`` (mm) and the force there (kN), and the lowest mode's angular frequency
    (1/us, the Rayleigh quotient of that response). A loaded network (``Network.load``) is
    solved under a load factor of 1 kN, one moved along ``pattern`` under a 1 mm ramp."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.linalg import spsolve

    n, dim = net.positions.shape
    d = net.positions[net.bonds[:, 1]] - net.positions[net.bonds[:, 0]]
    r0 = np.linalg.norm(d, axis=1)
    e = d / r0[:, None]
    block = net.stiffness[:, None, None] * e[:, :, None] * e[:, None, :]  # (m, dim, dim)
    a, b = net.bonds[:, 0], net.bonds[:, 1]
    comp = np.arange(dim)
    rows, cols, vals = [], [], []
    for (p, q, sign) in ((a, a, 1.0), (b, b, 1.0), (a, b, -1.0), (b, a, -1.0)):
        rows.append((p[:, None, None] * dim + comp[None, :, None]).repeat(dim, axis=2).ravel())
        cols.append((q[:, None, None] * dim + comp[None, None, :]).repeat(dim, axis=1).ravel())
        vals.append(sign * block.ravel())
    K = coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n * dim,) * 2).tocsr()
    held = net.held.ravel()
    u = net.pattern.ravel().astype(float).copy()
    free = ~held
    load = None if net.load is None else net.load.ravel()
    if free.any():
        Kff = K[free][:, free]
        # a tiny spring to ground on every free component keeps a piece that only the ramp's
        # direction holds (a mechanism transverse to it) from making the solve singular
        Kff = Kff + 1e-10 * float(net.stiffness.max()) * _identity(int(free.sum()))
        rhs = load[free] if load is not None else -(K[free][:, held] @ u[held])
        u[free] = spsolve(Kff.tocsc(), rhs)
    if load is not None:  # under 1 kN: s = load . u mm; per mm of s the force is 1 / s and u scales by 1 / s
        s = float(np.dot(load, u))
        u = u / s if s > 0 else u * math.nan
        force = 1.0 / s if s > 0 else math.nan
    else:
        f = K @ u
        force = float(np.dot(f[held], u[held]))  # the work of the reactions per unit ramp squared
    uv = u.reshape(n, dim)
    strain = np.einsum("ij,ij->i", uv[b] - uv[a], e) / r0
    largest = float(np.abs(strain).max())
    ramp = critical_strain / largest if largest > 0 else math.inf
    omega = math.sqrt(force / (net.mass * float(np.sum(u * u)))) if force > 0 else math.nan
    return {"force_per_mm": force, "first_break_displacement": ramp, "first_break_load": force * ramp,
            "lowest_omega": omega}


def _identity(n: int):
    from scipy.sparse import identity

    return identity(n, format="csr")


@dataclass
class Ramp:
    """One damped ramp: its rows (``CURVE_COLUMNS``), speed and settings, and how it ended."""

    rate: float
    """mm/us."""
    rows: list[dict] = field(default_factory=list)
    timestep: float = 0.0
    steps: int = 0
    ended: str = ""
    final_positions: np.ndarray | None = None
    intact_bonds: np.ndarray | None = None
    """``(m', 2)`` the network's bonds intact at the end (particle indices)."""

    @property
    def peak(self) -> dict:
        return max(self.rows, key=lambda r: r["force"])

    @property
    def first_break(self) -> dict | None:
        for i, r in enumerate(self.rows):
            if r["bonds_broken"] > 0:
                # the force it broke at: the largest of the rows up to the first broken bond
                return max(self.rows[: i + 1], key=lambda r: r["force"]) | {"row": i}
        return None

    def summary(self) -> dict:
        peak, first = self.peak, self.first_break
        return {"rate": self.rate, "timestep": self.timestep, "steps": self.steps, "ended": self.ended,
                "peak_load": peak["force"], "displacement_at_peak": peak["displacement"],
                "broken_at_peak": peak["bonds_broken"],
                "first_break_load": first and first["force"],
                "first_break_displacement": first and first["displacement"],
                "bonds_broken": self.rows[-1]["bonds_broken"]}


def _data_file(path: Path, net: Network, bond_type: np.ndarray) -> None:
    n, dim = net.positions.shape
    x = np.zeros((n, 3))
    x[:, :dim] = net.positions
    lo, hi = x.min(axis=0) - 2 * net.diameter, x.max(axis=0) + 2 * net.diameter
    if dim == 2:
        lo[2], hi[2] = -0.5 * net.diameter, 0.5 * net.diameter
    out = io.StringIO()
    out.write(f"deto_lammps fracture network\n\n{n} atoms\n{len(net.bonds)} bonds\n3 atom types\n"
              f"{int(bond_type.max())} bond types\n\n")
    for a, name in enumerate("xyz"):
        out.write(f"{float(lo[a])!r} {float(hi[a])!r} {name}lo {name}hi\n")
    out.write("\nMasses\n\n" + "".join(f"{t} {float(net.mass)!r}\n" for t in (1, 2, 3)) + "\nAtoms # bond\n\n")
    np.savetxt(out, np.column_stack([np.arange(1, n + 1), np.zeros(n), net.types, x]),
               fmt=["%d", "%d", "%d", "%.17g", "%.17g", "%.17g"])
    out.write("\nBonds\n\n")
    np.savetxt(out, np.column_stack([np.arange(1, len(net.bonds) + 1), bond_type, net.bonds + 1]), fmt="%d")
    path.write_text(out.getvalue())


def _move_groups(net: Network, rate: float) -> list[tuple[np.ndarray, str]]:
    """The ``fix move linear`` groups: (particle indices, 'VX VY [VZ]' with NULL on free components)."""
    held_particles = np.flatnonzero(net.held.any(axis=1))
    keys = {}
    for i in held_particles:
        key = tuple(f"{float(rate * net.pattern[i, c])!r}" if net.held[i, c] else "NULL" for c in range(net.dim))
        keys.setdefault(key, []).append(i)
    if len(keys) > MAX_MOVE_GROUPS:
        raise FractureError(f"the supports and the ramp move {len(keys)} distinct ways (at most {MAX_MOVE_GROUPS}): "
                            "the imposed displacements take too many distinct values for fix move groups")
    return [(np.array(v), " ".join(k + (("0.0",) if net.dim == 2 else ()))) for k, v in keys.items()]


def _load_groups(net: Network) -> list[tuple[np.ndarray, np.ndarray]]:
    """The ``fix addforce`` groups of a loaded network: (particle indices, their load vector per
    kN of load factor), one per distinct load vector."""
    loaded = np.flatnonzero(net.loaded)
    vectors, which = np.unique(net.load[loaded], axis=0, return_inverse=True)
    if len(vectors) > MAX_MOVE_GROUPS:
        raise FractureError(f"the run's loads take {len(vectors)} distinct vectors (at most {MAX_MOVE_GROUPS}): "
                            "too many fix addforce groups")
    return [(loaded[np.ravel(which) == g], vectors[g]) for g in range(len(vectors))]


def control_stiffness(net: Network, estimate: dict) -> float:
    """The control spring on the load's displacement s (kN/mm): CONTROL_STIFFNESS x the design's
    stiffness in s, at most k_max / |load|^2 (the spring adds k |load|^2 to the stiffest mode, so
    beyond that it would bind the time step)."""
    return float(min(CONTROL_STIFFNESS * estimate["force_per_mm"],
                     float(net.stiffness.max()) / float(np.sum(net.load ** 2))))


def _load_commands(net: Network, rate: float, stiffness: float) -> list[str]:
    """The load factor's control (``Network.load``): each load group's ``fix addforce`` of the load
    factor times its load vector, the factor k (v t - s) from the displacement s of the groups'
    centres of mass, s and the factor as ``v_deto_disp`` and ``v_deto_force``."""
    dim, groups = net.dim, _load_groups(net)
    lines, s_terms = [], []
    for g, (members, vector) in enumerate(groups):
        lines.append(f"group deto_load{g} id {_ids(members)}")
        centre = net.positions[members].mean(axis=0)
        for c, axis in enumerate("xyz"[:dim]):
            if vector[c] != 0:
                s_terms.append(f"({float(len(members) * vector[c])!r})*(xcm(deto_load{g},{axis})-({float(centre[c])!r}))")
    lines += [f"variable deto_disp equal {'+'.join(s_terms)}",
              f"variable deto_force equal {stiffness!r}*({rate!r}*time-v_deto_disp)"]
    for g, (_, vector) in enumerate(groups):
        parts = []
        for c in range(3):
            if c < dim and vector[c] != 0:
                lines.append(f"variable deto_f{g}_{c} equal v_deto_force*({float(vector[c])!r})")
                parts.append(f"v_deto_f{g}_{c}")
            else:
                parts.append("0.0")
        lines.append(f"fix deto_load{g} deto_load{g} addforce {' '.join(parts)}")
    return lines


def _ids(indices: np.ndarray) -> str:
    return " ".join(str(int(i) + 1) for i in indices)


def _ramp_commands(net: Network, critical_strain: float, rate: float, data: Path, unique_k: np.ndarray,
                   dt: float, gamma_viscous: float, chunk: int, every: int, dumps: Path | None,
                   control: float = 0.0) -> list[str]:
    """The LAMMPS input of one ramp: the BPM network read from ``data``, its bond types'
    stiffness ``unique_k`` (kN/mm), the moved and free groups, the load's control spring
    ``control`` (kN/mm, a loaded network), damping, the force and displacement of the ramp
    averaged over ``chunk`` steps, and the dumps every ``every`` steps into ``dumps``."""
    k_max = float(net.stiffness.max())
    dim = net.dim
    skin = 0.3 * net.diameter
    lines = [
        "units lj", f"dimension {dim}", f"boundary s s {'p' if dim == 2 else 's'}", "atom_style bond",
        "atom_modify map array", "newton on off", "comm_modify vel yes",
        "special_bonds lj 0 1 1 coul 1 1 1", f"read_data {data}",
        # the bond's force is k (r - r0): the run's harmonic bond exactly (smooth no, normalize no)
        f"bond_style bpm/spring smooth no normalize no store/local deto_broken {every} time id1 id2 x y z",
    ]
    for t, k in enumerate(unique_k.tolist(), start=1):
        gamma = BOND_DAMPING * math.sqrt(2 * k * net.mass)
        lines.append(f"bond_coeff {t} {k!r} {critical_strain!r} {gamma!r}")
    lines += [
        "pair_style bpm/spring",
        f"pair_coeff * * {k_max!r} {net.diameter!r} {BOND_DAMPING * math.sqrt(2 * k_max * net.mass)!r}",
        f"neighbor {skin!r} bin", "neigh_modify every 1 delay 0 check yes",
        f"timestep {dt!r}",
    ]
    moved = []
    for g, (members, velocity) in enumerate(_move_groups(net, rate)):
        lines.append(f"group deto_move{g} id {_ids(members)}")
        moved.append((g, members))
    if moved:
        lines.append("group deto_moved union " + " ".join(f"deto_move{g}" for g, _ in moved))
        lines.append("group deto_free subtract all deto_moved")
    else:
        lines.append("group deto_free union all")
    lines.append("fix deto_nve deto_free nve")
    for g, (members, velocity) in enumerate(_move_groups(net, rate)):
        lines.append(f"fix deto_move{g} deto_move{g} move linear {velocity}")
    if net.load is not None:
        lines += _load_commands(net, rate, control)
    if gamma_viscous > 0:
        lines.append(f"fix deto_viscous all viscous {gamma_viscous!r}")
    if dim == 2:
        lines.append("fix deto_2d all enforce2d")
    if net.load is None:  # the force conjugate to the ramp: -sum over the driven groups of f . p
        terms = []
        driven_groups = [(g, m) for g, m in moved if (net.pattern[m] != 0).any()]
        for g, members in driven_groups:
            lines.append(f"compute deto_f{g} deto_move{g} reduce sum fx fy fz")
            p = net.pattern[members[0]]
            terms += [f"({-float(p[c])!r})*c_deto_f{g}[{c + 1}]" for c in range(dim) if p[c] != 0]
        lines += [f"variable deto_force equal {'+'.join(terms)}", f"variable deto_disp equal {rate!r}*time"]
    lines += [f"fix deto_force_avg all ave/time 1 {chunk} {chunk} v_deto_force v_deto_disp",
              "compute deto_nbond all nbond/atom",
              "compute deto_nbond_sum all reduce sum c_deto_nbond",
              "thermo_style custom step c_deto_nbond_sum v_deto_force", f"thermo {chunk}"]
    if dumps is not None:
        lines += _dump_commands(dumps, every, dim)
    return lines


def ramp(net: Network, critical_strain: float, rate: float, cap: float, estimate: dict, workdir: Path,
         dumps: Path | None = None, comm=None, progress=None) -> Ramp:
    """One damped displacement ramp of ``net`` at ``rate`` mm/us up to ``cap`` mm (or failure),
    with bonds breaking at ``critical_strain``; ``estimate`` from ``linear_estimate`` sets the
    time step, the output interval and the viscous damping. ``dumps``: the folder for the atom,
    bond and broken-bond dumps (None: none). ``comm``: the communicator (``runtime.comm.world()``)."""
    from deto_lammps.runtime.comm import world
    from deto_lammps.solvers.lammps.runtime import new_lammps

    comm = comm if comm is not None else world()
    k_max = float(net.stiffness.max())
    dt = TIMESTEP_FRACTION * math.sqrt(net.mass / k_max)
    omega = estimate["lowest_omega"]
    gamma_viscous = 2 * VISCOUS_DAMPING * net.mass * omega if np.isfinite(omega) else 0.0
    t_break = estimate["first_break_displacement"] / rate
    chunk = max(1, int(t_break / dt / ROWS_TO_BREAK))
    max_steps = int(math.ceil(cap / rate / dt))
    every = max(chunk, int(max_steps / FRAMES) // chunk * chunk)  # dump frames and broken-bond records
    unique_k, bond_type = np.unique(net.stiffness, return_inverse=True)
    bond_type = bond_type + 1
    workdir.mkdir(parents=True, exist_ok=True)
    data = workdir / "network.data"
    if comm.Get_rank() == 0:
        _data_file(data, net, bond_type)
    comm.Barrier()
    n_bonds = len(net.bonds)
    lmp = new_lammps(log=workdir / "lammps.log", comm=comm)
    try:
        control = control_stiffness(net, estimate) if net.load is not None else 0.0
        lines = _ramp_commands(net, critical_strain, rate, data, unique_k, dt, gamma_viscous, chunk, every, dumps,
                               control)
        lmp.commands_string("\n".join(lines))
        result = Ramp(rate=rate, timestep=dt)
        result.rows.append({"time": 0.0, "displacement": 0.0, "force": 0.0, "bonds_broken": 0,
                            "bonds_intact": n_bonds})
        result.steps = _advance(lmp, result, n_bonds, chunk, max_steps, cap, progress, net.load is not None,
                                every if dumps is not None else None)
        x = np.ctypeslib.as_array(lmp.gather_atoms("x", 1, 3)).reshape(-1, 3)[:, :net.dim].copy()
        result.final_positions = x
        count, data = lmp.gather_bonds()
        bonds = np.ctypeslib.as_array(data)[: 3 * count].reshape(-1, 3)
        result.intact_bonds = bonds[bonds[:, 0] > 0][:, 1:] - 1
        return result
    finally:
        lmp.close()


def _advance(lmp, result: Ramp, n_bonds: int, chunk: int, max_steps: int, cap: float, progress,
             averaged_displacement: bool = False, every: int | None = None) -> int:
    """Run the ramp ``chunk`` steps at a time, a curve row after each, until the force falls
    below STOP_FRACTION of its peak after a break or ``max_steps``, and on to the next multiple
    of ``every`` (the dumps' interval: their last frame and the broken bonds then hold every
    break the curve counts); the steps run. The row's displacement is the ramp's v t, or with
    ``averaged_displacement`` the load's displacement averaged over the row (a loaded network's
    s, which the control spring drives)."""
    dt, rate = result.timestep, result.rate
    lmp.command(f"run {chunk}")
    steps = chunk
    peak = 0.0
    while True:
        intact = int(round(lmp.extract_compute("deto_nbond_sum", 0, 0))) // 2
        force = float(lmp.extract_fix("deto_force_avg", 0, 1, 0))
        displacement = float(lmp.extract_fix("deto_force_avg", 0, 1, 1)) if averaged_displacement else rate * steps * dt
        row = {"time": steps * dt, "displacement": displacement, "force": force,
               "bonds_broken": n_bonds - intact, "bonds_intact": intact}
        result.rows.append(row)
        if progress:
            progress(row)
        peak = max(peak, force)
        if not result.ended and row["bonds_broken"] > 0 and force < STOP_FRACTION * peak:
            result.ended = f"the force fell below {STOP_FRACTION:g} of its peak"
        if not result.ended and steps >= max_steps:
            result.ended = f"the displacement cap {cap:.4g} mm"
        if result.ended and (every is None or steps % every == 0):
            return steps
        lmp.command(f"run {chunk} pre no post no")
        steps += chunk


def _dump_commands(folder: Path, every: int, dim: int) -> list[str]:
    """The atom dump (per-atom damage), the intact bonds (dump local) and the broken bonds."""
    folder.mkdir(parents=True, exist_ok=True)
    v = "vx vy" + (" vz" if dim == 3 else "")
    return [
        "fix deto_nbond0 all store/state 0 c_deto_nbond",
        "variable deto_damage atom 1-c_deto_nbond/(f_deto_nbond0+(f_deto_nbond0==0))",
        f"dump deto_atoms all custom {every} {folder / 'atoms.dump'} id type x y z {v} c_deto_nbond v_deto_damage",
        "dump_modify deto_atoms sort id colname c_deto_nbond bonds colname v_deto_damage damage",
        "compute deto_bond_ends all property/local batom1 batom2 btype",
        "compute deto_bond_length all bond/local dist",
        f"dump deto_bonds all local {every} {folder / 'bonds.dump'} index c_deto_bond_ends[1] c_deto_bond_ends[2] "
        "c_deto_bond_ends[3] c_deto_bond_length",
        "dump_modify deto_bonds colname 2 atom1 colname 3 atom2 colname 4 type colname 5 length",
        f"dump deto_broken all local {every} {folder / 'broken.dump'} index f_deto_broken[1] f_deto_broken[2] "
        "f_deto_broken[3] f_deto_broken[4] f_deto_broken[5] f_deto_broken[6]",
        "dump_modify deto_broken colname 2 step colname 3 atom1 colname 4 atom2 colname 5 x colname 6 y colname 7 z",
    ]


def rate_check(peaks: dict[float, float]) -> dict:
    """``rate_check`` of summary.json: the rates (mm/us), their peak loads (kN), the relative
    difference of the peaks (to the slower's) and whether it is within ``RATE_TOLERANCE``."""
    (r_fast, p_fast), (r_slow, p_slow) = sorted(peaks.items(), reverse=True)
    difference = abs(p_fast - p_slow) / abs(p_slow) if p_slow else math.inf
    return {"rates": [r_fast, r_slow], "peak_loads": [p_fast, p_slow], "relative_difference": difference,
            "tolerance": RATE_TOLERANCE, "holds": bool(difference <= RATE_TOLERANCE)}


def write_curve(rows: list[dict], path: Path) -> None:
    text = io.StringIO()
    w = csv.DictWriter(text, fieldnames=CURVE_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.10g}" if isinstance(v, float) else v) for k, v in r.items() if k in CURVE_COLUMNS})
    atomic_write(path, text.getvalue())


def plot_curve(ramps: list[Ramp], design_load: float | None, png: Path, title: str) -> Path:
    from deto_lammps.io.pictures import plt

    fig, ax = plt.subplots(figsize=(6.5, 4.2), dpi=120)
    twin = ax.twinx()
    for i, r in enumerate(ramps):
        x = np.array([row["displacement"] for row in r.rows])
        ax.plot(x, [row["force"] for row in r.rows], "-", color=f"C{i}", lw=1.2,
                label=f"{r.rate:.3g} mm/us: peak {r.peak['force']:.4g} kN")
        twin.plot(x, [row["bonds_broken"] for row in r.rows], ":", color=f"C{i}", lw=1)
    if design_load:
        ax.axhline(design_load, color="0.5", lw=0.8, ls="--", label=f"design load {design_load:.4g} kN")
    ax.set_xlabel("displacement along the load (mm)")
    ax.set_ylabel("force (kN)")
    twin.set_ylabel("bonds broken (dotted)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return png


def plot_cracked(net: Network, r: Ramp, png: Path, title: str) -> Path:
    """The network at the end of ramp ``r`` (x-y view), each particle coloured by its damage
    (the fraction of its bonds broken), the intact bonds as lines."""
    from matplotlib.collections import LineCollection

    from deto_lammps.io.pictures import _disks, _figure, plt

    x = r.final_positions
    n = len(x)
    degree0 = np.bincount(net.bonds.ravel(), minlength=n)
    degree = np.bincount(r.intact_bonds.ravel(), minlength=n) if len(r.intact_bonds) else np.zeros(n)
    damage = 1.0 - degree / np.maximum(degree0, 1)
    fig, ax = _figure(x[:, 0], x[:, 1])
    _disks(ax, x[:, 0], x[:, 1], damage, 0.9 * net.diameter, "Reds", 0.0, 1.0, "damage (bonds broken / bonds)")
    ax.add_collection(LineCollection(x[r.intact_bonds][:, :, :2], colors="0.3", linewidths=0.3))
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return png


def _run_design(source: Path, load_case: str | None):
    """The case of the run in folder ``source``, its load-case names, the index of ``load_case``
    (None: the first), that load case's model and the run's 0-1 design (``final_01.dump``'s chi)."""
    from deto_lammps.io.dumps import read_dump
    from deto_lammps.setup.case import CaseError
    from deto_lammps.setup.case import load_case as read_case
    from deto_lammps.setup.model import build_model

    case_file = source / "case.toml"
    if not source.is_dir() or not case_file.exists():
        raise FractureError(f"{source} holds no run (case.toml is missing): give a run's output folder")
    dump = source / "final_01.dump"
    if not dump.exists():
        raise FractureError(f"{source} has no final_01.dump: the run has not finished (or wrote no 0-1 design)")
    try:
        case = read_case(case_file, [])
        names = [lc.name for lc in case.load_case_list]
        if load_case is not None and load_case not in names:
            raise FractureError(f"--load-case {load_case!r}: the case's load cases are {', '.join(names)}")
        index = 0 if load_case is None else names.index(load_case)
        model = build_model(case, None, index, check_rigid=False)
    except CaseError as err:
        raise FractureError(str(err)) from None
    chi = read_dump(dump)[1]["chi"]
    if len(chi) != model.lattice.n_particles:
        raise FractureError(f"{dump} has {len(chi)} particles, the case {model.lattice.n_particles}")
    return case, names, index, model, chi


def fracture_of(source: Path, critical_strain: float | None = None, rate: float | None = None,
                out: Path | None = None, load_case: str | None = None, check_rate: bool = True,
                max_displacement: float | None = None, comm=None, progress=None) -> tuple[dict, Path]:
    """``deto fracture RUN``: break the run's 0-1 design (module docstring). Returns summary.json's
    content and the folder written (``out``, default RUN/fracture)."""
    from deto_lammps.runtime.comm import world

    comm = comm if comm is not None else world()
    source = Path(source)
    case, names, index, model, chi = _run_design(source, load_case)
    check_law(model)
    if critical_strain is None:
        critical_strain = critical_strain_of(case)
        if critical_strain is None:
            raise FractureError("--critical-strain is required: the case has no [[constraints]] kind = \"strain\" "
                                "with a limit to take it from (give the bond strain at which a bond breaks, e.g. "
                                "--critical-strain 0.01)")
    if not (np.isfinite(critical_strain) and 0 < critical_strain < 1):
        raise FractureError(f"--critical-strain {critical_strain:g}: a bond strain between 0 and 1 (e.g. 0.01)")
    if rate is not None and not (np.isfinite(rate) and rate > 0):
        raise FractureError(f"--rate {rate:g}: a positive ramp speed in mm/us")
    net, left_out = network_of_design(model, chi)
    estimate = linear_estimate(net, critical_strain)
    if not (np.isfinite(estimate["first_break_displacement"]) and np.isfinite(estimate["lowest_omega"])):
        raise FractureError("the 0-1 design's network carries no force along the ramp (no bond strains): "
                            "nothing can break")
    period = 2 * math.pi / estimate["lowest_omega"]
    if rate is None:
        rate = estimate["first_break_displacement"] / (PERIODS_TO_BREAK * period)
    cap = max_displacement if max_displacement is not None else CAP_FACTOR * estimate["first_break_displacement"]
    if not (np.isfinite(cap) and cap > 0):
        raise FractureError(f"--max-displacement {cap:g}: a positive ramp displacement in mm")
    out = Path(out) if out is not None else source / "fracture"
    rank0 = comm.Get_rank() == 0
    if rank0:
        out.mkdir(parents=True, exist_ok=True)
    comm.Barrier()
    main = ramp(net, critical_strain, rate, cap, estimate, out / "lammps", dumps=out, comm=comm,
                progress=progress)
    ramps = [main]
    check = None
    if check_rate:
        slow = ramp(net, critical_strain, rate / 2, cap, estimate, out / "lammps_half_rate", comm=comm)
        ramps.append(slow)
        check = rate_check({main.rate: main.peak["force"], slow.rate: slow.peak["force"]})
    design_load, design_kind = _design_load(model, estimate)
    s = main.summary()
    summary = {
        "source": str(source), "case": case.name, "load_case": names[index],
        "units": {"displacement": "mm", "force": "kN", "rate": "mm/us", "time": "us"},
        "critical_strain": critical_strain, "bond_law": "bond_style bpm/spring smooth no: F = k (r - r0) (the run's "
        "harmonic bond, U = k/2 (r - r0)^2) up to |r - r0| / r0 = critical_strain",
        "bond_stiffness": sorted(set(np.round(net.stiffness, 12).tolist())),
        "particles": len(net.positions), "bonds": len(net.bonds), **left_out,
        "design_load": design_load, "design_load_is": design_kind,
        "first_break_load": s["first_break_load"], "first_break_displacement": s["first_break_displacement"],
        "peak_load": s["peak_load"], "displacement_at_peak": s["displacement_at_peak"],
        "broken_at_peak": s["broken_at_peak"], "bonds_broken": s["bonds_broken"],
        "peak_over_design_load": s["peak_load"] / design_load if design_load else None,
        "linear_first_break_load": estimate["first_break_load"],
        "linear_first_break_displacement": estimate["first_break_displacement"],
        "lowest_period": period, "rate": rate, "rates": [r.rate for r in ramps], "timestep": main.timestep,
        "steps": main.steps, "max_displacement": cap, "ended": main.ended,
        "damping": {"bond": BOND_DAMPING, "viscous": VISCOUS_DAMPING},
        "rate_check": check,
        "runs": [r.summary() for r in ramps],
    }
    if rank0:
        write_curve(main.rows, out / "curve.csv")
        if check_rate:
            write_curve(ramps[1].rows, out / "curve_half_rate.csv")
        atomic_write(out / "summary.json", json.dumps(summary, indent=2) + "\n")
        title = f"{case.name}, 0-1 design, critical strain {critical_strain:g}"
        plot_curve(ramps, design_load, out / "curve.png", title)
        plot_cracked(net, main, out / "cracked.png", title + f": {s['bonds_broken']} bonds broken")
    return summary, out


def _design_load(model: Model, estimate: dict) -> tuple[float, str]:
    """The run's load magnitude (kN) and what it is: the total load |sum F| under force control;
    under displacement control the linear reaction of the 0-1 design at the run's imposed displacement."""
    if model.displacement_controlled:
        return (estimate["force_per_mm"] * float(np.abs(model.imposed).max()),
                "the 0-1 design's linear reaction at the run's imposed displacement")
    from deto_lammps.solvers.path import total_load

    return total_load(model), "the run's total load |sum F|"
