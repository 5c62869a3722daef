"""Inputs out of range end in exit 2 and a sentence naming the key or file, the value and what is
allowed, before anything is allocated or LAMMPS started; never in a traceback."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from conftest import beam_dict, beam_toml

from deto_lammps.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _write(tmp_path, data, name="case.toml"):
    path = tmp_path / name
    path.write_text(tomli_w.dumps(data))
    return path


@pytest.mark.parametrize("override,said", [
    ("geometry.D=1e300", "geometry.D"),
    ("geometry.D=1e-300", "geometry.D"),
    ("material.k0=1e300", "material.k0"),
    ("material.m=1e-300", "material.m"),
    ("loads.0.force=[0,-1e300]", "magnitude 1e+300 kN is outside 1e-12 to 1e+06 k0 D"),
    ("loads.0.force=[0,-1e-300]", "loads[0].force"),
    ("loads.0.at=[1e300,0]", "loads[0].at"),
    ("optimizer.chi_min=1e-300", "optimizer.chi_min"),
    ("optimizer.damping=1e-300", "optimizer.damping"),
    ("description='" + "d" * 1001 + "'", "at most 1000 characters"),
])
def test_out_of_range_values_are_refused_by_check_and_run(tmp_path, capsys, override, said):
    path = tmp_path / "beam.toml"
    path.write_text(beam_toml(10, 4))
    extra = ["--set", "loads.0.select=''"] if ".at=" in override else []  # one selector per load
    for command in (["check", str(path), "--no-picture"], ["run", str(path), "--out", str(tmp_path / "never")]):
        assert main(command + extra + ["--set", override]) == 2
        assert said in capsys.readouterr().err
    assert not (tmp_path / "never").exists()


def test_an_imposed_displacement_of_a_thousand_diameters_is_the_most(tmp_path, capsys):
    data = beam_dict(10, 4)
    data["supports"][1]["displacement"] = [0.0, -1001.0]
    assert main(["check", str(_write(tmp_path, data)), "--no-picture"]) == 2
    assert "supports[1].displacement" in capsys.readouterr().err


def test_the_largest_load_allowed_still_ends_in_a_sentence(tmp_path, capsys):
    """1e6 k0 D on a 10 x 4 beam: far outside small strains, and said so, not a traceback."""
    path = _write(tmp_path, beam_dict(10, 4, force=-1e8, optimizer={"max_iterations": 1},
                                      solver={"engine": "newton"}, output={"pictures": False}))
    assert main(["run", str(path), "--out", str(tmp_path / "r"), "--quiet"]) == 1
    assert "deto: error:" in capsys.readouterr().err


def test_oc_keeps_to_the_volume_at_the_least_chi_min_and_damping():
    """chi_min = 1e-9 and damping 0.01: (chi / chi_min)^(1 / damping) is 1e1800, beyond a double."""
    from deto_lammps.optim.oc import oc_update

    rng = np.random.default_rng(3)
    chi = np.where(rng.random(200) < 0.5, 1e-9, 1.0)
    chi[:10] = 0.3
    dc = -(10.0 ** rng.uniform(-150, 2, 200))
    f = float(chi.mean())
    new = oc_update(chi, dc, f, chi_min=1e-9, move=1.0, damping=0.01)
    assert new.sum() == pytest.approx(f * len(chi), rel=1e-9)
    assert np.all(new >= 1e-9) and np.all(new <= 1.0)


def test_the_least_chi_min_runs(tmp_path):
    """The least chi_min with the least damping, where OC's bracket once overflowed."""
    optimizer = {"chi_min": 1e-9, "max_iterations": 2, "move": 1.0, "damping": 0.01}
    path = _write(tmp_path, beam_dict(10, 4, optimizer=optimizer, solver={"engine": "linear"},
                                      output={"pictures": False}))
    assert main(["run", str(path), "--out", str(tmp_path / "r"), "--quiet"]) == 1  # at its cap, no error
    assert (tmp_path / "r" / "summary.json").exists()


def _mechanism(tmp_path, **objective):
    data = beam_dict(12, 5, optimizer={"method": "mma"})
    data["objective"] = {"kind": "displacement", "direction": "x", **objective}
    return _write(tmp_path, data)


