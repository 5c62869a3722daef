"""deto_lammps: Discrete Element Topology Optimisation (O'Shaughnessy, Masoero, Gosling 2022)
driven by LAMMPS. Units: mm, mg, us, kN (energy J, stress GPa)."""

__version__ = "0.1.0"

__all__ = ["Case", "CaseError", "Result", "load_case", "optimize", "sweep", "__version__"]

# Imported on first use (PEP 562): ``deto`` starts without pulling in LAMMPS, scipy and Dask,
# so that it listens for a batch system's signals within milliseconds (runtime/early_signals.py).
_EXPORTS = {"Case": "setup.case", "CaseError": "setup.case", "load_case": "setup.case", "Result": "optim.result",
            "optimize": "optim.run", "sweep": "apps.sweeps"}


def __getattr__(name: str):
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module 'deto_lammps' has no attribute {name!r}")
