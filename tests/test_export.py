"""deto export: the standalone LAMMPS folder reproduces the run's c with plain LAMMPS: the
wheel's own lmp, or the one DETO_TEST_LMP names (.ci/run points it at Debian's 29 Sep 2021
build, with DETO_TEST_MPIEXEC its mpirun)."""

import datetime
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import ase.io
import MDAnalysis as mda
import numpy as np
import pytest
from conftest import beam_toml

from deto_lammps.cli import main
from deto_lammps.io.dumps import read_dump

BIN = Path(sys.executable).parent
LMP = Path(os.environ.get("DETO_TEST_LMP") or BIN / "lmp")
MPIEXEC = shlex.split(os.environ.get("DETO_TEST_MPIEXEC") or str(BIN / "mpiexec"))
needs_lmp = pytest.mark.skipif(not LMP.exists(), reason=f"no lmp executable at {LMP} (the lammps wheel's, or $DETO_TEST_LMP)")
needs_mpiexec = pytest.mark.skipif(shutil.which(MPIEXEC[0]) is None,
                                   reason=f"no {MPIEXEC[0]} (the lammps[mpi] wheel's mpiexec, or $DETO_TEST_MPIEXEC)")


def lmp_build(lmp=LMP) -> tuple[int, frozenset[str]]:
    """Version (YYYYMMDD) and installed packages of an lmp executable, from its -h text."""
    if not Path(lmp).exists():
        return 0, frozenset()
    text = subprocess.run([str(lmp), "-h"], capture_output=True, text=True, timeout=60).stdout
    date = re.search(r"- (\d{1,2} \w{3} \d{4})", text).group(1)
    version = int(datetime.datetime.strptime(date, "%d %b %Y").strftime("%Y%m%d"))
    block = text.split("Installed packages:")[1].strip().split("\n\n")[0]
    return version, frozenset(block.split())


LMP_VERSION, LMP_PACKAGES = lmp_build()
plugin_laws = pytest.mark.skipif("PLUGIN" not in LMP_PACKAGES, reason=f"{LMP} has no PLUGIN package")


def plugin_law(law: str, *marks):
    """A law parameter that needs bond_style deto skips where the lmp cannot load plugins."""
    if law in ("harmonic", "morse"):
        return pytest.param(law, marks=list(marks)) if marks else law
    return pytest.param(law, marks=[plugin_laws, *marks])


def equilibrium_dump(folder):
    """in.design's equilibrium.dump with final.dump's column names: LAMMPS before 23 Jun 2022
    has no dump_modify colname, so the export leaves LAMMPS' own names there."""
    _, columns = read_dump(Path(folder) / "equilibrium.dump")
    if LMP_VERSION >= 20220623:
        return columns
    names = {"v_chi": "chi", "c_u[1]": "ux", "c_u[2]": "uy", "c_u[3]": "uz"}
    assert "chi" not in columns and "v_chi" in columns
    return {names.get(k, k): v for k, v in columns.items()}


def run_case(tmp_path, name, **sections):
    case = tmp_path / f"{name}.toml"
    case.write_text(beam_toml(14, 6, force=-0.4, name=name, **sections))
    out = tmp_path / name
    main(["run", str(case), "--out", str(out), "--quiet"])
    return out


