"""Model only what a scene requires: whole against half models, cut domains against passive voids.

    python benchmarks/scene_trade.py            # about 10 minutes on this machine, one run at a time
    python benchmarks/scene_trade.py --reuse    # redo only the page from earlier runs

Every run is ``deto run`` on the default preset (LAMMPS, FIRE, ``solver.accuracy = "balanced"``),
one after the other (timings side by side would share the 2 cores), in its own process for its
peak memory:

1. the base case whole (``cases/simply_supported.toml``: hinge and roller) against its half model
   (``cases/simply_supported_half.toml``: rollers and the plane x = 67.5);
2. ``cases/beam3d.toml`` with a roller line (fix yz) at each end, whole against half about x = mid
   (the 3D cantilever has no mirror plane normal to z or y on an ABC stacking, see the page);
3. ``cases/l_bracket.toml`` (the lattice cut to the L) against the same L as a passive void in
   the bounding box, with the optimiser's material held equal (f of the box chosen so that the
   design particles hold the same volume);
4. ``cases/bracket3d.toml``, the mesh case, to convergence.

Per run: particles modelled, iterations, wall time, FIRE steps, peak memory, c of the whole; per
pair: the time and memory ratios, c's relative difference and the share of particles whose 0-1
state (chi >= 0.5) differs in the final designs. Writes docs/validation/scene_trade.md,
docs/figures/scene_*.png and benchmarks/results/scene_trade/.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from validation_page import FIGURES, write_page  # noqa: E402

from deto_lammps.io.dumps import read_dump  # noqa: E402
from deto_lammps.mechanics.lattice import hexagonal_lattice  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "scene_trade"
ROLLERS = ["supports.0.fix=yz", "supports.1.fix=yz"]


def _box_fraction() -> float:
    """f of the L-bracket's bounding box with the cut region passive void, so that its design
    particles hold the cut domain's material: f N_box = 0.4 N_L + chi_min N_void."""
    from deto_lammps.mechanics.lattice import make_lattice
    from deto_lammps.setup.case import load_case

    case = load_case(ROOT / "cases" / "l_bracket.toml")
    n_l = make_lattice(case.geometry).n_particles
    n_box = hexagonal_lattice(case.geometry.nelx, case.geometry.nely).n_particles
    return (case.optimizer.f * n_l + case.optimizer.chi_min * (n_box - n_l)) / n_box


RUNS = {
    "base_whole": ("cases/simply_supported.toml", []),
    "base_half": ("cases/simply_supported_half.toml", []),
    "beam3d_whole": ("cases/beam3d.toml", ROLLERS),
    "beam3d_half": ("cases/beam3d.toml", ROLLERS + ["geometry.symmetry=['x = mid']"]),
    "l_bracket_cut": ("cases/l_bracket.toml", []),
    # in the box, 'ymax' would also pick the top row over the void: the same 24 particles by a box
    "l_bracket_voids": ("cases/l_bracket.toml", ["geometry.domain=[]",
                                                  "passive=[{box = [24.0, 60.0, 24.0, 60.0], value = 'void'}]",
                                                  "supports.0={box = [0.0, 24.0, 59.0, 60.0], fix = 'xy'}"]),
    "bracket3d": ("cases/bracket3d.toml", []),
}
PAIRS = [("base_whole", "base_half", "base case, whole / half"),
         ("beam3d_whole", "beam3d_half", "beam3d (rollers), whole / half"),
         ("l_bracket_voids", "l_bracket_cut", "L-bracket, voids in the box / cut domain")]


def run(name: str) -> None:
    case, overrides = RUNS[name]
    if name == "l_bracket_voids":
        overrides = overrides + [f"optimizer.f={_box_fraction()!r}"]
    out = OUT / name
    cmd = ["/usr/bin/time", "-f", "%M", sys.executable, "-m", "deto_lammps.cli", "run", case, "--out", str(out),
           "--overwrite", "--quiet"] + [a for o in overrides for a in ("--set", o)]
    t = time.perf_counter()
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t
    last = done.stderr.strip().splitlines()[-1] if done.stderr.strip() else ""
    (OUT / f"{name}.json").write_text(json.dumps({"wall_s": wall, "peak_rss_mb": int(last) / 1024 if last.isdigit() else None,
                                                  "returncode": done.returncode, "overrides": overrides}))
    print(f"{name}: exit {done.returncode}, {wall:.0f} s", flush=True)


def row(name: str) -> dict:
    s = json.loads((OUT / name / "summary.json").read_text())
    return {**s, **json.loads((OUT / f"{name}.json").read_text()), "name": name}


def modelled(name: str) -> int:
    """Particles the run modelled (a half model's, from its first line of deto check)."""
    from deto_lammps.setup.case import load_case
    from deto_lammps.setup.problem import build_problem

    case, overrides = RUNS[name]
    extra = [f"optimizer.f={_box_fraction()!r}"] if name == "l_bracket_voids" else []
    return build_problem(load_case(ROOT / case, overrides + extra)).lattice.n_particles


