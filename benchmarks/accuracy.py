"""The error estimates of a run's reported figures against their exact errors, at each accuracy preset.

    python benchmarks/accuracy.py                                   # every case and preset (~8 min, one core)
    python benchmarks/accuracy.py --cases quick inverter --presets balanced
    python benchmarks/accuracy.py --reuse                           # the table again from the run folders

For each case and preset, ``deto run CASE --out DIR --set solver.accuracy=PRESET`` runs in its
own process (``--child``: the CLI itself, with two hooks that record what ``deto run`` does not
write: the seconds spent in each refinement, ``optim.accuracy.refine``, and the final and 0-1
designs' chi at full precision). Every figure summary.json reports (c, objective, each constraint,
c_01, objective_01) is then compared with the exact value of its own design: the Newton engine
from rest (``solvers.exact.NewtonEngine``, residual to ~1e-14 kN) on the same chi. A row holds the
reported value, its estimate (summary.json's ``error_estimates``, relative), the true relative
error |reported - exact| / |exact| and whether the two agree: the estimate within a factor 10 of
the true error either way, or both below 1e-8. The cost columns: the refinement's rounds (of
three Newton steps and the engine's minimiser; ``refined`` / ``refined_01``) and seconds against
the run's wall time.

The inverter and the gripper at the default preset are their shipped runs; the other runs cap
the design iterations where a full run would take too long here (``CAPS``, in the table's
``run`` column). The 3D case is cases/cantilever3d.toml scaled down (``OVERRIDES``). Writes
``accuracy.csv`` in ``--results`` and prints the Markdown table of docs/performance.md. Units:
c in J, displacements in mm, seconds of wall time.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PRESETS = ("fast", "balanced", "accurate")
DEFAULT_PRESET = "balanced"
CASES = {"quick": "cases/quick.toml", "inverter": "cases/inverter.toml", "gripper": "cases/gripper.toml",
         "l_bracket": "cases/l_bracket.toml", "cantilever3d": "cases/cantilever3d.toml"}
OVERRIDES = {"cantilever3d": ["geometry.nelx=30", "geometry.nely=12", "geometry.nelz=4"]}
"""A 3D cantilever of a size that runs in a few minutes (the shipped one is 60 x 23 x 5)."""
CAPS = {("gripper", "accurate"): 100, ("l_bracket", None): 150, ("cantilever3d", None): 100}
"""Design iterations at most, per (case, preset) or (case, None) for every preset; the shipped
runs (inverter and gripper at the default preset) are never capped."""
FACTOR = 10.0
NEGLIGIBLE = 1e-8
EXACT_RESIDUAL = 1e-14  # kN


def cap_of(case: str, preset: str) -> int | None:
    if case in ("inverter", "gripper") and preset == DEFAULT_PRESET:
        return None
    return CAPS.get((case, preset), CAPS.get((case, None)))


def child(folder: Path, argv: list[str]) -> int:
    """``deto ARGV`` in this process, recording each refinement's seconds and the Result's designs."""
    from deto_lammps.cli import main
    from deto_lammps.optim import accuracy, run

    timings: list[dict] = []
    refine = accuracy.refine

    def timed_refine(*args, **kwargs):
        start = time.perf_counter()
        done = refine(*args, **kwargs)
        timings.append({"seconds": time.perf_counter() - start, "rounds": done.rounds})
        return done

    accuracy.refine = timed_refine
    optimize = run.optimize

    def optimize_and_keep(*args, **kwargs):
        result = optimize(*args, **kwargs)
        designs = {"chi": result.chi}
        if result.chi_01 is not None:
            designs["chi_01"] = result.chi_01
        np.savez(folder / "bench_designs.npz", **designs)
        return result

    run.optimize = optimize_and_keep  # cli.run imports it from optim.run when it runs
    status = main(argv)
    (folder / "bench_timings.json").write_text(json.dumps(timings))
    return status


def run_case(name: str, preset: str, folder: Path, reuse: bool) -> None:
    if reuse and (folder / "bench_designs.npz").exists():
        return
    argv = ["run", str(ROOT / CASES[name]), "--out", str(folder), "--overwrite", "--quiet",
            "--set", f"solver.accuracy={preset}", "--set", "output.pictures=false", "--set", "output.dump_every=0"]
    for o in OVERRIDES.get(name, []) + ([f"optimizer.max_iterations={cap}"] if (cap := cap_of(name, preset)) else []):
        argv += ["--set", o]
    folder.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(folder), "--", *argv]
    print(f"# {name} {preset}: deto {' '.join(argv[:2])} ... {' '.join(argv[4:])}", flush=True)
    done = subprocess.run(cmd, cwd=ROOT)
    if done.returncode not in (0, 1):
        raise SystemExit(f"{name} {preset}: deto run exited {done.returncode}")


def exact_figures(case, chi: np.ndarray) -> dict:
    """c, objective and constraints of design ``chi`` at the Newton engine's equilibrium from rest."""
    from deto_lammps.optim.goals import goals_of
    from deto_lammps.optim.loop import evaluate_all
    from deto_lammps.setup.problem import build_problem
    from deto_lammps.solvers import EquilibriumError
    from deto_lammps.solvers.exact import NewtonEngine

    problem = build_problem(case)
    goals = goals_of(case, problem)
    engines = [NewtonEngine(m, ftol=EXACT_RESIDUAL / m.load_scale, max_iterations=300) for m in problem.models]
    try:
        ev = evaluate_all(problem, engines, chi)
    except EquilibriumError as err:  # no exact equilibrium to compare with (e.g. a design that carries no load)
        nan = float("nan")
        return {"c": nan, "objective": nan, "constraints": [nan] * len(goals.constraints), "residual": nan,
                "why": str(err)}
    return {"c": ev.c, "objective": goals.objective.value(problem, ev),
            "constraints": [c.value(problem, ev) for c in goals.constraints],
            "residual": max(eq.residual for eq in ev.equilibria), "why": ""}


