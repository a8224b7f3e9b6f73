"""ab_models: centre-based agent model of arterial tissue (paper §2.2) in Numba.

Units: mm, N, MPa. Public API: design §4b plus the tissue-level API (see docs/ab_models.md).
"""
from .errors import ABInputError, NumericalError
from .bonds import build_bonds
from .seeding import seed_poisson_disc, seed_per_cell, default_min_distance
from .interactions import interaction_forces, virial_stress, virial_pressure
from .forcefield import ForceField, characteristic_force
from .preparation import box_mirror_walls, relax_overlaps
from .symmetry import Images, image_depth, image_specs, make_mirrored_tissue, real_agents
from .tissue import Tissue, make_tissue, save_tissue, load_tissue, write_vtp
from .dynamics import (tissue_forces, tissue_virial_stress, equilibrate, follow_trajectory,
                       overdamped_relax, EquilibrationReport, TrajectoryReport)

__all__ = ["Images", "image_depth", "image_specs", "make_mirrored_tissue", "real_agents", "box_mirror_walls", "relax_overlaps", "ABInputError", "NumericalError", "seed_poisson_disc", "seed_per_cell", "default_min_distance", "build_bonds", "interaction_forces", "virial_stress",
           "virial_pressure", "ForceField", "characteristic_force", "Tissue", "make_tissue", "save_tissue",
           "load_tissue", "write_vtp", "tissue_forces", "tissue_virial_stress", "equilibrate",
           "follow_trajectory", "overdamped_relax", "EquilibrationReport", "TrajectoryReport"]
