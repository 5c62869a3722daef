"""This process's MPI rank and the job's number of ranks, read from the launcher's environment
(mpiexec's, SLURM's): known before MPI, LAMMPS or mpi4py is loaded, and without loading them."""

from __future__ import annotations

import os


def world_rank() -> int:
    """MPI rank of this process (0 when not under mpiexec), without importing mpi4py."""
    for var in ("PMI_RANK", "OMPI_COMM_WORLD_RANK", "PMIX_RANK", "MPI_LOCALRANKID"):
        if var in os.environ:
            return int(os.environ[var])
    return 0


def world_size() -> int:
    """Number of MPI ranks of this job (1 when not under mpiexec)."""
    for var in ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "PMIX_SIZE", "MPI_LOCALNRANKS"):
        if var in os.environ:
            return int(os.environ[var])
    return 1
