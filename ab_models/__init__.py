"""ab_models: centre-based agent model of arterial tissue (paper §2.2) in Numba.

Units: mm, N, MPa. Layers: force field (``ForceField``), neighbour list
(``NeighbourList``), force evaluation (``tissue_forces``), integrators (``fire_init`` /
``fire_step`` and the loops ``equilibrate``, ``follow_trajectory``). See docs/ab_models.md.
"""
from .errors import ABInputError, NumericalError
from .bonds import build_bonds
from .seeding import seed_poisson_disc, seed_per_cell, default_min_distance
from .interactions import interaction_forces, virial_stress, virial_pressure
from .forcefield import ForceField, characteristic_force
from .nlist import NeighbourList
from .forces import ForceStats, evaluate_forces, tissue_forces, tissue_virial_stress
from .fire import FireParameters, FireState, fire_init, fire_step
from .checkpoint import checkpoint_writer, load_checkpoint, load_state, save_state
from .preparation import box_mirror_walls, relax_overlaps
from .symmetry import Images, image_depth, image_specs, make_mirrored_tissue, real_agents
from .tissue import Tissue, make_tissue, save_tissue, load_tissue, write_vtp
from .dynamics import equilibrate, follow_trajectory, overdamped_relax, EquilibrationReport, TrajectoryReport

__all__ = ["ABInputError", "NumericalError", "build_bonds", "seed_poisson_disc", "seed_per_cell",
           "default_min_distance", "interaction_forces", "virial_stress", "virial_pressure", "ForceField",
           "characteristic_force", "NeighbourList", "ForceStats", "evaluate_forces", "tissue_forces",
           "tissue_virial_stress", "FireParameters", "FireState", "fire_init", "fire_step", "checkpoint_writer",
           "save_state", "load_state",
           "load_checkpoint", "box_mirror_walls", "relax_overlaps", "Images", "image_depth", "image_specs",
           "make_mirrored_tissue", "real_agents", "Tissue", "make_tissue", "save_tissue", "load_tissue",
           "write_vtp", "equilibrate", "follow_trajectory", "overdamped_relax", "EquilibrationReport",
           "TrajectoryReport"]
