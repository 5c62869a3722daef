"""mpiexec -n 2 deto run: LAMMPS domain-decomposed, rank 0 alone writes, result = serial."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from conftest import beam_toml

from deto_lammps.io.dumps import read_dump
from deto_lammps.io.history import read_history

MPIEXEC = Path(sys.executable).parent / "mpiexec"
pytestmark = pytest.mark.slow  # every test here runs on 2 MPI ranks: after the README's pytest, in .ci/run
CASE = beam_toml(20, 7, force=-0.5, name="mpi", optimizer={"max_iterations": 15}, solver={"ftol": 1e-8},
                 output={"dump_every": 5, "stress": True, "pictures": False})


@pytest.mark.skipif(not MPIEXEC.exists(), reason="the lammps[mpi] wheel's mpiexec is not in this environment")
@pytest.mark.parametrize("coefficients", ["memory", "text"])
def test_two_ranks_match_serial(tmp_path, coefficients):
    # rank 0 alone writes LAMMPS's data file and the text route's include files (LAMMPS reads them there)
    case = tmp_path / "mpi.toml"
    case.write_text(CASE)
    deto = [sys.executable, "-m", "deto_lammps.cli", "run", str(case), "--quiet", "--set",
            f"solver.bond_coefficients='{coefficients}'"]
    serial = subprocess.run(deto + ["--out", str(tmp_path / "serial")], capture_output=True, text=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    mpi = subprocess.run([str(MPIEXEC), "-n", "2"] + deto + ["--out", str(tmp_path / "mpi")],
                         capture_output=True, text=True, env=env, timeout=600)
    assert serial.returncode == mpi.returncode == 1, mpi.stderr  # 15 iterations: not converged, by design
    assert mpi.stdout.count("did NOT converge") + mpi.stderr.count("did NOT converge") == 1  # rank 0 speaks
    log = (tmp_path / "mpi" / "lammps.log").read_text()
    assert "2 by 1 by 1 MPI processor grid" in log
    a, b = (read_dump(tmp_path / d / "final.dump")[1] for d in ("mpi", "serial"))
    np.testing.assert_allclose(a["chi"], b["chi"], atol=1e-6)
    solid = b["chi"] > 0.5  # void particles (k ~ 1e-10 k0) sit anywhere within the force tolerance
    np.testing.assert_allclose(a["x"][solid], b["x"][solid], atol=1e-6)
    np.testing.assert_allclose(a["s_vm"][solid], b["s_vm"][solid], rtol=1e-5, atol=1e-9)
    ha, hb = (read_history(tmp_path / d / "history.csv") for d in ("mpi", "serial"))
    np.testing.assert_allclose(ha["c"], hb["c"], rtol=1e-7)
    sa = json.loads((tmp_path / "mpi" / "summary.json").read_text())
    assert sa["iterations"] == 15
    assert sorted(p.name for p in (tmp_path / "mpi" / "dumps").iterdir()) == [
        "iter_000001.dump", "iter_000005.dump", "iter_000010.dump", "iter_000015.dump"]
    assert not list((tmp_path / "mpi").glob(".*.tmp*"))
    shutil.rmtree(tmp_path / "serial")


@pytest.mark.skipif(not MPIEXEC.exists(), reason="the lammps[mpi] wheel's mpiexec is not in this environment")
def test_two_ranks_with_load_cases_and_an_imposed_displacement(tmp_path):
    """One LAMMPS instance per load case, all on the world communicator: a force-controlled load case
    and one that pushes a support, on 2 ranks = serial."""
    import tomli_w
    from test_load_cases import two_load_dict

    # the 0-1 threshold of a 10-iteration design is a mechanism here: serially FIRE ends far off
    # (c_01 = 11 J against c = 0.23 J), on 2 ranks a particle may pass the ghost cutoff ("Bond atoms
    # missing": seen on an AVX2 CPU, not on the AVX-512 one before); what is tested is the loop's
    output = {"pictures": False, "dump_every": 0, "zero_one": False}
    data = two_load_dict(optimizer={"max_iterations": 10, "damping": 0.3}, solver={"ftol": 1e-8}, output=output)
    data["supports"].append({"select": "top-right", "fix": "y"})
    data["load_cases"][1]["displacements"] = [{"support": 2, "displacement": [0.0, -0.02]}]
    case = tmp_path / "lc.toml"
    case.write_text(tomli_w.dumps(data))
    deto = [sys.executable, "-m", "deto_lammps.cli", "run", str(case), "--quiet"]
    serial = subprocess.run(deto + ["--out", str(tmp_path / "serial")], capture_output=True, text=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    mpi = subprocess.run([str(MPIEXEC), "-n", "2"] + deto + ["--out", str(tmp_path / "mpi")],
                         capture_output=True, text=True, env=env, timeout=600)
    assert serial.returncode == mpi.returncode == 1, (serial.returncode, mpi.returncode, serial.stderr[-3000:],
                                                       mpi.stderr[-3000:])  # 10 iterations: not converged
    for log in ("lammps.log", "lammps.case1.log"):
        assert "2 by 1 by 1 MPI processor grid" in (tmp_path / "mpi" / log).read_text()
    ha, hb = (read_history(tmp_path / d / "history.csv") for d in ("mpi", "serial"))
    for column in ("c", "c_case0", "c_case1"):
        np.testing.assert_allclose(ha[column], hb[column], rtol=1e-6)
    # a reaction is as exact as the equilibrium: to the force tolerance, ftol x the 1 kN load
    np.testing.assert_allclose(ha["reaction_2_y_case1"], hb["reaction_2_y_case1"], rtol=0, atol=1e-8)
    assert not np.allclose(hb["reaction_2_y_case1"], hb["reaction_2_y_case0"], rtol=1e-3)  # the push shows


@pytest.mark.skipif(not MPIEXEC.exists(), reason="the lammps[mpi] wheel's mpiexec is not in this environment")
def test_two_ranks_match_serial_in_3d(tmp_path):
    """A 3D (fcc) cantilever on 2 ranks (LAMMPS decomposes the box in 3D) = serial."""
    import tomli_w
    from conftest import cantilever3d_dict

    data = cantilever3d_dict(12, 4, 3, force=-0.5, name="mpi3d", optimizer={"max_iterations": 10, "damping": 0.3},
                             solver={"ftol": 1e-8},  # its 0-1 threshold is a mechanism (as above)
                             output={"dump_every": 0, "stress": True, "pictures": False, "zero_one": False})
    case = tmp_path / "mpi3d.toml"
    case.write_text(tomli_w.dumps(data))
    deto = [sys.executable, "-m", "deto_lammps.cli", "run", str(case), "--quiet"]
    serial = subprocess.run(deto + ["--out", str(tmp_path / "serial")], capture_output=True, text=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    mpi = subprocess.run([str(MPIEXEC), "-n", "2"] + deto + ["--out", str(tmp_path / "mpi")],
                         capture_output=True, text=True, env=env, timeout=600)
    assert serial.returncode == mpi.returncode == 1, (serial.stderr[-2000:], mpi.stderr[-2000:])
    assert "2 by 1 by 1 MPI processor grid" in (tmp_path / "mpi" / "lammps.log").read_text()
    a, b = (read_dump(tmp_path / d / "final.dump")[1] for d in ("mpi", "serial"))
    np.testing.assert_allclose(a["chi"], b["chi"], atol=1e-6)
    solid = b["chi"] > 0.5
    for col in ("x", "y", "z", "s_zz", "s_yz"):
        np.testing.assert_allclose(a[col][solid], b[col][solid], rtol=1e-5, atol=1e-6)
    ha, hb = (read_history(tmp_path / d / "history.csv") for d in ("mpi", "serial"))
    np.testing.assert_allclose(ha["c"], hb["c"], rtol=1e-7)
    np.testing.assert_allclose(ha["reaction_0_z"], hb["reaction_0_z"], atol=1e-6)


INVERTER = tomli_w.dumps({
    "name": "mpi_inverter", "geometry": {"nelx": 16, "nely": 8},
    "supports": [{"select": "bottom-left", "fix": "xy"}, {"select": "top-left", "fix": "xy"}],
    "loads": [{"select": "left-mid", "force": [0.01, 0.0]}],
    "springs": [{"select": "left-mid", "direction": "x", "stiffness": 1.0},
                {"select": "right-mid", "direction": "x", "stiffness": 0.1}],
    "objective": {"kind": "displacement", "select": "right-mid", "direction": "x"},
    "optimizer": {"f": 0.3, "method": "mma", "move": 0.1, "max_iterations": 8},
    "solver": {"ftol": 1e-8}, "output": {"pictures": False, "dump_every": 0}})


@pytest.mark.skipif(not MPIEXEC.exists(), reason="the lammps[mpi] wheel's mpiexec is not in this environment")
def test_two_ranks_run_a_mechanism_by_mma_as_one(tmp_path):
    """Springs to ground (fix spring/self) split over two ranks, the adjoint and MMA: the objective
    and c histories of 2 ranks equal 1 rank's within the force tolerance's effect."""
    case = tmp_path / "inverter.toml"
    case.write_text(INVERTER)
    deto = [sys.executable, "-m", "deto_lammps.cli", "run", str(case), "--quiet"]
    serial = subprocess.run(deto + ["--out", str(tmp_path / "serial")], capture_output=True, text=True, timeout=600)
    mpi = subprocess.run([str(MPIEXEC), "-n", "2"] + deto + ["--out", str(tmp_path / "mpi")], capture_output=True,
                         text=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=600)
    assert serial.returncode == mpi.returncode == 1, mpi.stderr  # 8 iterations: not converged, by design
    assert "2 by 1 by 1 MPI processor grid" in (tmp_path / "mpi" / "lammps.log").read_text()
    ha, hb = (read_history(tmp_path / d / "history.csv") for d in ("mpi", "serial"))
    assert len(ha["objective"]) == 8
    np.testing.assert_allclose(ha["objective"], hb["objective"], rtol=1e-6)
    np.testing.assert_allclose(ha["c"], hb["c"], rtol=1e-6)
    assert hb["objective"][-1] < 0 < hb["objective"][0]  # it inverts



SLOW_RANK0 = """
import sys, time
from deto_lammps.optim import linearity
def slow_note(note):  # rank 0 alone speaks after the run, here for 3 s
    time.sleep(3)
    return "rank 0 spoke to the end"