def agrees(estimate: float | None, true: float) -> bool:
    if estimate is None or not math.isfinite(estimate):
        return False
    if estimate <= NEGLIGIBLE and true <= NEGLIGIBLE:
        return True
    return true / FACTOR <= estimate <= FACTOR * true


def rows_of(name: str, preset: str, folder: Path) -> list[dict]:
    from deto_lammps.setup.case import case_from_dict

    summary = json.loads((folder / "summary.json").read_text())
    timings = json.loads((folder / "bench_timings.json").read_text())
    designs = np.load(folder / "bench_designs.npz")
    case = case_from_dict(summary["resolved_case"])
    est = summary.get("error_estimates") or {}
    exact = exact_figures(case, designs["chi"])
    exact_01 = exact_figures(case, designs["chi_01"]) if "chi_01" in designs and summary.get("c_01") is not None else None
    objective = summary.get("objective") or {}
    constraints = summary.get("constraints") or []
    cap = cap_of(name, preset)
    how = ["as shipped" if cap is None else f"cap {cap}"] + [o.split(".")[-1] for o in OVERRIDES.get(name, [])]
    if summary["status"] == "failed":
        how.append("failed")
    common = {"case": name, "preset": preset, "run": " ".join(how),
              "iterations": summary["iterations"], "status": summary["status"],
              "wall_seconds": summary["wall_seconds"]}
    refined = {"": (est.get("refined") or {}), "_01": (est.get("refined_01") or {})}
    order = [w for w in ("", "_01") if refined[w]]  # a failed run refines only its 0-1 design
    seconds = dict.fromkeys(("", "_01"), float("nan")) | {w: t["seconds"] for w, t in zip(order, timings)}
    if exact_01 is not None and exact_01["why"]:
        print(f"# {name} {preset}: no exact equilibrium of the 0-1 design: {exact_01['why']}", flush=True)
    figures = [("c", summary["c"], est.get("c"), exact["c"], "", exact)]
    if objective.get("kind") and objective["kind"] != "compliance":
        figures.append(("objective", objective.get("value"), est.get("objective"), exact["objective"], "",
                        exact))
    for i, (c, e) in enumerate(zip(constraints, est.get("constraints") or [None] * len(constraints))):
        figures.append((f"constraint_{i} ({c['kind']})", c["value"], e, exact["constraints"][i], "", exact))
    if exact_01 is not None:
        figures.append(("c_01", summary["c_01"], est.get("c_01"), exact_01["c"], "_01", exact_01))
        if objective.get("kind") and objective["kind"] != "compliance":
            figures.append(("objective_01", objective.get("value_01"), est.get("objective_01"),
                            exact_01["objective"], "_01", exact_01))
    rows = []
    for figure, value, estimate, exact_value, which, of in figures:
        if not math.isfinite(exact_value):
            true = float("nan")
        else:
            true = abs(value - exact_value) / abs(exact_value) if exact_value != 0 else (0.0 if value == 0 else math.inf)
        rows.append(common | {"figure": figure, "reported": value, "exact": exact_value,
                              "estimate": float("nan") if estimate is None else estimate, "true_error": true,
                              "agrees": agrees(estimate, true), "exact_residual_kN": of["residual"],
                              "refine_rounds": refined[which].get("rounds"), "refine_reached": refined[which].get("reached"),
                              "refine_seconds": seconds[which], "note": of["why"][:200]})
    return rows


