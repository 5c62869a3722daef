"""What the command line says to a slip of the keyboard: a --set without '=', a misspelt key or
selector name."""

import pytest
from conftest import beam_dict, beam_toml

from deto_lammps.cli import main
from deto_lammps.setup.case import CaseError, case_from_dict


@pytest.fixture
def case_file(tmp_path):
    path = tmp_path / "beam.toml"
    path.write_text(beam_toml(16, 6, name="beam"))
    return path


@pytest.mark.parametrize("command", ["run", "check"])
def test_set_without_equals_explains_the_form(case_file, tmp_path, capsys, command):
    with pytest.raises(SystemExit) as stop:
        main([command, str(case_file), "--set", "optimizer.f", "0.5", *(["--out", str(tmp_path / "x")]
                                                                       if command == "run" else [])])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "--set takes KEY=VALUE, e.g. --set optimizer.f=0.5" in err
    assert "--set optimizer.f=VALUE" in err and "unrecognized arguments" not in err
    assert not (tmp_path / "x").exists()


def test_set_with_equals_still_applies(case_file, capsys):
    assert main(["check", str(case_file), "--set", "optimizer.f=0.5", "--set", "geometry.nelx=20"]) == 0


def _error(data: dict) -> str:
    with pytest.raises(CaseError) as err:
        case_from_dict(data)
    return str(err.value)


@pytest.mark.parametrize("where,typo,meant", [
    ((), "optimiser", "optimizer"),
    (("optimizer",), "ff", "f"),
    (("solver",), "min_stile", "min_style"),
    (("loads", 0), "forse", "force"),
    (("supports", 1), "fixx", "fix"),
])
def test_an_unknown_key_gets_a_guess(where, typo, meant):
    data = beam_dict(16, 6)
    node = data
    for part in where:
        node = node.setdefault(part, {}) if isinstance(part, str) else node[part]
    node[typo] = 1
    key = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in (*where, typo)).lstrip(".")
    line = next(line for line in _error(data).splitlines() if line.strip().startswith(f"{key}:"))
    assert f"unknown key; did you mean {meant!r}?" in line, line


def test_an_unknown_key_far_from_any_gets_no_guess():
    data = beam_dict(16, 6) | {"zzzzzz": 1}
    message = _error(data)
    assert "zzzzzz: unknown key (check the spelling" in message and "did you mean" not in message


@pytest.mark.parametrize("name,meant", [("left_mid", "left-mid"), ("top-midle", "top-middle"), ("xmx", "xmax"),
                                        ("xmax-ymn", "xmax-ymin")])
def test_an_unknown_selector_name_gets_a_guess(name, meant):
    data = beam_dict(16, 6)
    data["supports"][0]["select"] = name
    message = _error(data)
    assert f"select = {name!r} is not a name (did you mean {meant!r}?)" in message, message
