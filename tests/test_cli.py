"""End to end through the command line: a short run, its outputs, and bad input."""

import csv
import json
import subprocess
import sys
import tomllib
import warnings
from pathlib import Path

import ase.io
import MDAnalysis as mda
import numpy as np
import pytest
from conftest import beam_toml

from deto_lammps.cli import main

ROOT = Path(__file__).resolve().parents[1]

SMALL = beam_toml(16, 6, name="small", optimizer={"max_iterations": 25}, output={"dump_every": 10})


@pytest.fixture
def small_case(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text(SMALL)
    return path


def test_short_run_writes_every_output(small_case, tmp_path, capsys):
    out = tmp_path / "run"
    status = main(["run", str(small_case), "--out", str(out)])
    assert status == 1  # 25 iterations do not converge this beam: the run ends at its cap
    progress = capsys.readouterr().out
    assert progress.count("\nit ") >= 10

    with open(out / "history.csv") as fh:
        rows = list(csv.DictReader(fh))
    for key in ("iteration", "c", "strain_energy", "external_work", "volume_fraction", "max_change",
                "minimizer_iterations", "seconds"):
        assert key in rows[0]
    c = np.array([float(r["c"]) for r in rows])
    assert np.all(np.diff(c[:8]) < 0), c[:8]  # the first designs improve monotonically
    np.testing.assert_allclose([float(r["volume_fraction"]) for r in rows], 0.6, atol=1e-9)
    w, u = (np.array([float(r[k]) for r in rows]) for k in ("external_work", "strain_energy"))
    np.testing.assert_allclose(c, w - u, rtol=1e-8)  # the columns are consistent (c = W - U by definition)

    summary = json.loads((out / "summary.json").read_text())
    assert (summary["status"], summary["converged"], summary["error"]) == ("max_iterations", False, None)
    for key in ("case", "n_particles", "n_bonds", "iterations", "converged", "c", "volume_fraction", "wall_seconds"):
        assert key in summary
    assert summary["n_particles"] == 16 * 3 + 15 * 3
    assert summary["iterations"] == len(rows)
    assert summary["resolved_case"]["optimizer"]["f"] == 0.6
    assert summary["c"] == pytest.approx(float(rows[-1]["c"]), rel=1e-9)

    resolved = tomllib.loads((out / "case.toml").read_text())
    assert resolved["solver"]["min_style"] == "fire" and resolved["geometry"]["nelx"] == 16

    final = ase.io.read(out / "final.dump", format="lammps-dump-text")
    assert len(final) == summary["n_particles"]
    assert sorted(p.name for p in (out / "dumps").glob("*.dump")) == [
        "iter_000001.dump", "iter_000010.dump", "iter_000020.dump"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u = mda.Universe(str(out / "model.data"), str(out / "final.dump"), format="LAMMPSDUMP",
                         atom_style="id resid type x y z")
    assert len(u.bonds) == summary["n_bonds"]


def test_history_obeys_clapeyron_up_to_geometric_nonlinearity(tmp_path):
    """W = 2U at the equilibrium of a linear structure (Clapeyron). Geometric nonlinearity makes
    W / 2U - 1 grow linearly with the load: measured 2.7e-4 at 0.01 kN and 2.8e-2 at 1 kN on this
    beam, so below 1e-3 at 0.01 kN and, at 100x the load, 30x to 300x larger."""
    deviation = {}
    for force in (-0.01, -1.0):
        case = tmp_path / f"c{force}.toml"
        case.write_text(beam_toml(16, 6, force=force, name="clapeyron", optimizer={"max_iterations": 5},
                                  output={"pictures": False, "dump_every": 0}))
        main(["run", str(case), "--out", str(tmp_path / f"r{force}"), "--quiet"])
        with open(tmp_path / f"r{force}" / "history.csv") as fh:
            rows = list(csv.DictReader(fh))
        w, u = (np.array([float(r[k]) for r in rows]) for k in ("external_work", "strain_energy"))
        deviation[force] = float(np.abs(w / (2 * u) - 1).max())
    assert deviation[-0.01] < 1e-3, deviation
    assert 30 < deviation[-1.0] / deviation[-0.01] < 300, deviation


def test_set_overrides_and_refuses_to_overwrite(small_case, tmp_path):
    out = tmp_path / "o"
    args = ["run", str(small_case), "--out", str(out), "--quiet", "--set", "optimizer.f=0.5",
            "--set", "optimizer.max_iterations=3", "--set", "loads.0.force=[0.0, -0.5]"]
    main(args)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["resolved_case"]["optimizer"]["f"] == 0.5
    assert summary["resolved_case"]["loads"][0]["force"] == [0.0, -0.5]
    assert summary["iterations"] == 3
    assert main(args) == 2
    assert main(args + ["--overwrite"]) == 1  # replaced by a run of 3 iterations, again at its cap
    assert json.loads((out / "summary.json").read_text())["iterations"] == 3


BAD = [
    ({"material": {"k0": 100.0, "foo": 1}}, "material.foo", "unknown key"),
    ({"material": {"k0": "stiff"}}, "material.k0", "number"),
    ({"material": {"p": 0.5}}, "material.p", "greater than or equal to 1"),
    ({"optimizer": {"f": 1.5}}, "optimizer.f", "less than 1"),
    ({"optimizer": {"rmin": "of"}}, "optimizer.rmin", "'off'"),
    ({"solver": {"min_style": "sd"}}, "solver.min_style", "'fire' or 'cg'"),
    ({"supports": [{"select": "bottom-left", "fix": "xy"}, {"select": "bottom-right", "fix": "z"}]},
     "supports[1].fix", "'x', 'y' or 'xy'"),
    ({"loads": [{"box": [100.0, 200.0, 0.0, 1.0], "force": [0.0, -1.0]}]}, "loads[0].box", "selects no particle"),
    ({"supports": [{"select": "bottom-left", "fix": "x"}, {"select": "bottom-right", "fix": "y"}]},
     "supports", "rigid body"),
    ({"loads": [{"select": "top-middle", "force": [0.0, 0.0]}]}, "loads[0]", "non-zero"),
]


@pytest.mark.parametrize("change,key,allowed", BAD)
def test_bad_case_exits_2_naming_the_key(tmp_path, capsys, change, key, allowed):
    path = tmp_path / "bad.toml"
    path.write_text(beam_toml(16, 6, **change))
    out = tmp_path / "never"
    assert main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert key in err and allowed in err, err
    assert not out.exists()


def test_malformed_toml_exits_2(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("[geometry\nnelx = 3\n")
    assert main(["run", str(path), "--out", str(tmp_path / "never")]) == 2
    assert "not valid TOML" in capsys.readouterr().err


def test_bad_override_exits_2(small_case, capsys):
    assert main(["check", str(small_case), "--set", "optimizer.chi_min=2"]) == 2
    assert "optimizer.chi_min" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:  # no '=': argparse says the form, as for any malformed argument
        main(["check", str(small_case), "--set", "nonsense"])
    assert stop.value.code == 2
    assert "--set takes KEY=VALUE" in capsys.readouterr().err


def test_console_script_help():
    result = subprocess.run([sys.executable, "-m", "deto_lammps.cli", "run", "--help"], capture_output=True, text=True)
    assert result.returncode == 0 and "--set" in result.stdout


@pytest.mark.parametrize("name", sorted(p.name for p in (ROOT / "cases").glob("*.toml")))
def test_shipped_cases_are_valid(name, tmp_path):
    assert main(["check", str(ROOT / "cases" / name), "--picture", str(tmp_path / "scene.png")]) == 0
    assert (tmp_path / "scene.png").stat().st_size > 10_000


def test_readme_commands_are_what_ci_runs():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    test_command = readme.split("Run the tests")[1].split("```bash\n")[1].split("\n")[0]
    assert test_command in ci


@pytest.mark.parametrize("overrides,message", [
    # without the predictor, whose Newton steps would leave FIRE nothing to fail at
    (["solver.dt=0.1", "solver.max_iterations=3000", "solver.predictor=false"], "solver.dt = 'auto'"),
    (["solver.max_iterations=40", "solver.predictor=false"], "time step halved twice"),
])
def test_minimiser_failure_stops_with_the_setting_to_change(small_case, tmp_path, capsys, overrides, message):
    args = ["run", str(small_case), "--out", str(tmp_path / "r"), "--quiet"]
    for o in overrides:
        args += ["--set", o]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "LAMMPS fire stopped" in err and message in err and "solver.max_iterations" in err
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["status"] == "failed" and message in summary["error"]
    assert "NaN" not in (tmp_path / "r" / "summary.json").read_text()


def test_plot_command_redraws_the_pictures(small_case, tmp_path, capsys):
    out = tmp_path / "r"
    main(["run", str(small_case), "--out", str(out), "--quiet", "--set", "optimizer.max_iterations=3",
          "--set", "output.pictures=false"])
    assert not (out / "design.png").exists()
    assert main(["plot", str(out)]) == 0
    printed = capsys.readouterr().out
    for name in ("design.png", "convergence.png", "design_01.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and name in printed
    assert main(["plot", str(tmp_path / "nothing")]) == 2


def test_lammps_group_limit_is_the_lammps_engines_alone(tmp_path, capsys):
    """29 distinct load vectors need more than LAMMPS' 32 groups in 2D (28 left for loads): the
    LAMMPS engine refuses the case naming the limit, the Newton engine runs it."""
    import tomli_w
    from conftest import beam_dict

    data = beam_dict(40, 6, name="many", optimizer={"max_iterations": 1}, output={"pictures": False})
    data["loads"] = [{"at": [1.0 + i, 4.33], "force": [0.0, -0.01 * (i + 1)]} for i in range(29)]
    case = tmp_path / "many.toml"
    case.write_text(tomli_w.dumps(data))
    assert main(["run", str(case), "--out", str(tmp_path / "l"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "29 different force vectors" in err and "at most 28" in err and "solver.engine = 'newton'" in err
    assert main(["run", str(case), "--out", str(tmp_path / "n"), "--quiet", "--set", "solver.engine='newton'"]) == 1


def test_the_cli_main_stays_a_function_after_a_command_ran(capsys):
    """deto_lammps.cli.main is the function after a first call too: its dispatcher module is not
    called main (importing a submodule sets the package attribute of its name)."""
    import deto_lammps.cli

    assert deto_lammps.cli.main(["schema"]) == 0
    assert callable(deto_lammps.cli.main) and deto_lammps.cli.main(["schema"]) == 0
    from deto_lammps.cli import main as again

    assert again is deto_lammps.cli.main
