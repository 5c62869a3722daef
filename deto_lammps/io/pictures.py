"""Pictures of a run with matplotlib (Agg, no display needed): design, convergence, stress, bond
strains.

Axes in mm, equal aspect; disks drawn at their true diameter on the deformed positions. A 3D
design (a dump with a ``uz`` column) is drawn as its solid part (chi >= 0.5, ``SOLID_THRESHOLD``) seen from three
viewpoints, and chi on the three mid-planes (the particles of the lattice plane nearest each):
matplotlib's 3D axes render without a display and need nothing beyond matplotlib, where a
ray-tracing renderer (PyVista/VTK, OVITO's module) would add a large binary dependency and an
off-screen GL context on headless cluster nodes, for pictures whose job is a glance at the design.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import EllipseCollection, LineCollection  # noqa: E402

from deto_lammps.io.dumps import read_dump  # noqa: E402
from deto_lammps.io.history import read_history  # noqa: E402
from deto_lammps.mechanics.model import SOLID_THRESHOLD  # noqa: E402


def _value_disks(ax, x, y, values, diameter, cmap, vmin, vmax) -> EllipseCollection:
    """Disks at their true diameter (mm) coloured by ``values`` on ``cmap`` from ``vmin`` to
    ``vmax``, the axes fitted to them one diameter beyond, equal aspect."""
    coll = EllipseCollection(
        np.full(len(x), diameter), np.full(len(x), diameter), np.zeros(len(x)),
        units="xy", offsets=np.column_stack([x, y]), offset_transform=ax.transData,
        cmap=cmap, linewidths=0,
    )
    coll.set_array(values)
    coll.set_clim(vmin, vmax)
    ax.add_collection(coll)
    pad = diameter
    ax.set_xlim(x.min() - pad, x.max() + pad)
    ax.set_ylim(y.min() - pad, y.max() + pad)
    ax.set_aspect("equal")
    return coll


def _disks(ax, x, y, values, diameter, cmap, vmin, vmax, label):
    """``_value_disks`` with the axes in mm and a colour bar titled ``label``."""
    coll = _value_disks(ax, x, y, values, diameter, cmap, vmin, vmax)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.figure.colorbar(coll, ax=ax, label=label, shrink=0.8)
    return coll


def _figure(x, y):
    width = max(x.max() - x.min(), 1.0)
    height = max(y.max() - y.min(), 1.0)
    w = 10.0
    return plt.subplots(figsize=(w, max(2.5, min(w, 0.85 * w * height / width + 1.2))), dpi=120)


def is_3d(columns: dict) -> bool:
    """Whether a dump holds a 3D model (it has the displacement column uz)."""
    return "uz" in columns


def mid_plane(columns: dict, axis: str, diameter: float) -> np.ndarray:
    """Indices of the particles on the lattice plane normal to ``axis`` nearest the middle of the
    undeformed model (the plane's coordinate taken on the undeformed positions)."""
    x0 = columns[axis] - columns[f"u{axis}"]
    levels = np.round(x0 / (1e-6 * diameter)).astype(np.int64)
    middle = 0.5 * (x0.min() + x0.max()) / (1e-6 * diameter)
    distinct = np.unique(levels)
    nearest = distinct[np.argmin(np.abs(distinct - middle))]
    return np.flatnonzero(levels == nearest)


# (name, elevation, azimuth) of the 3D views; matplotlib's vertical axis shows the model's y.
VIEWS = (("front", 18, -62), ("back, from below", -22, 118), ("elevation along z", 0, -90))


def _solid_views(fig, axes_slots, d: dict, diameter: float, values: np.ndarray | None = None) -> None:
    """The solid part (chi >= ``SOLID_THRESHOLD``) of a 3D dump, as spheres seen from ``VIEWS``, coloured by the
    height y (or by ``values``)."""
    solid = d["chi"] >= SOLID_THRESHOLD
    # display axes (X, Y, Z) = model (x, z, y): matplotlib draws Z upwards
    pts = np.column_stack([d["x"], d["z"], d["y"]])
    lo, hi = pts.min(axis=0) - diameter, pts.max(axis=0) + diameter
    span = float((hi - lo).max())
    for slot, (name, elev, azim) in zip(axes_slots, VIEWS):
        ax = fig.add_subplot(slot, projection="3d") if not isinstance(slot, tuple) else fig.add_subplot(*slot, projection="3d")
        ax.set_box_aspect(hi - lo)
        width_pt = 72 * fig.get_figwidth() * ax.get_position().width
        size = (0.8 * width_pt * diameter / span) ** 2  # marker area in pt^2 for a sphere of diameter D
        p = pts[solid]
        colour = p[:, 2] if values is None else values[solid]
        ax.scatter(p[:, 0], p[:, 1], p[:, 2], c=colour, cmap="viridis", s=size, depthshade=True, linewidths=0)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        ax.view_init(elev=elev, azim=azim)
        ax.set_xlabel("x (mm)", fontsize=7)
        ax.set_ylabel("z (mm)", fontsize=7)
        ax.set_zlabel("y (mm)", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.set_title(f"solid (chi >= {SOLID_THRESHOLD:g}), {name}", fontsize=8)


def _plane_panels(fig, axes, d: dict, values: np.ndarray, diameter: float, cmap, vmin, vmax, label) -> None:
    for ax, (normal, (a, b)) in zip(axes, (("z", ("x", "y")), ("y", ("x", "z")), ("x", ("z", "y")))):
        on = mid_plane(d, normal, diameter)
        _disks(ax, d[a][on], d[b][on], values[on], diameter, cmap, vmin, vmax, label)
        ax.set_xlabel(f"{a} (mm)")
        ax.set_ylabel(f"{b} (mm)")
        ax.set_title(f"mid-plane {normal} = {float(np.mean(d[normal][on] - d['u' + normal][on])):.3g} mm", fontsize=9)


def plot_design_3d(dump: str | Path, png: str | Path, diameter: float = 1.0, title: str = "") -> Path:
    """A 3D design at a glance: the solid part from three viewpoints (coloured by height y), and chi
    on the mid-planes z, y and x."""
    step, d = read_dump(dump)
    fig = plt.figure(figsize=(15, 9.5), dpi=110)
    grid = fig.add_gridspec(2, 3, height_ratios=[1.25, 1])
    _solid_views(fig, [grid[0, i] for i in range(3)], d, diameter)
    _plane_panels(fig, [fig.add_subplot(grid[1, i]) for i in range(3)], d, d["chi"], diameter, "Greys", 0.0, 1.0, "chi")
    fig.suptitle(title or f"design, iteration {step}")
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return Path(png)


def plot_design(dump: str | Path, png: str | Path, diameter: float = 1.0, title: str = "") -> Path:
    step, d = read_dump(dump)
    if is_3d(d):
        return plot_design_3d(dump, png, diameter, title)
    fig, ax = _figure(d["x"], d["y"])
    _disks(ax, d["x"], d["y"], d["chi"], diameter, "Greys", 0.0, 1.0, "chi")
    ax.set_title(title or f"design, iteration {step}")
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return Path(png)


def plot_stress(dump: str | Path, png: str | Path, diameter: float = 1.0, title: str = "") -> Path:
    """Hydrostatic stress (diverging, tension positive) and von Mises, on solid particles (3D: on
    the solid particles of the mid-planes)."""
    step, d = read_dump(dump)
    solid = d["chi"] >= SOLID_THRESHOLD
    if is_3d(d):
        hyd, vm = np.where(solid, d["s_hyd"] * 1e3, np.nan), np.where(solid, d["s_vm"] * 1e3, np.nan)
        fig, axes = plt.subplots(2, 3, figsize=(15, 7.5), dpi=110)
        lim = float(np.nanpercentile(np.abs(hyd), 99)) if solid.any() else 1.0
        _plane_panels(fig, axes[0], d, hyd, diameter, "RdBu_r", -(lim or 1.0), lim or 1.0,
                      "hydrostatic stress (MPa), tension > 0")
        _plane_panels(fig, axes[1], d, vm, diameter, "viridis", 0.0,
                      (float(np.nanpercentile(vm, 99)) if solid.any() else 1.0) or 1.0, "von Mises stress (MPa)")
        fig.suptitle(title or f"stress on particles with chi >= {SOLID_THRESHOLD:g} (blank: void), mid-planes, "
                              f"iteration {step}")
        fig.tight_layout()
        fig.savefig(png)
        plt.close(fig)
        return Path(png)
    x, y = d["x"][solid], d["y"][solid]
    hyd, vm = d["s_hyd"][solid] * 1e3, d["s_vm"][solid] * 1e3  # GPa -> MPa
    fig, axes = plt.subplots(2, 1, figsize=(10, 2 * max(2.5, 7.5 * (np.ptp(y) + 1) / (np.ptp(x) + 1) + 1.2)), dpi=120)
    lim = float(np.percentile(np.abs(hyd), 99)) or 1.0
    _disks(axes[0], x, y, hyd, diameter, "RdBu_r", -lim, lim, "hydrostatic stress (MPa), tension > 0")
    _disks(axes[1], x, y, vm, diameter, "viridis", 0.0, float(np.percentile(vm, 99)) or 1.0, "von Mises stress (MPa)")
    axes[0].set_title(title or f"stress on particles with chi >= {SOLID_THRESHOLD:g}, iteration {step}")
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return Path(png)


def bond_strain_figure(positions: np.ndarray, bonds: np.ndarray, strain: np.ndarray, chi: np.ndarray,
                       diameter: float = 1.0, limit: float | None = None, vmax: float | None = None,
                       title: str = ""):
    """A 2D design's bonds between solid particles (chi >= 0.5) drawn on the deformed
    ``positions`` (mm, ``(N, 2)``) as lines coloured by |strain| (``(M,)``, dimensionless) from 0
    to ``vmax`` (default the largest, or ``limit`` if larger), void particles as faint disks. With
    a ``limit`` its place on the colour bar is marked and the bonds above it drawn thicker."""
    solid = (chi[bonds] >= SOLID_THRESHOLD).all(axis=1)
    magnitude = np.abs(strain[solid])
    largest = float(magnitude.max()) if solid.any() else 0.0
    top = vmax or max(largest, limit or 0.0) or 1.0
    x, y = positions[:, 0], positions[:, 1]
    fig, ax = _figure(x, y)
    void = chi < SOLID_THRESHOLD
    _plain_disks(ax, positions[void], diameter, "0.93", zorder=0)
    over = magnitude > limit if limit is not None else np.zeros(len(magnitude), dtype=bool)
    lines = LineCollection(positions[bonds[solid]], cmap="inferno_r", zorder=1, linewidths=np.where(over, 2.4, 1.2))
    lines.set_array(magnitude)
    lines.set_clim(0.0, top)
    ax.add_collection(lines)
    ax.set_xlim(x.min() - diameter, x.max() + diameter)
    ax.set_ylim(y.min() - diameter, y.max() + diameter)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    bar = fig.colorbar(lines, ax=ax, label="|bond strain| (solid bonds)", shrink=0.8)
    if limit is not None:
        bar.ax.axhline(min(limit, top), color="tab:blue", linewidth=2)
    ax.set_title(title or f"largest solid-bond strain {largest:.4g}" + (f" (limit {limit:.4g})" if limit else ""))
    fig.tight_layout()
    return fig


def plot_bond_strains(dump: str | Path, bonds: np.ndarray, png: str | Path, diameter: float = 1.0,
                      limit: float | None = None, vmax: float | None = None, title: str = "") -> Path:
    """``bond_strain_figure`` of a 2D dump's deformed positions (x, y) and chi, the strains
    (|r| - r0) / r0 of the lattice's ``bonds`` (``(M, 2)`` particle indices in atom-id order,
    rest length r0 = ``diameter``, mm)."""
    _, d = read_dump(dump)
    if is_3d(d):
        raise ValueError(f"{dump}: a 3D dump; bond-strain pictures are 2D only")
    positions = np.column_stack([d["x"], d["y"]])
    strain = (np.linalg.norm(positions[bonds[:, 1]] - positions[bonds[:, 0]], axis=1) - diameter) / diameter
    fig = bond_strain_figure(positions, bonds, strain, d["chi"], diameter, limit, vmax, title)
    fig.savefig(png)
    plt.close(fig)
    return Path(png)


def load_case_names(columns: dict) -> list[str]:
    """The load cases of a dump with several (its ux_NAME columns), in file order."""
    return [k[3:] for k in columns if k.startswith("ux_")]


def plot_deformed(dump: str | Path, png: str | Path, diameter: float = 1.0, title: str = "") -> Path:
    """The design on each load case's deformed shape (ux_NAME, uy_NAME of the dump), one panel
    per load case, displacements magnified by one factor so that the largest is 5 % of the span."""
    step, d = read_dump(dump)
    names = load_case_names(d)
    if is_3d(d):
        return _plot_deformed_3d(d, names, png, diameter, title)
    x0, y0 = d["x"] - d["ux"], d["y"] - d["uy"]
    largest = max(float(np.hypot(d[f"ux_{n}"], d[f"uy_{n}"]).max()) for n in names)
    span = max(float(np.ptp(x0)), float(np.ptp(y0)), diameter)
    scale = 0.05 * span / largest if largest > 0 else 1.0
    width, height = np.ptp(x0) + 2 * diameter, np.ptp(y0) + 2 * diameter
    fig, axes = plt.subplots(len(names), 1, figsize=(10, len(names) * max(2.5, 8.5 * height / width + 1.0)),
                             dpi=120, squeeze=False)
    for ax, n in zip(axes[:, 0], names):
        _disks(ax, x0 + scale * d[f"ux_{n}"], y0 + scale * d[f"uy_{n}"], d["chi"], diameter, "Greys", 0.0, 1.0, "chi")
        ax.set_title(f"load case {n}: displacements x {scale:.3g}", fontsize=10)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return Path(png)


def _plot_deformed_3d(d: dict, names: list[str], png, diameter: float, title: str) -> Path:
    x0 = np.column_stack([d[c] - d[f"u{c}"] for c in "xyz"])
    largest = max(float(np.linalg.norm(np.column_stack([d[f"u{c}_{n}"] for c in "xyz"]), axis=1).max()) for n in names)
    span = max(float(np.ptp(x0, axis=0).max()), diameter)
    scale = 0.05 * span / largest if largest > 0 else 1.0
    fig = plt.figure(figsize=(6 * len(names), 5), dpi=110)
    for j, n in enumerate(names):
        view = dict(d)
        for a, c in enumerate("xyz"):
            view[c] = x0[:, a] + scale * d[f"u{c}_{n}"]
        _solid_views(fig, [(1, len(names), j + 1)], view, diameter)
        fig.axes[-1].set_title(f"load case {n}: displacements x {scale:.3g}", fontsize=9)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return Path(png)


def _goals_beside(history_csv: Path) -> dict:
    """summary.json's ``objective`` and ``constraints`` in the folder of ``history_csv`` ({} without one)."""
    import json

    summary = history_csv.parent / "summary.json"
    try:
        data = json.loads(summary.read_text())
    except (OSError, ValueError):
        return {}
    return {key: data[key] for key in ("objective", "constraints") if data.get(key) is not None}


# summary.json of runs before it had labels: the names of its kinds then (a displacement's adds its axis)
_LABELS_BEFORE = {"compliance": "c", "volume": "volume fraction", "displacement": "output displacement"}


def _response_label(response: dict) -> tuple[str, str]:
    """(axis label, unit as printed) of an objective or constraint of summary.json."""
    name, unit = response.get("label"), response.get("unit", "")
    if name is None:
        kind = response.get("kind")
        name = _LABELS_BEFORE.get(kind, str(kind)) + (f" u_{response['direction']}" if response.get("direction") else "")
    return (f"{name} ({unit})" if unit and unit != "1" else name), ("" if unit in ("", "1") else f" {unit}")


def convergence_figure(history: dict, goals: dict | None = None, title: str = ""):
    """The convergence figure of a history (``read_history``'s columns) as a matplotlib Figure.

    The paper's problem (no ``objective`` column): c in J, and the volume fraction on a second
    axis against its limit. A posed problem (``objective`` and ``constraint_N`` columns; ``goals``:
    summary.json's ``objective`` and ``constraints``, kinds and units and limits): the objective the
    run optimises in its unit (a mechanism's output displacement in mm, the volume fraction, c in
    J), and below it one panel per constraint, its value against a horizontal line at its limit."""
    goals = goals or {}
    h, it = history, history["iteration"]
    limits = [c.get("limit") for c in goals.get("constraints") or []]
    if "objective" not in h:
        fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
        cases = [k for k in h if k.startswith("c_")]
        # under displacement control c = F.u - U_tot is negative (-U_tot without dead loads): plot -c
        sign, label = (-1.0, "-c = U_tot - F.u (J)") if np.all(h["c"] < 0) else (1.0, "c = U* (J)")
        ax.plot(it, sign * h["c"], color="C0", label=label.split(" (")[0])
        for j, k in enumerate(cases):
            ax.plot(it, sign * h[k], color="C0", lw=0.8, ls=("--", ":", "-.")[j % 3], label=f"{k} (load case)")
        if cases:
            ax.legend(fontsize=8, loc="upper right")
        ax.set_xlabel("design iteration")
        ax.set_ylabel(label, color="C0")
        if np.all(sign * h["c"] > 0):
            ax.set_yscale("log")
        ax2 = ax.twinx()
        ax2.plot(it, h["volume_fraction"], color="C1", label="volume fraction")
        if limits and limits[0] is not None:
            ax2.axhline(limits[0], color="C1", ls="--", lw=0.8, label="limit")
        ax2.set_ylabel("volume fraction", color="C1")
        ax2.set_ylim(0, 1)
        ax.set_title(title or f"final c = {h['c'][-1]:.5g} J after {int(it[-1])} iterations")
        fig.tight_layout()
        return fig
    n_constraints = len([k for k in h if k.startswith("constraint_")])
    objective = goals.get("objective") or {"kind": "objective", "unit": ""}
    label, unit = _response_label(objective)
    fig, axes = plt.subplots(1 + n_constraints, 1, sharex=True, figsize=(7, 3 + 2 * n_constraints), dpi=120,
                             squeeze=False)
    ax = axes[0, 0]
    goal = objective.get("goal")
    ax.plot(it, h["objective"], color="C0", label=f"objective ({goal})" if goal else "objective")
    ax.set_ylabel(label)
    ax.legend(fontsize=8, loc="best")
    if objective.get("log_axis", objective.get("unit") == "J") and np.all(h["objective"] > 0):  # before: c's, in J
        ax.set_yscale("log")
    for i in range(n_constraints):
        cax = axes[1 + i, 0]
        spec = (goals.get("constraints") or [])[i] if i < len(goals.get("constraints") or []) else {}
        c_label, _ = _response_label(spec) if spec else (f"constraints[{i}]", "")
        cax.plot(it, h[f"constraint_{i}"], color=f"C{1 + i}", label=f"constraints[{i}]")
        if spec.get("limit") is not None:
            cax.axhline(spec["limit"], color="k", ls="--", lw=0.8, label=f"limit {spec['limit']:.4g}")
        cax.set_ylabel(c_label)
        cax.legend(fontsize=8, loc="best")
    axes[-1, 0].set_xlabel("design iteration")
    name = label.split(" (")[0]
    ax.set_title(title or f"final {name} = {h['objective'][-1]:.5g}{unit} after {int(it[-1])} iterations")
    fig.tight_layout()
    return fig


def plot_convergence(history_csv: str | Path, png: str | Path, title: str = "", goals: dict | None = None) -> Path:
    """convergence.png of a history.csv (``convergence_figure``); ``goals`` default: the
    summary.json beside it."""
    history_csv = Path(history_csv)
    fig = convergence_figure(read_history(history_csv), _goals_beside(history_csv) if goals is None else goals, title)
    fig.savefig(png)
    plt.close(fig)
    return Path(png)


def plot_run(directory: str | Path, diameter: float | None = None, name: str | None = None) -> list[Path]:
    """All pictures of a run folder (``design.png``, ``convergence.png``, ``design_01.png``,
    ``deformed.png`` for several load cases, and ``stress.png`` when those dumps exist); returns
    the PNGs written."""
    directory = Path(directory)
    if diameter is None or name is None:
        import json

        summary = json.loads((directory / "summary.json").read_text())
        diameter = diameter or summary["resolved_case"]["geometry"]["D"]
        name = name or summary["case"]
    out = [
        plot_design(directory / "final.dump", directory / "design.png", diameter, f"{name}: final design"),
        plot_convergence(directory / "history.csv", directory / "convergence.png"),
    ]
    if (directory / "final_01.dump").exists():
        out.append(plot_design(directory / "final_01.dump", directory / "design_01.png", diameter,
                               f"{name}: 0-1 design"))
    _, cols = read_dump(directory / "final.dump")
    if load_case_names(cols):
        out.append(plot_deformed(directory / "final.dump", directory / "deformed.png", diameter,
                                 f"{name}: final design under each load case"))
    if "s_hyd" in cols:
        out.append(plot_stress(directory / "final.dump", directory / "stress.png", diameter))
    return out


def plot_sweep(sweep, rows: list[dict], out: str | Path) -> list[Path]:
    """``sweep.png``: c (grey and 0-1) against the swept parameter; ``designs.png``: the final
    designs stacked, each titled with its parameters and c."""
    out = Path(out)
    done = [r for r in rows if r.get("c") is not None]
    written = []
    if not done:
        return written
    keys = list(dict.fromkeys(k for p in sweep.points for k in p.overrides))
    key = keys[0]
    uniform = all(key in r for r in done)
    labels = [str(r[key]) if uniform else r["name"] for r in done]
    numeric = uniform and all(isinstance(r[key], (int, float)) and not isinstance(r[key], bool) for r in done)
    xs = [r[key] for r in done] if numeric else list(range(len(done)))
    fig, ax = plt.subplots(figsize=(6.5, 4), dpi=120)
    ax.plot(xs, [r["c"] for r in done], "o-", label="c, grey design")
    if all(r.get("c_01") is not None for r in done):
        ax.plot(xs, [r["c_01"] for r in done], "s--", label="c, 0-1 design")
    if not numeric:
        ax.set_xticks(xs, labels)
    ax.set_xlabel(key if uniform and len(keys) == 1 else ("case" if not uniform else f"{key} (first of {keys})"))
    ax.set_ylabel("c (J)")
    ax.set_title(f"{sweep.name}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "sweep.png")
    plt.close(fig)
    written.append(out / "sweep.png")

    dumps = [(r, out / r["name"] / "final.dump") for r in done if (out / r["name"] / "final.dump").exists()]
    if dumps:
        fig, axes = plt.subplots(len(dumps), 1, figsize=(8, 3.2 * len(dumps)), dpi=100, squeeze=False)
        for ax, (r, dump) in zip(axes[:, 0], dumps):
            _, d = read_dump(dump)
            if is_3d(d):  # the z mid-plane of a 3D design
                on = mid_plane(d, "z", 1.0)
                d = {k: v[on] for k, v in d.items()}
            summary = Path(dump).parent / "summary.json"
            import json

            diameter = json.loads(summary.read_text())["resolved_case"]["geometry"]["D"]
            _value_disks(ax, d["x"], d["y"], d["chi"], diameter, "Greys", 0.0, 1.0)
            ax.set_title(", ".join(f"{k.split('.')[-1]} = {r[k]}" for k in keys if k in r)
                         + f":  c = {r['c']:.4g} J", fontsize=10)
            ax.tick_params(labelsize=7)
        fig.tight_layout()
        fig.savefig(out / "designs.png")
        plt.close(fig)
        written.append(out / "designs.png")
    return written


# --- the scene of a case: what its selectors pick (deto check) -------------------------------------

SCENE_BASE, SCENE_SOLID, SCENE_VOID = "#d9d9d9", "#3a3a3a", "#f2a1a1"
SCENE_SUPPORT_COLOURS = ("#1f4e9c", "#17a2b8", "#5a3d99", "#0b7a75", "#3b6fd1", "#7f7f7f")
SCENE_LOAD_CASE_COLOURS = ("#e8710a", "#c0157c", "#2e9e3e", "#8c564b", "#bcbd22", "#d62728")


def _support_marker(fix: str, dim: int) -> str:
    """'^' every component held (hinge, clamp), 's' two of three (3D), 'o' one (a roller)."""
    return "^" if len(fix) >= dim else ("s" if len(fix) == 2 else "o")


def _plain_disks(ax, xy: np.ndarray, diameter: float, colour, zorder: float, edge=None) -> None:
    """Disks of one colour at their true diameter (no colour map)."""
    n = len(xy)
    ax.add_collection(EllipseCollection(
        np.full(n, diameter), np.full(n, diameter), np.zeros(n), units="xy", offsets=xy,
        offset_transform=ax.transData, facecolors=colour, edgecolors=edge or "none",
        linewidths=0.4 if edge else 0, zorder=zorder))


def _scene_panel(ax, lattice, entries: list[dict], axes: tuple[int, int], arrow: float, force_max: float,
                 load_colour: dict, support_colour: dict, points_per_mm: float) -> tuple[list, bool]:
    """One view of the scene: the lattice projected on the plane of ``axes`` (model axis indices),
    with what every entry picks; returns the corners (mm) the limits must include, and whether a
    load normal to the view is marked (an X)."""
    a, b = axes
    x = lattice.positions[:, [a, b]]
    d = lattice.diameter
    corners = [x.min(axis=0) - d, x.max(axis=0) + d]
    normal = False
    _plain_disks(ax, x, d, SCENE_BASE, 1)
    for e in entries:
        picked = x[e["indices"]]
        kind = e["kind"]
        # a few marked particles stand out at 10 pt; many (a face) at about their own size
        marker_pts = (float(np.clip(0.6 * d * points_per_mm, 10.0, 24.0)) if e["count"] <= 12
                      else float(np.clip(1.2 * d * points_per_mm, 4.0, 10.0)))
        if kind == "passive":
            _plain_disks(ax, picked, d, SCENE_SOLID if e["value"] == "solid" else SCENE_VOID, 2)
        elif kind == "support":
            ax.plot(picked[:, 0], picked[:, 1], ls="none", marker=_support_marker(e["fix"], lattice.dim),
                    ms=marker_pts, mfc=support_colour[e["key"]], mec="black", mew=0.6,
                    zorder=5 - 1e-6 * e["count"])  # a support of few particles on top of one of many
            shown = {}
            if e.get("displacements"):
                shown = {n: v for n, v in e["displacements"].items() if any(v)}
            elif e.get("displacement") is not None and any(e["displacement"]):
                shown = {None: e["displacement"]}
            for name, u in shown.items():
                u2 = np.array([u[a], u[b]], dtype=float)
                if np.linalg.norm(u2) == 0:
                    continue
                head = picked.mean(axis=0)
                tip = head + 0.6 * arrow * u2 / np.linalg.norm(u2)
                ax.annotate("", xy=tip, xytext=head, zorder=6, arrowprops={
                    "arrowstyle": "-|>", "ls": "--", "lw": 1.4, "mutation_scale": 12,
                    "color": load_colour.get(name, support_colour[e["key"]])})
                corners.append(tip)
        elif kind == "load":
            colour = load_colour[e["load_case"]]
            _plain_disks(ax, picked, d, colour, 3, edge="black")
            f2 = np.array([e["force"][a], e["force"][b]], dtype=float)
            head = picked.mean(axis=0)
            size = np.linalg.norm(f2)
            if size <= 1e-12 * np.linalg.norm(e["force"]):  # the force is normal to this view
                ax.plot(*head, ls="none", marker="X", ms=marker_pts, mfc=colour, mec="black", mew=0.6, zorder=6)
                normal = True
                continue
            length = arrow * max(size / force_max, 0.25)
            u = f2 / size
            # the head stops at the edge of the first disk the arrow meets, the tail leaves room for its label
            head = head + (float((picked @ u).min() - head @ u) - 0.5 * d) * u
            tail = head - length * u
            corners.append(tail - 2.0 * d * u)
            ax.annotate("", xy=head, xytext=tail, zorder=6, arrowprops={
                "arrowstyle": "-|>", "lw": 2.2, "mutation_scale": 16, "color": colour, "shrinkA": 0, "shrinkB": 0})
            ax.annotate(f"{np.linalg.norm(e['force']):.3g} kN", xy=tail, xytext=(0, 3 if f2[1] <= 0 else -3),
                        textcoords="offset points",
                        ha="center", va="bottom" if f2[1] <= 0 else "top", fontsize=8, color=colour, zorder=7)
        else:  # a kind this picture does not know yet: its particles, marked
            ax.plot(picked[:, 0], picked[:, 1], ls="none", marker="D", ms=0.8 * marker_pts, mfc="none",
                    mec="black", mew=0.8, zorder=5)
        if "plane" in e and e.get("axis") in (a, b):  # an entry's plane (``plane`` mm on ``axis``), seen edge-on
            line = ax.axvline if e["axis"] == a else ax.axhline
            line(e["plane"], ls="--", lw=1.0, color="black", zorder=4)
    return corners, normal


def _scene_legend(lattice, entries: list[dict], supports: list[dict], load_colour: dict, support_colour: dict) -> list:
    """The legend handles of ``plot_scene``: the lattice, passive regions, supports, loads and the
    other entries, each with its key, label and particle count."""
    from matplotlib.lines import Line2D

    dim = lattice.dim

    def particles(n: int) -> str:
        return f"{n} particle{'' if n == 1 else 's'}"

    disk = {"ls": "none", "marker": "o", "ms": 9, "mec": "none"}
    handles = [Line2D([], [], mfc=SCENE_BASE, label=f"lattice ({particles(lattice.n_particles)})", **disk)]
    for value, colour in (("solid", SCENE_SOLID), ("void", SCENE_VOID)):
        regions = [e for e in entries if e["kind"] == "passive" and e["value"] == value]
        if regions:
            count = len(np.unique(np.concatenate([e["indices"] for e in regions])))
            handles.append(Line2D([], [], mfc=colour, label=f"passive {value} ({', '.join(e['key'] for e in regions)}: "
                                  f"{particles(count)})", **disk))
    for e in supports:
        handles.append(Line2D([], [], ls="none", marker=_support_marker(e["fix"], dim), ms=9,
                              mfc=support_colour[e["key"]], mec="black", mew=0.6,
                              label=f"{e['key']}: {e['label']} ({particles(e['count'])})"))
    for e in entries:
        if e["kind"] == "load":
            handles.append(Line2D([], [], color=load_colour[e["load_case"]], lw=2.2, marker=">", ms=7,
                                  label=f"{e['key']}: {e['label']} ({particles(e['count'])})"))
        elif e["kind"] not in ("support", "passive"):
            handles.append(Line2D([], [], ls="none", marker="D", ms=7, mfc="none", mec="black",
                                  label=f"{e['key']}: {e['label']} ({particles(e['count'])})"))
    return handles


def plot_scene(lattice, entries: list[dict], png: str | Path, title: str = "") -> Path:
    """The model before a run, with what each selector picks (``setup.scene.describe_selections``):
    every particle a light grey disk of diameter D, passive solid dark, passive void light red,
    supports marked on their particles (triangle: every component held, square: two of three,
    circle: one; dashed arrow: an imposed displacement), loads as arrows into the centroid of
    their particles, scaled with their kN (one colour per load case, the loaded particles in that
    colour). 3D (fcc): two projections, x-y (along z) and x-z (along y); a force normal to a
    view is an X there. Entries of other kinds (planes, springs, ...) mark their particles
    with open diamonds and get a legend entry of their key and label; an entry with a ``plane``
    (mm, on its ``axis``) also draws that plane edge-on. Returns ``png``."""
    dim, d = lattice.dim, lattice.diameter
    views = [(0, 1)] if dim == 2 else [(0, 1), (0, 2)]
    spans = np.ptp(lattice.positions, axis=0) + 2 * d
    names = list(dict.fromkeys(e["load_case"] for e in entries if e["kind"] == "load"))
    for e in entries:
        for name in (e.get("displacements") or {}):
            if name not in names:
                names.append(name)
    load_colour = {n: SCENE_LOAD_CASE_COLOURS[i % len(SCENE_LOAD_CASE_COLOURS)] for i, n in enumerate(names)}
    supports = [e for e in entries if e["kind"] == "support"]
    support_colour = {e["key"]: SCENE_SUPPORT_COLOURS[i % len(SCENE_SUPPORT_COLOURS)] for i, e in enumerate(supports)}
    forces = [float(np.linalg.norm(e["force"])) for e in entries if e["kind"] == "load"]
    force_max = max(forces, default=1.0) or 1.0
    arrow = max(0.12 * float(spans.max()), 1.5 * d)  # the largest load's arrow, mm

    width_in = 10.0
    points_per_mm = 72 * 0.85 * width_in / spans[0]
    fig, axs = plt.subplots(len(views), 1, figsize=(width_in, 4.0 * len(views)), dpi=120, squeeze=False,
                            sharex=True, layout="constrained")
    heights = []
    for ax, view in zip(axs[:, 0], views):
        corners, normal = _scene_panel(ax, lattice, entries, view, arrow, force_max, load_colour, support_colour,
                                       points_per_mm)
        corners = np.array(corners)
        lo, hi = corners.min(axis=0) - 0.5 * d, corners.max(axis=0) + 0.5 * d
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_ylabel(f"{'xyz'[view[1]]} (mm)")
        heights.append((hi[1] - lo[1]) / (hi[0] - lo[0]))
        if dim == 3:
            along = "xyz"[3 - view[0] - view[1]]
            ax.set_title(f"projection on the {'xyz'[view[0]]}-{'xyz'[view[1]]} plane (along {along})"
                         + (f"; X: a load along {along}" if normal else ""), fontsize=9)
    axs[-1, 0].set_xlabel("x (mm)")
    # the figure as tall as the panels at their true aspect plus the titles (the legend goes below)
    fig.set_size_inches(width_in, float(np.clip(0.85 * width_in * sum(heights) + 0.45 * len(views) + 0.7,
                                                2.5, 16.0)))
    if len(views) > 1:
        axs[0, 0].get_gridspec().set_height_ratios(heights)

    handles = _scene_legend(lattice, entries, supports, load_colour, support_colour)
    fig.legend(handles=handles, loc="outside lower center", ncol=2 if len(handles) > 3 else len(handles),
               fontsize=8, frameon=False)
    shape = " x ".join(f"{v:.4g}" for v in lattice.extent)
    counts = f"{lattice.n_particles} particles, {lattice.n_bonds} bonds ({lattice.kind} {dim}D, {shape} mm)"
    fig.suptitle(f"{title}\n{counts}" if title else counts, fontsize=10)
    fig.savefig(png, bbox_inches="tight")
    plt.close(fig)
    return Path(png)
