"""The bond-strain picture (io.pictures.plot_bond_strains): the solid bonds as lines coloured by
their |strain|, void particles left out of the lines, a PNG written from a dump."""

import numpy as np
import pytest

from deto_lammps.io.dumps import write_dump
from deto_lammps.io.pictures import bond_strain_figure, plot_bond_strains

# four particles in a row, 1 mm apart at rest; the last one void
REST = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
BONDS = np.array([[0, 1], [1, 2], [2, 3]])
CHI = np.array([1.0, 1.0, 1.0, 1e-3])


def _lines(fig):
    return next(c for c in fig.axes[0].collections if c.__class__.__name__ == "LineCollection")


def test_the_solid_bonds_are_coloured_by_their_strain_and_the_void_bond_is_not_drawn():
    strain = np.array([0.002, -0.004, 0.5])
    fig = bond_strain_figure(REST, BONDS, strain, CHI, limit=0.003)
    lines = _lines(fig)
    np.testing.assert_allclose(lines.get_array(), [0.002, 0.004])
    assert len(lines.get_segments()) == 2
    assert lines.get_clim() == (0.0, 0.004)
    assert list(lines.get_linewidths()) == [1.2, 2.4]  # the bond above the limit drawn thicker
    assert "largest solid-bond strain 0.004" in fig.axes[0].get_title()


def test_a_dump_gives_a_png_of_its_deformed_bonds(tmp_path):
    deformed = REST * np.array([[1.0], [1.0], [1.001], [1.001]])  # stretches the second bond by 0.002
    dump = tmp_path / "final.dump"
    write_dump(dump, 7, np.column_stack([deformed, np.zeros(4)]), np.ones(4, dtype=int), {"chi": CHI})
    png = plot_bond_strains(dump, BONDS, tmp_path / "strain.png", diameter=1.0, limit=0.001)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_3d_dump_is_refused(tmp_path):
    dump = tmp_path / "final.dump"
    write_dump(dump, 0, np.zeros((2, 3)), np.ones(2, dtype=int), {"chi": np.ones(2), "uz": np.zeros(2)})
    with pytest.raises(ValueError, match="2D only"):
        plot_bond_strains(dump, np.array([[0, 1]]), tmp_path / "s.png")
