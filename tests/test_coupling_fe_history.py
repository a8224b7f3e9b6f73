"""Reading the FE history file: round trip through a fabricated file, the derived cylindrical
stresses, clear errors for missing/corrupt files, missing datasets, inconsistent shapes and
NaN in any dataset."""
import h5py
import numpy as np
import pytest

from coupling import CouplingError, FEHistory, read_fe_history, write_fe_history
from coupling.cylindrical import cylindrical_components
from coupling.meshes import tube_hex_mesh

DATASETS = {"nodes": "/mesh/nodes", "cells": "/mesh/cells", "load": "/steps/load",
            "pressure_mpa": "/steps/pressure_mpa", "displacement": "/steps/displacement",
            "inner_radius_mm": "/steps/inner_radius_mm", "outer_radius_mm": "/steps/outer_radius_mm",
            "stress": "/cells/stress", "centre_deformed": "/cells/centre_deformed"}


def fabricated_history(S=4, seed=0):
    nodes, cells = tube_hex_mesh(1.0, 1.26, 2.32, n_r=2, n_theta=8, n_x=3)
    rng = np.random.default_rng(seed)
    E, N = cells.shape[0], nodes.shape[0]
    load = np.linspace(0, 1, S)
    disp = load[:, None, None] * rng.normal(scale=0.01, size=(1, N, 3))
    stress, centre = rng.normal(size=(E, 3, 3)), (nodes + disp[-1])[cells].mean(axis=1)
    return FEHistory(nodes=nodes, cells=cells, load=load, pressure_mpa=0.013332 * load, displacement=disp,
                     inner_radius_mm=1.26 + 0.2 * load, outer_radius_mm=2.32 + 0.1 * load,
                     stress=stress, stress_cylindrical=cylindrical_components(centre, stress),
                     centre_deformed=centre,
                     attrs={"units": "mm, N, MPa", "ends": "fixed", "sector": "full",
                            "pressure_mpa": 0.013332, "material": {"model": "reduced_polynomial"},
                            "scene": {"name": "test"}},
                     package_version="0.1.0")


def test_round_trip(tmp_path):
    h = fabricated_history()
    path = tmp_path / "fe_history.h5"
    write_fe_history(path, h)
    assert [p.name for p in tmp_path.iterdir()] == ["fe_history.h5"]  # no temporary left behind
    r = read_fe_history(path)
    for name in ("nodes", "cells", "load", "pressure_mpa", "displacement", "inner_radius_mm", "outer_radius_mm",
                 "stress", "stress_cylindrical", "centre_deformed"):
        assert np.array_equal(getattr(r, name), getattr(h, name)), name
    assert r.cells.dtype == np.int64 and r.attrs == h.attrs and r.package_version == "0.1.0"
    assert r.n_steps == 4 and np.array_equal(r.positions(3), h.nodes + h.displacement[3])
    with h5py.File(path, "r") as f:
        assert "/cells/stress_cylindrical" not in f      # derived on read


def test_cylindrical_components_derived_on_read(tmp_path):
    """[circumferential, radial, axial] of a tensor given in cylindrical form at each centre;
    a file with a stored /cells/stress_cylindrical (earlier versions) reads the same."""
    h = fabricated_history()
    c = h.centre_deformed
    r = np.hypot(c[:, 1], c[:, 2])
    e_r = np.stack([np.zeros_like(r), c[:, 1] / r, c[:, 2] / r], axis=1)
    e_t = np.stack([np.zeros_like(r), -c[:, 2] / r, c[:, 1] / r], axis=1)
    e_x = np.tile([1.0, 0.0, 0.0], (len(r), 1))
    want = np.stack([1.0 + r, -0.5 * r, 0.3 + 0 * r], axis=1)
    h.stress = sum(want[:, k, None, None] * np.einsum("pi,pj->pij", e, e)
                   for k, e in enumerate((e_t, e_r, e_x)))
    path = tmp_path / "h.h5"
    _write_raw(path, h, extra=("/cells/stress_cylindrical", np.zeros((len(r), 3))))
    np.testing.assert_allclose(read_fe_history(path).stress_cylindrical, want, atol=1e-12)


