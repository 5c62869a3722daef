"""Build and find the ``bond_style deto`` plugin (``bond_deto.cpp``) for the LAMMPS this process runs.

The plugin is compiled once per LAMMPS library and source version with the system C++ compiler
against that LAMMPS's installed C++ headers, found in this order: ``$LAMMPS_DIR`` (an install
prefix with ``include/lammps``, or a source tree with ``src``), the headers the wheel ships
(``lammps/include/lammps``), and the install prefix of the loaded ``liblammps`` (CMake's
``cmake --install``, Debian's ``liblammps-dev`` in ``/usr/include/lammps``). It links against that
very library, with the library's integer sizes and C++ string ABI, and needs the MPI headers
LAMMPS was built with (``$MPI_INCLUDE``, the venv's, or ``mpicxx``'s); for an MPICH-ABI library
without headers (the wheels of 2022-2024 bundle MPICH's library only) a minimal header of the
MPI types (``mpich_abi/mpi.h``) stands in: the plugin calls no MPI function.

The compiled library is code every run loads, so it is cached only in a folder that no other
user can write: ``$DETO_LAMMPS_CACHE`` (default ``$XDG_CACHE_HOME/deto_lammps`` or
``~/.cache/deto_lammps``), owned by this user, with no group or other write permission on it or
on any folder above it (a sticky ``/tmp`` excepted), and the library itself likewise. Concurrent
builds (MPI ranks, sweep workers) each write a private file and rename it into place, so nobody
loads a half-written library.

The environment variables that steer all this (``DETO_LAMMPS_PLUGIN``, ``DETO_LAMMPS_CACHE``,
``XDG_CACHE_HOME``, ``CXX``, ``LAMMPS_DIR``, ``MPI_INCLUDE``) are read in one place,
``plugin_environment``, by the entry point that is called (``resolve_plugin``, ``plugin_path``,
``compile_command``, ``header_dir``), and handed down as a ``PluginEnvironment``.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shlex
import shutil
import stat
import subprocess
import sys
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from deto_lammps.runtime.progress import phase
from deto_lammps.solvers.lammps.build import LammpsBuild, current_build, version_label

SOURCE = Path(__file__).parent / "bond_deto.cpp"
MPICH_ABI_HEADERS = Path(__file__).parent / "mpich_abi"
LIBRARY_NAME = "bond_detoplugin.so"
# The oldest LAMMPS the plugin is built for (the lammps wheel 2022.6.23, tested). Older ones are
# refused: Debian's 29 Sep 2021 headers do not compile (they need an fmt older than Debian's own).
PLUGIN_TESTED_SINCE = 20220623


class PluginBuildError(RuntimeError):
    """The plugin could not be built; the message says what is missing and what to do."""


@dataclass(frozen=True)
class PluginEnvironment:
    """What the environment says about the plugin, read once (``plugin_environment``)."""

    plugin: Path | None
    """``$DETO_LAMMPS_PLUGIN``: a plugin built by hand, used as it is (None: the cached build)."""
    cache: Path
    """The cache folder: ``$DETO_LAMMPS_CACHE``, else ``$XDG_CACHE_HOME/deto_lammps``, else ``~/.cache/deto_lammps``."""
    cxx: str | None
    """``$CXX``: the compiler tried first."""
    lammps_dir: Path | None
    """``$LAMMPS_DIR``: a LAMMPS install prefix, source tree or CMake package folder, for the headers."""
    mpi_include: Path | None
    """``$MPI_INCLUDE``: the folder of the mpi.h LAMMPS was built with."""


def cache_dir(environ: Mapping[str, str] = os.environ) -> Path:
    """The plugin cache folder that ``environ`` names (see ``PluginEnvironment.cache``)."""
    if environ.get("DETO_LAMMPS_CACHE"):
        return Path(environ["DETO_LAMMPS_CACHE"])
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "deto_lammps"


def plugin_environment(environ: Mapping[str, str] = os.environ) -> PluginEnvironment:
    """The plugin's environment variables, read from ``environ`` (unset or empty: not given)."""

    def folder(name: str) -> Path | None:
        return Path(environ[name]) if environ.get(name) else None

    return PluginEnvironment(plugin=folder("DETO_LAMMPS_PLUGIN"), cache=cache_dir(environ),
                             cxx=environ.get("CXX") or None, lammps_dir=folder("LAMMPS_DIR"),
                             mpi_include=folder("MPI_INCLUDE"))


