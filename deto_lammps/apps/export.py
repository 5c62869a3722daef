"""Export a design of a run folder to plain LAMMPS: ``design.data`` and ``in.design``.

The folder that ``deto export DIR`` writes (default ``DIR/lammps/``) runs with any LAMMPS from
29 Sep 2021 on that has the MOLECULE package (``lmp -in in.design``, also under ``mpirun``;
templates/design.in says what older versions need): ``design.data`` holds
the lattice, the boundary-condition atom types and every bond's coefficients under the case's
law, ``chi.txt`` the design, ``in.design`` the supports, loads, minimiser and the lines that
print ``deto: c = ... J`` from the equilibrium LAMMPS finds. Laws LAMMPS has no bond style for
use ``bond_style deto``: the folder then carries the plugin compiled for the LAMMPS of the run
and its source, with how to build it for another LAMMPS (``PLUGIN.md``).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from deto_lammps.io.dumps import read_dump
from deto_lammps.io.files import atomic_write
from deto_lammps.io.history import read_history
from deto_lammps.io.lammps_data import bond_tables, write_data
from deto_lammps.mechanics.network import bond_vectors, lengths
from deto_lammps.setup.case import CaseError
from deto_lammps.setup.case import load_case as read_case
from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers.lammps.engine import stiffest
from deto_lammps.solvers.lammps.inputs import (
    check_group_limit,
    dimension_commands,
    load_commands,
    load_group_commands,
    load_groups,
    render_template,
    spring_commands,
    spring_energy_terms,
    support_commands,
)
from deto_lammps.solvers.lammps.session import EVALUATIONS_PER_ITERATION, FIRE_ALPHA0, FIRE_TMAX, fire_timestep


class ExportError(ValueError):
    """A design that cannot be exported; the message says which and why."""


def design_file(run: Path, design: str, load_case: str | None = None) -> tuple[Path, float | None]:
    """The dump holding ``design`` ('final', '01' or an iteration number) and the c the run
    reported for it (J, None when unknown); with ``load_case``, that load case's c_l."""
    summary = json.loads((run / "summary.json").read_text()) if (run / "summary.json").exists() else {}
    if load_case is not None:
        entry = next((lc for lc in summary.get("load_cases", []) if lc["name"] == load_case), {})
        summary = {"c": entry.get("c"), "c_01": entry.get("c_01")}
    if design == "final":
        return run / "final.dump", summary.get("c")
    if design == "01":
        return run / "final_01.dump", summary.get("c_01")
    if not design.isdigit():
        raise ExportError(f"--design {design!r}: use final, 01 or an iteration number")
    dump = run / "dumps" / f"iter_{int(design):06d}.dump"
    if not dump.exists():
        have = sorted(int(p.stem.split("_")[1]) for p in (run / "dumps").glob("iter_*.dump"))
        raise ExportError(f"--design {design}: {run}/dumps has no dump of iteration {int(design)}; "
                          f"dumped iterations: {', '.join(map(str, have)) or 'none'} (or use final, 01)")
    c = None
    if (run / "history.csv").exists():
        history = read_history(run / "history.csv")
        hit = np.flatnonzero(history.get("iteration", np.array([])) == int(design))
        column = "c" if load_case is None else f"c_{load_case}"
        c = float(history[column][hit[0]]) if len(hit) and column in history else None
    return dump, c


# rows per bond_style table section: c within 4e-8 of the exact law's at 201 (1e-6 at 101, 1e-9 at
# 501; cubic splines, error ~ h^4), measured in docs/guides/export.md, *Without the plugin*
TABLE_POINTS = 201


