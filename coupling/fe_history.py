"""The FE displacement history file ``fe_history.h5`` (written by fe_models, read here with
h5py; coupling never imports fe_models).

Layout (units mm, MPa):

* ``/mesh/nodes`` (N,3) float64 reference node coordinates, mm
* ``/mesh/cells`` (E,8) int64 hexahedra, dolfinx tensor-product vertex order
* ``/steps/load`` (S,) load factors; entry 0 the reference (0, zero displacement), last 1
* ``/steps/pressure_mpa`` (S,) lumen pressure, MPa
* ``/steps/displacement`` (S,N,3) nodal displacement, mm
* ``/steps/inner_radius_mm``, ``/steps/outer_radius_mm`` (S,)
* ``/cells/stress`` (E,3,3) final Cauchy stress at cell centres, MPa
* ``/cells/stress_cylindrical`` (E,3) [circumferential, radial, axial], MPa
* ``/cells/centre_deformed`` (E,3) deformed cell centres, mm
* root attributes ``units``, ``ends``, ``sector``, ``pressure_mpa``, ``material``, ``scene``
  (JSON strings) and ``package_version``.
"""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field

import numpy as np

from .errors import CouplingError

JSON_ATTRS = ("material", "scene")            # JSON documents
PLAIN_ATTRS = ("units", "ends", "sector", "pressure_mpa")  # plain strings / numbers


@dataclass
class FEHistory:
    """An FE pressurisation history as plain arrays (shapes in the module docstring)."""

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
    def n_steps(self) -> int:
        return self.load.shape[0]

    # aliases used by the pipeline
    @property
    def inner_radius(self) -> np.ndarray:
        """= inner_radius_mm (S,)."""
        return self.inner_radius_mm

    @property
    def outer_radius(self) -> np.ndarray:
        """= outer_radius_mm (S,)."""
        return self.outer_radius_mm

    @property
    def cell_stress(self) -> np.ndarray:
        """= stress (E,3,3) MPa."""
        return self.stress

    @property
    def cell_stress_cylindrical(self) -> np.ndarray:
        """= stress_cylindrical (E,3) MPa."""
        return self.stress_cylindrical

    @property
    def cell_centre_deformed(self) -> np.ndarray:
        """= centre_deformed (E,3) mm."""
        return self.centre_deformed

    def positions(self, step: int) -> np.ndarray:
        """Deformed node coordinates of a load step, (N,3) mm."""
        return self.nodes + self.displacement[step]


_DATASETS = {
    "nodes": "/mesh/nodes",
    "cells": "/mesh/cells",
    "load": "/steps/load",
    "pressure_mpa": "/steps/pressure_mpa",
    "displacement": "/steps/displacement",
    "inner_radius_mm": "/steps/inner_radius_mm",
    "outer_radius_mm": "/steps/outer_radius_mm",
    "stress": "/cells/stress",
    "stress_cylindrical": "/cells/stress_cylindrical",
    "centre_deformed": "/cells/centre_deformed",
}


