"""Every long phase of a run reports on stderr (issue 22, item 6): runtime.progress.phase, the
run's set-up, the predictor's factorisations, the 0-1 evaluation; rank 0 alone."""

import io
import re
import time

import numpy as np
import pytest
from conftest import beam_case, beam_toml

from deto_lammps.cli import main
from deto_lammps.runtime import progress
from deto_lammps.runtime.progress import duration, phase, say
from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers.assembly import factorisation_seconds, factorize
from deto_lammps.solvers.lammps.engine import LammpsEngine
from deto_lammps.solvers.predictor import NewtonPredictor


class Stamped(io.StringIO):
    """A stream that keeps when each line was written."""

    def __init__(self):
        super().__init__()
        self.lines: list[tuple[float, str]] = []

    def write(self, text):
        for line in text.splitlines():
            self.lines.append((time.perf_counter(), line))
        return super().write(text)


def lines_of(out) -> list[str]:
    return [line for line in out.getvalue().splitlines() if line]


def wait_for_reports(out, prefix: str, count: int, timeout: float = 120.0) -> None:
    """Until ``count`` lines of ``out`` start with ``prefix``: the phase lasts as long as the
    watcher needs, not a fixed time (``timeout`` only guards against a hang)."""
    deadline = time.perf_counter() + timeout
    while sum(line.startswith(prefix) for line in lines_of(out)) < count:
        assert time.perf_counter() < deadline, lines_of(out)
        time.sleep(0.01)


def test_a_phase_reports_once_past_its_threshold_and_says_how_long_it_took():
    out = io.StringIO()
    with phase("work", after=0.05, every=0.05, out=out) as p:
        wait_for_reports(out, "deto: work in progress", 2)
    lines = lines_of(out)
    assert lines[0].startswith("deto: work in progress, ") and lines[0].endswith(" s"), lines
    assert sum(line.startswith("deto: work in progress") for line in lines) >= 2, lines
    assert lines[-1].startswith("deto: work took ") and p.seconds >= 0.05 * 2
    time.sleep(0.15)  # the watcher saw the end: nothing more
    assert lines_of(out) == lines


def test_a_short_phase_prints_nothing():
    out = io.StringIO()
    with phase("quick work", after=5.0, every=5.0, out=out) as p:
        time.sleep(0.05)
    time.sleep(0.05)
    assert out.getvalue() == "" and p.reports == 0


def test_a_phase_that_fails_prints_no_closing_line():
    out = io.StringIO()
    with pytest.raises(ValueError), phase("failing work", after=0.0, every=1.0, out=out):
        raise ValueError("no")
    assert "took" not in out.getvalue()


def test_a_phase_known_to_be_long_says_so_before_it_starts():
    out = io.StringIO()
    with phase("predictor: factorising the tangent of 402,837 unknowns", estimate=16.2, after=10.0, out=out):
        said = out.getvalue()
    assert said == "deto: predictor: factorising the tangent of 402,837 unknowns (about 16 s)\n"
    with phase("cheap", estimate=9.0, after=10.0, out=out):
        assert out.getvalue() == said  # below the threshold: silent


class _Rank:  # a communicator's rank (runtime.comm): what says which process reports
    def __init__(self, rank):
        self.rank = rank

    def Get_rank(self):
        return self.rank


def test_only_rank_0_reports(monkeypatch):
    from deto_lammps.runtime import comm

    monkeypatch.setattr(comm, "_world", _Rank(1))
    monkeypatch.setenv("PMI_RANK", "0")  # the launcher's environment says nothing about the rank
    monkeypatch.setattr(progress, "_is_rank0", None)  # the answer is read once per process
    out = io.StringIO()
    with phase("work", after=0.0, every=0.02, estimate=100.0, announce="big", out=out):
        time.sleep(0.1)
    say("a note", out=out)
    assert out.getvalue() == ""
    monkeypatch.setattr(comm, "_world", _Rank(0))
    monkeypatch.setattr(progress, "_is_rank0", None)
    say("a note", out=out)
    assert out.getvalue() == "deto: a note\n"


def test_nested_phases_prefix_their_reports_and_the_outer_one_stays_quiet_meanwhile():
    out = Stamped()
    with phase("outer", after=0.05, every=0.1, out=out):
        with phase("inner", after=0.0, every=0.03, out=out):
            wait_for_reports(out, "deto: outer: inner in progress", 3)
            say("a note", out=out)
    lines = [line for _, line in out.lines]
    inner = [line for line in lines if line.startswith("deto: outer: inner in progress")]
    assert len(inner) >= 3, lines
    assert "deto: outer: a note" not in lines and "deto: outer: inner: a note" in lines
    # while the inner phase reports, the outer one does not repeat it
    assert sum(line.startswith("deto: outer in progress") for line in lines) <= 1, lines
    assert lines[-1].startswith("deto: outer took ") and lines[-2].startswith("deto: outer: inner took ")


def test_a_minimisation_inside_a_phase_is_named_after_it(tmp_path):
    """The 0-1 evaluation's minimiser reports say that they are the 0-1 evaluation's."""
    model = resolve_model(beam_case(40, 15, force=-1.0))
    engine = LammpsEngine(model, ftol=1e-9, log=tmp_path / "lammps.log", predictor=None)  # FIRE from rest: long
    out = io.StringIO()
    try:
        engine.session.command("thermo 100")
        engine.session.progress_options = {"after": 0.0, "every": 0.02, "out": out}
        with phase("0-1 evaluation", after=100.0, out=out):
            engine.solve(model.bond_stiffness(np.full(model.lattice.n_particles, 0.6)))
    finally:
        engine.close()
    lines = lines_of(out)
    assert lines and all(line.startswith("deto: 0-1 evaluation: equilibrium in progress: minimiser step ")
                         for line in lines), lines


