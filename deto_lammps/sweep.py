"""Parameter sweeps: a sweep file expands into named cases; how they are executed is separate.

A sweep file (TOML) names a base case and the overrides to apply::

    case = "../cases/simply_supported.toml"   # relative to the sweep file
    [grid]                                     # every combination of these lists
    "optimizer.f" = [0.5, 0.6, 0.7]
    [[points]]                                 # and/or explicit override sets
    "geometry.nelx" = 90
    "geometry.D" = 1.5

Each case runs into ``OUT/<name>`` (named from its parameters); a case whose folder holds a
``summary.json`` is not run again, so a cut-off sweep resumes where it stopped. ``results.csv``
collects every parameter and the summary figures of every case.
"""

from __future__ import annotations

import csv
import itertools
import json
import re
import tomllib
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from .case import CaseError, load_case

SUMMARY_COLUMNS = ("status", "converged", "iterations", "c", "c_01", "volume_fraction", "n_particles",
                   "max_bond_strain", "wall_seconds", "error")


@dataclass
class SweepPoint:
    name: str
    overrides: dict[str, Any]

    @property
    def set_args(self) -> list[str]:
        return [f"{k}={_toml_value(v)}" for k, v in self.overrides.items()]


@dataclass
class Sweep:
    name: str
    case: Path
    points: list[SweepPoint]
    description: str = ""
    common: dict[str, Any] = field(default_factory=dict)
    """Overrides applied to every point (``[set]`` table), e.g. an iteration cap for a quick look."""


def _toml_value(v: Any) -> str:
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def point_name(overrides: dict[str, Any]) -> str:
    parts = []
    for key, value in overrides.items():
        short = key.split(".")[-1]
        text = "-".join(str(x) for x in value) if isinstance(value, list) else str(value)
        parts.append(f"{short}-{text}")
    return re.sub(r"[^A-Za-z0-9_.\-]+", "_", "_".join(parts)) or "base"


def _flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"optimizer": {"f": 0.5}}`` or ``{"optimizer.f": 0.5}`` -> ``{"optimizer.f": 0.5}``."""
    out = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def load_sweep(path: str | Path, extra_overrides: list[str] | None = None) -> Sweep:
    """Read and check a sweep file: every point must give a valid case. Raises ``CaseError``."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise CaseError(f"cannot read sweep file {path}: {err}") from None
    unknown = set(data) - {"name", "description", "case", "grid", "points", "set"}
    if unknown:
        raise CaseError(f"sweep file {path}: unknown keys {sorted(unknown)}; allowed: name, description, case, "
                        "grid, points, set")
    if "case" not in data:
        raise CaseError(f"sweep file {path}: 'case' (the base case file) is missing")
    case = (path.parent / data["case"]).resolve()
    grid = _flatten(data.get("grid", {}))
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise CaseError(f"sweep file {path}: grid.{key} must be a non-empty list, got {values!r}")
    overrides = [dict(zip(grid, combo)) for combo in itertools.product(*grid.values())] if grid else []
    overrides += [_flatten(p) for p in data.get("points", [])]
    if not overrides:
        raise CaseError(f"sweep file {path}: give a [grid] or [[points]]")
    common = _flatten(data.get("set", {}))
    points = [SweepPoint(point_name(o), o) for o in overrides]
    names = [p.name for p in points]
    if len(set(names)) != len(names):
        raise CaseError(f"sweep file {path}: two points have the same parameters: {names}")
    sweep = Sweep(data.get("name", path.stem), case, points, data.get("description", ""), common)
    common_args = [f"{k}={_toml_value(v)}" for k, v in common.items()] + list(extra_overrides or [])
    sweep.common_args = common_args  # type: ignore[attr-defined]
    for p in points:
        try:
            load_case(case, common_args + p.set_args)
        except CaseError as err:
            raise CaseError(f"sweep {path}, point {p.name}: {err}") from None
    return sweep


def run_point(case_path: str, set_args: list[str], out: str) -> dict[str, Any]:
    """Run one case into ``out`` (skipped if already finished); return its summary. Runs in the
    caller's process: give each point its own process when running several at once."""
    out_dir = Path(out)
    summary_file = out_dir / "summary.json"
    if summary_file.exists():
        return json.loads(summary_file.read_text())
    from .optimize import optimize

    case = load_case(case_path, set_args + ["output.progress=false"])
    try:
        result = optimize(case, out=out_dir, overwrite=True)
    except Exception as err:  # recorded in the table; the other points go on
        out_dir.mkdir(parents=True, exist_ok=True)
        failure = {"status": "failed", "converged": False, "error": f"{type(err).__name__}: {err}",
                   "traceback": traceback.format_exc()}
        (out_dir / "failure.json").write_text(json.dumps(failure, indent=2))
        return failure
    return result.summary()


def results_table(sweep: Sweep, summaries: dict[str, dict[str, Any]], path: Path) -> list[dict[str, Any]]:
    rows = []
    for p in sweep.points:
        s = summaries.get(p.name, {"status": "not run"})
        rows.append({"name": p.name, **p.overrides, **{k: s.get(k) for k in SUMMARY_COLUMNS}})
    keys = list(dict.fromkeys(k for r in rows for k in r))
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)
    return rows


def run_sweep(sweep: Sweep, out: str | Path, progress: Callable[[str], None] | None = print) -> list[dict[str, Any]]:
    """Run every point one after the other in this process; returns the rows of results.csv."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summaries: dict[str, dict[str, Any]] = {}
    for i, p in enumerate(sweep.points, 1):
        summaries[p.name] = run_point(str(sweep.case), sweep.common_args + p.set_args, str(out / p.name))
        s = summaries[p.name]
        if progress:
            progress(f"[{i}/{len(sweep.points)}] {p.name}: {s.get('status')}"
                     + (f", c = {s['c']:.6g} J, {s.get('iterations')} iterations" if s.get("c") is not None else "")
                     + (f" ({s['error']})" if s.get("error") else ""))
        results_table(sweep, summaries, out / "results.csv")
    rows = results_table(sweep, summaries, out / "results.csv")
    from .plots import plot_sweep

    plot_sweep(sweep, rows, out)
    return rows
