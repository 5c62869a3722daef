"""``deto check CASE``: validate a case and print it resolved, with every default."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from deto_lammps.cli.common import EXIT_FAILED, EXIT_OK, CommandError, add_case_arguments, read_case
from deto_lammps.setup.case import CaseError


def add_parser(sub) -> None:
    check = sub.add_parser(
        "check", help="validate a case, print it resolved with every default, and show what each selector picks",
        description="Print the resolved case (every default included) as JSON on stdout. On stderr: one summary "
        "line (particles, bonds, load cases, passive particles), the memory a run needs, what accuracy each figure "
        "of a run will have (the preset's targets on the force and on each design iteration's estimated objective "
        "error; the final and 0-1 figures refined to 1e-5 or estimated only), then one line per support, load and passive "
        "region with the particles it picks: how many, and their positions (up to 6) or their bounding box, in "
        "mm. Writes a picture of the model with them marked (supports, loads as arrows, passive regions) and "
        "says where.")
    add_case_arguments(check)
    picture = check.add_mutually_exclusive_group()
    picture.add_argument("--picture", type=Path, metavar="PATH",
                         help="where to write the picture of the scene, in the format its suffix names (.png, .pdf, "
                         ".svg, ...; default: CASE_STEM.scene.png in the current directory)")
    picture.add_argument("--no-picture", action="store_true", help="write no picture")
    check.add_argument("--ranks", type=int, default=None, metavar="N",
                       help="MPI ranks on one node to estimate the memory for (default: this job's, 1 outside "
                       "mpiexec); a model that would not fit exits with status 2")


def main(args, parser) -> int:
    from deto_lammps.runtime.comm import MPI4PY_MISSING, mpi4py_installed
    from deto_lammps.solvers.memory import plan, predictor_choice, size_of_lattice
    from deto_lammps.setup.problem import build_problem

    from deto_lammps.setup.scene import describe_selections, folding_lines, format_selections, plane_entries

    if args.picture is not None:
        picture_format(args.picture)
    case = read_case(args.case, args.overrides)
    if args.ranks is not None and args.ranks < 1:
        raise CommandError(f"--ranks {args.ranks}: expected a whole number >= 1")
    try:
        fits_before_building(case, args.ranks)
        problem = build_problem(case)
        memory = plan(case, size_of_lattice(problem.lattice), args.ranks)
        entries = describe_selections(case, problem.reported)
    except CaseError as err:
        raise CommandError(str(err)) from None
    print(json.dumps(case.to_dict(), indent=2))
    extra = ""
    if len(problem.names) > 1:
        extra += f", {len(problem.names)} load cases ({', '.join(problem.names)})"
    if (~problem.design).any():
        extra += (f", passive: {int(problem.passive_solid.sum())} solid, {int(problem.passive_void.sum())} void; "
                  f"design particles hold mean chi {problem.design_volume_fraction():.4g}")
    lat = problem.reported.lattice
    shape = f"{lat.kind} {lat.dim}D, " + " x ".join(f"{v:.4g}" for v in lat.extent) + " mm"
    if case.geometry.domain:
        shape += f", cut to geometry.domain ({len(case.geometry.domain)} shapes)"
    print(f"# {lat.n_particles} particles, {lat.n_bonds} bonds ({shape}){extra}", file=sys.stderr)
    for line in folding_lines(problem):
        print(line, file=sys.stderr)
    entries += plane_entries(problem)
    print(f"# memory: {memory.estimate.describe()}", file=sys.stderr)
    if memory.changed:
        print(f"# memory: a run would go so: {memory.note()}", file=sys.stderr)
    choice = predictor_choice(case, memory)
    if choice is not None:
        print(f"# predictor: {choice}", file=sys.stderr)
    if (ranks := memory.estimate.ranks) > 1 and not mpi4py_installed():
        print(f"# ranks: a run on {ranks} MPI ranks is refused here: {MPI4PY_MISSING}", file=sys.stderr)
    if memory.estimate.tight:
        print("# memory: the estimate is above 80 % of what this node has available: the run may not fit",
              file=sys.stderr)
    for line in accuracy_lines(case, problem):
        print(f"# accuracy: {line}", file=sys.stderr)
    for line in format_selections(entries, lat.axes):
        print(line, file=sys.stderr)
    if not args.no_picture:
        print(f"# picture: {_picture(args, case, problem, entries)}", file=sys.stderr)
    if case.solver.engine == "lammps":
        print(f"# {_lammps_line()}", file=sys.stderr)
    return EXIT_OK


def accuracy_lines(case, problem) -> list[str]:
    """What accuracy each figure of a run of ``case`` will have (``optim.accuracy``): the
    loop's targets on the force and on the objective's estimated relative error, and whether the
    final and 0-1 figures are refined to ``accuracy.ACCURATE`` or carry their estimate only."""
    from deto_lammps.optim import accuracy
    from deto_lammps.optim.goals import is_posed
    from deto_lammps.optim.observers.nonlinearity import BUDGET_SECONDS, SOFTENING, compared
    from deto_lammps.setup.sections import ACCURACY_FTOL, ACCURACY_TARGET
    from deto_lammps.solvers.assembly import factorisation_seconds

    solver, lat = case.solver, problem.lattice
    preset, target = solver.accuracy, ACCURACY_TARGET[solver.accuracy]
    force = (f"|f| <= {solver.ftol:g} x the largest load" + ("" if solver.ftol == ACCURACY_FTOL[preset]
                                                           else f" (solver.ftol, over the preset's {ACCURACY_FTOL[preset]:g})"))
    posed = is_posed(case)
    what = "the objective (and c)" if posed else "c"
    how = ("chord steps on the factorisation the engine holds, then Newton rounds and the minimiser"
           if accuracy.affordable(problem, accuracy.REFINE_SECONDS) else
           "chord steps on the factorisation the engine holds; no Newton rounds: a factorisation of this model's "
           f"tangent takes over {accuracy.REFINE_SECONDS:g} s")
    seconds = factorisation_seconds(lat.dim * lat.n_particles, lat.dim)
    lines = [f"solver.accuracy = {preset!r}: every design iteration's equilibrium to {force}, and to an estimated "
             f"relative error of {what} of at most {target:g}, refined where above ({how}); history.csv's refined "
             "and error_* columns say what each iteration reached"]
    figures = "the final design's figures" + (" and the 0-1 design's" if case.output.zero_one else "")
    if accuracy.affordable(problem, accuracy.ONE_OFF_SECONDS):
        lines.append(f"{figures} ({'c, objective, constraints' if posed else 'c'}{', per load case' if len(problem.names) > 1 else ''}): refined to {accuracy.ACCURATE:g} relative whatever the "
                     "preset, or to what the engine can reach (summary.json's error_estimates: refined.reached)")
    else:
        lines.append(f"{figures}: estimated only, not refined (a factorisation of this model's tangent is estimated "
                     f"at {seconds:.0f} s, over {accuracy.ONE_OFF_SECONDS:g} s); each carries its estimate in "
                     "summary.json's error_estimates")
    lines.append(("reactions and constraints" if posed else "reactions") + " carry their estimates (error_* columns, "
                 "error_estimates) without a target of their own")
    compares = compared(case, problem)
    designs = "the final design's c" + (" and the 0-1 design's" if case.output.zero_one else "")
    if compares:
        lines.append(f"{designs} against the same design's at small displacements (summary.json's nonlinearity): "
                     f"a warning above {1 + SOFTENING:g} x, where a design softens under its load (buckling) and has "
                     "several equilibria, of which the figure is one")
    elif compares is False:
        lines.append(f"{designs} not compared with the small-displacement c (a factorisation of this model's tangent "
                     f"is estimated at {seconds:.0f} s, over {BUDGET_SECONDS:g} s): summary.json's nonlinearity is null")
    return lines


def _picture(args, case, problem, entries) -> Path:
    """Draw the scene into --picture (default ./CASE_STEM.scene.png); returns the path written."""
    from deto_lammps.io.pictures import plot_scene

    path = args.picture if args.picture is not None else Path(f"{args.case.stem}.scene.png")
    title = case.name + (f": {case.description}" if case.description else "")
    if len(title) > TITLE_LIMIT:  # one line of the picture's width, not a picture as wide as the text
        title = title[:TITLE_LIMIT - 1].rstrip() + "\u2026"
    try:
        return plot_scene(problem.reported.lattice, entries, path, title)
    except OSError as err:
        raise CommandError(f"cannot write the picture {path}: {err}", EXIT_FAILED) from None


TITLE_LIMIT = 120  # characters of the scene's title line


def picture_format(path: Path) -> str:
    """The file format of --picture PATH from its suffix, one matplotlib writes; else a
    ``CommandError`` (exit 2) listing those it writes."""
    from matplotlib.backend_bases import FigureCanvasBase

    # pgf is left out: matplotlib writes it only by running a LaTeX installation
    writable = sorted(set(FigureCanvasBase.get_supported_filetypes()) - {"pgf"})
    suffix = path.suffix.lower().lstrip(".")
    if suffix not in writable:
        given = f"suffix {path.suffix!r}" if path.suffix else "no suffix"
        raise CommandError(f"--picture {path}: {given}; the picture is written as one of "
                           f"{', '.join('.' + s for s in writable)} (e.g. {path.stem or 'scene'}.png)")
    return suffix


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



def fits_before_building(case, ranks: int | None = None) -> None:
    """Refuse (``ModelTooLarge``) a case whose model cannot fit in this node's memory, from its
    counts alone, before anything is allocated."""
    from deto_lammps.solvers.memory import ensure_lattice_fits, plan, size_of

    if case.geometry.domain:
        ensure_lattice_fits(case.geometry)
    else:
        plan(case, size_of(case.geometry), ranks)
