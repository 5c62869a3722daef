"""Sweep files: expansion, validation, resumable execution, one results table."""

import csv
from pathlib import Path

import pytest
from conftest import beam_toml

from deto_lammps.apps.sweeps import load_sweep, run_sweep
from deto_lammps.cli import main
from deto_lammps.setup.case import CaseError

ROOT = Path(__file__).resolve().parents[1]

BASE = beam_toml(14, 5, force=-0.1, optimizer={"max_iterations": 8}, solver={"engine": "newton"},
                 output={"dump_every": 0, "pictures": False})


@pytest.fixture
def sweep_file(tmp_path):
    (tmp_path / "base.toml").write_text(BASE)
    path = tmp_path / "s.toml"
    path.write_text('case = "base.toml"\n[grid]\n"optimizer.f" = [0.4, 0.6]\n"optimizer.rmin" = ["off", 1.5]\n'
                    '[[points]]\n"geometry.nelx" = 16\n')
    return path


def test_expansion_and_names(sweep_file):
    sweep = load_sweep(sweep_file)
    assert [p.name for p in sweep.points] == ["f-0.4_rmin-off", "f-0.4_rmin-1.5", "f-0.6_rmin-off",
                                             "f-0.6_rmin-1.5", "nelx-16"]
    assert sweep.points[1].overrides == {"optimizer.f": 0.4, "optimizer.rmin": 1.5}


def test_invalid_point_is_rejected_before_running(sweep_file, tmp_path):
    sweep_file.write_text(sweep_file.read_text().replace("0.6]", "1.6]"))
    with pytest.raises(CaseError, match="optimizer.f"):
        load_sweep(sweep_file)
    bad = tmp_path / "bad.toml"
    bad.write_text('case = "base.toml"\ngird = 1\n')
    assert main(["sweep", str(bad), "--out", str(tmp_path / "never")]) == 2
    assert not (tmp_path / "never").exists()


def test_run_resume_and_table(sweep_file, tmp_path):
    out = tmp_path / "out"
    rows = run_sweep(load_sweep(sweep_file), out, progress=None, scheduler="sequential")
    assert len(rows) == 5 and all(r["c"] > 0 for r in rows)
    with open(out / "results.csv") as fh:
        table = list(csv.DictReader(fh))
    assert {"name", "optimizer.f", "optimizer.rmin", "geometry.nelx", "c", "iterations", "status"} <= set(table[0])
    stamps = {p.name: (out / p.name / "summary.json").stat().st_mtime_ns for p in load_sweep(sweep_file).points}
    (out / "nelx-16" / "summary.json").unlink()  # as if the sweep was cut off during this case
    rows2 = run_sweep(load_sweep(sweep_file), out, progress=None, scheduler="sequential")
    for name, stamp in stamps.items():
        now = (out / name / "summary.json").stat().st_mtime_ns
        assert (now == stamp) == (name != "nelx-16"), name
    assert [r["c"] for r in rows2] == pytest.approx([r["c"] for r in rows])
    assert (out / "sweep.png").exists()


@pytest.mark.parametrize("name", sorted(p.name for p in (ROOT / "sweeps").glob("*.toml")))
def test_shipped_sweeps_are_valid(name):
    assert len(load_sweep(ROOT / "sweeps" / name).points) >= 3


@pytest.mark.slow
def test_four_cases_on_a_local_dask_cluster(tmp_path):
    """Issue 6: a 4-case sweep on a LocalCluster, one failing case recorded without stopping the
    others, and an instant re-run that submits nothing."""
    import time

    import deto_lammps

    (tmp_path / "base.toml").write_text(BASE)
    path = tmp_path / "s.toml"
    # the LAMMPS point with a 5-step minimiser cap (and no Newton predictor) must fail cleanly and alone
    path.write_text('case = "base.toml"\n[grid]\n"loads.0.force" = [[0.0, -0.05], [0.0, -0.1], [0.0, -0.2]]\n'
                    '[[points]]\n"solver.engine" = "lammps"\n"solver.max_iterations" = 5\n"solver.predictor" = false\n')
    messages = []
    rows = deto_lammps.sweep(path, out=tmp_path / "out", workers=2, progress=messages.append)
    assert len(rows) == 4
    by_force = {r["loads.0.force"][1]: r for r in rows if "loads.0.force" in r}
    broken = rows[-1]
    assert broken["status"] == "failed" and "solver.max_iterations" in broken["error"]
    ok = [by_force[f] for f in (-0.05, -0.1, -0.2)]
    assert all(r["status"] in ("converged", "max_iterations") for r in ok)
    # linear regime: c grows with the square of the load
    assert ok[1]["c"] / ok[0]["c"] == pytest.approx(4, rel=0.02)
    assert any("4/4 done" in m for m in messages)
    t = time.perf_counter()
    again = deto_lammps.sweep(path, out=tmp_path / "out", workers=2, progress=messages.append)
    assert time.perf_counter() - t < 5
    assert [r["c"] for r in again] == [r["c"] for r in rows]
    assert "4 of 4 cases already finished" in messages[-1]


@pytest.mark.slow
def test_sweep_of_a_3d_case(tmp_path):
    """A sweep over a 3D (fcc) case: each point a 3D run, designs.png from their z mid-planes."""
    import tomli_w
    from conftest import cantilever3d_dict

    (tmp_path / "base.toml").write_text(tomli_w.dumps(cantilever3d_dict(
        8, 4, 3, force=-0.1, optimizer={"max_iterations": 6}, solver={"engine": "newton"},
        output={"dump_every": 0, "pictures": False})))
    path = tmp_path / "s.toml"
    path.write_text('case = "base.toml"\n[grid]\n"optimizer.f" = [0.4, 0.6]\n')
    out = tmp_path / "out"
    rows = run_sweep(load_sweep(path), out, progress=None, scheduler="sequential")
    assert [r["name"] for r in rows] == ["f-0.4", "f-0.6"] and all(r["c"] > 0 for r in rows)
    assert rows[0]["c"] > rows[1]["c"]  # less material, more compliant
    assert (out / "designs.png").stat().st_size > 5_000
