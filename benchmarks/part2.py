"""The Part 2 study (Masoero et al., Meccanica 57, 2022): designs optimised under displacement
control for one bond law, made of another.

    python benchmarks/part2.py              # about 5 minutes on 2 cores (295 s measured)
    python benchmarks/part2.py --reuse      # keep finished runs and curves, redo the report

1. Two structures under displacement control, each optimised (LAMMPS, default preset,
   damping 0.3) for harmonic, tanh, exp-tension-soft and exp-compression-soft bonds at a = 40/mm:
   the base-case beam (135 x 45, held on the four bottom-row particles of each corner, x and y at
   the left, y at the right, ten top-middle particles pushed down 0.6 mm) and the 45 x 15 cantilever (left edge held, the free end pushed down 3 mm at
   mid-height). Displacements imposed on a few particles, so that no single bond carries them.
2. Every design's load-displacement curve under every law (exact Newton engine, 24 steps to
   4x the design displacement): initial stiffness (law-independent: every law is harmonic at
   the origin), secant stiffness at the design displacement (serviceability), and strength (the
   largest reaction on the curve; the saturating laws approach a plateau).
3. The damping check: the cantilever at the paper's damping 0.5 (harmonic).

Writes docs/validation/part2.md, docs/figures/part2_designs.png, docs/figures/part2_curves.png and
benchmarks/results/part2/.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from validation_page import write_page  # noqa: E402

from deto_lammps.apps.curves import trace  # noqa: E402
from deto_lammps.io.dumps import read_dump  # noqa: E402
from deto_lammps.optim.run import optimize  # noqa: E402
from deto_lammps.setup.case import case_from_dict  # noqa: E402
from deto_lammps.setup.problem import resolve_model  # noqa: E402
from deto_lammps.solvers.exact import NewtonEngine  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "part2"
LAWS = ("harmonic", "tanh", "exp-tension-soft", "exp-compression-soft")
A = 40.0
CURVE_STEPS = 24
CURVE_REACH = 4.0  # the curves go to this multiple of the design displacement

STRUCTURES = {
    "beam": {
        "geometry": {"nelx": 135, "nely": 45},
        # supports and the displaced region spread over a few particles of the bottom and top rows: on
        # single particles the strength of every design is that of the one bond next to a support
        "supports": [{"box": [0.0, 3.6, 0.0, 0.5], "fix": "xy"}, {"box": [131.4, 135.0, 0.0, 0.5], "fix": "y"},
                     {"box": [62.6, 72.4, 38.0, 39.0], "fix": "y", "displacement": [0.0, -0.6]}],
        "displacement": 0.6,
    },
    "cantilever": {
        "geometry": {"nelx": 45, "nely": 15},
        "supports": [{"box": [0.0, 0.6, 0.0, 15.0], "fix": "xy"},
                     {"box": [43.9, 45.0, 5.0, 7.5], "fix": "y", "displacement": [0.0, -3.0]}],
        "displacement": 3.0,
    },
}


def fmt(value, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def case_dict(structure: str, law: str, **optimizer) -> dict:
    s = STRUCTURES[structure]
    data = {"name": f"{structure}_{law}", "geometry": s["geometry"], "supports": copy.deepcopy(s["supports"]),
            "material": {"law": law} | ({} if law == "harmonic" else {"a": A}),
            "optimizer": {"f": 0.6, "rmin": 1.5, "damping": 0.3, "max_iterations": 2000, **optimizer},
            "output": {"progress": False, "dump_every": 0, "checkpoint_every": 50}}
    return data


def run_one(item):
    name, data = item
    t0 = time.perf_counter()
    result = optimize(case_from_dict(data), out=OUT / name, overwrite=True)
    print(f"{name}: {result.status} after {result.iterations} iterations, c = {result.c:.6g} J, "
          f"{time.perf_counter() - t0:.0f} s", flush=True)


def curve_one(item):
    """The curve of design ``design`` of ``structure`` made of ``law`` (Newton)."""
    structure, design, law = item
    folder = OUT / "curves" / f"{structure}_{design}_in_{law}.json"
    if folder.exists():
        return
    chi = read_dump(OUT / f"{structure}_{design}" / "final.dump")[1]["chi"]
    model = resolve_model(case_from_dict(case_dict(structure, law)))
    d = STRUCTURES[structure]["displacement"]
    t0 = time.perf_counter()
    curve = trace(NewtonEngine(model), model, chi, CURVE_REACH * d, CURVE_STEPS)
    rows = curve.rows
    at_d = next(r for r in rows if r["displacement"] >= d * (1 - 1e-9)) if rows[-1]["displacement"] >= d * (1 - 1e-9) else None
    out = {**curve.summary(), "secant_at_design": at_d and at_d["reaction"] / at_d["displacement"],
           "energy_at_design": at_d and at_d["strain_energy"],
           "x": [r["displacement"] for r in rows], "y": [r["reaction"] for r in rows],
           "seconds": time.perf_counter() - t0}
    folder.parent.mkdir(parents=True, exist_ok=True)
    folder.write_text(json.dumps(out) + "\n")
    print(f"curve {structure} {design} in {law}: peak {out['peak_reaction']:.4g} kN, "
          f"{out['seconds']:.0f} s" + (f" (ended: {curve.ended})" if curve.ended else ""), flush=True)


def load_curves() -> dict:
    """{(structure, design law, material law): curve} from the files ``STRUCTURE_DESIGN_in_LAW.json``."""
    out = {}
    for p in (OUT / "curves").glob("*.json"):
        structure, rest = p.stem.split("_", 1)
        design, law = rest.split("_in_")
        out[(structure, design, law)] = json.loads(p.read_text())
    return out


END_MARKS = {"strain": "end", "stall": "stall", "limit": "limit", "branch": "snap"}
"""The strength table's mark for each ``Curve.ended_by`` of a curve whose largest reaction is its last point."""