def _check(history: FEHistory, path) -> None:
    N = history.nodes.shape[0] if history.nodes.ndim == 2 else -1
    E = history.cells.shape[0] if history.cells.ndim == 2 else -1
    S = history.load.shape[0] if history.load.ndim == 1 else -1
    expected = {
        "nodes": (N, 3), "cells": (E, 8), "load": (S,), "pressure_mpa": (S,), "displacement": (S, N, 3),
        "inner_radius_mm": (S,), "outer_radius_mm": (S,), "stress": (E, 3, 3), "stress_cylindrical": (E, 3),
        "centre_deformed": (E, 3),
    }
    for name, shape in expected.items():
        arr = getattr(history, name)
        if -1 in shape or arr.shape != shape:
            raise CouplingError(f"{path}: {_DATASETS[name]} has shape {arr.shape}, expected {shape} "
                                f"(N={N} nodes, E={E} cells, S={S} load steps); the FE history file is inconsistent")
    if S < 2:
        raise CouplingError(f"{path}: /steps/load has {S} entries; an FE history needs the reference step and at least one load step")
    if history.cells.dtype.kind not in "iu":
        raise CouplingError(f"{path}: /mesh/cells must hold integers, got {history.cells.dtype}")
    if E and (history.cells.min() < 0 or history.cells.max() >= N):
        raise CouplingError(f"{path}: /mesh/cells refers to node indices outside [0, {N})")
    for name in ("nodes", "load", "pressure_mpa", "displacement", "inner_radius_mm", "outer_radius_mm",
                 "stress", "stress_cylindrical", "centre_deformed"):
        if not np.all(np.isfinite(getattr(history, name))):
            raise CouplingError(f"{path}: {_DATASETS[name]} holds NaN or infinite values")
    if history.load[0] != 0 or np.abs(history.displacement[0]).max() != 0:
        raise CouplingError(f"{path}: step 0 must be the reference (load 0, zero displacement); "
                            f"got load {history.load[0]} and |u| up to {np.abs(history.displacement[0]).max():.3g} mm")
    if np.any(np.diff(history.load) <= 0):
        raise CouplingError(f"{path}: /steps/load must increase strictly, got {history.load.tolist()}")


def read_fe_history(path) -> FEHistory:
    """Read and check ``fe_history.h5``. Raises CouplingError for a missing or corrupt file,
    missing datasets, inconsistent shapes or a first step that is not the reference."""
    import h5py

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise CouplingError(f"FE history file {path!r} does not exist; run the FE stage first (or give the right path)")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise CouplingError(f"FE history file {path!r} is not a readable HDF5 file ({exc}); rerun the FE stage") from None
    with f:
        arrays = {}
        for name, ds in _DATASETS.items():
            if ds not in f:
                raise CouplingError(f"{path}: dataset {ds} is missing; the file is not a complete FE history (rerun the FE stage)")
            try:
                arrays[name] = np.asarray(f[ds][()])
            except Exception as exc:  # h5py raises assorted errors on damaged data
                raise CouplingError(f"{path}: dataset {ds} cannot be read ({exc}); rerun the FE stage") from None
        attrs = {}
        for key in PLAIN_ATTRS:
            if key in f.attrs:
                raw = f.attrs[key]
                attrs[key] = raw.decode() if isinstance(raw, bytes) else (raw.item() if hasattr(raw, "item") else raw)
        for key in JSON_ATTRS:
            if key in f.attrs:
                raw = f.attrs[key]
                raw = raw.decode() if isinstance(raw, bytes) else raw
                try:
                    attrs[key] = json.loads(raw) if isinstance(raw, str) else raw
                except json.JSONDecodeError:
                    raise CouplingError(f"{path}: root attribute {key!r} is not valid JSON: {raw!r}") from None
        version = f.attrs.get("package_version", "")
        version = version.decode() if isinstance(version, bytes) else str(version)
    arrays["nodes"] = arrays["nodes"].astype(np.float64, copy=False)
    for name in ("load", "pressure_mpa", "displacement", "inner_radius_mm", "outer_radius_mm", "stress",
                 "stress_cylindrical", "centre_deformed"):
        arrays[name] = arrays[name].astype(np.float64, copy=False)
    history = FEHistory(**arrays, attrs=attrs, package_version=version)
    _check(history, path)
    history.cells = history.cells.astype(np.int64, copy=False)
    return history


def write_fe_history(path, history: FEHistory) -> None:
    """Write an FEHistory atomically (temporary file in the same folder, then os.replace).

    For tests, and for converting results of other FE codes (e.g. through meshio)."""
    import h5py

    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    _check(history, path)
    fd, tmp = tempfile.mkstemp(prefix=".fe_history.", suffix=".h5.tmp", dir=folder)
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            for name, ds in _DATASETS.items():
                f.create_dataset(ds, data=np.asarray(getattr(history, name)))
            for key, value in history.attrs.items():
                if key in JSON_ATTRS:
                    f.attrs[key] = value if isinstance(value, str) else json.dumps(value)
                else:
                    f.attrs[key] = value
            f.attrs["package_version"] = history.package_version
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # mkstemp makes 0600
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
