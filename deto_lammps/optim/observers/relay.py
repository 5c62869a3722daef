"""The engines' new warnings on stderr after each design iteration (rank 0), named by engine,
iteration and load case: also after one that failed in the design update (``DesignError``)."""

from __future__ import annotations

import sys

from deto_lammps.optim.loop import DesignError
from deto_lammps.optim.observers.protocol import Observer, RunState


class EngineWarnings(Observer):
    def iterated(self, run: RunState, iteration: int, step) -> None:
        self._relay(run, iteration)

    def failed(self, run: RunState, iteration: int, err: Exception) -> None:
        if isinstance(err, DesignError):
            self._relay(run, iteration)

    @staticmethod
    def _relay(run: RunState, iteration: int) -> None:
        if not run.rank0:
            return
        for name, e in zip(run.problem.names, run.engines):
            for line in e.new_warnings():
                where = f", load case {name!r}" if run.several else ""
                who = "LAMMPS" if e.name == "lammps" else f"{e.name} engine"
                print(f"deto: {who}, design iteration {iteration}{where}: {line}", file=sys.stderr, flush=True)
