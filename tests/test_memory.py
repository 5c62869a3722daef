"""Size before memory: a model's counts come before it is built, and a run that cannot fit is
refused with the numbers before anything is allocated."""

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import beam_toml, cantilever3d_dict

from deto_lammps.mechanics.lattice import fcc_lattice, hexagonal_lattice, make_lattice
from deto_lammps.runtime import heap
from deto_lammps.setup.case import case_from_dict, load_case
from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers import memory, tangent

DETO = [sys.executable, "-m", "deto_lammps.cli"]
CASES = Path(__file__).resolve().parents[1] / "cases"
HUGE = ["--set", "geometry.nelx=100000", "--set", "geometry.nely=100000"]

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("nelx,nely", [(2, 1), (2, 2), (3, 3), (30, 10), (31, 11), (7, 8), (120, 41)])
def test_hex_bond_count_is_the_lattice_s(nelx, nely):
    assert memory.hex_bond_count(nelx, nely) == hexagonal_lattice(nelx, nely).n_bonds  # a k-d tree's count


@pytest.mark.parametrize("shape", [(5, 4, 3), (10, 7, 6), (6, 6, 1)])
def test_3d_counts_bound_the_packing(shape):
    case = case_from_dict(cantilever3d_dict(*shape))
    size, lat = memory.size_of(case.geometry), fcc_lattice(*shape)
    assert size.n_particles == lat.n_particles and size.particles_exact
    assert lat.n_bonds <= size.n_bonds and not size.bonds_exact


def test_a_domain_s_counts_are_an_upper_bound():
    case = load_case(CASES / "l_bracket.toml")
    size, cut = memory.size_of(case.geometry), make_lattice(case.geometry)
    assert not size.particles_exact and cut.n_particles < size.n_particles


@pytest.mark.parametrize("engine,dim,held,n,measured", [
    ("lammps", 2, "lu", 39920, 0.476e9), ("lammps", 2, "lu", 201420, 2.11e9), ("lammps", 2, "lu", 999600, 11.1e9),
    ("lammps", 3, "lu", 10050, 0.664e9), ("lammps", 3, "lu", 29700, 3.34e9),
    ("lammps", 3, "fire", 29700, 0.372e9), ("lammps", 3, "fire", 99107, 0.954e9),
    ("lammps", 2, "fire", 99875, 0.281e9), ("lammps", 2, "fire", 399750, 0.741e9),
    ("lammps", 2, "amg", 199838, 0.991e9), ("lammps", 2, "amg", 998376, 4.059e9),
    ("lammps", 2, "amg", 3999200, 15.52e9), ("lammps", 3, "amg", 112723, 1.584e9),
    ("newton", 2, "lu", 39920, 0.553e9), ("newton", 2, "lu", 99875, 1.318e9), ("newton", 3, "lu", 10050, 0.621e9)])
def test_the_estimate_bounds_the_measured_peaks_closely(engine, dim, held, n, measured):
    """Peaks measured with /usr/bin/time on one-iteration runs (benchmarks/memory.py); 3D amg on
    three iterations (benchmarks/ranks.py --case cases/cantilever3d.toml --nelx 150 --nely 58
    --nelz 13 --set output.zero_one=false)."""
    estimate = memory.peak_bytes_per_rank(memory.ModelSize(n, 0, dim), engine, held)
    assert measured <= estimate <= 1.35 * measured


@pytest.mark.parametrize("command", ["check", "run"])
def test_a_model_too_large_is_refused_before_allocating(tmp_path, command):
    (tmp_path / "c.toml").write_text(beam_toml(30, 10))
    out = ["--out", str(tmp_path / "run")] if command == "run" else ["--no-picture"]
    t0 = time.perf_counter()
    done = subprocess.run(DETO + [command, str(tmp_path / "c.toml")] + HUGE + out, capture_output=True, text=True,
                          timeout=120)
    assert time.perf_counter() - t0 < 60  # nothing of 1e10 particles was built
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr and "ArrayMemoryError" not in done.stderr
    assert "9,999,950,000 particles, 29,999,450,002 bonds" in done.stderr
    assert "does not fit in memory" in done.stderr and "particles fit here" in done.stderr
    assert "geometry.nelx" in done.stderr
    assert not (tmp_path / "run").exists()


