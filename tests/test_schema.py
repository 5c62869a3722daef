"""deto schema: the JSON Schema an editor checks case files with accepts every shipped case and
refuses what the case loader refuses."""

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import jsonschema
import pytest

from deto_lammps.cli import main

ROOT = Path(__file__).resolve().parents[1]
CASES = sorted((ROOT / "cases").glob("*.toml"))


@pytest.fixture(scope="module")
def schema():
    done = subprocess.run([sys.executable, "-m", "deto_lammps.cli", "schema"], capture_output=True, text=True,
                          check=True)
    return json.loads(done.stdout)


@pytest.mark.parametrize("path", CASES, ids=[p.stem for p in CASES])
def test_every_shipped_case_validates(schema, path):
    jsonschema.validate(tomllib.loads(path.read_text()), schema)


@pytest.mark.parametrize("edit, key", [
    (lambda d: d["optimizer"].update(f=1.5), "f"),
    (lambda d: d["geometry"].update(nelx="thirty"), "nelx"),
    (lambda d: d.update(optimiser={"f": 0.5}), "optimiser"),
    (lambda d: d["supports"][0].update(fix="xz y"), "fix"),
])
def test_a_bad_case_is_refused_naming_the_key(schema, edit, key):
    data = tomllib.loads((ROOT / "cases" / "quick.toml").read_text())
    edit(data)
    with pytest.raises(jsonschema.ValidationError) as err:
        jsonschema.validate(data, schema)
    assert key in str(err.value)


def test_schema_command_prints_json(capsys):
    assert main(["schema"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["$schema"].endswith("2020-12/schema") and "geometry" in out["properties"]
