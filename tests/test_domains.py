"""Design domains of any shape (geometry.domain): particle and bond counts against hand-counted
shapes, inside tests of meshes (a cube, a cube with a cavity), and every refusal."""

from __future__ import annotations

import numpy as np
import pytest

from deto_lammps.errors import CaseError
from deto_lammps.mechanics.domain import inside_polygon, winding_numbers
from deto_lammps.mechanics.lattice import ROW_PITCH, hexagonal_lattice, make_lattice
from deto_lammps.setup.case import case_from_dict
from deto_lammps.setup.problem import build_problem


def geometry(**kw):
    three = kw.get("lattice") == "fcc"
    return case_from_dict({"geometry": kw, "supports": [{"select": "xmin", "fix": "xyz" if three else "xy"}],
                           "loads": [{"select": "xmax", "force": [0.0, -1.0, 0.0] if three else [0.0, -1.0]}]}).geometry


def cube_mesh(lo, hi, inward=False):
    """A closed triangle mesh of the box [lo, hi]^3 (12 triangles, outward unless ``inward``)."""
    import trimesh

    mesh = trimesh.creation.box(extents=np.array(hi) - np.array(lo))
    mesh.apply_translation((np.array(hi) + np.array(lo)) / 2)
    if inward:
        mesh.invert()
    return mesh


def test_box_cut_counts_by_hand():
    # 10 x 6 hex: rows of 10 (even) and 9 (odd) disks, 57 in all; cutting x >= 4, y >= 2.5 removes
    # rows 3, 4, 5 (y = 3.03, 3.90, 4.76) from x = 4 on: 6 disks each (odd rows x = 4..9, the even
    # row x = 4.5..9.5), 18 disks
    lat = make_lattice(geometry(nelx=10, nely=6, domain=[{"box": [4.0, 10.0, 2.5, 6.0], "cut": True}]))
    assert lat.n_particles == 57 - 18
    whole = hexagonal_lattice(10, 6)
    kept = whole.positions[~((whole.positions[:, 0] >= 4) & (whole.positions[:, 1] >= 2.5))]
    np.testing.assert_array_equal(lat.positions, kept)
    # bonds: every nearest-neighbour pair of the kept disks, and only those
    d = np.linalg.norm(kept[:, None] - kept[None], axis=-1)
    assert lat.n_bonds == int(np.sum(np.triu(np.isclose(d, 1.0), 1)))
    assert np.allclose(np.linalg.norm(lat.bond_vectors, axis=1), 1.0)
    # each particle keeps the volume it stands for in the uncut lattice
    assert lat.volume_per_particle == pytest.approx(whole.measure / whole.n_particles)


def test_circle_hole_removes_the_disks_within_its_radius():
    # radius 1.01 about a disk centre of an even row: the disk and its 6 neighbours
    row = 2
    centre = [4.5, (row + 0.5) * ROW_PITCH]
    lat = make_lattice(geometry(nelx=10, nely=6, domain=[{"circle": [*centre, 1.01], "cut": True}]))
    assert lat.n_particles == 57 - 7
    # a bond survives only between two kept disks: the hole's 6 spokes and 6 rim bonds go, and the
    # 3 bonds from each rim disk outwards
    assert hexagonal_lattice(10, 6).n_bonds - lat.n_bonds == 6 + 6 + 6 * 3


def test_union_of_boxes_and_polygon_equals_the_same_l_shape():
    boxes = [{"box": [0.0, 4.0, 0.0, 6.0]}, {"box": [0.0, 10.0, 0.0, 2.6]}]
    polygon = [{"polygon": [[0, 0], [10, 0], [10, 2.6], [4, 2.6], [4, 6], [0, 6]]}]
    a = make_lattice(geometry(nelx=10, nely=6, domain=boxes))
    b = make_lattice(geometry(nelx=10, nely=6, domain=polygon))
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.bonds, b.bonds)
    # by hand: rows 0-2 (y <= 2.165) whole, 10 + 9 + 10 = 29; rows 3-5 x <= 4: odd 4 (1..4), even 4 (0.5..3.5)
    assert a.n_particles == 29 + 4 + 4 + 4


def test_polygon_boundary_counts_as_inside():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    points = np.array([[0.5, 0.5], [1.0, 0.5], [0.0, 0.0], [1.0 + 1e-6, 0.5], [0.5, -1e-3]])
    assert inside_polygon(points, square, 1e-9).tolist() == [True, True, True, False, False]


def test_winding_number_of_a_cube_and_of_a_cube_with_a_cavity():
    import trimesh

    outer = cube_mesh([0, 0, 0], [4, 4, 4])
    inner = cube_mesh([1, 1, 1], [3, 3, 3], inward=True)
    points = np.array([[2.0, 2.0, 2.0], [0.5, 0.5, 0.5], [3.5, 2.0, 2.0], [5.0, 2.0, 2.0], [-0.1, 0.0, 0.0]])
    w_cube = winding_numbers(points, np.asarray(outer.triangles))
    np.testing.assert_allclose(w_cube, [1, 1, 1, 0, 0], atol=1e-12)
    shell = trimesh.util.concatenate([outer, inner])
    w_shell = winding_numbers(points, np.asarray(shell.triangles))
    np.testing.assert_allclose(w_shell, [0, 1, 1, 0, 0], atol=1e-12)  # the cavity's centre is outside


