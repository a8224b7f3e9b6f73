"""`multiscale run --dry-run`: what a scene will model, and what it will cost, without running.

Sizes are exact for the structured tube (cells, nodes, dofs) and estimates for the agents
(the paper's density scaled by (0.015 mm / radius)^3, and the bonds per agent measured on
seeded tissue at the default bond cutoff 1.5, scaled by (cutoff / 1.5)^3 -- the neighbours
within the cutoff sphere -- and capped at bonding every other agent). The agents' time grows
with the bonds (`BOND_SHARE` of it at the default cutoff) and their memory by
`BYTES_PER_BOND` for each bond beyond the default; the (x, r) bins add `BYTES_PER_BIN`. Times and memory come from the measured rates in `results/cost_model.json`
(written by `python -m multiscale.experiments.cost_model` from measured runs: times and
memory scale linearly with dofs and agents, as the benchmarks show) when it exists, otherwise
from `DEFAULT_RATES` below: rough budgets, stated as such in the output.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from ab_models import image_depth

from .geometry import expected_agents, geometry_from_scene
from .scene import needs_agents, needs_bins

#: the bond cutoff the measured bonds per agent belong to (the default)
RATES_CUTOFF = 1.5
#: share of the agents' time that scales with the bond count (force and virial loops)
BOND_SHARE = 0.5
#: bytes per bond beyond the measured ones: two int64 ends, rest length, CSR both ways
BYTES_PER_BOND = 48.0
#: bytes per (x, r) bin: FE and AB means (3 components) and counts, with temporaries
BYTES_PER_BIN = 200.0

# Rough budgets, used only until results/cost_model.json holds measured rates.
DEFAULT_RATES = {
    "source": "rough budgets (no results/cost_model.json yet)",
    "bonds_per_agent": 6.0,
    "fe_seconds_per_newton_per_dof": 1.5 / 64_000,
    "newton_iterations_per_step": 4.0,
    "ab_seconds_per_agent": 900.0 / 1.77e6,
    "bytes_per_agent": 8 * 2**30 / 1.77e6,
}


def _rates() -> dict:
    path = Path(__file__).resolve().parent.parent / "results" / "cost_model.json"
    rates = dict(DEFAULT_RATES)
    if path.exists():
        try:
            rates.update(json.loads(path.read_text()))
            rates["source"] = f"{path} ({rates.get('commit', '?')[:10]})"
        except ValueError:
            pass
    return rates


def fe_size(scene: dict) -> dict:
    m, g = scene["mesh"], scene["geometry"]
    if m["file"]:
        return {"cells": None, "nodes": None, "dofs": None, "mesh": m["file"]}
    nt = m["n_circumferential"] // 4 if g["sector"] == "quarter" else m["n_circumferential"]
    ring_nodes = nt + 1 if g["sector"] == "quarter" else nt
    cells = m["n_radial"] * nt * m["n_axial"]
    nodes = (m["n_radial"] + 1) * ring_nodes * (m["n_axial"] + 1)
    return {"cells": cells, "nodes": nodes, "dofs": 3 * nodes}


def expected_images(scene: dict, agents: int) -> int:
    """Mirror-image agents (``ab_models.symmetry``) the scene adds: the agents within the
    image depth of each symmetry plane (the quarter's y = 0 and z = 0, mirrored ends)."""
    g, a = scene["geometry"], scene["agents"]
    depth = image_depth(a["radius_mm"], a["bond_cutoff"])
    area = 0.0
    if g["sector"] == "quarter":
        area += 2 * (g["outer_radius_mm"] - g["inner_radius_mm"]) * g["length_mm"]
    if scene["coupling"]["mirror_ends"]:
        ring = math.pi * (g["outer_radius_mm"] ** 2 - g["inner_radius_mm"] ** 2)
        area += 2 * (ring / 4 if g["sector"] == "quarter" else ring)
    return int(round(agents / geometry_from_scene(scene).wall_volume() * area * depth))


def expected_bins(scene: dict) -> int:
    """(x, r) bins of the reference wall at edge analysis.bin_mm (0 without analysis)."""
    if not needs_bins(scene):
        return 0
    g, size = scene["geometry"], scene["analysis"]["bin_mm"]
    thickness = g["outer_radius_mm"] - g["inner_radius_mm"]
    return max(1, round(g["length_mm"] / size)) * max(1, round(thickness / size))


def estimate(scene: dict) -> dict:
    r = _rates()
    fe = fe_size(scene)
    with_agents = needs_agents(scene)
    agents = expected_agents(scene) if with_agents else 0
    images = expected_images(scene, agents) if with_agents else 0
    measured_bonds = r["bonds_per_agent"]
    bonds_per_agent = min(measured_bonds * (scene["agents"]["bond_cutoff"] / RATES_CUTOFF) ** 3,
                          0.5 * max(agents + images - 1, 0))
    bonds = int(agents * bonds_per_agent)
    bins = expected_bins(scene)
    items = scene["output"]["items"]
    steps = scene["loading"]["load_steps"]
    fe_s = None
    if fe["dofs"]:
        fe_s = fe["dofs"] * r["fe_seconds_per_newton_per_dof"] * r["newton_iterations_per_step"] * steps
    bond_factor = 1 - BOND_SHARE + BOND_SHARE * bonds_per_agent / measured_bonds
    ab_s = (agents + images) * r["ab_seconds_per_agent"] * bond_factor
    extra_bonds = max(bonds_per_agent - measured_bonds, 0.0) * (agents + images)
    mem = (r.get("base_bytes", 0.0) + (agents + images) * r["bytes_per_agent"]
           + extra_bonds * BYTES_PER_BOND + bins * BYTES_PER_BIN)
    return {"fe": fe, "agents": agents, "images": images, "bonds": bonds, "bins": bins,
            "load_steps": steps, "outputs": items, "fe_seconds": fe_s, "ab_seconds": ab_s,
            "memory_gib": mem / 2**30, "rates_from": r["source"]}


def describe(scene: dict) -> str:
    e = estimate(scene)
    g, fe = scene["geometry"], e["fe"]
    lines = [f"scene {scene.get('name')} ({scene.get('_source')})",
             f"  geometry   L {g['length_mm']} mm, Ri {g['inner_radius_mm']} mm, "
             f"Ro {g['outer_radius_mm']} mm, sector {g['sector']}",
             f"  FE         {fe['cells']} hex cells, {fe['nodes']} nodes, {fe['dofs']} dofs, "
             f"{e['load_steps']} load steps to {scene['loading']['pressure_kpa']} kPa, ends "
             f"{scene['loading']['ends']}",
             (f"  agents     ~{e['agents']:,} of radius {scene['agents']['radius_mm']} mm, "
              f"~{e['bonds']:,} bonds, seeding {scene['agents']['seeding']}"
              + (f", ~{e['images']:,} mirror images" if e["images"] else "")
              if e["agents"] else "  agents     none (output.items ask for the FE only)"),
             f"  outputs    {', '.join(e['outputs'])}",
             f"  estimate   FE ~{e['fe_seconds'] or 0:.0f} s, agents ~{e['ab_seconds']:.0f} s, "
             f"peak memory ~{e['memory_gib']:.2f} GiB (rates: {e['rates_from']})"]
    return "\n".join(lines)
