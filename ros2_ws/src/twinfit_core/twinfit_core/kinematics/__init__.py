"""Robot kinematics of twinfit: UR5e forward kinematics and batched closed-form IK.

See :mod:`twinfit_core.kinematics.ur5e` for the model, the frame conventions (DH frame 0 = URDF
``<prefix>base``, DH frame 6 = ``<prefix>tool0``) and the fixed branch numbering.
"""

from twinfit_core.kinematics.ur5e import (
    BRANCH_COUNT,
    ELBOW_LABELS,
    JOINT_NAMES,
    SHOULDER_LABELS,
    T_BASE_LINK_BASE,
    T_TOOL0_FLANGE_LINK,
    UR5E,
    UR5E_LIMITS,
    WRIST_LABELS,
    JointLimits,
    URParams,
    branch_index,
    branch_label,
    branch_of,
    branch_parts,
    closest_representation,
    expand_representations,
    fk,
    fk_frames,
    ik,
    joint_names,
    within_limits,
)

__all__ = [
    "BRANCH_COUNT", "ELBOW_LABELS", "JOINT_NAMES", "SHOULDER_LABELS", "T_BASE_LINK_BASE",
    "T_TOOL0_FLANGE_LINK", "UR5E", "UR5E_LIMITS", "WRIST_LABELS", "JointLimits", "URParams",
    "branch_index", "branch_label", "branch_of", "branch_parts", "closest_representation",
    "expand_representations", "fk", "fk_frames", "ik", "joint_names", "within_limits",
]
