"""Load-displacement curves of a design: its stiffness, strength and ductility.

The controlled quantity is ramped in equal steps, each equilibrium started from the last:

* displacement control (a support imposes a displacement d): the abscissa is the imposed
  displacement s max|d| (mm), the ordinate the force conjugate to it, sum_i R_i . d_i / max|d|
  (kN; for one displaced support its reaction along d);
* force control: the ordinate is the load s |sum F| (kN), the abscissa the displacement conjugate
  to it, F . u / |sum F| (mm).

Either way the area under the curve is the work done on the structure, which for these
conservative bonds is U_tot (tested). Initial stiffness is the slope at zero, from the exact
small-displacement solve (every law is harmonic at the origin, g''(0) = 1); the strength is
the largest ordinate on the curve. The steps are those of ``solvers.path.load_path``: a step that
fails, jumps or strains a solid bond beyond the limit is halved (up to ``path.REFINEMENTS``
times; the smallest step of the Newton engine gets its whole iteration budget); after that the
curve ends there, and ``Curve.ended_by`` says what ended it, from what was measured:

* ``"branch"``: Newton converged, far from the last equilibrium: a snap-back or collapse under
  displacement control, a snap-through past a limit point under force control;
* ``"limit"``: no equilibrium converged, and the curve had flattened to at most
  ``LIMIT_SLOPE`` of its initial stiffness over its last step: a limit point;
* ``"stall"``: no equilibrium converged on a curve still stiffer than that: what lies past it is
  not known (a stall of the engine, or a local limit point the curve does not show), and it is
  never reported as a snap-back;
* ``"strain"``: solid bonds strained beyond ``path.MAX_SOLID_STRAIN``.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from deto_lammps.io.files import atomic_write
from deto_lammps.numerics import TINY
from deto_lammps.mechanics.laws import BondLaw
from deto_lammps.mechanics.model import Model
from deto_lammps.mechanics.reactions import reaction_work_rate
from deto_lammps.optim import accuracy
from deto_lammps.optim.objective import complementary_energy
from deto_lammps.optim.goals import response_of
from deto_lammps.solvers.exact import LinearEngine
from deto_lammps.solvers.path import MAX_SOLID_STRAIN, PathEnded, load_path, total_load

LIMIT_SLOPE = 0.25
"""The slope of a curve's last step, as a fraction of its initial stiffness, up to which a curve
that ends without a converged equilibrium is taken to end at a limit point (the tangent stiffness
vanishes there); above it the end is a stall. A tanh chain ends at 0.1 of its initial slope, the
stall of a tanh cantilever at 1.5 mm on a curve still at 0.94 of it."""

CURVE_COLUMNS = ("step", "scale", "displacement", "reaction", "strain_energy", "c", "minimizer_iterations")
ESTIMATED = ("displacement", "reaction", "strain_energy", "c")
"""The figures of a row whose estimated relative error it holds as ``error_<figure>``
(``point_errors``; and ``output_displacement`` where the curve has it)."""


@dataclass
class Curve:
    control: str
    """'displacement' or 'force'."""
    rows: list[dict] = field(default_factory=list)
    initial_stiffness: float | None = None
    """kN/mm, slope at zero."""
    ended: str | None = None
    """Why the curve stopped before ``to``, or None."""
    ended_by: str | None = None
    """What ended it: ``"branch"``, ``"limit"``, ``"stall"`` or ``"strain"`` (module docstring), or None."""
    initial_stiffness_error: float | None = None
    """The estimated relative error of ``initial_stiffness`` (its linear solve's residual)."""

    @property
    def peak(self) -> dict | None:
        return max(self.rows, key=lambda r: r["reaction"]) if self.rows else None

    def summary(self) -> dict:
        peak = self.peak
        last = self.rows[-1] if self.rows else None
        return {
            "control": self.control,
            "units": {"displacement": "mm", "reaction": "kN", "strain_energy": "J", "c": "J",
                      "initial_stiffness": "kN/mm"},
            "initial_stiffness": self.initial_stiffness,
            "peak_reaction": peak and peak["reaction"],
            "displacement_at_peak": peak and peak["displacement"],
            "peak_is_last_point": bool(peak is last) if peak else None,
            "last_displacement": last and last["displacement"],
            "last_reaction": last and last["reaction"],
            "steps": len(self.rows) - 1,
            "ended": self.ended,
            "ended_by": self.ended_by,
            "error_estimates": self.error_estimates(),
        }

    def error_estimates(self) -> dict:
        """curve.json's ``error_estimates``: the estimated relative error of each figure it reports
        (``initial_stiffness``; ``peak_reaction`` and ``displacement_at_peak`` from the peak's row,
        ``last_reaction`` and ``last_displacement`` from the last), and ``largest``: per column of
        curve.csv the largest over its rows (None where no row has one)."""
        peak, last = self.peak, (self.rows[-1] if self.rows else None)

        def of(row, figure):
            return _json_float(row.get(f"error_{figure}")) if row else None

        columns = [k for k in (self.rows[0] if self.rows else {}) if k.startswith("error_")]
        largest = {}
        for k in columns:
            values = [r[k] for r in self.rows if np.isfinite(r[k])]
            largest[k.removeprefix("error_")] = float(max(values)) if values else None
        return {"initial_stiffness": _json_float(self.initial_stiffness_error),
                "peak_reaction": of(peak, "reaction"), "displacement_at_peak": of(peak, "displacement"),
                "last_reaction": of(last, "reaction"), "last_displacement": of(last, "displacement"),
                "largest": largest}


def _json_float(value) -> float | None:
    return float(value) if value is not None and np.isfinite(value) else None


def control_of(model: Model) -> str:
    return "displacement" if model.displacement_controlled else "force"


def reference(model: Model) -> float:
    """What scale 1 means: max|d| in mm (displacement control) or |sum F| in kN (force control)."""
    if model.displacement_controlled:
        return float(np.abs(model.imposed).max())
    return total_load(model)


def point(model: Model, k: np.ndarray, eq, scale: float) -> tuple[float, float]:
    """(displacement in mm, reaction in kN) of an equilibrium at load scale ``scale``."""
    ref = reference(model)
    if model.displacement_controlled:
        return scale * ref, reaction_work_rate(model, k, eq)
    u = eq.positions - model.lattice.positions
    return float(np.sum(model.force * u)) / ref, scale * ref


def linear_response(model: Model, k: np.ndarray):
    """The small-displacement harmonic equilibrium at scale 1 (every law has g''(0) = 1) and its
    model."""
    import dataclasses

    linear = dataclasses.replace(model, law=BondLaw())
    return linear, LinearEngine(linear).solve(k)


def initial_stiffness(model: Model, k: np.ndarray, estimate: bool = False):
    """Slope of the curve at zero, kN/mm: the small-displacement harmonic solve (g''(0) = 1).
    ``estimate``: (slope, its estimated relative error) instead, from the solve's residual."""
    linear, eq = linear_response(model, k)
    x, y = point(linear, k, eq, 1.0)
    if not estimate:
        return y / x
    engine = LinearEngine(linear)
    step = engine.error_step(k, eq)
    if step is None:
        return y / x, float("nan")
    xc, yc = point(linear, k, accuracy.corrected(linear, k, eq, step[1]), 1.0)
    return y / x, accuracy.relative(y / x - yc / xc, y / x)


def point_errors(engine, model: Model, k: np.ndarray, eq, scale: float, row: dict,
                 output: tuple[np.ndarray, int] | None = None, fresh: bool = True) -> dict:
    """``error_<figure>`` per ``ESTIMATED`` figure of a curve's ``row`` (and ``output_displacement``
    with ``output``): its estimated relative error, from ``engine.error_step`` of the row's
    equilibrium ``eq`` under ``scale`` x the case's loads (``optim.accuracy``: e = K_T^-1 r, each
    figure's change when ``eq`` moves by -e; c's the second-order -1/2 r . e). ``fresh``: factorise
    the tangent at ``eq``, else solve with the factorisation the engine holds; NaN where there is no
    solve."""
    names = ESTIMATED + (("output_displacement",) if output else ())
    step = engine.error_step(k, eq, held=not fresh, load=scale)
    if step is None:
        return {f"error_{n}": float("nan") for n in names}
    r, e = step
    exact = accuracy.corrected(model, k, eq, e)
    x0 = model.lattice.positions
    xd, yr = point(model, k, exact, scale)
    change = {"displacement": row["displacement"] - xd, "reaction": row["reaction"] - yr,
              "strain_energy": row["strain_energy"] - float(model.bond_energy(k, exact.elongation).sum()),
              "c": -0.5 * float(np.sum(r * e))}
    if output:
        change["output_displacement"] = row["output_displacement"] - float(
            (exact.positions - x0)[output[0], output[1]].mean())
    return {f"error_{n}": accuracy.relative(change[n], row[n]) for n in names}


def trace(engine, model: Model, chi: np.ndarray, to: float, steps: int, progress=None,
          output: tuple[np.ndarray, int] | None = None) -> Curve:
    """The curve of design ``chi`` from rest to ``to`` (mm or kN, in the control's unit) in
    ``steps`` equal steps on ``engine`` (anything with ``equilibrium_from``), along
    ``solvers.path.load_path``. ``output``: (particles, axis) of a mechanism's output, whose
    mean displacement (mm) each row then holds as ``output_displacement``."""
    k = model.bond_stiffness(chi)
    curve = Curve(control_of(model))
    ref = reference(model)
    if not ref > 0:
        raise ValueError("the case imposes no displacement and no load: there is no curve to draw")
    curve.initial_stiffness, curve.initial_stiffness_error = initial_stiffness(model, k, estimate=True)
    x0 = model.lattice.positions
    u_linear = linear_response(model, k)[1].positions - x0
    unit = "mm" if curve.control == "displacement" else "kN"
    fresh = accuracy.affordable(model, accuracy.POINT_SECONDS)
    rest = {"step": 0, "scale": 0.0, "displacement": 0.0, "reaction": 0.0, "strain_energy": 0.0,
            "c": 0.0, "minimizer_iterations": 0} | ({"output_displacement": 0.0} if output else {})
    # rest is exact: every figure 0
    curve.rows.append(rest | {f"error_{n}": 0.0 for n in ESTIMATED + (("output_displacement",) if output else ())})

    def secant(s_next: float, accepted: list) -> np.ndarray:
        # the secant of the last two equilibria (the first step: the linear response), so that the
        # displaced particles do not start a step alone, ahead of their neighbours
        if len(accepted) == 1:
            return x0 + s_next * u_linear
        (s_before, x_before), (s, x) = accepted[-2], accepted[-1]
        return x + (x - x_before) * ((s_next - s) / (s - s_before))

    s = 0.0
    try:
        for s, eq in load_path(engine, model, k, to / ref, steps, guess=secant,
                               step_text=lambda ds: f"a step of {ds * ref:.3g} {unit}"):
            energy = model.bond_energy(k, eq.elongation)
            xd, yr = point(model, k, eq, s)
            row = {"step": len(curve.rows), "scale": s, "displacement": xd, "reaction": yr,
                   "strain_energy": float(energy.sum()),
                   "c": complementary_energy(s * model.force, eq.positions - x0, energy)
                   - model.spring_energy(eq.positions - x0),  # springs to ground store energy too
                   "minimizer_iterations": eq.iterations}
            if output:
                row["output_displacement"] = float((eq.positions - x0)[output[0], output[1]].mean())
            row |= point_errors(engine, model, k, eq, s, row, output, fresh)
            curve.rows.append(row)
            if progress:
                progress(row)
    except PathEnded as end:
        curve.ended_by, what = end_of_curve(curve, model, end, ref, unit)
        curve.ended = (f"the curve ends at {end.reached * ref:.4g} {unit} (the step to {end.failed * ref:.4g} {unit} "
                       f"found no equilibrium on the path: {end.why}): {what}")
    return curve


def last_slope(curve: Curve) -> float | None:
    """The slope of the curve's last step over its initial stiffness (None: no step, or no stiffness)."""
    if len(curve.rows) < 2 or not curve.initial_stiffness:
        return None
    a, b = curve.rows[-2], curve.rows[-1]
    run = b["displacement"] - a["displacement"]
    return (b["reaction"] - a["reaction"]) / run / curve.initial_stiffness if run else None


def end_of_curve(curve: Curve, model: Model, end: PathEnded, ref: float, unit: str) -> tuple[str, str]:
    """(``Curve.ended_by``, what it means in words) of a path that ended at ``end``."""
    if end.kind == "strain":
        return "strain", (f"solid bonds strained beyond {100 * MAX_SOLID_STRAIN:.0f} %, where a bond network no "
                          "longer models the solid: ramp less far")
    if end.kind == "branch":
        if curve.control == "force":
            return "branch", (f"a limit point: the load cannot rise further on this path (the limit load lies between "
                              f"{end.reached * ref:.4g} and {end.failed * ref:.4g} kN; past it the structure snaps "
                              "through to another branch)")
        return "branch", "a snap-back or collapse: the response jumps to another branch (a converged equilibrium)"
    slope = last_slope(curve)
    flat = slope is not None and slope <= LIMIT_SLOPE
    measured = "" if slope is None else f" over the last step the curve's slope was {slope:.2f} of its initial stiffness"
    if flat:
        where = (f"the limit load lies between {end.reached * ref:.4g} and {end.failed * ref:.4g} kN"
                 if curve.control == "force" else f"a peak of the reaction near {end.reached * ref:.4g} mm")
        what = "load" if curve.control == "force" else "reaction"
        return "limit", f"a limit point: the {what} cannot rise further on this path ({where};{measured})"
    return "stall", (f"a stall: the engine converged no equilibrium at the smallest step while the curve was still "
                     f"stiff ({measured.strip() or 'no step taken'}): what lies past it is not known (the solver's "
                     f"stall, or a local limit point the curve does not show), and no snap-back was seen; the curve "
                     f"stands up to {end.reached * ref:.4g} {unit}; try more --steps or another solver.engine")


def write_curve(curve: Curve, out: Path, title: str, extra: dict | None = None) -> list[Path]:
    """curve.csv, curve.json and curve.png in ``out`` (created), each written whole."""
    out.mkdir(parents=True, exist_ok=True)
    import io

    text = io.StringIO()
    mechanism = bool(curve.rows) and "output_displacement" in curve.rows[0]
    columns = CURVE_COLUMNS + (("output_displacement",) if mechanism else ())
    columns += tuple(k for k in curve.rows[0] if k.startswith("error_")) if curve.rows else ()
    w = csv.DictWriter(text, fieldnames=columns, lineterminator="\n")
    w.writeheader()
    for r in curve.rows:
        w.writerow({k: (f"{v:.10g}" if isinstance(v, float) else v) for k, v in r.items()})
    atomic_write(out / "curve.csv", text.getvalue())
    summary = {**(extra or {}), **curve.summary()}
    atomic_write(out / "curve.json", json.dumps(summary, indent=2) + "\n")
    plot_curve(curve, out / "curve.png", title)
    return [out / "curve.csv", out / "curve.json", out / "curve.png"]


def plot_curve(curve: Curve, png: Path, title: str) -> Path:
    from deto_lammps.io.pictures import plt

    x = np.array([r["displacement"] for r in curve.rows])
    y = np.array([r["reaction"] for r in curve.rows])
    fig, ax = plt.subplots(figsize=(6.5, 4.2), dpi=120)
    ax.plot(x, y, "o-", ms=3, color="C0", label="equilibria")
    if curve.initial_stiffness and len(x) > 1:
        xs = np.array([0.0, x.max()])
        ylim = max(abs(y).max(), TINY)
        line = np.clip(curve.initial_stiffness * xs, -1.2 * ylim, 1.2 * ylim)
        ax.plot(xs, line, "--", color="0.5", lw=1, label=f"initial stiffness {curve.initial_stiffness:.4g} kN/mm")
    peak = curve.peak
    if peak and len(x) > 1:
        ax.plot([peak["displacement"]], [peak["reaction"]], "s", color="C3",
                label=f"peak {peak['reaction']:.4g} kN at {peak['displacement']:.4g} mm")
    ax.set_xlabel(("imposed displacement" if curve.control == "displacement" else "load-point displacement") + " (mm)")
    ax.set_ylabel(("reaction" if curve.control == "displacement" else "load") + " (kN)")
    ax.set_title(title + ("\n" + "curve ended early (see curve.json)" if curve.ended else ""), fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return png


class CurveError(ValueError):
    """A curve that cannot be drawn as asked; the message says which argument and why."""


def curve_of(source: Path, design: str = "final", overrides: list[str] | None = None, steps: int = 20,
             to: float | None = None, out: Path | None = None, load_case: str | None = None,
             progress=None) -> tuple[Curve, Path]:
    """``deto curve``: the curve of a run folder's final (or 0-1) design, or of a case file's
    uniform start design, under the case's law (or ``--set material.law=...``).

    ``to``: the end of the ramp in the control's unit (mm imposed, or kN of load); default the
    case's own displacement or load. Returns the curve and the folder written."""
    from deto_lammps.io.dumps import read_dump
    from deto_lammps.setup.case import CaseError
    from deto_lammps.setup.case import load_case as read_case
    from deto_lammps.setup.problem import build_problem, resolve_model
    from deto_lammps.solvers import make_engine

    source = Path(source)
    run = source.is_dir()
    case_file = source / "case.toml" if run else source
    if run and not case_file.exists():
        raise CurveError(f"{source} holds no run (case.toml is missing)")
    if steps < 1:
        raise CurveError(f"--steps {steps}: at least 1")
    if to is not None and not (np.isfinite(to) and to > 0):
        raise CurveError(f"--to {to}: a positive displacement (mm) or load (kN)")
    try:
        case = read_case(case_file, overrides or [])
        names = [lc.name for lc in case.load_case_list]
        if load_case is not None and load_case not in names:
            raise CurveError(f"--load-case {load_case!r}: the case's load cases are {', '.join(names)}")
        index = 0 if load_case is None else names.index(load_case)
        model = resolve_model(case, load_case=index)
        problem = build_problem(case)
    except CaseError as err:
        raise CurveError(str(err)) from None
    if run:
        if design not in ("final", "01"):
            raise CurveError(f"--design {design!r}: final or 01")
        dump = source / ("final.dump" if design == "final" else "final_01.dump")
        if not dump.exists():
            raise CurveError(f"{source} has no {dump.name}: the run has not finished (or wrote no 0-1 design)")
        chi = read_dump(dump)[1]["chi"]
        if len(chi) != model.lattice.n_particles:
            raise CurveError(f"{dump} has {len(chi)} particles, the case {model.lattice.n_particles}")
        label = f"{case.name}, {'final' if design == 'final' else '0-1'} design"
    else:
        chi = problem.initial_chi()
        label = f"{case.name}, uniform design chi = {chi.mean():.3g}"
    ref = reference(model)
    to = ref if to is None else float(to)
    if out is None:
        out = (source / ("curve" if design == "final" else "curve_01")) if run else Path(f"{case.name}_curve")
    # a mechanism: its output displacement along the curve
    output = response_of(case.objective, problem, problem.names, "objective").output
    engine = make_engine(case, model)
    try:
        curve = trace(engine, model, chi, to, steps, progress, output)
    finally:
        engine.close()
    title = f"{label}, {model.law.label}" + (f", load case {names[index]}" if len(names) > 1 else "")
    write_curve(curve, Path(out), title, {"source": str(source), "design": design if run else "uniform",
                                          "law": model.law.label, "engine": case.solver.engine,
                                          "load_case": names[index], "to": to})
    return curve, Path(out)
