"""What each selector of a case picks, as data and as short lines: the scene that ``deto check``
reports on stderr and draws (``io.pictures.plot_scene``) before anything is run.

``describe_selections(case, problem)`` returns one entry per support, per load of every load
case and per passive region, in that order. Every entry is a dict of the same shape, so that
other boundary conditions (symmetry planes, springs) can be appended as entries of their own
kind, built with ``selection_entry``; ``format_selections`` and ``plot_scene`` read only the
common keys (and the kind-specific ones of the kinds they know). Positions in mm, forces in kN.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from deto_lammps.setup.model import load_key
from deto_lammps.setup.selectors import select_particles

if TYPE_CHECKING:
    from deto_lammps.mechanics.lattice import Lattice
    from deto_lammps.setup.case import Case
    from deto_lammps.setup.problem import Problem

FEW = 6
"""Up to this many particles an entry lists their positions; beyond, their bounding box."""


def round_mm(values, diameter: float) -> list[float]:
    """Coordinates (mm) rounded for reading: at least 4 significant digits and a resolution of
    0.01 D or finer (38.5381 -> 38.54, 0.4330 -> 0.433, 134.5 -> 134.5 for D = 1 mm)."""
    out = []
    for v in np.atleast_1d(np.asarray(values, dtype=float)).tolist():
        if v == 0 or not math.isfinite(v):
            out.append(float(v))
            continue
        digits = max(4, math.floor(math.log10(abs(v) / (0.01 * diameter))) + 1)
        out.append(float(f"{v:.{digits}g}"))
    return out


def _number(v: float) -> str:
    return f"{v + 0.0:.10g}"  # + 0.0: -0.0 reads 0


def _vector(values) -> str:
    return "[" + ", ".join(_number(v) for v in values) + "]"


def selection_entry(key: str, kind: str, label: str, lattice: Lattice, indices, **extra: Any) -> dict[str, Any]:
    """One entry of ``describe_selections``: the common keys computed from the picked particles
    (vectorised), plus the kind-specific ``extra`` keys. See ``describe_selections`` for the shape."""
    indices = np.asarray(indices, dtype=np.int64)
    x = lattice.positions[indices]
    d = lattice.diameter
    entry: dict[str, Any] = {
        "key": key,
        "kind": kind,
        "label": label,
        "indices": indices,
        "count": len(indices),
        "positions": None,
        "bounds": None,
    }
    if len(indices):
        entry["bounds"] = (round_mm(x.min(axis=0), d), round_mm(x.max(axis=0), d))
        if len(indices) <= FEW:
            flat = round_mm(x.ravel(), d)
            entry["positions"] = [tuple(flat[i * lattice.dim:(i + 1) * lattice.dim]) for i in range(len(indices))]
    entry.update(extra)
    return entry


def _support_label(fix: str, displacement, by_case: dict[str, list[float]] | None) -> str:
    label = f"fix {fix}"
    if by_case:  # load cases impose their own: name those that move it
        moved = {name: v for name, v in by_case.items() if any(v)}
        label += (", displacement " + ", ".join(f"{_vector(v)} mm in {name}" for name, v in moved.items())
                  if moved else "")
    elif displacement is not None and any(displacement):
        label += f", displacement {_vector(displacement)} mm"
    return label


def describe_selections(case: Case, problem: Problem) -> list[dict[str, Any]]:
    """Which particles each support, load and passive region of ``case`` picks on the lattice of
    ``problem`` (``setup.problem.build_problem(case)``), one entry each, in the order supports,
    the loads of each load case, passive regions.

    Every entry is a dict with the common keys

    * ``key`` (str): the case-file key, 'supports[0]', 'loads[1]', 'load_cases[1].loads[0]',
      'passive[2]';
    * ``kind`` (str): 'support', 'load' or 'passive' (other kinds may be appended, e.g.
      'symmetry' or 'spring': build them with ``selection_entry``);
    * ``label`` (str): what the entry does, for the report line and the picture's legend:
      'fix xy', 'fix y, displacement [0, -0.5] mm', 'force [0, -1] kN', 'solid';
    * ``indices`` (``(n,)`` int array): the picked particles (0-based; atom ID = index + 1);
    * ``count`` (int): n;
    * ``positions``: their positions as tuples of mm, rounded (``round_mm``), when n <= ``FEW``,
      else None;
    * ``bounds``: (min per axis, max per axis) of their positions, lists of mm, rounded;

    and kind-specific ones:

    * support: ``fix`` ('xy', ...), ``displacement`` (the support's own, list of mm or None) and
      ``displacements`` ({load case name: displacement} when load cases impose displacements
      of their own on it, else None);
    * load: ``force`` (the total, list of kN), ``force_each`` (the share of each picked particle),
      ``load_case`` (its name) and ``load_case_index``;
    * passive: ``value`` ('solid' or 'void');
    * spring: ``direction`` and ``stiffness`` (kN/mm, the total), after the passive regions;
    * output: ``direction``, the particles of a displacement objective (key 'objective'), last.
    """
    lattice = problem.lattice
    entries = []
    names = [lc.name for lc in case.load_case_list]
    for i, support in enumerate(case.supports):
        key = f"supports[{i}]"
        by_case = None
        if case.load_cases is not None:
            per_case = {name: case.support_displacements(l)[i] for l, name in enumerate(names)}
            if any(d != support.displacement for d in per_case.values()):
                by_case = {name: list(d or [0.0] * lattice.dim) for name, d in per_case.items()}
        own = list(support.displacement) if support.displacement is not None else None
        entries.append(selection_entry(key, "support", _support_label(support.fix, own, by_case), lattice,
                                       select_particles(lattice, support, key), fix=support.fix,
                                       displacement=own, displacements=by_case))
    for l, lc in enumerate(case.load_case_list):
        for i, load in enumerate(lc.loads):
            key = f"{load_key(case, l)}[{i}]"
            picked = select_particles(lattice, load, key)
            force = [float(v) for v in load.force]
            label = f"force {_vector(force)} kN" + (f", load case {lc.name}" if case.load_cases is not None else "")
            entries.append(selection_entry(key, "load", label, lattice, picked, force=force,
                                           force_each=[v / len(picked) for v in force], load_case=lc.name,
                                           load_case_index=l))
    for i, region in enumerate(case.passive):
        key = f"passive[{i}]"
        entries.append(selection_entry(key, "passive", region.value, lattice, select_particles(lattice, region, key),
                                       value=region.value))
    for i, spring in enumerate(case.springs):
        key = f"springs[{i}]"
        entries.append(selection_entry(key, "spring", f"spring {spring.stiffness:g} kN/mm along {spring.direction}",
                                       lattice, select_particles(lattice, spring, key), direction=spring.direction,
                                       stiffness=spring.stiffness))
    if case.objective.traits.reads_output:
        obj = case.objective
        entries.append(selection_entry("objective", "output", f"{obj.goal} the mean u{obj.direction}", lattice,
                                       select_particles(lattice, obj.selector, "objective"), direction=obj.direction))
    return entries


def format_selection(entry: dict[str, Any], axes: str = "xyz") -> str:
    """One entry as a line: '# supports[0] (fix xy): 1 particle at (0.5, 0.433) mm',
    '# passive[1] (solid): 40 particles in x [62.5, 72.5], y [36.37, 38.54] mm'. A load on
    several particles adds each one's share: '..., [0, -0.5] kN each'."""
    n = entry["count"]
    head = f"# {entry['key']} ({entry['label']}): {n} particle{'' if n == 1 else 's'}"
    if n == 0:
        return head
    if entry.get("positions") is not None:
        where = " at " + ", ".join("(" + ", ".join(_number(v) for v in p) + ")" for p in entry["positions"]) + " mm"
    else:
        lo, hi = entry["bounds"]
        where = " in " + ", ".join(f"{c} [{_number(a)}, {_number(b)}]" for c, a, b in zip(axes, lo, hi)) + " mm"
    if entry.get("kind") == "load" and n > 1:
        where += f", {_vector(round_mm(entry['force_each'], 1e-2))} kN each"
    return head + where


def format_selections(entries: list[dict[str, Any]], axes: str = "xyz") -> list[str]:
    """The lines of ``deto check``'s report, one per entry (``format_selection``)."""
    return [format_selection(e, axes) for e in entries]


def folding_lines(problem: Problem) -> list[str]:
    """``deto check``'s lines on the part of the whole a half model models (none for a whole model)."""
    if problem.symmetry is None:
        return []
    half = problem.lattice
    return [f"# modelled: {half.n_particles} particles, {half.n_bonds} bonds ({half.n_regular_bonds} between two "
            f"particles, {half.n_bonds - half.n_regular_bonds} to their own mirror image), 1/{problem.factor} of the "
            "whole; every report is of the whole"]


def plane_entries(problem: Problem) -> list[dict[str, Any]]:
    """One entry of kind 'symmetry' per plane of a half model, on the whole's lattice: the
    particles on the plane, held along its normal (``axis``, ``plane`` mm); none for a whole model."""
    if problem.symmetry is None:
        return []
    half, whole = problem.lattice, problem.reported.lattice
    entries = []
    for i, (axis, c) in enumerate(problem.symmetry.planes):
        on_plane = problem.symmetry.in_whole[abs(half.positions[:, axis] - c) <= 1e-9 * half.diameter]
        entries.append(selection_entry(f"symmetry[{i}]", "symmetry", f"{'xyz'[axis]} = {c:.10g}, held along "
                                       f"{'xyz'[axis]}", whole, on_plane, axis=axis, plane=c))
    return entries


def folding_note(problem: Problem) -> str:
    """The run's first line's note on a half model, ' (modelled: N, 1/2 by symmetry)' ('' for a whole model)."""
    if problem.symmetry is None:
        return ""
    return f" (modelled: {problem.lattice.n_particles}, 1/{problem.factor} by symmetry)"
