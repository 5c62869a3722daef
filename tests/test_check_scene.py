"""`deto check` shows the scene: what each support, load and passive region picks (setup.scene),
as lines on stderr and as a picture (io.pictures.plot_scene). Expected picks are computed by
hand from the hex lattice's rows: row j at y = (j + 1/2) sqrt(3)/2 D, even rows nelx disks from
x = D/2, odd rows nelx - 1 disks from x = D."""

import json
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from conftest import beam_dict, cantilever3d_dict

from deto_lammps.cli import main
from deto_lammps.setup.case import case_from_dict
from deto_lammps.setup.conditions import Selector
from deto_lammps.setup.problem import build_problem
from deto_lammps.setup.scene import describe_selections, format_selection, format_selections, round_mm, selection_entry
from deto_lammps.setup.selectors import select_particles

R = np.sqrt(3.0) / 2.0  # row pitch, D = 1
PNG = b"\x89PNG\r\n\x1a\n"
NEWTON = {"engine": "newton"}  # no LAMMPS needed to check a case


def row_y(j: int) -> float:
    return (j + 0.5) * R


def scene(data: dict):
    case = case_from_dict(data)
    problem = build_problem(case)
    return case, problem, {e["key"]: e for e in describe_selections(case, problem)}


def small_beam(**sections) -> dict:
    """6 x 3 disks (17: rows of 6, 5, 6), supports at the bottom corners, 1 kN down at the top middle."""
    return beam_dict(6, 3, solver=NEWTON, **sections)


def test_supports_and_a_load_split_over_two_tied_disks():
    _, problem, entries = scene(small_beam())
    assert list(entries) == ["supports[0]", "supports[1]", "loads[0]"]
    hinge, roller, load = entries["supports[0]"], entries["supports[1]"], entries["loads[0]"]
    x = problem.lattice.positions

    assert (hinge["kind"], hinge["fix"], hinge["count"]) == ("support", "xy", 1)
    np.testing.assert_allclose(x[hinge["indices"]], [[0.5, row_y(0)]])  # (0.5, sqrt(3)/4)
    assert hinge["positions"] == [(0.5, 0.433)]
    assert roller["fix"] == "y" and roller["positions"] == [(5.5, 0.433)]

    # the top row (row 2, even) holds 6 disks: top-middle x = 3 is tied between 2.5 and 3.5
    assert load["count"] == 2
    np.testing.assert_allclose(sorted(x[load["indices"], 0]), [2.5, 3.5])
    np.testing.assert_allclose(x[load["indices"], 1], row_y(2))
    assert load["force"] == [0.0, -1.0] and load["force_each"] == [0.0, -0.5]
    assert load["load_case"] == "load" and load["load_case_index"] == 0
    np.testing.assert_allclose(problem.model.force[load["indices"]], [[0.0, -0.5]] * 2)  # what the model applies

    lines = format_selections(list(entries.values()), problem.lattice.axes)
    assert lines == [
        "# supports[0] (fix xy): 1 particle at (0.5, 0.433) mm",
        "# supports[1] (fix y): 1 particle at (5.5, 0.433) mm",
        "# loads[0] (force [0, -1] kN): 2 particles at (2.5, 2.165), (3.5, 2.165) mm, [0, -0.5] kN each",
    ]


def test_a_box_of_many_particles_is_reported_by_its_bounds():
    # x in [1.2, 4.8], y <= 1.5: bottom row x = 1.5 .. 4.5 (4 disks), row 1 x = 2, 3, 4 (3 disks)
    _, problem, entries = scene(small_beam(passive=[{"box": [1.2, 4.8, 0.0, 1.5], "value": "solid"}]))
    pad = entries["passive[0]"]
    assert (pad["kind"], pad["value"], pad["count"]) == ("passive", "solid", 7)
    assert pad["positions"] is None
    assert pad["bounds"] == ([1.5, 0.433], [4.5, 1.299])
    np.testing.assert_array_equal(np.sort(pad["indices"]), np.flatnonzero(problem.passive_solid))
    assert format_selection(pad, "xy") == "# passive[0] (solid): 7 particles in x [1.5, 4.5], y [0.433, 1.299] mm"


def test_up_to_six_particles_are_listed_and_seven_are_bounded():
    # a box of the whole bottom row: 6 disks, listed
    _, _, entries = scene(small_beam(passive=[{"box": [0.0, 6.0, 0.0, 0.5], "value": "solid"}]))
    row = entries["passive[0]"]
    assert row["count"] == 6
    assert row["positions"] == [(x, 0.433) for x in (0.5, 1.5, 2.5, 3.5, 4.5, 5.5)]


