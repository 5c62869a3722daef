"""The design histories of the quick case and of the base case's first 50 iterations, against
numbers recorded before the redesign of the package (tests/data/history_reference.json, by
tests/data/record_history_reference.py): a restructuring must not change what a run computes.
FIRE step counts must match exactly and c to rounding; a change meant to alter them re-records
the file and says why."""

import importlib.util
import json
from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data"
REFERENCE = json.loads((DATA / "history_reference.json").read_text())
# "To rounding" depends on the CPU: numpy's vectorised sums add in another order with AVX2 than with
# AVX-512 (the reference's machine). On an AVX2-only EPYC the quick case's c differed by 2.0e-12
# from iteration 51 on, every FIRE step count the same; a change of what a run computes moves c by
# far more, and the step counts with it.
ROUNDING = 1e-10


def _recorder():
    spec = importlib.util.spec_from_file_location("record_history_reference", DATA / "record_history_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.versions
# base50 (the paper's 135 x 45 beam, 50 iterations) is paper-sized: it runs in .ci/run after the README's pytest
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n == "base50" else n for n in sorted(REFERENCE)])
def test_history_is_the_recorded_one(name):
    recorder = _recorder()
    got = recorder.record(*recorder.RUNS[name])
    want = REFERENCE[name]
    assert got["steps"] == want["steps"]
    assert [float(c) for c in got["c"]] == pytest.approx([float(c) for c in want["c"]], rel=ROUNDING, abs=0)
    assert float(got["final_c"]) == pytest.approx(float(want["final_c"]), rel=ROUNDING, abs=0)
