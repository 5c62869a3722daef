"""The node's cores shared out between the MPI ranks on it, before numpy loads its BLAS.

numpy's OpenBLAS starts one thread per core in every process, and SuperLU's dense kernels run
through it: ``mpiexec -n 2`` on a 2-core node would run 4 threads on 2 cores, and a design
iteration would take half as long again (docs/performance.md). A run on one rank keeps every
core for its BLAS.
"""

from __future__ import annotations

import os

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
LOCAL_RANKS = ("MPI_LOCALNRANKS", "OMPI_COMM_WORLD_LOCAL_SIZE", "PMI_LOCAL_SIZE", "SLURM_NTASKS_PER_NODE")
WORLD_RANKS = ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "PMIX_SIZE")


def _int(environ, names) -> int | None:
    for name in names:
        try:
            return int(environ[name])
        except (KeyError, ValueError):
            continue
    return None


def cores_available() -> int:
    """The cores this process may run on (its CPU affinity, e.g. what SLURM gave the job)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def share_cores(environ=os.environ, cores: int | None = None) -> int | None:
    """Under mpiexec or srun with several ranks, and none of THREAD_VARIABLES given: set them all
    to the cores a rank may use (``SLURM_CPUS_PER_TASK`` where SLURM says, else this process's
    cores over the ranks on its node, at least 1). Returns the number set, or None where nothing
    was changed (one rank, or the user chose)."""
    ranks = _int(environ, LOCAL_RANKS) or _int(environ, WORLD_RANKS) or 1
    if ranks < 2 or any(name in environ for name in THREAD_VARIABLES):
        return None
    per_rank = _int(environ, ("SLURM_CPUS_PER_TASK",)) or max(1, (cores or cores_available()) // ranks)
    for name in THREAD_VARIABLES:
        environ[name] = str(per_rank)
    return per_rank
