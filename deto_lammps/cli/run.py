"""``deto run CASE`` (or ``--resume DIR``, ``--continue``): one optimisation."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from deto_lammps.cli.common import EXIT_FAILED, EXIT_OK, CommandError, add_case_arguments, drop_stdout, read_case
from deto_lammps.setup.case import CaseError

RESUMABLE_OVERRIDES = ("optimizer.max_iterations", "solver.max_iterations", "output.")


def add_parser(sub) -> None:
    run = sub.add_parser("run", help="run the optimisation of a case", description="Run DETO on a case file.")
    add_case_arguments(run, optional=True)
    run.add_argument("--out", type=_folder, help="output folder (default: ./<case name>)")
    run.add_argument("--resume", type=_folder, metavar="DIR",
                     help="continue the run in DIR from its last checkpoint (no CASE; --set may only change "
                     "iteration caps and output settings)")
    run.add_argument("--overwrite", action="store_true", help="replace the results in an existing output folder")
    run.add_argument("--continue", dest="continue_", action="store_true",
                     help="resume the run in --out if it was cut off (checkpoint, not finished), report it if it "
                     "finished, start it otherwise: one command for a batch script that is simply resubmitted")
    run.add_argument("--quiet", action="store_true", help="no per-iteration progress lines")


def _folder(text: str) -> Path:
    if not text.strip():  # Path("") is the current folder, which a run would fill (or empty with --overwrite)
        raise argparse.ArgumentTypeError("an empty folder name; name the folder (. for the current one)")
    return Path(text)


def output_folder(args, case) -> Path:
    """``--out``, or the subfolder of the current folder that the case name names."""
    return args.out or Path(case.name)


def _check_output(out: Path, overwrite: bool, comm) -> None:
    """A new run's folder, refused before the model is built: not empty (without --overwrite),
    in use, or not creatable."""
    from deto_lammps.io.locks import RunLocked
    from deto_lammps.io.rundir import OutputExistsError, check_output_folder

    try:
        check_output_folder(out, overwrite, probe=comm.Get_size() == 1)
    except (OutputExistsError, RunLocked) as err:
        raise CommandError(str(err)) from None


def _agreed(comm, decide):
    """``decide()``'s value (or its CaseError) on rank 0, for every rank of ``comm``: the memory a
    node has left is read at a different moment on each rank, and ranks that decided differently
    would wait in different collectives."""
    answer = None
    if comm.Get_rank() == 0:
        try:
            answer = (True, decide())
        except CaseError as err:
            answer = (False, str(err))
    ok, value = comm.bcast(answer, root=0)
    if not ok:
        raise CaseError(value)
    return value


def print_progress(row: dict) -> None:
    # a posed problem (a mechanism, minimum volume, MMA) shows its objective; beta with projection
    objective = f"objective = {row['objective']:.6e}  " if "objective" in row else ""
    beta = f"beta = {row['beta']:g}  " if "beta" in row else ""
    line = (f"it {row['iteration']:5d}  {objective}c = {row['c']:.6e} J  V = {row['volume_fraction']:.4f}  {beta}"
            f"max|dchi| = {row['max_change']:.4f}  min_it = {row['minimizer_iterations']:6d}  "
            f"{row['seconds']:.2f} s")
    try:
        print(line, flush=True)
    except BrokenPipeError:  # whoever read the lines went away (deto run ... | head): the run goes on
        drop_stdout()


def _continue(args) -> int | None:
    """``deto run CASE --out DIR --continue``: turn the arguments into a resume when DIR holds a
    run that was cut off; return an exit status when there is nothing to run."""
    from deto_lammps.io.rundir import folder_state
    from deto_lammps.io.locks import UNKNOWN, holder, in_use

    case = read_case(args.case, args.overrides)
    out = output_folder(args, case)
    state, summary = folder_state(out, case.optimizer.max_iterations)
    if state == "running":
        raise CommandError(in_use(out, holder(out) or UNKNOWN))
    if state == "finished":
        return _report_finished(out, summary, "continue")
    if state == "resumable":
        started, given = _kept(read_case(out / "case.toml", []).to_dict()), _kept(case.to_dict())
        differ = [k for k in given if given[k] != started.get(k)]
        if differ:
            raise CommandError(f"{out} was started from another case ({', '.join(differ)} differ); "
                               "--overwrite without --continue starts it anew")
        args.resume, args.case, args.out = out, out / "case.toml", out
        args.overrides = [o for o in args.overrides if o.split("=")[0].strip().startswith(RESUMABLE_OVERRIDES)]
    elif state == "new":
        args.overwrite = True  # whatever is there has no checkpoint: nothing to keep
    return None


def _kept(case: dict) -> dict:
    """A case as a resume keeps it: without what --set may change on a resume (the caps, output)."""
    kept = {k: dict(v) if isinstance(v, dict) else v for k, v in case.items() if k not in ("output", "name")}
    for key in RESUMABLE_OVERRIDES:
        section, _, name = key.partition(".")
        if name and isinstance(kept.get(section), dict):
            kept[section].pop(name, None)
    return kept


def _report_finished(out: Path, summary: dict, verb: str) -> int:
    """One line for a folder whose run finished. A resume had nothing to do: 0; --continue reports
    the finished run's own status (0 converged, 1 not), as a batch script that resubmits it reads it."""
    status, iterations = summary.get("status"), summary.get("iterations")
    more = (f"; --resume {out} --set optimizer.max_iterations=N (more than {iterations}) continues it"
            if status == "max_iterations" and verb == "resume" else "")
    print(f"deto: {out} holds a finished run ({status}, {iterations} iterations); nothing to {verb}{more}",
          file=sys.stderr)
    return EXIT_OK if verb == "resume" or summary.get("converged") else EXIT_FAILED


