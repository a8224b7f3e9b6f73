"""Coupling of a hexahedral FE displacement history to an agent-based tissue.

Locate agents in FE hex cells (Newton inversion of the trilinear map), assemble the
trilinear interpolation operator W (agents × FE nodes), read the FE history file and drive
the agents along their interpolated trajectories (paper §2.3). Never imports fe_models.
"""
from .errors import CouplingError
from .drive import DriveReport, drive_tissue, held_agents
from .fe_history import FEHistory, read_fe_history, write_fe_history
from .interpolation import (TrilinearInterpolation, apply_operator, build_interpolation,
                            interpolation_operator)
from .locate import CellLocator, locate, require_inside

__version__ = "0.1.0"

__all__ = [
    "CouplingError",
    "CellLocator",
    "locate",
    "require_inside",
    "interpolation_operator",
    "build_interpolation",
    "apply_operator",
    "TrilinearInterpolation",
    "FEHistory",
    "read_fe_history",
    "write_fe_history",
    "drive_tissue",
    "held_agents",
    "DriveReport",
]
