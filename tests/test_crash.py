"""A bug that escapes a command: one line on stderr and a crash file, not a traceback (real
processes: the guard is the console script's, ``dispatch.main`` lets it through)."""

import os
import subprocess
import sys

from pathlib import Path

import pytest
from conftest import beam_toml

import deto_lammps
from deto_lammps.cli.dispatch import main

SOURCE = str(Path(deto_lammps.__file__).resolve().parents[1])  # the package under test, from any cwd

# the console script, with one function replaced by one that raises: a bug no input can provoke
BROKEN = """
import sys
import {module} as target
def broken(*args, **kwargs):
    raise RuntimeError("a bug\\nacross two lines")
target.{function} = broken
sys.argv = ["deto", *sys.argv[1:]]
from deto_lammps.console import entry
sys.exit(entry())
"""


def broken_deto(module, function, args, cwd, debug=False):
    env = {**os.environ, "DETO_DEBUG": "1" if debug else "",
           "PYTHONPATH": os.pathsep.join([SOURCE, *filter(None, [os.environ.get("PYTHONPATH")])])}
    return subprocess.run([sys.executable, "-c", BROKEN.format(module=module, function=function), *args],
                          capture_output=True, text=True, cwd=cwd, env=env, timeout=300)


def check_reported(done, crash_file):
    lines = done.stderr.splitlines()
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stderr
    assert lines == [f"deto: internal error: RuntimeError: a bug across two lines; please report it with the file "
                     f"{crash_file}"], done.stderr
    text = crash_file.read_text()
    assert "Traceback (most recent call last)" in text and "RuntimeError: a bug" in text
    assert "deto_lammps 0.1" in text and "python: 3." in text and "lammps: " in text
    assert "argv: ['deto'," in text


def test_a_bug_in_a_command_without_a_folder_reports_in_the_current_directory(tmp_path):
    done = broken_deto("deto_lammps.cli.schema", "case_schema", ["schema"], tmp_path)
    check_reported(done, tmp_path / "deto-crash.txt")
    assert "in broken" in (tmp_path / "deto-crash.txt").read_text()  # the frame that raised
    assert sorted(p.name for p in tmp_path.iterdir()) == ["deto-crash.txt"]


def test_a_bug_in_a_run_reports_in_its_output_folder(tmp_path):
    (tmp_path / "beam.toml").write_text(beam_toml(output={"pictures": False}))
    done = broken_deto("deto_lammps.optim.run", "optimize",
                       ["run", "beam.toml", "--out", "out", "--quiet", "--set", "optimizer.max_iterations=1"],
                       tmp_path)
    # optimize never ran, so nothing made the folder: the report goes to the current directory
    check_reported(done, tmp_path / "deto-crash.txt")
    (tmp_path / "deto-crash.txt").unlink()
    (tmp_path / "out").mkdir()
    done = broken_deto("deto_lammps.optim.run", "optimize",
                       ["run", "beam.toml", "--out", "out", "--quiet", "--set", "optimizer.max_iterations=1"],
                       tmp_path)
    check_reported(done, tmp_path / "out" / "deto-crash.txt")
    assert "--set" in (tmp_path / "out" / "deto-crash.txt").read_text()
    assert not (tmp_path / "deto-crash.txt").exists()


def test_deto_debug_shows_the_traceback_and_writes_no_crash_file(tmp_path):
    done = broken_deto("deto_lammps.cli.schema", "case_schema", ["schema"], tmp_path, debug=True)
    assert done.returncode == 1
    assert "Traceback (most recent call last)" in done.stderr and "internal error" not in done.stderr
    assert not (tmp_path / "deto-crash.txt").exists()


def test_in_process_main_lets_a_bug_through(monkeypatch):
    """Tests call ``main``: a bug there must fail them, not turn into exit status 1."""
    from deto_lammps.cli import schema

    def broken():
        raise RuntimeError("a bug")

    monkeypatch.setattr(schema, "case_schema", broken)
    with pytest.raises(RuntimeError, match="a bug"):
        main(["schema"])
