"""Record tests/data/history_reference.json: c (repr, J) and FIRE steps per design iteration of
the quick case to convergence and of the base case's first 50 iterations, on the default
settings. Run from the repository root when a change is meant to alter these histories, and say
why in the commit: ``python tests/data/record_history_reference.py``."""

import json
import sys
from pathlib import Path

from deto_lammps import load_case, optimize

ROOT = Path(__file__).resolve().parents[2]
RUNS = {"quick": ("cases/quick.toml", ["output.pictures=false"]),
        "base50": ("cases/simply_supported.toml",
                   ["optimizer.max_iterations=50", "output.pictures=false", "output.zero_one=false"])}


def record(path: str, overrides: list[str]) -> dict:
    rows = []
    result = optimize(load_case(ROOT / path, overrides),
                      callback=lambda row, chi, eq: rows.append((row["c"], row["minimizer_iterations"])))
    return {"c": [repr(c) for c, _ in rows], "steps": [s for _, s in rows], "final_c": repr(result.c),
            "c_01": repr(result.c_01)}


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).with_name("history_reference.json")
    out.write_text(json.dumps({name: record(*run) for name, run in RUNS.items()}, indent=1) + "\n")
