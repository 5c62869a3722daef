"""Command line: ``deto run CASE``, ``deto check CASE``, ``deto sweep SWEEP``, ``deto plot DIR``,
``deto export DIR``, ``deto curve DIR|CASE``."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from pathlib import Path

from deto_lammps import __version__
from deto_lammps.runtime import early_signals
from deto_lammps.setup.case import CaseError, load_case

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def build_parser() -> argparse.ArgumentParser:
    """The ``deto`` argument parser (also read by the docs to generate the CLI reference)."""
    p = argparse.ArgumentParser(
        prog="deto",
        description="Discrete Element Topology Optimisation driven by LAMMPS. Units: mm, mg, us, kN (energy J).",
        epilog="Exit status: 0 converged, 1 ran but did not converge or failed, 2 bad input or a folder in use, "
        "128+N stopped by signal N (130 Ctrl-C, 143 SIGTERM, 138 SIGUSR1), resumable with deto run --resume DIR.",
    )
    p.add_argument("--version", action="version", version=f"deto_lammps {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    def case_args(sp, optional=False):
        sp.add_argument("case", type=Path, nargs="?" if optional else None,
                        help="case file (TOML), e.g. cases/quick.toml (2D) or cases/cantilever3d.toml (3D)")
        sp.add_argument(
            "--set",
            dest="overrides",
            action="append",
            default=[],
            metavar="KEY=VALUE",
            help="override a case value, e.g. --set optimizer.f=0.5 --set geometry.nelx=45 "
            "--set optimizer.rmin=off --set loads.0.force=[0,-2] (repeatable; values are TOML)",
        )

    run = sub.add_parser("run", help="run the optimisation of a case", description="Run DETO on a case file.")
    case_args(run, optional=True)
    run.add_argument("--out", type=Path, help="output folder (default: ./<case name>)")
    run.add_argument("--resume", type=Path, metavar="DIR",
                     help="continue the run in DIR from its last checkpoint (no CASE; --set may only change "
                     "iteration caps and output settings)")
    run.add_argument("--overwrite", action="store_true", help="replace the results in an existing output folder")
    run.add_argument("--continue", dest="continue_", action="store_true",
                     help="resume the run in --out if it was cut off (checkpoint, not finished), report it if it "
                     "finished, start it otherwise: one command for a batch script that is simply resubmitted")
    run.add_argument("--quiet", action="store_true", help="no per-iteration progress lines")

    sweep = sub.add_parser("sweep", help="run every case of a sweep file (resumable)",
                           description="Run a parameter sweep: one folder per case, results.csv, sweep.png, "
                           "designs.png. Finished cases are skipped, so re-running resumes.")
    sweep.add_argument("sweep", type=Path, help="sweep file (TOML), e.g. sweeps/volume_fraction.toml")
    sweep.add_argument("--out", type=Path, help="output folder (default: ./<sweep name>)")
    sweep.add_argument("--scheduler", metavar="ADDRESS",
                       help="Dask scheduler to use (tcp://host:8786), or 'sequential' to run without Dask; "
                       "default: the sweep file's [cluster], else a LocalCluster with one worker per core")
    sweep.add_argument("--workers", type=int, help="LocalCluster worker processes (default: cores)")
    sweep.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                       help="override applied to every case of the sweep (repeatable)")

    plot = sub.add_parser("plot", help="(re)draw the pictures of a run folder", description="Write design.png, "
                          "convergence.png, design_01.png and stress.png (when stresses were dumped) into DIR.")
    plot.add_argument("dir", type=Path, help="output folder of a run")

    export = sub.add_parser(
        "export", help="write a design as a standalone LAMMPS input (design.data, in.design)",
        description="Write one design of a run folder as a LAMMPS data file with every bond's coefficients "
        "and an input that finds its equilibrium and prints 'deto: c = ... J': run it with "
        "'lmp -in in.design' (or under mpiexec) in the folder written.")
    export.add_argument("dir", type=Path, help="output folder of a run")
    export.add_argument("--design", default="final",
                        help="final (default), 01 (the 0-1 design) or an iteration number that has a dump")
    export.add_argument("--out", type=Path, help="folder to write (default: DIR/lammps)")
    export.add_argument("--ftol", type=float, help="force tolerance relative to the largest load (default: the run's "
                        "solver.ftol); the export starts from rest, so e.g. 1e-5 brings its c to the run's")
    export.add_argument("--load-case", metavar="NAME",
                        help="for a run with several load cases: whose loads the input applies (default: the first)")

    curve = sub.add_parser(
        "curve", help="the load-displacement curve of a run's design (or of a case's uniform design)",
        description="Ramp the controlled displacement (or the load) of a run's final design, its 0-1 design, or a "
        "case file's uniform start design, with an equilibrium at each step: curve.csv (step, scale, displacement "
        "mm, reaction kN, strain_energy J, c J), curve.json (initial stiffness, peak reaction = strength, "
        "displacement at the peak, why it ended early) and curve.png.")
    curve.add_argument("source", type=Path, help="output folder of a run, or a case file")
    curve.add_argument("--design", default="final", help="for a run folder: final (default) or 01")
    curve.add_argument("--steps", type=int, default=20, help="equal steps from rest to --to (default 20)")
    curve.add_argument("--to", type=float, help="end of the ramp: imposed displacement in mm (displacement control) "
                       "or load in kN (force control); default the case's own")
    curve.add_argument("--out", type=Path, help="folder to write (default: DIR/curve, DIR/curve_01, or ./<case>_curve)")
    curve.add_argument("--load-case", metavar="NAME", help="with several load cases: which one (default: the first)")
    curve.add_argument("--quiet", action="store_true", help="no line per step")
    curve.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                       help="override a case value, e.g. --set material.law=tanh --set material.a=20 "
                       "--set solver.engine=newton (repeatable)")

    check = sub.add_parser("check", help="validate a case and print it resolved, with every default")
    case_args(check)
    return p


RESUMABLE_OVERRIDES = ("optimizer.max_iterations", "solver.max_iterations", "output.")


def _continue(args) -> int | None:
    """``deto run CASE --out DIR --continue``: turn the arguments into a resume when DIR holds a
    run that was cut off; return an exit status when there is nothing to run."""
    from deto_lammps.apps.sweeps import point_state

    try:
        case = load_case(args.case, args.overrides)
    except CaseError as err:
        print(f"deto: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    out = args.out or Path(case.name)
    state, summary = point_state(out)
    if state == "running":
        from deto_lammps.io.locks import describe, holder

        print(f"deto: error: {out} is in use by {describe(holder(out) or {})}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if state == "finished":
        print(f"deto: {out} holds a finished run ({summary.get('status')}, {summary.get('iterations')} iterations); "
              "nothing to continue", file=sys.stderr)
        return EXIT_OK if summary.get("converged") else EXIT_FAILED
    if state == "resumable":
        started = load_case(out / "case.toml").to_dict()
        given = case.to_dict()
        differ = [k for k in given if k not in ("output", "name") and given[k] != started.get(k)]
        if differ:
            print(f"deto: error: {out} was started from another case ({', '.join(differ)} differ); "
                  "--overwrite without --continue starts it anew", file=sys.stderr)
            return EXIT_BAD_INPUT
        args.resume, args.case, args.out = out, out / "case.toml", out
        args.overrides = [o for o in args.overrides if o.split("=")[0].strip().startswith(RESUMABLE_OVERRIDES)]
    elif state == "new":
        args.overwrite = True  # whatever is there has no checkpoint: nothing to keep
    return None


def main(argv: list[str] | None = None) -> int:
    if threading.current_thread() is not threading.main_thread():
        return _main(argv)
    handlers = {signum: signal.getsignal(signum) for signum in early_signals.SIGNALS}
    try:
        return _main(argv)
    finally:  # called in-process (tests, scripts): leave the caller's handlers as they were
        early_signals.release()
        for signum, handler in handlers.items():
            signal.signal(signum, handler)


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "run":
        held_signals = early_signals.hold()
    else:  # only a run turns signals into stop requests: give the others their default action back
        pending = list(early_signals.held)
        early_signals.release()
        for signum in pending:
            os.kill(os.getpid(), signum)
    if args.command == "run":
        if (args.case is None) == (args.resume is None):
            parser.error("run: give a CASE file, or --resume DIR (not both)")
        if args.continue_:
            if args.resume is not None:
                parser.error("run: --continue goes with a CASE file (and --out), not with --resume")
            code = _continue(args)
            if code is not None:
                return code
        if args.resume is not None:
            bad = [o for o in args.overrides if not o.split("=")[0].strip().startswith(RESUMABLE_OVERRIDES)]
            if bad:
                print(f"deto: error: --resume keeps the case of the run; --set may only change "
                      f"{', '.join(RESUMABLE_OVERRIDES)}*, not {', '.join(bad)}", file=sys.stderr)
                return EXIT_BAD_INPUT
            from deto_lammps.io.locks import describe, holder

            if holder(args.resume) is not None:
                print(f"deto: error: {args.resume} is in use by {describe(holder(args.resume))}; wait for it to "
                      "finish or stop it", file=sys.stderr)
                return EXIT_BAD_INPUT
            if not (args.resume / "checkpoint.npz").exists() or not (args.resume / "case.toml").exists():
                print(f"deto: error: {args.resume} holds no checkpoint to resume (checkpoint.npz and case.toml)",
                      file=sys.stderr)
                return EXIT_BAD_INPUT
            args.case, args.out = args.resume / "case.toml", args.resume
    if args.command == "plot":
        if not (args.dir / "final.dump").exists() or not (args.dir / "summary.json").exists():
            print(f"deto: error: {args.dir} holds no finished run (final.dump and summary.json)", file=sys.stderr)
            return EXIT_BAD_INPUT
        from deto_lammps.apps.plots import plot_run

        for png in plot_run(args.dir):
            print(png)
        return EXIT_OK
    if args.command == "export":
        from deto_lammps.apps.export import ExportError, export_design

        try:
            folder = export_design(args.dir, args.design, args.out, args.ftol, args.load_case)
        except ExportError as err:
            print(f"deto: error: {err}", file=sys.stderr)
            return EXIT_BAD_INPUT
        print(f"deto: wrote {folder}: run it with  cd {folder} && lmp -in in.design")
        return EXIT_OK
    if args.command == "curve":
        from deto_lammps.apps.curves import CurveError, curve_of

        def step_line(row):
            print(f"step {row['step']:4d}  displacement = {row['displacement']:.6g} mm  reaction = "
                  f"{row['reaction']:.6g} kN  U = {row['strain_energy']:.6g} J", flush=True)

        try:
            curve, folder = curve_of(args.source, args.design, args.overrides, args.steps, args.to, args.out,
                                     args.load_case, None if args.quiet else step_line)
        except CurveError as err:
            print(f"deto: error: {err}", file=sys.stderr)
            return EXIT_BAD_INPUT
        s = curve.summary()
        if curve.ended:
            print(f"deto: {curve.ended}", file=sys.stderr)
        peak = "" if s["peak_reaction"] is None else (
            f"peak {s['peak_reaction']:.6g} kN at {s['displacement_at_peak']:.6g} mm"
            + (" (where the curve ended)" if curve.ended and s["peak_is_last_point"]
               else " (the last point: the peak lies further)" if s["peak_is_last_point"] else ""))
        print(f"deto: curve of {args.source}: initial stiffness {s['initial_stiffness']:.6g} kN/mm, {peak}; "
              f"wrote {folder}/curve.csv, curve.json, curve.png")
        return EXIT_OK
    if args.command == "sweep":
        from deto_lammps.apps.sweeps import load_sweep, run_sweep

        try:
            sweep = load_sweep(args.sweep, args.overrides)
        except CaseError as err:
            print(f"deto: error: {err}", file=sys.stderr)
            return EXIT_BAD_INPUT
        out = args.out or Path(sweep.name)
        print(f"deto: sweep {sweep.name}: {len(sweep.points)} cases from {sweep.case}, output {out}", flush=True)
        from deto_lammps.apps.sweeps import SweepInterrupted

        def stop(signum, frame):
            raise KeyboardInterrupt
        for signum in (signal.SIGTERM, signal.SIGUSR1):  # a scheduler stopping the controller: as Ctrl-C
            signal.signal(signum, stop)
        try:
            rows = run_sweep(sweep, out, scheduler=args.scheduler, workers=args.workers)
        except SweepInterrupted as err:
            print(f"deto: {err}: deto sweep {args.sweep} --out {out}", file=sys.stderr)
            return 128 + signal.SIGINT
        failed = [r["name"] for r in rows if r.get("status") != "converged"]
        print(f"deto: {len(rows) - len(failed)}/{len(rows)} converged; table {out / 'results.csv'}"
              + (f"; not converged: {', '.join(failed)}" if failed else ""))
        return EXIT_OK if not failed else EXIT_FAILED
    try:
        case = load_case(args.case, args.overrides)
        from deto_lammps.setup.problem import build_problem

        problem = build_problem(case)
        model = problem.model
    except CaseError as err:
        print(f"deto: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT

    if args.command == "check":
        print(json.dumps(case.to_dict(), indent=2))
        extra = ""
        if len(problem.names) > 1:
            extra += f", {len(problem.names)} load cases ({', '.join(problem.names)})"
        if (~problem.design).any():
            extra += (f", passive: {int(problem.passive_solid.sum())} solid, {int(problem.passive_void.sum())} void; "
                      f"design particles hold mean chi {problem.design_volume_fraction():.4g}")
        lat = model.lattice
        shape = f"{lat.kind} {lat.dim}D, " + " x ".join(f"{v:.4g}" for v in lat.extent) + " mm"
        print(f"# {lat.n_particles} particles, {lat.n_bonds} bonds ({shape}){extra}", file=sys.stderr)
        return EXIT_OK

    from deto_lammps.io.rundir import OutputExistsError
    from deto_lammps.optim.run import optimize, print_progress
    from deto_lammps.solvers.lammps.plugin import PluginBuildError
    from deto_lammps.solvers.lammps.runtime import world_rank

    out = args.out or Path(case.name)
    rank0 = world_rank() == 0
    quiet = args.quiet or not case.output.progress or not rank0
    if not quiet:
        print(
            f"deto: {case.name}: {model.lattice.n_particles} particles, {model.lattice.n_bonds} bonds "
            f"({model.lattice.kind} {model.lattice.dim}D), "
            f"engine {case.solver.engine}, output {out}",
            flush=True,
        )
    from deto_lammps.io.locks import RunLocked
    from deto_lammps.runtime.interrupts import StopRequests

    try:
        with StopRequests() as stops:
            for signum in held_signals:
                stops.request(signum)
            result = optimize(case, out=out, overwrite=args.overwrite, progress=None if quiet else print_progress,
                              resume=getattr(args, "resume", None) is not None, stops=stops)
    except (OutputExistsError, RunLocked) as err:
        print(f"deto: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as err:  # a file that cannot be written: the checkpoint and summary stay whole
        if err.filename is None:
            raise
        print(f"deto: error: cannot write {err.filename}: {err.strerror or err}; the files written before "
              f"(checkpoint.npz, history.csv) are whole: fix the cause and continue with "
              f"deto run --resume {out}", file=sys.stderr)
        return EXIT_FAILED
    except PluginBuildError as err:
        print(f"deto: error: {err}", file=sys.stderr)
        return EXIT_FAILED
    if result.interrupted:
        stop = result.interrupted
        if rank0:
            last = result.iterations
            saved = (f"checkpoint.npz holds design iteration {last} (the last row of history.csv)" if last
                     else "no design iteration had finished (checkpoint.npz restarts from the first)")
            how = "at once" if stop.immediate else "at the end of a design iteration"
            print(f"deto: {case.name} stopped by {signal.Signals(stop.signum).name} {how}; {saved}; "
                  f"continue with: deto run --resume {out}", file=sys.stderr, flush=True)
        return stop.exit_code
    if not rank0:
        return EXIT_OK if result.converged else EXIT_FAILED
    status = "converged" if result.converged else "did NOT converge"
    c_text = f"c = {result.c:.6e} J" if result.iterations else "no design evaluated"
    print(
        f"deto: {case.name} {status} after {result.iterations} iterations, {c_text}, "
        f"V = {result.chi.mean():.4f}, {result.wall_seconds:.1f} s; results in {out}",
        file=sys.stderr if not result.converged else sys.stdout,
    )
    if result.error:
        print(f"deto: error: {result.error}", file=sys.stderr)
    return EXIT_OK if result.converged else EXIT_FAILED


def entry() -> int:
    """The console script (via ``console.entry``): ``main`` without a traceback for a Ctrl-C
    outside a run's iterations."""
    try:
        return main()
    except KeyboardInterrupt:
        print("deto: interrupted (SIGINT) before a design iteration finished; nothing to resume", file=sys.stderr)
        return 128 + signal.SIGINT

