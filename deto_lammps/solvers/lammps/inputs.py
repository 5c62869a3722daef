"""LAMMPS inputs built from ``templates/``: supports, springs, loads and their groups, the model's input
(the data file and bond coefficients: io/lammps_data.py; dumps: io/dumps.py).

All writers produce files that OVITO, MDAnalysis and ase read directly. Lengths in mm.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from string import Template

import numpy as np

from deto_lammps.errors import CaseError
from deto_lammps.io.lammps_data import coefficient_tail
from deto_lammps.mechanics.model import Model

# ``templates/`` ships inside the wheel as deto_lammps/templates; in a source checkout it is
# the top-level folder.
_PACKAGE = Path(__file__).parents[2]
TEMPLATES = _PACKAGE / "templates" if (_PACKAGE / "templates").is_dir() else _PACKAGE.parent / "templates"


class _LammpsTemplate(Template):
    delimiter = "@"  # LAMMPS itself uses $ for variables


def render_template(name: str, fields: dict[str, str]) -> str:
    """``templates/NAME`` with its ``@{field}`` placeholders filled (every one must be given)."""
    return _LammpsTemplate((TEMPLATES / name).read_text()).substitute(fields)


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


def max_load_vectors(dim: int) -> int:
    """Distinct load vectors LAMMPS' 32 groups leave room for: the others are 'all' and one group
    per combination of held components (3 in 2D, 7 in 3D), so 28 in 2D and 24 in 3D. Mirror
    planes and springs to ground (``spring_groups``) take theirs from the same room."""
    return 32 - 2**dim


def check_group_limit(model: Model) -> None:
    """Refuse (``CaseError``) a model whose loads, springs and mirror planes need more LAMMPS
    groups than there are."""
    vectors, _ = load_groups(model)
    mirrors = model.lattice.mirrors
    most = max_load_vectors(model.lattice.dim) - (0 if mirrors is None else len(np.unique(mirrors.axes)))
    springs = len(spring_groups(model))
    if springs and len(vectors) + springs > most:
        raise CaseError(
            f"loads and springs: {len(vectors)} different force vectors on particles and {springs} different springs "
            f"(a direction and a stiffness per particle: one LAMMPS group each) need {len(vectors) + springs} groups; "
            f"LAMMPS groups allow at most {most} (solver.engine = 'lammps'): merge loads that act on the same "
            "particles, give the springs along one direction the same stiffness per particle, or use "
            "solver.engine = 'newton'")
    if len(vectors) > most:
        raise CaseError(
            f"loads: {len(vectors)} different force vectors on particles; LAMMPS groups allow at most {most} "
            "(solver.engine = 'lammps'): merge loads that act on the same particles, spread one load over a box, "
            "or use solver.engine = 'newton'")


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


def spring_groups(model: Model) -> list[tuple[int, float, np.ndarray]]:
    """The springs to ground (``Model.springs``) as ``(axis, stiffness per particle kN/mm,
    particle indices)``, one per distinct pair, by axis then stiffness: one LAMMPS group and one
    ``fix spring/self`` each (``spring_commands``)."""
    if model.springs is None:
        return []
    out = []
    for axis in range(model.lattice.dim):
        s = model.springs[:, axis]
        for value in np.unique(s[s > 0]):
            out.append((axis, float(value), np.flatnonzero(s == value)))
    return out


def spring_commands(model: Model) -> str:
    """Springs to ground as ``fix spring/self K x|y|z`` with its energy (``fix_modify energy yes``,
    so that the minimiser sees it), one fix per ``spring_groups`` entry. LAMMPS' spring/self
    pulls each atom of its group with -K u on the chosen component only and holds E = K u^2 / 2
    (``espring *= 0.5`` in fix_spring_self.cpp): K is the model's per-particle s itself (unlike
    bond_style harmonic, no factor 2), so the fix energy is ``Model.spring_energy``. u is measured
    from where the atom was when the fix was defined: the input defines it right after
    ``read_data``, with every atom on the lattice. Springs act on free components only
    (``setup.model.spring_stiffness`` refuses one on a held component), so moving a held
    component (displacement control) leaves every spring's reference where it was."""
    lines = []
    ids = np.arange(1, model.lattice.n_particles + 1)
    for n, (axis, stiffness, particles) in enumerate(spring_groups(model), start=1):
        name = f"spring_{n}"
        lines += _group_commands(name, ids[particles])
        lines.append(f"fix             {name} {name} spring/self {stiffness!r} {'xyz'[axis]}")
        lines.append(f"fix_modify      {name} energy yes")
    return "\n".join(lines)


def spring_energy_terms(model: Model) -> list[str]:
    """The springs' fix energies as LAMMPS formula terms (``f_spring_N``), J each."""
    return [f"f_spring_{n}" for n in range(1, len(spring_groups(model)) + 1)]


def mirror_particles(model: Model, axis: int) -> np.ndarray:
    """Particle indices of the mirror bonds across the plane normal to ``axis``, in bond order."""
    lattice = model.lattice
    mirrors = lattice.mirrors
    if mirrors is None:
        return np.zeros(0, dtype=np.int64)
    return lattice.bonds[mirrors.rows[mirrors.axes == axis], 0]