def export_design(run: str | Path, design: str = "final", out: str | Path | None = None,
                  ftol: float | None = None, load_case: str | None = None, bond_table: bool = False,
                  table_points: int = TABLE_POINTS) -> Path:
    """Write the standalone LAMMPS folder of one design of a run; returns the folder.

    ``ftol``: force tolerance relative to the largest load, as solver.ftol; default the run's.
    ``load_case``: for a run with several load cases, whose loads the input applies (by name;
    default the first); one LAMMPS input holds one load case.
    ``bond_table``: the law as ``bond_style table`` (``bonds.table``, one section of
    ``table_points`` rows per distinct stiffness) instead of its own or the plugin's bond style,
    for a LAMMPS without the plugin.
    The exported input starts from rest, where a loose tolerance stops further from equilibrium
    than the run's warm starts do (docs/guides/export.md, *How close it is to the run*)."""
    run = Path(run)
    if not (run / "case.toml").exists():
        raise ExportError(f"{run} holds no run (case.toml is missing)")
    if bond_table and not 5 <= table_points <= 100_000:
        raise ExportError(f"--table-points {table_points}: between 5 and 100000 rows per table (default {TABLE_POINTS})")
    if ftol is not None and not (0 < ftol < 1):
        raise ExportError(f"--ftol {ftol}: a force tolerance relative to the load, between 0 and 1 (e.g. 1e-5)")
    try:
        case = read_case(run / "case.toml", [] if ftol is None else [f"solver.ftol={ftol!r}"])
        names = [lc.name for lc in case.load_case_list]
        if load_case is not None and load_case not in names:
            raise ExportError(f"--load-case {load_case!r}: the run's load cases are {', '.join(names)}")
        index = 0 if load_case is None else names.index(load_case)
        model = resolve_model(case, load_case=index)
        check_group_limit(model)
    except CaseError as err:
        raise ExportError(f"{run}/case.toml: {err}") from None
    chosen = names[index] if len(names) > 1 else None
    dump, c_expected = design_file(run, design, chosen)
    if not dump.exists():
        raise ExportError(f"{run} has no {dump.name}: the run has not finished (or wrote no 0-1 design)")
    step, columns = read_dump(dump)
    chi = columns["chi"]
    if len(chi) != model.lattice.n_particles:
        raise ExportError(f"{dump} has {len(chi)} particles, the case {model.lattice.n_particles}")
    law = model.law
    route = law.lammps_route(model.lattice.diameter)
    plugin = _plugin(law) if route.plugin and not bond_table else None  # refused before anything is written
    out = Path(out) if out is not None else run / "lammps"
    out.mkdir(parents=True, exist_ok=True)
    k = model.bond_stiffness(chi)
    positions = np.column_stack([columns[c] for c in model.lattice.axes])
    bond_style, needs, plugin_load, coeffs = route.bond_style, "", "", None
    if bond_table:
        text, section = bond_tables(law, k, model.lattice.diameter, _table_range(model, positions), table_points)
        atomic_write(out / "bonds.table", text)
        coeffs = ("table", "".join(f"{t} bonds.table K{n}\n" for t, n in enumerate(section.tolist(), start=1)))
        bond_style = f"table spline {table_points}"
        needs = (f"Needs: the MOLECULE package (bond_style table): the law tabulated in bonds.table at "
                 f"{table_points} points per distinct bond stiffness ({section.max()} of them), no plugin.")
    write_data(out / "design.data", model, title=f"deto_lammps design {case.name} ({design}, iteration {step})",
               bond_stiffness=k, bond_coeffs=coeffs)
    ids = np.arange(1, len(chi) + 1)
    atomic_write(out / "chi.txt", f"# chi per atom ID: deto_lammps design {case.name} ({design})\n{len(chi)}\n"
                  + "".join(f"{i} {v!r}\n" for i, v in zip(ids.tolist(), chi.tolist())))
    for stale in ("bonds.table",) if not bond_table else ("bond_detoplugin.so", "bond_deto.cpp", "PLUGIN.md"):
        (out / stale).unlink(missing_ok=True)  # of an earlier export by the other route
    if not bond_table:
        needs = "Needs: the MOLECULE package (bond_style " + route.bond_style.split()[0] + ")."
    if route.plugin and not bond_table:
        from deto_lammps.solvers.lammps.build import current_build
        from deto_lammps.solvers.lammps.plugin import SOURCE

        shutil.copy(plugin, out / "bond_detoplugin.so")
        shutil.copy(SOURCE, out / "bond_deto.cpp")
        built_for = current_build().label
        atomic_write(out / "PLUGIN.md", _plugin_notes(law, built_for))
        needs = (f"Needs: LAMMPS 23 Jun 2022 or newer with the PLUGIN package, and bond_detoplugin.so built for it "
                 f"(the one here is for {built_for}; PLUGIN.md says how to build it for another LAMMPS).")
        plugin_load = "plugin load     ./bond_detoplugin.so"
    dt = _timestep(case, model, k, positions)
    atomic_write(out / "in.design", _input(case, model, design, step, c_expected, bond_style, needs, plugin_load, dt,
                                           chosen))
    return out


