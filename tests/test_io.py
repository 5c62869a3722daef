"""Round trips of our LAMMPS files through independent readers (MDAnalysis, ase)."""

import warnings

import ase.io
import MDAnalysis as mda
import numpy as np
import pytest
from conftest import beam_case

from deto_lammps.io import files
from deto_lammps.io.dumps import LOADED, SUPPORTED, atom_types, write_dump
from deto_lammps.io.lammps_data import bond_coeff_commands, write_data
from deto_lammps.setup.problem import resolve_model


def _bonds_from_ase(atoms):
    pairs = []
    for i, text in enumerate(atoms.get_array("bonds")):
        if text == "_":
            continue
        for item in text.split(","):
            j = int(item.split("(")[0])
            pairs.append(tuple(sorted((i, j))))
    return np.array(sorted(pairs))


@pytest.fixture(params=[None, 7], ids=["whole", "in-chunks-of-7"], autouse=True)
def rows_per_write(request, monkeypatch):
    """Every round trip as written, and with the tables formatted 7 rows at a time (a chunk
    boundary every few atoms and bonds)."""
    if request.param is not None:
        monkeypatch.setattr(files, "ROWS_PER_WRITE", request.param)


def test_data_file_round_trip(tmp_path):
    model = resolve_model(beam_case(9, 5))
    path = write_data(tmp_path / "model.data", model)
    lat = model.lattice
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u = mda.Universe(str(path), atom_style="id resid type x y z")
    np.testing.assert_allclose(u.atoms.positions[:, :2], lat.positions, atol=1e-5)  # float32
    np.testing.assert_array_equal(np.sort(np.sort(u.bonds.indices, axis=1), axis=0), np.sort(lat.bonds, axis=0))
    mda_bonds = np.sort(u.bonds.indices, axis=1)
    assert len({tuple(b) for b in mda_bonds}) == lat.n_bonds
    assert {tuple(b) for b in mda_bonds} == {tuple(b) for b in lat.bonds}
    # one bond type per bond
    assert len(set(u.bonds.types())) == lat.n_bonds

    atoms = ase.io.read(path, format="lammps-data", atom_style="bond", units="metal")
    np.testing.assert_allclose(atoms.positions[:, :2], lat.positions, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(_bonds_from_ase(atoms), lat.bonds)
    types = atoms.get_array("type")
    np.testing.assert_array_equal(types, atom_types(model.fixed, model.force))
    assert (types == SUPPORTED).sum() == 2 and (types == LOADED).sum() == 1


def test_dump_round_trip(tmp_path, rng):
    model = resolve_model(beam_case(8, 4))
    x = model.lattice.positions + rng.normal(0, 0.01, model.lattice.positions.shape)
    chi = rng.uniform(0, 1, len(x))
    path = write_dump(tmp_path / "a.dump", 7, x, atom_types(model.fixed, model.force), {"chi": chi})
    atoms = ase.io.read(path, format="lammps-dump-text")
    np.testing.assert_allclose(atoms.positions[:, :2], x, atol=1e-8)
    lines = path.read_text().splitlines()
    assert lines[1] == "7"
    header = lines[lines.index(next(s for s in lines if s.startswith("ITEM: ATOMS")))]
    assert header.split()[2:] == ["id", "type", "x", "y", "z", "chi"]
    table = np.loadtxt(lines[lines.index(header) + 1 :])
    np.testing.assert_allclose(table[:, 5], chi, rtol=1e-9)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        data = write_data(tmp_path / "m.data", model)
        u = mda.Universe(str(data), str(path), format="LAMMPSDUMP", atom_style="id resid type x y z")
    assert u.trajectory.n_frames == 1


def test_bond_coeff_commands_halve_the_stiffness():
    text = bond_coeff_commands(np.array([100.0, 3.0]), 1.0)
    assert text.splitlines() == ["bond_coeff 1 50.0 1.0", "bond_coeff 2 1.5 1.0"]
    k = np.array([1 / 3, 1e-12 * np.pi])
    parsed = [float(line.split()[2]) for line in bond_coeff_commands(k, 1.0).splitlines()]
    assert parsed == list(0.5 * k)  # exact round trip
