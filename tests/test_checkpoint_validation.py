"""A damaged checkpoint.npz is refused with a sentence saying what is wrong (exit 2), before
any engine starts; never a traceback. The damage: 13 named corruptions, then random
truncations and byte flips (hypothesis; DETO_FUZZ_EXAMPLES raises their number)."""

import contextlib
import io
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import beam_toml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import deto_lammps.optim.run as run_module
from deto_lammps.cli import main

CASE = beam_toml(12, 5, name="beam", optimizer={"damping": 0.3, "max_iterations": 4},
                 output={"pictures": False, "checkpoint_every": 1000, "dump_every": 0})
RESUME = ["--quiet", "--set", "optimizer.max_iterations=5"]  # one more design iteration


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A run folder at its cap of 4 design iterations, with its checkpoint."""
    root = tmp_path_factory.mktemp("checkpoint")
    (root / "beam.toml").write_text(CASE)
    assert main(["run", str(root / "beam.toml"), "--out", str(root / "run"), "--quiet"]) == 1
    return root / "run"


def arrays(folder):
    with np.load(folder / "checkpoint.npz") as data:
        return {k: data[k] for k in data.files}


def rewritten(change):
    def corrupt(path):
        data = arrays(path.parent)
        change(data)
        with open(path, "wb") as fh:  # np.savez(path) would append .npz to a name without it
            np.savez(fh, **data)
    return corrupt


def flip(offset_share):
    def corrupt(path):
        raw = bytearray(path.read_bytes())
        raw[int(len(raw) * offset_share)] ^= 0x10
        path.write_bytes(bytes(raw))
    return corrupt


CORRUPTIONS = {
    "empty": lambda p: p.write_bytes(b""),
    "garbage": lambda p: p.write_text("not a checkpoint\n" * 50),
    "truncated to half": lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]),
    "truncated by its last byte": lambda p: p.write_bytes(p.read_bytes()[:-1]),
    "truncated to 100 bytes": lambda p: p.write_bytes(p.read_bytes()[:100]),
    "bit flipped in its data": flip(0.5),
    "bit flipped near its start": flip(0.01),
    "a key missing": rewritten(lambda d: d.pop("next_chi")),
    "chi of the wrong length": rewritten(lambda d: d.update(next_chi=d["next_chi"][:-3])),
    "bad history JSON": rewritten(lambda d: d.update(history=np.array('[{"iteration": 1, "c": '))),
    "an object array": rewritten(lambda d: d.update(history=np.array([{"iteration": 1}], dtype=object))),
    "a position that is NaN": rewritten(lambda d: d["positions"].__setitem__((0, 0, 0), np.nan)),
    "positions of another case": rewritten(lambda d: d.update(positions=d["positions"][:, :-1])),
    "history shorter than its iteration": rewritten(lambda d: d.update(history=np.array("[]"))),
}


def resume(folder) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(["run", "--resume", str(folder), *RESUME])
    return code, err.getvalue()


def refused(folder, code, err) -> bool:
    return (code == 2 and "Traceback" not in err and
            f"deto: error: {folder}/checkpoint.npz is truncated or corrupt (" in err and
            "): start again with --overwrite" in err)


@pytest.mark.parametrize("name", list(CORRUPTIONS))
def test_a_damaged_checkpoint_is_refused_before_any_engine_starts(tmp_path, finished, monkeypatch, name):
    folder = tmp_path / "run"
    shutil.copytree(finished, folder)
    CORRUPTIONS[name](folder / "checkpoint.npz")

    def no_engine(*args, **kwargs):
        raise AssertionError("an engine was started for a damaged checkpoint")

    monkeypatch.setattr(run_module, "make_engine", no_engine)
    code, err = resume(folder)
    assert refused(folder, code, err), err


def test_the_undamaged_checkpoint_resumes(tmp_path, finished):
    folder = tmp_path / "run"
    shutil.copytree(finished, folder)
    assert resume(folder)[0] == 1  # one more iteration, to the new cap of 5


damage = st.one_of(
    st.integers(min_value=0, max_value=10**9).map(lambda n: ("truncate", n)),
    st.lists(st.tuples(st.integers(min_value=0, max_value=10**9), st.integers(min_value=1, max_value=255)),
             min_size=1, max_size=4).map(lambda flips: ("flip", flips)),
)


@settings(derandomize=True, deadline=None, max_examples=int(os.environ.get("DETO_FUZZ_EXAMPLES", "15")),
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(damage=damage)
def test_random_damage_is_refused_or_resumes(finished, damage):
    original = (finished / "checkpoint.npz").read_bytes()
    kind, how = damage
    if kind == "truncate":
        damaged = original[: how % len(original)]
    else:
        raw = bytearray(original)
        for offset, mask in how:
            raw[offset % len(raw)] ^= mask
        damaged = bytes(raw)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "run"
        shutil.copytree(finished, folder)
        (folder / "checkpoint.npz").write_bytes(damaged)
        code, err = resume(folder)
        # a flip that misses everything read (zip padding, a comment field) leaves a valid file
        assert refused(folder, code, err) or (code == 1 and "error" not in err), err
