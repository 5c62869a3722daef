"""A long minimisation reports its progress, read from the LAMMPS log while it runs."""

import io

from conftest import beam_case

from deto_lammps.runtime.progress import MinimizerProgress, thermo_rows
from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers.lammps.engine import LammpsEngine


def test_thermo_lines_are_parsed_and_other_lines_ignored():
    text = "Step PotEng Fnorm Fmax\n   0   -1.5   0.25   0.1\nWARNING: x\n  1000  -1.6  2.5e-3  1e-3\n  20"
    assert thermo_rows(text) == [(0, 0.25), (1000, 2.5e-3)]


def test_a_long_cold_equilibrium_reports_progress(tmp_path):
    model = resolve_model(beam_case(40, 15, force=-1.0))
    engine = LammpsEngine(model, ftol=1e-9, log=tmp_path / "lammps.log", predictor=None)  # FIRE from rest: long
    out = io.StringIO()
    try:
        engine.session.command("thermo 100")  # the test's solve is short: thermo lines more often than THERMO_EVERY
        engine.session.progress_options = {"after": 0.0, "every": 0.02, "out": out}
        eq = engine.solve(model.bond_stiffness(model.lattice.positions[:, 0] * 0 + 0.6))
    finally:
        engine.close()
    lines = [line for line in out.getvalue().splitlines() if line]
    assert eq.iterations > 1000 and lines, out.getvalue()
    assert all(line.startswith("deto: equilibrium in progress: minimiser step ") for line in lines)
    assert f"(tolerance {1e-9 * model.load_scale:.3g} kN)" in lines[-1]


def test_a_short_solve_prints_nothing(tmp_path):
    log = tmp_path / "log"
    log.write_text("")
    out = io.StringIO()
    with MinimizerProgress(log, 1e-3, out=out) as p:
        pass
    assert p.reports == 0 and out.getvalue() == ""