def lmp_c(folder, ranks=1):
    cmd = [str(LMP), "-in", "in.design", "-log", "none"]
    if ranks > 1:
        cmd = MPIEXEC + ["-n", str(ranks)] + cmd
    done = subprocess.run(cmd, cwd=folder, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    c = [float(v) for v in re.findall(r"^deto: c = (\S+) J$", done.stdout, re.M)]
    u = [float(v) for v in re.findall(r"^deto: U = (\S+) J$", done.stdout, re.M)]
    assert len(c) == len(u) == 1, done.stdout[-2000:]  # printed once, by rank 0
    return c[0], u[0]


def on_two_ranks_too(folder, expected):
    """The exported input gives the run's c on 2 ranks as well, where an mpiexec is at hand."""
    if shutil.which(MPIEXEC[0]) is not None:
        c, _ = lmp_c(folder, ranks=2)
        assert c == pytest.approx(expected, rel=1e-6)


COMMON = {"optimizer": {"max_iterations": 12}, "solver": {"ftol": 1e-7}, "output": {"pictures": False}}


@pytest.mark.versions
@needs_lmp
@pytest.mark.parametrize("law", ["harmonic", "morse", plugin_law("tanh")])
def test_exported_input_reproduces_c_serial(tmp_path, law):
    """harmonic and morse on LAMMPS' own styles, tanh on the plugin shipped in the folder."""
    run = run_case(tmp_path, f"e_{law}", material={"law": law, "a": 10.0}, **COMMON)
    summary = json.loads((run / "summary.json").read_text())
    assert main(["export", str(run)]) == 0
    folder = run / "lammps"
    text = (folder / "in.design").read_text()
    assert ("plugin load" in text) == (law == "tanh") and (folder / "bond_detoplugin.so").exists() == (law == "tanh")
    c, u = lmp_c(folder)
    assert c == pytest.approx(summary["c"], rel=1e-6)  # ftol 1e-7 of the load: cold vs warm start
    assert u == pytest.approx(summary["strain_energy"], rel=1e-6)
    # the equilibrium dump has final.dump's columns, positions and chi
    ours = equilibrium_dump(folder)
    _, final = read_dump(run / "final.dump")
    assert list(ours) == list(final)
    np.testing.assert_allclose(ours["chi"], final["chi"], rtol=1e-9)
    solid = final["chi"] > 0.5
    for col in ("x", "y", "ux", "uy"):
        np.testing.assert_allclose(ours[col][solid], final[col][solid], atol=1e-6)


@pytest.mark.versions
@needs_lmp
@needs_mpiexec
@pytest.mark.parametrize("law", ["harmonic", plugin_law("tanh", pytest.mark.slow)])
def test_exported_input_runs_on_two_ranks(tmp_path, law):
    run = run_case(tmp_path, "e_mpi", material={"law": law, "a": 10.0}, **COMMON)
    summary = json.loads((run / "summary.json").read_text())
    main(["export", str(run), "--design", "01", "--out", str(tmp_path / "x01")])
    c, _ = lmp_c(tmp_path / "x01", ranks=2)
    assert c == pytest.approx(summary["c_01"], rel=1e-6)


@needs_lmp
def test_export_of_a_dumped_iteration_and_bad_requests(tmp_path, capsys):
    run = run_case(tmp_path, "e_it", optimizer={"max_iterations": 12}, solver={"ftol": 1e-8},
                   output={"dump_every": 5, "pictures": False})
    assert main(["export", str(run), "--design", "5", "--out", str(tmp_path / "it5")]) == 0
    history = np.genfromtxt(run / "history.csv", delimiter=",", names=True)
    c, _ = lmp_c(tmp_path / "it5")
    assert c == pytest.approx(history["c"][history["iteration"] == 5][0], rel=1e-6)
    assert main(["export", str(run), "--design", "7"]) == 2
    assert "dumped iterations: 1, 5, 10" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "nothing")]) == 2
    assert main(["export", str(run), "--design", "best"]) == 2


