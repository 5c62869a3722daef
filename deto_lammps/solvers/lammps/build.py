"""The LAMMPS this process drives: its version, packages and build settings, checked against the
range deto_lammps supports.

The LAMMPS Python module is either the PyPI ``lammps`` wheel (the default) or a site's own build
(``cmake --install``, ``make install-python``, or a system package such as Debian's
``python3-lammps``). Everything here is read from the library that module loaded, so a run
reports the LAMMPS it really uses.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

from deto_lammps.errors import UnsupportedLammps

# The oldest LAMMPS the runs are tested on: Debian 12's 29 Sep 2021 (stable, update 2) build
# (.ci/run's version matrix). Older ones are refused, naming what the probe below finds missing.
MINIMUM_VERSION = 20210929

# What runs ask of LAMMPS beyond its core, each probed on a throwaway instance (``probe``):
# the Python module's methods, then input commands in a one-bond box.
PYTHON_METHODS = ("commands_string", "gather_atoms", "scatter_atoms", "gather", "extract_compute",
                  "get_thermo", "get_natoms", "extract_setting")
PROBE_COMMANDS = (
    ("the MOLECULE package (atom_style bond)", "atom_style bond"),
    ("create_box with bond types and create_bonds", "region deto_box block -2 2 -2 2 -2 2\ncreate_box 1 deto_box bond/types 1 extra/bond/per/atom 1\n"
           "mass 1 1.0\ncreate_atoms 1 single 0 0 0\ncreate_atoms 1 single 1 0 0\n"
           "create_bonds single/bond 1 1 2\nbond_style harmonic\nbond_coeff 1 1.0 1.0"),
    ("FIRE 2.0 (min_modify alpha0 / tmax)", "min_style fire\nmin_modify alpha0 0.1 tmax 1.0"),
    ("the is_file() variable function (stop requests)", "variable deto_probe equal is_file(deto_probe.none)\n"
                                                         "print \"$(v_deto_probe)\""),
    ("fix halt on bondmax (runaway stops)", "fix deto_halt all halt 20 bondmax > 1.5 error continue message no"),
    ("compute stress/atom with a bond keyword", "compute deto_stress all stress/atom NULL bond"),
)

_MONTHS = ("Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec")


def version_label(version: int) -> str:
    """LAMMPS' own name of a release date: 20230802 -> '2 Aug 2023'."""
    year, month, day = version // 10000, version // 100 % 100, version % 100
    if not 1 <= month <= 12:
        return str(version)
    return f"{day} {_MONTHS[month - 1]} {year}"


@dataclass(frozen=True)
class LammpsBuild:
    """What the plugin compile and the version check need to know about a LAMMPS library."""

    version: int
    """The release date as YYYYMMDD (``lammps.version()``)."""
    packages: frozenset[str]
    module: Path
    """Folder of the imported ``lammps`` Python package."""
    library: Path | None
    """The liblammps shared library the module loaded (None where the platform does not say)."""
    mpi_comm_bytes: int
    """sizeof(MPI_Comm) LAMMPS was compiled with: 4 for MPICH-like MPIs and the serial STUBS
    (reported as 0 then), 8 for Open MPI."""
    integer_sizes: str
    """LAMMPS_SMALLBIG, LAMMPS_BIGBIG or LAMMPS_SMALLSMALL, from the sizes of its integers."""
    old_cxx_abi: bool
    """Compiled with libstdc++'s pre-C++11 string ABI (the manylinux2014 wheels before 2025)."""
    missing: tuple[str, ...] = ()
    """What runs need and the probe found missing (``PYTHON_METHODS``, ``PROBE_COMMANDS``)."""

    @property
    def label(self) -> str:
        return f"LAMMPS {version_label(self.version)} ({self.version}) from {self.module}"

    def has_package(self, name: str) -> bool:
        return name in self.packages


def _loaded_library(handle) -> Path | None:
    """Path of the shared library behind a ctypes handle, from the process' memory map (Linux)."""
    name = Path(getattr(handle, "_name", "") or "").name
    maps = Path("/proc/self/maps")
    if name and maps.exists():
        for line in maps.read_text().splitlines():
            path = line.split(maxsplit=5)[-1] if line.count(" ") >= 5 else ""
            if path.startswith("/") and Path(path).name.startswith(name.split(".so")[0] + ".so"):
                return Path(path)
    given = Path(getattr(handle, "_name", "") or "")
    return given if given.is_absolute() and given.exists() else None


