"""``deto curve DIR|CASE``: the load-displacement curve of a design."""

from __future__ import annotations

import sys
from pathlib import Path

from deto_lammps.cli.common import EXIT_OK, CommandError


def add_parser(sub) -> None:
    curve = sub.add_parser(
        "curve", help="the load-displacement curve of a run's design (or of a case's uniform design)",
        description="Ramp the controlled displacement (or the load) of a run's final design, its 0-1 design, or a "
        "case file's uniform start design, with an equilibrium at each step: curve.csv (step, scale, displacement "
        "mm, reaction kN, strain_energy J, c J, and the estimated relative error of each: error_displacement, "
        "error_reaction, error_strain_energy, error_c), curve.json (initial stiffness, peak reaction = strength, "
        "displacement at the peak, why it ended early, and error_estimates of each) and curve.png.")
    curve.add_argument("source", type=Path, help="output folder of a run, or a case file")
    curve.add_argument("--design", default="final", help="for a run folder: final (default) or 01")
    curve.add_argument("--steps", type=int, default=20, help="equal steps from rest to --to (default 20)")
    curve.add_argument("--to", type=float, help="end of the ramp: imposed displacement in mm (displacement control) "
                       "or load in kN (force control); default the case's own")
    curve.add_argument("--out", type=Path, help="folder to write (default: DIR/curve, DIR/curve_01, or ./<case>_curve)")
    curve.add_argument("--load-case", metavar="NAME", help="with several load cases: which one (default: the first)")
    curve.add_argument("--quiet", action="store_true", help="no line per step")
    curve.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                       help="override a case value, e.g. --set material.law=tanh --set material.a=20 "
                       "--set solver.engine=newton (repeatable)")


def _step_line(row: dict) -> None:
    print(f"step {row['step']:4d}  displacement = {row['displacement']:.6g} mm  reaction = "
          f"{row['reaction']:.6g} kN  U = {row['strain_energy']:.6g} J", flush=True)


def main(args, parser) -> int:
    from deto_lammps.apps.curves import CurveError, curve_of

    try:
        curve, folder = curve_of(args.source, args.design, args.overrides, args.steps, args.to, args.out,
                                 args.load_case, None if args.quiet else _step_line)
    except CurveError as err:
        raise CommandError(str(err)) from None
    s = curve.summary()
    if curve.ended:
        print(f"deto: {curve.ended}", file=sys.stderr)
    peak = "" if s["peak_reaction"] is None else (
        f"peak {s['peak_reaction']:.6g} kN at {s['displacement_at_peak']:.6g} mm"
        + (" (where the curve ended)" if curve.ended and s["peak_is_last_point"]
           else " (the last point: the peak lies further)" if s["peak_is_last_point"] else ""))
    largest = [v for v in s["error_estimates"]["largest"].values() if v is not None]
    errors = f"; estimated relative errors up to {max(largest):.2g} (curve.csv error_*)" if largest else ""
    print(f"deto: curve of {args.source}: initial stiffness {s['initial_stiffness']:.6g} kN/mm, {peak}{errors}; "
          f"wrote {folder}/curve.csv, curve.json, curve.png")
    return EXIT_OK