def test_exported_data_file_round_trips(tmp_path):
    run = run_case(tmp_path, "e_rt", optimizer={"max_iterations": 3}, output={"pictures": False})
    main(["export", str(run)])
    path = run / "lammps" / "design.data"
    text = path.read_text()
    assert "Bond Coeffs # harmonic" in text
    model_data = (run / "model.data").read_text()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u = mda.Universe(str(path), atom_style="id resid type x y z")
        ref = mda.Universe(str(run / "model.data"), atom_style="id resid type x y z")
    np.testing.assert_allclose(u.atoms.positions, ref.atoms.positions)
    np.testing.assert_array_equal(u.bonds.indices, ref.bonds.indices)
    atoms = ase.io.read(path, format="lammps-data", atom_style="bond", units="metal")
    ref_atoms = ase.io.read(run / "model.data", format="lammps-data", atom_style="bond", units="metal")
    np.testing.assert_allclose(atoms.positions, ref_atoms.positions)
    np.testing.assert_array_equal(atoms.get_array("type"), ref_atoms.get_array("type"))
    # the coefficients are the design's: K = k/2 with k = chi_i^p chi_j^p k0
    lines = text.split("Bond Coeffs # harmonic\n\n")[1].split("\n\n")[0].splitlines()
    K = np.array([float(line.split()[1]) for line in lines])
    _, final = read_dump(run / "final.dump")
    bonds = np.array([[int(v) for v in line.split()[2:4]] for line in
                      model_data.split("Bonds\n\n")[1].strip().splitlines()]) - 1
    chi = final["chi"]
    np.testing.assert_allclose(K, 0.5 * 100.0 * chi[bonds[:, 0]] ** 2 * chi[bonds[:, 1]] ** 2, rtol=1e-15)


@pytest.mark.versions
@needs_lmp
def test_export_of_one_load_case_reproduces_its_c(tmp_path):
    import tomli_w
    from test_load_cases import two_load_dict

    data = two_load_dict(optimizer={"max_iterations": 8, "damping": 0.3}, solver={"ftol": 1e-7},
                         output={"pictures": False})
    case = tmp_path / "two.toml"
    case.write_text(tomli_w.dumps(data))
    run = tmp_path / "two"
    main(["run", str(case), "--out", str(run), "--quiet"])
    cases = {lc["name"]: lc for lc in json.loads((run / "summary.json").read_text())["load_cases"]}
    for name in ("case0", "case1"):
        assert main(["export", str(run), "--load-case", name, "--out", str(tmp_path / name)]) == 0
        c, _ = lmp_c(tmp_path / name)
        assert c == pytest.approx(cases[name]["c"], rel=1e-6)
        on_two_ranks_too(tmp_path / name, cases[name]["c"])
    assert cases["case0"]["c"] != pytest.approx(cases["case1"]["c"], rel=1e-3)
    assert main(["export", str(run), "--load-case", "other"]) == 2


@pytest.mark.versions
@needs_lmp
@pytest.mark.parametrize("law", ["harmonic", plugin_law("tanh")])
def test_export_under_displacement_control_imposes_the_displacement(tmp_path, law):
    """The exported input moves the displaced atoms (displace_atoms, ramped with the load steps of
    a nonlinear law) and finds the run's c = -U_tot."""
    import tomli_w
    from test_displacement_control import cantilever

    data = cantilever("displacement", 12, 5, d=-0.2, law=law, a=10.0, optimizer={"max_iterations": 8},
                      solver={"ftol": 1e-7}, output={"pictures": False}).to_dict()
    case = tmp_path / "cant.toml"
    case.write_text(tomli_w.dumps(data))
    run = tmp_path / "cant"
    main(["run", str(case), "--out", str(run), "--quiet"])
    summary = json.loads((run / "summary.json").read_text())
    assert main(["export", str(run)]) == 0
    text = (run / "lammps" / "in.design").read_text()
    assert text.count("displace_atoms  imposed_1 move") == 1
    c, u = lmp_c(run / "lammps")
    assert c < 0 and c == pytest.approx(summary["c"], rel=1e-6) and u == pytest.approx(-c, rel=1e-12)
    on_two_ranks_too(run / "lammps", summary["c"])
    ours = equilibrium_dump(run / "lammps")
    _, final = read_dump(run / "final.dump")
    tip = np.argmin(final["uy"])
    assert ours["uy"][tip] == pytest.approx(-0.2, abs=1e-12)


