"""A file that cannot be written (a full disk) ends the run with one sentence, exit 1: what
could not be written, why, and what to do, which depends on what the folder holds."""

import errno

from conftest import beam_toml

import deto_lammps.io.history as history_module
import deto_lammps.io.pictures as pictures_module
from deto_lammps.cli import main

CASE = beam_toml(12, 5, name="beam", optimizer={"damping": 0.3, "max_iterations": 6},
                 output={"pictures": True, "checkpoint_every": 1000, "dump_every": 0})


def full_disk(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")  # as PIL and file.write raise it: no filename


def one_sentence(err):
    lines = [line for line in err.splitlines() if line.startswith("deto: error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_a_full_disk_while_drawing_the_pictures(tmp_path, monkeypatch, capsys):
    (tmp_path / "beam.toml").write_text(CASE)
    out = tmp_path / "run"
    monkeypatch.setattr(pictures_module, "plot_run", full_disk)
    assert main(["run", str(tmp_path / "beam.toml"), "--out", str(out), "--quiet"]) == 1
    line = one_sentence(capsys.readouterr().err)
    assert f"cannot write the pictures in {out}: No space left on device" in line
    assert f"deto plot {out}" in line and "--resume" not in line
    assert (out / "summary.json").exists() and (out / "final_01.dump").exists()


def test_a_full_disk_before_the_first_checkpoint(tmp_path, monkeypatch, capsys):
    (tmp_path / "beam.toml").write_text(CASE)
    out = tmp_path / "run"
    monkeypatch.setattr(history_module.HistoryWriter, "write", full_disk)
    assert main(["run", str(tmp_path / "beam.toml"), "--out", str(out), "--quiet"]) == 1
    line = one_sentence(capsys.readouterr().err)
    assert f"cannot write {out / 'history.csv'}: No space left on device" in line
    assert "--resume" not in line and "no checkpoint.npz" in line
    assert f"deto run {tmp_path / 'beam.toml'} --out {out} --overwrite" in line
    assert not (out / "checkpoint.npz").exists()


def test_a_full_disk_after_a_checkpoint_advises_the_resume(tmp_path, monkeypatch, capsys):
    (tmp_path / "beam.toml").write_text(CASE)
    out = tmp_path / "run"
    monkeypatch.setattr(pictures_module, "plot_run", full_disk)
    assert main(["run", str(tmp_path / "beam.toml"), "--out", str(out), "--quiet"]) == 1
    capsys.readouterr()
    monkeypatch.setattr(history_module.HistoryWriter, "write", full_disk)  # a resume's first new row
    assert main(["run", "--resume", str(out), "--quiet", "--set", "optimizer.max_iterations=8"]) == 1
    line = one_sentence(capsys.readouterr().err)
    assert "cannot write" in line and f"continue with deto run --resume {out}" in line