def _finished_summary(folder: Path, case) -> dict | None:
    """summary.json of the run in ``folder`` when a resume with ``case`` has nothing to do: the
    run converged, or ended at a cap that ``case`` does not raise (``io.rundir.folder_state``);
    None otherwise (a failed run is tried again; the resume reads and checks the checkpoint)."""
    from deto_lammps.io.rundir import folder_state

    state, summary = folder_state(folder, case.optimizer.max_iterations)
    if state == "finished" and summary.get("status") in ("converged", "max_iterations"):
        return summary
    return None


def _check_resume(args) -> None:
    from deto_lammps.io.locks import holder, in_use

    bad = [o for o in args.overrides if not o.split("=")[0].strip().startswith(RESUMABLE_OVERRIDES)]
    if bad:
        raise CommandError(f"--resume keeps the case of the run; --set may only change "
                           f"{', '.join(RESUMABLE_OVERRIDES)}*, not {', '.join(bad)}")
    folder = args.resume
    if not folder.exists():
        raise CommandError(f"--resume {folder}: {folder} does not exist")
    if not folder.is_dir():
        raise CommandError(f"--resume {folder}: {folder} is not a run folder but a file; give the folder "
                           "of a run (its --out), which holds checkpoint.npz and case.toml")
    if (current := holder(folder)) is not None:
        raise CommandError(in_use(folder, current))
    missing = [name for name in ("checkpoint.npz", "case.toml") if not (folder / name).is_file()]
    if missing:
        raise CommandError(f"--resume {folder}: {folder} is not a run folder with a checkpoint to resume: it has no "
                           f"{' and no '.join(missing)}")


