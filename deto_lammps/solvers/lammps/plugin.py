"""Build and find the ``bond_style deto`` plugin (``plugin/bond_deto.cpp``) for the lammps wheel.

The plugin is compiled once per LAMMPS build and source version with the system C++ compiler
against the headers the wheel ships (``lammps/include``) and the MPI headers of the venv, and
cached in ``$DETO_LAMMPS_CACHE`` (default ``$XDG_CACHE_HOME/deto_lammps`` or
``~/.cache/deto_lammps``). Concurrent builds (MPI ranks, sweep workers) each write a private
file and rename it into place, so nobody loads a half-written library.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

SOURCE = Path(__file__).parent / "bond_deto.cpp"
LIBRARY_NAME = "bond_detoplugin.so"


class PluginBuildError(RuntimeError):
    """The plugin could not be built; the message says what is missing and what to do."""


def cache_dir() -> Path:
    if os.environ.get("DETO_LAMMPS_CACHE"):
        return Path(os.environ["DETO_LAMMPS_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "deto_lammps"


def _lammps_dir() -> Path:
    import lammps

    return Path(lammps.__file__).parent


def _compiler() -> str:
    for name in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        if name and shutil.which(name):
            return name
    raise PluginBuildError(
        "the bond laws other than harmonic and morse run on LAMMPS through the deto_lammps bond-style "
        "plugin, which is compiled on first use, but no C++ compiler was found (tried $CXX, c++, g++, clang++); "
        "install one (e.g. apt-get install g++, or module load gcc on a cluster), or use solver.engine = 'newton'"
    )


def _mpi_include() -> Path | None:
    for root in (Path(sys.prefix), Path(sys.base_prefix)):
        if (root / "include" / "mpi.h").exists():
            return root / "include"
    return None


def plugin_path() -> Path:
    """Path of the compiled plugin for this LAMMPS build, building it when missing."""
    lmp_dir = _lammps_dir()
    include = lmp_dir / "include" / "lammps"
    library = lmp_dir / "liblammps.so"
    if not (include / "bond.h").exists() or not library.exists():
        raise PluginBuildError(
            f"the LAMMPS installation at {lmp_dir} has no C++ headers (include/lammps/bond.h) or liblammps.so, "
            "which the bond-style plugin is compiled against; use the PyPI lammps wheel, or set "
            "DETO_LAMMPS_PLUGIN to a bond_detoplugin.so built for your LAMMPS (see deto_lammps/plugin/)"
        )
    key = hashlib.sha256(SOURCE.read_bytes() + str(library.stat().st_size).encode() + str(lmp_dir).encode())
    target = cache_dir() / key.hexdigest()[:16] / LIBRARY_NAME
    if target.exists():
        return target
    compiler = _compiler()
    cmd = [compiler, "-O3", "-std=c++17", "-fPIC", "-shared", "-DLAMMPS_SMALLBIG", f"-I{include}"]
    mpi = _mpi_include()
    if mpi is not None:
        cmd.append(f"-I{mpi}")
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".bond_deto.", suffix=".so", dir=target.parent)
    os.close(fd)
    cmd += [str(SOURCE), "-o", tmp, f"-L{lmp_dir}", "-llammps", f"-Wl,-rpath,{lmp_dir}"]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise PluginBuildError(
                f"compiling the bond-style plugin failed ({' '.join(cmd)}):\n{done.stderr.strip()[-2000:]}"
            )
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target


def resolve_plugin() -> Path:
    """``$DETO_LAMMPS_PLUGIN`` when set (a plugin built by hand for another LAMMPS), else the cached build."""
    given = os.environ.get("DETO_LAMMPS_PLUGIN")
    if given:
        if not Path(given).exists():
            raise PluginBuildError(f"DETO_LAMMPS_PLUGIN = {given} does not exist")
        return Path(given)
    return plugin_path()