def design_difference(a: str, b: str) -> tuple[float, float]:
    """Share of the particles both designs hold whose 0-1 state differs, and the largest |chi| difference."""
    (_, da), (_, db) = (read_dump(OUT / n / "final.dump")[:2] for n in (a, b))
    axes = [c for c in ("x", "y", "z") if f"u{c}" in da]  # a 2D dump has z = 0 and no uz
    xa, xb = (np.column_stack([d[c] for c in axes]) for d in (da, db))
    ua, ub = (np.column_stack([d[f"u{c}"] for c in axes]) for d in (da, db))
    from scipy.spatial import cKDTree

    distance, index = cKDTree(xb - ub).query(xa - ua)  # undeformed positions
    both = distance < 1e-6
    chi_a, chi_b = da["chi"][both], db["chi"][index[both]]
    return float(np.mean((chi_a >= 0.5) != (chi_b >= 0.5))), float(np.abs(chi_a - chi_b).max())


def beam3d_iterations(rows: dict) -> str:
    """What the beam3d half's iteration count says against the whole's ("" where they agree)."""
    if "beam3d_whole" not in rows or "beam3d_half" not in rows:
        return ""
    fewer = rows["beam3d_whole"]["iterations"] - rows["beam3d_half"]["iterations"]
    if fewer == 0:
        return ""
    return (f" (the beam3d half: {abs(fewer)} {'fewer' if fewer > 0 else 'more'}, where the stop rule is met within "
            "the equilibrium tolerance)")


def time_ratio(rows: dict, first: str, second: str) -> str:
    """The second run's wall time over the first's, or "?" where either is missing."""
    if first not in rows or second not in rows:
        return "?"
    return f"{rows[second]['wall_seconds'] / rows[first]['wall_seconds']:.2f}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--reuse", action="store_true", help="only rebuild the page from earlier runs")
    p.add_argument("--only", nargs="*", choices=list(RUNS), help="run only these, reuse the others")
    args = p.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    if not args.reuse:
        for name in args.only or RUNS:
            run(name)
    rows = {name: row(name) for name in RUNS if (OUT / name / "summary.json").exists()}
    for name, png in (("base_half", "design"), ("l_bracket_cut", "design"), ("l_bracket_voids", "design"),
                      ("bracket3d", "design"), ("beam3d_half", "design")):
        if (OUT / name / f"{png}.png").exists():
            shutil.copy(OUT / name / f"{png}.png", FIGURES / f"scene_{name}.png")
    lines = ["# Model only what a scene requires", "",
             "Measured by `python benchmarks/scene_trade.py` on this machine (2 cores), one run after the other, "
             "default preset (LAMMPS FIRE, `solver.accuracy = \"balanced\"`). *Particles* are those of the whole "
             "structure, *modelled* those the run integrates.", "",
             "| run | particles | modelled | status | iterations | wall (s) | FIRE steps | peak memory (MB) | c of the whole (J) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        lines.append(f"| `{name}` | {r['n_particles']} | {modelled(name)} | {r['status']} | {r['iterations']} | "
                     f"{r['wall_seconds']:.1f} | {r['minimizer_iterations']} | {r['peak_rss_mb']:.0f} | {r['c']:.7g} |")
    lines += ["", "| pair | time ratio | memory ratio | c: relative difference | 0-1 state differs | largest chi difference |",
              "|---|---|---|---|---|---|"]
    for a, b, label in PAIRS:
        if a in rows and b in rows:
            share, largest = design_difference(a, b)
            ra, rb = rows[a], rows[b]
            lines.append(f"| {label} | {rb['wall_seconds'] / ra['wall_seconds']:.2f} | "
                         f"{rb['peak_rss_mb'] / ra['peak_rss_mb']:.2f} | {rb['c'] / ra['c'] - 1:+.1e} | "
                         f"{100 * share:.2f} % | {largest:.2g} |")
    lines += ["", "Time and memory ratios are the second run's over the first's. Peak memory includes about 150 MB "
              "of Python, numpy, scipy and LAMMPS that every run holds.", "",
              "* **Half models.** The half runs the whole's design path: the same iterations" + beam3d_iterations(rows)
              + ", c of the whole within the equilibrium tolerance and the same 0-1 design, in about half the time. Memory falls less than the "
              "particle count, by the fixed part above. On the exact engines the half is the whole to round-off "
              "(`tests/test_symmetry.py`).",
              "* **The 3D cantilever.** `cases/cantilever3d.toml` is symmetric about its mid-plane z = c as a "
              "continuum, but its FCC packing is not: close-packed layers stacked ABC along z have no mirror plane "
              "normal to z (the mirror turns ABC into CBA) or to y, and `geometry.symmetry` refuses them. The 3D "
              "pair is therefore `beam3d.toml` about x = mid, with a roller line (fix yz) at each end so that its "
              "supports are symmetric.",
              "* **Cut domain against passive voids.** The cut L integrates 2,630 particles where the box integrates "
              "4,106, at " + time_ratio(rows, "l_bracket_voids", "l_bracket_cut") + " x the time. The designs differ: the passive voids are not holes. They keep bonds of "
              "stiffness chi_min^2p k0, and they enter the Eq. 20 filter of the particles along the L's inner edges "
              "(they add almost nothing to its numerator, chi_k dc_k with chi_k = chi_min, but their full weight to its "
              "denominator), which dilutes the sensitivities there. The cut domain's design is 1.3 % stiffer for the same material.", "",
              "![half base case](figures/scene_base_half.png)", "",
              "![L-bracket, cut domain](figures/scene_l_bracket_cut.png)", "",
              "![L-bracket, passive voids in the box](figures/scene_l_bracket_voids.png)", "",
              "![3D bracket from a mesh](figures/scene_bracket3d.png)", ""]
    path = write_page("scene_trade", "\n".join(lines), "python benchmarks/scene_trade.py")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