def test_named_points_on_45_by_15_disks():
    """What the README and the guide say: a named point chooses within one row."""
    data = beam_dict(45, 15, solver=NEWTON, loads=[{"select": "right-mid", "force": [0.0, -1.0]}],
                     passive=[{"select": "center", "value": "solid"}])
    _, problem, entries = scene(data)
    lattice = problem.lattice
    assert entries["loads[0]"]["positions"] == [(44.0, 6.495)]  # the end of the middle (short) row
    assert entries["passive[0]"]["positions"] == [(22.0, 6.495), (23.0, 6.495)]
    assert entries["supports[1]"]["positions"] == [(44.5, 0.433)]
    # the point at the middle of the right edge, by contrast, picks the three disks 1 D away
    at = lattice.positions[select_particles(lattice, Selector(at=[45.0, row_y(7)]), "at")]
    np.testing.assert_allclose(sorted(map(tuple, at)), [(44.0, row_y(7)), (44.5, row_y(6)), (44.5, row_y(8))])
    for name, x in (("left-mid", 1.0), ("top-left", 0.5), ("top-middle", 22.5), ("top-right", 44.5)):
        picked = lattice.positions[select_particles(lattice, Selector(select=name), name)]
        y = row_y(7) if name == "left-mid" else row_y(14)
        np.testing.assert_allclose(picked, [[x, y]], err_msg=name)


def test_load_cases_and_support_displacements_are_named():
    data = beam_dict(6, 3, solver=NEWTON)
    del data["loads"]
    data["load_cases"] = [
        {"name": "down", "loads": [{"select": "top-middle", "force": [0.0, -1.0]}]},
        {"name": "side", "loads": [{"at": [6.0, row_y(1)], "force": [0.5, 0.0]}],
         "displacements": [{"support": 1, "displacement": [0.0, -0.1]}]},
    ]
    _, _, entries = scene(data)
    assert list(entries) == ["supports[0]", "supports[1]", "load_cases[0].loads[0]", "load_cases[1].loads[0]"]
    side = entries["load_cases[1].loads[0]"]
    # the right end of row 1 (odd: 5 disks, x = 1 .. 5) and the corners of rows 0 and 2 are 1 D and
    # sqrt(0.25 + 0.75) = 1 D away from (6, y1): three tied
    assert side["count"] == 3 and side["load_case"] == "side" and side["load_case_index"] == 1
    assert sorted(side["positions"]) == [(5.0, 1.299), (5.5, 0.433), (5.5, 2.165)]
    roller = entries["supports[1]"]
    assert roller["displacement"] is None
    assert roller["displacements"] == {"down": [0.0, 0.0], "side": [0.0, -0.1]}
    assert format_selection(roller, "xy") == "# supports[1] (fix y, displacement [0, -0.1] mm in side): 1 particle at (5.5, 0.433) mm"
    assert format_selection(side, "xy") == ("# load_cases[1].loads[0] (force [0.5, 0] kN, load case side): 3 particles "
                                            "at (5.5, 0.433), (5, 1.299), (5.5, 2.165) mm, [0.1667, 0] kN each")


def test_rounding_keeps_four_digits_and_a_hundredth_of_d():
    assert round_mm([38.53812, 0.4330127, 134.5, 1000.5, 0.0, -2.1650635], 1.0) == [38.54, 0.433, 134.5, 1000.5,
                                                                                       0.0, -2.165]
    assert round_mm([12.3456], 0.1) == [12.346]


def test_an_entry_of_another_kind_formats_and_draws(tmp_path):
    """The shape another boundary condition (a symmetry plane) appends to the list."""
    from deto_lammps.io.pictures import plot_scene

    _, problem, entries = scene(small_beam())
    lattice = problem.lattice
    plane = selection_entry("symmetry[0]", "symmetry", "plane x = 3", lattice,
                            np.flatnonzero(np.isclose(lattice.positions[:, 0], 3.0)), axis="x")
    assert plane["count"] == 1 and plane["positions"] == [(3.0, 1.299)] and plane["axis"] == "x"
    assert format_selection(plane, "xy") == "# symmetry[0] (plane x = 3): 1 particle at (3, 1.299) mm"
    png = plot_scene(lattice, [*entries.values(), plane], tmp_path / "s.png", "with a plane")
    assert png.read_bytes()[:8] == PNG


