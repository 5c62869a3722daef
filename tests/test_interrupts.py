"""Every way a run is stopped leaves a folder that resumes: real signals to real processes."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import beam_toml

from deto_lammps.io.checkpoints import load_checkpoint
from deto_lammps.io.dumps import read_dump
from deto_lammps.io.history import read_history

DETO = [sys.executable, "-m", "deto_lammps.cli"]
MPIEXEC = Path(sys.executable).parent / "mpiexec"
# slow enough to be interrupted mid-run (~30 ms an iteration), short enough for CI
# slow on purpose (a tight tolerance, FIRE alone): the signals must arrive while it runs
CASE = beam_toml(36, 12, force=-1.0, name="sig", optimizer={"max_iterations": 40},
                 solver={"ftol": 1e-6, "predictor": False},
                 output={"pictures": False, "checkpoint_every": 1000, "dump_every": 0})


def _default_sigint():
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # a background job of a non-interactive shell ignores it


def start(args, **kw):
    return subprocess.Popen(DETO + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint, **kw)


def wait_for_iteration(proc, n):
    for line in proc.stdout:
        if line.startswith("it") and int(line.split()[1]) >= n:
            return
    raise AssertionError(f"the run ended before iteration {n}: {proc.stderr.read()[-2000:]}")


def wait_until_caught(proc, signum, timeout=120.0):
    """Until ``proc`` has a handler for ``signum`` (Linux: the SigCgt mask of /proc/PID/status):
    from then on the signal cannot kill it, however slowly the interpreter started."""
    mask = 1 << (signum - 1)
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        try:
            status = Path(f"/proc/{proc.pid}/status").read_text()
        except FileNotFoundError:  # it ended meanwhile
            break
        caught = next(line for line in status.splitlines() if line.startswith("SigCgt:"))
        if int(caught.split()[1], 16) & mask:
            return
        time.sleep(0.001)
    raise AssertionError(f"PID {proc.pid} never caught {signal.Signals(signum).name}")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The same case run without interruption."""
    root = tmp_path_factory.mktemp("ref")
    (root / "sig.toml").write_text(CASE)
    done = subprocess.run(DETO + ["run", str(root / "sig.toml"), "--out", str(root / "run"), "--quiet"],
                          capture_output=True, text=True)
    # 40 iterations do not converge this 36 x 12 beam: the run ends at its cap, exit 1, no error
    summary = json.loads((root / "run" / "summary.json").read_text())
    assert (done.returncode, summary["status"], summary["error"]) == (1, "max_iterations", None), done.stderr
    return root / "run", done.returncode


def check_interrupted(folder: Path, proc, err: str, signum: int, immediate: bool):
    assert proc.returncode == 128 + signum, err
    assert "Traceback" not in err
    name = signal.Signals(signum).name
    # an immediate stop that arrives between two equilibria is honoured at the iteration's end
    assert (f"stopped by {name} at once" in err and immediate) or f"stopped by {name} at the end" in err
    assert f"deto run --resume {folder}" in err
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["interrupted_by"] == signal.Signals(signum).name
    checkpoint = load_checkpoint(folder)
    history = read_history(folder / "history.csv")
    assert checkpoint["iteration"] == int(history["iteration"][-1]) == len(checkpoint["history"])
    assert not (folder / ".deto.lock").exists()


def resume_matches(folder: Path, reference):
    ref_dir, ref_code = reference
    done = subprocess.run(DETO + ["run", "--resume", str(folder), "--quiet"], capture_output=True, text=True)
    assert done.returncode == ref_code, done.stderr
    a, b = read_dump(folder / "final.dump")[1], read_dump(ref_dir / "final.dump")[1]
    assert np.array_equal(a["chi"], b["chi"]) and np.array_equal(a["x"], b["x"])  # bit for bit, one process
    np.testing.assert_array_equal(read_history(folder / "history.csv")["c"], read_history(ref_dir / "history.csv")["c"])