def test_cell_centre_on_the_axis_is_a_clear_error(tmp_path):
    h = fabricated_history()
    h.centre_deformed[3] = [0.5, 0.0, 0.0]
    path = tmp_path / "h.h5"
    _write_raw(path, h)
    with pytest.raises(CouplingError, match="on the vessel axis"):
        read_fe_history(path)


def test_missing_and_corrupt_files(tmp_path):
    with pytest.raises(CouplingError, match="does not exist"):
        read_fe_history(tmp_path / "nope.h5")
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not an hdf5 file at all")
    with pytest.raises(CouplingError, match="not a readable HDF5 file"):
        read_fe_history(bad)


def _write_raw(path, h, drop=None, replace=None, bad_attr=False, extra=None):
    """Write h's datasets without write_fe_history's checks: ``drop`` one, ``replace``
    (dataset, array) one, add an ``extra`` (dataset, array)."""
    with h5py.File(path, "w") as f:
        for name, ds in DATASETS.items():
            if ds == drop:
                continue
            data = replace[1] if replace and replace[0] == ds else getattr(h, name)
            f.create_dataset(ds, data=data)
        if extra:
            f.create_dataset(extra[0], data=extra[1])
        f.attrs["ends"] = "fixed"
        f.attrs["material"] = "not json {" if bad_attr else '{"model": "reduced_polynomial"}'


def test_missing_dataset_and_shape_mismatch(tmp_path):
    h = fabricated_history()
    p = tmp_path / "h.h5"
    _write_raw(p, h, drop="/steps/displacement")
    with pytest.raises(CouplingError, match="dataset /steps/displacement is missing"):
        read_fe_history(p)
    _write_raw(p, h, replace=("/steps/displacement", h.displacement[:, :-1]))
    with pytest.raises(CouplingError, match=r"/steps/displacement has shape \(4, \d+, 3\), expected"):
        read_fe_history(p)
    _write_raw(p, h, replace=("/mesh/cells", h.cells[:, :6]))
    with pytest.raises(CouplingError, match=r"/mesh/cells has shape"):
        read_fe_history(p)
    _write_raw(p, h, replace=("/cells/stress", h.stress[:-1]))
    with pytest.raises(CouplingError, match=r"/cells/stress has shape"):
        read_fe_history(p)
    _write_raw(p, h, bad_attr=True)
    with pytest.raises(CouplingError, match="attribute 'material' is not valid JSON"):
        read_fe_history(p)


def test_inconsistent_content_is_refused(tmp_path):
    h = fabricated_history()
    p = tmp_path / "h.h5"
    d = h.displacement.copy()
    d[0] += 1e-3
    with pytest.raises(CouplingError, match="step 0 must be the reference"):
        write_fe_history(p, FEHistory(**{**h.__dict__, "displacement": d}))
    cells = h.cells.copy()
    cells[0, 0] = h.nodes.shape[0]
    with pytest.raises(CouplingError, match="outside"):
        write_fe_history(p, FEHistory(**{**h.__dict__, "cells": cells}))
    load = h.load.copy()
    load[2] = load[1]
    with pytest.raises(CouplingError, match="increase strictly"):
        write_fe_history(p, FEHistory(**{**h.__dict__, "load": load}))
    assert not p.exists()


@pytest.mark.parametrize("name", ["displacement", "nodes", "load", "stress", "centre_deformed",
                                  "inner_radius_mm"])
def test_nan_in_any_dataset_is_a_clear_error(tmp_path, name):
    h = fabricated_history()
    getattr(h, name).reshape(-1)[-1] = np.nan
    path = tmp_path / "fe_history.h5"
    _write_raw(path, h)
    with pytest.raises(CouplingError, match=rf"{DATASETS[name]} holds NaN or infinite values"):
        read_fe_history(path)
