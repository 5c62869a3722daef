"""deto curve: load-displacement curves, their area, stiffness, strength and where they end."""

import json

import numpy as np
import pytest
import tomli_w
from test_displacement_control import cantilever

from deto_lammps.apps.curves import initial_stiffness, trace
from deto_lammps.cli import main
from deto_lammps.setup.case import case_from_dict
from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers.exact import NewtonEngine


def chain(n, law, a, control, to=1.0):
    """``n`` particles in a row (n - 1 bonds in series), y held everywhere, the left end held in x;
    the right end pulled by a dead load (kN) or an imposed displacement (mm) along x."""
    right = {"box": [n - 1.0, n, -1.0, 1.0]}
    supports = [{"box": [-1.0, n + 1.0, -1.0, 1.0], "fix": "y"}, {"box": [0.0, 0.6, -1.0, 1.0], "fix": "xy"}]
    data = {"geometry": {"nelx": n, "nely": 1}, "material": {"law": law, "a": a}, "supports": supports}
    if control == "force":
        data["loads"] = [dict(right, force=[to, 0.0])]
    else:
        supports.insert(1, dict(right, fix="xy", displacement=[to, 0.0]))
    return resolve_model(case_from_dict(data))


@pytest.mark.parametrize("law", ["harmonic", "tanh", "exp-tension-soft"])
@pytest.mark.parametrize("control", ["displacement", "force"])
def test_area_under_the_curve_is_the_stored_energy(rng, control, law):
    """Work done along the path = U_tot at its end (conservative bonds): the abscissa and ordinate
    are work-conjugate in both control modes."""
    model = resolve_model(cantilever(control, 10, 5, d=-0.6, force=-0.3, law=law, a=10.0))
    chi = rng.uniform(0.5, 1.0, model.lattice.n_particles)
    to = 0.6 if control == "displacement" else 0.3
    curve = trace(NewtonEngine(model), model, chi, to, 60)
    assert curve.ended is None
    x = np.array([r["displacement"] for r in curve.rows])
    y = np.array([r["reaction"] for r in curve.rows])
    work = float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)))
    assert work == pytest.approx(curve.rows[-1]["strain_energy"], rel=1e-3)
    assert curve.rows[-1]["displacement"] == pytest.approx(to if control == "displacement" else x[-1])


def test_initial_stiffness_is_the_slope_at_zero(rng):
    model = resolve_model(cantilever("displacement", 10, 5, d=-0.1, law="tanh", a=10.0))
    chi = rng.uniform(0.5, 1.0, model.lattice.n_particles)
    tiny = trace(NewtonEngine(model), model, chi, 1e-5, 1)
    secant = tiny.rows[1]["reaction"] / tiny.rows[1]["displacement"]
    assert initial_stiffness(model, model.bond_stiffness(chi)) == pytest.approx(secant, rel=1e-5)


def test_force_control_ends_at_the_limit_load_of_a_tanh_chain():
    """A tanh chain carries at most k/a: the curve ends, with a message, within a step below it."""
    model = chain(6, "tanh", 40.0, "force", to=3.0)
    chi = np.full(model.lattice.n_particles, 0.6)
    k = model.k0 * 0.6**4
    curve = trace(NewtonEngine(model), model, chi, 3.0, 20)
    assert curve.ended is not None and "limit point" in curve.ended
    last = curve.rows[-1]["reaction"]
    assert k / 40.0 - 3.0 / 20 <= last <= k / 40.0


def test_displacement_control_passes_the_peak_of_a_morse_bond():
    """One morse bond: F = k/(4a) at its peak, then softening; under displacement control the
    curve goes through the peak and down, and reports the peak as the strength."""
    a = 10.0
    model = chain(2, "morse", a, "displacement", to=3.0 / a)
    chi = np.full(model.lattice.n_particles, 0.6)
    k = model.k0 * 0.6**4
    curve = trace(NewtonEngine(model), model, chi, 3.0 / a, 60)
    assert curve.ended is None
    s = curve.summary()
    assert s["peak_reaction"] == pytest.approx(k / (4 * a), rel=2e-3)
    assert s["displacement_at_peak"] == pytest.approx(np.log(2) / a, abs=3.0 / a / 60)
    assert not s["peak_is_last_point"] and s["last_reaction"] < 0.9 * s["peak_reaction"]


def test_deto_curve_of_a_run_and_of_its_01_design(tmp_path, capsys):
    data = cantilever("displacement", 12, 5, d=-0.1, optimizer={"max_iterations": 15, "damping": 0.3},
                      output={"pictures": False}).to_dict()
    case = tmp_path / "cant.toml"
    case.write_text(tomli_w.dumps(data))
    run = tmp_path / "run"
    main(["run", str(case), "--out", str(run), "--quiet"])
    assert main(["curve", str(run), "--steps", "5", "--to", "0.5", "--quiet",
                 "--set", "material.law=tanh", "--set", "material.a=10"]) == 0
    assert main(["curve", str(run), "--design", "01", "--steps", "4", "--quiet"]) == 0
    for folder, steps in ((run / "curve", 5), (run / "curve_01", 4)):
        summary = json.loads((folder / "curve.json").read_text())
        assert summary["steps"] == steps and summary["control"] == "displacement"
        assert (folder / "curve.png").exists()
        rows = (folder / "curve.csv").read_text().splitlines()
        assert rows[0].startswith("step,scale,displacement,reaction") and len(rows) == steps + 2
    assert json.loads((run / "curve" / "curve.json").read_text())["law"].startswith("tanh")
    assert main(["curve", str(case), "--steps", "2", "--quiet", "--out", str(tmp_path / "uniform")]) == 0
    assert json.loads((tmp_path / "uniform" / "curve.json").read_text())["design"] == "uniform"
    capsys.readouterr()
    assert main(["curve", str(run), "--design", "7"]) == 2
    assert main(["curve", str(run), "--steps", "0"]) == 2
    assert main(["curve", str(run), "--to", "-1"]) == 2
    assert main(["curve", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert "--design '7'" in err and "--steps 0" in err and "--to -1" in err
