"""The sections of a case file that act on particles: selectors, supports, loads, load cases and
passive regions. Coordinates in mm, forces in kN (which particles a selector picks:
``setup.selectors``)."""

from __future__ import annotations

import difflib
import itertools
import re
from typing import Annotated, Literal

from pydantic import Field, model_validator

from deto_lammps.setup.sections import Box, Circle, Name, Point, Section, Sphere, Vector

# The named points of a 2D (hex) lattice; both lattices also take the face names below.
NAMED_SELECTORS = (
    "bottom-left",
    "bottom-middle",
    "bottom-right",
    "top-left",
    "top-middle",
    "top-right",
    "left-mid",
    "right-mid",
    "center",
)
# Faces, edges and corners of the domain: up to one token per axis, joined by '-', each the
# axis and min, max or mid: 'xmin' (a face), 'xmax-ymin' (an edge), 'xmax-ymin-zmid' (the
# particles of that edge nearest the mid-plane z), 'xmid-ymax' (2D: the top particles nearest
# x = mid). min/max: the particles within a face depth of the extreme coordinate (D/2 along x,
# where rows start at D/2 or D; along y in fcc the offsets of the stacked layers); mid: those
# nearest the mid-plane of the domain.
FACE_PATTERN = r"^[xyz](min|max|mid)(-[xyz](min|max|mid)){0,2}$"


SELECTOR_KEYS = ("select", "at", "box", "circle", "sphere")
# every name select takes, for a guess at a misspelt one: the named points and the faces, edges
# and corners with their axes in order
_SIDES = [[f"{axis}{side}" for side in ("min", "max", "mid")] for axis in "xyz"]
SELECTOR_NAMES = (*NAMED_SELECTORS, *("-".join(tokens) for axes in ((0,), (1,), (2,), (0, 1), (0, 2), (1, 2), (0, 1, 2))
                                      for tokens in itertools.product(*(_SIDES[a] for a in axes))))


def face_tokens(name: str) -> list[str] | None:
    """'xmax-ymin' -> ['xmax', 'ymin']; None when ``name`` is not a face name."""
    if not re.fullmatch(FACE_PATTERN, name):
        return None
    tokens = name.split("-")
    return tokens if len({t[0] for t in tokens}) == len(tokens) else None


