"""LAMMPS formats in one place: the data file, the input built from ``templates/``, text dumps.

All writers produce files that OVITO, MDAnalysis and ase read directly. Lengths in mm.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from string import Template

import numpy as np

from .model import Model

# ``templates/`` ships inside the wheel as deto_lammps/templates; in a source checkout it is
# the top-level folder.
_PACKAGED = Path(__file__).parent / "templates"
TEMPLATES = _PACKAGED if _PACKAGED.is_dir() else Path(__file__).parent.parent / "templates"


class _LammpsTemplate(Template):
    delimiter = "@"  # LAMMPS itself uses $ for variables


def atomic_write(path: Path, text: str) -> None:
    """Write ``path`` whole or not at all (a temporary file, then rename). A write that fails
    (disk full, read-only folder) raises OSError naming ``path`` and leaves the old file as it was."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise OSError(err.errno, err.strerror, str(path)) from err




def write_data(path: str | Path, model: Model, title: str = "deto_lammps model",
               bond_stiffness: np.ndarray | None = None, atom_types: np.ndarray | None = None) -> Path:
    """``atom_style bond`` data file, one bond type per bond, no fix sections.

    Atom IDs are particle index + 1; bond ID = bond type = bond index + 1. Atom types:
    1 free, 2 supported, 3 loaded. The box is the lattice's bounding box padded by D.
    With ``bond_stiffness`` (kN/mm per bond) it also holds ``Bond Coeffs`` for the model's law
    (its LAMMPS route), so that the file alone defines a design's mechanics. ``atom_types``:
    instead of the model's (e.g. loaded in any of several load cases).
    """
    path = Path(path)
    lat = model.lattice
    x = lat.positions
    pad = lat.diameter
    n, m = lat.n_particles, lat.n_bonds
    out = io.StringIO()
    out.write(f"{title}\n\n{n} atoms\n{m} bonds\n3 atom types\n{m} bond types\n\n")
    out.write(f"{x[:, 0].min() - pad:.16g} {x[:, 0].max() + pad:.16g} xlo xhi\n")
    out.write(f"{x[:, 1].min() - pad:.16g} {x[:, 1].max() + pad:.16g} ylo yhi\n")
    out.write(f"{-0.5 * pad:.16g} {0.5 * pad:.16g} zlo zhi\n\nMasses\n\n")
    for t in (1, 2, 3):
        out.write(f"{t} {model.mass:.16g}\n")
    if bond_stiffness is not None:
        route = model.law.lammps_route(lat.diameter)
        out.write(f"\nBond Coeffs # {route.bond_style.split()[0]}\n\n")
        out.write(bond_coeff_commands(bond_stiffness, lat.diameter, route=route).replace("bond_coeff ", ""))
    out.write("\nAtoms # bond\n\n")
    ids = np.arange(1, n + 1)
    np.savetxt(
        out,
        np.column_stack([ids, np.ones(n), model.atom_types if atom_types is None else atom_types, x, np.zeros(n)]),
        fmt=["%d", "%d", "%d", "%.16g", "%.16g", "%.16g"],
    )
    out.write("\nBonds\n\n")
    bond_ids = np.arange(1, m + 1)
    np.savetxt(out, np.column_stack([bond_ids, bond_ids, lat.bonds + 1]), fmt="%d")
    atomic_write(path, out.getvalue())
    return path


def _group_commands(name: str, ids: np.ndarray) -> list[str]:
    # group ... id accepts ranges; one line per 500 ids keeps lines short for big supports
    lines = []
    for start in range(0, len(ids), 500):
        chunk = " ".join(str(i) for i in ids[start : start + 500])
        lines.append(f"group           {name} id {chunk}")
    return lines


def support_commands(model: Model) -> str:
    """Supports as ``fix setforce``: the held components feel no force, so they stay at the
    lattice positions."""
    lines: list[str] = []
    ids = np.arange(1, model.lattice.n_particles + 1)
    for comps, fx, fy in (((True, True), "0.0", "0.0"), ((True, False), "0.0", "NULL"), ((False, True), "NULL", "0.0")):
        sel = (model.fixed[:, 0] == comps[0]) & (model.fixed[:, 1] == comps[1])
        if sel.any():
            name = "fixed_" + "".join(c for c, on in zip("xy", comps) if on)
            lines += _group_commands(name, ids[sel])
            lines.append(f"fix             {name} {name} setforce {fx} {fy} 0.0")
    return "\n".join(lines)


def load_groups(model: Model) -> tuple[np.ndarray, np.ndarray]:
    """Distinct load vectors ``(L, 2)`` and, per loaded particle (``np.flatnonzero`` order), which
    one it carries. One group and one fix per distinct vector: LAMMPS allows 32 groups, and a load
    spread over a box gives every particle the same vector."""
    loaded = np.flatnonzero((model.force != 0).any(axis=1))
    vectors, which = np.unique(model.force[loaded], axis=0, return_inverse=True)
    return vectors, which.ravel()


