"""Symmetry planes (geometry.symmetry): the half (quarter) model is the whole model's symmetric
solution. Checked against the whole model run independently: same iterations, chi and c on the
exact engines to round-off, c within the equilibrium tolerance on LAMMPS; the counts of a half
lattice by hand; outputs of the whole; every refusal."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from deto_lammps.errors import CaseError
from deto_lammps.io.dumps import read_dump
from deto_lammps.optim.run import optimize
from deto_lammps.setup.case import case_from_dict
from deto_lammps.setup.problem import build_problem


def beam(engine="newton", planes=(), hinge=False, iterations=40, **solver):
    """A 21 x 9 simply supported beam, 1 kN down at the top middle: hinge and roller (``hinge``,
    the paper's supports) or a roller at each end (symmetric)."""
    return case_from_dict({
        "geometry": {"nelx": 21, "nely": 9, "symmetry": list(planes)},
        "supports": [{"select": "bottom-left", "fix": "xy" if hinge else "y"}, {"select": "bottom-right", "fix": "y"}],
        "loads": [{"select": "top-middle", "force": [0.0, -1.0]}],
        "optimizer": {"max_iterations": iterations},
        "solver": {"engine": engine, **solver},
        "output": {"zero_one": False, "pictures": False, "dump_every": 0},
    })


def squeezed(engine="newton", planes=(), iterations=30):
    """21 x 9, both ends clamped, squeezed between the top and bottom middle: symmetric about
    x = 10.5 and about the middle row."""
    return case_from_dict({
        "geometry": {"nelx": 21, "nely": 9, "symmetry": list(planes)},
        "supports": [{"select": "xmin", "fix": "xy"}, {"select": "xmax", "fix": "xy"}],
        "loads": [{"select": "top-middle", "force": [0.0, -1.0]}, {"select": "bottom-middle", "force": [0.0, 1.0]}],
        "optimizer": {"max_iterations": iterations, "f": 0.5},
        "solver": {"engine": engine},
        "output": {"zero_one": False, "pictures": False, "dump_every": 0},
    })


def test_half_lattice_by_hand():
    problem = build_problem(beam(planes=["x = 10.5"]))
    half, symmetry = problem.lattice, problem.symmetry
    # 5 even rows keep x = 0.5 .. 10.5 (11 disks, the last on the plane), 4 odd rows x = 1 .. 10 (10)
    assert half.n_particles == 5 * 11 + 4 * 10
    on_plane = np.isclose(half.positions[:, 0], 10.5)
    assert on_plane.sum() == 5
    np.testing.assert_array_equal(half.particle_weights, np.where(on_plane, 0.5, 1.0))
    assert symmetry.multiplicity.sum() == symmetry.whole.n_particles == 185
    # one bond crosses the plane in every odd row (x = 10 to its mirror image x = 11), held at half weight
    mirrors = half.mirrors
    assert len(mirrors.rows) == 4 and half.n_regular_bonds == half.n_bonds - 4
    np.testing.assert_allclose(half.positions[half.bonds[mirrors.rows, 0], 0], 10.0)
    np.testing.assert_allclose(half.bond_weights[mirrors.rows], 0.5)
    np.testing.assert_allclose(np.linalg.norm(half.bond_vectors, axis=1), 1.0)  # the mirror bond's length is D
    # the plane particles' x is held; the load on the plane is halved
    model = problem.model
    assert model.fixed[on_plane, 0].all() and not model.fixed[~on_plane, 0].any()
    assert model.force.sum(axis=0) == pytest.approx([0.0, -0.5])
    assert model.load_scale == pytest.approx(1.0)  # tolerances of the whole
    # the whole unfolds from the half
    np.testing.assert_allclose(symmetry.unfold_positions(half.positions), symmetry.whole.positions, atol=1e-12)


def test_quarter_holds_in_plane_bonds_at_half_weight():
    problem = build_problem(squeezed(planes=["x = mid", "y = mid"]))
    half = problem.lattice
    mid_row = np.isclose(half.positions[:, 1], 4.5 * np.sqrt(3) / 2)
    regular = half.bonds[: half.n_regular_bonds]
    in_plane = mid_row[regular].all(axis=1)
    assert in_plane.sum() == 10  # between the 11 disks x = 0.5 .. 10.5 of the middle row
    np.testing.assert_allclose(half.bond_weights[: half.n_regular_bonds][in_plane], 0.5)
    corner = mid_row & np.isclose(half.positions[:, 0], 10.5)
    assert half.particle_weights[corner] == [0.25]
    assert problem.symmetry.multiplicity.sum() == 185


@pytest.mark.parametrize("engine", ["newton", "linear"])
def test_half_model_equals_the_whole_on_the_exact_engines(engine):
    whole = optimize(beam(engine, hinge=True))  # the paper's hinge and roller
    half = optimize(beam(engine, planes=["x = 10.5"]))
    assert half.converged and half.iterations == whole.iterations
    assert half.c == pytest.approx(whole.c, rel=1e-10)
    assert len(half.chi) == len(whole.chi) == 185
    np.testing.assert_allclose(half.chi, whole.chi, atol=1e-8)
    for a, b in zip(whole.history, half.history):
        assert b["c"] == pytest.approx(a["c"], rel=1e-10)
        assert b["volume_fraction"] == pytest.approx(a["volume_fraction"], rel=1e-12)
        assert b["reaction_1_y"] == pytest.approx(a["reaction_1_y"], rel=1e-8)


def test_quarter_model_equals_the_whole_on_newton():
    whole = optimize(squeezed())
    quarter = optimize(squeezed(planes=["x = mid", "y = mid"]))
    assert quarter.iterations == whole.iterations
    assert quarter.c == pytest.approx(whole.c, rel=1e-10)
    np.testing.assert_allclose(quarter.chi, whole.chi, atol=1e-8)


@pytest.mark.versions  # the mirror bonds' fix addforce and per-atom stiffness on every LAMMPS in the matrix
def test_half_model_on_lammps_equals_the_whole_within_tolerance():
    whole = optimize(beam("lammps", hinge=True, iterations=30))
    half = optimize(beam("lammps", planes=["x = 10.5"], iterations=30))
    assert half.error is None and half.iterations == whole.iterations
    assert half.c == pytest.approx(whole.c, rel=1e-3)
    assert np.abs(half.chi - whole.chi).max() < 1e-2


@pytest.mark.versions
def test_half_model_on_lammps_text_coefficients():
    newton = optimize(beam("newton", planes=["x = 10.5"], iterations=10))
    text = optimize(beam("lammps", planes=["x = 10.5"], iterations=10, bond_coefficients="text"))
    assert text.error is None
    assert text.c == pytest.approx(newton.c, rel=1e-3)


def test_fcc_half_about_x_equals_the_whole_on_newton():
    def case(planes):
        return case_from_dict({
            "geometry": {"lattice": "fcc", "nelx": 12, "nely": 6, "nelz": 3, "symmetry": planes},
            "supports": [{"select": "xmin-ymin", "fix": "yz"}, {"select": "xmax-ymin", "fix": "yz"}],
            "loads": [{"select": "xmid-ymax", "force": [0.0, -0.3, 0.0]}],
            "optimizer": {"max_iterations": 10},
            "solver": {"engine": "newton"}, "output": {"zero_one": False, "pictures": False}})

    whole, half = optimize(case([])), optimize(case(["x = mid"]))
    assert half.iterations == whole.iterations
    assert half.c == pytest.approx(whole.c, rel=1e-10)
    np.testing.assert_allclose(half.chi, whole.chi, atol=1e-8)


def test_run_folder_reports_the_whole(tmp_path):
    case = beam(planes=["x = 10.5"], iterations=4)
    case = case.model_copy(update={"output": case.output.model_copy(update={"dump_every": 2})})
    result = optimize(case, out=tmp_path / "half")
    whole_case = beam(hinge=True, iterations=4)
    whole_case = whole_case.model_copy(update={"output": case.output})
    whole = optimize(whole_case, out=tmp_path / "whole")
    for name in ("final.dump", "dumps/iter_000002.dump"):
        _, half_cols = read_dump(tmp_path / "half" / name)[:2]
        _, whole_cols = read_dump(tmp_path / "whole" / name)[:2]
        assert sorted(half_cols) == sorted(whole_cols)
        np.testing.assert_allclose(half_cols["chi"], whole_cols["chi"], atol=1e-10)
        np.testing.assert_allclose(half_cols["uy"], whole_cols["uy"], atol=1e-10)
    summary = json.loads((tmp_path / "half" / "summary.json").read_text())
    assert summary["n_particles"] == 185
    assert summary["c"] == pytest.approx(result.c)
    assert summary["c"] == pytest.approx(whole.c, rel=1e-10)
    # each roller carries half the load, as the whole's hinge and roller do
    reactions = {r["support"]: r for r in summary["reactions"]}
    assert reactions[0]["fy"] == pytest.approx(0.5, rel=1e-8) and reactions[1]["fy"] == pytest.approx(0.5, rel=1e-8)


@pytest.mark.parametrize("change,message", [
    ({"planes": ["x = 10"]}, r"not symmetric about x = 10; the nearest plane it is symmetric about is x = 10\.5"),
    ({"planes": ["x = 10.5"], "hinge": True}, r"the supports are not symmetric: supports\[0\]"),
])
def test_refusals(change, message):
    with pytest.raises(CaseError, match=message):
        build_problem(beam(**change))


def test_unsymmetric_loads_are_refused():
    case = squeezed(planes=["y = mid"]).to_dict()
    case["loads"] = case["loads"][:1]  # the top load alone
    with pytest.raises(CaseError, match=r"geometry.symmetry y = 3\.89711: the loads are not symmetric: atom ID"):
        build_problem(case_from_dict(case))


def test_unsymmetric_passive_region_is_refused():
    case = beam(planes=["x = 10.5"])
    case = case_from_dict({**case.to_dict(), "passive": [{"circle": [4.0, 4.0, 1.5], "value": "void"}]})
    with pytest.raises(CaseError, match="the passive void regions are not symmetric"):
        build_problem(case)


def test_fcc_has_no_plane_normal_to_y_or_z():
    for axis in "yz":
        case = case_from_dict({
            "geometry": {"lattice": "fcc", "nelx": 6, "nely": 4, "nelz": 3, "symmetry": [f"{axis} = mid"]},
            "supports": [{"select": "xmin", "fix": "xyz"}], "loads": [{"select": "xmax", "force": [0.0, -0.1, 0.0]}]})
        with pytest.raises(CaseError, match=f"no mirror plane normal to {axis}"):
            build_problem(case)


@pytest.mark.parametrize("planes,message", [
    (["z = 1"], "needs a 3D"),
    (["x = 1", "x = 2"], "at most one plane per axis"),
    (["x == 1"], "symmetry"),
])
def test_bad_planes_are_refused(planes, message):
    with pytest.raises(CaseError, match=message):
        beam(planes=planes)


def test_nonlinear_law_with_symmetry_needs_newton_on_lammps():
    case = case_from_dict({**beam("lammps", planes=["x = 10.5"]).to_dict(), "material": {"law": "morse", "a": 5.0}})
    with pytest.raises(CaseError, match="takes the harmonic law"):
        optimize(case)


@pytest.mark.parametrize("engine", ["newton", "lammps"])
def test_half_run_resumes_bit_for_bit(engine, tmp_path):
    def case(iterations, stress=False):
        c = beam(engine, planes=["x = 10.5"], iterations=iterations).to_dict()
        c["output"].update({"checkpoint_every": 4, "stress": stress})
        return case_from_dict(c)

    full = optimize(case(12), out=tmp_path / "full")
    part = optimize(case(8), out=tmp_path / "part")
    assert part.iterations == 8
    resumed = optimize(case(12), out=tmp_path / "part", resume=True)
    np.testing.assert_array_equal(resumed.chi, full.chi)
    assert resumed.c == full.c


def test_stress_dump_of_a_half_run_is_the_whole_structures(tmp_path):
    def case(planes, hinge):
        c = beam(planes=planes, hinge=hinge, iterations=3).to_dict()
        c["output"].update({"stress": True})
        return case_from_dict(c)

    optimize(case(["x = 10.5"], False), out=tmp_path / "half")
    optimize(case([], True), out=tmp_path / "whole")
    _, half = read_dump(tmp_path / "half" / "final.dump")[:2]
    _, whole = read_dump(tmp_path / "whole" / "final.dump")[:2]
    for name in ("s_xx", "s_yy", "s_xy", "s_vm"):
        np.testing.assert_allclose(half[name], whole[name], atol=1e-9 * np.abs(whole[name]).max())


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("mpi4py") is None, reason="several MPI ranks need mpi4py (the mpi extra)")
def test_half_model_on_two_mpi_ranks_matches_serial(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    mpiexec = Path(sys.executable).parent / "mpiexec"
    if not mpiexec.exists():
        pytest.skip("the lammps[mpi] wheel's mpiexec is not in this environment")
    root = Path(__file__).resolve().parents[1]
    deto = [sys.executable, "-m", "deto_lammps.cli", "run", str(root / "cases" / "quick.toml"), "--quiet",
            "--set", "geometry.symmetry=['x = mid']", "--set", "supports.0.fix=y", "--set", "optimizer.max_iterations=30"]
    serial = subprocess.run(deto + ["--out", str(tmp_path / "serial")], capture_output=True, text=True)
    mpi = subprocess.run([str(mpiexec), "-n", "2"] + deto + ["--out", str(tmp_path / "mpi")], capture_output=True,
                         text=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=600)
    assert serial.returncode == mpi.returncode == 1, mpi.stderr  # 30 iterations: not converged
    assert "2 by 1 by 1 MPI processor grid" in (tmp_path / "mpi" / "lammps.log").read_text()
    a, b = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("mpi", "serial"))
    assert a["c"] == pytest.approx(b["c"], rel=1e-7) and a["n_particles"] == b["n_particles"] == 295
