"""One process per run folder: ``DIR/.deto.lock`` held for the life of a run.

The lock file is created exclusively (``O_CREAT | O_EXCL``) and holds who owns it (host, PID,
since when, the command). A second ``deto run`` or ``--resume`` on the folder is refused with
that holder's name; a lock whose PID is gone on this host (a crashed or killed run) is taken
over, with a note. A lock held from another host cannot be checked from here and is respected:
the message names the host and the file to delete once the run there is known to be gone.
"""

from __future__ import annotations

import json
import os
import socket
import sys
import time
from pathlib import Path

LOCK = ".deto.lock"


class RunLocked(RuntimeError):
    """The folder is in use by another live process; the message names it."""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's live process
    return True


def holder(directory: str | Path) -> dict | None:
    """Who holds the lock of ``directory`` (a dict with host, pid, since, command), or None
    when it is free or held by a process that is gone on this host."""
    path = Path(directory) / LOCK
    try:
        info = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return {"host": "?", "pid": -1, "since": "?", "command": "?"}  # being written right now
    if info.get("host") == socket.gethostname() and not _alive(int(info.get("pid", -1))):
        return None
    return info


def describe(info: dict) -> str:
    return (f"PID {info.get('pid')} on {info.get('host')} since {info.get('since')} "
            f"({info.get('command')})")


class RunLock:
    """Context manager holding ``DIR/.deto.lock``; ``note`` says when a stale lock was taken over."""

    def __init__(self, directory: str | Path):
        self.dir = Path(directory)
        self.path = self.dir / LOCK
        self.note: str | None = None
        self._held = False

    def acquire(self) -> "RunLock":
        self.dir.mkdir(parents=True, exist_ok=True)
        mine = {"host": socket.gethostname(), "pid": os.getpid(),
                "since": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "command": " ".join(sys.argv)}
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                current = holder(self.dir)
                if current is not None:
                    raise RunLocked(
                        f"{self.dir} is in use by {describe(current)}; wait for it to finish or stop it "
                        f"(kill -INT {current.get('pid')} saves a checkpoint)"
                        + ("" if current.get("host") == mine["host"] else
                           f"; if that run is gone, delete {self.path}")) from None
                stale = self._stale_info()
                try:  # only one of several processes taking over the same stale lock wins the rename
                    os.rename(self.path, self.path.with_name(f"{LOCK}.stale.{os.getpid()}"))
                except FileNotFoundError:
                    continue
                os.unlink(self.path.with_name(f"{LOCK}.stale.{os.getpid()}"))
                self.note = f"took over the lock of {describe(stale)}, which is no longer running"
                continue
            with os.fdopen(fd, "w") as fh:
                json.dump(mine, fh)
            self._held = True
            return self
        raise RunLocked(f"{self.dir}: could not take the lock {self.path}")

    def _stale_info(self) -> dict:
        try:
            return json.loads(self.path.read_text())
        except (OSError, ValueError):
            return {}

    def release(self) -> None:
        if self._held:
            try:
                if json.loads(self.path.read_text()).get("pid") == os.getpid():
                    self.path.unlink()
            except (OSError, ValueError):
                pass
            self._held = False

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
