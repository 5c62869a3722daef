"""The one communicator (runtime/comm.py): what a process on one rank uses without mpi4py, and the
refusal of a launch on several ranks that has no mpi4py to share (every rank would take itself
for rank 0 and write the run's files). The 2-rank agreement itself is tested in tests/test_mpi.py
and tests/test_interrupts.py (stops agreed on the communicator), under mpiexec."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from deto_lammps.cli.dispatch import main
from deto_lammps.runtime import comm


def test_the_serial_stand_in_is_rank_0_of_1_and_its_collectives_are_the_identity():
    serial = comm.Serial()
    assert (serial.Get_rank(), serial.Get_size(), serial.rank, serial.size) == (0, 1, 0, 1)
    assert serial.allreduce(3.5) == 3.5 and serial.bcast({"a": 1}) == {"a": 1}
    every = np.empty(4)
    serial.Allgatherv(np.arange(4.0), [every, [4]])
    np.testing.assert_array_equal(every, np.arange(4.0))
    assert comm.any_rank(serial, True) is True and comm.any_rank(serial, 0) is False
    assert comm.largest(serial, 2) == 2.0 and comm.is_root(serial)


@pytest.mark.parametrize("var", comm.LAUNCHER_SIZE)
def test_several_ranks_without_mpi4py_are_refused_before_anything_starts(monkeypatch, tmp_path, capsys, var):
    for name in comm.LAUNCHER_SIZE:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(comm, "mpi4py_installed", lambda: False)
    assert comm.several_ranks_without_mpi4py() is None  # one process: no launcher
    monkeypatch.setenv(var, "2")
    why = comm.several_ranks_without_mpi4py()
    assert why.startswith("deto was started on 2 MPI ranks without mpi4py") and "pip install 'deto_lammps[mpi]'" in why
    monkeypatch.chdir(tmp_path)
    code = main(["run", str(Path(__file__).parents[1] / "cases" / "quick.toml"), "--out", "r", "--quiet"])
    assert code == 2
    assert "pip install 'deto_lammps[mpi]'" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()  # nothing written
    monkeypatch.setattr(comm, "mpi4py_installed", lambda: True)
    assert comm.several_ranks_without_mpi4py() is None


def test_a_launcher_s_nonsense_size_counts_as_one(monkeypatch):
    for name in comm.LAUNCHER_SIZE:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("PMI_SIZE", "many")
    assert comm.launched_ranks() == 1
