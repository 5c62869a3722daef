"""``deto fracture RUN``: a run's 0-1 design broken in a LAMMPS bonded-particle (BPM) run."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from deto_lammps.cli.common import EXIT_FAILED, EXIT_OK, CommandError


def add_parser(sub) -> None:
    p = sub.add_parser(
        "fracture", help="break a run's 0-1 design in a LAMMPS bonded-particle (BPM) run",
        description="Build the 0-1 design of a finished run as a LAMMPS BPM network (bond_style bpm/spring: the "
        "run's harmonic bonds, F = k (r - r0), each breaking at the critical strain; pair_style bpm/spring contact "
        "between unbonded particles), hold its supports and load each loaded particle with its share of the run's "
        "load, the load's displacement ramped at a slow, damped, constant speed (under displacement control the "
        "supports moved along the imposed displacement) until it fails. Writes RUN/fracture/curve.csv "
        "(displacement mm, force kN, bonds_broken), summary.json (design_load, first_break_load, peak_load kN, "
        "broken_at_peak, the rates and the two-rate check), curve.png, cracked.png and the OVITO dumps atoms.dump "
        "(per-atom damage), bonds.dump (intact bonds) and broken.dump (broken bonds). Only the harmonic law maps "
        "onto bpm/spring; a run of another law is refused. Exit 1 when no bond broke up to the cap or the two "
        "rates' peaks differ by more than 3 %.")
    p.add_argument("run", type=Path, help="output folder of a finished run (with case.toml and final_01.dump)")
    p.add_argument("--critical-strain", type=float, metavar="EPS",
                   help="bond strain |r - r0| / r0 at which a bond breaks (default: the case's [[constraints]] "
                   "kind = \"strain\" limit; required without one)")
    p.add_argument("--rate", type=float, metavar="MM_PER_US",
                   help="ramp speed in mm/us (default: the linear estimate of the first break reached after 20 "
                   "periods of the structure's lowest mode)")
    p.add_argument("--check-rate", action=argparse.BooleanOptionalAction, default=True,
                   help="also ramp at half the rate and check that the peak loads agree within 3 %% (default: on)")
    p.add_argument("--max-displacement", type=float, metavar="MM",
                   help="displacement cap of the ramp, mm (default: 5 x the linear estimate of the first break's)")
    p.add_argument("--out", type=Path, help="folder to write (default: RUN/fracture)")
    p.add_argument("--load-case", metavar="NAME", help="with several load cases: which one (default: the first)")


def main(args, parser) -> int:
    from deto_lammps.apps.fracture import FractureError, fracture_of
    from deto_lammps.runtime.comm import world
    from deto_lammps.solvers.lammps.runtime import finalize_mpi

    comm = world()
    try:
        s, folder = fracture_of(args.run, args.critical_strain, args.rate, args.out, args.load_case,
                                args.check_rate, args.max_displacement, comm=comm)
    except FractureError as err:
        raise CommandError(str(err)) from None
    status = _report(args, s, folder) if comm.Get_rank() == 0 else _status(s)
    finalize_mpi()  # every rank arrives once rank 0 has written its files and pictures: end together
    return status


def _status(s: dict) -> int:
    """Failed where no bond broke or the two-rate check fails (the same on every rank)."""
    check = s["rate_check"]
    return EXIT_FAILED if s["first_break_load"] is None or (check is not None and not check["holds"]) else EXIT_OK


def _report(args, s: dict, folder) -> int:
    """Rank 0's lines on the run, and its exit status (``_status``)."""
    first = s["first_break_load"]
    print(f"deto: fracture of {args.run} at critical strain {s['critical_strain']:g}: design load "
          f"{s['design_load']:.4g} kN, first break at {first:.4g} kN, peak {s['peak_load']:.4g} kN with "
          f"{s['broken_at_peak']} bonds broken (" if first is not None else
          f"deto: fracture of {args.run}: no bond broke up to {s['max_displacement']:.4g} mm (peak "
          f"{s['peak_load']:.4g} kN; ", end="")
    print(f"ended: {s['ended']}); wrote {folder}/curve.csv, summary.json, curve.png, cracked.png, atoms.dump, "
          "bonds.dump, broken.dump")
    check = s["rate_check"]
    if check is not None:
        verdict = "holds" if check["holds"] else "FAILS"
        print(f"deto: rate check {verdict}: peaks {check['peak_loads'][0]:.4g} and {check['peak_loads'][1]:.4g} kN at "
              f"{check['rates'][0]:.3g} and {check['rates'][1]:.3g} mm/us differ by "
              f"{100 * check['relative_difference']:.2f} % (tolerance {100 * check['tolerance']:.0f} %)")
        if not check["holds"]:
            print("deto: the ramp is not quasi-static: lower --rate", file=sys.stderr)
    return _status(s)