def mirror_commands(model: Model) -> str:
    """A half model's mirror bonds, which LAMMPS cannot hold as bonds (their second end is the
    particle's own mirror image R x_i): per plane a per-atom stiffness ``d_deto_kmir_X``
    (kN/mm, the engine writes it every design iteration; 0 off the plane's bonds) and a ``fix
    addforce`` of an atom-style variable with its energy. Harmonic law: a bond of length
    r = 2 (a - x) holds E = k/2 (r - r0)^2 and pushes its particle along x with
    F = -dE/dx = 2 k (r - r0), the only law these fixes apply (``Case.check_engine_fits``)."""
    lattice = model.lattice
    if lattice.mirrors is None or not len(lattice.mirrors.rows):
        return ""
    lines = []
    ids = np.arange(1, lattice.n_particles + 1)
    for axis in np.unique(lattice.mirrors.axes):
        c = "xyz"[axis]
        plane = float(lattice.mirrors.planes[lattice.mirrors.axes == axis][0])
        r = f"(2*({plane!r}-{c})-{lattice.diameter!r})"
        force = ["0.0"] * 3
        force[axis] = f"v_deto_mir_{c}_f"
        lines += _group_commands(f"mirror_{c}", ids[mirror_particles(model, axis)])
        # variables read the per-atom value through a compute: LAMMPS before 2023 knows no d_NAME in formulas
        lines += [f"fix             deto_kmir_{c} all property/atom d_deto_kmir_{c}",
                  f"compute         deto_kmir_{c} all property/atom d_deto_kmir_{c}",
                  f"variable        deto_mir_{c}_f atom 2.0*c_deto_kmir_{c}*{r}",
                  f"variable        deto_mir_{c}_e atom 0.5*c_deto_kmir_{c}*{r}^2",
                  f"fix             deto_mir_{c} mirror_{c} addforce {' '.join(force)} energy v_deto_mir_{c}_e",
                  f"fix_modify      deto_mir_{c} energy yes"]
    return "\n".join(lines)


def boundary_conditions(model: Model) -> str:
    """Mirror fixes, springs, supports, load groups and loads at full scale.

    The order LAMMPS applies forces in: every fix that changes forces acts in its
    ``post_force`` / ``min_post_force`` in the order the fixes were defined (a fix defined again
    under the same ID keeps its place), after the bond forces. The engine and ``deto export``
    define, in this order:

    0. ``deto_mir_*`` ``addforce`` (a half model's bonds across a symmetry plane, ``mirror_commands``),
       first, so that the supports' setforce zeroes them on held components too;
    1. ``spring_*`` ``spring/self`` (springs to ground, ``spring_commands``): on free components
       only, like the mirror fixes before the setforce (which would zero them anyway on a held
       component). Defined while every atom sits on the lattice, which becomes their reference;
    2. ``fixed_*`` ``setforce`` (supports): zero the held components' force, so they stay where
       they were placed (the lattice, or the imposed displacement of displacement control);
    3. ``load_*`` ``addforce`` (loads, redefined at each load step): the dead load on *free*
       components only (``load_groups``). Were a held component loaded here, the addforce after
       the setforce would hand it its load back and the support would let go;
    4. ``plane`` ``enforce2d`` (2D): zero the z force;
    5. ``deto_halt`` and ``deto_stop`` ``halt`` (runaway and stop checks): no forces.

    So whatever the order, nothing but a bond acts on a held component, and the load on it goes
    into the support's reaction (``reactions.nodal_forces`` subtracts ``Model.force``, held loads
    included)."""
    parts = (mirror_commands(model), spring_commands(model), support_commands(model), load_group_commands(model),
             load_commands(model))
    return "\n".join(part for part in parts if part)


def weights_commands(name: str) -> str:
    """The per-atom weights of ``bond_style deto ... weights NAME`` (``solvers.lammps.weights``):
    a ``fix property/atom`` whose ghost atoms carry the values too (``ghost yes``: communicated
    whenever LAMMPS builds its ghosts, at the setup of every minimisation and at each
    re-neighbouring), so that a bond whose other end another rank owns sees its weight. 0 until
    the engine writes them."""
    return f"fix             deto_w all property/atom {name} ghost yes"


def render_input(model: Model, data_file: str | Path, min_style: str, dmax: float, min_modify: str = "",
                 prefer_plugin: bool = False, weights: str | None = None) -> str:
    """The model's LAMMPS input from ``templates/model.in``. Where the law's route is the plugin
    (``laws.LammpsRoute.plugin``), the engine has registered ``bond_style deto`` with the
    instance beforehand (``plugin.register_bond_style``). ``weights``: the per-atom property
    (``d_NAME``) of ``bond_style deto ... weights``, which the plugin then multiplies each bond
    type's coefficient by at both ends (the data file's few bond types: ``io.lammps_data.write_data``)."""
    d = model.lattice.diameter
    route = model.law.lammps_route(d, prefer_plugin=prefer_plugin or weights is not None)
    if weights is not None and not route.plugin:
        raise ValueError("per-atom bond weights need bond_style deto (the plugin)")
    return render_template("model.in", dict(
        comm_cutoff=f"{2.5 * d:.16g}",
        data_file=str(data_file),
        atom_properties="" if weights is None else weights_commands(weights),
        bond_style=route.bond_style + ("" if weights is None else f" weights {weights}"),
        bond_coeff_tail=coefficient_tail(route),
        skin=f"{0.3 * d:.16g}",
        boundary_conditions=boundary_conditions(model),
        min_style=min_style,
        dmax=f"{dmax:.16g}",
        min_modify=min_modify,
        **dimension_commands(model.lattice.dim),
    ))
