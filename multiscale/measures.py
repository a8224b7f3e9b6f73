"""What a run measures on the agents besides the binned stress: their virial stress, the FE
and AB surface radii (at the last or any load step), the per-step record the drive fills
(`StepRecorder`: radii, the agents' ParaView time series) and the agent files and pictures
made from them (`write_agents_vtp`, `write_step_outputs`)."""
from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import ab_models
import numpy as np
from ab_models import symmetry
from coupling.cylindrical import cylindrical_components
from coupling.layers import history_layers

from .atomic import atomic_path, write_json
from .binning import COMPONENTS
from .geometry import WallGeometry
from .render import render_agent_stress, render_fe_stress, shared_range
from .report import write_pvd, write_radii_csv, write_radii_plot


def agent_virial(scene: dict, geometry: WallGeometry, history, mirrored, field, nlist=None,
                 held=None) -> np.ndarray:
    """The real agents' virial stress (n_real,3,3) MPa in the mirrored tissue's state, with
    the volume per agent of analysis.stress_volume at the last step of ``history``. An agent
    on a symmetry plane is half inside the domain (a quarter on two planes): it counts so
    in the volume per agent (and, in `measure`, in the bin averages). ``nlist`` None builds
    a list of its own (the drive's list is left as it is). ``held``: the (lumen, ends) masks
    of the agents the final equilibration holds (`coupling.held_agents`); their
    `boundary_virial` is added."""
    volume = _virial_volume(scene, geometry, history, mirrored)
    sigma = ab_models.tissue_virial_stress(mirrored, field, volume=volume, nlist=nlist)[:mirrored.n_real]
    if held is not None:
        sigma += held_boundary_stress(scene, geometry, history, mirrored, field, held, nlist)
    return sigma


def _virial_volume(scene: dict, geometry: WallGeometry, history, mirrored):
    """The volume per agent (mm^3) of analysis.stress_volume: scalar for "tissue", None
    (each agent's sphere) for "sphere"."""
    if scene["analysis"]["stress_volume"] == "tissue":
        return geometry.deformed_wall_volume(history) / float(symmetry.agent_share(mirrored).sum())
    return None


def held_boundary_stress(scene: dict, geometry: WallGeometry, history, mirrored, field, held,
                         nlist=None) -> np.ndarray:
    """`boundary_virial` of the held agents (n_real,3,3) MPa in the mirrored tissue's state,
    with the forces of ``field`` and the volume per agent `agent_virial` uses."""
    volume = _virial_volume(scene, geometry, history, mirrored)
    forces = ab_models.tissue_forces(mirrored, field, nlist=nlist)
    v = volume if volume is not None else 4.0 / 3.0 * np.pi * mirrored.radius ** 3
    return boundary_virial(geometry, history, mirrored.positions, forces, held, v)[:mirrored.n_real]


def boundary_virial(geometry: WallGeometry, history, positions: np.ndarray, forces: np.ndarray, held,
                    volume) -> np.ndarray:
    """The stress (M,3,3) MPa that the pair virial leaves out at the held boundaries.

    A held agent i carries the reaction f_i = -(force of the tissue on it) (N) in its held
    components: the load the FE's lumen pressure (and the fixed ends) put on the wall. The
    pair virial of eq. 4 counts that load at the agent's centre x_i; the wall's stress
    integral is that of the loads where they act, on the surface: sum_i V sigma_i =
    sum_i x_s,i (x) f_i, with x_s,i the point of the deformed lumen surface (end plane) at the
    agent (`WallGeometry.lumen_offset`; for an end agent the end plane x = x_min or x_max). So
    each held agent gets sym((x_s,i - x_i) (x) f_i) / V_i, and the binned radial stress next to
    the lumen (axial stress next to the ends) is the wall's, not half of it. positions,
    forces (M,3); held = (lumen, ends) (M,) bool masks; volume: mm^3, scalar or (M,)."""
    lumen, ends = (np.asarray(m, bool) for m in held)
    f = np.zeros_like(forces)
    f[lumen] = -forces[lumen]
    lever = np.zeros_like(positions)
    lever[lumen] = geometry.lumen_offset(positions[lumen], history)
    end_only = ends & ~lumen
    deformed_x = history.nodes[:, 0] + history.displacement[-1][:, 0]
    x0, x1 = float(deformed_x.min()), float(deformed_x.max())
    x = positions[end_only, 0]
    f[end_only, 0] = -forces[end_only, 0]
    lever[end_only, 0] = np.where(x < 0.5 * (x0 + x1), x0, x1) - x
    outer = lever[:, :, None] * f[:, None, :]
    v = np.asarray(volume, float)
    v = v[:, None, None] if v.ndim else v
    return 0.5 * (outer + outer.transpose(0, 2, 1)) / v


