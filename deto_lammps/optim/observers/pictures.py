"""The run's pictures (``io.pictures.plot_run``), drawn from its folder once summary.json is
written: unless the run was stopped (its folder stays resumable) or ``output.pictures`` is off."""

from __future__ import annotations

from deto_lammps.optim.observers.protocol import Observer, RunState
from deto_lammps.runtime.progress import phase


class Pictures(Observer):
    def finished(self, run: RunState, result) -> None:
        if run.output and not run.interrupted and run.case.output.pictures and run.history:
            from deto_lammps.io.pictures import plot_run

            try:
                with phase("drawing the pictures"):
                    plot_run(run.output.dir, run.problem.lattice.diameter, run.case.name)
            except OSError as err:
                raise PicturesUnwritten(err.errno, err.strerror or str(err), err.filename) from err


class PicturesUnwritten(OSError):
    """The pictures of a run could not be written (``filename`` is None where PIL or matplotlib
    do not name it); the results before them (summary.json, the final dumps) are whole, and
    ``deto plot DIR`` draws them again."""
