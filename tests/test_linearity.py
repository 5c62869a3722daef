"""The linearity check of a nonlinear law's run (summary.json's ``law_note``): how far its bonds
were from harmonic over the run, and whether harmonic would have given the same answer."""

import json

import numpy as np
import pytest
from conftest import beam_case, beam_toml

from deto_lammps.cli import main
from deto_lammps.mechanics.laws import LAW_NAMES, BondLaw
from deto_lammps.optim.linearity import FIRE_STEP_COST, THRESHOLD, cost_ratio, deviation
from deto_lammps.optim.run import optimize
from deto_lammps.setup.problem import build_problem

NONLINEAR = [name for name in LAW_NAMES if name != "harmonic"]

# |G'(x) - x| / |x| on the side of x = 0 where it is larger, to third order, by hand:
# tanh x / x = 1 - x^2/3 + 2x^4/15; (e^x - 1)/x = 1 + x/2 + x^2/6 + x^3/24 (the exponential laws
# on their stiffening side); sinh x / x = 1 + x^2/6 + x^4/120; morse at -x:
# (e^2x - e^x)/x = 1 + 3x/2 + 7x^2/6 + 5x^3/8.
SERIES = {
    "tanh": lambda x: x**2 / 3 - 2 * x**4 / 15,
    "exp-tension-soft": lambda x: x / 2 + x**2 / 6 + x**3 / 24,
    "exp-compression-soft": lambda x: x / 2 + x**2 / 6 + x**3 / 24,
    "sinh": lambda x: x**2 / 6 + x**4 / 120,
    "morse": lambda x: 3 * x / 2 + 7 * x**2 / 6 + 5 * x**3 / 8,
}


@pytest.mark.parametrize("name", NONLINEAR)
def test_deviation_is_the_taylor_series_of_the_tension(name):
    law = BondLaw(name, 40.0)  # a plays no part: the deviation is of x = a delta
    for x in (1e-4, 1e-3, 1e-2):
        assert deviation(law, x) == pytest.approx(SERIES[name](x), rel=1e-6)


def test_deviation_at_larger_x_and_its_edges():
    assert deviation(BondLaw("tanh", 3.0), 2.0) == pytest.approx(1 - np.tanh(2.0) / 2.0, rel=1e-12)
    assert deviation(BondLaw("exp-tension-soft", 3.0), 1.0) == pytest.approx(np.e - 2.0, rel=1e-12)
    assert deviation(BondLaw("sinh", 3.0), 1.0) == pytest.approx(np.sinh(1.0) - 1.0, rel=1e-12)
    assert deviation(BondLaw("morse", 3.0), 0.5) == pytest.approx((np.exp(1.0) - np.exp(0.5)) / 0.5 - 1, rel=1e-12)
    assert deviation(BondLaw("tanh", 3.0), 0.0) == 0.0
    assert deviation(BondLaw(), 5.0) == 0.0
    assert deviation(BondLaw("sinh", 3.0), 1000.0) == np.inf  # the law overflows there
    assert deviation(BondLaw("tanh", 3.0), 1e4) == pytest.approx(1 - 1e-4, rel=1e-9)


def test_cost_ratio_is_the_measured_fire_step_cost():
    plugin, own = FIRE_STEP_COST["plugin"], FIRE_STEP_COST["lammps"]
    assert cost_ratio(BondLaw("tanh", 1.0), "lammps") == pytest.approx(1.047 / 2.167)
    assert cost_ratio(BondLaw("morse", 1.0), "lammps", plugin=False) == pytest.approx(1 / 1.743)
    assert cost_ratio(BondLaw("sinh", 1.0), "lammps", plugin=False) == pytest.approx(1 / plugin["sinh"])
    assert own["harmonic"] == 1.0
    for name in NONLINEAR:  # every nonlinear law costs about twice harmonic per FIRE step
        assert 0.4 < cost_ratio(BondLaw(name, 1.0), "lammps") < 0.6
        assert 0.8 < cost_ratio(BondLaw(name, 1.0), "newton") <= 1.0


def _maxima(case):
    """An independent record of the largest |r - r0| over all bonds and between solid particles
    (chi >= half the largest), iteration by iteration."""
    bonds = build_problem(case).lattice.bonds
    seen, solid_seen = [], []

    def callback(row, chi, eq):
        solid = (chi[bonds[:, 0]] >= 0.5 * chi.max()) & (chi[bonds[:, 1]] >= 0.5 * chi.max())
        seen.append(np.abs(eq.elongation).max())
        solid_seen.append(np.abs(eq.elongation[solid]).max())

    return seen, solid_seen, callback


def test_tracked_maximum_is_that_of_every_iteration():
    case = beam_case(16, 6, material={"law": "exp-tension-soft", "a": 0.3}, solver={"engine": "newton"},
                     optimizer={"max_iterations": 8}, output={"progress": False, "zero_one": False})
    seen, solid_seen, callback = _maxima(case)
    note = optimize(case, callback=callback).law_note
    assert len(seen) == 8
    assert note["max_a_elongation"] == pytest.approx(0.3 * max(seen), rel=1e-12)
    assert note["max_a_elongation_solid"] == pytest.approx(0.3 * max(solid_seen), rel=1e-12)
    assert note["deviation"] == pytest.approx(deviation(BondLaw("exp-tension-soft", 0.3), 0.3 * max(seen)))
    # from the third design on, void bonds stretch more than solid ones
    assert max(seen[2:]) > max(solid_seen[2:])


