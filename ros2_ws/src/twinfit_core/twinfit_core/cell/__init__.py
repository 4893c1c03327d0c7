"""The dual-arm cell: configuration (``config/cell.yaml``), cell-size bounds, geometry and URDF.

- :mod:`~twinfit_core.cell.config`: :class:`CellConfig`, :func:`load_cell_config`, :func:`default_cell_config`
- :mod:`~twinfit_core.cell.bounds`: :func:`cell_bounds` (C, C_min, SSD; rejects B < D), :func:`part_diameter`
- :mod:`~twinfit_core.cell.geometry`: the capsule model of the UR5e + Robotiq 2F-85 (one source of truth)
- :mod:`~twinfit_core.cell.urdf`: :func:`cell_urdf` / :func:`write_cell_urdf` (shipped as ``config/cell.urdf``)
"""

from twinfit_core.cell.bounds import UR5E_ARM_LENGTH, CellBounds, cell_bounds, part_diameter
from twinfit_core.cell.config import CellConfig, default_cell_config, load_cell_config

__all__ = ["UR5E_ARM_LENGTH", "CellBounds", "CellConfig", "cell_bounds", "default_cell_config",
           "load_cell_config", "part_diameter"]