class Selector(Section):
    """Particles picked by name, by the particle nearest a point, by a box, a circle (2D) or a
    sphere (3D), in mm."""

    select: Annotated[
        str | None,
        Field(description="a named point of the 2D lattice (" + ", ".join(NAMED_SELECTORS) + ") or a face, edge or "
              "corner: 'xmin', 'xmax-ymin', 'xmax-ymin-zmid' (tokens axis + min|max|mid joined by '-')"),
    ] = None
    at: Annotated[Point | None, Field(description="[x, y] (2D) or [x, y, z] (3D) in mm: the nearest particle(s)")] = None
    box: Annotated[Box | None, Field(description="[xmin, xmax, ymin, ymax] (2D) or [xmin, xmax, ymin, ymax, zmin, "
                                     "zmax] (3D) in mm")] = None
    circle: Annotated[Circle | None, Field(description="[x, y, radius] in mm (2D): the particles whose centre lies "
                                           "within radius of (x, y)")] = None
    sphere: Annotated[Sphere | None, Field(description="[x, y, z, radius] in mm (3D): the particles whose centre "
                                           "lies within radius of (x, y, z)")] = None

    @model_validator(mode="after")
    def _exactly_one(self):
        given = [k for k in SELECTOR_KEYS if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                f"give exactly one of 'select', 'at', 'box', 'circle' or 'sphere' (got {given or 'none'}); "
                f"select is one of {', '.join(NAMED_SELECTORS)} or a face such as 'xmin' or 'xmax-ymin'"
            )
        if self.select is not None and self.select not in NAMED_SELECTORS and face_tokens(self.select) is None:
            guess = difflib.get_close_matches(self.select, SELECTOR_NAMES, n=1)
            raise ValueError(
                f"select = {self.select!r} is not a name{f' (did you mean {guess[0]!r}?)' if guess else ''}: use one "
                f"of {', '.join(NAMED_SELECTORS)} (2D), or a face, "
                "edge or corner such as 'xmin', 'xmax-ymin', 'xmax-ymin-zmid' (axis x, y or z + min, max or mid, "
                "each axis at most once, joined by '-')")
        if self.box is not None:
            if len(self.box) not in (4, 6):
                raise ValueError(f"box must be [xmin, xmax, ymin, ymax] (2D) or [xmin, xmax, ymin, ymax, zmin, zmax] "
                                 f"(3D), got {len(self.box)} numbers")
            if not all(self.box[2 * a] <= self.box[2 * a + 1] for a in range(len(self.box) // 2)):
                raise ValueError(f"box must be [xmin, xmax, ymin, ymax(, zmin, zmax)] with min <= max, got {self.box}")
        if self.circle is not None and not self.circle[2] > 0:
            raise ValueError(f"circle must be [x, y, radius] with radius > 0, got {self.circle}")
        if self.sphere is not None and not self.sphere[3] > 0:
            raise ValueError(f"sphere must be [x, y, z, radius] with radius > 0, got {self.sphere}")
        return self

    def dimension_problems(self, dim: int) -> list[tuple[str, str]]:
        """(key, message) for each part of this selector that does not fit a ``dim``-D lattice."""
        out = []
        lattice = "the hex lattice is 2D" if dim == 2 else "the fcc lattice is 3D"
        if self.at is not None and len(self.at) != dim:
            out.append(("at", f"{len(self.at)} coordinates, but {lattice}: give [{', '.join('xyz'[:dim])}]"))
        if self.box is not None and len(self.box) != 2 * dim:
            out.append(("box", f"{len(self.box)} numbers, but {lattice}: give [xmin, xmax, ymin, ymax"
                        + (", zmin, zmax]" if dim == 3 else "]")))
        if self.circle is not None and dim == 3:
            out.append(("circle", "a circle selects in 2D; in 3D use sphere = [x, y, z, radius]"))
        if self.sphere is not None and dim == 2:
            out.append(("sphere", "a sphere selects in 3D; in 2D use circle = [x, y, radius]"))
        if self.select is not None:
            if dim == 3 and self.select in NAMED_SELECTORS:
                out.append(("select", f"{self.select!r} names a point of the 2D lattice; in 3D use faces, edges or "
                            "corners such as 'xmin', 'xmax-ymin' or 'xmax-ymin-zmid'"))
            if dim == 2 and "z" in self.select and self.select not in NAMED_SELECTORS:
                out.append(("select", f"{self.select!r} names z, but {lattice}"))
        return out


class Support(Selector):
    fix: Annotated[
        str,
        Field(pattern=r"^(x|y|z|xy|xz|yz|xyz)$",
              description="fixed displacement components, in order: 'y' roller on a horizontal surface, 'xy' "
              "hinge (2D); in 3D any of x, y, z ('xyz' clamps, 'z' holds a layer in its plane)"),
    ]
    displacement: Annotated[
        Vector | None,
        Field(description="[ux, uy] (2D) or [ux, uy, uz] (3D) in mm imposed on the components this support "
              "holds (displacement control; magnitude 0 or 1e-12 D to 1e3 D); a component it does not hold must be 0"),
    ] = None

    @model_validator(mode="after")
    def _displaced_components_are_held(self):
        if self.displacement is not None:
            for c, value in zip("xyz", self.displacement):
                if value != 0 and c not in self.fix:
                    raise ValueError(
                        f"displacement {self.displacement}: the {c} component is {value:g} mm but fix = {self.fix!r} "
                        f"does not hold {c}; add {c} to fix or set it to 0")
        return self


class Load(Selector):
    force: Annotated[Vector, Field(description="total force [Fx, Fy] (2D) or [Fx, Fy, Fz] (3D) in kN, split evenly "
                                  "over the selected particles; its magnitude 1e-12 to 1e6 k0 D")]

    @model_validator(mode="after")
    def _nonzero(self):
        if not any(self.force):
            raise ValueError(f"force is {self.force}: a load must have a non-zero component")
        return self


class Spring(Selector):
    """A linear spring to ground on the selected particles along one axis: a mechanism's input
    or output spring (the workpiece it pushes, the actuator's own stiffness). It does not depend
    on the design; its energy 1/2 s u^2 counts in c and in the equilibrium."""

    direction: Annotated[Literal["x", "y", "z"], Field(description="the displacement component the spring resists")]
    stiffness: Annotated[float, Field(gt=0, allow_inf_nan=False,
                                      description="total stiffness in kN/mm, split evenly over the selected "
                                      "particles (springs in parallel)")]


class ImposedDisplacement(Section):
    """A displacement one load case imposes on a support of the case, instead of the support's own."""

    support: Annotated[int, Field(ge=0, description="index of the [[supports]] entry (0-based)")]
    displacement: Annotated[Vector, Field(description="[ux, uy] (2D) or [ux, uy, uz] (3D) in mm on the components "
                                         "that support holds")]


class LoadCase(Section):
    """One load case: its own dead loads (and support displacements), the supports of the case;
    c = sum_l weight_l c_l."""

    name: Annotated[Name, Field(description="names its history column c_NAME and its dump final.NAME.dump")]
    weight: Annotated[float, Field(ge=0, allow_inf_nan=False, description="weight w_l of c_l in c = sum w_l c_l")] = 1.0
    loads: Annotated[list[Load], Field(description="the load case's dead loads (may be empty under displacement control)")] = []
    displacements: Annotated[
        list[ImposedDisplacement],
        Field(description="support displacements of this load case, replacing those of the [[supports]] entries named"),
    ] = []


class Passive(Selector):
    """Particles that are not design variables: chi = 1 (solid) or chi_min (void) throughout."""

    value: Annotated[Literal["solid", "void"], Field(description="'solid': chi = 1; 'void': chi = optimizer.chi_min")]