def _uses_old_cxx_abi(handle) -> bool:
    # utils::trim(const std::string &) exists in every supported LAMMPS; its mangled name says
    # which std::string the library was compiled with
    return hasattr(handle, "_ZN9LAMMPS_NS5utils4trimERKSs")


def probe(lmp) -> tuple[str, ...]:
    """What of ``PYTHON_METHODS`` and ``PROBE_COMMANDS`` the instance ``lmp`` lacks. Commands are
    probed only where LAMMPS reports errors as exceptions (a build without them would exit)."""
    missing = [f"lammps.{name}() in its Python module" for name in PYTHON_METHODS if not hasattr(lmp, name)]
    if not getattr(lmp, "has_exceptions", False):
        return tuple(missing)
    for label, commands in PROBE_COMMANDS:
        try:
            lmp.commands_string(commands)
        except Exception:  # LAMMPS' own error, raised by its Python module
            missing.append(label)
            if label.startswith(("the MOLECULE", "create_box")):
                break  # the other probes need the box
    return tuple(missing)


@functools.cache
def current_build() -> LammpsBuild:
    """Describe the LAMMPS the ``lammps`` module loads (one short-lived instance; collective
    under MPI, like every LAMMPS instance: call it on every rank)."""
    from deto_lammps.runtime.comm import Serial, preload_mpi, world

    preload_mpi()
    comm = world()
    import lammps

    try:
        args = ["-nocite", "-log", "none", "-screen", "none"]
        lmp = lammps.lammps(cmdargs=args) if isinstance(comm, Serial) else lammps.lammps(cmdargs=args, comm=comm)
    except OSError as err:  # the module imports, but the shared library it dlopens is not there
        raise UnsupportedLammps(missing_library_message(Path(lammps.__file__).parent, err)) from None
    try:
        tagint, bigint = lmp.extract_setting("tagint"), lmp.extract_setting("bigint")
        sizes = "LAMMPS_SMALLSMALL" if bigint == 4 else "LAMMPS_BIGBIG" if tagint == 8 else "LAMMPS_SMALLBIG"
        build = LammpsBuild(
            version=int(lmp.version()),
            packages=frozenset(lmp.installed_packages),
            module=Path(lammps.__file__).parent,
            library=_loaded_library(lmp.lib),
            mpi_comm_bytes=int(lmp.lib.lammps_config_has_mpi_support()),
            integer_sizes=sizes,
            old_cxx_abi=_uses_old_cxx_abi(lmp.lib),
            missing=probe(lmp),
        )
    finally:
        lmp.close()
    return build


def missing_library_message(module: Path, err: OSError) -> str:
    """Why the LAMMPS Python module at ``module`` cannot start LAMMPS (``err``: the dlopen
    failure) and how to get the library. Debian's and Ubuntu's python3-lammps load
    liblammps.so, which only their liblammps-dev package installs."""
    return (f"the LAMMPS Python module {module} cannot load the LAMMPS shared library: {err}. With Debian's or "
            "Ubuntu's python3-lammps, install liblammps-dev as well (it provides liblammps.so: apt install "
            "liblammps-dev); or use the lammps wheel instead (pip install lammps); a site build: put the folder "
            "of liblammps.so on LD_LIBRARY_PATH (docs/guides/site-lammps.md)")


def check_supported(build: LammpsBuild) -> None:
    """Refuse (``UnsupportedLammps``, one line) a LAMMPS older than ``MINIMUM_VERSION`` or one
    that lacks what runs need."""
    if build.version >= MINIMUM_VERSION and not build.missing:
        return
    why = []
    if build.version < MINIMUM_VERSION:
        why.append(f"is older than the oldest LAMMPS deto_lammps supports, {version_label(MINIMUM_VERSION)} "
                   f"({MINIMUM_VERSION})")
    if build.missing:
        why.append(f"lacks {'; '.join(build.missing)}")
    else:
        why.append("untested (a probe of what runs use found nothing missing)")
    raise UnsupportedLammps(
        f"{build.label} {', '.join(why)}. Install the lammps wheel (pip install lammps) or "
        "point Python at a newer LAMMPS build (docs/guides/site-lammps.md)"
    )
