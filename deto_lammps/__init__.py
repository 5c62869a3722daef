"""deto_lammps: Discrete Element Topology Optimisation (O'Shaughnessy, Masoero, Gosling 2022)
driven by LAMMPS. Units: mm, mg, us, kN (energy J, stress GPa)."""

__version__ = "0.1.0"

from .case import Case, CaseError, load_case  # noqa: E402
from .optimize import Result, optimize  # noqa: E402
from .sweeps import sweep  # noqa: E402

__all__ = ["Case", "CaseError", "Result", "load_case", "optimize", "sweep", "__version__"]
