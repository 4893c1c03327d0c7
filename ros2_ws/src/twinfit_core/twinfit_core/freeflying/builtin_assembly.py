"""The built-in default assembly: a bayonet (keyed shaft through a keyhole plate), made by code.

Static part ("keyhole plate"): a 75 x 40 x 8 mm plate, x in [-55, 20] mm, y in [-20, 20] mm,
z in [0, 8 mm], with a round hole of radius 6 mm on the z axis and a key slot 3 mm wide running
out to 8 mm along +x, through the whole thickness. The 55 mm on the -x side of the hole are the
handle the left gripper holds, far from the shaft and the right gripper.

Moving part ("bayonet shaft"): a shaft of radius 6 - c on the z axis with a lug (key) 3 - 2c
wide out to radius 8 - c at its lower end, z in [-c - 4 mm, -c], and a handle ("head") of radius
9 mm and height 48 mm above the plate, starting at z = 8 mm + c. ``c = CLEARANCE = 0.35 mm``.
Its mesh frame is the plate's when assembled up to a twist: assembled, the shaft is turned by
90 degrees about z (``q_start = Rz(pi/2)``) so the lug sits under the plate and cannot be pulled
out; to disassemble, turn it back to 0 (lug under the slot), then lift it straight out. The
goal is 35 mm up, untwisted. The clearance is ``c`` everywhere: radially in the hole, between
lug and plate bottom, between head and plate top, and around the lug in the slot.

Grasps for the 2F-85 (:func:`builtin_grasps`): TCP frame = z the approach direction (from the
gripper towards the part), y the direction the fingers close along, x = y cross z; each grasp
is the pose of the PART's mesh frame in the TCP frame (``T_tcp_part``) plus the width across
the grasp. With the cell's 2F-85 model (:mod:`twinfit_core.cell.geometry`: finger pads are
capsules of radius 11 mm reaching 5 mm beyond the TCP, i.e. 16 mm with the radius, palm 45 mm
behind the TCP) the grasps keep every gripper capsule at least the cell's 0.01 m safety margin
plus 5 mm away from the other part and from the other gripper along the whole disassembly:

- left (B1, the plate): approach along the plate's +x from the handle end, fingers closing
  across the plate's 40 mm width (y), TCP at x = -30 mm in the plate's mid-plane (z = 4 mm):
  the pads hold x in [-55, -25] mm (30 mm deep) and end (with their radius) at x = -14 mm; the
  palm is 20 mm beyond the plate's end;
- right (B2, the shaft): approach from above (the shaft's -z), fingers closing across the head's
  18 mm diameter along the shaft's x, TCP 15 mm below the head's top (z = 41.35 mm): the pads
  end 17.35 mm above the plate's top at the assembled pose and only rise from there.

``test_builtin_assembly.py`` checks these clearances along the disassembly with the grippers at
the planner's openings (:func:`twinfit_core.grasps.grip_opening`).

All lengths in metres. Meshes are lofts of star-shaped profiles (rings of points at the same
angles), so they are watertight without a boolean engine.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from twinfit_core import se3
from twinfit_core.freeflying.assembly import Assembly
from twinfit_core.freeflying.geometry.meshes import Part, part_from_arrays

FloatArray = NDArray[np.float64]

CLEARANCE = 0.35e-3
PLATE_HALF_WIDTH = 20e-3
PLATE_FRONT = 20e-3
"""Plate extent on the +x (key slot) side of the hole's axis."""
PLATE_HANDLE = 55e-3
"""Plate extent on the -x side of the hole's axis: the handle the left gripper holds."""
PLATE_THICKNESS = 8e-3
HOLE_RADIUS = 6e-3
SLOT_HALF_WIDTH = 1.5e-3
SLOT_RADIUS = 8e-3
LUG_HEIGHT = 4e-3
HEAD_RADIUS = 9e-3
HEAD_HEIGHT = 48e-3
LEFT_TCP_X = -30e-3
"""Left grasp: the TCP's x in the plate frame (on the handle, in the plate's mid-plane)."""
RIGHT_TCP_BELOW_TOP = 15e-3
"""Right grasp: the TCP this far below the head's top (on the shaft's axis)."""
TWIST = np.pi / 2
LIFT = 35e-3
SEGMENTS = 96

RadiusFn = Callable[[FloatArray], FloatArray]


def keyed_radius(core: float, key_half_width: float, key_radius: float) -> RadiusFn:
    """Radius of a circle of radius ``core`` with a key along +x, as a function of angle."""
    alpha = float(np.arcsin(key_half_width / core))
    beta = float(np.arctan2(key_half_width, key_radius))

    def r(theta: FloatArray) -> FloatArray:
        th = np.abs(np.angle(np.exp(1j * theta)))
        with np.errstate(divide="ignore"):
            side = key_half_width / np.sin(th)
        return np.where(th <= beta, key_radius / np.cos(th), np.where(th <= alpha, side, core))

    r.corners = (alpha, beta)  # type: ignore[attr-defined]
    return r


