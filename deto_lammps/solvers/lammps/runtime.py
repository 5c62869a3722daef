"""Start LAMMPS from Python without the user knowing about MPI: on the process's communicator
(``runtime.comm``, which also preloads the wheel's libmpi), and end MPI where every rank arrives.
"""

from __future__ import annotations

import os
import sys

from deto_lammps.runtime.comm import MPI4PY_MISSING, Serial, preload_mpi, world

_library = None  # the ctypes handle of the first LAMMPS library loaded, for finalize_mpi


def new_lammps(log: str | os.PathLike | None = None, screen: bool = False, comm=None):
    """A fresh LAMMPS instance on ``comm`` (``runtime.comm``; default its ``world()``); ``log`` a
    file path or None for no log file (the engine has checked the version first:
    ``build.check_supported``). Raises RuntimeError where LAMMPS runs on more ranks than ``comm``
    holds (several ranks launched without mpi4py)."""
    comm = comm if comm is not None else world()
    preload_mpi()
    from lammps import lammps

    global _library
    args = ["-nocite", "-log", str(log) if log else "none"]
    if not screen:
        args += ["-screen", "none"]
    lmp = lammps(cmdargs=args) if isinstance(comm, Serial) else lammps(cmdargs=args, comm=comm)
    _library = _library or lmp.lib
    ranks = lmp.extract_setting("world_size")
    if ranks is not None and ranks != comm.Get_size():
        lmp.close()
        raise RuntimeError(f"LAMMPS runs on {ranks} MPI ranks but this process's communicator has "
                           f"{comm.Get_size()}: " + MPI4PY_MISSING)
    return lmp


def finalize_mpi() -> None:
    """End MPI on this rank: collective, so call it only where every rank arrives (a run's
    agreed end), after the last LAMMPS instance is closed; no LAMMPS can start afterwards.

    Without it, MPICH's mpiexec kills the ranks still running as soon as one rank exits with a
    non-zero status (1 for a run that did not converge, 128 + N for a signal), so rank 0 could
    be killed while still writing its outputs by a rank that had nothing left to write."""
    if _library is None or world().Get_size() < 2 or not hasattr(_library, "lammps_mpi_finalize"):
        return
    petsc = sys.modules.get("petsc4py.PETSc")
    if petsc is not None and not petsc.Sys.isFinalized():  # its own end at exit would call MPI after MPI's
        petsc._finalize()
    _library.lammps_mpi_finalize()