@pytest.mark.parametrize("objective,said", [
    ({"box": [100.0, 200.0, 0.0, 1.0]}, "objective.box = [100.0, 200.0, 0.0, 1.0] selects no particle"),
    ({"select": "bottom-left"}, "objective reads the x component of atom ID 1"),
])
def test_an_objective_the_design_cannot_move_is_refused(tmp_path, capsys, objective, said):
    path = _mechanism(tmp_path, **objective)
    assert main(["check", str(path), "--no-picture"]) == 2
    assert said in capsys.readouterr().err
    assert main(["run", str(path), "--out", str(tmp_path / "never")]) == 2
    assert said in capsys.readouterr().err


def test_an_objective_on_a_passive_void_is_refused(tmp_path, capsys):
    data = beam_dict(12, 5, optimizer={"method": "mma"}, passive=[{"circle": [6.0, 2.2, 1.2], "value": "void"}])
    data["objective"] = {"kind": "displacement", "direction": "y", "at": [6.0, 2.2]}
    assert main(["check", str(_write(tmp_path, data)), "--no-picture"]) == 2
    assert "particle(s) of a passive void" in capsys.readouterr().err


def test_a_long_description_is_cut_in_the_picture_title(tmp_path, capsys):
    path = _write(tmp_path, beam_dict(10, 4, description="word " * 199))
    assert main(["check", str(path), "--picture", str(tmp_path / "scene.png")]) == 0
    from PIL import Image

    assert Image.open(tmp_path / "scene.png").size[0] < 3000


@pytest.mark.parametrize("name,said", [("x.txt", "suffix '.txt'"), ("x", "no suffix")])
def test_an_unknown_picture_format_is_refused_up_front(tmp_path, capsys, name, said):
    path = _write(tmp_path, beam_dict(10, 4))
    assert main(["check", str(path), "--picture", str(tmp_path / name)]) == 2
    err = capsys.readouterr().err
    assert said in err and ".png" in err and ".svg" in err and ".pdf" in err
    assert not (tmp_path / name).exists()


def test_an_svg_picture_is_written(tmp_path):
    assert main(["check", str(_write(tmp_path, beam_dict(10, 4))), "--picture", str(tmp_path / "s.svg")]) == 0
    assert (tmp_path / "s.svg").read_text().lstrip().startswith("<?xml")


def test_a_device_is_not_read(capsys):
    assert main(["check", "/dev/zero"]) == 2
    assert "/dev/zero is not a regular file" in capsys.readouterr().err


def test_a_fifo_is_refused_without_blocking(tmp_path, capsys):
    fifo = tmp_path / "case.toml"
    os.mkfifo(fifo)
    assert main(["check", str(fifo)]) == 2  # reading it would wait for a writer for ever
    assert "is not a regular file (a FIFO)" in capsys.readouterr().err


def test_a_case_file_over_a_mebibyte_is_refused(tmp_path, capsys):
    path = tmp_path / "big.toml"
    path.write_text(beam_toml(10, 4) + "#" * (1 << 20) + "\n")
    assert main(["check", str(path)]) == 2
    assert "is larger than 1,048,576 bytes" in capsys.readouterr().err


def test_a_name_taken_from_the_file_name_says_so(tmp_path, capsys):
    data = beam_dict(10, 4)
    del data["name"]
    path = _write(tmp_path, data, "my case.toml")
    assert main(["check", str(path), "--no-picture"]) == 2
    err = capsys.readouterr().err
    assert "the case file's name 'my case'" in err and 'name = "my_case"' in err
    assert main(["check", str(path), "--no-picture", "--set", "name=ok"]) == 0