def test_mesh_domain_on_fcc(tmp_path):
    outer = cube_mesh([0, 0, 0], [6, 5, 4])
    path = tmp_path / "block.stl"
    outer.export(path)
    lat = make_lattice(geometry(lattice="fcc", nelx=8, nely=8, nelz=6, domain=[{"mesh": str(path)}]))
    whole = make_lattice(geometry(lattice="fcc", nelx=8, nely=8, nelz=6))
    expected = np.all((whole.positions >= -1e-9) & (whole.positions <= np.array([6, 5, 4]) + 1e-9), axis=1)
    assert lat.n_particles == int(expected.sum()) > 0
    np.testing.assert_allclose(lat.positions, whole.positions[expected])


def test_mesh_path_is_relative_to_the_case_file(tmp_path):
    from deto_lammps.setup.case import load_case

    cube_mesh([0, 0, 0], [6, 5, 4]).export(tmp_path / "block.obj")
    (tmp_path / "case.toml").write_text(
        '[geometry]\nlattice = "fcc"\nnelx = 8\nnely = 8\nnelz = 6\n[[geometry.domain]]\nmesh = "block.obj"\n'
        '[[supports]]\nselect = "xmin"\nfix = "xyz"\n[[loads]]\nselect = "xmax"\nforce = [0.0, -0.1, 0.0]\n')
    case = load_case(tmp_path / "case.toml")
    assert case.geometry.domain[0].mesh == str(tmp_path / "block.obj")
    assert make_lattice(case.geometry).n_particles > 0


def test_open_mesh_is_refused(tmp_path):
    mesh = cube_mesh([0, 0, 0], [6, 5, 4])
    mesh.update_faces(np.arange(len(mesh.faces)) != 0)  # drop one triangle: a hole
    mesh.export(tmp_path / "open.stl")
    with pytest.raises(CaseError, match=r"geometry.domain\[0\].mesh = .*is not closed: 3 edge\(s\)"):
        make_lattice(geometry(lattice="fcc", nelx=8, nely=8, nelz=6, domain=[{"mesh": str(tmp_path / "open.stl")}]))


def test_missing_mesh_file_is_refused(tmp_path):
    with pytest.raises(CaseError, match="no such file"):
        make_lattice(geometry(lattice="fcc", nelx=4, nely=4, nelz=2, domain=[{"mesh": str(tmp_path / "none.stl")}]))


def test_domain_that_leaves_no_particle_is_refused():
    with pytest.raises(CaseError, match="geometry.domain leaves no particle"):
        make_lattice(geometry(nelx=10, nely=6, domain=[{"circle": [50.0, 50.0, 2.0]}]))


@pytest.mark.parametrize("shape,message", [
    ({"sphere": [1, 1, 1, 1]}, "sphere is a 3D shape"),
    ({"box": [0, 1, 0, 1, 0, 1]}, "box has 6 numbers"),
    ({"box": [1, 0, 0, 1]}, "min < max"),
    ({"circle": [0, 0, -1]}, "radius must be > 0"),
    ({"mesh": "part.step"}, "an .stl or .obj file"),
    ({"box": [0, 1, 0, 1], "circle": [0, 0, 1]}, "exactly one of"),
])
def test_bad_shapes_are_refused(shape, message):
    with pytest.raises(CaseError, match=message):
        geometry(nelx=10, nely=6, domain=[shape])


def test_piece_no_support_holds_is_refused_by_name():
    # a vertical slot (x = 5.5, 6, 6.5 removed) cuts the lattice in two; only the left piece is supported
    case = case_from_dict({"geometry": {"nelx": 12, "nely": 4, "domain": [{"box": [5.4, 6.6, -1, 5], "cut": True}]},
                           "supports": [{"select": "xmin", "fix": "xy"}],
                           "loads": [{"at": [2.0, 3.0], "force": [0.0, -1.0]}]})
    with pytest.raises(CaseError, match=r"splits the structure into 2 pieces, and the piece of \d+ particle\(s\) at "
                       r"x in \[7, 11\.5\]"):
        build_problem(case)


def test_cut_domain_runs_and_its_supports_see_only_existing_particles():
    from deto_lammps.optim.run import optimize

    case = case_from_dict({"geometry": {"nelx": 12, "nely": 9, "domain": [{"box": [5.0, 12.0, 3.0, 9.0], "cut": True}]},
                           "supports": [{"select": "ymax", "fix": "xy"}],
                           "loads": [{"select": "xmax", "force": [0.0, -0.5]}],
                           "optimizer": {"max_iterations": 5, "f": 0.5},
                           "solver": {"engine": "newton"}, "output": {"zero_one": False}})
    problem = build_problem(case)
    lat = problem.lattice
    # the top face is the top of the vertical arm (x < 5), the right face the end of the lower arm (y < 3)
    top = np.flatnonzero(problem.model.fixed.all(axis=1))
    assert lat.positions[top, 0].max() < 5 and np.allclose(lat.positions[top, 1], lat.positions[:, 1].max())
    loaded = np.flatnonzero(problem.model.force.any(axis=1))
    assert lat.positions[loaded, 1].max() < 3
    result = optimize(case)
    assert result.error is None and result.iterations == 5
    assert len(result.chi) == lat.n_particles
