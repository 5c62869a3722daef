"""A run leaves a checkpoint whenever its design iterations end; a resume of a finished run
changes nothing, and one stopped during its 0-1 evaluation finishes it."""

import hashlib
import json
import signal

import numpy as np
import pytest
from conftest import beam_toml

import deto_lammps.optim.observers.zero_one as zero_one_step
import deto_lammps.optim.run as run_module
from deto_lammps.cli import main
from deto_lammps.io.checkpoints import load_checkpoint
from deto_lammps.io.dumps import read_dump
from deto_lammps.io.history import read_history
from deto_lammps.solvers import EquilibriumError

# converges in 21 design iterations (~0.5 s); checkpoints far apart, so that only the end writes one
CASE = beam_toml(12, 5, name="beam", optimizer={"damping": 0.3, "max_iterations": 100},
                 output={"pictures": False, "checkpoint_every": 1000, "dump_every": 0})


def hashes(folder):
    return {p.relative_to(folder): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def summary(folder):
    return json.loads((folder / "summary.json").read_text())


@pytest.fixture
def case(tmp_path):
    path = tmp_path / "beam.toml"
    path.write_text(CASE)
    return str(path)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The beam run to 12 design iterations without interruption (with its pictures)."""
    root = tmp_path_factory.mktemp("reference")
    (root / "beam.toml").write_text(CASE)
    assert main(["run", str(root / "beam.toml"), "--out", str(root / "run"), "--quiet",
                 "--set", "optimizer.max_iterations=12", "--set", "output.pictures=true"]) == 1
    return root / "run"


def same_run(folder, ref):
    np.testing.assert_array_equal(read_history(folder / "history.csv")["c"], read_history(ref / "history.csv")["c"])
    for dump in ("final.dump", "final_01.dump"):
        a, b = read_dump(folder / dump)[1], read_dump(ref / dump)[1]
        assert np.array_equal(a["chi"], b["chi"]) and np.array_equal(a["x"], b["x"]), dump
    sa, sb = summary(folder), summary(ref)
    for key in ("status", "iterations", "c", "c_01", "volume_fraction", "volume_fraction_01", "max_bond_strain",
                "constraints", "load_cases", "objective"):
        assert sa.get(key) == sb.get(key), key


@pytest.mark.parametrize("cap,code", [(12, 1), (100, 0)])  # at its cap; converged (21 iterations)
def test_resume_of_a_finished_run_changes_nothing(tmp_path, case, capsys, cap, code):
    out = tmp_path / "run"
    # checkpoint_every = cap: the periodic checkpoint falls on the run's last iteration
    args = ["--quiet", "--set", f"optimizer.max_iterations={cap}", "--set", "output.pictures=true"]
    assert main(["run", case, "--out", str(out), *args, "--set", f"output.checkpoint_every={min(cap, 21)}"]) == code
    before = hashes(out)
    capsys.readouterr()
    assert main(["run", "--resume", str(out), "--quiet"]) == 0  # nothing to do, and nothing went wrong
    assert hashes(out) == before
    err = capsys.readouterr().err
    iterations = summary(out)["iterations"]
    assert f"deto: {out} holds a finished run ({summary(out)['status']}, {iterations} iterations); nothing to resume" \
        in err
    assert main(["run", "--resume", str(out), "--quiet", "--set", f"optimizer.max_iterations={iterations}"]) == 0
    assert hashes(out) == before


def test_a_run_capped_before_its_first_checkpoint_resumes_with_a_higher_cap(tmp_path, case, reference):
    out = tmp_path / "run"
    assert main(["run", case, "--out", str(out), "--quiet", "--set", "optimizer.max_iterations=4"]) == 1
    assert load_checkpoint(out)["iteration"] == 4
    assert main(["run", "--resume", str(out), "--quiet", "--set", "optimizer.max_iterations=12"]) == 1
    same_run(out, reference)


def test_a_failed_design_iteration_leaves_a_checkpoint_of_the_one_before(tmp_path, case, reference, monkeypatch):
    out = tmp_path / "run"
    real = run_module.design_iteration
    calls = []

    def fails_on_the_seventh(*args):
        calls.append(1)
        if len(calls) == 7:
            raise EquilibriumError("no equilibrium (a test)")
        return real(*args)

    monkeypatch.setattr(run_module, "design_iteration", fails_on_the_seventh)
    assert main(["run", case, "--out", str(out), "--quiet", "--set", "optimizer.max_iterations=12"]) == 1
    assert summary(out)["status"] == "failed" and load_checkpoint(out)["iteration"] == 6
    monkeypatch.setattr(run_module, "design_iteration", real)
    assert main(["run", "--resume", str(out), "--quiet"]) == 1  # tries iteration 7 again
    same_run(out, reference)


@pytest.mark.parametrize("signals", [[signal.SIGTERM], [signal.SIGINT, signal.SIGINT]])
def test_a_stop_during_the_0_1_evaluation_is_a_stop_that_a_resume_finishes(tmp_path, case, reference, capsys,
                                                                            monkeypatch, signals):
    out = tmp_path / "run"
    real = zero_one_step.evaluate_all

    def stopped(problem, engines, chi):  # the stop arrives as the 0-1 evaluation starts
        for signum in signals:
            engines[0].stops.request(signum)
        return real(problem, engines, chi)

    monkeypatch.setattr(zero_one_step, "evaluate_all", stopped)
    args = ["--quiet", "--set", "optimizer.max_iterations=12", "--set", "output.pictures=true"]
    assert main(["run", case, "--out", str(out), *args]) == 128 + signals[0]
    err = capsys.readouterr().err
    name = signal.Signals(signals[0]).name
    assert f"stopped by {name} during the 0-1 evaluation" in err and f"deto run --resume {out}" in err
    assert not (out / "final_01.dump").exists() and not (out / "design_01.png").exists()
    assert summary(out)["status"] == "interrupted" and summary(out)["error_01"] is None
    assert load_checkpoint(out)["iteration"] == 12

    monkeypatch.setattr(zero_one_step, "evaluate_all", real)
    assert main(["run", "--resume", str(out), "--quiet"]) == 1
    same_run(out, reference)
    assert (out / "design_01.png").exists()


def test_an_mma_run_with_passive_particles_resumes(tmp_path):
    """MMA's state holds one value per design particle, not per particle: a checkpoint of a case
    with a passive region was refused as corrupt, so such a run could never be continued."""
    text = beam_toml(12, 5, name="holed", optimizer={"method": "mma", "max_iterations": 3},
                     output={"pictures": False, "zero_one": False, "dump_every": 0})
    text += '\n[[passive]]\ncircle = [5.0, 2.0, 1.2]\nvalue = "void"\n'
    (tmp_path / "holed.toml").write_text(text)
    out = tmp_path / "run"
    assert main(["run", str(tmp_path / "holed.toml"), "--out", str(out), "--quiet"]) == 1
    assert main(["run", "--resume", str(out), "--quiet", "--set", "optimizer.max_iterations=5"]) == 1
    assert summary(out)["iterations"] == 5


def test_continue_with_a_higher_cap_continues_a_capped_run(tmp_path, case, reference):
    """--continue --set optimizer.max_iterations=N on a run that ended at its cap resumes it (as
    --resume does), instead of reporting it finished or refusing it as another case."""
    out = tmp_path / "run"
    assert main(["run", case, "--out", str(out), "--quiet", "--set", "optimizer.max_iterations=4"]) == 1
    assert main(["run", case, "--out", str(out), "--quiet", "--continue",
                 "--set", "optimizer.max_iterations=4"]) == 1  # finished at that cap: nothing to do
    assert summary(out)["iterations"] == 4
    assert main(["run", case, "--out", str(out), "--quiet", "--continue",
                 "--set", "optimizer.max_iterations=12"]) == 1
    same_run(out, reference)


def test_a_summary_older_than_the_checkpoint_is_no_end(tmp_path, case):
    """A resume cut off (SIGKILL) after it passed the iteration its folder's summary.json reports
    leaves that summary behind: the folder is resumable, not finished, for --continue and sweeps."""
    from deto_lammps.io.rundir import folder_state

    first, longer = tmp_path / "first", tmp_path / "longer"
    assert main(["run", case, "--out", str(first), "--quiet", "--set", "optimizer.max_iterations=4"]) == 1
    assert main(["run", case, "--out", str(longer), "--quiet", "--set", "optimizer.max_iterations=6"]) == 1
    assert folder_state(first)[0] == "finished"
    (first / "checkpoint.npz").write_bytes((longer / "checkpoint.npz").read_bytes())  # as a cut-off resume leaves it
    assert folder_state(first)[0] == "resumable"
