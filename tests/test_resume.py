"""Checkpoints: a run killed with SIGKILL resumes to exactly the uninterrupted result."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from deto_lammps.cli import main
from deto_lammps.io.dumps import read_dump
from deto_lammps.io.history import read_history

QUICK = Path(__file__).resolve().parents[1] / "cases" / "quick.toml"
ARGS = ["--quiet", "--set", "output.pictures=false", "--set", "output.checkpoint_every=5"]


def _checkpoint_iteration(folder):
    try:
        with np.load(folder / "checkpoint.npz") as data:
            return int(data["iteration"])
    except (OSError, ValueError, KeyError, EOFError):
        return 0


@pytest.mark.versions
def test_sigkill_then_resume_gives_the_uninterrupted_design(tmp_path):
    full, cut = tmp_path / "full", tmp_path / "cut"
    assert main(["run", str(QUICK), "--out", str(full), *ARGS]) == 0

    proc = subprocess.Popen([sys.executable, "-m", "deto_lammps.cli", "run", str(QUICK), "--out", str(cut), *ARGS])
    deadline = time.time() + 120
    while _checkpoint_iteration(cut) < 30 and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, "the run finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (cut / "summary.json").exists()

    assert main(["run", str(cut), "--out", str(tmp_path / "x"), *ARGS]) == 2  # not a case file
    assert main(["run", "--resume", str(cut), "--set", "optimizer.f=0.5"]) == 2  # may not change the case
    assert main(["run", str(QUICK), "--out", str(cut), *ARGS]) == 2  # refuses to overwrite
    assert main(["run", "--resume", str(cut), "--quiet"]) == 0

    a, b = read_dump(cut / "final.dump")[1], read_dump(full / "final.dump")[1]
    np.testing.assert_array_equal(a["chi"], b["chi"])
    np.testing.assert_array_equal(a["x"], b["x"])
    ha, hb = read_history(cut / "history.csv"), read_history(full / "history.csv")
    np.testing.assert_array_equal(ha["iteration"], np.arange(1, len(hb["iteration"]) + 1))
    np.testing.assert_array_equal(ha["c"], hb["c"])
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (cut, full))
    assert sa["iterations"] == sb["iterations"] and sa["c"] == sb["c"] and sa["c_01"] == sb["c_01"]


def test_resume_can_raise_the_iteration_cap(tmp_path):
    out = tmp_path / "r"
    assert main(["run", str(QUICK), "--out", str(out), *ARGS, "--set", "optimizer.max_iterations=12"]) == 1
    assert json.loads((out / "summary.json").read_text())["status"] == "max_iterations"
    assert main(["run", "--resume", str(out), "--quiet", "--set", "optimizer.max_iterations=20"]) == 1
    assert json.loads((out / "summary.json").read_text())["iterations"] == 20


def test_resume_without_checkpoint_is_refused(tmp_path, capsys):
    assert main(["run", "--resume", str(tmp_path)]) == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_resume_with_the_exact_engines(tmp_path):
    for engine in ("linear", "newton"):
        out = tmp_path / engine
        args = [*ARGS, "--set", f"solver.engine={engine}"]
        assert main(["run", str(QUICK), "--out", str(out), *args, "--set", "optimizer.max_iterations=12"]) == 1
        assert main(["run", "--resume", str(out), "--quiet", "--set", "optimizer.max_iterations=15"]) == 1
        assert json.loads((out / "summary.json").read_text())["iterations"] == 15


@pytest.mark.versions
def test_resume_makes_the_same_predictor_decisions(tmp_path):
    """The predictor decides from the start and the design alone: a run stopped at its cap in the
    early iterations (where it predicts) and resumed gives the uninterrupted run bit for bit."""
    args = [*ARGS, "--set", "output.checkpoint_every=1"]
    full, cut = tmp_path / "full", tmp_path / "cut"
    assert main(["run", str(QUICK), "--out", str(full), *args, "--set", "optimizer.max_iterations=8"]) == 1
    assert main(["run", str(QUICK), "--out", str(cut), *args, "--set", "optimizer.max_iterations=3"]) == 1
    assert main(["run", "--resume", str(cut), "--quiet", "--set", "optimizer.max_iterations=8"]) == 1
    ha, hb = read_history(cut / "history.csv"), read_history(full / "history.csv")
    np.testing.assert_array_equal(ha["c"], hb["c"])
    np.testing.assert_array_equal(ha["minimizer_iterations"], hb["minimizer_iterations"])
    # the predictor acted after the resume: FIRE alone needs 400-900 steps per iteration here
    assert np.all(ha["minimizer_iterations"][3:] <= 2)
