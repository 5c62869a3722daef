import numpy as np
import pytest

from deto_lammps.mechanics.lattice import hexagonal_lattice, particle_count


@pytest.mark.parametrize("nelx,nely", [(2, 1), (3, 2), (7, 4), (12, 5), (30, 10), (31, 11), (135, 45)])
def test_counts_follow_the_paper(nelx, nely):
    lat = hexagonal_lattice(nelx, nely)
    # footnote 2 of the paper, written out for each parity
    expected = (nelx - 0.5) * nely if nely % 2 == 0 else (nelx - 0.5) * (nely - 1) + nelx
    assert lat.n_particles == particle_count(nelx, nely) == expected
    # bonds counted row by row: (n_row - 1) along each row, 2 (nelx - 1) between adjacent rows
    per_row = [nelx if j % 2 == 0 else nelx - 1 for j in range(nely)]
    assert lat.n_bonds == sum(n - 1 for n in per_row) + 2 * (nelx - 1) * (nely - 1)


def test_base_case_size_matches_design_notes():
    lat = hexagonal_lattice(135, 45)
    assert (lat.n_particles, lat.n_bonds) == (6053, 17800)


def test_geometry():
    lat = hexagonal_lattice(9, 6, diameter=2.5)
    lengths = np.hypot(*lat.bond_vectors.T)
    np.testing.assert_allclose(lengths, 2.5, rtol=1e-12)
    coordination = np.bincount(lat.bonds.ravel(), minlength=lat.n_particles)
    assert coordination.max() == 6 and coordination.min() >= 2
    # mirror symmetry about x = W/2 and the lattice inside the paper's domain
    x = lat.positions
    mirrored = np.column_stack([lat.width - x[:, 0], x[:, 1]])
    assert np.allclose(np.sort(mirrored.view(complex).ravel()), np.sort(x.copy().view(complex).ravel()))
    assert x[:, 0].min() > 0 and x[:, 0].max() < lat.width
    assert x[:, 1].min() > 0 and x[:, 1].max() < lat.height
    # no second neighbour is bonded: the nearest non-bonded pair is sqrt(3) D apart
    assert len(lat.pairs_within(1.7 * 2.5)) == lat.n_bonds


def test_rejects_degenerate_lattice():
    with pytest.raises(ValueError):
        hexagonal_lattice(1, 3)


def _rotated_to_smallest(tri):
    """Each triangle rotated (orientation kept) to start at its smallest index, rows sorted."""
    tri = np.asarray(tri)
    first = np.argmin(tri, axis=1)
    tri = np.stack([tri[np.arange(len(tri)), (first + k) % 3] for k in range(3)], axis=1)
    return tri[np.lexsort(tri.T[::-1])]


@pytest.mark.parametrize("nelx, nely, domain", [(3, 2, []), (12, 9, []), (14, 10, [{"box": [4.0, 14.0, 2.5, 9.0], "cut": True}]),
                                                (15, 12, [{"circle": [7.0, 5.0, 2.2], "cut": True}])])
def test_triangles_are_delaunays_with_sides_of_one_diameter(nelx, nely, domain):
    # independent: qhull's triangulation of the positions, keeping the triangles whose three sides
    # are one diameter long, oriented counter-clockwise
    from scipy.spatial import Delaunay

    from deto_lammps.mechanics.lattice import make_lattice, signed_measures
    from deto_lammps.setup.case import case_from_dict

    geometry = case_from_dict({"geometry": {"nelx": nelx, "nely": nely, "domain": domain},
                               "supports": [{"select": "xmin", "fix": "xy"}],
                               "loads": [{"select": "xmax", "force": [0.0, -1.0]}]}).geometry
    lat = make_lattice(geometry)
    x = lat.positions
    tri = Delaunay(x).simplices
    sides = np.stack([np.linalg.norm(x[tri[:, a]] - x[tri[:, b]], axis=1) for a, b in ((0, 1), (1, 2), (2, 0))], axis=1)
    tri = tri[np.all(sides < 1.01 * lat.diameter, axis=1)]
    flip = signed_measures(x, tri) < 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    assert len(tri) > 0
    np.testing.assert_array_equal(_rotated_to_smallest(lat.triangles), _rotated_to_smallest(tri))
