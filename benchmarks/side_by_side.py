"""Whole optimisations timed side by side with the exact reference loop, as ratios robust to the machine's load.

    python benchmarks/side_by_side.py                      # base case: default, text, no predictor, newton; 3 runs each
    python benchmarks/side_by_side.py --once text no-predictor   # the table of docs/performance.md (~25 min)
    python benchmarks/side_by_side.py --only default --repeats 1 --case cases/quick.toml --out /tmp/sbs

A 2-core machine's speed varies by tens of % from one run to the next (other work, turbo,
caches), so an absolute time measured alone says little. Here every run of a setting starts at
the same moment as a run of ``benchmarks/reference_loop.py`` (an exact textbook loop, one core
each, BLAS on one thread for both), and the figure is the ratio of their wall times: what slows
the one slows the other. Each setting runs ``--repeats`` times; the table gives medians. Accuracy
is against the exact optimum (the reference loop's c) and the exact 0-1 design (the ``newton``
setting's, always run). Writes ``side_by_side.csv`` (every run) and ``summary.csv`` (medians).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from deto_lammps.io.dumps import read_dump  # noqa: E402
from deto_lammps.optim.zero_one import fraction_differing  # noqa: E402

SETTINGS = {
    "default": [],
    "text": ["solver.bond_coefficients=text"],
    "no-predictor": ["solver.predictor=false"],
    "newton": ["solver.engine=newton"],
}
ONE_THREAD = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def pair(case: Path, overrides: list[str], folder: Path) -> tuple[float, float, dict]:
    """One run of ``deto run`` and one of the reference loop, started together; their wall times (s)."""
    env = {**os.environ, **ONE_THREAD}
    run = [sys.executable, "-m", "deto_lammps.cli", "run", str(case), "--out", str(folder), "--overwrite", "--quiet",
           "--set", "output.dump_every=0", "--set", "output.pictures=false"]
    for o in overrides:
        run += ["--set", o]
    ref_out = folder.with_name(folder.name + "-reference.json")
    ref = [sys.executable, str(ROOT / "benchmarks" / "reference_loop.py"), "--case", str(case), "--out", str(ref_out)]
    t0 = time.perf_counter()
    procs = {"deto": subprocess.Popen(run, env=env, stderr=subprocess.PIPE, text=True),
             "reference": subprocess.Popen(ref, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)}
    walls = {}
    while len(walls) < 2:
        for name, proc in procs.items():
            if name not in walls and proc.poll() is not None:
                walls[name] = time.perf_counter() - t0
                if proc.returncode:
                    raise SystemExit(f"{name} failed ({proc.returncode}): {proc.stderr.read()[-500:]}")
        time.sleep(0.05)
    return walls["deto"], walls["reference"], json.loads(ref_out.read_text())


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--case", type=Path, default=ROOT / "cases" / "simply_supported.toml")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "side_by_side")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--only", nargs="*", help="subset of settings: " + " ".join(SETTINGS))
    p.add_argument("--once", nargs="*", default=[], help="settings to run once only (each pair takes the reference's time)")
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    names = args.only or list(SETTINGS)
    names = ["newton"] + [n for n in names if n != "newton"]
    runs = []
    for repeat in range(args.repeats):
        for name in names:
            if repeat and name in args.once:
                continue
            folder = args.out / f"{name}-{repeat + 1}"
            wall, ref_wall, ref = pair(args.case, SETTINGS[name], folder)
            s = json.loads((folder / "summary.json").read_text())
            with open(folder / "history.csv") as fh:
                steps = sum(int(r["minimizer_iterations"]) for r in csv.DictReader(fh)) if s["engine"] == "lammps" else ""
            runs.append({"setting": name, "run": repeat + 1, "wall_seconds": wall, "reference_seconds": ref_wall,
                         "ratio": wall / ref_wall, "iterations": s["iterations"], "reference_iterations": ref["iterations"],
                         "c": s["c"], "c_vs_exact": s["c"] / ref["c"] - 1, "fire_steps": steps,
                         "folder": folder.name})
            print(f"{name:13s} run {repeat + 1}: {wall:6.1f} s beside the reference's {ref_wall:6.1f} s = "
                  f"{wall / ref_wall:.3f} x; {s['iterations']} iterations (reference {ref['iterations']}), "
                  f"c {s['c']:.7f} ({s['c'] / ref['c'] - 1:+.1e})", flush=True)
    exact01 = read_dump(args.out / "newton-1" / "final_01.dump")[1]["chi"]
    for r in runs:
        r["design_01_differs"] = fraction_differing(read_dump(args.out / r["folder"] / "final_01.dump")[1]["chi"], exact01)
    with open(args.out / "side_by_side.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(runs[0]))
        w.writeheader()
        w.writerows([{k: f"{v:.6g}" if isinstance(v, float) else v for k, v in r.items()} for r in runs])
    rows = []
    for name in names:
        mine = [r for r in runs if r["setting"] == name]
        med = {k: statistics.median(r[k] for r in mine) for k in ("ratio", "wall_seconds", "reference_seconds")}
        rows.append({"setting": name, "runs": len(mine), "median_ratio": med["ratio"],
                     "ratios": " ".join(f"{r['ratio']:.3f}" for r in mine),
                     "median_wall_seconds": med["wall_seconds"], "median_reference_seconds": med["reference_seconds"],
                     "iterations": mine[0]["iterations"], "reference_iterations": mine[0]["reference_iterations"],
                     "fire_steps": mine[0]["fire_steps"], "c": mine[0]["c"], "c_vs_exact": mine[0]["c_vs_exact"],
                     "design_01_differs": mine[0]["design_01_differs"]})
    with open(args.out / "summary.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows([{k: f"{v:.6g}" if isinstance(v, float) else v for k, v in r.items()} for r in rows])
    print("\n| setting | median ratio (runs) | median wall (s) | reference (s) | iterations | FIRE steps | c vs exact | 0-1 differs |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['setting']} | {r['median_ratio']:.3f} ({r['ratios']}) | {r['median_wall_seconds']:.1f} | "
              f"{r['median_reference_seconds']:.1f} | {r['iterations']} (exact {r['reference_iterations']}) | "
              f"{r['fire_steps']} | {r['c_vs_exact']:+.1e} | {100 * r['design_01_differs']:.1f} % |")
    print(args.out / "summary.csv")


if __name__ == "__main__":
    main()
