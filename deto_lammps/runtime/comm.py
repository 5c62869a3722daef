"""The one communicator of a process: every rank, reduction and agreement of a run goes through it.

``world()`` creates it once (the CLI calls it first) and every part is handed it: LAMMPS
(``lammps(comm=...)``), PETSc (``petsc4py.init(comm=...)``), the predictor's row layout and the
optimisation loop, whose stops and refusals are agreed by ``any_rank``. It is mpi4py's
``COMM_WORLD`` where mpi4py is installed, else ``Serial``, a one-process stand-in with the part of
mpi4py's interface the package uses. A launch on several ranks without mpi4py cannot be served
(every rank would take itself for rank 0): ``several_ranks_without_mpi4py`` names it so that the
CLI refuses it before anything starts, with the line that installs mpi4py.

The PyPI ``lammps`` wheel links against MPICH's ``libmpi.so.12``, which lives in the
environment's ``lib`` folder and is not on the loader path: it is preloaded with global symbols
(``preload_mpi``) before LAMMPS, mpi4py or PETSc load it.
"""

from __future__ import annotations

import ctypes
import importlib.util
import os
import sys
from pathlib import Path

MPI4PY_MISSING = ("several MPI ranks need mpi4py, the communicator they share: pip install 'deto_lammps[mpi]' "
                  "(with a lammps wheel from 2025 on, or a site LAMMPS built on the MPI that mpi4py loads)")
LAUNCHER_SIZE = ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "PMIX_SIZE", "MPI_LOCALNRANKS")
"""What MPICH's, Open MPI's and PMIx launchers tell a process of the job's size: read only to
refuse a launch on several ranks without mpi4py (``several_ranks_without_mpi4py``), never for a
rank."""

_preloaded = False
_world = None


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
    """mpi4py by default ends MPI at the interpreter's exit. A rank that exits on an error of its
    own then waits in MPI_Finalize for ranks that are stuck in a LAMMPS collective, and the job
    hangs instead of being ended by mpiexec. MPI is
    ended by ``solvers.lammps.runtime.finalize_mpi`` alone, where every rank arrives; only the
    main thread calls MPI."""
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


def mpi4py_installed() -> bool:
    return importlib.util.find_spec("mpi4py") is not None


class Serial:
    """The communicator of one process without mpi4py: rank 0 of 1, its collectives the identity
    (the names and signatures of mpi4py's ``Comm`` that the package calls)."""

    rank = 0
    size = 1

    def Get_rank(self) -> int:
        return 0

    def Get_size(self) -> int:
        return 1

    def allreduce(self, value, op=None):
        return value

    def bcast(self, value, root: int = 0):
        return value

    def Barrier(self) -> None:
        pass

    def Allgatherv(self, send, receive) -> None:
        buffer = receive[0] if isinstance(receive, (list, tuple)) else receive
        buffer[...] = send

    def __repr__(self) -> str:
        return "Serial()"


def world():
    """This process's communicator, created on the first call: mpi4py's ``COMM_WORLD`` (after the
    wheel's libmpi, so that LAMMPS, mpi4py and PETSc share one MPI) where mpi4py is installed,
    else ``Serial()``. The lammps module imports mpi4py whenever it is installed, so taking it here
    loads nothing a run would not."""
    global _world
    if _world is None:
        preload_mpi()
        if mpi4py_installed():
            from mpi4py import MPI

            _world = MPI.COMM_WORLD
        else:
            _world = Serial()
    return _world


def launched_ranks() -> int:
    """The job size the MPI launcher announced to this process (1 outside a launcher)."""
    for var in LAUNCHER_SIZE:
        if var in os.environ:
            try:
                return max(1, int(os.environ[var]))
            except ValueError:
                continue
    return 1


def several_ranks_without_mpi4py() -> str | None:
    """Why this launch cannot run (``MPI4PY_MISSING``, with the ranks), or None: a launcher started
    several ranks and there is no mpi4py to give them one communicator."""
    ranks = launched_ranks()
    if ranks > 1 and not mpi4py_installed():
        return f"deto was started on {ranks} MPI ranks without mpi4py: " + MPI4PY_MISSING
    return None


def any_rank(comm, flag: bool) -> bool:
    """Whether ``flag`` holds on any rank of ``comm`` (collective: every rank calls it)."""
    if comm.Get_size() == 1:
        return bool(flag)
    from mpi4py import MPI

    return bool(comm.allreduce(bool(flag), op=MPI.LOR))


def largest(comm, value: float) -> float:
    """The largest ``value`` over the ranks of ``comm`` (collective)."""
    if comm.Get_size() == 1:
        return float(value)
    from mpi4py import MPI

    return float(comm.allreduce(float(value), op=MPI.MAX))


def is_root(comm=None) -> bool:
    """Whether this process is rank 0 of ``comm`` (default ``world()``): the one that writes and reports."""
    return (comm if comm is not None else world()).Get_rank() == 0