def check_private(path: Path) -> None:
    """Refuse (``PluginBuildError``) a cached file or folder that another user could have planted
    or could replace: ``path`` or a folder above it owned by another user (root excepted) or
    writable by group or others. A sticky folder above it (such as /tmp) is fine: there only
    an entry's owner can rename it."""
    me = os.getuid()
    path = path.absolute()
    for at in [path, *path.parents]:
        if not at.exists():
            continue
        st = at.stat()
        if at != path and st.st_mode & stat.S_ISVTX:
            continue
        if st.st_uid not in (me, 0):
            why = f"{at} belongs to another user (uid {st.st_uid})"
        elif st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
            why = f"{at} is writable by other users ({stat.filemode(st.st_mode)})"
        else:
            continue
        raise PluginBuildError(
            f"the plugin cache {path} is not private: {why}, so the compiled bond_style deto that every run "
            "loads could be planted there; set DETO_LAMMPS_CACHE to a folder only you can write "
            "(chmod go-w), or DETO_LAMMPS_PLUGIN to a plugin you built"
        )


def _compiler(env: PluginEnvironment) -> str:
    for name in (env.cxx, "c++", "g++", "clang++"):
        if name and shutil.which(name):
            return name
    raise PluginBuildError(
        "the bond laws other than harmonic and morse run on LAMMPS through the deto_lammps bond-style "
        "plugin, which is compiled on first use, but no C++ compiler was found (tried $CXX, c++, g++, clang++); "
        "install one (e.g. apt-get install g++, or module load gcc on a cluster), or use solver.engine = 'newton'"
    )


def header_dir(build: LammpsBuild, env: PluginEnvironment | None = None) -> Path:
    """The folder holding LAMMPS's C++ headers (``bond.h``) for ``build``; ``env``: default
    ``plugin_environment()``."""
    env = env or plugin_environment()
    tried = []
    if env.lammps_dir is not None:
        root = env.lammps_dir
        tried += [root / "include" / "lammps", root / "src"]
        if (root / "LAMMPSConfig.cmake").exists():  # CMake's LAMMPS_DIR: PREFIX/lib*/cmake/LAMMPS
            tried += [root.parents[2] / "include" / "lammps", root.parents[3] / "include" / "lammps"]
    tried.append(build.module / "include" / "lammps")
    if build.library is not None:
        prefix = build.library.parent
        for _ in range(3):  # lib/, lib64/ or lib/x86_64-linux-gnu/ below the prefix
            prefix = prefix.parent
            tried.append(prefix / "include" / "lammps")
    for folder in tried:
        if (folder / "bond.h").exists():
            return folder
    raise PluginBuildError(
        f"no LAMMPS C++ headers (bond.h) for {build.label}, which the bond-style plugin is compiled against "
        f"(looked in {', '.join(map(str, dict.fromkeys(tried)))}); set LAMMPS_DIR to its install prefix "
        "(the folder with include/lammps) or source tree, install the development package (e.g. Debian's "
        "liblammps-dev), or set DETO_LAMMPS_PLUGIN to a bond_detoplugin.so built for it"
    )


def _comm_bytes_of(header: Path) -> int:
    """sizeof(MPI_Comm) that an mpi.h declares: 8 for Open MPI's pointers, 4 for MPICH-like ints."""
    return 8 if "OMPI_MAJOR_VERSION" in header.read_text(errors="replace") else 4


def _wrapper_include_dirs() -> list[Path]:
    folders = []
    for flag in ("--showme:incdirs", "-show"):  # Open MPI's wrapper, then MPICH's
        if shutil.which("mpicxx"):
            done = subprocess.run(["mpicxx", flag], capture_output=True, text=True)
            folders += [Path(w[2:] if w.startswith("-I") else w) for w in shlex.split(done.stdout)
                        if w.startswith(("-I", "/"))]
    return folders


def _mpi_headers(build: LammpsBuild, env: PluginEnvironment) -> Path | None:
    """A folder with an mpi.h of the MPI LAMMPS was compiled with (its communicator size must
    match): ``$MPI_INCLUDE``, the venv's (the mpich wheel), ``mpicxx``'s; for an MPICH-like or
    serial LAMMPS without any, the minimal ``mpich_abi/mpi.h``."""
    candidates = [env.mpi_include] if env.mpi_include is not None else []
    candidates += [Path(sys.prefix) / "include", Path(sys.base_prefix) / "include", *_wrapper_include_dirs()]
    wanted = build.mpi_comm_bytes or 4  # a serial build's STUBS declare int handles
    for folder in candidates:
        if (folder / "mpi.h").exists() and _comm_bytes_of(folder / "mpi.h") == wanted:
            return folder
    if wanted == 4:
        return MPICH_ABI_HEADERS
    raise PluginBuildError(
        f"{build.label} was built with Open MPI (8-byte communicators), and no Open MPI mpi.h was found "
        "(looked in $MPI_INCLUDE, the venv and mpicxx's include folders); set MPI_INCLUDE to the folder holding it"
    )


