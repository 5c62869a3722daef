"""Start LAMMPS from Python without the user knowing about MPI.

The PyPI ``lammps`` wheel links against MPICH's ``libmpi.so.12``, which lives in the
environment's ``lib`` folder and is not on the loader path: ``lammps()`` fails with
``OSError: libmpi.so.12`` unless the library is preloaded with global symbols.
"""

from __future__ import annotations

import ctypes
import importlib.util
import os
import sys
from pathlib import Path

from deto_lammps.runtime.ranks import world_rank, world_size  # noqa: F401  (world_rank: named here by its callers)

_preloaded = False
_library = None  # the ctypes handle of the first LAMMPS library loaded, for finalize_mpi


def _candidate_libmpi() -> list[Path]:
    names = ("libmpi.so.12", "libmpi.so")
    roots = [Path(sys.prefix) / "lib", Path(sys.base_prefix) / "lib"]
    try:
        import mpich  # type: ignore[import-not-found]  # the wheel's MPI, if it is a package

        roots.insert(0, Path(mpich.__file__).parent / "lib")
    except ImportError:
        pass
    return [root / name for root in roots for name in names]


def _bundles_mpi() -> bool:
    """Whether the lammps wheel carries its own MPI library (the wheels before 2025 bundle MPICH
    in ``lammps.libs``): preloading another libmpi would then mix two MPIs in one process."""
    spec = importlib.util.find_spec("lammps")
    if spec is None or not spec.submodule_search_locations:
        return False
    bundled = Path(list(spec.submodule_search_locations)[0]).parent / "lammps.libs"
    return bundled.is_dir() and any(p.name.startswith(("libmpi", "libmpich")) for p in bundled.iterdir())


def _mpi4py_leaves_mpi_to_us() -> None:
    """The lammps module imports mpi4py's MPI whenever mpi4py is installed, and mpi4py by default
    ends MPI at the interpreter's exit. A rank that exits on an error of its own then waits in
    MPI_Finalize for ranks that are stuck in a LAMMPS collective, and the job hangs where mpiexec
    used to end it (seen: a 2-rank test ran into its 600 s timeout). MPI is ended by
    ``finalize_mpi`` alone, where every rank arrives; only the main thread calls MPI."""
    try:
        import mpi4py
    except ImportError:
        return
    mpi4py.rc.finalize = False
    mpi4py.rc.thread_level = "funneled"


def preload_mpi() -> None:
    """Load the wheel's libmpi with RTLD_GLOBAL once; harmless where LAMMPS has no MPI."""
    global _preloaded
    if _preloaded:
        return
    _preloaded = True
    _mpi4py_leaves_mpi_to_us()
    if _bundles_mpi():
        return
    for path in _candidate_libmpi():
        if path.exists():
            ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
            break


def new_lammps(log: str | os.PathLike | None = None, screen: bool = False):
    """A fresh LAMMPS instance; ``log`` a file path or None for no log file (the engine has
    checked the version first: ``build.check_supported``)."""
    preload_mpi()
    from lammps import lammps

    global _library
    args = ["-nocite", "-log", str(log) if log else "none"]
    if not screen:
        args += ["-screen", "none"]
    lmp = lammps(cmdargs=args)
    _library = _library or lmp.lib
    return lmp


MPI4PY_MISSING = ("the MPI ranks' collectives need mpi4py: pip install 'deto_lammps[mpi]' (with a lammps wheel "
                  "from 2025 on, or a site LAMMPS built with the MPI mpi4py loads)")


def mpi4py_installed() -> bool:
    return importlib.util.find_spec("mpi4py") is not None


def world_comm():
    """mpi4py's ``COMM_WORLD`` under mpiexec with more than one rank (the wheel's libmpi loaded
    first, as for LAMMPS, so that both use one MPI), else None: a serial run never imports
    mpi4py, so LAMMPS builds whose bundled MPI differs from the environment's run as before.
    Raises RuntimeError (MPI4PY_MISSING) on several ranks without mpi4py."""
    if world_size() < 2:
        return None
    if not mpi4py_installed():
        raise RuntimeError(MPI4PY_MISSING)
    preload_mpi()
    from mpi4py import MPI

    return MPI.COMM_WORLD


def finalize_mpi() -> None:
    """End MPI on this rank: collective, so call it only where every rank arrives (a run's
    agreed end), after the last LAMMPS instance is closed; no LAMMPS can start afterwards.

    Without it, MPICH's mpiexec kills the ranks still running as soon as one rank exits with a
    non-zero status (1 for a run that did not converge, 128 + N for a signal): rank 0, still
    writing its outputs, was killed by the rank that had nothing left to write."""
    if _library is None or world_size() < 2 or not hasattr(_library, "lammps_mpi_finalize"):
        return
    petsc = sys.modules.get("petsc4py.PETSc")
    if petsc is not None and not petsc.Sys.isFinalized():  # its own end at exit would call MPI after MPI's
        petsc._finalize()
    _library.lammps_mpi_finalize()