def _plugin(law) -> Path:
    from deto_lammps.solvers.lammps.plugin import PluginBuildError, resolve_plugin

    try:
        return resolve_plugin()
    except PluginBuildError as err:
        raise ExportError(f"the law {law.name} needs the bond_style deto plugin, which cannot be had here: "
                          f"{str(err).splitlines()[0]}; --bond-table exports it without the plugin") from None


def _table_range(model, positions: np.ndarray) -> tuple[float, float]:
    """Bond lengths (mm) the exported minimisation can visit: the range of the run's equilibrium,
    widened on each side by its own span and 5 % of D (FIRE from rest overshoots a little)."""
    d = model.lattice.diameter
    delta = lengths(bond_vectors(positions, model.lattice.bonds)) - d
    lo, hi = min(float(delta.min()), 0.0), max(float(delta.max()), 0.0)
    span = hi - lo
    return max(d + lo - span - 0.05 * d, 0.05 * d), d + hi + span + 0.05 * d


def _plugin_notes(law, built_for: str) -> str:
    return f"""# bond_style deto

The law of this design, {law.label}, has no bond style in LAMMPS itself. `bond_style deto LAW A`
(`bond_deto.cpp`, one file, from deto_lammps) evaluates E = k g(r - r0) per bond with
`bond_coeff N k r0`, for the laws harmonic, tanh, exp-tension-soft, exp-compression-soft,
sinh and morse. `bond_detoplugin.so` here was compiled for {built_for}.
`in.design` loads it with `plugin load`, which needs the PLUGIN package. For another LAMMPS
(23 Jun 2022 or newer, built with `-D PKG_PLUGIN=on` and shared libraries), compile it against
that build's headers and library:

```bash
c++ -O3 -std=c++17 -fPIC -shared -DLAMMPS_SMALLBIG -I$LAMMPS_DIR/include/lammps -I$MPI_INCLUDE \\
    bond_deto.cpp -o bond_detoplugin.so -L$LAMMPS_DIR/lib -llammps
```

(`$LAMMPS_DIR/include/lammps` is where `cmake --install` puts the headers; a source tree has
them in `src`. `-DLAMMPS_SMALLBIG` is LAMMPS' default integer size: use the setting your build
used. The compile needs the headers of the MPI your LAMMPS was built with, or its `STUBS` folder
for a serial build. A LAMMPS compiled with the pre-C++11 string ABI, as the PyPI wheels of
2022-2024 are, needs `-D_GLIBCXX_USE_CXX11_ABI=0` as well.)
"""


