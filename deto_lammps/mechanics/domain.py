"""Design domains of any shape: which lattice sites lie inside boxes, circles, polygons, spheres
and closed triangle meshes, combined in order by union and difference. Coordinates in mm.

A site on a shape's boundary counts as inside (to 1e-9 D), so a box drawn along a row of
particles keeps that row. Meshes are read by trimesh (STL, OBJ); whether a point lies inside
one is its generalised winding number (the solid angle the mesh subtends at the point over
4 pi: 1 inside, 0 outside, for a closed mesh with consistent orientation), which needs no
spatial index and is exact for cavities.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from deto_lammps.errors import CaseError

WINDING_CHUNK = 2_000_000  # point-triangle pairs per block of the winding-number sum


def inside_polygon(points: np.ndarray, vertices: np.ndarray, tol: float) -> np.ndarray:
    """``(N,)`` bool: points ``(N, 2)`` inside the closed polygon ``(V, 2)`` or within ``tol`` of
    its edges (even-odd rule, so a self-intersecting outline alternates)."""
    x, y = points[:, 0:1], points[:, 1:2]
    a, b = vertices, np.roll(vertices, -1, axis=0)
    crosses = ((a[:, 1] > y) != (b[:, 1] > y))
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    inside = (np.count_nonzero(crosses & (x < x_at), axis=1) % 2) == 1
    edge = b - a
    length2 = np.einsum("ij,ij->i", edge, edge)
    t = np.clip(((x - a[:, 0]) * edge[:, 0] + (y - a[:, 1]) * edge[:, 1]) / length2, 0.0, 1.0)
    dist2 = (x - a[:, 0] - t * edge[:, 0]) ** 2 + (y - a[:, 1] - t * edge[:, 1]) ** 2
    return inside | (dist2.min(axis=1) <= tol**2)


def winding_numbers(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Generalised winding number of a triangle soup ``(T, 3, 3)`` at points ``(N, 3)``: the sum
    of the signed solid angles of its triangles (Van Oosterom and Strackee 1983) over 4 pi."""
    out = np.zeros(len(points))
    step = max(1, WINDING_CHUNK // max(len(triangles), 1))
    for lo in range(0, len(points), step):
        p = points[lo:lo + step, None, None, :]
        r = triangles[None, :, :, :] - p  # (n, T, 3, 3)
        length = np.linalg.norm(r, axis=-1)
        a, b, c = r[:, :, 0], r[:, :, 1], r[:, :, 2]
        la, lb, lc = length[:, :, 0], length[:, :, 1], length[:, :, 2]
        det = np.einsum("ntk,ntk->nt", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ntk,ntk->nt", a, b) * lc + np.einsum("ntk,ntk->nt", b, c) * la
               + np.einsum("ntk,ntk->nt", c, a) * lb)
        out[lo:lo + step] = 2.0 * np.arctan2(det, den).sum(axis=1) / (4 * np.pi)
    return out


def read_mesh(path: str | Path, key: str):
    """A closed triangle mesh (trimesh.Trimesh) from an STL or OBJ file; ``CaseError`` naming
    ``key`` when the file cannot be read or the mesh is not closed."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise CaseError(f"{key}.mesh = {str(path)!r}: no such file (a path relative to the case file)")
    try:
        mesh = trimesh.load_mesh(_mesh_bytes(path), file_type=path.suffix.lower().lstrip("."), process=True)
    except Exception as err:  # trimesh raises many kinds for unreadable files
        raise CaseError(f"{key}.mesh = {str(path)!r} cannot be read as a triangle mesh: {err}") from None
    if isinstance(mesh, trimesh.Scene):
        mesh = mesh.to_mesh() if hasattr(mesh, "to_mesh") else trimesh.util.concatenate(list(mesh.geometry.values()))
    if len(mesh.faces) == 0:
        raise CaseError(f"{key}.mesh = {str(path)!r} holds no triangles")
    if not mesh.is_watertight:
        edges = trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)
        raise CaseError(
            f"{key}.mesh = {str(path)!r} is not closed: {len(edges)} edge(s) belong to one triangle only (e.g. "
            f"at {np.round(mesh.vertices[mesh.edges_sorted[edges[0]]][0], 4).tolist() if len(edges) else '?'} mm), "
            "so it has no inside; close it (e.g. fill holes in a mesh editor) and export it again")
    return mesh


def _binary_stl(data: bytes) -> bool:
    """Whether ``data`` is a binary STL: an 80-byte header, a triangle count, 50 bytes a triangle."""
    return len(data) >= 84 and len(data) == 84 + 50 * int.from_bytes(data[80:84], "little")


def _mesh_bytes(path: Path) -> io.BytesIO:
    """The mesh file as UTF-8 for trimesh. A text mesh (ASCII STL, OBJ) that is not UTF-8, such
    as an STL whose 'solid' line holds a Latin-1 name, is read as Latin-1 (its numbers are ASCII
    either way): trimesh would otherwise guess the encoding with charset_normalizer, an optional
    dependency, and fail where it is not installed. A binary STL passes as it is."""
    data = path.read_bytes()
    if path.suffix.lower() == ".stl" and _binary_stl(data):
        return io.BytesIO(data)
    try:
        data.decode("utf-8")
    except UnicodeDecodeError:
        data = data.decode("latin-1").encode("utf-8")
    return io.BytesIO(data)


def inside_mesh(points: np.ndarray, mesh) -> np.ndarray:
    """``(N,)`` bool: points ``(N, 3)`` inside a closed mesh (winding number above 1/2; the sign
    of the faces' orientation does not matter)."""
    triangles = np.asarray(mesh.triangles, dtype=float)
    lo, hi = triangles.reshape(-1, 3).min(axis=0), triangles.reshape(-1, 3).max(axis=0)
    candidate = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1))
    out = np.zeros(len(points), dtype=bool)
    out[candidate] = np.abs(winding_numbers(points[candidate], triangles)) > 0.5
    return out


def inside_shape(points: np.ndarray, shape, diameter: float, key: str) -> np.ndarray:
    """``(N,)`` bool: points inside one ``[[geometry.domain]]`` entry (``setup.sections.DomainShape``)."""
    tol = 1e-9 * diameter
    if shape.box is not None:
        lo, hi = np.array(shape.box[0::2]), np.array(shape.box[1::2])
        return np.all((points >= lo - tol) & (points <= hi + tol), axis=1)
    if shape.circle is not None or shape.sphere is not None:
        *centre, radius = shape.circle if shape.circle is not None else shape.sphere
        return np.linalg.norm(points - np.array(centre), axis=1) <= radius + tol
    if shape.polygon is not None:
        return inside_polygon(points, np.array(shape.polygon, dtype=float), tol)
    return inside_mesh(points, read_mesh(shape.mesh, key))


def domain_mask(points: np.ndarray, shapes, diameter: float) -> np.ndarray:
    """``(N,)`` bool: the sites the domain keeps, its shapes applied in order (add: union; cut:
    difference). No shapes: every site."""
    if not shapes:
        return np.ones(len(points), dtype=bool)
    keep = np.zeros(len(points), dtype=bool) if not shapes[0].cut else np.ones(len(points), dtype=bool)
    for i, shape in enumerate(shapes):
        inside = inside_shape(points, shape, diameter, f"geometry.domain[{i}]")
        keep = keep & ~inside if shape.cut else keep | inside
    return keep
