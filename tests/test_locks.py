"""One process per run folder (``io.locks``): processes that try together, stale locks, files."""

import json
import multiprocessing
import os
import socket

import pytest

from deto_lammps.io.locks import LOCK, RunLock, RunLocked, describe, holder


def _dead_pid() -> int:
    """The PID of a process that has ended (a stale lock's holder)."""
    ctx = multiprocessing.get_context("fork")
    proc = ctx.Process(target=os._exit, args=(0,))
    proc.start()
    proc.join()
    return proc.pid


def _leave_stale_lock(folder, pid: int) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / LOCK).write_text(json.dumps({"host": socket.gethostname(), "pid": pid,
                                           "since": "2024-01-01 00:00:00 UTC", "command": "deto run crashed"}))


def _contend(folders, barrier, holders):
    """For each folder in turn: take its lock together with the other processes, count whether
    this process held it, and keep it until every process has tried."""
    for trial, folder in enumerate(folders):
        barrier.wait()
        try:
            lock = RunLock(folder).acquire()
        except RunLocked:
            lock = None
        else:
            with holders.get_lock():
                holders[trial] += 1
        barrier.wait()
        if lock is not None:
            lock.release()


def _trials(tmp_path, n_trials: int, n_processes: int = 6) -> list[int]:
    """How many of ``n_processes`` processes held the lock of a folder with a stale lock, per
    trial; the same processes go through the trials (a fork each would take minutes)."""
    ctx = multiprocessing.get_context("fork")
    dead = _dead_pid()
    folders = [tmp_path / f"t{trial}" for trial in range(n_trials)]
    for folder in folders:
        _leave_stale_lock(folder, dead)
    barrier, holders = ctx.Barrier(n_processes), ctx.Array("i", n_trials)
    procs = [ctx.Process(target=_contend, args=(folders, barrier, holders)) for _ in range(n_processes)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=120)
        assert p.exitcode == 0
    return list(holders)


def test_processes_that_take_a_stale_lock_together_leave_one_holder(tmp_path):
    counts = _trials(tmp_path, 200)
    assert counts == [1] * len(counts), f"trials with other than one holder: {[c for c in counts if c != 1]}"


def test_a_held_lock_is_refused_with_its_holder_and_released_on_exit(tmp_path):
    folder = tmp_path / "run"
    lock = RunLock(folder).acquire()
    assert lock.note is None
    info = holder(folder)
    assert info["pid"] == os.getpid() and info["host"] == socket.gethostname()
    with pytest.raises(RunLocked, match=f"in use by PID {os.getpid()} on "):
        RunLock(folder).acquire()  # another open file, as another process's: refused
    lock.release()
    assert holder(folder) is None and not (folder / LOCK).exists()
    with RunLock(folder):
        assert holder(folder)["pid"] == os.getpid()
    assert holder(folder) is None


def test_a_lock_left_by_a_process_that_died_is_taken_over_with_a_note(tmp_path):
    folder = tmp_path / "run"
    dead = _dead_pid()
    _leave_stale_lock(folder, dead)
    assert holder(folder) is None  # no process holds it
    lock = RunLock(folder).acquire()
    assert f"took over the lock of PID {dead}" in lock.note
    assert json.loads((folder / LOCK).read_text())["pid"] == os.getpid()
    lock.release()


def test_a_killed_holder_frees_the_folder(tmp_path):
    """The kernel releases the lock of a process that dies, whatever its PID becomes."""
    folder = tmp_path / "run"
    ctx = multiprocessing.get_context("fork")
    held, stop = ctx.Event(), ctx.Event()

    def hold():
        RunLock(folder).acquire()
        held.set()
        stop.wait(60)

    proc = ctx.Process(target=hold)
    proc.start()
    assert held.wait(30)
    assert holder(folder)["pid"] == proc.pid
    assert f"PID {proc.pid}" in describe(holder(folder))
    proc.kill()
    proc.join()
    assert holder(folder) is None
    RunLock(folder).acquire().release()


def test_holder_of_a_file_or_a_missing_folder_is_none(tmp_path):
    (tmp_path / "README.md").write_text("not a run folder\n")
    assert holder(tmp_path / "README.md") is None
    assert holder(tmp_path / "missing") is None
