"""Where ``deto run`` writes, and what it refuses before it writes or builds anything."""

import hashlib
import os

import pytest
from conftest import beam_dict, beam_toml

from deto_lammps.cli import main
from deto_lammps.io.locks import RunLock

CASE = beam_toml(10, 4, name="tiny", optimizer={"max_iterations": 2},
                 output={"pictures": False, "dump_every": 0})


def tree_hash(folder) -> dict:
    """Every file under ``folder`` (relative path -> sha256 of its bytes)."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def results_around(tmp_path, monkeypatch):
    """A working folder ``parent/cwd`` whose both levels hold results of earlier runs; the test
    runs in ``cwd``."""
    parent = tmp_path / "parent"
    cwd = parent / "cwd"
    (cwd / "dumps").mkdir(parents=True)
    for folder in (parent, cwd):
        for name in ("summary.json", "history.csv", "design.png", "final.dump", "final_01.dump"):
            (folder / name).write_text(f"an earlier result: {folder.name}/{name}\n")
    (cwd / "dumps" / "iter_000010.dump").write_text("an earlier dump\n")
    (cwd / "tiny.toml").write_text(CASE)
    monkeypatch.chdir(cwd)
    return parent


@pytest.fixture
def nothing_built(monkeypatch):
    """``build_problem`` fails the test: a refusal must come before the model is built."""
    def build_problem(case):
        raise AssertionError("the model was built before the refusal")

    monkeypatch.setattr("deto_lammps.setup.problem.build_problem", build_problem)


@pytest.mark.parametrize("name", ["..", ".", "...", "a/b", "../up", ""])
@pytest.mark.parametrize("overwrite", [False, True], ids=["", "overwrite"])
def test_a_case_name_that_is_not_a_subfolder_is_refused(results_around, capsys, name, overwrite, nothing_built):
    before = tree_hash(results_around)
    status = main(["run", "tiny.toml", "--set", f"name={name!r}", "--quiet"] + ["--overwrite"] * overwrite)
    err = capsys.readouterr().err
    assert status == 2 and "name" in err and "Traceback" not in err, err
    assert tree_hash(results_around) == before


@pytest.mark.parametrize("overwrite", [False, True], ids=["", "overwrite"])
def test_an_empty_out_is_refused(results_around, capsys, overwrite, nothing_built):
    before = tree_hash(results_around)
    with pytest.raises(SystemExit) as exit_:
        main(["run", "tiny.toml", "--out", "", "--quiet"] + ["--overwrite"] * overwrite)
    assert exit_.value.code == 2
    assert "--out" in capsys.readouterr().err
    assert tree_hash(results_around) == before


def test_the_default_output_is_the_case_name_under_the_current_folder(results_around):
    before = tree_hash(results_around)
    assert main(["run", "tiny.toml", "--quiet"]) == 1  # 2 iterations: the cap
    assert (results_around / "cwd" / "tiny" / "summary.json").exists()
    after = tree_hash(results_around)
    assert {k: v for k, v in after.items() if not k.startswith("cwd/tiny/")} == before


@pytest.mark.parametrize("where", ["a file", "under a file", "unwritable"])
def test_an_out_that_cannot_be_created_is_bad_input(tmp_path, capsys, where, nothing_built):
    (tmp_path / "tiny.toml").write_text(CASE)
    (tmp_path / "afile").write_text("a file\n")
    out = {"a file": tmp_path / "afile", "under a file": tmp_path / "afile" / "run",
           "unwritable": tmp_path / "locked" / "run"}[where]
    if where == "unwritable":
        if os.geteuid() == 0:
            out = "/proc/sys/deto_run"  # root writes through permissions, not into /proc/sys
        else:
            (tmp_path / "locked").mkdir(mode=0o555)
    status = main(["run", str(tmp_path / "tiny.toml"), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert status == 2, err
    assert f"cannot create the output folder {out}: " in err and "--resume" not in err, err
    assert (tmp_path / "afile").read_text() == "a file\n"


@pytest.mark.parametrize("what", ["file", "missing", "empty folder", "folder of other files"])
def test_resume_of_something_that_is_not_a_run_folder(tmp_path, capsys, what, nothing_built):
    target = tmp_path / "README.md" if what == "file" else tmp_path / "x"
    if what == "file":
        target.write_text("# a readme\n")
    elif what != "missing":
        target.mkdir()
        if what == "folder of other files":
            (target / "notes.txt").write_text("notes\n")
    status = main(["run", "--resume", str(target)])
    err = capsys.readouterr().err
    assert status == 2 and "in use" not in err and "PID" not in err, err
    if what == "missing":
        assert f"{target} does not exist" in err
    else:
        assert f"{target} is not a run folder" in err


def test_an_existing_output_folder_is_refused_before_the_model_is_built(tmp_path, capsys, nothing_built):
    (tmp_path / "tiny.toml").write_text(CASE)
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text("{}\n")
    status = main(["run", str(tmp_path / "tiny.toml"), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert status == 2 and "exists and is not empty" in err, err


@pytest.mark.parametrize("resume", [False, True], ids=["overwrite", "resume"])
def test_a_folder_in_use_is_refused_before_the_model_is_built(tmp_path, capsys, resume, nothing_built):
    (tmp_path / "tiny.toml").write_text(CASE)
    out = tmp_path / "run"
    out.mkdir()
    for name in ("checkpoint.npz", "case.toml"):
        (out / name).write_text("")
    with RunLock(out):
        args = ["--resume", str(out)] if resume else [str(tmp_path / "tiny.toml"), "--out", str(out), "--overwrite"]
        status = main(["run", *args, "--quiet"])
    err = capsys.readouterr().err
    assert status == 2 and f"is in use by PID {os.getpid()} on " in err, err


def test_an_objective_that_selects_nothing_leaves_no_folder(tmp_path, capsys):
    import tomli_w

    case = beam_dict(10, 4, name="inv", optimizer={"max_iterations": 2, "method": "mma"},
                     output={"pictures": False, "dump_every": 0},
                     objective={"kind": "displacement", "box": [100, 200, 100, 200], "direction": "y"})
    (tmp_path / "inv.toml").write_text(tomli_w.dumps(case))
    out = tmp_path / "run"
    status = main(["run", str(tmp_path / "inv.toml"), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert status == 2 and "objective.box" in err and "selects no particle" in err, err
    assert not out.exists()
    case["objective"] = {"kind": "displacement", "select": "top-middle", "direction": "y"}
    (tmp_path / "inv.toml").write_text(tomli_w.dumps(case))
    status = main(["run", str(tmp_path / "inv.toml"), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert status in (0, 1) and "error" not in err, err
    assert (out / "summary.json").exists()
