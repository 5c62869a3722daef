"""The responses an optimisation minimises or limits, one module per kind, registered by kind.

``response_of(spec, problem, names, key)`` builds the registered class for ``spec.kind`` (the
case's ``[objective]`` or one ``[[constraints]]`` entry) by its ``from_spec``. The registry and
the base class live in ``base``; importing this package imports every response module, which
registers its kind.
"""

from deto_lammps.optim.responses import strain  # noqa: F401 - registers "strain"
from deto_lammps.optim.responses.base import HOLDS_TOLERANCE, RESPONSES, Response, register, response_of

__all__ = ["HOLDS_TOLERANCE", "RESPONSES", "Response", "register", "response_of"]
