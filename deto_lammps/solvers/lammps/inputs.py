"""LAMMPS inputs: the data file and the input built from ``templates/`` (dumps: io/dumps.py).

All writers produce files that OVITO, MDAnalysis and ase read directly. Lengths in mm.
"""

from __future__ import annotations

import io
import itertools
from pathlib import Path
from string import Template

import numpy as np

from deto_lammps.io.dumps import atom_types as types_of
from deto_lammps.io.dumps import xyz
from deto_lammps.io.files import atomic_write
from deto_lammps.setup.model import Model

# ``templates/`` ships inside the wheel as deto_lammps/templates; in a source checkout it is
# the top-level folder.
_PACKAGE = Path(__file__).parents[2]
TEMPLATES = _PACKAGE / "templates" if (_PACKAGE / "templates").is_dir() else _PACKAGE.parent / "templates"


class _LammpsTemplate(Template):
    delimiter = "@"  # LAMMPS itself uses $ for variables


def render_template(name: str, fields: dict[str, str]) -> str:
    """``templates/NAME`` with its ``@{field}`` placeholders filled (every one must be given)."""
    return _LammpsTemplate((TEMPLATES / name).read_text()).substitute(fields)


def write_data(path: str | Path, model: Model, title: str = "deto_lammps model",
               bond_stiffness: np.ndarray | None = None, atom_types: np.ndarray | None = None) -> Path:
    """``atom_style bond`` data file, one bond type per bond, no fix sections.

    Atom IDs are particle index + 1; bond ID = bond type = bond index + 1. Atom types:
    1 free, 2 supported, 3 loaded. The box is the lattice's bounding box padded by D (in 2D
    z spans +-D/2 around the plane z = 0).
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
    if lat.dim == 3:
        out.write(f"{x[:, 2].min() - pad:.16g} {x[:, 2].max() + pad:.16g} zlo zhi\n\nMasses\n\n")
    else:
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
        np.column_stack([ids, np.ones(n), types_of(model.fixed, model.force) if atom_types is None else atom_types, xyz(x)]),
        fmt=["%d", "%d", "%d", "%.16g", "%.16g", "%.16g"],
    )
    out.write("\nBonds\n\n")
    bond_ids = np.arange(1, m + 1)
    np.savetxt(out, np.column_stack([bond_ids, bond_ids, lat.bonds + 1]), fmt="%d")
    atomic_write(path, out.getvalue())
    return path


def dimension_commands(dim: int) -> dict[str, str]:
    """The template fields that differ between a 2D and a 3D model."""
    if dim == 2:
        return {"dimension": "2", "boundary": "s s p", "plane_fix": "fix             plane all enforce2d"}
    return {"dimension": "3", "boundary": "s s s", "plane_fix": ""}


def _group_commands(name: str, ids: np.ndarray) -> list[str]:
    # group ... id accepts ranges; one line per 500 ids keeps lines short for big supports
    lines = []
    for start in range(0, len(ids), 500):
        chunk = " ".join(str(i) for i in ids[start : start + 500])
        lines.append(f"group           {name} id {chunk}")
    return lines


def support_commands(model: Model) -> str:
    """Supports as ``fix setforce``: the held components feel no force, so they stay where they
    are placed (the lattice, or the imposed displacement). One group per combination of held
    components (xy, x, y in 2D; xyz, xy, xz, yz, x, y, z in 3D)."""
    lines: list[str] = []
    ids = np.arange(1, model.lattice.n_particles + 1)
    axes = model.lattice.axes
    for size in range(len(axes), 0, -1):
        for held in itertools.combinations(range(len(axes)), size):
            comps = np.zeros(len(axes), dtype=bool)
            comps[list(held)] = True
            sel = np.all(model.fixed == comps, axis=1)
            if sel.any():
                name = "fixed_" + "".join(axes[a] for a in held)
                values = ["0.0" if on else "NULL" for on in comps] + ["0.0"] * (3 - len(axes))
                lines += _group_commands(name, ids[sel])
                lines.append(f"fix             {name} {name} setforce {' '.join(values)}")
    return "\n".join(lines)


def load_groups(model: Model) -> tuple[np.ndarray, np.ndarray]:
    """Distinct load vectors ``(L, dim)`` and, per loaded particle (``np.flatnonzero`` order), which
    one it carries. One group and one fix per distinct vector: LAMMPS allows 32 groups, and a load
    spread over a box gives every particle the same vector. Only the load on free components
    (``Model.applied_force``): a held component keeps its place whatever acts on it, and its load
    goes into the reaction, so no ``fix addforce`` may reach it (see ``boundary_conditions``)."""
    force = model.applied_force
    loaded = np.flatnonzero((force != 0).any(axis=1))
    vectors, which = np.unique(force[loaded], axis=0, return_inverse=True)
    return vectors, which.ravel()


def load_group_commands(model: Model) -> str:
    ids = np.arange(1, model.lattice.n_particles + 1)
    loaded = np.flatnonzero((model.applied_force != 0).any(axis=1))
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
    for n, vector in enumerate(vectors):
        name = f"load_{n + 1}"
        if scale_variable:
            g = [f"$(v_{scale_variable}*({float(f)!r}))" for f in vector]
        else:
            g = [repr(float(scale * f)) for f in vector]
        g += ["0.0"] * (3 - len(g))
        lines.append(f"fix             {name} {name} addforce {' '.join(g)}")
        lines.append(f"fix_modify      {name} energy yes")
    return "\n".join(lines)


def boundary_conditions(model: Model) -> str:
    """Supports, load groups and loads at full scale.

    The order LAMMPS applies forces in: every fix that changes forces acts in its
    ``post_force`` / ``min_post_force`` in the order the fixes were defined (a fix defined again
    under the same ID keeps its place), after the bond forces. The engine and ``deto export``
    define, in this order:

    1. ``fixed_*`` ``setforce`` (supports): zero the held components' force, so they stay where
       they were placed (the lattice, or the imposed displacement of displacement control);
    2. ``load_*`` ``addforce`` (loads, redefined at each load step): the dead load on *free*
       components only (``load_groups``). Were a held component loaded here, the addforce after
       the setforce would hand it its load back and the support would let go (issue 26);
    3. ``plane`` ``enforce2d`` (2D): zero the z force;
    4. ``deto_halt`` and ``deto_stop`` ``halt`` (runaway and stop checks): no forces.

    So whatever the order, nothing but a bond acts on a held component, and the load on it goes
    into the support's reaction (``reactions.nodal_forces`` subtracts ``Model.force``, held loads
    included)."""
    return "\n".join(part for part in (support_commands(model), load_group_commands(model), load_commands(model)) if part)


def render_input(model: Model, data_file: str | Path, min_style: str, dmax: float, min_modify: str = "",
                 plugin: str | Path | None = None, prefer_plugin: bool = False) -> str:
    """The model's LAMMPS input from ``templates/model.in``; ``plugin``: the bond-style plugin
    to load when the law's route needs it (``laws.LammpsRoute.plugin``)."""
    d = model.lattice.diameter
    route = model.law.lammps_route(d, prefer_plugin=prefer_plugin)
    return render_template("model.in", dict(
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
        **dimension_commands(model.lattice.dim),
    ))


def _tail(route) -> str:
    return " ".join(repr(float(v)) for v in route.tail)


def bond_coeff_commands(stiffness: np.ndarray, r0: float, types: np.ndarray | None = None, route=None) -> str:
    """One ``bond_coeff`` per bond type for the law's LAMMPS route (default harmonic, K = k/2:
    LAMMPS' harmonic has no 1/2).

    ``types`` (1-based bond types) selects which bonds ``stiffness`` belongs to; default all."""
    if route is None:
        from deto_lammps.mechanics.laws import BondLaw

        route = BondLaw().lammps_route(r0)
    if types is None:
        types = np.arange(1, len(stiffness) + 1)
    # repr() is the shortest string that round-trips the double exactly; an f-string per line
    # formats 17,800 lines in ~11 ms, np.savetxt needs ~25 ms.
    tail = f" {_tail(route)}\n"
    return "".join([f"bond_coeff {t} {k!r}{tail}" for t, k in zip(types.tolist(), route.coefficient(stiffness).tolist())])