def load_group_commands(model: Model) -> str:
    ids = np.arange(1, model.lattice.n_particles + 1)
    loaded = np.flatnonzero((model.force != 0).any(axis=1))
    vectors, which = load_groups(model)
    lines: list[str] = []
    for n in range(len(vectors)):
        lines += _group_commands(f"load_{n + 1}", ids[loaded[which == n]])
    return "\n".join(lines)


def load_commands(model: Model, scale: float = 1.0, scale_variable: str | None = None) -> str:
    """Loads as ``fix addforce`` per distinct load vector, times ``scale``, with the energy term
    so that CG line searches see it. Issuing them again replaces the fixes (load steps).
    ``scale_variable``: an equal-style LAMMPS variable to scale by instead, evaluated when the
    command is read (``$(v_t*(F))``)."""
    vectors, _ = load_groups(model)
    lines = []
    for n, (fx, fy) in enumerate(vectors):
        name = f"load_{n + 1}"
        if scale_variable:
            gx, gy = (f"$(v_{scale_variable}*({float(f)!r}))" for f in (fx, fy))
        else:
            gx, gy = repr(float(scale * fx)), repr(float(scale * fy))
        lines.append(f"fix             {name} {name} addforce {gx} {gy} 0.0")
        lines.append(f"fix_modify      {name} energy yes")
    return "\n".join(lines)


def boundary_conditions(model: Model) -> str:
    """Supports, load groups and loads at full scale."""
    return "\n".join(part for part in (support_commands(model), load_group_commands(model), load_commands(model)) if part)


def render_input(model: Model, data_file: str | Path, min_style: str, dmax: float, min_modify: str = "",
                 plugin: str | Path | None = None, prefer_plugin: bool = False) -> str:
    """The model's LAMMPS input from ``templates/model.in``; ``plugin``: the bond-style plugin
    to load when the law's route needs it (``laws.LammpsRoute.plugin``)."""
    template = _LammpsTemplate((TEMPLATES / "model.in").read_text())
    d = model.lattice.diameter
    route = model.law.lammps_route(d, prefer_plugin=prefer_plugin)
    return template.substitute(
        comm_cutoff=f"{2.5 * d:.16g}",
        data_file=str(data_file),
        plugin_load=f"plugin load {plugin}" if route.plugin else "",
        bond_style=route.bond_style,
        bond_coeff_tail=_tail(route),
        skin=f"{0.3 * d:.16g}",
        boundary_conditions=boundary_conditions(model),
        min_style=min_style,
        dmax=f"{dmax:.16g}",
        min_modify=min_modify,
    )


def _tail(route) -> str:
    return " ".join(repr(float(v)) for v in route.tail)


def bond_coeff_commands(stiffness: np.ndarray, r0: float, types: np.ndarray | None = None, route=None) -> str:
    """One ``bond_coeff`` per bond type for the law's LAMMPS route (default harmonic, K = k/2:
    LAMMPS' harmonic has no 1/2).

    ``types`` (1-based bond types) selects which bonds ``stiffness`` belongs to; default all."""
    if route is None:
        from .laws import BondLaw

        route = BondLaw().lammps_route(r0)
    if types is None:
        types = np.arange(1, len(stiffness) + 1)
    # repr() is the shortest string that round-trips the double exactly; an f-string per line
    # formats 17,800 lines in ~11 ms, np.savetxt needs ~25 ms.
    tail = f" {_tail(route)}\n"
    return "".join([f"bond_coeff {t} {k!r}{tail}" for t, k in zip(types.tolist(), route.coefficient(stiffness).tolist())])


def write_dump(
    path: str | Path,
    step: int,
    positions: np.ndarray,
    atom_types: np.ndarray,
    columns: dict[str, np.ndarray],
    box: np.ndarray | None = None,
) -> Path:
    """A LAMMPS text dump (``dump custom`` layout) with ``id type x y z`` and extra per-atom
    columns, written atomically. ``step`` is the design iteration, so OVITO animates a
    sequence of dumps over iterations. Positions ``(N, 2)`` in mm."""
    path = Path(path)
    n = len(positions)
    if box is None:
        lo, hi = positions.min(axis=0), positions.max(axis=0)
        pad = 0.5 * max(float((hi - lo).max()), 1.0) * 1e-3 + 1.0
        box = np.array([[lo[0] - pad, hi[0] + pad], [lo[1] - pad, hi[1] + pad], [-0.5, 0.5]])
    out = io.StringIO()
    out.write(f"ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n{n}\nITEM: BOX BOUNDS ss ss pp\n")
    for lo, hi in box:
        out.write(f"{lo:.16g} {hi:.16g}\n")
    names = " ".join(columns)
    out.write(f"ITEM: ATOMS id type x y z {names}\n")
    table = np.column_stack([np.arange(1, n + 1), atom_types, positions, np.zeros(n), *columns.values()])
    np.savetxt(out, table, fmt=["%d", "%d"] + ["%.10g"] * (3 + len(columns)))
    atomic_write(path, out.getvalue())
    return path
