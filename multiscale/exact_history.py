"""An FE history made from the semi-analytic thick-walled tube instead of an FE solve.

Drives the agent model by the exact incompressible deformation of the tube (plane strain for
fixed ends, zero axial force for free ends) on a structured hex mesh, with the exact Cauchy
stress at the cell centres. This checks the agent side of the chain (seeding, coupling,
virial stress, binning) against an answer that no FE discretisation error touches.
"""
from __future__ import annotations

import json

import numpy as np

from coupling import FEHistory
from coupling.meshes import tube_hex_mesh
from fe_models.exact import through_wall_stress, tube_inflation_exact


def exact_tube_history(coefficients, length, inner_radius, outer_radius, pressure_mpa, ends,
                       n_radial=8, n_circumferential=64, n_axial=36, load_steps=5):
    """FEHistory (coupling.FEHistory) of the exact inflation, S = load_steps + 1 states;
    lengths mm, pressure MPa, its stress_cylindrical the exact through-wall stresses."""
    nodes, cells = tube_hex_mesh(length, inner_radius, outer_radius, n_radial,
                                 n_circumferential, n_axial)
    R = np.hypot(nodes[:, 1], nodes[:, 2])
    loads = np.linspace(0.0, 1.0, load_steps + 1)
    disp = np.zeros((len(loads), len(nodes), 3))
    inner, outer = np.empty(len(loads)), np.empty(len(loads))
    for s, f in enumerate(loads):
        ri, ro, lz = tube_inflation_exact(coefficients, inner_radius, outer_radius,
                                          f * pressure_mpa, ends) if f > 0 else (inner_radius, outer_radius, 1.0)
        r = np.sqrt(ri**2 + (R**2 - inner_radius**2) / lz)
        disp[s, :, 1] = nodes[:, 1] * (r / R - 1)
        disp[s, :, 2] = nodes[:, 2] * (r / R - 1)
        disp[s, :, 0] = (lz - 1) * (nodes[:, 0] - 0.5 * length)
        inner[s], outer[s] = ri, ro
    centre = (nodes + disp[-1])[cells].mean(axis=1)
    rc = np.hypot(centre[:, 1], centre[:, 2])
    # Cell centres of the faceted mesh sit slightly inside the exact annulus: clip.
    rc_clipped = np.clip(rc, inner[-1], outer[-1])
    st = through_wall_stress(coefficients, inner_radius, outer_radius, pressure_mpa, ends, rc_clipped)
    cyl = np.column_stack([st["circumferential"], st["radial"], st["axial"]])
    er = np.zeros_like(centre)
    er[:, 1], er[:, 2] = centre[:, 1] / rc, centre[:, 2] / rc
    et = np.zeros_like(centre)
    et[:, 1], et[:, 2] = -centre[:, 2] / rc, centre[:, 1] / rc
    ex = np.zeros_like(centre)
    ex[:, 0] = 1.0
    stress = (cyl[:, 0, None, None] * np.einsum("pi,pj->pij", et, et)
              + cyl[:, 1, None, None] * np.einsum("pi,pj->pij", er, er)
              + cyl[:, 2, None, None] * np.einsum("pi,pj->pij", ex, ex))
    material = {"model": "reduced_polynomial", "C_i0": [float(c) for c in coefficients],
                "D1": 0.0, "source": "exact incompressible tube"}
    return FEHistory(nodes=nodes, cells=cells.astype(np.int64), load=loads,
                     pressure_mpa=loads * pressure_mpa, displacement=disp,
                     inner_radius_mm=inner, outer_radius_mm=outer, stress=stress,
                     stress_cylindrical=cyl, centre_deformed=centre,
                     attrs={"units": "mm, N, MPa", "ends": ends, "sector": "full",
                            "pressure_mpa": pressure_mpa, "material": json.dumps(material),
                            "scene": "{}"}, package_version="exact")
