"""Pictures of a run with matplotlib (Agg, no display needed): design, convergence, stress.

Axes in mm, equal aspect; disks drawn at their true diameter on the deformed positions.
"""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import EllipseCollection  # noqa: E402


def read_dump(path: str | Path) -> tuple[int, dict[str, np.ndarray]]:
    """A single-frame LAMMPS text dump -> (timestep, {column: values}), sorted by id."""
    lines = Path(path).read_text().splitlines()
    step = int(lines[lines.index("ITEM: TIMESTEP") + 1])
    header = next(i for i, s in enumerate(lines) if s.startswith("ITEM: ATOMS"))
    names = lines[header].split()[2:]
    table = np.loadtxt(lines[header + 1 :], ndmin=2)
    table = table[np.argsort(table[:, names.index("id")])]
    return step, {name: table[:, j] for j, name in enumerate(names)}


def read_history(path: str | Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in (rows[0] if rows else {})}


def _disks(ax, x, y, values, diameter, cmap, vmin, vmax, label):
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
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.figure.colorbar(coll, ax=ax, label=label, shrink=0.8)
    return coll


def _figure(x, y):
    width = max(x.max() - x.min(), 1.0)
    height = max(y.max() - y.min(), 1.0)
    w = 10.0
    return plt.subplots(figsize=(w, max(2.5, min(w, 0.85 * w * height / width + 1.2))), dpi=120)


def plot_design(dump: str | Path, png: str | Path, diameter: float = 1.0, title: str = "") -> Path:
    step, d = read_dump(dump)
    fig, ax = _figure(d["x"], d["y"])
    _disks(ax, d["x"], d["y"], d["chi"], diameter, "Greys", 0.0, 1.0, "chi")
    ax.set_title(title or f"design, iteration {step}")
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return Path(png)


def plot_stress(dump: str | Path, png: str | Path, diameter: float = 1.0, title: str = "") -> Path:
    """Hydrostatic stress (diverging, tension positive) and von Mises, on solid particles."""
    step, d = read_dump(dump)
    solid = d["chi"] >= 0.5
    x, y = d["x"][solid], d["y"][solid]
    hyd, vm = d["s_hyd"][solid] * 1e3, d["s_vm"][solid] * 1e3  # GPa -> MPa
    fig, axes = plt.subplots(2, 1, figsize=(10, 2 * max(2.5, 7.5 * (np.ptp(y) + 1) / (np.ptp(x) + 1) + 1.2)), dpi=120)
    lim = float(np.percentile(np.abs(hyd), 99)) or 1.0
    _disks(axes[0], x, y, hyd, diameter, "RdBu_r", -lim, lim, "hydrostatic stress (MPa), tension > 0")
    _disks(axes[1], x, y, vm, diameter, "viridis", 0.0, float(np.percentile(vm, 99)) or 1.0, "von Mises stress (MPa)")
    axes[0].set_title(title or f"stress on particles with chi >= 0.5, iteration {step}")
    fig.tight_layout()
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


def plot_convergence(history_csv: str | Path, png: str | Path, title: str = "") -> Path:
    h = read_history(history_csv)
    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    cases = [k for k in h if k.startswith("c_")]
    # under displacement control c = F.u - U_tot is negative (-U_tot without dead loads): plot -c
    sign, label = (-1.0, "-c = U_tot - F.u (J)") if np.all(h["c"] < 0) else (1.0, "c = U* (J)")
    ax.plot(h["iteration"], sign * h["c"], color="C0", label=label.split(" (")[0])
    for j, k in enumerate(cases):
        ax.plot(h["iteration"], sign * h[k], color="C0", lw=0.8, ls=("--", ":", "-.")[j % 3], label=f"{k} (load case)")
    if cases:
        ax.legend(fontsize=8, loc="upper right")
    ax.set_xlabel("design iteration")
    ax.set_ylabel(label, color="C0")
    if np.all(sign * h["c"] > 0):
        ax.set_yscale("log")
    ax2 = ax.twinx()
    ax2.plot(h["iteration"], h["volume_fraction"], color="C1")
    ax2.set_ylabel("volume fraction", color="C1")
    ax2.set_ylim(0, 1)
    ax.set_title(title or f"final c = {h['c'][-1]:.5g} J after {int(h['iteration'][-1])} iterations")
    fig.tight_layout()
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
            summary = Path(dump).parent / "summary.json"
            import json

            diameter = json.loads(summary.read_text())["resolved_case"]["geometry"]["D"]
            coll = EllipseCollection(
                np.full(len(d["x"]), diameter), np.full(len(d["x"]), diameter), np.zeros(len(d["x"])), units="xy",
                offsets=np.column_stack([d["x"], d["y"]]), offset_transform=ax.transData, cmap="Greys", linewidths=0)
            coll.set_array(d["chi"])
            coll.set_clim(0, 1)
            ax.add_collection(coll)
            ax.set_xlim(d["x"].min() - diameter, d["x"].max() + diameter)
            ax.set_ylim(d["y"].min() - diameter, d["y"].max() + diameter)
            ax.set_aspect("equal")
            ax.set_title(", ".join(f"{k.split('.')[-1]} = {r[k]}" for k in keys if k in r)
                         + f":  c = {r['c']:.4g} J", fontsize=10)
            ax.tick_params(labelsize=7)
        fig.tight_layout()
        fig.savefig(out / "designs.png")
        plt.close(fig)
        written.append(out / "designs.png")
    return written
