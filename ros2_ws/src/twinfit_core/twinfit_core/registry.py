"""The assembly registry: named two-part assemblies from ``config/assemblies.yaml``.

An entry names either the built-in assembly (``builtin: true``), a folder of the tight-assemblies
dataset (``dataset: CATEGORY/NAME``, relative to the datasets root) or two mesh files
(``static_mesh``/``moving_mesh``). Each may give a ``scale`` (mesh units -> metres), the three poses
of the method (``static_pose``, ``assembled_pose``, ``goal_pose``) and the two grasps
(``left_grasp``: B1 in the left TCP frame; ``right_grasp``: B2 in the right TCP frame).

The registry file is the one list of the dataset's assemblies and their scales
(:mod:`twinfit_core.datasets` reads them for the code below the registry).

A pose is written as six numbers ``[x, y, z, a, b, c]`` (the dataset form: R = Rx(c) Ry(b) Rz(a),
radians), seven numbers ``[x, y, z, qx, qy, qz, qw]``, or a mapping ``{xyz: [...], quat: [...]}`` /
``{xyz: [...], euler_zyx: [...]}``.

Mesh files are accepted only inside the configured ``allowed_mesh_dirs`` (after resolving symlinks,
so neither ``..`` nor a link leads outside). Every field is validated
(:mod:`twinfit_core.registry_checks`); a bad one raises :class:`~twinfit_core.errors.InputError`
naming the field.

``mesh_limits:`` (top level; ``max_file_mb``, ``max_vertices``, ``max_faces``, ``max_field_mb``, see
:class:`~twinfit_core.freeflying.geometry.meshes.MeshLimits`) bounds what every entry's and every
request's meshes may cost; a mesh beyond a limit is refused with its numbers before the work it bounds.

``relative_path: FILE`` (a path file of :func:`twinfit_core.freeflying.read_path`, in the assembly
direction: disassembled goal -> assembled) gives a checked relative path, so planning skips the
free-flying planner; a request that changes the poses or the scale does not use it. Its steps are
checked against the path-wise IK's bounds (:mod:`twinfit_core.path_import`); ``densify: true``
re-interpolates it to them first.

Usage::

    registry = load_registry("config/assemblies.yaml")
    entry = registry.get("builtin")
    custom = registry.request(static_mesh="/data/meshes/a.obj", moving_mesh="/data/meshes/b.obj")
    assembly = build_assembly(entry)          # a freeflying.assembly.Assembly
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from twinfit_core import datasets
from twinfit_core.errors import InputError
from twinfit_core.registry_checks import check_mesh_path, check_scale, check_transform, parse_pose

if TYPE_CHECKING:
    from twinfit_core.freeflying.geometry.meshes import MeshLimits

FloatArray = NDArray[np.float64]

POSE_FIELDS = ("static_pose", "assembled_pose", "goal_pose")
GRASP_FIELDS = ("left_grasp", "right_grasp")
_ENTRY_KEYS = frozenset(
    {"builtin", "dataset", "static_mesh", "moving_mesh", "scale", "description", "relative_path", "densify",
     *POSE_FIELDS, *GRASP_FIELDS}
)
_NAME_CHARS = frozenset("abcdefghijklmnopqrstuvwxyz0123456789_-.")


@dataclass(frozen=True)
class AssemblyEntry:
    """One assembly of the registry (or of a request), validated.

    ``kind`` is ``"builtin"``, ``"dataset"`` (``dataset_dir`` holds ``0.obj``, ``1.obj`` and
    ``properties.json``) or ``"meshes"`` (``static_mesh``/``moving_mesh``). Poses and grasps are
    (4, 4) rigid transforms or ``None`` (= the assembly's own / the planner's automatic choice).
    """

    name: str
    kind: str
    scale: float | None = None
    dataset_dir: Path | None = None
    static_mesh: Path | None = None
    moving_mesh: Path | None = None
    static_pose: FloatArray | None = None
    assembled_pose: FloatArray | None = None
    goal_pose: FloatArray | None = None
    left_grasp: FloatArray | None = None
    right_grasp: FloatArray | None = None
    relative_path_file: Path | None = None
    densify: bool = False  # re-interpolate the relative path to the path-wise IK's step bounds
    description: str = ""
    available: bool = True
    unavailable_reason: str = ""
    mesh_limits: MeshLimits | None = None  # None: the defaults (DEFAULT_MESH_LIMITS)

    def cache_key(self) -> tuple[Any, ...]:
        """A hashable key of everything that changes the preprocessed meshes and the path."""

        def arr(a: FloatArray | None) -> tuple[float, ...] | None:
            return None if a is None else tuple(np.round(a, 12).ravel().tolist())

        return (
            self.kind,
            self.name if self.kind == "builtin" else None,
            str(self.dataset_dir),
            str(self.static_mesh),
            str(self.moving_mesh),
            str(self.relative_path_file),
            self.densify,
            self.scale,
            arr(self.static_pose),
            arr(self.assembled_pose),
            arr(self.goal_pose),
        )


@dataclass(frozen=True)
class AssemblyRegistry:
    """Named assemblies plus the directories request meshes must lie in."""

    entries: Mapping[str, AssemblyEntry]
    allowed_mesh_dirs: tuple[Path, ...] = field(default_factory=tuple)
    datasets_root: Path | None = None
    mesh_limits: MeshLimits | None = None  # None: the defaults (DEFAULT_MESH_LIMITS)

    def names(self, available_only: bool = False) -> list[str]:
        return [n for n, e in self.entries.items() if e.available or not available_only]

    def get(self, name: str) -> AssemblyEntry:
        """The entry ``name``; InputError if it is unknown or its files are missing."""
        entry = self.entries.get(name)
        if entry is None:
            known = ", ".join(sorted(self.entries)) or "none"
            raise InputError(f"unknown assembly {name!r}; known assemblies: {known}")
        if not entry.available:
            raise InputError(f"assembly {name!r} is not available here: {entry.unavailable_reason}")
        return entry

    def check_mesh_path(self, path: str | os.PathLike[str], field_name: str = "mesh") -> Path:
        """``path`` resolved (symlinks followed); InputError unless it is a mesh file in an allowed dir."""
        return check_mesh_path(path, self.allowed_mesh_dirs, field_name)

    def request(
        self,
        name: str = "",
        static_mesh: str = "",
        moving_mesh: str = "",
        scale: float = 0.0,
        poses: Mapping[str, FloatArray] | None = None,
    ) -> AssemblyEntry:
        """Validate one request (an ``AssemblySpec``) and return the entry to plan.

        ``name`` alone picks a registry entry. Both mesh paths give a custom assembly (``name``, if
        also given, must then be a registry entry whose scale/poses/grasps are used as defaults, or a
        new name). ``scale`` 0 keeps the default; ``poses`` (any of :data:`POSE_FIELDS`) replace the
        entry's.
        """
        name = (name or "").strip()
        static_mesh = (static_mesh or "").strip()
        moving_mesh = (moving_mesh or "").strip()
        if bool(static_mesh) != bool(moving_mesh):
            raise InputError("give both assembly.static_mesh and assembly.moving_mesh, or neither")
        if not static_mesh and not name:
            raise InputError("assembly: give a registry name (e.g. 'builtin') or both mesh paths")
        if static_mesh:
            base = self.entries.get(name) if name else None
            entry = AssemblyEntry(
                name=name or f"custom-{Path(moving_mesh).stem}",
                kind="meshes",
                static_mesh=self.check_mesh_path(static_mesh, "assembly.static_mesh"),
                moving_mesh=self.check_mesh_path(moving_mesh, "assembly.moving_mesh"),
                scale=base.scale if base is not None else None,
                left_grasp=base.left_grasp if base is not None else None,
                right_grasp=base.right_grasp if base is not None else None,
                description="meshes given in the request",
                mesh_limits=self.mesh_limits,
            )
        else:
            entry = self.get(name)
        if scale:
            entry = replace(entry, scale=check_scale(scale, "assembly.scale"), relative_path_file=None)
        if poses:  # a stored path belongs to the registry's poses and scale
            entry = replace(entry, relative_path_file=None)
        for key, value in (poses or {}).items():
            if key not in POSE_FIELDS:
                raise InputError(f"assembly: unknown pose {key!r}; expected one of {', '.join(POSE_FIELDS)}")
            entry = replace(entry, **{key: check_transform(value, f"assembly.{key}")})
        return entry


# --------------------------------------------------------------------------------------------- loading


def _expand(text: str, base_dir: Path, datasets_root: Path | None) -> Path | None:
    if "${TWINFIT_DATASETS}" in text:
        if datasets_root is None:
            return None
        text = text.replace("${TWINFIT_DATASETS}", str(datasets_root))
    path = Path(os.path.expandvars(text)).expanduser()
    return path if path.is_absolute() else base_dir / path


def parse_registry(
    data: Mapping[str, Any],
    base_dir: Path | str = ".",
    datasets_root: Path | None = None,
    extra_mesh_dirs: Sequence[str | os.PathLike[str]] = (),
) -> AssemblyRegistry:
    """Validate the YAML document ``data`` (see the module docstring) into a registry.

    Relative paths are relative to ``base_dir``; ``${TWINFIT_DATASETS}`` is the datasets root.
    """
    if not isinstance(data, Mapping):
        raise InputError("assemblies.yaml: the document must be a mapping with an 'assemblies' key")
    unknown = set(data) - {"allowed_mesh_dirs", "assemblies", "mesh_limits"}
    if unknown:
        raise InputError(f"assemblies.yaml: unknown keys {sorted(unknown)}")
    base = Path(base_dir)
    root = datasets_root if datasets_root is not None else datasets.datasets_root()
    dirs_raw = data.get("allowed_mesh_dirs") or []
    if not isinstance(dirs_raw, list) or not all(isinstance(d, str) for d in dirs_raw):
        raise InputError("assemblies.yaml: allowed_mesh_dirs must be a list of directory paths")
    allowed = [p for p in (_expand(d, base, root) for d in dirs_raw) if p is not None]
    allowed += [Path(d).expanduser() for d in extra_mesh_dirs]
    raw_entries = data.get("assemblies")
    if not isinstance(raw_entries, Mapping) or not raw_entries:
        raise InputError("assemblies.yaml: 'assemblies' must map names to entries")
    entries: dict[str, AssemblyEntry] = {}
    limits = None
    if data.get("mesh_limits") is not None:
        from twinfit_core.freeflying.geometry.meshes import MeshLimits

        limits = MeshLimits.from_mapping(data["mesh_limits"], "assemblies.yaml: mesh_limits")
    for name, raw in raw_entries.items():
        entries[str(name)] = replace(_parse_entry(str(name), raw, base, root, tuple(allowed)), mesh_limits=limits)
    return AssemblyRegistry(entries=entries, allowed_mesh_dirs=tuple(allowed), datasets_root=root,
                            mesh_limits=limits)


def _parse_entry(
    name: str, raw: Any, base: Path, root: Path | None, allowed: tuple[Path, ...]
) -> AssemblyEntry:
    where = f"assemblies.yaml: assembly {name!r}"
    if not name or set(name) - _NAME_CHARS:
        raise InputError(f"{where}: names use lower-case letters, digits, '_', '-' and '.' only")
    if not isinstance(raw, Mapping):
        raise InputError(f"{where}: must be a mapping")
    unknown = set(raw) - _ENTRY_KEYS
    if unknown:
        raise InputError(f"{where}: unknown keys {sorted(unknown)}; known: {sorted(_ENTRY_KEYS)}")
    sources = [k for k in ("builtin", "dataset", "static_mesh") if raw.get(k)]
    if len(sources) != 1 or bool(raw.get("static_mesh")) != bool(raw.get("moving_mesh")):
        raise InputError(f"{where}: give exactly one of builtin: true, dataset: DIR, or static_mesh+moving_mesh")
    fields: dict[str, Any] = {"name": name, "description": str(raw.get("description", ""))}
    if raw.get("relative_path") is not None:
        fields["relative_path_file"] = _path_file(raw["relative_path"], base, f"{where}: relative_path")
    if raw.get("densify") is not None:
        if not isinstance(raw["densify"], bool):
            raise InputError(f"{where}: densify must be true or false")
        if raw.get("relative_path") is None:
            raise InputError(f"{where}: densify applies to a relative_path; give one")
        fields["densify"] = raw["densify"]
    if raw.get("scale") is not None:
        fields["scale"] = check_scale(raw["scale"], f"{where}: scale")
    for key in (*POSE_FIELDS, *GRASP_FIELDS):
        if raw.get(key) is not None:
            fields[key] = parse_pose(raw[key], f"{where}: {key}")
    if raw.get("builtin"):
        if raw["builtin"] is not True:
            raise InputError(f"{where}: builtin must be true")
        return AssemblyEntry(kind="builtin", **fields)
    if raw.get("dataset"):
        if not isinstance(raw["dataset"], str):
            raise InputError(f"{where}: dataset must be a folder name like 'puzzle/az'")
        rel = Path(raw["dataset"])
        if rel.is_absolute() or ".." in rel.parts:
            raise InputError(f"{where}: dataset must be a folder below the datasets root, got {rel}")
        if root is None:
            return AssemblyEntry(
                kind="dataset",
                available=False,
                unavailable_reason="datasets root not found (set TWINFIT_DATASETS)",
                **fields,
            )
        folder = root / rel
        missing = [f for f in ("0.obj", "1.obj", "properties.json") if not (folder / f).is_file()]
        return AssemblyEntry(
            kind="dataset",
            dataset_dir=folder,
            available=not missing,
            unavailable_reason=f"{folder} lacks {', '.join(missing)}" if missing else "",
            **fields,
        )
    meshes = {}
    for key in ("static_mesh", "moving_mesh"):
        if not isinstance(raw[key], str):
            raise InputError(f"{where}: {key} must be a path")
        path = _expand(raw[key], base, root)
        if path is None:
            return AssemblyEntry(
                kind="meshes", available=False, unavailable_reason="datasets root not found", **fields
            )
        try:
            meshes[key] = check_mesh_path(path, allowed, f"{where}: {key}")
        except InputError as exc:
            return AssemblyEntry(kind="meshes", available=False, unavailable_reason=str(exc), **fields)
    return AssemblyEntry(kind="meshes", **meshes, **fields)


PATH_FILE_SUFFIXES = (".csv", ".npz", ".json", ".npy")
"""The path files :func:`twinfit_core.freeflying.read_path` reads (without importing the planner here)."""


def _path_file(value: Any, base: Path, field_name: str) -> Path:
    if not isinstance(value, str) or not value:
        raise InputError(f"{field_name} must be the path of a {', '.join(PATH_FILE_SUFFIXES)} path file")
    path = Path(os.path.expandvars(value)).expanduser()
    path = path if path.is_absolute() else base / path
    if path.suffix.lower() not in PATH_FILE_SUFFIXES:
        raise InputError(f"{field_name}: {path} is not a {', '.join(PATH_FILE_SUFFIXES)} path file")
    if not path.is_file():
        raise InputError(f"{field_name}: {path} does not exist")
    return path


def load_relative_path(entry: AssemblyEntry) -> FloatArray | None:
    """The entry's stored relative path (N, 4, 4), assembly direction (disassembled -> assembled)."""
    if entry.relative_path_file is None:
        return None
    from twinfit_core.freeflying import read_path

    poses, _meta = read_path(entry.relative_path_file)
    return np.asarray(poses, dtype=float)