def test_schema_into_a_closed_pipe_is_quiet():
    head = ("import subprocess, sys; p = subprocess.Popen([sys.executable, '-m', 'deto_lammps.cli', 'schema'], "
            "stdout=subprocess.PIPE, stderr=subprocess.PIPE); p.stdout.read(10); p.stdout.close(); "
            "err = p.stderr.read(); print(p.wait()); sys.stdout.write(err.decode())")
    done = subprocess.run([sys.executable, "-c", head], capture_output=True, text=True, check=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    status, _, err = done.stdout.partition("\n")
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
    assert status.strip() in ("0", "141")



def test_a_run_whose_reader_goes_away_finishes_and_writes_its_results(tmp_path):
    """deto run ... | head: the progress lines go nowhere once the pipe closes, and the run still
    writes summary.json (it stopped at the first line, without it, before)."""
    path = tmp_path / "beam.toml"
    path.write_text(beam_toml(10, 4, optimizer={"max_iterations": 8}, output={"pictures": False}))
    proc = subprocess.Popen([sys.executable, "-m", "deto_lammps.cli", "run", str(path), "--out", str(tmp_path / "r")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env={**os.environ, "PYTHONPATH": str(ROOT)})
    proc.stdout.readline()
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait() in (0, 1), err
    assert "Traceback" not in err, err
    assert (tmp_path / "r" / "summary.json").exists()

def test_python3_lammps_without_its_library_says_what_to_install(monkeypatch):
    import lammps

    from deto_lammps.errors import UnsupportedLammps
    from deto_lammps.solvers.lammps.build import current_build

    def missing(*args, **kwargs):
        raise OSError("liblammps.so: cannot open shared object file: No such file or directory")

    current_build.cache_clear()
    monkeypatch.setattr(lammps, "lammps", missing)
    try:
        with pytest.raises(UnsupportedLammps, match="liblammps-dev.*pip install lammps"):
            current_build()
    finally:
        current_build.cache_clear()


def test_check_without_the_lammps_library_exits_with_the_sentence(tmp_path, capsys, monkeypatch):
    import lammps

    from deto_lammps.solvers.lammps.build import current_build

    def missing(*args, **kwargs):
        raise OSError("liblammps.so: cannot open shared object file: No such file or directory")

    current_build.cache_clear()
    monkeypatch.setattr(lammps, "lammps", missing)
    try:
        assert main(["check", str(_write(tmp_path, beam_dict(10, 4))), "--no-picture"]) == 1
    finally:
        current_build.cache_clear()
    err = capsys.readouterr().err
    assert "liblammps.so" in err and "apt install liblammps-dev" in err


TETRAHEDRON = ((0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3))


def _stl(path, name: bytes):
    v = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10.0]])
    lines = [b"solid " + name]
    for face in TETRAHEDRON:
        lines += [b"facet normal 0 0 0", b"outer loop"] + [b"vertex %g %g %g" % tuple(v[i]) for i in face]
        lines += [b"endloop", b"endfacet"]
    path.write_bytes(b"\n".join(lines + [b"endsolid " + name]) + b"\n")
    return path


def test_an_ascii_stl_with_a_latin1_name_loads_without_charset_normalizer(tmp_path, monkeypatch):
    """trimesh guesses a non-UTF-8 text's encoding with charset_normalizer, an optional
    dependency: without it the mesh must still load."""
    import trimesh

    from deto_lammps.mechanics.domain import read_mesh

    monkeypatch.setitem(sys.modules, "charset_normalizer", None)  # not installed
    mesh = read_mesh(_stl(tmp_path / "latin.stl", b"caf\xe9"), "geometry.domain[0]")
    assert len(mesh.faces) == 4 and mesh.is_watertight
    binary = tmp_path / "binary.stl"
    binary.write_bytes(trimesh.Trimesh(mesh.vertices, mesh.faces).export(file_type="stl"))
    assert len(read_mesh(binary, "geometry.domain[0]").faces) == 4



@pytest.mark.parametrize("a", ["5e-324", "1e-7", "1e7"])
def test_a_bond_law_parameter_outside_its_range_is_refused(tmp_path, capsys, a):
    """Found by the CLI fuzzer: tanh with a = 5e-324 ended in LAMMPS's 'Non-numeric atom coords'
    and in the exact engine's overflow, both tracebacks."""
    path = tmp_path / "beam.toml"
    path.write_text(beam_toml(10, 4))
    law = ["--set", "material.law='tanh'", "--set", f"material.a={a}"]
    for command in (["check", str(path), "--no-picture"], ["run", str(path), "--out", str(tmp_path / "never")]):
        assert main(command + law) == 2
        assert "material.a" in capsys.readouterr().err
    assert not (tmp_path / "never").exists()
