"""``deto plot DIR``: (re)draw the pictures of a run folder."""

from __future__ import annotations

from pathlib import Path

from deto_lammps.cli.common import EXIT_OK, CommandError


def add_parser(sub) -> None:
    plot = sub.add_parser("plot", help="(re)draw the pictures of a run folder", description="Write design.png, "
                          "convergence.png, design_01.png and stress.png (when stresses were dumped) into DIR.")
    plot.add_argument("dir", type=Path, help="output folder of a run")


def main(args, parser) -> int:
    if not (args.dir / "final.dump").exists() or not (args.dir / "summary.json").exists():
        raise CommandError(f"{args.dir} holds no finished run (final.dump and summary.json)")
    from deto_lammps.io.pictures import plot_run

    for png in plot_run(args.dir):
        print(png)
    return EXIT_OK
