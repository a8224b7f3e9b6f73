"""The FE displacement history file ``fe_history.h5`` (written by fe_models, read here with
h5py; coupling never imports fe_models).

Layout (units mm, MPa):

* ``/mesh/nodes`` (N,3) float64 reference node coordinates, mm
* ``/mesh/cells`` (E,8) int64 hexahedra, dolfinx tensor-product vertex order
* ``/steps/load`` (S,) load factors; entry 0 the reference (0, zero displacement), last 1
* ``/steps/pressure_mpa`` (S,) lumen pressure, MPa
* ``/steps/displacement`` (S,N,3) nodal displacement, mm
* ``/steps/inner_radius_mm``, ``/steps/outer_radius_mm`` (S,)
* ``/cells/stress`` (E,3,3) final Cauchy stress at cell centres, MPa; all NaN when the FE
  code gave none (a history made by ``multiscale import-fe`` from displacements only)
* ``/cells/centre_deformed`` (E,3) deformed cell centres, mm
* root attributes ``units``, ``ends``, ``sector``, ``pressure_mpa``, ``material``, ``scene``
  (JSON strings; ``scene`` holds the FE settings of the run), ``package_version`` and, for an
  imported history, ``source`` (the files it was converted from).

``FEHistory.stress_cylindrical`` (E,3) [circumferential, radial, axial], MPa, is not stored:
``read_fe_history`` derives it from ``/cells/stress`` at ``/cells/centre_deformed``
(``coupling.cylindrical``). A ``/cells/stress_cylindrical`` dataset in a file written by an
earlier version is ignored. The writers store every dataset with HDF5's fletcher32 checksum;
a chunk that fails it makes the read a CouplingError naming the file and dataset.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import h5py
import numpy as np

from .cylindrical import cylindrical_components
from .errors import CouplingError

JSON_ATTRS = ("material", "scene")            # JSON documents
PLAIN_ATTRS = ("units", "ends", "sector", "pressure_mpa", "source")  # plain strings / numbers


@dataclass
class FEHistory:
    """An FE pressurisation history as plain arrays (shapes in the module docstring);
    ``stress_cylindrical`` = ``cylindrical_components(centre_deformed, stress)`` when read."""

    nodes: np.ndarray
    cells: np.ndarray
    load: np.ndarray
    pressure_mpa: np.ndarray
    displacement: np.ndarray
    inner_radius_mm: np.ndarray
    outer_radius_mm: np.ndarray
    stress: np.ndarray
    stress_cylindrical: np.ndarray
    centre_deformed: np.ndarray
    attrs: dict = field(default_factory=dict)
    package_version: str = ""

    @property
    def has_stress(self) -> bool:
        """False when the file holds no FE cell stress (``/cells/stress`` all NaN)."""
        return not bool(np.isnan(self.stress).all())

    @property
    def n_steps(self) -> int:
        return self.load.shape[0]

    def positions(self, step: int) -> np.ndarray:
        """Deformed node coordinates of a load step, (N,3) mm."""
        return self.nodes + self.displacement[step]


# FEHistory field -> dataset of the file (all float64 but the int64 cells)
_DATASETS = {
    "nodes": "/mesh/nodes",
    "cells": "/mesh/cells",
    "load": "/steps/load",
    "pressure_mpa": "/steps/pressure_mpa",
    "displacement": "/steps/displacement",
    "inner_radius_mm": "/steps/inner_radius_mm",
    "outer_radius_mm": "/steps/outer_radius_mm",
    "stress": "/cells/stress",
    "centre_deformed": "/cells/centre_deformed",
}


def _check(arrays: dict, path) -> None:
    """CouplingError unless the stored arrays (field -> array) form a consistent history."""
    nodes, cells, load = arrays["nodes"], arrays["cells"], arrays["load"]
    N = nodes.shape[0] if nodes.ndim == 2 else -1
    E = cells.shape[0] if cells.ndim == 2 else -1
    S = load.shape[0] if load.ndim == 1 else -1
    expected = {
        "nodes": (N, 3), "cells": (E, 8), "load": (S,), "pressure_mpa": (S,), "displacement": (S, N, 3),
        "inner_radius_mm": (S,), "outer_radius_mm": (S,), "stress": (E, 3, 3), "centre_deformed": (E, 3),
    }
    for name, shape in expected.items():
        if -1 in shape or arrays[name].shape != shape:
            raise CouplingError(f"{path}: {_DATASETS[name]} has shape {arrays[name].shape}, expected {shape} "
                                f"(N={N} nodes, E={E} cells, S={S} load steps); the FE history file is inconsistent")
    if S < 2:
        raise CouplingError(f"{path}: /steps/load has {S} entries; an FE history needs the reference step and at least one load step")
    if cells.dtype.kind not in "iu":
        raise CouplingError(f"{path}: /mesh/cells must hold integers, got {cells.dtype}")
    if E and (cells.min() < 0 or cells.max() >= N):
        raise CouplingError(f"{path}: /mesh/cells refers to node indices outside [0, {N})")
    for name, arr in arrays.items():
        if name == "stress" and np.isnan(arr).all():
            continue  # no FE stress given
        if name != "cells" and not np.all(np.isfinite(arr)):
            raise CouplingError(f"{path}: {_DATASETS[name]} holds NaN or infinite values")
    u0 = np.abs(arrays["displacement"][0]).max()
    if load[0] != 0 or u0 != 0:
        raise CouplingError(f"{path}: step 0 must be the reference (load 0, zero displacement); "
                            f"got load {load[0]} and |u| up to {u0:.3g} mm")
    if np.any(np.diff(load) <= 0):
        raise CouplingError(f"{path}: /steps/load must increase strictly, got {load.tolist()}")


def _read_arrays(f, path) -> dict:
    arrays = {}
    for name, ds in _DATASETS.items():
        if ds not in f:
            raise CouplingError(f"{path}: dataset {ds} is missing; the file is not a complete FE history (rerun the FE stage)")
        try:
            arrays[name] = np.asarray(f[ds][()])
        except Exception as exc:  # h5py raises assorted errors on damaged data (a failed checksum: OSError)
            raise CouplingError(f"{path}: dataset {ds} cannot be read, the file is damaged ({exc}); "
                                "rerun the FE stage") from None
        if name != "cells":
            arrays[name] = arrays[name].astype(np.float64, copy=False)
    return arrays


def _read_attrs(f, path) -> dict:
    attrs = {}
    for key in PLAIN_ATTRS + JSON_ATTRS:
        if key not in f.attrs:
            continue
        raw = f.attrs[key]
        raw = raw.decode() if isinstance(raw, bytes) else raw
        if key in PLAIN_ATTRS:
            attrs[key] = raw.item() if hasattr(raw, "item") else raw
            continue
        try:
            attrs[key] = json.loads(raw) if isinstance(raw, str) else raw
        except json.JSONDecodeError:
            raise CouplingError(f"{path}: root attribute {key!r} is not valid JSON: {raw!r}") from None
    return attrs


def read_fe_history(path) -> FEHistory:
    """Read and check ``fe_history.h5``; derive the cylindrical cell stresses. Raises
    CouplingError for a missing or corrupt file, missing datasets, inconsistent shapes, a
    first step that is not the reference or a cell centre on the vessel axis."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise CouplingError(f"FE history file {path!r} does not exist; run the FE stage first (or give the right path)")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise CouplingError(f"FE history file {path!r} is not a readable HDF5 file ({exc}); rerun the FE stage") from None
    with f:
        arrays = _read_arrays(f, path)
        attrs = _read_attrs(f, path)
        version = f.attrs.get("package_version", "")
        version = version.decode() if isinstance(version, bytes) else str(version)
    _check(arrays, path)
    arrays["cells"] = arrays["cells"].astype(np.int64, copy=False)
    try:
        cylindrical = cylindrical_components(arrays["centre_deformed"], arrays["stress"])
    except ValueError:
        raise CouplingError(f"{path}: a deformed cell centre lies on the vessel axis (r = 0), where the "
                            "cylindrical stress components are undefined") from None
    return FEHistory(**arrays, stress_cylindrical=cylindrical, attrs=attrs, package_version=version)


def write_fe_history(path, history: FEHistory) -> None:
    """Write an FEHistory to ``path`` (``stress_cylindrical`` is not written: the reader
    derives it). Not atomic: wrap it in ``multiscale.atomic.atomic_path`` where a partial
    file must never appear.

    For tests, and for converting results of other FE codes (e.g. through meshio)."""
    path = os.fspath(path)
    arrays = {name: np.asarray(getattr(history, name)) for name in _DATASETS}
    _check(arrays, path)
    with h5py.File(path, "w") as f:
        for name, ds in _DATASETS.items():  # fletcher32: HDF5 verifies each chunk on reading
            f.create_dataset(ds, data=arrays[name], fletcher32=arrays[name].size > 0)
        for key, value in history.attrs.items():
            if key in JSON_ATTRS:
                f.attrs[key] = value if isinstance(value, str) else json.dumps(value)
            else:
                f.attrs[key] = value
        f.attrs["package_version"] = history.package_version