@pytest.mark.parametrize("signum,count,immediate", [
    (signal.SIGINT, 1, False),     # Ctrl-C: the iteration under way is finished
    pytest.param(signal.SIGINT, 2, True, marks=pytest.mark.slow),  # Ctrl-C twice: at once
    (signal.SIGTERM, 1, True),     # scancel, the time limit: at once
    pytest.param(signal.SIGUSR1, 1, False, marks=pytest.mark.slow),  # #SBATCH --signal=USR1@...: ahead of the limit
])
def test_signal_leaves_a_folder_that_resumes_bit_for_bit(tmp_path, reference, signum, count, immediate):
    (tmp_path / "sig.toml").write_text(CASE)
    folder = tmp_path / "run"
    proc = start(["run", str(tmp_path / "sig.toml"), "--out", str(folder)])
    wait_for_iteration(proc, 5)
    for _ in range(count):
        proc.send_signal(signum)
        time.sleep(0.02)
    _, err = proc.communicate(timeout=120)  # only against a hang: the run obeyed if it stopped short of its cap
    check_interrupted(folder, proc, err, signum, immediate)
    assert load_checkpoint(folder)["iteration"] < 40
    resume_matches(folder, reference)


@pytest.mark.slow
def test_second_process_on_a_folder_is_refused_and_a_stale_lock_taken_over(tmp_path):
    (tmp_path / "sig.toml").write_text(CASE.replace("max_iterations = 40", "max_iterations = 400"))
    folder = tmp_path / "run"
    first = start(["run", str(tmp_path / "sig.toml"), "--out", str(folder)])
    wait_for_iteration(first, 2)
    first.send_signal(signal.SIGSTOP)  # alive and holding the folder, however long the next two take to start
    second = subprocess.run(DETO + ["run", "--resume", str(folder)], capture_output=True, text=True)
    assert second.returncode == 2
    assert f"is in use by PID {first.pid} on " in second.stderr and "since" in second.stderr
    again = subprocess.run(DETO + ["run", str(tmp_path / "sig.toml"), "--out", str(folder), "--overwrite"],
                           capture_output=True, text=True)
    assert again.returncode == 2 and "is in use by" in again.stderr  # --overwrite does not beat a live run
    first.send_signal(signal.SIGINT)  # pending while stopped, acted on as it continues
    first.send_signal(signal.SIGCONT)
    first.communicate(timeout=120)
    # a crash: SIGKILL leaves the lock behind; the next run takes it over with a note
    stopped_at = load_checkpoint(folder)["iteration"]
    crash = start(["run", "--resume", str(folder)])
    wait_for_iteration(crash, stopped_at + 2)
    crash.kill()
    crash.communicate()
    assert json.loads((folder / ".deto.lock").read_text())["pid"] == crash.pid
    done = subprocess.run(DETO + ["run", "--resume", str(folder), "--quiet"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr  # with a cap of 400 iterations this beam converges
    summary = json.loads((folder / "summary.json").read_text())
    assert (summary["status"], summary["error"]) == ("converged", None) and summary["iterations"] < 400
    assert f"took over the lock of PID {crash.pid}" in done.stderr
    assert not (folder / ".deto.lock").exists()


def test_output_that_cannot_be_written_names_the_file_and_keeps_the_checkpoint(tmp_path, reference):
    case = CASE.replace("dump_every = 0", "dump_every = 5").replace("checkpoint_every = 1000", "checkpoint_every = 3")
    (tmp_path / "sig.toml").write_text(case)
    folder = tmp_path / "run"
    (folder / "dumps").mkdir(parents=True)
    # the dump of iteration 10 goes to a full disk (its temporary file is /dev/full)
    os.symlink("/dev/full", folder / "dumps" / ".iter_000010.dump.tmp")
    done = subprocess.run(DETO + ["run", str(tmp_path / "sig.toml"), "--out", str(folder), "--quiet", "--overwrite"],
                          capture_output=True, text=True)
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    assert "cannot write" in done.stderr and "dumps/iter_000010.dump:" in done.stderr
    assert "No space left on device" in done.stderr
    checkpoint = load_checkpoint(folder)  # whole, from iteration 9
    assert checkpoint["iteration"] == 9
    assert not (folder / "dumps" / ".iter_000010.dump.tmp").exists()  # no half-written file left
    resumed = subprocess.run(DETO + ["run", "--resume", str(folder), "--quiet"], capture_output=True, text=True)
    assert resumed.returncode == reference[1], resumed.stderr
    ref = read_dump(reference[0] / "final.dump")[1]["chi"]
    assert np.array_equal(read_dump(folder / "final.dump")[1]["chi"], ref)


@pytest.mark.skipif(not MPIEXEC.exists(), reason="the lammps[mpi] wheel's mpiexec is not in this environment")
@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_to_mpiexec_stops_every_rank(tmp_path, signum):
    (tmp_path / "sig.toml").write_text(CASE)
    folder = tmp_path / "run"
    proc = subprocess.Popen([str(MPIEXEC), "-n", "2"] + DETO + ["run", str(tmp_path / "sig.toml"), "--out",
                                                                 str(folder)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    wait_for_iteration(proc, 5)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)  # no rank may hang in a collective
    assert proc.returncode == 128 + signum, err
    assert err.count("deto run --resume") == 1  # rank 0 speaks
    checkpoint = load_checkpoint(folder)
    assert checkpoint["iteration"] == int(read_history(folder / "history.csv")["iteration"][-1])
    done = subprocess.run([str(MPIEXEC), "-n", "2"] + DETO + ["run", "--resume", str(folder), "--quiet"],
                          capture_output=True, text=True, timeout=1800, env={**os.environ, "OMP_NUM_THREADS": "1"})
    # (the timeout only guards against a hang: on 2 cores shared with other jobs this resume took over 600 s)
    assert done.returncode == 1, done.stderr  # resumed to the cap of 40 iterations, as the serial reference
    summary = json.loads((folder / "summary.json").read_text())
    assert (summary["status"], summary["iterations"], summary["error"]) == ("max_iterations", 40, None)


def _rows_written(history) -> int:
    """The rows of a history.csv a run is writing: a header alone reads as no columns, and a row
    caught half written as none yet."""
    try:
        return len(read_history(history).get("iteration", ()))
    except (ValueError, TypeError):
        return 0


@pytest.mark.slow
def test_interrupted_sweep_continues_with_the_same_command(tmp_path):
    (tmp_path / "base.toml").write_text(CASE)
    (tmp_path / "s.toml").write_text('case = "base.toml"\n[grid]\n"optimizer.f" = [0.5, 0.55, 0.6]\n')
    out = tmp_path / "out"
    proc = start(["sweep", str(tmp_path / "s.toml"), "--out", str(out), "--workers", "2"])
    deadline = time.time() + 600  # only against a hang
    while time.time() < deadline:  # wait until a case is well under way
        rows = [_rows_written(h) for h in out.glob("*/history.csv")]
        if rows and max(rows) >= 5:
            break
        time.sleep(0.2)
    else:
        raise AssertionError("no case of the sweep reached 5 iterations")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert "the same command continues the sweep" in err
    stopped = [d for d in out.iterdir() if (d / "checkpoint.npz").exists()]
    assert stopped, "a running case must leave a checkpoint"
    assert not list(out.glob("*/.deto.lock"))
    again = subprocess.run(DETO + ["sweep", str(tmp_path / "s.toml"), "--out", str(out), "--workers", "2"],
                           capture_output=True, text=True, timeout=600)
    assert again.returncode == 1, again.stderr  # every point ends at its cap of 40 iterations
    rows = (out / "results.csv").read_text().splitlines()
    assert len(rows) == 4 and all(",max_iterations," in r for r in rows[1:]), rows


def test_a_warning_signal_before_the_run_listens_is_kept(tmp_path):
    """SIGUSR1 while Python still imports LAMMPS and builds the model (a batch system's early
    warning) must not kill the process: the run starts, stops after its first design iteration
    and leaves a resumable folder."""
    (tmp_path / "sig.toml").write_text(CASE)
    folder = tmp_path / "run"
    proc = start(["run", str(tmp_path / "sig.toml"), "--out", str(folder), "--quiet"])
    wait_until_caught(proc, signal.SIGUSR1)  # held, first thing the process does: before the imports
    assert not folder.exists()  # the run's own signal handling is not set up yet
    proc.send_signal(signal.SIGUSR1)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGUSR1, err
    assert "stopped by SIGUSR1 at the end of a design iteration" in err
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["iterations"] <= 1
