"""On a real (single-node) SLURM: the documented batch recipe (docs/guides/mpi-and-clusters.md), scancel, a time limit, a sweep.

Needs a running SLURM (``bash .ci/slurm.sh`` starts one as root on Debian; CI does); skipped,
with the reason, where ``sinfo`` does not answer.
"""

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import beam_toml

from deto_lammps.io.checkpoints import load_checkpoint
from deto_lammps.io.history import read_history

ROOT = Path(__file__).resolve().parents[1]
VENV = Path(sys.executable).parent


def _slurm_up() -> str | None:
    if not shutil.which("sbatch"):
        return "no SLURM here (sbatch not found); bash .ci/slurm.sh starts a single-node one"
    done = subprocess.run(["sinfo", "-h", "-o", "%T"], capture_output=True, text=True)
    if done.returncode != 0 or not re.search(r"idle|mix|alloc", done.stdout):
        return f"SLURM does not answer (sinfo: {done.stderr.strip() or done.stdout.strip()})"
    return None


pytestmark = [pytest.mark.skipif(_slurm_up() is not None, reason=_slurm_up() or ""), pytest.mark.slow]

# No test here depends on how fast the machine is. The runs never converge (tol = 1e-9: on this
# beam max |dchi| stays above 3.7e-3 through 300 iterations, measured), so a run ends at its cap
# (300: the test stops it at 8, or 1,000,000) or by a signal; a job's time limit is lowered by the
# test once the run is under way; jobs that must run on get an hour, so that their USR1@300
# warning cannot come while the test watches them.
OUTPUT = {"pictures": False, "checkpoint_every": 1000, "dump_every": 0}
SLOW = beam_toml(36, 12, force=-1.0, name="job", optimizer={"max_iterations": 300, "tol": 1e-9},
                 solver={"ftol": 1e-6}, output=OUTPUT)
ENDLESS = beam_toml(36, 12, force=-1.0, name="job", optimizer={"max_iterations": 1_000_000, "tol": 1e-9},
                    solver={"ftol": 1e-6}, output=OUTPUT)
HOUR = "#SBATCH --time=01:00:00\n"


def readme_recipe(case: Path, out: Path, ntasks: int = 2, extra: str = "") -> str:
    """The batch script of the MPI and clusters guide, with this venv, this case and folder, and ``extra`` directives."""
    text = (ROOT / "docs" / "guides" / "mpi-and-clusters.md").read_text()
    script = text.split("SLURM, one MPI case (`sbatch case.sh`):\n\n```bash\n")[1].split("```")[0]
    script = script.replace("$HOME/deto_lammps/.venv/bin/activate", str(VENV / "activate"))
    script = script.replace("cases/simply_supported.toml", str(case)).replace("runs/ss", str(out))
    script = re.sub(r"#SBATCH --ntasks=\d+", f"#SBATCH --ntasks={ntasks}", script)
    script = re.sub(r"#SBATCH --mem=\S+\n", "#SBATCH --mem=2G\n", script)
    script = script.replace("#SBATCH --time=04:00:00\n", extra or "#SBATCH --time=00:10:00\n")
    return script


def sbatch(script: str, folder: Path) -> str:
    path = folder / "job.sh"
    path.write_text(script)
    done = subprocess.run(["sbatch", "--parsable", "-o", str(folder / "slurm-%j.out"), str(path)],
                          capture_output=True, text=True, cwd=folder)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip().split(";")[0]


def job_state(job: str) -> str:
    done = subprocess.run(["sacct", "-n", "-X", "-j", job, "-o", "State"], capture_output=True, text=True)
    state = done.stdout.split()[0] if done.stdout.split() else ""
    if state:
        return state
    done = subprocess.run(["squeue", "-h", "-j", job, "-o", "%T"], capture_output=True, text=True)
    return done.stdout.strip() or "GONE"


def wait_gone(job: str, timeout: float = 300) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if subprocess.run(["squeue", "-h", "-j", job], capture_output=True, text=True).stdout.strip() == "":
            return
        time.sleep(1)
    subprocess.run(["scancel", job])
    raise AssertionError(f"job {job} still in the queue after {timeout} s")