def load_registry(
    path: str | os.PathLike[str],
    datasets_root: Path | None = None,
    extra_mesh_dirs: Sequence[str | os.PathLike[str]] = (),
) -> AssemblyRegistry:
    """Read and validate an ``assemblies.yaml``."""
    import yaml

    p = Path(path).expanduser()
    try:
        text = p.read_text()
    except OSError as exc:
        raise InputError(f"cannot read assembly registry {p}: {exc.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(f"{p}: not valid YAML ({str(exc).splitlines()[0]})") from None
    return parse_registry(data, p.parent, datasets_root, extra_mesh_dirs)


def builtin_registry() -> AssemblyRegistry:
    """A registry with only the built-in assembly and no mesh directories (the fallback)."""
    return AssemblyRegistry(entries={"builtin": AssemblyEntry(name="builtin", kind="builtin")})


# --------------------------------------------------------------------------------------------- building


def build_assembly(entry: AssemblyEntry) -> Any:
    """Load the entry's meshes into a :class:`twinfit_core.freeflying.assembly.Assembly`.

    Poses given by the entry replace those of the assembly; ``scale`` is applied to the meshes and
    the poses' translations of dataset/mesh entries (poses given in the registry are in metres).
    """
    from twinfit_core.freeflying import assembly as asm

    if not entry.available:
        raise InputError(f"assembly {entry.name!r} is not available here: {entry.unavailable_reason}")
    if entry.kind == "builtin":
        from twinfit_core.freeflying.builtin_assembly import builtin_assembly

        if entry.scale not in (None, 1.0):
            raise InputError("the built-in assembly is made in metres: its scale cannot be changed")
        result = builtin_assembly()
    elif entry.kind == "dataset":
        assert entry.dataset_dir is not None
        scale = entry.scale or datasets.DATASET_SCALES.get(entry.dataset_dir.name, datasets.DEFAULT_SCALE)
        result = asm.load_dataset_assembly(entry.dataset_dir, scale, limits=entry.mesh_limits)
    else:
        result = _load_mesh_pair(asm, entry)
    changes: dict[str, Any] = {"name": entry.name}
    for key in POSE_FIELDS:
        value = getattr(entry, key)
        if value is not None:
            changes[key] = value
    try:
        return replace(result, **changes)
    except TypeError:  # not a dataclass: set the attributes
        for key, value in changes.items():
            setattr(result, key, value)
        return result


def _load_mesh_pair(asm: Any, entry: AssemblyEntry) -> Any:
    from twinfit_core.freeflying import load_part

    scale = entry.scale if entry.scale else 1.0
    if entry.assembled_pose is None or entry.goal_pose is None:
        raise InputError("assembly: meshes given by path need assembled_pose and goal_pose (set use_poses)")
    static = load_part(entry.static_mesh, scale=scale, name=Path(str(entry.static_mesh)).stem,
                       limits=entry.mesh_limits)
    moving = load_part(entry.moving_mesh, scale=scale, name=Path(str(entry.moving_mesh)).stem,
                       limits=entry.mesh_limits)
    return asm.Assembly(
        name=entry.name,
        static=static,
        moving=moving,
        static_pose=entry.static_pose if entry.static_pose is not None else np.eye(4),
        assembled_pose=entry.assembled_pose,
        goal_pose=entry.goal_pose,
        scale=scale,
        metadata={"source": "request meshes"},
    )