def main(args, parser, held_signals=()) -> int:
    from deto_lammps.runtime.comm import several_ranks_without_mpi4py, world

    if (args.case is None) == (args.resume is None):
        parser.error("run: give a CASE file, or --resume DIR (not both)")
    if why := several_ranks_without_mpi4py():
        raise CommandError(why)
    comm = world()  # the run's one communicator: LAMMPS, PETSc and the loop's agreements run on it
    if args.continue_:
        if args.resume is not None:
            parser.error("run: --continue goes with a CASE file (and --out), not with --resume")
        code = _continue(args)
        if code is not None:
            return code
    if args.resume is not None:
        _check_resume(args)
        args.case, args.out = args.resume / "case.toml", args.resume
    case = read_case(args.case, args.overrides)
    if args.resume is not None and (summary := _finished_summary(args.resume, case)) is not None:
        return _report_finished(args.resume, summary, "resume")  # a finished run stays as it is
    if args.resume is None:
        _check_output(output_folder(args, case), args.overwrite, comm)
    from deto_lammps.cli.check import fits_before_building
    from deto_lammps.solvers.memory import plan, size_of_lattice
    from deto_lammps.setup.problem import build_problem

    try:
        _agreed(comm, lambda: fits_before_building(case))
        problem = build_problem(case)
        memory = _agreed(comm, lambda: plan(case, size_of_lattice(problem.lattice)))
    except CaseError as err:
        raise CommandError(str(err)) from None
    if memory.changed:  # the run's case.toml says so too, and a resume keeps it
        case = read_case(args.case, [*args.overrides, *memory.overrides])

    from deto_lammps.io.checkpoints import CheckpointError
    from deto_lammps.io.locks import RunLocked
    from deto_lammps.io.rundir import OutputExistsError
    from deto_lammps.optim.run import optimize
    from deto_lammps.runtime.interrupts import StopRequests
    from deto_lammps.runtime.terminal import iteration_progress
    from deto_lammps.solvers.lammps.plugin import PluginBuildError
    from deto_lammps.solvers.lammps.runtime import finalize_mpi
    from deto_lammps.setup.scene import folding_note

    out = output_folder(args, case)
    rank0 = comm.Get_rank() == 0
    quiet = args.quiet or not case.output.progress or not rank0
    if not quiet:
        lat = problem.reported.lattice
        print(f"deto: {case.name}: {lat.n_particles} particles{folding_note(problem)}, {lat.n_bonds} bonds "
              f"({lat.kind} {lat.dim}D), engine {case.solver.engine}, output {out}", flush=True)
    del problem  # optimize builds its own: this one's lattice and model would be a second copy on every rank
    if memory.changed and rank0:
        print(f"deto: note: {memory.note()}", file=sys.stderr, flush=True)
    if memory.estimate.tight and rank0:
        print(f"deto: warning: {memory.estimate.describe()}: the run may not fit", file=sys.stderr, flush=True)
    try:
        with StopRequests() as stops, iteration_progress(case, print_progress, quiet, stops) as progress:
            for signum in held_signals:
                stops.request(signum)
            result = optimize(case, out=out, overwrite=args.overwrite, progress=progress,
                              resume=args.resume is not None, stops=stops, comm=comm)
    except (OutputExistsError, RunLocked, CaseError, CheckpointError) as err:  # CaseError: what an engine cannot run
        raise CommandError(str(err)) from None
    except OSError as err:  # a file that cannot be written: the checkpoint and summary stay whole
        raise CommandError(_unwritten(err, out, args), EXIT_FAILED) from None
    except PluginBuildError as err:
        raise CommandError(str(err), EXIT_FAILED) from None
    except Exception as err:
        if type(err).__name__ != "MPIAbortException":
            raise
        # LAMMPS stopped on one rank; the others cannot go on with it, and mpiexec ends them
        raise CommandError(_lammps_abort(err, out), EXIT_FAILED) from None
    finalize_mpi()  # every rank has its result and rank 0 has written its files: end together
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # the results are written: a Ctrl-C now only cuts the report
    return _report_result(result, case, out, rank0)


