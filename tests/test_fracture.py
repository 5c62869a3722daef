"""deto fracture: a 0-1 design broken in a LAMMPS BPM run (apps/fracture.py)."""

import json
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import tomli_w

from deto_lammps.apps import fracture as F
from deto_lammps.cli import main
from deto_lammps.io.dumps import read_dump
from deto_lammps.mechanics.lattice import hexagonal_lattice

K0, STRAIN = 100.0, 0.01


def bar(nelx=20, nely=5):
    """A hex bar pulled along x by grips two particles deep at each end, the grips' x
    displacements affine (u = s (x - x_min) / L, so that the bar's field is uniform), y free
    but for one particle: every row's horizontal bond carries k eps r0, the diagonals nothing."""
    lat = hexagonal_lattice(nelx, nely)
    x = lat.positions
    n = len(x)
    left, right = x[:, 0] < x[:, 0].min() + 0.6, x[:, 0] > x[:, 0].max() - 0.6
    held, pattern = np.zeros((n, 2), bool), np.zeros((n, 2))
    held[left | right, 0] = True
    held[np.flatnonzero(left)[0], 1] = True
    grip = left | right
    pattern[grip, 0] = (x[grip, 0] - x[:, 0].min()) / np.ptp(x[:, 0])
    types = np.ones(n, dtype=int)
    types[left], types[right] = 2, 3
    return F.Network(x, lat.bonds, np.full(lat.n_bonds, K0), lat.diameter, 1.0, held, pattern, types)


def test_a_bar_breaks_at_k_eps_r0_times_its_parallel_bonds(tmp_path):
    net = bar()
    estimate = F.linear_estimate(net, STRAIN)
    rate = estimate["first_break_displacement"] / (F.PERIODS_TO_BREAK * 2 * np.pi / estimate["lowest_omega"])
    r = F.ramp(net, STRAIN, rate, 2 * estimate["first_break_displacement"], estimate, tmp_path / "bar")
    expected = 5 * K0 * STRAIN * net.diameter  # five rows: five horizontal bonds across the bar
    first = r.first_break
    assert first is not None
    assert first["force"] == pytest.approx(expected, rel=0.03)
    assert r.peak["force"] == pytest.approx(expected, rel=0.03)
    # the bond count falls at the break, and only there: intact up to it, then a crack across
    broken = np.array([row["bonds_broken"] for row in r.rows])
    assert (broken[: first["row"]] == 0).all() and broken[-1] >= 5
    assert r.rows[-1]["bonds_intact"] == len(net.bonds) - broken[-1]
    assert len(r.intact_bonds) == r.rows[-1]["bonds_intact"]
    assert r.rows[-1]["force"] < F.STOP_FRACTION * r.peak["force"]


def test_the_strain_constraint_gives_the_critical_strain():
    case = SimpleNamespace(constraints=[SimpleNamespace(kind="volume", limit=0.4),
                                        SimpleNamespace(kind="strain", limit=0.02)])
    assert F.critical_strain_of(case) == 0.02
    assert F.critical_strain_of(SimpleNamespace(constraints=None)) is None
    assert F.critical_strain_of(SimpleNamespace(constraints=[SimpleNamespace(kind="volume", limit=0.4)])) is None


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """A finished run of a small simply supported beam (the quick case at 16 x 6)."""
    folder = tmp_path_factory.mktemp("fracture")
    run = folder / "run"
    assert main(["run", "cases/quick.toml", "--out", str(run), "--quiet", "--set", "geometry.nelx=16",
                 "--set", "geometry.nely=6", "--set", "optimizer.max_iterations=8", "--set", "solver.engine=newton",
                 "--set", "output.pictures=false"]) in (0, 1)
    return run