def compile_command(build: LammpsBuild, output: str | Path, env: PluginEnvironment | None = None) -> list[str]:
    """The compiler's argument list that builds the plugin for ``build`` into ``output``; ``env``:
    default ``plugin_environment()``."""
    env = env or plugin_environment()
    if build.library is None:
        raise PluginBuildError(f"cannot tell which liblammps {build.label} loaded, to link the plugin against")
    cmd = [_compiler(env), "-O3", "-std=c++17", "-fPIC", "-shared", f"-D{build.integer_sizes}",
           f"-I{header_dir(build, env)}"]
    if build.old_cxx_abi:
        cmd.append("-D_GLIBCXX_USE_CXX11_ABI=0")
    mpi = _mpi_headers(build, env)
    if mpi is not None:
        cmd.append(f"-I{mpi}")
    lib = build.library
    cmd += [str(SOURCE), "-o", str(output), f"-L{lib.parent}", f"-l:{lib.name}", f"-Wl,-rpath,{lib.parent}"]
    return cmd


_failed: dict[Path, str] = {}


def plugin_path(build: LammpsBuild | None = None, env: PluginEnvironment | None = None) -> Path:
    """Path of the compiled plugin for this LAMMPS, building it when missing; ``env``: default
    ``plugin_environment()``."""
    build = build or current_build()
    env = env or plugin_environment()
    cache = env.cache
    check_private(cache)  # the folders that exist, before anything is built or loaded
    if build.version < PLUGIN_TESTED_SINCE:
        raise PluginBuildError(
            f"bond_style deto needs LAMMPS {version_label(PLUGIN_TESTED_SINCE)} or newer, and {build.label} was "
            "found; harmonic and morse run on LAMMPS' own bond styles, every law with solver.engine = 'newton', "
            "or build the plugin for this LAMMPS by hand and set DETO_LAMMPS_PLUGIN"
        )
    cmd = compile_command(build, "OUTPUT", env)
    library = build.library
    fingerprint = SOURCE.read_bytes() + " ".join(cmd).encode()
    fingerprint += f"{library.stat().st_size} {library.stat().st_mtime_ns}".encode()
    target = cache / hashlib.sha256(fingerprint).hexdigest()[:16] / LIBRARY_NAME
    check_private(target.parent)
    if target.exists():
        check_private(target)
        return target
    if target in _failed:  # one compile per process: the next engine gets the same answer at once
        raise PluginBuildError(_failed[target])
    os.makedirs(cache, mode=0o700, exist_ok=True)  # the mode applies to the folders it creates last
    os.makedirs(target.parent, mode=0o700, exist_ok=True)
    check_private(target.parent)
    fd, tmp = tempfile.mkstemp(prefix=".bond_deto.", suffix=".so", dir=target.parent)
    os.close(fd)
    cmd[cmd.index("OUTPUT")] = tmp
    try:
        with phase(f"compiling bond_style deto for {build.label}"):
            done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            _failed[target] = (f"compiling the bond-style plugin for {build.label} failed:\n"
                               f"{' '.join(cmd)}\n{done.stderr.strip()[-2000:]}")
            raise PluginBuildError(_failed[target])
        os.chmod(tmp, 0o755)
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target


_loaded: dict[Path, ctypes.CDLL] = {}


def register_bond_style(lmp, plugin: Path) -> None:
    """Make ``bond_style deto`` known to the LAMMPS instance ``lmp`` (a ``lammps.lammps``):
    the plugin's own ``deto_register``, not ``plugin load`` (see bond_deto.cpp). The library
    stays loaded for the life of the process, as styles created from it may outlive any one
    instance's teardown order."""
    if plugin not in _loaded:
        library = ctypes.CDLL(str(plugin))
        if not hasattr(library, "deto_register"):
            raise PluginBuildError(f"{plugin} has no deto_register(): a bond_detoplugin.so from an older "
                                   "deto_lammps; delete it (or unset DETO_LAMMPS_PLUGIN) so that it is rebuilt")
        library.deto_register.argtypes = [ctypes.c_void_p]
        library.deto_register.restype = None
        _loaded[plugin] = library
    _loaded[plugin].deto_register(lmp.lmp)


def resolve_plugin(env: PluginEnvironment | None = None) -> Path:
    """``$DETO_LAMMPS_PLUGIN`` when set (a plugin built by hand for another LAMMPS), else the cached
    build. The environment is read here, once (``env``: default ``plugin_environment()``)."""
    env = env or plugin_environment()
    if env.plugin is not None:
        if not env.plugin.exists():
            raise PluginBuildError(f"DETO_LAMMPS_PLUGIN = {env.plugin} does not exist")
        return env.plugin
    return plugin_path(env=env)