def stalled(curve) -> bool:
    """The curve's strength is only a lower bound: it ended at a stall on its largest reaction."""
    return curve.get("ended_by") == "stall" and bool(curve["peak_is_last_point"])


def ratio_table(curves, structure, key, fmt=".3f") -> list[str]:
    lines = ["| design \\ made of | " + " | ".join(LAWS) + " |", "|---" * (len(LAWS) + 1) + "|"]
    for design in LAWS:
        cells = []
        for law in LAWS:
            own = curves[(structure, law, law)][key]
            value = curves[(structure, design, law)][key]
            mark = " (stall)" if key == "peak_reaction" and (stalled(curves[(structure, design, law)])
                                                              or stalled(curves[(structure, law, law)])) else ""
            cells.append("" if own is None or value is None else format(value / own, fmt) + mark)
        lines.append(f"| optimised for {design} | " + " | ".join(cells) + " |")
    return lines


def designs_picture(path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import EllipseCollection

    fig, axes = plt.subplots(len(LAWS), 2, figsize=(15, 2.2 * len(LAWS) + 0.5), dpi=100,
                             gridspec_kw={"width_ratios": [3, 1.2]})
    for col, structure in enumerate(STRUCTURES):
        for row, law in enumerate(LAWS):
            ax = axes[row, col]
            _, d = read_dump(OUT / f"{structure}_{law}" / "final.dump")
            x, y = d["x"] - d["ux"], d["y"] - d["uy"]
            coll = EllipseCollection(np.ones(len(x)), np.ones(len(x)), np.zeros(len(x)), units="xy",
                                     offsets=np.column_stack([x, y]), offset_transform=ax.transData,
                                     cmap="Greys", linewidths=0)
            coll.set_array(d["chi"])
            coll.set_clim(0, 1)
            ax.add_collection(coll)
            ax.set_xlim(-0.5, x.max() + 1)
            ax.set_ylim(-0.5, y.max() + 1)
            ax.set_aspect("equal")
            ax.set_axis_off()
            summary = json.loads((OUT / f"{structure}_{law}" / "summary.json").read_text())
            ax.set_title(f"{structure}, optimised for {law}: c = {fmt(summary['c'], '.4g')} J ({summary['status']})",
                         fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def curves_picture(curves, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(LAWS), figsize=(4 * len(LAWS), 7), dpi=100)
    for row, structure in enumerate(STRUCTURES):
        for col, law in enumerate(LAWS):
            ax = axes[row, col]
            for j, design in enumerate(LAWS):
                c = curves[(structure, design, law)]
                ax.plot(c["x"], c["y"], color=f"C{j}", lw=2.2 if design == law else 1.0,
                        label=f"optimised for {design}")
            ax.axvline(STRUCTURES[structure]["displacement"], color="0.6", ls=":", lw=1)
            ax.set_title(f"{structure} made of {law}", fontsize=10)
            ax.set_xlabel("imposed displacement (mm)")
            ax.set_ylabel("reaction (kN)")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def findings(curves) -> list[str]:
    lines = []
    for structure in STRUCTURES:
        strong = [law for law in LAWS if law != "harmonic"]
        loss = {(dsg, law): curves[(structure, dsg, law)]["peak_reaction"] / curves[(structure, law, law)]["peak_reaction"]
                for dsg in LAWS for law in strong}
        off = [v for (dsg, law), v in loss.items() if dsg != law]
        unsure = sum(stalled(curves[(structure, dsg, law)]) or stalled(curves[(structure, law, law)])
                     for dsg in LAWS for law in strong if dsg != law)
        worst = {dsg: min(loss[(dsg, law)] for law in strong) for dsg in LAWS}
        weakest = min(strong, key=lambda law: curves[(structure, law, law)]["peak_reaction"])
        robust = max(worst, key=worst.get)
        service = [curves[(structure, dsg, law)]["secant_at_design"] / curves[(structure, law, law)]["secant_at_design"]
                   for dsg in LAWS for law in LAWS if dsg != law
                   and curves[(structure, dsg, law)]["secant_at_design"] and curves[(structure, law, law)]["secant_at_design"]]
        lines += [
            f"**{structure}.** (1) Strength of a design made of a material it was not optimised for, relative to "
            f"the design optimised for that material: {min(off):.3f} to {max(off):.3f} "
            f"({sum(v < 1 for v in off)} of {len(off)} combinations below 1"
            + (f"; {unsure} of them {'rests' if unsure == 1 else 'rest'} on a curve that ended at a stall, whose strength is a lower bound" if unsure else "")
            + "). "
            f"(2) The weakest material here is {weakest} (lowest strength of its own optimum, "
            f"{curves[(structure, weakest, weakest)]['peak_reaction']:.4g} kN); the design with the best worst-case "
            f"strength ratio over the saturating materials is the one optimised for {robust} "
            f"({worst[robust]:.3f}; optimised for {weakest}: {worst[weakest]:.3f}). "
            "(3) Secant stiffness at the design displacement, design A made of B over the design optimised for B: "
            + (f"{min(service):.3f} to {max(service):.3f}." if service else "n/a (no curve reached it)."), ""]
    return lines


def report(curves, cycle) -> str:
    lines = ["# Part 2: designs optimised for one bond law, made of another", "",
             "Generated by `python benchmarks/part2.py` (2 cores; LAMMPS for the optimisations, default preset, "
             f"damping 0.3; exact Newton for the curves, {CURVE_STEPS} steps to {CURVE_REACH:g}x the design "
             f"displacement). Laws at a = {A:g}/mm; supports and imposed displacements spread over a few particles (4 at each of the beam's supports, 9 at its "
             f"top middle; 3 at the cantilever's tip): the beam's top "
             f"middle {STRUCTURES['beam']['displacement']} mm down, the cantilever's free end at mid-height "
             f"{STRUCTURES['cantilever']['displacement']} mm down. Under pure displacement control c = -U_tot: "
             "each design maximises the energy it stores at its imposed displacement.", "",
             "![designs](figures/part2_designs.png)", "", "![curves](figures/part2_curves.png)", ""]
    for structure in STRUCTURES:
        lines += [f"## {structure}", "", "Optimisations:", "",
                  "| optimised for | status | iterations | c (J) | wall (s) |", "|---|---|---|---|---|"]
        for law in LAWS:
            s = json.loads((OUT / f"{structure}_{law}" / "summary.json").read_text())
            lines.append(f"| {law} | {s['status']} | {s['iterations']} | {fmt(s['c'], '.6g')} | {s['wall_seconds']:.0f} |")
        lines += ["", "Strength (largest reaction on the curve, kN) of each design made of each material:", "",
                  "| design \\ made of | " + " | ".join(LAWS) + " |", "|---" * (len(LAWS) + 1) + "|"]
        for design in LAWS:
            cells = []
            for law in LAWS:
                c = curves[(structure, design, law)]
                mark = "" if not c["peak_is_last_point"] else f" ({END_MARKS.get(c.get('ended_by'), 'end') if c['ended'] else '>='})"
                cells.append(f"{c['peak_reaction']:.4g}{mark}")
            lines.append(f"| optimised for {design} | " + " | ".join(cells) + " |")
        lines += ["", "(end): the largest reaction is the last point of a curve that ended where solid bonds pass 50 % "
                  "strain (the network fails there); (stall): of a curve that ended where Newton converged no "
                  "equilibrium while the curve was still stiff (`Curve.ended_by = \"stall\"`: not a snap-back; the "
                  "strength is at least this); (limit): at a limit point; (snap): before a snap-back to another "
                  f"branch; (>=): the curve was still rising at {CURVE_REACH:g}x the design displacement.", "",
                  "Strength relative to the design optimised for the material (column):", ""]
        lines += ratio_table(curves, structure, "peak_reaction")
        lines += ["", "Secant stiffness at the design displacement (serviceability), relative to the design "
                  "optimised for the material:", ""]
        lines += ratio_table(curves, structure, "secant_at_design")
        lines += ["", "Initial stiffness (kN/mm; every law is harmonic at the origin, so a design's initial stiffness "
                  "does not depend on the material): " + ", ".join(
                      f"optimised for {d} {curves[(structure, d, 'harmonic')]['initial_stiffness']:.4g}" for d in LAWS)
                  + ".", ""]
    lines += ["## The paper's three findings against these numbers", ""] + findings(curves)
    if cycle:
        lines += ["## Damping", "", f"The cantilever under displacement control (harmonic) at the paper's damping 0.5: "
                  f"{cycle['status']} after {cycle['iterations']} iterations, "
                  + (f"a period-2 cycle detected from iteration {cycle['cycle_since_iteration']}"
                     if cycle["cycle_since_iteration"] else "no period-2 cycle detected")
                  + f", c = {fmt(cycle['c'], '.6g')} J; at 0.3 (the study and "
                  "`cases/cantilever_displacement.toml`): "
                  + (lambda s: f"{s['status']} in {s['iterations']} iterations, c = {s['c']:.6g} J.")(
                      json.loads((OUT / "cantilever_harmonic" / "summary.json").read_text())), ""]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reuse", action="store_true", help="keep finished runs and curves")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    OUT.mkdir(parents=True, exist_ok=True)
    if not args.reuse:
        for old in (OUT / "curves").glob("*.json"):
            old.unlink()
    runs = {f"{s}_{law}": case_dict(s, law) for s in STRUCTURES for law in LAWS}
    runs["cantilever_harmonic_damping05"] = case_dict("cantilever", "harmonic", damping=0.5, max_iterations=600)
    todo = [(k, v) for k, v in runs.items() if not (args.reuse and (OUT / k / "summary.json").exists())]
    todo.sort(key=lambda kv: not kv[0].startswith("beam"))
    with ProcessPoolExecutor(args.workers) as pool:
        list(pool.map(run_one, todo))
        items = [(s, d, law) for s in STRUCTURES for d in LAWS for law in LAWS]
        items.sort(key=lambda i: i[0] != "beam")
        list(pool.map(curve_one, items))
    curves = load_curves()
    fig = ROOT / "docs" / "figures"
    designs_picture(fig / "part2_designs.png")
    curves_picture(curves, fig / "part2_curves.png")
    cycle_file = OUT / "cantilever_harmonic_damping05" / "summary.json"
    cycle = json.loads(cycle_file.read_text()) if cycle_file.exists() else None
    text = report(curves, cycle)
    text += f"\nWall time of the study: {time.perf_counter() - t0:.0f} s" + (" (reusing earlier runs)" if args.reuse else "") + ".\n"
    write_page("part2", text, "python benchmarks/part2.py")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
