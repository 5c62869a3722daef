"""Which particles a selector of the case file picks: named points, faces, edges and corners,
points, boxes, circles and spheres. Coordinates in mm."""

from __future__ import annotations

import numpy as np

from deto_lammps.errors import CaseError
from deto_lammps.mechanics.lattice import ROW_PITCH, Lattice
from deto_lammps.setup.conditions import Selector, face_tokens


def named_points(lattice: Lattice) -> dict[str, tuple[float, float]]:
    w = lattice.width
    y0 = 0.5 * ROW_PITCH * lattice.diameter
    y1 = (lattice.nely - 0.5) * ROW_PITCH * lattice.diameter
    ym = 0.5 * (y0 + y1)
    return {
        "bottom-left": (0.0, y0),
        "bottom-middle": (w / 2, y0),
        "bottom-right": (w, y0),
        "top-left": (0.0, y1),
        "top-middle": (w / 2, y1),
        "top-right": (w, y1),
        "left-mid": (0.0, ym),
        "right-mid": (w, ym),
        "center": (w / 2, ym),
    }


def _outside_message(lattice: Lattice, key: str, what: str) -> str:
    x = lattice.positions
    spans = ", ".join(f"{c} in [{x[:, a].min():g}, {x[:, a].max():g}]" for a, c in enumerate(lattice.axes))
    return f"{key}.{what} selects no particle; the lattice spans {spans} mm"


def _face_particles(lattice: Lattice, name: str) -> np.ndarray:
    """The particles of a face, edge or corner name ('xmin', 'xmax-ymin', 'xmax-ymin-zmid')."""
    x = lattice.positions
    tol = 1e-9 * lattice.diameter
    keep = np.ones(len(x), dtype=bool)
    mids = []
    for token in face_tokens(name):
        a, side = "xyz".index(token[0]), token[1:]
        if side == "min":
            keep &= x[:, a] <= x[:, a].min() + lattice.face_depth[a] + tol
        elif side == "max":
            keep &= x[:, a] >= x[:, a].max() - lattice.face_depth[a] - tol
        else:
            mids.append(a)
    picked = np.flatnonzero(keep)
    if mids and len(picked):
        centre = 0.5 * (x[:, mids].min(axis=0) + x[:, mids].max(axis=0))
        distance = np.linalg.norm(x[picked][:, mids] - centre, axis=1)
        picked = picked[distance <= distance.min() + tol]
    return picked


def select_particles(lattice: Lattice, selector: Selector, key: str) -> np.ndarray:
    """Indices of the particles a selector picks. A point picks the nearest particle, or all
    particles tied for nearest (e.g. the two middle disks of an even row), so that symmetric
    cases stay symmetric. Raises ``CaseError`` for a selector that does not fit the lattice's
    dimension or picks nothing."""
    x = lattice.positions
    dim = lattice.dim
    problems = selector.dimension_problems(dim)
    if problems:
        raise CaseError("; ".join(f"{key}.{k}: {msg}" for k, msg in problems))
    if selector.circle is not None or selector.sphere is not None:
        *centre, radius = selector.circle if selector.circle is not None else selector.sphere
        picked = np.flatnonzero(np.linalg.norm(x - np.array(centre), axis=1) <= radius * (1 + 1e-9))
        if len(picked) == 0:
            what = "circle" if selector.circle is not None else "sphere"
            raise CaseError(_outside_message(lattice, key, f"{what} = {getattr(selector, what)}"))
        return picked
    if selector.box is not None:
        tol = 1e-9 * lattice.diameter
        lo, hi = np.array(selector.box[0::2]), np.array(selector.box[1::2])
        picked = np.flatnonzero(np.all((x >= lo - tol) & (x <= hi + tol), axis=1))
        if len(picked) == 0:
            raise CaseError(_outside_message(lattice, key, f"box = {selector.box}"))
        return picked
    if selector.select is not None and face_tokens(selector.select) is not None:
        return _face_particles(lattice, selector.select)
    if selector.select is not None:
        point = np.array(named_points(lattice)[selector.select])
    else:
        point = np.array(selector.at, dtype=float)
    # Named points on a corner or an edge: choose among the particles of that row or column.
    distance = np.linalg.norm(x - point, axis=1)
    if selector.select is not None and selector.select.startswith(("bottom", "top")):
        row_y = point[1]
        distance = np.where(np.isclose(x[:, 1], row_y), distance, np.inf)
    elif selector.select in ("left-mid", "right-mid", "center"):
        ym = point[1]
        nearest_row = x[np.argmin(np.abs(x[:, 1] - ym)), 1]
        distance = np.where(np.isclose(x[:, 1], nearest_row), np.abs(x[:, 0] - point[0]), np.inf)
    best = distance.min()
    return np.flatnonzero(distance <= best + 1e-9 * lattice.diameter)
