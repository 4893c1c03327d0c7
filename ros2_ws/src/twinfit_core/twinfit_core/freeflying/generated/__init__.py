"""Generated tight two-part assemblies with known solutions: the benchmark's broad suite.

Every family (:data:`FAMILIES`) builds a static and a moving part of largest extent
:data:`~.design.SIZE` from a seed (its dimensions and a random orientation of the whole
assembly), a clearance as a fraction of that size and a target face count (both parts together;
families whose fit needs finer polygons than that get them), and returns the :class:`Assembly`
the planner takes with a known collision-free path. Names hold all of it,
``FAMILY_cCLEARANCE_fFACES_sSEED`` (``peg-chamfer_c0.002_f2k_s3``), so
:func:`generated_assembly` rebuilds any instance from its name. :func:`suite` lists the
benchmark's instances.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from twinfit_core import se3
from twinfit_core.errors import InputError
from twinfit_core.freeflying.assembly import Assembly
from twinfit_core.freeflying.generated import channels, clip, round_parts, screw, slides, wires
from twinfit_core.freeflying.generated.design import SIZE, Design
from twinfit_core.freeflying.geometry.meshes import part_from_arrays

FloatArray = NDArray[np.float64]
Family = Callable[[np.random.Generator, float, float], Design]

FAMILIES: dict[str, Family] = {
    "peg": round_parts.peg,
    "peg-chamfer": round_parts.peg_chamfer,
    "keyed": round_parts.keyed,
    "bayonet": round_parts.bayonet,
    "rings": round_parts.rings,
    "dovetail": slides.dovetail,
    "tslot": slides.tslot,
    "channel-l": channels.channel_l,
    "channel-s": channels.channel_s,
    "screw": screw.screw,
    "clip": clip.clip,
    "wire-ring": wires.wire_ring,
    "hooks": wires.hooks,
    "linked": wires.linked,
}
CLEARANCES = (0.0005, 0.001, 0.002, 0.005, 0.01)
"""The suite's clearances, fractions of the part size."""
SUITE_VARIANTS = ((0.0005, 2000), (0.001, 500), (0.002, 2000), (0.005, 20_000), (0.01, 2000), (0.002, 100_000))
"""Per family: (clearance, target faces) of its instances; the i-th has seed i."""
_NAME = re.compile(r"^(?P<family>[a-z-]+)_c(?P<c>[0-9.]+(?:e-?[0-9]+)?)_f(?P<f>[0-9]+)(?P<k>k?)_s(?P<s>[0-9]+)$")
_PROBE_SPACING = 0.1 * SIZE


@dataclass(frozen=True, eq=False)
class GeneratedInstance:
    """A generated assembly with its known path (relative poses, assembled to goal)."""

    name: str
    family: str
    assembly: Assembly
    path: FloatArray
    clearance: float  # absolute: fraction x size
    faces: int  # both parts'


def instance_name(family: str, clearance: float, faces: int, seed: int) -> str:
    f = f"{faces // 1000}k" if faces >= 1000 and faces % 1000 == 0 else str(faces)
    return f"{family}_c{clearance:g}_f{f}_s{seed}"


def parse_name(name: str) -> tuple[str, float, int, int]:
    """``(family, clearance fraction, target faces, seed)`` of an instance name."""
    m = _NAME.match(name)
    if m is None or m["family"] not in FAMILIES:
        raise InputError(f"'{name}' is not a generated instance: expected FAMILY_cCLEARANCE_fFACES_sSEED "
                         f"with FAMILY one of {', '.join(FAMILIES)} (e.g. peg_c0.002_f2k_s0)")
    faces = int(m["f"]) * (1000 if m["k"] else 1)
    return m["family"], float(m["c"]), faces, int(m["s"])


def _random_rotation(rng: np.random.Generator) -> FloatArray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _faces(design: Design) -> int:
    return len(design.static[1]) + len(design.moving[1])


def _extent(design: Design, G: FloatArray) -> float:
    """Largest axis extent of either part once turned by ``G`` (the engine's part size)."""
    return max(float(np.ptp(V @ G.T, axis=0).max()) for V in (design.static[0], design.moving[0]))


def build(family: str, clearance: float, faces: int, seed: int, name: str | None = None) -> GeneratedInstance:
    """One instance; ``clearance`` may be negative (the parts then overlap by ``-clearance``
    along the known path: a check of the checks). Same arguments, same meshes."""
    if family not in FAMILIES:
        raise InputError(f"unknown generated family '{family}' (known: {', '.join(FAMILIES)})")
    if faces < 100:
        raise InputError(f"target faces must be at least 100, got {faces}")
    make = FAMILIES[family]
    G = _random_rotation(np.random.default_rng([seed, 1]))
    # the probe build gives the grid spacing for the target face count (faces go as 1 / spacing^2)
    # and the turned assembly's largest axis extent, which the final meshes are scaled to SIZE by
    probe = make(np.random.default_rng(seed), float(clearance) * SIZE, _PROBE_SPACING)
    spacing = _PROBE_SPACING * float(np.sqrt(_faces(probe) / faces))
    extent = _extent(probe, G)
    design = make(np.random.default_rng(seed), float(clearance) * extent, spacing * extent / SIZE)
    if abs(_faces(design) / faces - 1.0) > 0.3:  # one correction: coarse probes have a cell per feature
        spacing *= float(np.sqrt(_faces(design) / faces))
        design = make(np.random.default_rng(seed), float(clearance) * extent, spacing * extent / SIZE)
    s = SIZE / _extent(design, G)
    name = name or instance_name(family, clearance, faces, seed)
    static = part_from_arrays(s * design.static[0] @ G.T, design.static[1], f"{name}/static")
    moving = part_from_arrays(s * design.moving[0] @ G.T, design.moving[1], f"{name}/moving")
    Gh = se3.make(G, np.zeros(3))
    path = Gh @ design.path @ Gh.T
    path[:, :3, 3] *= s
    c = float(clearance) * extent * s
    assembly = Assembly(name=name, static=static, moving=moving, static_pose=np.eye(4), assembled_pose=path[0],
                        goal_pose=path[-1], scale=1.0,
                        metadata={"family": family, "clearance": c, "clearance_fraction": float(clearance),
                                  "seed": int(seed), "target_faces": int(faces), "units": "part sizes",
                                  "description": design.description})
    return GeneratedInstance(name, family, assembly, path, c, len(static.faces) + len(moving.faces))


def generated_assembly(name: str) -> GeneratedInstance:
    """The instance of a name (:func:`instance_name`)."""
    family, clearance, faces, seed = parse_name(name)
    return build(family, clearance, faces, seed, name=name)


def suite(families: list[str] | None = None, max_faces: int | None = None) -> list[str]:
    """The benchmark's instance names: every family at :data:`SUITE_VARIANTS`, listed round-robin
    over the families (a prefix of the list spreads over them)."""
    chosen = families if families else list(FAMILIES)
    unknown = [f for f in chosen if f not in FAMILIES]
    if unknown:
        raise InputError(f"unknown generated families {unknown} (known: {', '.join(FAMILIES)})")
    names = []
    for seed, (clearance, faces) in enumerate(SUITE_VARIANTS):
        if max_faces is not None and faces > max_faces:
            continue
        names += [instance_name(f, clearance, faces, seed) for f in chosen]
    return names


__all__ = ["CLEARANCES", "FAMILIES", "GeneratedInstance", "build", "generated_assembly", "instance_name",
           "parse_name", "suite"]