def _input(case, model, design, step, c_expected, bond_style, needs, plugin_load, dt, load_case=None) -> str:
    d = model.lattice.diameter
    solver = case.solver
    vectors, _ = load_groups(model)
    work_lines, terms = [], []
    for n, vector in enumerate(vectors, start=1):
        work = "+".join(f"({float(f)!r})*c_u[{a + 1}]" for a, f in enumerate(vector))
        work_lines.append(f"variable        deto_w{n} atom {work}")
        work_lines.append(f"compute         deto_w{n} load_{n} reduce sum v_deto_w{n}")
        terms.append(f"c_deto_w{n}")
    # a load on a held component is not applied (lammps_io.load_groups) but does work on an imposed
    # displacement, the same whatever the design: one constant, so that c is the run's F.u - U
    held_work = float(np.sum((model.force * model.imposed)[model.fixed]))
    if held_work != 0.0:
        terms.append(f"({held_work!r})")
    force_tol = solver.ftol * model.load_scale
    minimize = (f"minimize        0.0 {force_tol:.10g} {solver.max_iterations} "
                f"{EVALUATIONS_PER_ITERATION * solver.max_iterations}")
    steps = case.load_steps
    group_lines, moves = imposed_displacement_commands(model, steps)
    if steps > 1:
        solve = "\n".join([
            f"# The load in {steps} equal steps, each minimised from the last (law {model.law.name}: the stable branch)",
            *group_lines,
            f"variable        deto_n loop {steps}",
            "label           deto_ramp",
            f"variable        deto_t equal v_deto_n/{steps}",
            load_commands(model, scale_variable="deto_t"),
            *moves,
            minimize,
            "next            deto_n",
            "jump            SELF deto_ramp",
        ])
    else:
        solve = "\n".join([*group_lines, *moves, load_commands(model), minimize])
    min_modify = f"dmax {solver.dmax!r}"
    if solver.min_style == "fire":
        min_modify += f" alpha0 {FIRE_ALPHA0} tmax {FIRE_TMAX}"
    coefficients = {"harmonic": "K r0 with E = K (r - r0)^2, K = k_ij / 2",
                    "morse": "D0 alpha r0 with D0 = k_ij / (2 a^2), alpha = a",
                    "table": "bonds.table and the section of the bond's k_ij, E = k_ij g(r - r0) tabulated"}.get(
        bond_style.split()[0], "k r0 with E = k_ij g(r - r0)")
    fields = {
        "title": f"case {case.name}, design {design} (iteration {step}), {model.lattice.n_particles} particles, "
                 f"{model.lattice.n_bonds} bonds" + (f", load case {load_case}" if load_case else ""),
        "needs": needs,
        "c_expected": "an unknown c" if c_expected is None else f"c = {c_expected:.10g}",
        "comm_cutoff": f"{2.5 * d:.16g}",
        "plugin_load": plugin_load,
        "law": model.law.label,
        "coefficients": coefficients,
        "bond_style": bond_style,
        "skin": f"{0.3 * d:.16g}",
        "supports": _supports_and_springs(model),
        "load_groups": load_group_commands(model),
        "work": "\n".join(work_lines),
        "thermo_every": "1000",
        "force_tol": f"{force_tol:.4g}",
        "min_style": solver.min_style,
        "min_modify": min_modify,
        "dt": f"{dt:.10g}",
        "solve": solve,
        # c = F.u - U_tot: the springs' energy (their fixes' scalars) is stored energy as the bonds' is
        "external_work": ("+".join(terms) if terms else "0") + "".join(f"-{t}" for t in spring_energy_terms(model)),
        "u_columns": " ".join(f"c_u[{a + 1}]" for a in range(model.lattice.dim)),
        "u_names": " ".join(f"colname c_u[{a + 1}] u{c}" for a, c in enumerate(model.lattice.axes)),
        "u_list": " ".join(f"u{c}" for c in model.lattice.axes),
        **dimension_commands(model.lattice.dim),
    }
    return render_template("design.in", fields)


def imposed_displacement_commands(model, steps: int) -> tuple[list[str], list[str]]:
    """Groups of the atoms with an imposed displacement (one per distinct vector) and the
    ``displace_atoms`` lines that move them by 1/``steps`` of it (fix setforce then holds them)."""
    if not model.displacement_controlled:
        return [], []
    d = np.where(model.fixed, model.imposed, 0.0)
    moved = np.flatnonzero((d != 0).any(axis=1))
    vectors, which = np.unique(d[moved], axis=0, return_inverse=True)
    groups = ["# --- Imposed displacements (mm): fix setforce holds these atoms where displace_atoms puts them"]
    moves = []
    for n, vector in enumerate(vectors, start=1):
        ids = " ".join(str(i) for i in (moved[which.ravel() == n - 1] + 1).tolist())
        groups.append(f"group           imposed_{n} id {ids}")
        move = [repr(float(v) / steps) for v in vector] + ["0.0"] * (3 - len(vector))
        moves.append(f"displace_atoms  imposed_{n} move {' '.join(move)} units box")
    return groups, moves


def _timestep(case, model, k: np.ndarray, positions: np.ndarray) -> float:
    """FIRE's time step for the stiffest bond of the design, by its tangent k g'' at the
    equilibrium the run found (a stiffening law is stiffer there than at rest)."""
    if case.solver.dt != "auto":
        return float(case.solver.dt)
    bonds = model.lattice.bonds
    delta = lengths(bond_vectors(positions, bonds)) - model.lattice.diameter
    tangent = k * np.maximum(1.0, model.law.d2g(delta))
    return fire_timestep(model.mass, stiffest(model, float(tangent.max())))


def _supports_and_springs(model) -> str:
    """The springs to ground, then the supports, in ``inputs.boundary_conditions``' order."""
    springs = spring_commands(model)
    if not springs:
        return support_commands(model)
    return "\n".join([
        "# Springs to ground first ([[springs]], free components only): fix spring/self pulls each atom",
        "# back to its position in design.data on one component, -K u, E = K u^2 / 2 (K kN/mm per atom);",
        "# c below counts their energy (f_spring_*) with the bonds'. Then the supports:",
        springs,
        support_commands(model),
    ])