def test_what_fits_is_what_the_message_offers(monkeypatch):
    monkeypatch.setattr(memory, "available_bytes", lambda: 2e9)
    geometry = case_from_dict(beam_dict_sized(1000, 600)).geometry
    with pytest.raises(memory.ModelTooLarge) as err:
        memory.ensure_fits(memory.size_of(geometry), "lammps", 1, geometry)
    text = str(err.value)
    most = int(text.split("At most about ")[1].split(" particles")[0].replace(",", ""))
    assert memory.peak_bytes_per_rank(memory.ModelSize(most, 3 * most, 2), "lammps") <= 2e9
    assert memory.peak_bytes_per_rank(memory.ModelSize(most + 1000, 3 * most, 2), "lammps") > 2e9
    nelx, nely = (int(text.split(f"{k} = ")[1].split(",")[0].split(" ")[0]) for k in ("nelx", "nely"))
    offered = case_from_dict(beam_dict_sized(nelx, nely)).geometry
    assert memory.ensure_fits(memory.size_of(offered), "lammps", 1).fits  # the example given does fit
    assert nelx / nely == pytest.approx(1000 / 600, rel=0.01)


def test_ranks_of_one_node_add_up(monkeypatch):
    size = memory.ModelSize(60000, 180000, 2)
    need = memory.peak_bytes_per_rank(size, "lammps")
    monkeypatch.setattr(memory, "available_bytes", lambda: 1.2 * need)
    one = memory.ensure_fits(size, "lammps", 1)
    assert one.fits and one.tight  # above the warning share of 80 %
    with pytest.raises(memory.ModelTooLarge, match="for the 2 ranks of this node"):
        memory.ensure_fits(size, "lammps", 2)


