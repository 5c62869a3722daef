"""Load cases and passive regions on the base-case beam: designs, c, and the engine layout.

    python benchmarks/load_cases.py             # about 15 minutes on 2 cores
    python benchmarks/load_cases.py --reuse     # redo only the tables and pictures

1. Runs to convergence on LAMMPS (default preset) and the exact Newton engine:
   ``cases/two_load_cases.toml``; the same two loads applied together as one load case;
   ``cases/hole_and_pads.toml``; and the base case ``cases/simply_supported.toml``.
2. Each design of the load-case pair evaluated (Newton) under the other's objective: the
   two-load-case design against the two loads at once, and vice versa.
3. The two-load-case beam at the paper's damping 0.5 (LAMMPS, 400 iterations), and the hole and
   the pads of ``hole_and_pads`` each on their own (LAMMPS).
4. Engine layout for several load cases, timed in one run on the same 100 designs of the
   two-load-case beam: one LAMMPS instance per load case (what deto_lammps does) against one
   instance that swaps positions and loads between the cases (bond coefficients sent once).

Writes docs/validation/load_cases.md, docs/figures/load_cases_designs.png and
benchmarks/results/load_cases/*.json.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from validation_page import write_page  # noqa: E402

from deto_lammps.io.dumps import read_dump  # noqa: E402
from deto_lammps.mechanics.potential import Potential  # noqa: E402
from deto_lammps.optim.loop import evaluate, evaluate_all
from deto_lammps.optim.run import optimize  # noqa: E402
from deto_lammps.optim.zero_one import fraction_differing  # noqa: E402
from deto_lammps.setup.case import case_from_dict  # noqa: E402
from deto_lammps.setup.problem import build_problem  # noqa: E402
from deto_lammps.solvers import make_engine  # noqa: E402
from deto_lammps.solvers.exact import NewtonEngine  # noqa: E402
from deto_lammps.solvers.lammps.inputs import load_commands, load_group_commands  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "load_cases"
QUIET = {"progress": False, "dump_every": 0, "checkpoint_every": 50}


def case_data(name: str) -> dict:
    data = tomllib.loads((ROOT / "cases" / f"{name}.toml").read_text())
    data["name"] = name
    return data


def together(data: dict) -> dict:
    """The load cases of ``data`` applied at once, as one load case."""
    out = copy.deepcopy(data)
    out["loads"] = [load for lc in out.pop("load_cases") for load in lc["loads"]]
    out["name"] = "two_loads_together"
    return out


def runs() -> dict[str, dict]:
    two = case_data("two_load_cases")
    base = case_data("simply_supported")
    specs = {"two_load_cases": two, "two_loads_together": together(two),
             "hole_and_pads": case_data("hole_and_pads"), "simply_supported": base}
    out = {}
    for name, data in specs.items():
        for engine in ("lammps", "newton"):
            d = copy.deepcopy(data)
            d.setdefault("solver", {})["engine"] = engine
            d.setdefault("output", {}).update(QUIET)
            out[f"{name}.{engine}"] = d
    hole_and_pads = case_data("hole_and_pads")
    for name, keep in (("hole_only", slice(0, 1)), ("pads_only", slice(1, None))):
        d = copy.deepcopy(hole_and_pads)
        d["passive"], d["name"] = d["passive"][keep], name
        d.setdefault("solver", {})["engine"] = "lammps"
        d.setdefault("output", {}).update(QUIET)
        out[f"{name}.lammps"] = d
    cycle = copy.deepcopy(two)
    cycle["optimizer"].update(damping=0.5, max_iterations=400)
    cycle.setdefault("solver", {})["engine"] = "lammps"
    cycle.setdefault("output", {}).update(QUIET, zero_one=False, pictures=False)
    out["two_load_cases.lammps.damping05"] = cycle
    return out


def run_one(item):
    name, data = item
    folder = OUT / name
    result = optimize(case_from_dict(data), out=folder, overwrite=True)
    print(f"{name}: {result.status} after {result.iterations} iterations, c = {result.c:.7g} J, "
          f"{result.wall_seconds:.0f} s", flush=True)
    return name


def summaries() -> dict[str, dict]:
    return {p.parent.name: json.loads(p.read_text()) for p in OUT.glob("*/summary.json")}


def cross_evaluate() -> dict:
    """c (Newton, exact) of the two-load-case and the together designs under both objectives."""
    two, both = case_data("two_load_cases"), together(case_data("two_load_cases"))
    designs = {k: read_dump(OUT / f"{k}.newton" / "final.dump")[1]["chi"] for k in ("two_load_cases", "two_loads_together")}
    table = {}
    for objective, data in (("two_load_cases", two), ("two_loads_together", both)):
        problem = build_problem(case_from_dict(data))
        for design, chi in designs.items():
            engines = [NewtonEngine(m) for m in problem.models]
            cs = list(evaluate_all(problem, engines, chi).c_cases)
            table[f"{design} under {objective}"] = {"c": float(np.dot(problem.weights, cs)), "c_cases": cs}
    table["fraction_differing"] = fraction_differing(*designs.values())
    return table


class SwappingLammps:
    """One LAMMPS instance for every load case: per case its own positions and its own
    ``fix addforce`` lines, swapped in before its solve; bond coefficients sent once per design."""

    def __init__(self, case, problem):
        self.problem = problem
        self.engine = make_engine(case, problem.models[0])
        self.positions = [problem.lattice.positions.copy() for _ in problem.models]
        self.current = 0
        for m in problem.models:
            if len(np.unique(m.force[(m.force != 0).any(axis=1)], axis=0)) != 1:
                raise ValueError("this benchmark swaps load cases with one load vector each")

    def _switch(self, l: int) -> None:
        e, m = self.engine, self.problem.models[l]
        self.positions[self.current] = e.session.positions()
        e.session.command("group load_1 clear\n" + load_group_commands(m) + "\n" + load_commands(m))
        e.model, e.force_tol = m, e.force_tol / self.problem.models[self.current].load_scale * m.load_scale
        e.potential = Potential(m)  # the residual under the load case's own loads
        if e.predictor is not None:  # the predictor's Newton steps are under the load case's own loads
            e.predictor.model = m
            e.predictor.potential = Potential(m, e.predictor.free, e.predictor.assembler)
        e._place(self.positions[l])
        e._at = self.positions[l]
        self.current = l

    def evaluate(self, chi):
        out = []
        for l, m in enumerate(self.problem.models):
            if l != self.current:
                self._switch(l)
            out.append(evaluate(m, self.engine, chi))
        return out

    def close(self):
        self.engine.close()


def timing(iterations: int = 100) -> dict:
    """Both layouts on the same designs: the first ``iterations`` of the two-load-case run."""
    data = case_data("two_load_cases")
    data.setdefault("output", {}).update(QUIET)
    case = case_from_dict(data)
    designs = []
    optimize(case_from_dict({**data, "optimizer": {**data["optimizer"], "max_iterations": iterations}}),
             callback=lambda row, chi, eq: designs.append(chi.copy()))
    problem = build_problem(case)
    result = {}
    for layout in ("instance per load case", "one instance, swapped"):
        if layout == "instance per load case":
            engines = [make_engine(case, m) for m in problem.models]
            solve = lambda chi: list(zip(*(lambda e: (e.equilibria, e.energies, e.c_cases))(evaluate_all(problem, engines, chi))))  # noqa: E731
            close = lambda: [e.close() for e in engines]  # noqa: E731
            lammps = engines
        else:
            swapper = SwappingLammps(case, problem)
            solve, close, lammps = swapper.evaluate, swapper.close, [swapper.engine]
        t0 = time.perf_counter()
        cs, steps = [], 0
        for chi in designs:
            evaluated = solve(chi)
            cs.append(float(np.dot(problem.weights, [c for _, _, c in evaluated])))
            steps += sum(eq.iterations for eq, _, _ in evaluated)
        seconds = time.perf_counter() - t0
        timings = {k: sum(e.timings[k] for e in lammps) for k in ("bond_coeff", "minimize", "gather", "other")}
        close()
        result[layout] = {"seconds": seconds, "fire_steps": steps, "c_last": cs[-1], "timings": timings}
    a, b = result["instance per load case"], result["one instance, swapped"]
    result["ratio_swapped_over_instances"] = b["seconds"] / a["seconds"]
    result["designs"] = len(designs)
    return result


def picture(path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import EllipseCollection

    s = summaries()
    panels = [("two_load_cases.lammps", "two load cases (1 kN at x = 45 or at x = 90 mm)"),
              ("two_loads_together.lammps", "the two loads together, one load case"),
              ("simply_supported.lammps", "base case (1 kN at mid-span)"),
              ("hole_and_pads.lammps", "base case with a void hole and solid pads")]
    fig, axes = plt.subplots(2, 2, figsize=(14, 5.6), dpi=110)
    for ax, (name, title) in zip(axes.ravel(), panels):
        _, d = read_dump(OUT / name / "final.dump")
        x, y = d["x"] - d["ux"], d["y"] - d["uy"]
        coll = EllipseCollection(np.ones(len(x)), np.ones(len(x)), np.zeros(len(x)), units="xy",
                                 offsets=np.column_stack([x, y]), offset_transform=ax.transData, cmap="Greys",
                                 linewidths=0)
        coll.set_array(d["chi"])
        coll.set_clim(0, 1)
        ax.add_collection(coll)
        ax.set_xlim(-0.5, x.max() + 1)
        ax.set_ylim(-0.5, y.max() + 1)
        ax.set_aspect("equal")
        ax.set_axis_off()
        ax.set_title(f"{title}\nc = {s[name]['c']:.5g} J", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def report(cross: dict, swap: dict) -> str:
    s = summaries()

    def row(name):
        r = s[name]
        cases = ", ".join(f"{lc['name']} {lc['c']:.6g}" for lc in r["load_cases"]) if len(r["load_cases"]) > 1 else ""
        return (f"| {name} | {r['status']} | {r['iterations']} | {r['c']:.7g} | "
                f"{'' if r['c_01'] is None else format(r['c_01'], '.6g')} | {cases} | {r['wall_seconds']:.0f} |")

    lines = ["# Load cases and passive regions: measured", "",
             "Generated by `python benchmarks/load_cases.py` (2 cores, one run per core, lammps wheel "
             "2025.7.22). Base-case beam of the paper (135 x 45, 6053 particles, Table 1), hinge "
             "bottom-left, roller bottom-right, 1 kN loads.", "",
             "![designs](figures/load_cases_designs.png)", "",
             "| run | status | iterations | c (J) | c_01 (J) | c per load case (J) | wall (s) |",
             "|---|---|---|---|---|---|---|"]
    names = [n for n in ("two_load_cases", "two_loads_together", "hole_and_pads", "hole_only", "pads_only",
                         "simply_supported")]
    lines += [row(f"{n}.{e}") for n in names for e in ("lammps", "newton") if f"{n}.{e}" in s]
    lines += ["", "c of the two-load-case objective is c_third + c_two_thirds; of the together case, the "
              "complementary energy of both loads at once. LAMMPS against Newton: "
              + "; ".join(f"{n} {s[n + '.lammps']['c'] / s[n + '.newton']['c'] - 1:+.2e}"
                          for n in names if f"{n}.lammps" in s and f"{n}.newton" in s) + ".", ""]
    lines += ["## Each design under the other's objective (Newton, exact)", "",
              "| design | under two load cases (J) | under the loads together (J) |", "|---|---|---|"]
    for design in ("two_load_cases", "two_loads_together"):
        a = cross[f"{design} under two_load_cases"]
        b = cross[f"{design} under two_loads_together"]
        lines.append(f"| {design} | {a['c']:.6g} ({a['c_cases'][0]:.6g} + {a['c_cases'][1]:.6g}) | {b['c']:.6g} |")
    lines += ["", f"The two designs differ in {100 * cross['fraction_differing']:.1f} % of the particles "
              "(solid/void at chi = 0.5).", ""]
    cyc = s.get("two_load_cases.lammps.damping05")
    if cyc:
        own = s["two_load_cases.lammps"]
        lines += ["## Damping 0.5 against 0.3", "",
                  f"`two_load_cases` at the paper's damping 0.5 (LAMMPS): {cyc['status']} after {cyc['iterations']} "
                  "iterations, " + (f"a period-2 cycle detected from iteration {cyc['cycle_since_iteration']}"
                                    if cyc["cycle_since_iteration"] else "no period-2 cycle at the move limit detected")
                  + f", last max abs(dchi) = {cyc['max_change']:.3g} (tol 4e-3), last c = {cyc['c']:.6g} J. At damping 0.3: "
                  f"{own['status']} in {own['iterations']} iterations, c = {own['c']:.6g} J. The shipped case sets "
                  "damping = 0.3.", ""]
    a, b = swap["instance per load case"], swap["one instance, swapped"]
    lines += ["## One LAMMPS instance per load case, or one swapped between them", "",
              f"The same {swap['designs']} designs (the first iterations of `two_load_cases`), warm-started, "
              "default preset, in one run:", "",
              "| layout | seconds | FIRE steps | bond_coeff (s) | minimize (s) | c of the last design (J) |",
              "|---|---|---|---|---|---|",
              f"| instance per load case | {a['seconds']:.2f} | {a['fire_steps']} | {a['timings']['bond_coeff']:.2f} | "
              f"{a['timings']['minimize']:.2f} | {a['c_last']:.7g} |",
              f"| one instance, swapped | {b['seconds']:.2f} | {b['fire_steps']} | {b['timings']['bond_coeff']:.2f} | "
              f"{b['timings']['minimize']:.2f} | {b['c_last']:.7g} |", "",
              f"Swapped / per instance: {swap['ratio_swapped_over_instances']:.3f} of the time."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reuse", action="store_true", help="keep finished runs; redo tables and pictures")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    OUT.mkdir(parents=True, exist_ok=True)
    todo = [(k, v) for k, v in runs().items() if not (args.reuse and (OUT / k / "summary.json").exists())]
    # the longest first, so that two workers finish together
    todo.sort(key=lambda kv: (kv[1]["solver"]["engine"] != "newton", "two" not in kv[0]))
    with ProcessPoolExecutor(args.workers) as pool:
        list(pool.map(run_one, todo))
    cross = cross_evaluate()
    (OUT / "cross.json").write_text(json.dumps(cross, indent=2) + "\n")
    swap_file = OUT / "timing.json"
    if args.reuse and swap_file.exists():
        swap = json.loads(swap_file.read_text())
    else:
        swap = timing()
        swap_file.write_text(json.dumps(swap, indent=2) + "\n")
    picture(ROOT / "docs" / "figures" / "load_cases_designs.png")
    print(write_page("load_cases", report(cross, swap), "python benchmarks/load_cases.py").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