def write_case(tmp_path: Path, data: dict, name: str = "small") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def test_deto_check_reports_the_picks_on_stderr_and_keeps_stdout_json(tmp_path, capsys):
    data = small_beam(passive=[{"box": [1.2, 4.8, 0.0, 1.5], "value": "solid"}])
    path = write_case(tmp_path, data)
    png = tmp_path / "pictures" / "scene.png"
    png.parent.mkdir()
    assert main(["check", str(path), "--picture", str(png)]) == 0
    out, err = capsys.readouterr()
    resolved = json.loads(out)  # stdout is the resolved case and nothing else
    assert resolved == case_from_dict(data).to_dict()
    lines = [line for line in err.splitlines() if not line.startswith("# accuracy: ")]  # test_accuracy_targets
    assert lines[0].startswith("# 17 particles, 34 bonds (hex 2D, 6 x 2.598 mm), passive: 7 solid, 0 void")
    assert lines[1].startswith("# memory: 17 particles, 34 bonds; estimated peak memory 0.15 GB per rank (engine newton")
    assert lines[2:] == [
        "# supports[0] (fix xy): 1 particle at (0.5, 0.433) mm",
        "# supports[1] (fix y): 1 particle at (5.5, 0.433) mm",
        "# loads[0] (force [0, -1] kN): 2 particles at (2.5, 2.165), (3.5, 2.165) mm, [0, -0.5] kN each",
        "# passive[0] (solid): 7 particles in x [1.5, 4.5], y [0.433, 1.299] mm",
        f"# picture: {png}",
    ]
    data = png.read_bytes()
    assert data[:8] == PNG and len(data) > 10_000


def test_deto_check_writes_the_picture_into_the_current_directory(tmp_path, capsys, monkeypatch):
    (tmp_path / "cases").mkdir()
    path = write_case(tmp_path / "cases", small_beam(), "beam6")
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    assert main(["check", str(path)]) == 0
    err = capsys.readouterr().err
    assert err.splitlines()[-1] == "# picture: beam6.scene.png"
    written = work / "beam6.scene.png"
    assert written.read_bytes()[:8] == PNG and written.stat().st_size > 10_000
    assert not (tmp_path / "cases" / "beam6.scene.png").exists()


def test_no_picture_writes_none(tmp_path, capsys, monkeypatch):
    path = write_case(tmp_path, small_beam())
    monkeypatch.chdir(tmp_path)
    assert main(["check", str(path), "--no-picture"]) == 0
    err = capsys.readouterr().err
    assert "# supports[0] (fix xy)" in err and "# picture" not in err
    assert list(tmp_path.glob("*.png")) == []
    with pytest.raises(SystemExit):
        main(["check", str(path), "--no-picture", "--picture", "x.png"])


def test_deto_check_3d(tmp_path, capsys):
    data = cantilever3d_dict(8, 4, 3, solver=NEWTON)
    case = case_from_dict(data)
    lattice = build_problem(case).lattice
    x = lattice.positions
    face = np.flatnonzero(x[:, 0] <= x[:, 0].min() + 0.5 + 1e-9)  # the x-min face: within D/2 of the least x
    png = tmp_path / "c3d.png"
    assert main(["check", str(write_case(tmp_path, data, "c3d")), "--picture", str(png)]) == 0
    out, err = capsys.readouterr()
    json.loads(out)
    lines = [line for line in err.splitlines() if not line.startswith("# accuracy: ")]
    assert lines[0].startswith(f"# {lattice.n_particles} particles, {lattice.n_bonds} bonds (fcc 3D")
    assert lines.pop(1).startswith(f"# memory: {lattice.n_particles} particles, {lattice.n_bonds} bonds; estimated")
    lo, hi = round_mm(x[face].min(axis=0), 1.0), round_mm(x[face].max(axis=0), 1.0)
    assert len(face) > 6
    assert lines[1] == (f"# supports[0] (fix xyz): {len(face)} particles in x [{lo[0]:g}, {hi[0]:g}], "
                        f"y [{lo[1]:g}, {hi[1]:g}], z [{lo[2]:g}, {hi[2]:g}] mm")
    # the bottom edge of the x-max face: one sphere per layer, the load split over the three
    load = lines[2]
    assert load.startswith("# loads[0] (force [0, -1, 0] kN): 3 particles at (") and load.endswith(
        "mm, [0, -0.3333, 0] kN each")
    assert lines[3] == f"# picture: {png}"
    assert png.read_bytes()[:8] == PNG and png.stat().st_size > 10_000
