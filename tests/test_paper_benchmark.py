"""benchmarks/paper.py reuses the runs in its --out only where they were made at the current commit,
so that a regenerated docs/validation/paper.md cannot carry an older commit's figures."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"


@pytest.fixture(scope="module")
def paper():
    sys.path.insert(0, str(BENCHMARKS))
    try:
        spec = importlib.util.spec_from_file_location("deto_bench_paper", BENCHMARKS / "paper.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.path.remove(str(BENCHMARKS))


def _filled(out: Path, made_at: str | None) -> Path:
    (out / "fig4a").mkdir(parents=True)
    (out / "fig4a" / "summary.json").write_text("{}")
    if made_at is not None:
        (out / "commit.txt").write_text(made_at + "\n")
    return out


def test_runs_of_the_same_commit_are_reused(tmp_path, paper):
    out = _filled(tmp_path / "out", "a" * 40)
    paper.runs_of_this_commit(out, fresh=False, commit="a" * 40)
    assert (out / "fig4a" / "summary.json").exists()
    empty = tmp_path / "empty"
    paper.runs_of_this_commit(empty, fresh=False, commit="b" * 40)
    assert (empty / "commit.txt").read_text().strip() == "b" * 40


@pytest.mark.parametrize("made_at, now", [("a" * 40, "b" * 40), (None, "b" * 40),
                                          ("b" * 40 + "+dirty", "b" * 40 + "+dirty")])
def test_runs_of_another_or_an_unknown_commit_are_refused_or_removed_with_fresh(tmp_path, paper, made_at, now):
    out = _filled(tmp_path / "out", made_at)
    with pytest.raises(SystemExit, match=r"holds runs made .*\(fig4a\).*Pass --fresh"):
        paper.runs_of_this_commit(out, fresh=False, commit=now)
    assert (out / "fig4a" / "summary.json").exists()  # nothing removed without --fresh
    paper.runs_of_this_commit(out, fresh=True, commit=now)
    assert not (out / "fig4a").exists()
    assert (out / "commit.txt").read_text().strip() == now