def test_check_prints_the_estimate_for_the_ranks_asked(tmp_path):
    (tmp_path / "c.toml").write_text(beam_toml(30, 10))
    done = subprocess.run(DETO + ["check", str(tmp_path / "c.toml"), "--no-picture", "--ranks", "4"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    line = next(x for x in done.stderr.splitlines() if x.startswith("# memory:"))
    assert "295 particles, 807 bonds" in line and "per rank" in line and "for the 4 ranks of this node" in line
    bad = subprocess.run(DETO + ["check", str(tmp_path / "c.toml"), "--no-picture", "--ranks", "0"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--ranks 0" in bad.stderr


def test_available_memory_is_read_from_this_machine():
    available = memory.available_bytes()
    assert available is not None and 0 < available < 2**50
    assert np.isfinite(available)


def beam_dict_sized(nelx, nely):
    return {"name": "b", "geometry": {"nelx": nelx, "nely": nely}, "supports": [{"select": "xmin", "fix": "xy"}],
            "loads": [{"select": "xmax", "force": [0, -1]}]}


def _budget_between(n, low, high):
    """Available bytes for which a run of n 2D particles holding ``low`` fits and ``high`` does not."""
    return sum(memory.peak_bytes_per_rank(memory.ModelSize(n, 3 * n, 2), "lammps", h) for h in (low, high)) / 2


@pytest.mark.parametrize("asked,budget,expected", [
    ("auto", ("amg", "lu"), ("amg", ("solver.predictor_solver=amg",))),
    ("auto", ("fire", "amg"), ("fire", ("solver.predictor=false",))),
    ("lu", ("fire", "lu"), ("fire", ("solver.predictor=false",))),
    ("amg", ("amg", "lu"), ("amg", ())),
])
def test_a_predictor_that_cannot_fit_gives_way_not_the_run(monkeypatch, asked, budget, expected):
    monkeypatch.setattr(tangent, "petsc_installed", lambda: False)  # auto's fallback without PETSc: pyamg
    case = case_from_dict({**beam_dict_sized(1000, 600), "solver": {"predictor_solver": asked}})
    size = memory.size_of(case.geometry)
    monkeypatch.setattr(memory, "available_bytes", lambda: _budget_between(size.n_particles, *budget))
    plan = memory.plan(case, size, 1)
    assert (plan.estimate.holds, plan.overrides) == expected
    if plan.changed:
        assert plan.asked.holds == memory.holds(case)[0] and not plan.asked.fits
        assert expected[1][0] in plan.note()


def test_what_cannot_fit_without_an_lu_is_refused(monkeypatch):
    case = case_from_dict({**beam_dict_sized(1000, 600), "solver": {"engine": "newton"}})
    size = memory.size_of(case.geometry)
    monkeypatch.setattr(memory, "available_bytes", lambda: _budget_between(size.n_particles, "fire", "amg"))
    with pytest.raises(memory.ModelTooLarge, match="does not fit"):  # the exact engine has no FIRE to fall back on
        memory.plan(case, size, 1)
    nonlinear = case_from_dict({**beam_dict_sized(1000, 600), "material": {"law": "tanh", "a": 20.0}})
    assert memory.holds(nonlinear) == ["fire"]  # the predictor serves the harmonic law only
    assert not memory.plan(nonlinear, size, 1).changed


def test_a_run_without_room_for_the_predictor_runs_as_without_it(tmp_path, monkeypatch, capsys):
    from deto_lammps.cli import main
    from deto_lammps.io.history import read_history

    (tmp_path / "c.toml").write_text(beam_toml(12, 5, optimizer={"max_iterations": 8}, output={"pictures": False}))
    asked = main(["run", str(tmp_path / "c.toml"), "--out", str(tmp_path / "asked"), "--quiet",
                  "--set", "solver.predictor=false"])
    monkeypatch.setattr(memory, "available_bytes", lambda: _budget_between(58, "fire", "amg"))
    assert memory.size_of(case_from_dict({**beam_dict_sized(12, 5)}).geometry).n_particles == 58
    turned = main(["run", str(tmp_path / "c.toml"), "--out", str(tmp_path / "turned"), "--quiet"])
    err = capsys.readouterr().err
    assert asked == turned and "deto: note: solver.predictor turned off" in err
    assert "predictor = false" in (tmp_path / "turned" / "case.toml").read_text()  # a resume keeps it
    np.testing.assert_array_equal(read_history(tmp_path / "turned" / "history.csv")["c"],
                                  read_history(tmp_path / "asked" / "history.csv")["c"])


def _resident_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


@pytest.mark.skipif(not Path("/proc/self/statm").exists() or heap._malloc_trim() is None,
                    reason="needs glibc's malloc_trim and /proc")
def test_releasing_the_free_heap_hands_freed_arrays_back_before_a_factorisation():
    """256 MB of 64 kB arrays (below glibc's mmap threshold: on the heap) freed under one that
    stays: glibc keeps their pages resident until ``release_free_heap``."""
    arrays = [np.ones(8192) for _ in range(4096)]
    pin = np.ones(8192)  # above them on the heap, so that free() cannot shrink the heap's top
    before = _resident_bytes()
    del arrays
    kept = _resident_bytes()
    heap.release_free_heap()
    after = _resident_bytes()
    assert kept > before - 64e6  # freed, yet still resident
    assert after < kept - 192e6  # handed back
    del pin


def test_multigrid_on_several_ranks_holds_the_whole_hierarchy_on_each():
    """pyamg is serial: on 2 ranks each holds the whole hierarchy, as one rank does (1.489 GB per
    rank measured at 112,723 spheres when every rank held it, against 1.584 GB on one)."""
    size = memory.ModelSize(112723, 0, 3)
    one, two = (memory.peak_bytes_per_rank(size, "lammps", "amg", ranks=r) for r in (1, 2))
    assert one == two >= 1.489e9


def test_fire_alone_shares_lammps_s_atoms_out_among_the_ranks():
    """3D FIRE alone at 206,955 spheres: 1.79 GB on one rank, 1.07 GB per rank on two (the
    scaling benchmark); the estimate bounds both. In 2D, whose split is not measured, only the
    filter's rows divide among the ranks (each holds its own: ROW_LOCAL_BYTES)."""
    size = memory.ModelSize(206_955, 0, 3)
    one, two = (memory.peak_bytes_per_rank(size, "lammps", "fire", ranks=r) for r in (1, 2))
    assert 1.79e9 <= one <= 1.35 * 1.79e9 and 1.07e9 <= two <= 1.35 * 1.07e9
    flat = memory.ModelSize(201_420, 0, 2)
    one, two = (memory.peak_bytes_per_rank(flat, "lammps", "fire", ranks=r) for r in (1, 2))
    assert one - two == pytest.approx(memory.MARGIN * memory.ROW_LOCAL_BYTES[2] * flat.n_particles / 2)
