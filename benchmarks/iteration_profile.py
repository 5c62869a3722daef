"""Where a design iteration's time goes, on the LAMMPS engine.

    python benchmarks/iteration_profile.py                      # base case, 150 iterations
    python benchmarks/iteration_profile.py --iterations 50 --set solver.ftol=1e-4

Phases: LAMMPS ``minimize``; writing the bond coefficients (format + parse); gathering
positions; the rest of the loop (objective, sensitivity, filter, OC, history, dumps).
Writes iteration_profile.csv.
"""

from __future__ import annotations

import argparse
import csv
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from deto_lammps.optim.run import optimize  # noqa: E402
from deto_lammps.setup.case import load_case  # noqa: E402
from deto_lammps.setup.problem import resolve_model  # noqa: E402
from deto_lammps.solvers import make_engine  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--case", type=Path, default=ROOT / "cases" / "simply_supported.toml")
    p.add_argument("--iterations", type=int, default=150)
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "iteration_profile")
    args = p.parse_args()
    case = load_case(args.case, [f"optimizer.max_iterations={args.iterations}", "output.pictures=false",
                                 "output.zero_one=false", *args.overrides])
    model = resolve_model(case)
    engine = make_engine(case, model)
    loop = {"seconds": 0.0}

    def tally(row, chi, eq):
        loop["seconds"] += row["seconds"]

    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        result = optimize(case, out=Path(tmp) / "run", engine=engine, callback=tally)
        wall = time.perf_counter() - t
    engine.close()
    phases = dict(engine.timings)
    inside = sum(phases.values())
    phases["loop outside the engine (objective, sensitivity, filter, OC, history, dumps)"] = loop["seconds"] - inside
    phases["setup and final output (not per iteration)"] = wall - loop["seconds"]
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "iteration_profile.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["phase", "seconds", "share_of_iterations", "ms_per_iteration"])
        for name, sec in phases.items():
            share = sec / loop["seconds"] if "setup" not in name else float("nan")
            w.writerow([name, f"{sec:.4f}", f"{share:.4f}", f"{1e3 * sec / result.iterations:.3f}"])
            print(f"{name:80s} {sec:8.3f} s  {100 * share:6.2f} %  {1e3 * sec / result.iterations:8.3f} ms/it")
    print(f"{result.iterations} iterations, {wall:.1f} s wall; outside LAMMPS minimize: "
          f"{100 * (1 - phases['minimize'] / loop['seconds']):.2f} % of the iterations' time")


if __name__ == "__main__":
    main()
