"""The run folder (``io.rundir.RunOutput``) opened in agreement over the MPI ranks: rank 0 writes,
a refusal on rank 0 (a folder not empty, or in use) is every rank's, and the engines' LAMMPS logs
are moved into it."""

from __future__ import annotations

from deto_lammps.io.locks import RunLocked
from deto_lammps.io.rundir import RunOutput
from deto_lammps.optim.observers.history import columns
from deto_lammps.runtime.comm import any_rank
from deto_lammps.setup.case import Case
from deto_lammps.setup.problem import Problem
from deto_lammps.solvers import Engine


def open_output(out, case: Case, problem: Problem, engines: list[Engine], overwrite: bool,
                 state: dict | None, comm) -> RunOutput | None:
    """The run folder (rank 0 writes, the other ranks hold a disabled one), refused on every MPI
    rank when rank 0 refuses it (not empty, or in use); the engines' logs moved into it."""
    if out is None:
        return None
    names, rank0 = problem.names, comm.Get_rank() == 0
    output, refused = None, None
    try:
        output = RunOutput(out, case, problem.reported.model, overwrite=overwrite, enabled=rank0,
                           resume_history=state["history"] if state else None,
                           columns=columns(case, problem),
                           atom_types=problem.reported.atom_types)
    except Exception as err:  # noqa: BLE001 - any failure here must reach the other ranks, not leave them waiting
        refused = err
    if any_rank(comm, refused is not None):
        if output:
            output.close()
        raise refused or RunLocked(f"{out}: refused by MPI rank 0 (its message says why)")
    if rank0:
        for n, e in zip(names, engines):
            if "log" in e.capabilities:
                e.set_log(output.dir / ("lammps.log" if e is engines[0] else f"lammps.{n}.log"))
    return output
