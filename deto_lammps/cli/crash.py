"""An exception that escapes a command (a bug, not bad input): one line on stderr, the traceback
in ``deto-crash.txt`` for the report. ``DETO_DEBUG=1`` lets it through as it is."""

from __future__ import annotations

import os
import platform
import sys
import tempfile
import time
import traceback
from pathlib import Path

CRASH_FILE = "deto-crash.txt"


def debugging() -> bool:
    """``DETO_DEBUG=1``: a developer wants the traceback itself, not the crash file."""
    return os.environ.get("DETO_DEBUG", "").strip() not in ("", "0")


def report(err: BaseException, argv: list[str], build_parser) -> str:
    """Write the crash file for ``err`` and return the one line for stderr; ``build_parser``:
    the command line's parser factory (``dispatch.build_parser``), to find the command's folder."""
    from deto_lammps.io.files import atomic_write
    text = _crash_text(err, argv)
    rank = _rank()  # under MPI every rank that fails writes its own file, whole
    name = CRASH_FILE if rank == 0 else CRASH_FILE.replace(".txt", f".rank{rank}.txt")
    written = None
    for folder in (_command_folder(argv[1:], build_parser), Path(".")):
        if folder is None:
            continue
        try:
            path = folder / name
            atomic_write(path, text.encode("utf-8", "replace").decode("utf-8"))
            written = path.absolute()
            break
        except OSError:
            continue
    if written is None:
        try:
            fd, name = tempfile.mkstemp(prefix="deto-crash-", suffix=".txt")
            with os.fdopen(fd, "w", encoding="utf-8", errors="replace") as fh:
                fh.write(text)
            written = Path(name)
        except OSError:
            written = None
    message = " ".join(str(err).split())
    what = f"{type(err).__name__}: {message}" if message else type(err).__name__
    if written is None:  # nowhere to write: the traceback goes to stderr after all
        return f"deto: internal error: {what}; please report it with this traceback:\n{text}"
    return f"deto: internal error: {what}; please report it with the file {written}"


def _crash_text(err: BaseException, argv: list[str]) -> str:
    from deto_lammps import __version__

    lines = [
        f"deto_lammps {__version__} internal error, {time.strftime('%Y-%m-%d %H:%M:%S %z')}",
        f"command: {' '.join(argv)!s}",
        f"argv: {argv!r}",
        f"cwd: {_cwd()}",
        f"python: {sys.version.split()[0]} ({sys.executable}), {platform.platform()}",
        f"lammps: {_lammps_version()}",
        "",
        "".join(traceback.format_exception(err)),
    ]
    return "\n".join(lines)


def _cwd() -> str:
    try:
        return os.getcwd()
    except OSError as err:  # removed under the process
        return f"unknown ({err})"


def _lammps_version() -> str:
    """The lammps wheel's version, and the library's if this process loaded it; never starts LAMMPS."""
    from importlib import metadata

    try:
        wheel = metadata.version("lammps")
    except metadata.PackageNotFoundError:
        wheel = "no lammps package installed"
    loaded = getattr(sys.modules.get("lammps"), "__version__", None)
    return wheel if loaded is None else f"{wheel} (module loaded: {loaded})"


def _command_folder(args: list[str], build_parser) -> Path | None:
    """The existing folder the command works in (a run's output, a sweep's, the run a plot or
    export reads), or None; never raises, since it runs after something already went wrong."""
    try:
        with open(os.devnull, "w") as null:
            stderr, sys.stderr = sys.stderr, null
            try:
                parsed, _ = build_parser().parse_known_args(args)
            finally:
                sys.stderr = stderr
        candidates = [getattr(parsed, name, None) for name in ("resume", "out", "dir", "source")]
        if parsed.command == "run" and not any(candidates) and parsed.case is not None:
            from deto_lammps.cli.common import read_case

            candidates.append(Path(read_case(parsed.case, parsed.overrides).name))
        for folder in candidates:
            if folder is not None and str(folder) and Path(folder).is_dir():
                return Path(folder)
    except (Exception, SystemExit):
        pass
    return None


def _rank() -> int:
    """This process's rank on its communicator, 0 where that cannot be told (the crash may be MPI's)."""
    try:
        from deto_lammps.runtime.comm import world

        return int(world().Get_rank())
    except Exception:  # noqa: BLE001 - a crash report must not fail on the way
        return 0
