"""checkpoint.npz: the state a run resumes from, written whole after a design iteration.

Reading one validates it (``load_checkpoint``): a file cut short by a full disk, damaged on its
way between machines or from another case is refused with ``CheckpointError``, which says what
is wrong, before any engine starts.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from deto_lammps.io.files import replacing

CHECKPOINT = "checkpoint.npz"
REQUIRED = ("iteration", "next_chi", "positions", "elapsed", "history")


class CheckpointError(ValueError):
    """A checkpoint.npz that cannot be resumed from; the message names the file and what is wrong."""


class Layout(NamedTuple):
    """What a case's checkpoint holds: ``chi`` design variables (one per modelled particle),
    ``cases`` load cases of ``particles`` positions in ``dim`` axes, ``bonds`` bonds, and
    ``design`` particles that are not passive (MMA's state holds one value per design particle)."""

    chi: int
    cases: int
    particles: int
    dim: int
    bonds: int
    design: int | None = None


class HistoryJson:
    """``json.dumps(history)``, encoding only the rows added since the last call: a run
    checkpoints every few iterations, and re-encoding the whole history each time cost ~5 ms
    per checkpoint after 600 iterations of the base case. Rows already written never change."""

    def __init__(self):
        self._rows: list[str] = []

    def __call__(self, history: list[dict]) -> str:
        if len(history) < len(self._rows):
            self._rows = []
        self._rows += [json.dumps(row) for row in history[len(self._rows):]]
        return "[" + ", ".join(self._rows) + "]"  # json.dumps' own list separator: the same text


def save_checkpoint(directory: Path, iteration: int, next_chi: np.ndarray, positions: np.ndarray,
                    history: list[dict] | str, elapsed: float, solver_states: list[dict | None] | None = None,
                    law_elongation: np.ndarray | None = None, optimizer_state: dict | None = None,
                    final: dict | None = None) -> None:
    """State after design iteration ``iteration``: the next design to evaluate, the equilibria
    to warm-start from (``positions``: ``(L, N, dim)`` mm, one per load case), the history so
    far (rows, or their JSON from ``HistoryJson``), the seconds the run has taken, per load
    case the engine's ``solver_state`` (arrays stored as ``solver_L_NAME``), and the largest
    bond elongations so far (``optim.linearity.ElongationTracker.state``), and the update rule's
    state (``optim.design.Updater.state``: arrays named updater_* and mma_*).

    ``final``: when the design iterations are over (converged, or at their cap), the last
    design evaluated, so that a resume can finish the run (0-1 design, final dumps) without
    evaluating it again: ``chi`` (N,), per load case ``elongation`` (L, M) mm, ``residual``
    (L,) kN, ``iterations`` (L,), ``small_displacement`` (L,), and ``step``, a dict of c,
    c_cases, objective, constraints, converged and cycle_since (stored as JSON)."""
    encoded = history if isinstance(history, str) else json.dumps(history)
    extra = {f"solver_{l}_{name}": value for l, state in enumerate(solver_states or []) if state
             for name, value in state.items()}
    if law_elongation is not None:
        extra["law_elongation"] = law_elongation
    extra.update(optimizer_state or {})
    if final is not None:
        extra.update({f"final_{k}": (json.dumps(v) if k == "step" else v) for k, v in final.items()})
    with replacing(Path(directory) / CHECKPOINT, suffix=".npz") as tmp:
        np.savez(tmp, iteration=iteration, next_chi=next_chi, positions=positions, elapsed=elapsed,
                 history=encoded, **extra)


def load_checkpoint(directory: Path, layout: Layout | None = None) -> dict[str, Any]:
    """The state ``save_checkpoint`` wrote, checked whole (and against the case's ``layout``
    when given): raises ``CheckpointError`` saying what is wrong."""
    path = Path(directory) / CHECKPOINT
    data = _arrays(path)
    try:
        return _state(data, layout)
    except CheckpointError as err:
        raise CheckpointError(f"{path} is truncated or corrupt ({err}): start again with --overwrite") from None


def checkpoint_iteration(directory: Path) -> int | None:
    """The design iteration ``directory``'s checkpoint holds, without reading the rest of it;
    None when there is none or it cannot be read (``load_checkpoint`` then says why)."""
    try:
        with np.load(Path(directory) / CHECKPOINT, allow_pickle=False) as data:
            return int(data["iteration"])
    except Exception:  # noqa: BLE001  no file, or a damaged one
        return None


def _arrays(path: Path) -> dict[str, np.ndarray]:
    """Every array of the file, read whole (a damaged byte fails the zip's CRC-32 as it is read)."""
    if not path.exists():
        raise CheckpointError(f"nothing to resume: {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as data:
            if not hasattr(data, "files"):
                raise ValueError("a single array, not an .npz archive")
            return {key: data[key] for key in data.files}
    # whatever a damaged file makes zipfile or numpy raise (BadZipFile, EOFError, ValueError, ...)
    except Exception as err:  # noqa: BLE001
        why = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
        raise CheckpointError(f"{path} is truncated or corrupt ({why}): start again with --overwrite") from None


def _state(data: dict[str, np.ndarray], layout: Layout | None) -> dict[str, Any]:
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise CheckpointError(f"no {', '.join(missing)} array")
    iteration = _number(data, "iteration", integer=True)
    elapsed = _number(data, "elapsed")
    if iteration < 0 or elapsed < 0:
        raise CheckpointError(f"iteration {iteration}, elapsed {elapsed} s: both must be >= 0")
    next_chi = _real(data, "next_chi", 1)
    positions = _real(data, "positions")
    if positions.ndim == 2:  # checkpoints of single-load runs before load cases existed hold (N, 2)
        positions = positions[None]
    if positions.ndim != 3:
        raise CheckpointError(f"positions has shape {positions.shape}, not (load cases, particles, axes)")
    cases = len(positions)
    if layout is not None:
        _shape(next_chi, "next_chi", (layout.chi,), "one per particle of the case")
        _shape(positions, "positions", (layout.cases, layout.particles, layout.dim), "the case's")
    history = _history(data, iteration)
    law_elongation = None
    if "law_elongation" in data:
        law_elongation = _real(data, "law_elongation", 1)
        _shape(law_elongation, "law_elongation", (2,), "the two maxima")
    optimizer_state = {}
    for key in (k for k in data if k.startswith(("updater_", "mma_"))):
        optimizer_state[key] = _real(data, key, integer=key == "mma_iteration")
        if key.startswith("mma_") and key != "mma_iteration":
            if layout is not None and layout.design is not None:
                _shape(optimizer_state[key], key, (layout.design,), "one per design particle")
            elif optimizer_state[key].ndim != 1 or len(optimizer_state[key]) > len(next_chi):
                raise CheckpointError(f"{key} has shape {optimizer_state[key].shape}, not one value per design "
                                      "particle")
    return {
        "iteration": iteration,
        "next_chi": next_chi,
        "positions": positions,
        "elapsed": elapsed,
        "history": history,
        "solver_states": _solver_states(data, cases, positions.shape[1:]),
        "law_elongation": law_elongation,
        "optimizer_state": optimizer_state,
        "final": _final(data, next_chi.shape, cases, layout),
    }


def _real(data: dict, key: str, ndim: int | None = None, integer: bool = False) -> np.ndarray:
    """``data[key]`` as numbers, all finite (of ``ndim`` dimensions when given)."""
    value = data[key]
    kinds = "iub" if integer else "iubf"
    if value.dtype.kind not in kinds:
        raise CheckpointError(f"{key} holds {value.dtype} values, not {'integers' if integer else 'numbers'}")
    if ndim is not None and value.ndim != ndim:
        raise CheckpointError(f"{key} has {value.ndim} dimension(s), not {ndim}")
    if not np.isfinite(value).all():
        raise CheckpointError(f"{key} holds {int((~np.isfinite(value)).sum())} value(s) that are not finite")
    return value.copy()


def _number(data: dict, key: str, integer: bool = False) -> int | float:
    value = _real(data, key, 0, integer)
    return int(value) if integer else float(value)


def _shape(value: np.ndarray, key: str, shape: tuple, what: str) -> None:
    if value.shape != tuple(shape):
        raise CheckpointError(f"{key} has shape {value.shape}, not {tuple(shape)} ({what})")


def _history(data: dict, iteration: int) -> list[dict]:
    text = data["history"]
    if text.dtype.kind != "U" or text.ndim != 0:
        raise CheckpointError(f"history is {text.dtype} of shape {text.shape}, not JSON text")
    try:
        rows = json.loads(str(text))
    except ValueError as err:
        raise CheckpointError(f"history is not JSON: {err}") from None
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise CheckpointError("history is not a list of rows")
    if len(rows) != iteration:
        raise CheckpointError(f"history holds {len(rows)} rows for design iteration {iteration}")
    if [r.get("iteration") for r in rows] != list(range(1, iteration + 1)):
        raise CheckpointError("history's rows are not design iterations 1, 2, ... in order")
    return rows


def _solver_states(data, cases: int, positions_shape: tuple) -> list[dict | None]:
    """Per load case, the arrays saved as ``solver_L_NAME`` (None for a load case without any,
    and for checkpoints written before engines had a state)."""
    states: list[dict | None] = [None] * cases
    for key in data:
        if key.startswith("solver_"):
            l, _, name = key[len("solver_"):].partition("_")
            if not l.isdigit() or int(l) >= cases or not name:
                raise CheckpointError(f"{key} names no load case of the {cases}")
            value = _real(data, key)
            if name == "positions":
                _shape(value, key, positions_shape, "as the positions")
            states[int(l)] = {**(states[int(l)] or {}), name: value}
    return states


def _final(data: dict, chi_shape: tuple, cases: int, layout: Layout | None) -> dict | None:
    """The last design evaluated, kept when the design iterations are over (``save_checkpoint``)."""
    keys = ("chi", "elongation", "residual", "iterations", "small_displacement", "step")
    present = [k for k in keys if f"final_{k}" in data]
    if not present:
        return None
    if len(present) != len(keys):
        raise CheckpointError(f"no {', '.join(f'final_{k}' for k in keys if k not in present)} array")
    out = {"chi": _real(data, "final_chi"), "elongation": _real(data, "final_elongation", 2),
           "residual": _real(data, "final_residual"), "iterations": _real(data, "final_iterations", integer=True),
           "small_displacement": _real(data, "final_small_displacement", integer=True)}
    _shape(out["chi"], "final_chi", chi_shape, "as next_chi")
    bonds = layout.bonds if layout else out["elongation"].shape[1]
    _shape(out["elongation"], "final_elongation", (cases, bonds), "one row per load case, one value per bond")
    for key in ("residual", "iterations", "small_displacement"):
        _shape(out[key], f"final_{key}", (cases,), "one per load case")
    text = data["final_step"]
    try:
        step = json.loads(str(text)) if text.dtype.kind == "U" and text.ndim == 0 else None
    except ValueError:
        step = None
    if not isinstance(step, dict) or not {"c", "c_cases", "objective", "constraints", "converged"} <= set(step):
        raise CheckpointError("final_step is not the JSON of the last design iteration")
    out["step"] = step
    return out
