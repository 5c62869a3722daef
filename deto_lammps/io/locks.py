"""One process per run folder: ``DIR/.deto.lock``, locked for the life of a run.

A run opens the lock file and takes an exclusive ``flock`` on it (non-blocking), then writes who
holds it (host, PID, since when, the command) into it for the messages. The kernel decides who
holds the lock, atomically, and releases it when its process ends however it ends (a crash,
SIGKILL): a lock file that nobody has locked is free, whatever PID it names, so of several
processes that start together on a folder exactly one runs, and a file left by a killed run is
taken over (with a note that names it). A second ``deto run`` or ``--resume`` on a folder in use
is refused with the holder's name. The holder deletes the file when it ends; a process that
locked a file that was deleted meanwhile tries again on the new one.

Network file systems: on Linux, NFS (v4, and v3 with the NLM lock manager) emulates ``flock``
with POSIX locks on the server, so the lock holds between hosts too; the server releases the
lock of a host that is gone when its lease ends (NFSv4: ~90 s). A file system that refuses locks
(NFS mounted with ``nolock`` locks only on its host; Lustre without ``flock``/``localflock``)
leaves the folder unguarded: the run goes on with a note saying so.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import sys
import time
from pathlib import Path

LOCK = ".deto.lock"
_UNSUPPORTED = (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL)


class RunLocked(RuntimeError):
    """The folder is in use by another live process; the message names it."""


def _read(fd: int) -> dict:
    """The holder description in an open lock file ({} when empty or not written yet)."""
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        text = os.read(fd, 65536).decode("utf-8", "replace")
        info = json.loads(text) if text.strip() else {}
    except (OSError, ValueError):
        return {}
    return info if isinstance(info, dict) else {}


UNKNOWN = {"host": "?", "pid": "?", "since": "?", "command": "?"}


def _alive(pid) -> bool:
    try:
        os.kill(int(pid), 0)
    except (ProcessLookupError, ValueError, TypeError, OverflowError):
        return False
    except PermissionError:
        return True  # someone else's live process
    return True


def _settled(info: dict) -> bool:
    """Whether ``info`` names the lock's holder: written, and not a process gone from this host
    (what a file left by a killed run says until the process that locked it writes its name)."""
    return bool(info) and (info.get("host") != socket.gethostname() or _alive(info.get("pid")))


def _locked_elsewhere(path: Path) -> dict | None:
    """The holder of the lock file ``path`` when a process holds its lock, else None (also when
    there is no such file). A shared probe: it never takes the lock from anyone."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # no file, a folder that is a file, no folder
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            for _ in range(20):  # the holder writes its name just after it locks
                info = _read(fd)
                if _settled(info):
                    return info
                time.sleep(0.005)
            return info or dict(UNKNOWN)
        except OSError:
            return None  # a file system without locks: nothing to ask
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def holder(directory: str | Path) -> dict | None:
    """Who holds the lock of ``directory`` (a dict with host, pid, since, command), or None when
    nobody does (also when ``directory`` is no folder)."""
    return _locked_elsewhere(Path(directory) / LOCK)


def describe(info: dict) -> str:
    return (f"PID {info.get('pid')} on {info.get('host')} since {info.get('since')} "
            f"({info.get('command')})")


def in_use(directory: str | Path, info: dict) -> str:
    """The refusal of a folder that the process ``info`` names holds."""
    return (f"{directory} is in use by {describe(info)}; wait for it to finish or stop it "
            f"(kill -INT {info.get('pid')} saves a checkpoint)")


class RunLock:
    """Context manager holding ``DIR/.deto.lock``; ``note`` says when a lock left by a process
    that is gone was taken over, or when the file system cannot lock."""

    def __init__(self, directory: str | Path):
        self.dir = Path(directory)
        self.path = self.dir / LOCK
        self.note: str | None = None
        self._fd: int | None = None

    def acquire(self) -> "RunLock":
        """Take the lock; ``RunLocked`` names the holder when another process has it. Creates
        the folder (and its parents) when missing (an ``OSError`` when that cannot be done)."""
        self.dir.mkdir(parents=True, exist_ok=True)
        mine = {"host": socket.gethostname(), "pid": os.getpid(),
                "since": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "command": " ".join(sys.argv)}
        current: dict = {}
        for _ in range(200):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                current, locked = _read(fd), os.fstat(fd)
                os.close(fd)
                if not self._is_still(locked):
                    continue  # its holder ended and deleted it meanwhile: try the new one
                if _settled(current):
                    raise RunLocked(in_use(self.dir, current)) from None
                time.sleep(0.005)  # just locked by a process that has not written its name yet, or probed
                continue
            except OSError as err:
                os.close(fd)
                if err.errno not in _UNSUPPORTED:
                    raise
                self.note = (f"the file system cannot lock {self.path} ({err.strerror}): a second run on "
                             "this folder would not be refused")
                return self
            if not self._is_still(os.fstat(fd)):
                os.close(fd)  # locked a file its holder deleted as it ended: the lock is the new file's
                continue
            left = _read(fd)
            if left and left.get("pid") != os.getpid():
                self.note = f"took over the lock of {describe(left)}, which is no longer running"
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps(mine).encode(), 0)
            self._fd = fd
            return self
        raise RunLocked(in_use(self.dir, current or UNKNOWN))

    def _is_still(self, locked: os.stat_result) -> bool:
        """Whether ``self.path`` is still the file ``locked`` (its holder deletes it as it ends)."""
        try:
            now = os.stat(self.path)
        except FileNotFoundError:
            return False
        return (now.st_dev, now.st_ino) == (locked.st_dev, locked.st_ino)

    def release(self) -> None:
        if self._fd is None:
            return
        try:  # delete it while still holding it: a process that opened it then finds it gone
            if self._is_still(os.fstat(self._fd)):
                self.path.unlink()
        except OSError:
            pass
        os.close(self._fd)  # closing the last descriptor releases the lock
        self._fd = None

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
