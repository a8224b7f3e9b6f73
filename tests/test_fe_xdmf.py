"""fe.xdmf: a ParaView time series (time = pressure in kPa) of the displacement and the
cylindrical Cauchy stress components, checked against the exact inflated tube."""

import h5py
import numpy as np
import pytest

pytest.importorskip("dolfinx")

from fe_models import exact  # noqa: E402
from fe_models.run import run_pressurization  # noqa: E402
from fe_models.solver import CYLINDRICAL_COMPONENTS  # noqa: E402
from multiscale.fe_settings import fe_settings  # noqa: E402
from multiscale.scene import load_scene  # noqa: E402


def read_series(folder):
    """{time kPa: (deformed cell centres (E,3) mm, {component: (E,) MPa})} from fe.h5."""
    out = {}
    with h5py.File(folder / "fe.h5", "r") as h:
        x, cells = h["Mesh/mesh/geometry"][()], h["Mesh/mesh/topology"][()]
        for key in h["Function/displacement"]:
            u = h[f"Function/displacement/{key}"][()]
            parts = {n: h[f"Function/stress_{n}_mpa/{key}"][()].ravel() for n in CYLINDRICAL_COMPONENTS}
            out[float(key.replace("_", "."))] = ((x + u)[cells].mean(axis=1), parts)
    return out


@pytest.mark.slow
def test_time_series_of_cylindrical_stress_matches_the_exact_tube(tmp_path):
    scene = load_scene("coarse", ["output.items=['fe_xdmf']"])
    res = run_pressurization(fe_settings(scene), tmp_path, progress=False)
    assert res["fe"]["xdmf"] == "fe.xdmf"
    series = read_series(tmp_path)
    p_kpa = scene["loading"]["pressure_kpa"]
    assert sorted(series) == pytest.approx([0.0, p_kpa / 2, p_kpa], rel=1e-14)
    g = scene["geometry"]
    for time, (centres, parts) in series.items():
        if time == 0:
            assert all(np.all(v == 0) for v in parts.values())
            continue
        r = np.hypot(centres[:, 1], centres[:, 2])
        s = exact.through_wall_stress(res["material"]["C_i0"], g["inner_radius_mm"], g["outer_radius_mm"],
                                      time * 1e-3, "fixed", r)
        scale = np.abs(s["circumferential"]).max()
        # two hexes through the wall: the cell-centre values are within 4 % of the peak stress
        for name, key in (("rr", "radial"), ("tt", "circumferential"), ("xx", "axial")):
            assert np.abs(parts[name] - s[key]).max() < 0.04 * scale, name
        # an inflated tube with fixed ends has no shear stress in cylindrical components
        for name in ("rt", "rx", "tx"):
            assert np.abs(parts[name]).max() < 1e-9 * scale, name
