"""``deto export DIR``: a design of a run folder as a standalone LAMMPS input."""

from __future__ import annotations

from pathlib import Path

from deto_lammps.cli.common import EXIT_OK, CommandError


def add_parser(sub) -> None:
    export = sub.add_parser(
        "export", help="write a design as a standalone LAMMPS input (design.data, in.design)",
        description="Write one design of a run folder as a LAMMPS data file with every bond's coefficients "
        "and an input that finds its equilibrium and prints 'deto: c = ... J': run it with "
        "'lmp -in in.design' (or under mpiexec) in the folder written.")
    export.add_argument("dir", type=Path, help="output folder of a run")
    export.add_argument("--design", default="final",
                        help="final (default), 01 (the 0-1 design) or an iteration number that has a dump")
    export.add_argument("--out", type=Path, help="folder to write (default: DIR/lammps)")
    export.add_argument("--ftol", type=float, help="force tolerance relative to the largest load (default: the run's "
                        "solver.ftol); the export starts from rest, so e.g. 1e-5 brings its c to the run's")
    export.add_argument("--load-case", metavar="NAME",
                        help="for a run with several load cases: whose loads the input applies (default: the first)")
    export.add_argument("--bond-table", action="store_true",
                        help="write the bond law as bond_style table (bonds.table) instead of its own style or the "
                        "bond_style deto plugin: for a LAMMPS without the PLUGIN package, e.g. an older one")
    export.add_argument("--table-points", type=int, metavar="N",
                        help="rows per bond table with --bond-table (default 201: c within 4e-8 of the exact law's)")


def main(args, parser) -> int:
    from deto_lammps.apps.export import ExportError, export_design

    try:
        folder = export_design(args.dir, args.design, args.out, args.ftol, args.load_case, args.bond_table,
                               **({"table_points": args.table_points} if args.table_points else {}))
    except ExportError as err:
        raise CommandError(str(err)) from None
    print(f"deto: wrote {folder}: run it with  cd {folder} && lmp -in in.design")
    return EXIT_OK