def _run(tmp_path, capsys, law, a, name):
    case = tmp_path / f"{name}.toml"
    case.write_text(beam_toml(16, 6, name=name, material={"law": law, "a": a}, solver={"engine": "newton"},
                              optimizer={"max_iterations": 6}, output={"pictures": False}))
    out = tmp_path / name
    assert main(["run", str(case), "--out", str(out), "--quiet"]) == 1  # at its iteration cap
    return json.loads((out / "summary.json").read_text())["law_note"], capsys.readouterr().err


def test_a_run_that_stays_linear_gets_the_note(tmp_path, capsys):
    note, err = _run(tmp_path, capsys, "exp-tension-soft", 0.1, "linear_range")
    assert note["same_answer_as_harmonic"] is True
    assert note["law"] == "exp-tension-soft" and note["a"] == 0.1 and note["threshold"] == THRESHOLD
    # the most strained bond, 0.157 mm, has a void end (the solid ones: 0.05 mm); the deviation is ~ x/2
    assert note["max_a_elongation"] == pytest.approx(0.0157, abs=5e-4)
    assert note["deviation"] == pytest.approx(note["max_a_elongation"] / 2, rel=0.01)
    assert note["deviation"] < THRESHOLD
    assert note["cost_ratio"] == pytest.approx(cost_ratio(BondLaw("exp-tension-soft", 0.1), "newton"))
    line = [ln for ln in err.splitlines() if "would give the same answer" in ln]
    assert len(line) == 1
    assert f"a|r - r0| <= {note['max_a_elongation']:.3g}" in line[0]
    assert line[0].startswith("deto: material.law = 'exp-tension-soft' (a = 0.1 1/mm): ")
    assert f"{note['deviation']:.1e} in tension" in line[0] and note["cost_of"] == "equilibrium"
    fire = cost_ratio(BondLaw("exp-tension-soft", 0.1), "lammps")
    assert f"{note['cost_ratio']:.2f}x the time per equilibrium" in line[0] and f"({fire:.2f}x per FIRE step" in line[0]


def test_a_run_that_leaves_the_linear_range_gets_no_note(tmp_path, capsys):
    note, err = _run(tmp_path, capsys, "sinh", 30.0, "nonlinear_range")
    assert note["same_answer_as_harmonic"] is False
    assert note["max_a_elongation"] > 1.0  # sinh stiffens: no limit load however large a
    assert note["deviation"] == pytest.approx(np.sinh(note["max_a_elongation"]) / note["max_a_elongation"] - 1,
                                              rel=1e-9)
    assert note["deviation"] > THRESHOLD
    assert "same answer" not in err


def test_harmonic_runs_have_no_note(tmp_path, capsys):
    case = tmp_path / "h.toml"
    case.write_text(beam_toml(16, 6, name="h", solver={"engine": "newton"}, optimizer={"max_iterations": 3},
                              output={"pictures": False}))
    main(["run", str(case), "--out", str(tmp_path / "h"), "--quiet"])
    assert json.loads((tmp_path / "h" / "summary.json").read_text())["law_note"] is None
    assert "same answer" not in capsys.readouterr().err


def test_a_failed_run_is_not_the_harmonic_answer():
    # tanh bonds carry at most k/a: at a = 100 the uniform start has no equilibrium under 1 kN
    case = beam_case(16, 6, material={"law": "tanh", "a": 100.0}, solver={"engine": "newton"},
                     optimizer={"max_iterations": 3}, output={"progress": False})
    result = optimize(case)
    assert result.error and result.law_note["same_answer_as_harmonic"] is False


def test_the_maximum_survives_a_resume(tmp_path):
    def case(iterations, every):
        return beam_case(16, 6, material={"law": "exp-tension-soft", "a": 0.3}, solver={"engine": "newton"},
                         optimizer={"max_iterations": iterations},
                         output={"progress": False, "pictures": False, "checkpoint_every": every})

    full = optimize(case(8, 0), out=tmp_path / "full").law_note
    optimize(case(3, 3), out=tmp_path / "cut")
    seen, solid_seen, callback = _maxima(case(8, 0))
    resumed = optimize(case(8, 0), out=tmp_path / "cut", resume=True, callback=callback).law_note
    assert len(seen) == 5
    # iterations 4-8 alone strain less than the first three: only the checkpoint's maxima give the note
    assert 0.3 * max(seen) < 0.9 * full["max_a_elongation"]
    assert 0.3 * max(solid_seen) < 0.9 * full["max_a_elongation_solid"]
    assert resumed["max_a_elongation"] == full["max_a_elongation"]
    assert resumed["max_a_elongation_solid"] == full["max_a_elongation_solid"]
    summary = json.loads((tmp_path / "cut" / "summary.json").read_text())["law_note"]
    assert summary["max_a_elongation"] == full["max_a_elongation"]


def test_on_lammps_the_note_gives_the_fire_step_cost(tmp_path, capsys):
    case = tmp_path / "l.toml"
    case.write_text(beam_toml(16, 6, name="l", material={"law": "tanh", "a": 0.3}, optimizer={"max_iterations": 3},
                              output={"pictures": False}))
    main(["run", str(case), "--out", str(tmp_path / "l"), "--quiet"])
    summary = json.loads((tmp_path / "l" / "summary.json").read_text())
    note = summary["law_note"]
    assert summary["engine"] == "lammps" and note["same_answer_as_harmonic"] is True
    memory = summary["resolved_case"]["solver"]["bond_coefficients"] != "text"
    assert note["cost_of"] == "FIRE step" and note["cost_ratio"] == pytest.approx(
        cost_ratio(BondLaw("tanh", 0.3), "lammps", plugin=memory))
    assert f"{note['cost_ratio']:.2f}x the cost per FIRE step" in capsys.readouterr().err
