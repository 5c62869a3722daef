"""The package's one error for bad input, importable from every layer."""


class CaseError(ValueError):
    """A case that cannot be run as written; the message names the key, the value and what is allowed."""


class UnsupportedLammps(RuntimeError):
    """The LAMMPS found cannot run deto_lammps; the message names its version, the minimum and what it lacks."""
