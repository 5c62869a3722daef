"""convergence.png: the objective the run optimises, in its unit, and each constraint against its limit."""

import json
from pathlib import Path

import numpy as np
import pytest

from deto_lammps.cli import main
from deto_lammps.io.history import read_history
from deto_lammps.io.pictures import convergence_figure, plot_convergence

ROOT = Path(__file__).resolve().parents[1]


def _limit_lines(ax) -> list[float]:
    """The y of the horizontal lines of an axis (axhline: constant y across the axis)."""
    return [float(line.get_ydata()[0]) for line in ax.get_lines()
            if len(set(np.atleast_1d(line.get_ydata()).tolist())) == 1 and tuple(line.get_xdata()) == (0, 1)]


@pytest.fixture(scope="module")
def inverter_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("inverter") / "run"
    status = main(["run", str(ROOT / "cases" / "inverter.toml"), "--out", str(out), "--quiet",
                   "--set", "geometry.nelx=20", "--set", "geometry.nely=10", "--set", "optimizer.max_iterations=4"])
    assert status == 1  # 4 iterations do not converge it
    return out


def test_an_inverter_plots_its_output_displacement_and_the_volume_against_its_limit(inverter_run):
    history = read_history(inverter_run / "history.csv")
    summary = json.loads((inverter_run / "summary.json").read_text())
    fig = convergence_figure(history, summary)
    objective_ax, volume_ax = fig.axes
    assert objective_ax.get_ylabel() == "output displacement u_x (mm)"
    np.testing.assert_array_equal(objective_ax.get_lines()[0].get_ydata(), history["objective"])
    assert "c" not in [line.get_label() for line in objective_ax.get_lines()]
    assert " mm after 4 iterations" in objective_ax.get_title()
    assert volume_ax.get_ylabel() == "volume fraction"
    np.testing.assert_array_equal(volume_ax.get_lines()[0].get_ydata(), history["constraint_0"])
    assert _limit_lines(volume_ax) == [pytest.approx(0.3)]
    assert (inverter_run / "convergence.png").stat().st_size > 0


def test_plot_convergence_reads_the_goals_beside_the_history(inverter_run, tmp_path, monkeypatch):
    seen = {}
    import deto_lammps.io.pictures as pictures

    real = pictures.convergence_figure
    monkeypatch.setattr(pictures, "convergence_figure", lambda h, goals, title: seen.setdefault("fig", real(h, goals, title)))
    plot_convergence(inverter_run / "history.csv", tmp_path / "c.png")
    assert seen["fig"].axes[0].get_ylabel() == "output displacement u_x (mm)"


def _history(**columns):
    n = 5
    base = {"iteration": np.arange(1.0, n + 1), "c": np.linspace(2.0, 1.0, n), "volume_fraction": np.full(n, 0.4)}
    return base | {k: np.asarray(v, dtype=float) for k, v in columns.items()}


def test_minimum_volume_plots_the_volume_fraction_and_its_compliance_limit():
    goals = {"objective": {"kind": "volume", "goal": "minimize", "unit": "1"},
             "constraints": [{"kind": "compliance", "limit": 1.5, "unit": "J"}]}
    fig = convergence_figure(_history(objective=[0.5, 0.45, 0.42, 0.41, 0.4], constraint_0=[1.0, 1.2, 1.4, 1.5, 1.5]),
                             goals)
    assert [ax.get_ylabel() for ax in fig.axes] == ["volume fraction", "c (J)"]
    assert _limit_lines(fig.axes[1]) == [1.5]


def test_the_papers_problem_plots_c_in_J_and_the_volume_against_f():
    goals = {"objective": {"kind": "compliance", "unit": "J"}, "constraints": [{"kind": "volume", "limit": 0.4}]}
    fig = convergence_figure(_history(), goals)
    c_ax, volume_ax = fig.axes
    assert c_ax.get_ylabel() == "c = U* (J)" and volume_ax.get_ylabel() == "volume fraction"
    assert _limit_lines(volume_ax) == [0.4]
