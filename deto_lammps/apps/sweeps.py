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

Execution is Dask's: a LocalCluster by default (one single-threaded worker process per core),
an existing scheduler, or a SLURM/PBS cluster through dask-jobqueue from the ``[cluster]`` table::

    [cluster]
    kind = "slurm"          # local | slurm | pbs
    jobs = 4                # batch jobs to start
    cores = 32              # dask-jobqueue keywords from here on
    memory = "64GB"
    walltime = "04:00:00"
"""

from __future__ import annotations

import csv
import itertools
import json
import os
import re
import subprocess
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from deto_lammps.io.files import replacing
from deto_lammps.io.rundir import folder_state
from deto_lammps.setup.case import CaseError, load_case

CLUSTER_KINDS = ("local", "slurm", "pbs")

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
    cluster: dict[str, Any] = field(default_factory=dict)
    """``[cluster]`` table: ``kind`` (local, slurm, pbs), ``jobs`` and dask-jobqueue keywords."""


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
    unknown = set(data) - {"name", "description", "case", "grid", "points", "set", "cluster"}
    if unknown:
        raise CaseError(f"sweep file {path}: unknown keys {sorted(unknown)}; allowed: name, description, case, "
                        "grid, points, set, cluster")
    cluster = data.get("cluster", {})
    if not isinstance(cluster, dict) or cluster.get("kind", "local") not in CLUSTER_KINDS:
        raise CaseError(f"sweep file {path}: cluster.kind must be one of {', '.join(CLUSTER_KINDS)}, "
                        f"got {cluster.get('kind') if isinstance(cluster, dict) else cluster!r}")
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
    sweep = Sweep(data.get("name", path.stem), case, points, data.get("description", ""), common, cluster)
    common_args = [f"{k}={_toml_value(v)}" for k, v in common.items()] + list(extra_overrides or [])
    sweep.common_args = common_args  # type: ignore[attr-defined]
    for p in points:
        try:
            load_case(case, common_args + p.set_args)
        except CaseError as err:
            raise CaseError(f"sweep {path}, point {p.name}: {err}") from None
    return sweep


def _die_with_parent() -> None:
    """In the child: SIGTERM when the parent (a Dask worker) dies, so that a sweep whose workers
    are stopped leaves checkpoints, not orphans; SIGINT back to its default (it is ignored in
    background jobs)."""
    import ctypes
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def run_point(case_path: str, set_args: list[str], out: str) -> dict[str, Any]:
    """Run one case into ``out`` in a fresh ``deto run`` process (its own LAMMPS; a crash of
    one case cannot take the others down); return its summary. A finished case is not rerun, an
    interrupted one is resumed, one that another process is running is reported as running."""
    from deto_lammps.io.locks import describe, holder

    out_dir = Path(out)
    summary_file = out_dir / "summary.json"
    state, summary = folder_state(out_dir)
    if state == "finished":
        return summary
    if state == "running":
        return {"status": "running", "converged": False, "error": f"in use by {describe(holder(out_dir))}"}
    if state == "resumable":
        cmd = [sys.executable, "-m", "deto_lammps.cli", "run", "--resume", str(out_dir), "--quiet"]
    else:
        cmd = [sys.executable, "-m", "deto_lammps.cli", "run", case_path, "--out", str(out_dir), "--overwrite",
               "--quiet"]
        for arg in set_args:
            cmd += ["--set", arg]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=_die_with_parent)
    try:
        _, stderr = proc.communicate()
    except BaseException:  # Ctrl-C on the sweep: let the case checkpoint, as a Ctrl-C on deto run would
        import signal

        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.terminate()
            proc.wait()
        raise
    if summary_file.exists():
        summary = json.loads(summary_file.read_text())
        if proc.returncode not in (0, 1) and not summary.get("error") and summary.get("status") != "interrupted":
            summary["error"] = f"deto run exited {proc.returncode}"
        return summary
    out_dir.mkdir(parents=True, exist_ok=True)
    failure = {"status": "failed", "converged": False,
               "error": f"deto run exited {proc.returncode}: {stderr.strip()[-2000:]}"}
    (out_dir / "failure.json").write_text(json.dumps(failure, indent=2))
    return failure


def results_table(sweep: Sweep, summaries: dict[str, dict[str, Any]], path: Path) -> list[dict[str, Any]]:
    rows = []
    for p in sweep.points:
        s = summaries.get(p.name, {"status": "not run"})
        rows.append({"name": p.name, **p.overrides, **{k: s.get(k) for k in SUMMARY_COLUMNS}})
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with replacing(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    return rows


def _report(progress, name, summary, done, total, running, failed):
    if not progress:
        return
    c = summary.get("c")
    progress(f"[{done}/{total} done, {running} running, {failed} failed] {name}: {summary.get('status')}"
             + (f", c = {c:.6g} J, {summary.get('iterations')} iterations" if c is not None else "")
             + (f" ({summary['error'][:300]})" if summary.get("error") else ""))


def _make_client(sweep: Sweep, scheduler: str | None, workers: int | None):
    """A Dask client: an existing scheduler, a dask-jobqueue cluster, or a LocalCluster with one
    single-threaded worker process per core (each case runs LAMMPS in its own process)."""
    from dask.distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler), None
    options = dict(sweep.cluster)
    kind = options.pop("kind", "local")
    jobs = options.pop("jobs", 1)
    if kind == "local":
        n = workers or options.pop("workers", None) or len(os.sched_getaffinity(0))
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None, **options)
    else:
        import dask_jobqueue

        cls = {"slurm": dask_jobqueue.SLURMCluster, "pbs": dask_jobqueue.PBSCluster}[kind]
        options.setdefault("processes", options.get("cores", 1))  # one single-threaded worker per core
        options.setdefault("job_script_prologue", ["export OMP_NUM_THREADS=1"])
        cluster = cls(**options)
        cluster.scale(jobs=jobs)
    return Client(cluster), cluster


def run_sweep(sweep: Sweep, out: str | Path, progress: Callable[[str], None] | None = print,
              scheduler: str | None = None, workers: int | None = None) -> list[dict[str, Any]]:
    """Run every point of a sweep on Dask and return the rows of ``results.csv``.

    ``scheduler``: ``None`` for the sweep file's ``[cluster]`` (default a LocalCluster with
    ``workers`` processes, one per core), a scheduler address (``tcp://host:8786``), or
    ``"sequential"`` to run the points one after the other without Dask.
    Finished points (their ``summary.json`` exists) are not submitted again.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summaries: dict[str, dict[str, Any]] = {}
    todo = []
    for p in sweep.points:
        state, summary = folder_state(out / p.name)
        if state == "finished":
            summaries[p.name] = summary
        else:
            todo.append(p)
    total = len(sweep.points)
    failed = sum(1 for s in summaries.values() if s.get("status") == "failed")
    if progress and summaries:
        progress(f"{len(summaries)} of {total} cases already finished in {out}")
    args = {p.name: (str(sweep.case), sweep.common_args + p.set_args, str(out / p.name)) for p in todo}
    try:
        _run_points(sweep, todo, args, summaries, out, progress, scheduler, workers, total, failed)
    except KeyboardInterrupt:
        results_table(sweep, summaries, out / "results.csv")
        finished = sum(1 for s in summaries.values() if s.get("status") not in ("interrupted", "running"))
        raise SweepInterrupted(
            f"sweep {sweep.name} interrupted: {finished} of {total} cases finished; the running ones were stopped "
            f"and keep checkpoints; the same command continues the sweep") from None
    rows = results_table(sweep, summaries, out / "results.csv")
    from deto_lammps.io.pictures import plot_sweep

    plot_sweep(sweep, rows, out)
    return rows


class SweepInterrupted(RuntimeError):
    """Ctrl-C on a sweep: finished cases stay finished, running ones keep their checkpoints."""


def _run_points(sweep, todo, args, summaries, out, progress, scheduler, workers, total, failed) -> None:
    if todo and scheduler == "sequential":
        for p in todo:
            summaries[p.name] = s = run_point(*args[p.name])
            failed += s.get("status") == "failed"
            _report(progress, p.name, s, len(summaries), total, 0, failed)
            results_table(sweep, summaries, out / "results.csv")
    elif todo:
        from dask.distributed import as_completed

        client, cluster = _make_client(sweep, scheduler, workers)
        try:
            futures = {client.submit(run_point, *args[p.name], key=f"deto-{sweep.name}-{p.name}", pure=False): p.name
                       for p in todo}
            n_workers = max(1, len(client.scheduler_info()["workers"]))
            for future in as_completed(futures):
                name = futures[future]
                try:
                    s = future.result()
                except Exception as err:  # the worker itself died: record it, go on
                    s = {"status": "failed", "converged": False, "error": f"{type(err).__name__}: {err}"}
                summaries[name] = s
                failed += s.get("status") == "failed"
                remaining = total - len(summaries)
                _report(progress, name, s, len(summaries), total, min(n_workers, remaining), failed)
                results_table(sweep, summaries, out / "results.csv")
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


def sweep(path: str | Path, out: str | Path | None = None, overrides: list[str] | None = None,
          scheduler: str | None = None, workers: int | None = None, progress: Callable[[str], None] | None = None
          ) -> list[dict[str, Any]]:
    """Run the sweep file ``path`` (see the module docstring) and return its results table as a
    list of rows, one dict per case, as written to ``OUT/results.csv``::

        import deto_lammps
        rows = deto_lammps.sweep("sweeps/volume_fraction.toml", out="runs/vf")
    """
    definition = load_sweep(path, overrides)
    return run_sweep(definition, out or Path(definition.name), progress=progress, scheduler=scheduler,
                     workers=workers)