def history_until(history, step: int):
    """The FE history cut after load step ``step`` (its last step is then ``step``: load,
    pressure, displacement and surface radii; the cell stresses stay the final ones)."""
    n = step + 1
    return replace(history, load=history.load[:n], pressure_mpa=history.pressure_mpa[:n],
                   displacement=history.displacement[:n], inner_radius_mm=history.inner_radius_mm[:n],
                   outer_radius_mm=history.outer_radius_mm[:n])


def surface_radii(scene: dict, geometry: WallGeometry, history, tissue, operator, step: int = -1) -> dict:
    """FE and AB lumen and outer radii (mm) at load step ``step`` (default the last) for the
    tissue as it is. An AB surface radius is the FE one plus the mean radial deviation of
    the AB surface agents (within one agent diameter of the surface in the reference state)
    from their FE-interpolated positions."""
    final_fe = tissue.reference + operator.apply(history.displacement[step])
    r_fe = np.hypot(final_fe[:, 1], final_fe[:, 2])
    r_ab = np.hypot(tissue.positions[:, 1], tissue.positions[:, 2])
    depth = 2 * scene["agents"]["radius_mm"]
    fe_inner = float(history.inner_radius_mm[step])
    fe_outer = float(history.outer_radius_mm[step])

    def ab_radius(fe_radius: float, layer: np.ndarray) -> float:
        if not layer.any():
            return float("nan")
        return float(fe_radius + np.mean(r_ab[layer] - r_fe[layer]))

    return {"fe_inner": fe_inner, "fe_outer": fe_outer,
            "ab_inner": ab_radius(fe_inner, geometry.near_lumen(tissue.reference, depth)),
            "ab_outer": ab_radius(fe_outer, geometry.near_outer(tissue.reference, depth))}


def interface_radii(history, tissue, operator, depth: float, step: int = -1) -> list[dict] | None:
    """FE and AB radii (mm) of each interface between wall layers at load step ``step``, or
    None for one layer. The FE radius is the history's deformed mean interface radius
    (``coupling.layers``); the AB one is it plus the mean radial deviation of the agents
    within ``depth`` mm of the interface in the reference (step 0's interface radius) from
    their FE-interpolated positions, as `surface_radii` measures the surfaces (NaN when no
    agent is that close). Each entry: {"inner_layer", "outer_layer", "reference", "fe", "ab"}."""
    layers = history_layers(history)
    if layers.n_layers == 1:
        return None
    final_fe = tissue.reference + operator.apply(history.displacement[step])
    r_fe = np.hypot(final_fe[:, 1], final_fe[:, 2])
    r_ab = np.hypot(tissue.positions[:, 1], tissue.positions[:, 2])
    r_ref = np.hypot(tissue.reference[:, 1], tissue.reference[:, 2])
    out = []
    for k in range(1, layers.n_layers):
        fe = float(layers.radii_mm[step][k])
        near = np.abs(r_ref - layers.radii_mm[0][k]) < depth
        ab = float(fe + np.mean(r_ab[near] - r_fe[near])) if near.any() else float("nan")
        out.append({"inner_layer": layers.names[k - 1], "outer_layer": layers.names[k],
                    "reference": float(layers.radii_mm[0][k]), "fe": fe, "ab": ab})
    return out


#: the agents' ParaView time series: SERIES_FILE lists one SERIES_STEP_FILE per load step
SERIES_FILE = "agents.pvd"
SERIES_STEP_FILE = "agents_{step:03d}.vtp"


def write_agents_vtp(path: Path, tissue, virial: np.ndarray) -> None:
    """The real agents (``tissue``) as VTK PolyData with point arrays radius and layer
    (``ab_models.write_vtp``), <component>_stress_mpa and pressure_mpa (virial, MPa),
    virial_stress_mpa (9 components), displacement_mm (position - reference) and mobile (3
    flags, 1 = free on that axis)."""
    cyl = cylindrical_components(tissue.positions, virial)
    data = {f"{n}_stress_mpa": cyl[:, k] for k, n in enumerate(COMPONENTS)}
    data["pressure_mpa"] = ab_models.virial_pressure(virial)
    data["virial_stress_mpa"] = virial
    data["displacement_mm"] = tissue.positions - tissue.reference
    data["mobile"] = tissue.mobile
    with atomic_path(path) as tmp:
        ab_models.write_vtp(tmp, tissue, data)