def test_deto_fracture_writes_the_curve_summary_pictures_and_dumps(small_run, capsys):
    out = small_run / "broken"
    assert main(["fracture", str(small_run), "--critical-strain", "0.02", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in ("design_load", "first_break_load", "peak_load", "broken_at_peak", "rates", "rate_check",
                "critical_strain", "linear_first_break_load"):
        assert key in summary, key
    assert summary["design_load"] == pytest.approx(1.0)  # the quick case's 1 kN
    assert summary["first_break_load"] <= summary["peak_load"]
    check = summary["rate_check"]
    assert check["rates"][1] == pytest.approx(check["rates"][0] / 2) and check["holds"] is True
    rows = (out / "curve.csv").read_text().splitlines()
    assert rows[0] == "time,displacement,force,bonds_broken,bonds_intact" and len(rows) > 20
    for name in ("curve.png", "cracked.png", "atoms.dump", "bonds.dump", "broken.dump", "curve_half_rate.csv"):
        assert (out / name).stat().st_size > 0, name
    atoms = (out / "atoms.dump").read_text()
    assert "ITEM: ATOMS id type x y z vx vy bonds damage" in atoms
    broken = (out / "broken.dump").read_text()
    assert "ITEM: ENTRIES index step atom1 atom2 x y z" in broken
    assert sum(int(block.split("\n", 1)[1].split()[0]) for block in broken.split("ITEM: NUMBER OF ENTRIES")[1:]) \
        == summary["bonds_broken"]
    assert "rate check holds" in capsys.readouterr().out


def test_fracture_without_a_critical_strain_says_the_option_is_required(small_run, capsys):
    assert main(["fracture", str(small_run)]) == 2
    assert "--critical-strain is required" in capsys.readouterr().err


def test_fracture_refuses_a_nonlinear_law(small_run, tmp_path, capsys):
    run = tmp_path / "tanh_run"
    run.mkdir()
    case = tomllib.loads((small_run / "case.toml").read_text())
    case.setdefault("material", {}).update(law="tanh", a=20.0)
    (run / "case.toml").write_text(tomli_w.dumps(case))
    (run / "final_01.dump").write_text((small_run / "final_01.dump").read_text())
    assert main(["fracture", str(run), "--critical-strain", "0.01"]) == 2
    err = capsys.readouterr().err
    assert "material.law = 'tanh'" in err and "harmonic law alone" in err


def test_ovito_reads_the_fracture_dumps_with_the_bonds_as_they_break(small_run):
    """What docs/guides/fracture.md tells a user to do in OVITO, through OVITO's own file readers
    (the ``ovito`` module: the readers of its application): atoms.dump with its damage column, and
    bonds.dump by a Load trajectory modifier, atom1 and atom2 mapped to the particle identifiers.
    The first frame holds every bond of the network, each later frame the bonds intact at its
    step: the first frame's less those broken.dump records as broken by then."""
    ovito_io = pytest.importorskip("ovito.io", reason="the ovito module is not installed (pip install ovito)")
    from ovito.modifiers import LoadTrajectoryModifier

    out = small_run / "for_ovito"
    assert main(["fracture", str(small_run), "--critical-strain", "0.02", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    pipeline = ovito_io.import_file(str(out / "atoms.dump"))
    trajectory = LoadTrajectoryModifier()
    trajectory.source.load(str(out / "bonds.dump"),
                           columns=[None, "Particle Identifiers.1", "Particle Identifiers.2", "Bond Type", "Length"])
    pipeline.modifiers.append(trajectory)
    frames = pipeline.source.num_frames
    assert frames > 2
    first, last = pipeline.compute(0), pipeline.compute(frames - 1)
    step = int(last.attributes["Timestep"])
    broken = [line.split() for line in (out / "broken.dump").read_text().splitlines()]
    broken_by_then = sum(1 for row in broken if len(row) == 7 and row[0].isdigit() and int(float(row[1])) <= step)
    assert first.particles.count == last.particles.count == summary["particles"]
    assert first.particles.bonds.count == summary["bonds"]
    assert 0 < broken_by_then and last.particles.bonds.count == first.particles.bonds.count - broken_by_then
    assert float(np.max(last.particles["damage"])) > 0 == float(np.max(first.particles["damage"]))


def test_the_ramp_loads_each_particle_with_its_share_of_the_run_s_load(tmp_path):
    """A load spread over the top edge's middle: the ramp carries it as the run did, each loaded
    particle its share. With the critical strain set to the largest solid-bond strain of the run's
    own 0-1 equilibrium at the design load (final_01.dump: the Newton engine, geometrically
    nonlinear), the first bond breaks at the design load. Gripping the loaded particles together
    instead moves that load by more than the check's 3 % (the last assertion)."""
    case = tomllib.loads(Path("cases/quick.toml").read_text())
    case["geometry"].update(nelx=16, nely=6)
    case["loads"] = [{"box": [5.0, 11.0, 4.0, 6.0], "force": [0.0, -1.0]}]
    case["output"] = {"pictures": False, "dump_every": 0}
    (tmp_path / "spread.toml").write_text(tomli_w.dumps(case))
    run = tmp_path / "run"
    assert main(["run", str(tmp_path / "spread.toml"), "--out", str(run), "--quiet", "--set", "solver.engine=newton",
                 "--set", "optimizer.max_iterations=8"]) in (0, 1)
    _, _, _, model, chi = F._run_design(run, None)
    _, d = read_dump(run / "final_01.dump")
    x, bonds = np.column_stack([d["x"], d["y"]]), model.lattice.bonds
    strain = np.abs(np.linalg.norm(x[bonds[:, 1]] - x[bonds[:, 0]], axis=1) - model.lattice.diameter) \
        / model.lattice.diameter
    largest = float(strain[(d["chi"][bonds] >= 0.5).all(axis=1)].max())
    summary, _ = F.fracture_of(run, critical_strain=largest, check_rate=False)
    assert summary["design_load"] == pytest.approx(1.0)
    assert summary["first_break_load"] == pytest.approx(summary["design_load"], rel=0.03)
    net = F.network_of_design(model, chi)[0]
    assert net.loaded.sum() == 7 and np.allclose(net.load[net.loaded], [0.0, -1 / 7])
    gripped = F.Network(net.positions, net.bonds, net.stiffness, net.diameter, net.mass,
                        net.held | net.loaded[:, None] & np.array([False, True]),
                        np.where(net.loaded[:, None], [0.0, -1.0], 0.0), net.types)
    shares, grip = (F.linear_estimate(n, largest)["first_break_load"] for n in (net, gripped))
    assert abs(grip / shares - 1) > 0.03, (grip, shares)