@needs_lmp
# the version matrix runs harmonic only: tanh from rest to ftol 1e-7 takes 90 s of FIRE in 3D
@pytest.mark.parametrize("law", [pytest.param("harmonic", marks=pytest.mark.versions), plugin_law("tanh", pytest.mark.slow)])
def test_export_of_a_3d_design_reproduces_c(tmp_path, law):
    """A 3D (fcc) design exported runs in plain LAMMPS (dimension 3, no enforce2d) to the run's c,
    and its data file and dump carry z and uz."""
    import tomli_w
    from conftest import cantilever3d_dict

    data = cantilever3d_dict(8, 4, 3, force=-0.5, name="e3d", material={"law": law, "a": 10.0}, **COMMON)
    case = tmp_path / "e3d.toml"
    case.write_text(tomli_w.dumps(data))
    run = tmp_path / "e3d"
    main(["run", str(case), "--out", str(run), "--quiet"])
    summary = json.loads((run / "summary.json").read_text())
    assert main(["export", str(run)]) == 0
    text = (run / "lammps" / "in.design").read_text()
    assert "dimension       3" in text and "enforce2d" not in text
    c, u = lmp_c(run / "lammps")
    assert c == pytest.approx(summary["c"], rel=1e-6)
    if law == "harmonic":  # tanh from rest takes 90 s serial already
        on_two_ranks_too(run / "lammps", summary["c"])
    ours = equilibrium_dump(run / "lammps")
    _, final = read_dump(run / "final.dump")
    assert list(ours) == list(final) and "uz" in ours
    solid = final["chi"] > 0.5
    for col in ("x", "y", "z", "ux", "uy", "uz"):
        np.testing.assert_allclose(ours[col][solid], final[col][solid], atol=1e-6)


@pytest.mark.versions
@needs_lmp
# the tabulated nonlinear laws take FIRE minutes to settle: after the README's pytest, in .ci/run
@pytest.mark.parametrize("law", ["harmonic", pytest.param("tanh", marks=pytest.mark.slow),
                                 pytest.param("exp-compression-soft", marks=pytest.mark.slow)])
def test_bond_table_route_runs_without_the_plugin(tmp_path, law):
    """--bond-table writes the law as bond_style table: no plugin load, so it runs on a LAMMPS
    without the PLUGIN package (Debian's), and prints the c of the design's exact equilibrium
    (the run is on the Newton engine, which needs no LAMMPS: the design could come from any
    machine); where the plugin loads, the table's c is within 1e-7 of the exact law's (201 rows
    per table; 51 rows are not)."""
    run = run_case(tmp_path, f"t_{law}", material={"law": law, "a": 10.0},
                   **{**COMMON, "solver": {**COMMON["solver"], "engine": "newton"}})
    summary = json.loads((run / "summary.json").read_text())
    assert main(["export", str(run), "--bond-table", "--out", str(tmp_path / "table")]) == 0
    text = (tmp_path / "table" / "in.design").read_text()
    assert "plugin load" not in text and "bond_style      table spline 201" in text
    assert not (tmp_path / "table" / "bond_detoplugin.so").exists()
    c, u = lmp_c(tmp_path / "table")
    assert c == pytest.approx(summary["c"], rel=1e-6) and u == pytest.approx(summary["strain_energy"], rel=1e-6)
    on_two_ranks_too(tmp_path / "table", summary["c"])
    if law != "harmonic" and "PLUGIN" in LMP_PACKAGES:
        assert main(["export", str(run), "--out", str(tmp_path / "exact")]) == 0
        exact, _ = lmp_c(tmp_path / "exact")
        assert c == pytest.approx(exact, rel=1e-7)
        assert main(["export", str(run), "--bond-table", "--table-points", "51", "--out", str(tmp_path / "coarse")]) == 0
        coarse, _ = lmp_c(tmp_path / "coarse")
        assert coarse != pytest.approx(exact, rel=1e-7)  # the comparison can tell a coarse table
    assert main(["export", str(run), "--bond-table", "--table-points", "2"]) == 2