def test_the_watcher_reports_during_a_factorisation(monkeypatch):
    """SuperLU releases the GIL: the watcher thread reports while ``factorize`` runs (it could
    only print after it returned otherwise). 2D, 19,917 unknowns: ~0.2 s here."""
    model = resolve_model(beam_case(125, 80))
    predictor = NewtonPredictor(model)
    lattice = model.lattice
    e = lattice.bond_vectors / lattice.diameter
    blocks = model.k0 * 0.36 * np.einsum("mi,mj->mij", e, e)
    matrix = predictor.assembler.matrix(blocks)
    out = Stamped()
    monkeypatch.setattr("sys.stderr", out)
    monkeypatch.setattr(progress, "PROGRESS_AFTER", 0.0)
    monkeypatch.setattr(progress, "PROGRESS_EVERY", 0.01)
    t0 = time.perf_counter()
    factorize(matrix)
    t1 = time.perf_counter()
    n = f"{matrix.shape[0]:,}"
    during = [t for t, line in out.lines if re.fullmatch(f"deto: factorising the tangent of {n} unknowns in progress, "
                                                         r"\d+ s", line)]
    assert out.lines[0][1] == f"deto: factorising the tangent of {n} unknowns (about 0 s)"
    assert len([t for t in during if t < t1 - 0.01]) >= 2, (t1 - t0, out.lines)


def test_the_factorisation_cost_model():
    assert factorisation_seconds(402837, 2) == pytest.approx(16.0)
    assert 100 < factorisation_seconds(2 * 999600, 2) < 200  # the 1e6-particle beam's
    assert factorisation_seconds(2.9e5, 2) == pytest.approx(10, rel=0.05)  # the threshold, 2D
    assert factorisation_seconds(3.5e4, 3) == pytest.approx(10, rel=0.05)  # and 3D


def test_estimates_read_as_people_read_them():
    assert [duration(s) for s in (40, 151, 1233, 7631, 125160)] == ["40 s", "2.5 min", "21 min", "2.1 h", "35 h"]


def test_a_run_reports_each_phase(tmp_path, capsys, monkeypatch):
    """With the thresholds at 0 every phase of a run reports: the set-up's parts, the predictor's
    factorisations (announced with their estimate), the 0-1 evaluation and the final dumps."""
    monkeypatch.setattr(progress, "PROGRESS_AFTER", 0.0)
    monkeypatch.setattr(progress, "PROGRESS_EVERY", 0.5)
    case = tmp_path / "p.toml"
    case.write_text(beam_toml(16, 6, name="p", optimizer={"max_iterations": 3}, output={"pictures": False}))
    assert main(["run", str(case), "--out", str(tmp_path / "p"), "--quiet"]) == 1
    # how long each phase took depends on the machine: "took 0 s" on an idle one, more under load
    err = re.sub(r"took \d+ s\b", "took 0 s", capsys.readouterr().err)
    err = re.sub(r"took up to \d+ s\b", "took up to 0 s", err)
    for line in ("deto: setup: building the lattice took 0 s",
                 "deto: setup: supports, loads and passive regions on 93 particles took 0 s",
                 "deto: setup: LAMMPS: writing the data file (93 atoms, 237 bonds) took 0 s",
                 "deto: setup: LAMMPS: reading the data file and the input took 0 s",
                 "deto: setup: the sparse pattern of the stiffness on 183 unknowns took 0 s",
                 "deto: setup: the run folder took 0 s",
                 "deto: design iteration 1: predictor: Newton steps: factorising the tangent of 183 unknowns (about 0 s)",
                 "deto: design iteration 1: predictor: Newton steps took 0 s",
                 "deto: 0-1 evaluation: the equilibrium of the 0-1 design, 93 particles (the run's equilibria took up "
                 "to 0 s)",
                 "deto: 0-1 evaluation took 0 s",
                 "deto: writing final.dump took 0 s",
                 "deto: writing final_01.dump took 0 s"):
        assert line in err.splitlines(), (line, err)
    assert "deto: setup took " in err and "design iteration 1 took" not in err  # its own line says its time
    assert "void in the 0-1 design" not in err  # three iterations put the load on solid particles


def test_defaults_keep_a_small_run_quiet(tmp_path, capsys):
    case = tmp_path / "q.toml"
    case.write_text(beam_toml(16, 6, name="q", optimizer={"max_iterations": 3}, output={"pictures": False}))
    assert main(["run", str(case), "--out", str(tmp_path / "q"), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert not [line for line in err.splitlines() if "took" in line or "in progress" in line], err


def test_the_0_1_design_of_a_uniform_design_says_its_load_is_on_void(tmp_path, capsys):
    """After one design iteration the design evaluated is the uniform start: particle order alone
    thresholds it, the bottom rows solid and the top ones with the load void, whose equilibrium
    is ~1e9 mm away (the Newton engine's c of it is ~1e9 J; LAMMPS's FIRE runs to its cap)."""
    case = tmp_path / "u.toml"
    case.write_text(beam_toml(16, 6, name="u", optimizer={"max_iterations": 1}, solver={"engine": "newton"},
                              output={"pictures": False}))
    assert main(["run", str(case), "--out", str(tmp_path / "u"), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert ("deto: 0-1 evaluation: the loaded particle is void in the 0-1 design (the design is uniform, as after "
            "one design iteration: particle order alone picked its solid particles)") in err, err