def circle_radius(radius: float) -> RadiusFn:
    def r(theta: FloatArray) -> FloatArray:
        return np.full(np.shape(theta), radius)

    r.corners = ()  # type: ignore[attr-defined]
    return r


def rectangle_radius(x_min: float, x_max: float, half_y: float) -> RadiusFn:
    """Radius of the rectangle ``[x_min, x_max] x [-half_y, half_y]`` (containing the origin)."""
    if not x_min < 0.0 < x_max or half_y <= 0.0:
        raise ValueError("the rectangle must contain the origin")

    def r(theta: FloatArray) -> FloatArray:
        c, s = np.cos(theta), np.sin(theta)
        with np.errstate(divide="ignore"):
            rx = np.where(c > 0, x_max / c, np.where(c < 0, x_min / c, np.inf))
            ry = np.where(s != 0, half_y / np.abs(s), np.inf)
        return np.minimum(rx, ry)

    r.corners = (float(np.arctan2(half_y, x_max)), float(np.arctan2(half_y, x_min)))  # type: ignore[attr-defined]
    return r


def _angles(*profiles: RadiusFn, segments: int = SEGMENTS) -> FloatArray:
    corners = [s * c for p in profiles for c in getattr(p, "corners", ()) for s in (1.0, -1.0)]
    base = np.linspace(-np.pi, np.pi, segments, endpoint=False)
    base = base[np.min(np.abs(np.angle(np.exp(1j * (base[:, None] - np.asarray(corners + [0.0])[None])))),
                       axis=1) > 0.25 * 2 * np.pi / segments] if corners else base
    return np.sort(np.concatenate([base, corners]))


def _ring(r: RadiusFn, theta: FloatArray, z: float) -> FloatArray:
    rad = r(theta)
    return np.stack([rad * np.cos(theta), rad * np.sin(theta), np.full_like(theta, z)], axis=1)


def _scaled(r: RadiusFn, f: float) -> RadiusFn:
    def rs(theta: FloatArray) -> FloatArray:
        return f * r(theta)

    return rs


def _blend(r0: RadiusFn, r1: RadiusFn, s: float) -> RadiusFn:
    def rb(theta: FloatArray) -> FloatArray:
        return (1.0 - s) * r0(theta) + s * r1(theta)

    return rb


def _refine_levels(levels: list[tuple[float, RadiusFn]], max_dz: float) -> list[tuple[float, RadiusFn]]:
    """Extra rings so that no wall triangle is taller than ``max_dz`` (compact triangles keep
    coal's bounding-volume tree tight)."""
    out = [levels[0]]
    for (z0, r0), (z1, r1) in zip(levels[:-1], levels[1:], strict=True):
        n = int(np.ceil(abs(z1 - z0) / max_dz))
        for k in range(1, n):
            out.append((z0 + (z1 - z0) * k / n, r0 if r0 is r1 else _blend(r0, r1, k / n)))
        out.append((z1, r1))
    return out


def loft(levels: list[tuple[float, RadiusFn]], theta: FloatArray,
         max_dz: float = 1e-3) -> tuple[FloatArray, NDArray[np.int64]]:
    """Closed solid through star-shaped rings ``(z, radius(theta))``, bottom to top, capped by
    concentric rings (no long fan triangles).

    Two consecutive levels at the same z make a flat step (its zero-area parts are removed when
    the part is validated)."""
    levels = _refine_levels(levels, max_dz)
    z_bot, r_bot = levels[0]
    z_top, r_top = levels[-1]
    caps = (0.25, 0.5, 0.75)
    levels = ([(z_bot, _scaled(r_bot, f)) for f in caps] + levels
              + [(z_top, _scaled(r_top, f)) for f in reversed(caps)])
    n = len(theta)
    rings = [_ring(r, theta, z) for z, r in levels]
    V = np.concatenate(rings + [np.array([[0.0, 0.0, z_bot], [0.0, 0.0, z_top]])])
    i = np.arange(n)
    j = (i + 1) % n
    faces = []
    for k in range(len(levels) - 1):
        a, b = k * n, (k + 1) * n
        faces += [np.stack([a + i, a + j, b + j], 1), np.stack([a + i, b + j, b + i], 1)]
    bottom, top = len(levels) * n, len(levels) * n + 1
    last = (len(levels) - 1) * n
    faces += [np.stack([np.full(n, bottom), j, i], 1), np.stack([np.full(n, top), last + i, last + j], 1)]
    return V, np.concatenate(faces).astype(np.int64)


