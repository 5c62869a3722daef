"""Three dimensions: the shipped 3D cases to convergence, the one-layer slab against the 2D
beam, and the OC damping that makes 3D cantilevers converge.

    python benchmarks/three_d.py            # about 15 minutes on 2 cores
    python benchmarks/three_d.py --big      # also cantilever3d at 90 x 34 x 7 (21,301 spheres, ~40 min)
    python benchmarks/three_d.py --reuse    # redo only the tables and pictures

1. ``cases/cantilever3d.toml``, ``cases/beam3d.toml``, ``cases/slab.toml`` and ``cases/quick.toml``
   run with ``deto run`` (default preset, LAMMPS), two at a time: iterations, wall time, FIRE steps,
   c, c of the 0-1 design, peak memory.
2. slab against quick: the same design iteration for iteration (largest chi difference, c).
3. A 30 x 12 x 3 cantilever at the paper's damping 0.5 and at 0.3: where the design falls into a
   period-2 cycle (summary.json ``cycle_since_iteration``) and where it converges.
4. FIRE steps per design iteration against N over the converged cantilevers (1,062, 6,843 and,
   with ``--big``, 21,301 spheres), with the fitted exponent: the input of the README's plan for
   1e6 and 1e7 spheres (with benchmarks/scaling.py --lattice fcc for the cost of a step).

Writes docs/validation/three_d.md, docs/figures/three_d_*.png and benchmarks/results/three_d/.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from validation_page import write_page  # noqa: E402

from deto_lammps.io.dumps import read_dump
from deto_lammps.io.history import read_history  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "three_d"
FIGURES = ROOT / "docs" / "figures"
# a tenth of the load: the 30 mm cantilever at chi = 0.3 would otherwise bend by a tenth of its span
SMALL = ["geometry.nelx=30", "geometry.nely=12", "geometry.nelz=3", "loads.0.force=[0.0, -0.01, 0.0]",
         "optimizer.max_iterations=600", "output.dump_every=0"]
RUNS = {
    "cantilever3d": ("cases/cantilever3d.toml", []),
    "beam3d": ("cases/beam3d.toml", []),
    "slab": ("cases/slab.toml", []),
    "quick": ("cases/quick.toml", []),
    "small_damping_0.5": ("cases/cantilever3d.toml", SMALL + ["optimizer.damping=0.5"]),
    "small_damping_0.3": ("cases/cantilever3d.toml", SMALL + ["optimizer.damping=0.3"]),
    "cantilever3d_21k": ("cases/cantilever3d.toml", ["geometry.nelx=90", "geometry.nely=34", "geometry.nelz=7",
                                                     "optimizer.max_iterations=1000", "output.dump_every=100"]),
}
CANTILEVERS = ["small_damping_0.3", "cantilever3d", "cantilever3d_21k"]


def run(name: str) -> dict:
    case, overrides = RUNS[name]
    out = OUT / name
    cmd = ["/usr/bin/time", "-f", "%M", sys.executable, "-m", "deto_lammps.cli", "run", case, "--out", str(out),
           "--overwrite", "--quiet"] + [a for o in overrides for a in ("--set", o)]
    t = time.perf_counter()
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t
    peak_kb = int(done.stderr.strip().splitlines()[-1]) if done.stderr.strip().splitlines()[-1].isdigit() else None
    (OUT / f"{name}.json").write_text(json.dumps({"wall_s": wall, "peak_rss_mb": peak_kb and peak_kb / 1024,
                                                  "returncode": done.returncode}))
    print(f"{name}: exit {done.returncode}, {wall:.0f} s", flush=True)
    return {}


def row(name: str) -> dict:
    s = json.loads((OUT / name / "summary.json").read_text())
    extra = json.loads((OUT / f"{name}.json").read_text())
    return {**s, **extra, "name": name}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--reuse", action="store_true", help="only rebuild the tables and pictures from earlier runs")
    p.add_argument("--workers", type=int, default=2, help="runs at a time (default 2, one per core)")
    p.add_argument("--big", action="store_true", help="also the 21,301-sphere cantilever (about 40 minutes)")
    p.add_argument("--only", nargs="*", choices=list(RUNS), help="run only these, reuse the others")
    args = p.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    if not args.reuse:
        names = (["cantilever3d_21k"] if args.big else []) + ["cantilever3d", "beam3d", "slab", "quick",
                                                               "small_damping_0.5", "small_damping_0.3"]
        names = args.only or names
        with ThreadPoolExecutor(args.workers) as pool:  # each run is its own process
            list(pool.map(run, names))
        (OUT / "meta.json").write_text(json.dumps({"workers": args.workers}))
    meta = json.loads((OUT / "meta.json").read_text()) if (OUT / "meta.json").exists() else {"workers": args.workers}
    rows = {name: row(name) for name in RUNS if (OUT / name / "summary.json").exists()}
    for name in ("cantilever3d", "beam3d", "slab"):
        for png in ("design", "design_01"):
            shutil.copy(OUT / name / f"{png}.png", FIGURES / f"three_d_{name}{'_01' if png == 'design_01' else ''}.png")

    lines = ["# Three dimensions: the shipped 3D cases", "",
             f"Measured by `python benchmarks/three_d.py --workers {meta['workers']}` on this machine (2 cores, one core per run,",
             "default preset: LAMMPS FIRE, `solver.accuracy = \"balanced\"`)." + (f" {meta['note']}" if "note" in meta else ""),
             "",
             "| case | spheres | bonds | status | iterations | wall (s) | FIRE steps | c (J) | c 0-1 (J) | peak memory (MB) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name in ("cantilever3d", "beam3d", "slab", "quick", "cantilever3d_21k"):
        if name not in rows:
            continue
        r = rows[name]
        lines.append(f"| `{name}` | {r['n_particles']} | {r['n_bonds']} | {r['status']} | {r['iterations']} | "
                     f"{r['wall_seconds']:.1f} | {r['minimizer_iterations']} | {r['c']:.6g} | {r['c_01']:.6g} | "
                     f"{r['peak_rss_mb']:.0f} |")
    _, slab = read_dump(OUT / "slab" / "final.dump")
    _, quick = read_dump(OUT / "quick" / "final.dump")
    hs, hq = read_history(OUT / "slab" / "history.csv"), read_history(OUT / "quick" / "history.csv")
    n = min(len(hs["c"]), len(hq["c"]))
    lines += ["", "## The one-layer slab against the 2D beam", "",
              "`slab.toml` is `quick.toml`'s 30 x 10 beam as one FCC layer with z held on every sphere: the 3D",
              "lattice, selectors (`xmin-ymin`, `xmax-ymin`, `xmid-ymax`), LAMMPS in `dimension 3` without",
              "`enforce2d`, and 3D dumps, on a problem whose answer is the 2D one.", "",
              f"* iterations: slab {rows['slab']['iterations']}, quick {rows['quick']['iterations']}",
              f"* c: slab {rows['slab']['c']:.10g} J, quick {rows['quick']['c']:.10g} J "
              f"(relative difference {abs(rows['slab']['c'] / rows['quick']['c'] - 1):.1e})",
              f"* largest difference of c over the first {n} iterations: "
              f"{np.max(np.abs(hs['c'][:n] / hq['c'][:n] - 1)):.1e} (relative)",
              f"* largest chi difference of the final designs: {np.max(np.abs(slab['chi'] - quick['chi'])):.1e}",
              "", "## OC damping in 3D", "",
              f"A 30 x 12 x 3 version of `cantilever3d.toml` ({rows['small_damping_0.3']['n_particles']} spheres, "
              "0.01 kN) at the paper's damping 0.5 and at 0.3:", "",
              "| damping | status | iterations | period-2 cycle from iteration | c (J) |", "|---|---|---|---|---|"]
    for d in ("0.5", "0.3"):
        r = rows[f"small_damping_{d}"]
        lines.append(f"| {d} | {r['status']} | {r['iterations']} | {r['cycle_since_iteration'] or 'none'} | {r['c']:.6g} |")
    sizes = [rows[n] for n in CANTILEVERS if n in rows and rows[n]["status"] == "converged"]
    lines += ["", "## FIRE steps per design iteration against N", "",
              "The cantilevers of `cantilever3d.toml`'s proportions at three resolutions (default preset, converged):", "",
              "| spheres | load (kN) | iterations | FIRE steps, total | per design iteration | wall (s) | wall per iteration (s) |",
              "|---|---|---|---|---|---|---|"]
    for r in sizes:
        load = abs(r["resolved_case"]["loads"][0]["force"][1])
        lines.append(f"| {r['n_particles']} | {load:g} | {r['iterations']} | {r['minimizer_iterations']} | "
                     f"{r['minimizer_iterations'] / r['iterations']:.0f} | {r['wall_seconds']:.0f} | "
                     f"{r['wall_seconds'] / r['iterations']:.2f} |")
    if len(sizes) >= 2:
        n = np.array([r["n_particles"] for r in sizes], float)
        steps = np.array([r["minimizer_iterations"] / r["iterations"] for r in sizes])
        its = np.array([r["iterations"] for r in sizes], float)
        beta = np.polyfit(np.log(n), np.log(steps), 1)[0]
        gamma = np.polyfit(np.log(n), np.log(its), 1)[0]
        lines += ["", f"Fitted: FIRE steps per design iteration ~ N^{beta:.2f}, design iterations ~ N^{gamma:.2f}."]
        (OUT / "fit.json").write_text(json.dumps({"steps_exponent": beta, "iterations_exponent": gamma,
                                                  "n": n.tolist(), "steps_per_iteration": steps.tolist(),
                                                  "iterations": its.tolist()}))
    lines += ["", "## Pictures", ""]
    for name in ("cantilever3d", "beam3d", "slab"):
        lines += [f"`{name}`: final design (the solid part, chi >= 0.5, from three viewpoints; chi on the three",
                  "mid-planes), and its 0-1 design:", "",
                  f"![{name}](figures/three_d_{name}.png)", "", f"![{name} 0-1](figures/three_d_{name}_01.png)", ""]
    print(write_page("three_d", "\n".join(lines) + "\n", "python benchmarks/three_d.py"))


if __name__ == "__main__":
    main()
