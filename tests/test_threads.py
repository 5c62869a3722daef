"""The cores shared between MPI ranks (runtime/threads.py): one BLAS thread per core a rank has,
set before numpy loads, only where several ranks run and the user chose nothing."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from deto_lammps.runtime.threads import THREAD_VARIABLES, share_cores

MPIEXEC = Path(sys.executable).parent / "mpiexec"


def test_two_ranks_of_a_two_core_node_get_one_thread_each():
    env = {"PMI_SIZE": "2", "MPI_LOCALNRANKS": "2"}
    assert share_cores(env, cores=2) == 1
    assert all(env[name] == "1" for name in THREAD_VARIABLES)


def test_the_ranks_on_this_node_share_its_cores_not_the_world_s():
    env = {"PMI_SIZE": "64", "MPI_LOCALNRANKS": "4"}
    assert share_cores(env, cores=32) == 8


def test_slurm_s_cpus_per_task_is_what_a_rank_has():
    env = {"PMI_SIZE": "8", "SLURM_NTASKS_PER_NODE": "8", "SLURM_CPUS_PER_TASK": "3"}
    assert share_cores(env, cores=3) == 3


@pytest.mark.parametrize("env", [{}, {"PMI_SIZE": "1"}, {"PMI_SIZE": "2", "OMP_NUM_THREADS": "2"},
                                 {"PMI_SIZE": "2", "OPENBLAS_NUM_THREADS": "4"}],
                         ids=["serial", "one-rank", "user-omp", "user-openblas"])
def test_one_rank_or_a_user_s_choice_is_left_alone(env):
    before = dict(env)
    assert share_cores(env, cores=2) is None
    assert env == before


@pytest.mark.skipif(not MPIEXEC.exists(), reason="the lammps[mpi] wheel's mpiexec is not in this environment")
def test_deto_under_mpiexec_sets_them_before_numpy_loads(tmp_path):
    # Each rank writes its own file: mpiexec forwards the ranks' stdout in chunks that may interleave
    # within a line ("probeprobe 0 1\n 0 1" was seen in CI).
    probe = ("import os, sys; from deto_lammps.runtime import threads; threads.share_cores(); "
             f"open(os.path.join({str(tmp_path)!r}, 'rank' + os.environ['PMI_RANK']), 'w').write("
             "f\"{int('numpy' in sys.modules)} {os.environ.get('OPENBLAS_NUM_THREADS')}\")")
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES}
    done = subprocess.run([str(MPIEXEC), "-n", "2", sys.executable, "-c", probe], capture_output=True, text=True,
                          env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    cores = len(os.sched_getaffinity(0))
    seen = {path.name: path.read_text().split() for path in sorted(tmp_path.glob("rank*"))}
    assert seen == {f"rank{rank}": ["0", str(max(1, cores // 2))] for rank in range(2)}, done.stdout