def g(x, digits=2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a" if x is None or math.isnan(x) else "inf"
    if x == 0:
        return "0"
    return f"{x:.{digits}e}" if abs(x) < 1e-3 or abs(x) >= 1e4 else f"{x:.{digits + 4}g}"


def seconds_text(x: float) -> str:
    return "n/a" if math.isnan(x) else f"{x:.2f}"


def table(rows: list[dict]) -> str:
    out = ["| case | preset | run | figure | reported | exact | estimate | true error | agrees | refinement rounds, s | wall s |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        out.append(f"| {r['case']} | {r['preset']} | {r['run']}, {r['iterations']} it. | {r['figure']} | "
                   f"{g(r['reported'], 4)} | {g(r['exact'], 4)} | {g(r['estimate'])} | {g(r['true_error'])} | "
                   f"{'yes' if r['agrees'] else '**no**'} | {r['refine_rounds'] if r['refine_rounds'] is not None else '-'}, {seconds_text(r['refine_seconds'])} | "
                   f"{r['wall_seconds']:.1f} |")
    return "\n".join(out)


def main() -> int:
    if "--child" in sys.argv:
        i = sys.argv.index("--child")
        folder, argv = Path(sys.argv[i + 1]), sys.argv[sys.argv.index("--") + 1:]
        return child(folder, argv)
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    parser.add_argument("--presets", nargs="+", default=list(PRESETS), choices=list(PRESETS))
    parser.add_argument("--runs", type=Path, default=Path("/tmp/deto-accuracy-bench"), help="the run folders")
    parser.add_argument("--results", type=Path, default=ROOT / "benchmarks/results/accuracy")
    parser.add_argument("--reuse", action="store_true", help="keep run folders that finished")
    args = parser.parse_args()
    rows: list[dict] = []
    for name in args.cases:
        for preset in args.presets:
            folder = args.runs / f"{name}-{preset}"
            run_case(name, preset, folder, args.reuse)
            new = rows_of(name, preset, folder)
            print(table(new).split("\n", 2)[2], flush=True)
            rows += new
    args.results.mkdir(parents=True, exist_ok=True)
    path = args.results / "accuracy.csv"
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"\n{table(rows)}\n\nwrote {path}")
    bad = [r for r in rows if not r["agrees"]]
    print(f"{len(rows) - len(bad)} of {len(rows)} rows agree (estimate within {FACTOR:g}x of the true error, "
          f"or both below {NEGLIGIBLE:g})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