class StepRecorder:
    """The drive's per-step hook (``coupling.drive_tissue(on_step=...)``; called once more
    with step 0 before driving): after each load step the FE and AB surface radii
    (`surface_radii` at that step, in ``radii``) and, with ``series_dir``, the agents of the
    ParaView time series (SERIES_STEP_FILE, `write_agents_vtp`, virial stress at that step's
    relaxed state with a neighbour list of its own). The last step's file is written by
    `write_step_outputs` from the final measurement."""

    def __init__(self, scene: dict, geometry: WallGeometry, history, operator, field, series_dir: Path | None,
                 record_file: Path | None = None):
        self.scene, self.geometry, self.history = scene, geometry, history
        self.operator, self.field, self.series_dir = operator, field, series_dir
        # per step: step, pressure_kpa, fe/ab inner/outer (mm); with ``record_file`` kept there
        # too, so that a resumed drive, which starts after its last checkpoint, has the
        # earlier steps' rows (the steps it repeats are recorded again, to the same values)
        self.record_file = record_file
        self.rows: dict[int, dict] = {}
        if record_file is not None and record_file.is_file():
            self.rows = {int(r["step"]): r for r in json.loads(record_file.read_text())}
        self.series_s = 0.0

    @property
    def radii(self) -> list[dict]:
        """The rows of the steps recorded so far, in step order."""
        return [self.rows[k] for k in sorted(self.rows)]

    @property
    def series(self) -> list[tuple]:
        """Per recorded step: (step, pressure kPa, SERIES_STEP_FILE name)."""
        return [(r["step"], r["pressure_kpa"], SERIES_STEP_FILE.format(step=r["step"])) for r in self.radii]

    def __call__(self, step: int, pressure_kpa: float, tissue) -> None:
        real = symmetry.real_agents(tissue)
        radii = surface_radii(self.scene, self.geometry, self.history, real, self.operator, step)
        self.rows[int(step)] = {"step": int(step), "pressure_kpa": float(pressure_kpa), **radii}
        if self.record_file is not None:
            write_json(self.record_file, self.radii)
        if self.series_dir is None:
            return
        if step < self.history.n_steps - 1:
            t0 = time.perf_counter()
            virial = agent_virial(self.scene, self.geometry, history_until(self.history, step), tissue, self.field)
            write_agents_vtp(self.series_dir / SERIES_STEP_FILE.format(step=step), real, virial)
            self.series_s += time.perf_counter() - t0


def write_step_outputs(scene: dict, stage: Path, items: set, history, measured,
                       recorder: StepRecorder) -> dict:
    """The per-step radii (radii.csv, radii.png), the agents' time series (its last step
    and SERIES_FILE) and the renders (fe_stress.png, agents_stress.png); returns the
    summary entries with their wall times (s)."""
    out = {}
    ends = scene["loading"]["ends"]
    if "radii" in items:
        write_radii_csv(stage / "radii.csv", recorder.radii)
        write_radii_plot(stage / "radii.png", recorder.radii, f"Surface radii, {scene['name']}, ends {ends}")
    if recorder.series_dir is not None and measured.virial is not None:
        t0 = time.perf_counter()
        write_agents_vtp(stage / recorder.series[-1][2], measured.tissue, measured.virial)
        write_pvd(stage / SERIES_FILE, [(p, name) for _, p, name in recorder.series])
        out["agents_series_s"] = recorder.series_s + time.perf_counter() - t0
    if "renders" in items and measured.virial is not None:
        fe_circ = np.asarray(history.stress_cylindrical)[:, 0]
        ab_circ = measured.ab_cylindrical[:, 0]
        clim = shared_range(fe_circ, ab_circ)
        cut = scene["geometry"]["sector"] == "full"
        title = f"{scene['name']}, ends {ends}, {history.pressure_mpa[-1] * 1e3:.2f} kPa"
        deformed = history.nodes + history.displacement[-1]
        out["render_s"] = {
            "fe": render_fe_stress(stage / "fe_stress.png", history.nodes, history.cells, history.displacement[-1],
                                   fe_circ, clim, f"FE circumferential Cauchy stress, {title}", cut),
            "agents": render_agent_stress(stage / "agents_stress.png", measured.tissue.positions,
                                          measured.tissue.radius, ab_circ, clim,
                                          f"AB circumferential virial stress, {title}", cut, frame_points=deformed)}
    return out
