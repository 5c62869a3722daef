"""Whether a 0-1 design keeps its function: summary.json's ``zero_one`` (kept, warning) and the
warning at the end of ``deto run`` when the 0-1 design keeps less than 0.8 of the continuous
design's objective, with what to change (projection with beta continuation)."""

from __future__ import annotations

import json

import pytest
import tomli_w
from conftest import beam_dict
from test_objectives import inverter

from deto_lammps.cli import main
from deto_lammps.optim.zero_one import KEPT_AT_LEAST, zero_one_kept
from deto_lammps.setup.case import case_from_dict

MMA = {"method": "mma", "move": 0.1, "tol": 1e-2}


def beam_deflection(nelx=20, nely=8, **optimizer):
    """A beam whose load point's deflection (negative) is maximised: made small, the goal drives
    the value towards 0."""
    return beam_dict(nelx, nely, solver={"engine": "newton"},
                     optimizer={"method": "mma", "f": 0.5, "max_iterations": 80, **optimizer},
                     objective={"kind": "displacement", "select": "top-middle", "direction": "y", "goal": "maximize"})


def test_kept_is_below_one_when_the_0_1_design_does_less_whichever_the_goal():
    mechanism = case_from_dict(inverter())  # minimised, negative: away from 0
    assert zero_one_kept(mechanism, -0.0142, -0.0022)["kept"] == pytest.approx(0.0022 / 0.0142)
    assert zero_one_kept(mechanism, -0.0142, -0.0284)["kept"] == pytest.approx(2.0)
    assert zero_one_kept(mechanism, -0.0142, 0.0071)["kept"] == pytest.approx(-0.5)  # moves the wrong way
    stiff = case_from_dict(beam_deflection())  # maximised, negative: towards 0
    assert zero_one_kept(stiff, -0.25, -1.0)["kept"] == pytest.approx(0.25)
    assert zero_one_kept(stiff, -0.25, -0.2)["kept"] == pytest.approx(1.25)


def test_no_kept_for_compliance_or_a_missing_value():
    compliance = case_from_dict(beam_dict())
    assert zero_one_kept(compliance, 0.1, 10.0) is None
    mechanism = case_from_dict(inverter())
    assert zero_one_kept(mechanism, -0.0142, None) is None
    assert zero_one_kept(mechanism, None, -0.0022) is None
    assert zero_one_kept(mechanism, 0.0, -0.0022) is None
    assert zero_one_kept(mechanism, -0.0142, float("nan")) is None


def test_the_warning_names_the_ratio_and_what_to_change():
    plain = zero_one_kept(case_from_dict(inverter()), -0.0142, -0.0022)
    assert "keeps 0.15 of the continuous design's displacement" in plain["warning"]
    assert "-0.0022 against -0.0142 mm" in plain["warning"]
    for key in ('optimizer.filter = "density"', "optimizer.projection = true", "optimizer.beta_every",
                "optimizer.beta_max"):
        assert key in plain["warning"]
    projected = zero_one_kept(case_from_dict(inverter(optimizer={"filter": "density", "projection": True})),
                              -0.0142, -0.0022)
    assert "raise optimizer.beta_max (now 32" in projected["warning"]
    assert "optimizer.projection = true" not in projected["warning"]
    projected_case = case_from_dict(inverter(optimizer={"filter": "density", "projection": True}))
    below = zero_one_kept(projected_case, -0.0142, -0.0022, beta=16.0)
    at_max = zero_one_kept(projected_case, -0.0142, -0.0022, beta=32.0)
    assert "raise optimizer.beta_max (now 32" in below["warning"]
    assert "raise optimizer.beta_max" not in at_max["warning"]  # it is there already
    assert "ended at optimizer.beta_max = 32" in at_max["warning"] and "solver.accuracy" in at_max["warning"]
    assert zero_one_kept(case_from_dict(inverter()), -0.0142, -0.0142 * KEPT_AT_LEAST)["warning"] is None


def _run(tmp_path, data, capsys):
    case = tmp_path / "case.toml"
    case.write_text(tomli_w.dumps(data))
    out = tmp_path / "run"
    status = main(["run", str(case), "--out", str(out), "--quiet", "--set", "output.pictures=false"])
    return status, json.loads((out / "summary.json").read_text()), capsys.readouterr().err


def test_a_mechanism_whose_0_1_design_loses_its_hinges_warns(tmp_path, capsys):
    """The 12 x 6 inverter without projection: its 0-1 design cuts the grey hinges and its output
    all but vanishes (measured: kept ~1e-8)."""
    status, summary, err = _run(tmp_path, inverter(optimizer={**MMA, "max_iterations": 100}), capsys)
    assert status == 0
    zero_one = summary["zero_one"]
    assert zero_one["kept"] < 0.1
    assert zero_one["kept"] == pytest.approx(summary["objective"]["value_01"] / summary["objective"]["value"])
    line = next(line for line in err.splitlines() if line.startswith("deto: warning: the 0-1 design keeps"))
    assert line == f"deto: warning: {zero_one['warning']}"
    assert "optimizer.projection = true" in line


def test_a_design_whose_0_1_design_keeps_its_objective_does_not_warn(tmp_path, capsys):
    """The 20 x 8 beam's deflection, made small: its 0-1 design is stiffer still (measured: kept 1.29)."""
    status, summary, err = _run(tmp_path, beam_deflection(), capsys)
    assert status == 0
    assert summary["zero_one"]["kept"] >= KEPT_AT_LEAST and summary["zero_one"]["warning"] is None
    assert "the 0-1 design keeps" not in err


def test_a_compliance_run_has_no_zero_one_entry(tmp_path, capsys):
    status, summary, err = _run(tmp_path, beam_dict(12, 5, solver={"engine": "newton"},
                                                    optimizer={"max_iterations": 5}), capsys)
    assert summary["c_01"] is not None and summary["zero_one"] is None
    assert "the 0-1 design keeps" not in err