linearity.note_line = slow_note
from deto_lammps.cli.dispatch import entry
sys.exit(entry())
"""


@pytest.mark.skipif(not MPIEXEC.exists(), reason="the lammps[mpi] wheel's mpiexec is not in this environment")
def test_rank_zero_speaks_to_the_end_when_the_others_are_done(tmp_path):
    """A run that ends with a non-zero status (here 1: not converged) on 2 ranks: MPICH's mpiexec
    kills the ranks still running when one exits without ending MPI, and then reports signal 9."""
    case = tmp_path / "mpi.toml"
    case.write_text(CASE.replace("dump_every = 5", "dump_every = 0"))
    (tmp_path / "slow.py").write_text(SLOW_RANK0)
    mpi = subprocess.run([str(MPIEXEC), "-n", "2", sys.executable, str(tmp_path / "slow.py"), "run", str(case),
                          "--quiet", "--out", str(tmp_path / "mpi")], capture_output=True, text=True,
                         env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=600)
    assert mpi.returncode == 1, mpi.stderr
    assert mpi.stderr.count("rank 0 spoke to the end") == 1, mpi.stderr


@pytest.mark.skipif(not MPIEXEC.exists(), reason="the lammps[mpi] wheel's mpiexec is not in this environment")
def test_a_lammps_error_on_one_rank_is_a_sentence_not_a_traceback(tmp_path):
    """After two design iterations the 0-1 design's loaded particle is void: on 2 ranks it flies
    beyond the ghost cutoff and LAMMPS stops on one rank ("Bond atoms ... missing")."""
    case = tmp_path / "mpi.toml"
    case.write_text(CASE.replace("max_iterations = 15", "max_iterations = 2"))
    mpi = subprocess.run([str(MPIEXEC), "-n", "2", sys.executable, "-m", "deto_lammps.cli", "run", str(case),
                          "--quiet", "--out", str(tmp_path / "mpi")], capture_output=True, text=True,
                         env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=600)
    assert mpi.returncode == 1 and "Traceback" not in mpi.stderr, mpi.stderr
    assert "deto: error: LAMMPS stopped on an MPI rank: ERROR on proc" in mpi.stderr
    assert "missing" in mpi.stderr and "output.zero_one = false" in mpi.stderr
    assert len(read_history(tmp_path / "mpi" / "history.csv")["c"]) == 2  # what was written stays whole


@pytest.mark.skipif(not MPIEXEC.exists(), reason="the lammps[mpi] wheel's mpiexec is not in this environment")
def test_two_ranks_break_a_design_as_one(tmp_path):
    """deto fracture on 2 ranks: LAMMPS's BPM ramp domain-decomposed, the same curve and loads as
    serial, rank 0 alone speaks and writes, its pictures included (before, rank 1's exit ended
    rank 0 before its pictures)."""
    run = tmp_path / "run"
    made = subprocess.run([sys.executable, "-m", "deto_lammps.cli", "run", "cases/quick.toml", "--out", str(run),
                           "--quiet", "--set", "geometry.nelx=16", "--set", "geometry.nely=6", "--set",
                           "optimizer.max_iterations=8", "--set", "solver.engine=newton", "--set",
                           "output.pictures=false"], capture_output=True, text=True)
    assert made.returncode == 1, made.stderr  # 8 iterations: not converged, by design
    fracture = [sys.executable, "-m", "deto_lammps.cli", "fracture", str(run), "--critical-strain", "0.02", "--out"]
    serial = subprocess.run(fracture + [str(tmp_path / "serial")], capture_output=True, text=True)
    mpi = subprocess.run([str(MPIEXEC), "-n", "2"] + fracture + [str(tmp_path / "mpi")], capture_output=True,
                         text=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=600)
    assert serial.returncode == mpi.returncode == 0, mpi.stderr
    assert mpi.stdout.count("deto: fracture of") == 1 and mpi.stdout.count("rate check holds") == 1
    assert "2 by 1 by 1 MPI processor grid" in (tmp_path / "mpi" / "lammps" / "lammps.log").read_text()
    a, b = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("mpi", "serial"))
    for key in ("first_break_load", "peak_load"):
        assert a[key] == pytest.approx(b[key], rel=1e-9), key
    assert (a["broken_at_peak"], a["bonds_broken"], a["steps"]) == (b["broken_at_peak"], b["bonds_broken"], b["steps"])
    ca, cb = (np.loadtxt(tmp_path / d / "curve.csv", delimiter=",", skiprows=1) for d in ("mpi", "serial"))
    np.testing.assert_allclose(ca, cb, rtol=1e-9, atol=1e-12)
    for name in ("curve.png", "cracked.png", "atoms.dump", "bonds.dump", "broken.dump"):
        assert (tmp_path / "mpi" / name).stat().st_size > 0, name


@pytest.mark.skipif(not MPIEXEC.exists(), reason="the lammps[mpi] wheel's mpiexec is not in this environment")
def test_a_run_stopped_on_two_ranks_resumes_on_one_and_the_other_way(tmp_path):
    """A run that ends at its iteration cap on 2 ranks, resumed on 1 rank with a larger cap (and
    one made on 1 rank, resumed on 2), takes the design sequence of an uninterrupted run: the
    checkpoint holds the design by atom id, whatever the rank count that wrote or reads it."""
    case = tmp_path / "mpi.toml"
    case.write_text(CASE)
    deto = [sys.executable, "-m", "deto_lammps.cli", "run"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    on = {1: [], 2: [str(MPIEXEC), "-n", "2"]}

    def run(ranks: int, args: list[str]):
        done = subprocess.run(on[ranks] + deto + args + ["--quiet"], capture_output=True, text=True, env=env,
                              timeout=600)
        assert done.returncode == 1, done.stderr  # not converged at the cap, by design
    run(1, [str(case), "--out", str(tmp_path / "whole")])
    reference = read_history(tmp_path / "whole" / "history.csv")
    for first, then in ((2, 1), (1, 2)):
        out = tmp_path / f"from{first}"
        run(first, [str(case), "--out", str(out), "--set", "optimizer.max_iterations=7"])
        assert len(read_history(out / "history.csv")["c"]) == 7
        run(then, ["--resume", str(out), "--set", "optimizer.max_iterations=15"])
        resumed = read_history(out / "history.csv")
        assert len(resumed["c"]) == 15
        np.testing.assert_allclose(resumed["c"], reference["c"], rtol=1e-7)
        np.testing.assert_allclose(resumed["max_change"], reference["max_change"], rtol=1e-5, atol=1e-9)
        a, b = (read_dump(d / "final.dump")[1] for d in (out, tmp_path / "whole"))
        np.testing.assert_allclose(a["chi"], b["chi"], atol=1e-6)