def wait_rows(history: Path, n: int, timeout: float = 600) -> None:
    """Wait until ``history`` holds ``n`` design iterations (``timeout`` only guards against a hang)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        if history.exists() and history.stat().st_size and len(history.read_text().splitlines()) > n:
            return
        time.sleep(0.1)
    raise AssertionError(f"{history} did not reach {n} rows")


def run_seconds(job: str) -> int:
    """How long the job has been running (``scontrol show job``'s RunTime, [days-]hh:mm:ss)."""
    text = subprocess.run(["scontrol", "show", "job", "-o", job], capture_output=True, text=True).stdout
    days, _, clock = re.search(r"RunTime=(\S+)", text).group(1).rpartition("-")
    hours, minutes, seconds = (int(v) for v in clock.split(":"))
    return ((int(days or 0) * 24 + hours) * 60 + minutes) * 60 + seconds


def test_scancel_then_resubmitted_recipe_continues(tmp_path):
    case, out = tmp_path / "job.toml", tmp_path / "run"
    case.write_text(SLOW)
    job = sbatch(readme_recipe(case, out, extra=HOUR), tmp_path)
    wait_rows(out / "history.csv", 8)
    subprocess.run(["scancel", "--full", "--signal=TERM", job], check=True)
    wait_gone(job)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["interrupted_by"] == "SIGTERM"
    stopped = load_checkpoint(out)["iteration"]
    assert stopped == int(read_history(out / "history.csv")["iteration"][-1]) >= 8
    log = (tmp_path / f"slurm-{job}.out").read_text()
    assert "Traceback" not in log and "continue with: deto run --resume" in log
    again = sbatch(readme_recipe(case, out, extra=HOUR), tmp_path)  # the same script, resubmitted
    wait_gone(again, 1800)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "max_iterations", summary
    history = read_history(out / "history.csv")
    assert list(history["iteration"]) == list(range(1, 301))
    third = sbatch(readme_recipe(case, out, extra=HOUR), tmp_path)
    wait_gone(third)
    assert "holds a finished run" in (tmp_path / f"slurm-{third}.out").read_text()


def test_time_limit_with_a_warning_signal_leaves_a_resumable_folder(tmp_path):
    """A time limit that arrives while the run is under way: once it has made 3 iterations the
    test lowers the job's limit to 1-2 minutes ahead (scontrol update TimeLimit), so SLURM sends
    the USR1 warning 50 s ahead (or up to a minute earlier) and SIGTERM at the limit. The run ends
    its iteration on USR1 (or, on SIGTERM, keeps its last finished one) and checkpoints; the
    resubmitted script continues from it. The run cannot end by itself, so however fast or slow
    its iterations are, the outcome is the same."""
    case, out = tmp_path / "job.toml", tmp_path / "run"
    case.write_text(ENDLESS)
    job = sbatch(readme_recipe(case, out, extra="#SBATCH --time=00:30:00\n").replace("USR1@300", "USR1@50"), tmp_path)
    wait_rows(out / "history.csv", 3)
    limit = run_seconds(job) // 60 + 2
    subprocess.run(["scontrol", "update", f"JobId={job}", f"TimeLimit={limit}"], check=True)
    wait_gone(job, 600)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["interrupted_by"] in ("SIGUSR1", "SIGTERM"), summary
    stopped = int(read_history(out / "history.csv")["iteration"][-1])
    assert load_checkpoint(out)["iteration"] == stopped >= 3
    assert "Traceback" not in (tmp_path / f"slurm-{job}.out").read_text()
    again = sbatch(readme_recipe(case, out, extra=HOUR), tmp_path)
    wait_rows(out / "history.csv", stopped + 1)
    subprocess.run(["scancel", again])
    wait_gone(again)
    history = read_history(out / "history.csv")
    assert list(history["iteration"]) == list(range(1, len(history["iteration"]) + 1)), "continued, not restarted"


def test_sweep_on_slurm_workers(tmp_path):
    (tmp_path / "base.toml").write_text(beam_toml(16, 6, name="b", optimizer={"max_iterations": 20},
                                                  output={"pictures": False}))
    (tmp_path / "s.toml").write_text(
        'case = "base.toml"\n[grid]\n"optimizer.f" = [0.5, 0.6]\n'
        '[cluster]\nkind = "slurm"\njobs = 1\ncores = 2\nmemory = "2GB"\nwalltime = "00:10:00"\n'
        f'job_script_prologue = ["export OMP_NUM_THREADS=1", "source {VENV / "activate"}"]\n')
    done = subprocess.run([sys.executable, "-m", "deto_lammps.cli", "sweep", str(tmp_path / "s.toml"), "--out",
                           str(tmp_path / "out")], capture_output=True, text=True, timeout=600, cwd=tmp_path,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 1, done.stderr[-3000:]  # 20 iterations converge neither point: exit 1
    rows = (tmp_path / "out" / "results.csv").read_text().splitlines()
    assert len(rows) == 3 and all(",max_iterations," in r for r in rows[1:]), rows
