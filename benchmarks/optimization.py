"""Whole optimisations on one case for several solver settings: c, design, iterations, time.

    python benchmarks/optimization.py                       # base case (135 x 45), all settings
    python benchmarks/optimization.py --jobs 2 --only linear fire-1e-3 fire-3e-4 fire-3e-4-text   # the speed table of docs/performance.md
    python benchmarks/optimization.py --case cases/quick.toml --out /tmp/bench-quick

Each setting runs as its own ``deto run`` process (its own LAMMPS), ``--jobs`` at a time. The
reference is the exact Newton engine; for every other setting the table gives the relative
difference of its final c from the reference c and the fraction of particles whose 0-1 state
differs from the reference 0-1 design. Writes ``optimization.csv`` and ``optimization.png``.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from deto_lammps.io.dumps import read_dump  # noqa: E402
from deto_lammps.optim.loop import evaluate  # noqa: E402
from deto_lammps.optim.zero_one import fraction_differing  # noqa: E402
from deto_lammps.setup.case import load_case  # noqa: E402
from deto_lammps.setup.problem import resolve_model  # noqa: E402
from deto_lammps.solvers.exact import NewtonEngine  # noqa: E402

SETTINGS = {
    "newton": ["solver.engine=newton"],
    "linear": ["solver.engine=linear"],
    "fire-3e-3": ["solver.ftol=3e-3"],
    "fire-1e-3": ["solver.ftol=1e-3"],
    "fire-3e-4": ["solver.ftol=3e-4"],
    # the default with one lever of issue 12 taken away each: the bond stiffness as text, no predictor
    "fire-3e-4-text": ["solver.ftol=3e-4", "solver.bond_coefficients=text"],
    "fire-3e-4-no-predictor": ["solver.ftol=3e-4", "solver.predictor=false"],
    "fire-1e-4": ["solver.ftol=1e-4"],
    "fire-1e-5": ["solver.ftol=1e-5"],
    "fire-1e-6": ["solver.ftol=1e-6"],
    "cg-1e-5": ["solver.min_style=cg", "solver.ftol=1e-5"],
    "fire-1e-5-cold": ["solver.ftol=1e-5", "solver.warm_start=false"],
}


def run(name, overrides, case, out, reuse):
    folder = out / name
    if reuse and (folder / "summary.json").exists():
        return name
    cmd = [sys.executable, "-m", "deto_lammps.cli", "run", str(case), "--out", str(folder), "--overwrite", "--quiet",
           "--set", "output.dump_every=0", "--set", "output.pictures=false"]
    for o in overrides:
        cmd += ["--set", o]
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    print(f"{name}: exit {proc.returncode}, {time.perf_counter() - t:.0f} s  {proc.stderr.strip()[-200:]}", flush=True)
    return name


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--case", type=Path, default=ROOT / "cases" / "simply_supported.toml")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "optimization")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--only", nargs="*", help="subset of settings: " + " ".join(SETTINGS))
    p.add_argument("--reuse", action="store_true", help="keep runs that already have a summary.json")
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    names = args.only or list(SETTINGS)
    if "newton" not in names:
        names = ["newton"] + names
    with ThreadPoolExecutor(args.jobs) as pool:
        list(pool.map(lambda n: run(n, SETTINGS[n], args.case, args.out, args.reuse), names))

    ref = json.loads((args.out / "newton" / "summary.json").read_text())
    ref_chi01 = read_dump(args.out / "newton" / "final_01.dump")[1]["chi"]
    ref_chi = read_dump(args.out / "newton" / "final.dump")[1]["chi"]
    model = resolve_model(load_case(args.case))
    rows = []
    for name in names:
        folder = args.out / name
        s = json.loads((folder / "summary.json").read_text())
        chi01 = read_dump(folder / "final_01.dump")[1]["chi"]
        chi = read_dump(folder / "final.dump")[1]["chi"]
        with open(folder / "history.csv") as fh:
            hist = list(csv.DictReader(fh))
        # the design's true objective: its c under the exact nonlinear equilibrium
        c_exact = evaluate(model, NewtonEngine(model, warm_start=False), chi)[2]
        minimizer = sum(float(r["minimizer_seconds"]) for r in hist)
        loop = sum(float(r["seconds"]) for r in hist)
        rows.append({
            "setting": name,
            "engine": s["engine"],
            "min_style": s["resolved_case"]["solver"]["min_style"] if s["engine"] == "lammps" else "",
            "ftol": s["resolved_case"]["solver"]["ftol"] if s["engine"] == "lammps" else "",
            "warm_start": s["resolved_case"]["solver"]["warm_start"],
            "converged": s["converged"],
            "iterations": s["iterations"],
            "c": s["c"],
            "c_rel_diff": s["c"] / ref["c"] - 1,
            "c_design_exact": c_exact,
            "c_design_exact_rel_diff": c_exact / ref["c"] - 1,
            "c_01": s["c_01"],
            "c_01_rel_diff": s["c_01"] / ref["c_01"] - 1,
            "design_01_differs": fraction_differing(chi01, ref_chi01),
            "max_chi_diff": float(np.abs(chi - ref_chi).max()),
            "wall_seconds": s["wall_seconds"],
            "seconds_per_iteration": s["wall_seconds"] / s["iterations"],
            "equilibrium_share": minimizer / loop,
            "fire_steps": sum(int(r["minimizer_iterations"]) for r in hist) if s["engine"] == "lammps" else "",
            "speed_vs_newton": ref["wall_seconds"] / s["wall_seconds"],
        })
    with open(args.out / "optimization.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: f"{v:.6g}" if isinstance(v, float) else v for k, v in r.items()})
    for r in rows:
        print(f"{r['setting']:16s} it {r['iterations']:5d}  c {r['c']:.7f}  dc/c {r['c_rel_diff']:+.2e}  exact {r['c_design_exact_rel_diff']:+.2e}  "
              f"0-1 differs {r['design_01_differs']:.4f}  {r['wall_seconds']:7.1f} s")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    for r in rows:
        if r["setting"] == "newton":
            continue
        err = max(abs(r["c_rel_diff"]), 1e-8)
        ax.scatter(r["wall_seconds"], err, color="C0" if r["engine"] == "lammps" else "C3")
        ax.annotate(r["setting"], (r["wall_seconds"], err), fontsize=8, xytext=(4, 2), textcoords="offset points")
    ax.axvline(ref["wall_seconds"], color="grey", ls=":", label=f"newton {ref['wall_seconds']:.0f} s")
    for level in (1e-2, 1e-3, 1e-4):
        ax.axhline(level, color="grey", lw=0.5)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time of the whole optimisation (s)")
    ax.set_ylabel("|c / c_newton - 1| of the final design")
    ax.set_title(f"{args.case.stem}: accuracy against time")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "optimization.png")
    print(args.out / "optimization.csv")


if __name__ == "__main__":
    main()
