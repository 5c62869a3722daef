"""The LAMMPS data file of a model (``atom_style bond``, one bond type per bond, or the types
given: one for all bonds on the per-atom weights route) and the text of bond coefficients.
Lengths in mm, stiffness in kN/mm; read by LAMMPS, OVITO, MDAnalysis and ase.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from deto_lammps.io.dumps import atom_types as types_of
from deto_lammps.io.files import replacing, write_rows
from deto_lammps.mechanics.model import Model


def write_data(path: str | Path, model: Model, title: str = "deto_lammps model",
               bond_stiffness: np.ndarray | None = None, atom_types: np.ndarray | None = None,
               bond_coeffs: tuple[str, str] | None = None, bond_types: np.ndarray | None = None) -> Path:
    """``atom_style bond`` data file, one bond type per bond (or ``bond_types``), no fix sections.

    Atom IDs are particle index + 1; bond ID = bond type = bond index + 1 (``bond_types``: each
    regular bond's 1-based type instead, e.g. one type for all bonds, whose stiffness then comes
    from per-atom weights: ``solvers.lammps.weights``; no ``Bond Coeffs`` with it). Atom types:
    1 free, 2 supported, 3 loaded. The box is the lattice's bounding box padded by D (in 2D
    z spans +-D/2 around the plane z = 0).
    With ``bond_stiffness`` (kN/mm per bond) it also holds ``Bond Coeffs`` for the model's law
    (its LAMMPS route), so that the file alone defines a design's mechanics. ``atom_types``:
    instead of the model's (e.g. loaded in any of several load cases). ``bond_coeffs``: the
    ``Bond Coeffs`` of another bond style, as (style name, one ``TYPE ARGS`` line per bond).
    """
    path = Path(path)
    lat = model.lattice
    x = lat.positions
    pad = lat.diameter
    n, m = lat.n_particles, lat.n_regular_bonds  # a half model's mirror bonds are fixes (solvers/lammps/inputs.py)
    bond_ids = np.arange(1, m + 1)
    if bond_types is not None and (bond_stiffness is not None or bond_coeffs is not None):
        raise ValueError("write_data: bond_types (a few bond types) and per-bond Bond Coeffs exclude each other")
    types_of_bonds = bond_ids if bond_types is None else np.asarray(bond_types, dtype=np.int64)[:m]
    n_bond_types = m if bond_types is None else int(types_of_bonds.max(initial=1))
    out = io.StringIO()
    out.write(f"{title}\n\n{n} atoms\n{m} bonds\n3 atom types\n{n_bond_types} bond types\n\n")
    out.write(f"{x[:, 0].min() - pad:.16g} {x[:, 0].max() + pad:.16g} xlo xhi\n")
    out.write(f"{x[:, 1].min() - pad:.16g} {x[:, 1].max() + pad:.16g} ylo yhi\n")
    if lat.dim == 3:
        out.write(f"{x[:, 2].min() - pad:.16g} {x[:, 2].max() + pad:.16g} zlo zhi\n\nMasses\n\n")
    else:
        out.write(f"{-0.5 * pad:.16g} {0.5 * pad:.16g} zlo zhi\n\nMasses\n\n")
    for t in (1, 2, 3):
        out.write(f"{t} {model.mass:.16g}\n")
    if bond_coeffs is not None:
        out.write(f"\nBond Coeffs # {bond_coeffs[0]}\n\n{bond_coeffs[1]}")
    elif bond_stiffness is not None:
        route = model.law.lammps_route(lat.diameter)
        out.write(f"\nBond Coeffs # {route.bond_style.split()[0]}\n\n")
        out.write(bond_coeff_commands(bond_stiffness[:m], lat.diameter, route=route).replace("bond_coeff ", ""))
    out.write("\nAtoms # bond\n\n")
    types = types_of(model.fixed, model.force) if atom_types is None else atom_types
    coordinates = [x[:, a] for a in range(lat.dim)] + [np.zeros(n)] * (3 - lat.dim)
    ends = lat.bonds[:m]
    with replacing(path) as tmp, open(tmp, "w") as file:
        file.write(out.getvalue())
        write_rows(file, [np.arange(1, n + 1), np.ones(n), types, *coordinates], ["%d", "%d", "%d"] + ["%.16g"] * 3)
        file.write("\nBonds\n\n")
        write_rows(file, [bond_ids, types_of_bonds, ends[:, 0] + 1, ends[:, 1] + 1], ["%d"] * 4)
    return path


def coefficient_tail(route) -> str:
    """The coefficients after the stiffness on every ``bond_coeff`` line of a law's LAMMPS route."""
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
    tail = f" {coefficient_tail(route)}\n"
    return "".join([f"bond_coeff {t} {k!r}{tail}" for t, k in zip(types.tolist(), route.coefficient(stiffness).tolist())])


def bond_tables(law, stiffness: np.ndarray, r0: float, r_range: tuple[float, float],
                points: int) -> tuple[str, np.ndarray]:
    """``bond_style table`` file text for E = k g(r - r0): one section ``K<n>`` per distinct
    stiffness (kN/mm) with ``points`` rows ``i r E f`` (mm, J, kN; f = -dE/dr) evenly over
    ``r_range`` and the exact end derivatives of f (``FP``), and each bond's section number."""
    values, which = np.unique(stiffness, return_inverse=True)
    r = np.linspace(r_range[0], r_range[1], points)
    delta = r - r0
    g, dg, d2g = law.g(delta), law.dg(delta), law.d2g(delta)
    index = np.arange(1, points + 1)
    out = io.StringIO()
    out.write(f"# deto_lammps: law {law.label}, E = k g(r - r0), r0 = {r0!r} mm; one section per distinct k\n")
    for n, k in enumerate(values.tolist(), start=1):
        out.write(f"\nK{n}\nN {points} FP {float(-k * d2g[0])!r} {float(-k * d2g[-1])!r}\n\n")
        np.savetxt(out, np.column_stack([index, r, k * g, -k * dg]), fmt=["%d", "%.17g", "%.17g", "%.17g"])
    return out.getvalue(), which.ravel() + 1