def _report_result(result, case, out, rank0: bool) -> int:
    """The end of ``deto run``: what a stopped or finished run says, and its exit code."""
    if result.interrupted:
        stop = result.interrupted
        if rank0:
            last = result.iterations
            saved = (f"checkpoint.npz holds design iteration {last} (the last row of history.csv)" if last
                     else "no design iteration had finished (checkpoint.npz restarts from the first)")
            how = "at once" if stop.immediate else "at the end of a design iteration"
            if stop.during:
                how = f"during {stop.during}, which a resume does again"
            print(f"deto: {case.name} stopped by {signal.Signals(stop.signum).name} {how}; {saved}; "
                  f"continue with: deto run --resume {out}", file=sys.stderr, flush=True)
        return stop.exit_code
    if not rank0:
        return EXIT_OK if result.converged else EXIT_FAILED
    status = "converged" if result.converged else "did NOT converge"
    c_text = f"c = {result.c:.6e} J" if result.iterations else "no design evaluated"
    from deto_lammps.optim.responses import RESPONSES

    objective = result.objective or {}
    response = RESPONSES.get(objective.get("kind"))  # registered: optimize built it
    if result.iterations and response is not None and not response.is_c and objective.get("value") is not None:
        unit = "" if objective["unit"] == "1" else f" {objective['unit']}"  # a volume fraction has none
        c_text = f"{objective['kind']} = {objective['value']:.6e}{unit}, " + c_text
    broken = [f"constraints[{i}] ({c['kind']} {c['value']:.6g} > {c['limit']:.6g})"
              for i, c in enumerate(result.constraints or []) if c["holds"] is False]
    if broken:
        c_text += "; NOT met: " + ", ".join(broken)
    print(f"deto: {case.name} {status} after {result.iterations} iterations, {c_text}, "
          f"V = {result.volume_fraction:.4f}, {result.wall_seconds:.1f} s; results in {out}",
          file=sys.stderr if not result.converged else sys.stdout)
    from deto_lammps.optim.linearity import note_line

    if note := note_line(result.law_note):
        print(note, file=sys.stderr)
    for entry in (result.zero_one_kept, result.nonlinearity):
        if warning := (entry or {}).get("warning"):
            print(f"deto: warning: {warning}", file=sys.stderr)
    if result.error:
        print(f"deto: error: {result.error}", file=sys.stderr)
    return EXIT_OK if result.converged else EXIT_FAILED




def _unwritten(err: OSError, out: Path, args) -> str:
    """What an OSError while writing the run's output means and what to do: resume where a
    checkpoint exists, redraw where only the pictures are missing, start again otherwise."""
    from deto_lammps.optim.observers.pictures import PicturesUnwritten

    what = err.filename or (f"the pictures in {out}" if isinstance(err, PicturesUnwritten) else f"a file in {out}")
    why = err.strerror or str(err) or type(err).__name__
    if isinstance(err, PicturesUnwritten):
        todo = f"the results (summary.json, final.dump) are whole: fix the cause and draw them with deto plot {out}"
    elif (Path(out) / "checkpoint.npz").exists():
        todo = ("the files written before (checkpoint.npz, history.csv) are whole: fix the cause and continue with "
                f"deto run --resume {out}")
    else:
        case = args.case if args.resume is None else "CASE"
        todo = (f"no checkpoint.npz was written yet: fix the cause and start again with "
                f"deto run {case} --out {out} --overwrite")
    return f"cannot write {what}: {why}; {todo}"


def _lammps_abort(err: Exception, out: Path) -> str:
    """What a LAMMPS error on one MPI rank means for the run (``MPIAbortException``)."""
    text = " ".join(str(err).strip("'\"").split("\\n")[0].split())
    why = ""
    if "missing" in text and "atoms" in text:
        why = (" A particle moved further than the MPI ranks share their neighbours: the equilibrium "
               "being solved is a mechanism under its load (e.g. a 0-1 design whose loaded particle is void, "
               "which output.zero_one = false skips); on one rank the same run reports it as a number.")
    return (f"LAMMPS stopped on an MPI rank: {text}.{why} The files written before it are whole; where "
            f"{out}/checkpoint.npz exists, deto run --resume {out} continues from it")
