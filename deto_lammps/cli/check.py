"""``deto check CASE``: validate a case and print it resolved, with every default."""

from __future__ import annotations

import json
import sys

from deto_lammps.cli.common import EXIT_FAILED, EXIT_OK, CommandError, add_case_arguments, read_case
from deto_lammps.setup.case import CaseError


def add_parser(sub) -> None:
    check = sub.add_parser("check", help="validate a case and print it resolved, with every default")
    add_case_arguments(check)


def main(args, parser) -> int:
    from deto_lammps.setup.problem import build_problem

    case = read_case(args.case, args.overrides)
    try:
        problem = build_problem(case)
    except CaseError as err:
        raise CommandError(str(err)) from None
    print(json.dumps(case.to_dict(), indent=2))
    extra = ""
    if len(problem.names) > 1:
        extra += f", {len(problem.names)} load cases ({', '.join(problem.names)})"
    if (~problem.design).any():
        extra += (f", passive: {int(problem.passive_solid.sum())} solid, {int(problem.passive_void.sum())} void; "
                  f"design particles hold mean chi {problem.design_volume_fraction():.4g}")
    lat = problem.lattice
    shape = f"{lat.kind} {lat.dim}D, " + " x ".join(f"{v:.4g}" for v in lat.extent) + " mm"
    print(f"# {lat.n_particles} particles, {lat.n_bonds} bonds ({shape}){extra}", file=sys.stderr)
    if case.solver.engine == "lammps":
        print(f"# {_lammps_line()}", file=sys.stderr)
    return EXIT_OK


def _lammps_line() -> str:
    """Which LAMMPS a run of this case would drive, and whether deto_lammps supports it."""
    from deto_lammps.errors import UnsupportedLammps
    from deto_lammps.solvers.lammps.build import check_supported, current_build

    try:
        build = current_build()
        check_supported(build)
    except UnsupportedLammps as err:
        raise CommandError(str(err), EXIT_FAILED) from None
    except (ImportError, OSError) as err:
        raise CommandError(f"the LAMMPS Python module cannot be loaded: {err}", EXIT_FAILED) from None
    return f"{build.label}: supported"
