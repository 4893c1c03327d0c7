"""Free-flying tight motion planning of a moving part relative to a static part."""

from twinfit_core.freeflying.assembly import (
    DATASET_ASSEMBLIES,
    DATASET_SCALES,
    Assembly,
    check_assembled,
    datasets_root,
    load_dataset_assembly,
)
from twinfit_core.freeflying.auto import FreeFlyingResult, PlannerConfig, plan_free_flying
from twinfit_core.freeflying.builtin_assembly import Grasp, builtin_assembly, builtin_grasps
from twinfit_core.freeflying.geometry.engine import TightFitEngine
from twinfit_core.freeflying.geometry.meshes import MeshReport, Part, load_part, part_from_arrays
from twinfit_core.freeflying.paths import PathReport, read_path, validate_path, write_path
from twinfit_core.freeflying.postprocess import PostprocessConfig, PostprocessResult, postprocess_path

__all__ = [
    "DATASET_ASSEMBLIES",
    "DATASET_SCALES",
    "Assembly",
    "FreeFlyingResult",
    "Grasp",
    "MeshReport",
    "Part",
    "PathReport",
    "PlannerConfig",
    "PostprocessConfig",
    "PostprocessResult",
    "TightFitEngine",
    "builtin_assembly",
    "builtin_grasps",
    "check_assembled",
    "datasets_root",
    "load_dataset_assembly",
    "load_part",
    "part_from_arrays",
    "plan_free_flying",
    "postprocess_path",
    "read_path",
    "validate_path",
    "write_path",
]
