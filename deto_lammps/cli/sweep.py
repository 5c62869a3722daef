"""``deto sweep SWEEP``: every case of a sweep file, one folder each, resumable."""

from __future__ import annotations

import signal
import sys
from pathlib import Path

from deto_lammps.cli.common import EXIT_FAILED, EXIT_OK, CommandError
from deto_lammps.setup.case import CaseError


def add_parser(sub) -> None:
    sweep = sub.add_parser("sweep", help="run every case of a sweep file (resumable)",
                           description="Run a parameter sweep: one folder per case, results.csv, sweep.png, "
                           "designs.png. Finished cases are skipped, so re-running resumes.")
    sweep.add_argument("sweep", type=Path, help="sweep file (TOML), e.g. sweeps/volume_fraction.toml")
    sweep.add_argument("--out", type=Path, help="output folder (default: ./<sweep name>)")
    sweep.add_argument("--scheduler", metavar="ADDRESS",
                       help="Dask scheduler to use (tcp://host:8786), or 'sequential' to run without Dask; "
                       "default: the sweep file's [cluster], else a LocalCluster with one worker per core")
    sweep.add_argument("--workers", type=int, help="LocalCluster worker processes (default: cores)")
    sweep.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                       help="override applied to every case of the sweep (repeatable)")


def _as_interrupt(signum, frame):
    raise KeyboardInterrupt


def main(args, parser) -> int:
    from deto_lammps.apps.sweeps import SweepInterrupted, load_sweep, run_sweep

    try:
        sweep = load_sweep(args.sweep, args.overrides)
    except CaseError as err:
        raise CommandError(str(err)) from None
    out = args.out or Path(sweep.name)
    print(f"deto: sweep {sweep.name}: {len(sweep.points)} cases from {sweep.case}, output {out}", flush=True)
    for signum in (signal.SIGTERM, signal.SIGUSR1):  # a scheduler stopping the controller: as Ctrl-C
        signal.signal(signum, _as_interrupt)
    try:
        rows = run_sweep(sweep, out, scheduler=args.scheduler, workers=args.workers)
    except SweepInterrupted as err:
        print(f"deto: {err}: deto sweep {args.sweep} --out {out}", file=sys.stderr)
        return 128 + signal.SIGINT
    failed = [r["name"] for r in rows if r.get("status") != "converged"]
    print(f"deto: {len(rows) - len(failed)}/{len(rows)} converged; table {out / 'results.csv'}"
          + (f"; not converged: {', '.join(failed)}" if failed else ""))
    return EXIT_OK if not failed else EXIT_FAILED