def tube(outer: RadiusFn, inner: RadiusFn, z0: float, z1: float, theta: FloatArray,
         max_dz: float = 1e-3, radial: int = 6) -> tuple[FloatArray, NDArray[np.int64]]:
    """Prism between two star-shaped contours (a plate with a hole), z in [z0, z1]: a loop of
    rings inner-bottom -> outer-bottom -> outer-top -> inner-top -> inner-bottom."""
    nz = int(np.ceil((z1 - z0) / max_dz))
    loop: list[tuple[float, RadiusFn]] = []
    loop += [(z0, _blend(inner, outer, k / radial)) for k in range(radial)]          # bottom, outwards
    loop += [(z0 + (z1 - z0) * k / nz, outer) for k in range(nz)]                    # outer wall, up
    loop += [(z1, _blend(outer, inner, k / radial)) for k in range(radial)]          # top, inwards
    loop += [(z1 - (z1 - z0) * k / nz, inner) for k in range(nz)]                    # hole wall, down
    n = len(theta)
    V = np.concatenate([_ring(r, theta, z) for z, r in loop])
    i = np.arange(n)
    j = (i + 1) % n
    faces = []
    m = len(loop)
    for k in range(m):
        a, b = k * n, ((k + 1) % m) * n
        faces += [np.stack([a + j, b + j, a + i], 1), np.stack([b + j, b + i, a + i], 1)]  # outward
    return V, np.concatenate(faces).astype(np.int64)


def keyhole_plate(clearance: float = CLEARANCE) -> Part:
    del clearance  # the plate is the reference; the shaft is shrunk by the clearance
    outer = rectangle_radius(-PLATE_HANDLE, PLATE_FRONT, PLATE_HALF_WIDTH)
    inner = keyed_radius(HOLE_RADIUS, SLOT_HALF_WIDTH, SLOT_RADIUS)
    V, F = tube(outer, inner, 0.0, PLATE_THICKNESS, _angles(outer, inner))
    return part_from_arrays(V, F, name="keyhole_plate")


def bayonet_shaft(clearance: float = CLEARANCE) -> Part:
    c = clearance
    core = HOLE_RADIUS - c
    lug = keyed_radius(core, SLOT_HALF_WIDTH - c, SLOT_RADIUS - c)
    shaft = circle_radius(core)
    head = circle_radius(HEAD_RADIUS)
    z_lug0, z_lug1 = -c - LUG_HEIGHT, -c
    z_head0 = PLATE_THICKNESS + c
    levels = [(z_lug0, lug), (z_lug1, lug), (z_lug1, shaft), (z_head0, shaft), (z_head0, head),
              (z_head0 + HEAD_HEIGHT, head)]
    V, F = loft(levels, _angles(lug))
    return part_from_arrays(V, F, name="bayonet_shaft")


@dataclass(frozen=True)
class Grasp:
    """A 2F-85 grasp: the part's mesh frame in the TCP frame, and the opening it needs (m)."""

    part_in_tcp: FloatArray
    width: float
    arm: str


def head_top(clearance: float = CLEARANCE) -> float:
    """z (m) of the top of the shaft's head in its mesh frame."""
    return PLATE_THICKNESS + clearance + HEAD_HEIGHT


def builtin_grasps() -> dict[str, Grasp]:
    """``{"static": left-arm grasp of the plate, "moving": right-arm grasp of the shaft}``.

    See the module docstring: the plate from its handle end across its width, the shaft's head
    from above across its diameter."""
    # TCP axes expressed in the part frame (columns x, y, z of the TCP)
    tcp_plate = se3.make(np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),
                         [LEFT_TCP_X, 0.0, 0.5 * PLATE_THICKNESS])
    tcp_shaft = se3.make(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
                         [0.0, 0.0, head_top() - RIGHT_TCP_BELOW_TOP])
    return {
        "static": Grasp(se3.inverse(tcp_plate), width=2 * PLATE_HALF_WIDTH, arm="left"),
        "moving": Grasp(se3.inverse(tcp_shaft), width=2 * HEAD_RADIUS, arm="right"),
    }


def builtin_assembly(clearance: float = CLEARANCE) -> Assembly:
    """The bayonet: plate static at the world origin, shaft assembled twisted by 90 degrees."""
    static = keyhole_plate(clearance)
    moving = bayonet_shaft(clearance)
    assembled = se3.make(se3.rot_z(TWIST), np.zeros(3))
    goal = se3.make(np.eye(3), [0.0, 0.0, LIFT])
    grasps = builtin_grasps()
    return Assembly(
        name="bayonet", static=static, moving=moving, static_pose=np.eye(4), assembled_pose=assembled,
        goal_pose=goal, scale=1.0,
        metadata={"clearance": clearance, "units": "m", "grasps": grasps,
                  "description": "keyed shaft through a keyhole plate: twist 90 deg, then lift"})
