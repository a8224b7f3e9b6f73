"""The LAMMPS backend (ab_lammps) against ab_models: forces, virial stress and FIRE
equilibria on small tissues, on 1 and 2 MPI ranks.

Skipped when the LAMMPS venv is absent (``make setup-lammps`` creates .venv-lammps).
The references are ab_models' Numba forces, which tests/test_ab_kernels.py checks against
the plain-NumPy reference (ab_models.reference)."""
import numpy as np
import pytest

import ab_models as ab
from ab_lammps import prepare, runner

pytestmark = pytest.mark.skipif(runner.lammps_venv() is None,
                                reason="no .venv-lammps (make setup-lammps installs the lammps + mpich wheels)")

R = 0.015
COEF = np.array([[0.05, 0, 0, 0, 0, 180.0], [0.08, 0, 0.5, 0, 0, 100.0]])  # two layers, MPa
#: the tables' linear interpolation error, as max_i |F_i - F_ref_i| / characteristic force
#: (measured 3.7e-8 .. 5.6e-8 with 20001-point pair and 16001-point bond tables)
TABLE_TOL = 1e-6


def fcc_tissue(rest_length, seed=0):
    """An fcc lattice (nearest distance 2.1 R, 4 x 4 x 4 cells = 256 sites) in two layers
    (x below / above the middle; radii R and 1.1 R, so the larger agents overlap and repel),
    bonded to nearest neighbours, rest lengths all 2.1 R in "initial" mode (one rest class:
    exact), then every agent moved by N(0, (0.05 R)^2) per axis."""
    a = 2.1 * R * np.sqrt(2.0)
    base = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    cells = np.stack(np.meshgrid(*[np.arange(4)] * 3, indexing="ij"), -1).reshape(-1, 3)
    p = ((cells[:, None, :] + base[None]) * a).reshape(-1, 3)
    layer = (p[:, 0] > p[:, 0].mean()).astype(np.int8)
    t = ab.make_tissue(p, np.where(layer == 1, 1.1 * R, R), layer=layer, cutoff=1.15, rest_length=rest_length)
    t.positions += np.random.default_rng(seed).normal(0.0, 0.05 * R, t.positions.shape)
    return t


def disc_tissue(rest_length, seed=1):
    """Poisson-disc tissue (min distance 1.7 R) in a 0.3 mm cube, two layers of radii R and
    1.15 R, bonds within 1.2 (R_i + R_j), then moved by N(0, (0.05 R)^2) per axis."""
    p = ab.seed_poisson_disc(None, [0, 0, 0], [0.3, 0.3, 0.3], 1.7 * R, seed=seed)
    layer = (p[:, 0] > 0.15).astype(np.int8)
    t = ab.make_tissue(p, np.where(layer == 1, 1.15 * R, R), layer=layer, cutoff=1.2, rest_length=rest_length)
    t.positions += np.random.default_rng(seed).normal(0.0, 0.05 * R, t.positions.shape)
    return t


def lammps_forces(tissue, field, tmp_path, ranks, classing=None):
    meta = prepare.prepare_system(tissue, field, tmp_path / "system", classing)
    res, attrs = runner.run_worker(tmp_path / "system", "forces", tmp_path / f"forces{ranks}.h5", ranks=ranks)
    assert attrs["ranks"] == ranks
    return res, meta


@pytest.mark.parametrize("compression", ["none", "odd"])
@pytest.mark.parametrize("rest", ["contact", "initial"])
def test_forces_unequal_radii_exact_classes(tmp_path, rest, compression):
    """Two radii and (fcc) one rest length: the classes are exact, so LAMMPS's forces differ
    from ab_models' by the tables' interpolation only, on 1 and 2 ranks."""
    t = fcc_tissue(rest)
    field = ab.ForceField(COEF, B=0.2, rest_length=rest, bond_compression=compression)
    ref = ab.tissue_forces(t, field)
    fchar = ab.characteristic_force(field, t.radius)
    assert np.abs(ref).max() > 0.05 * fchar  # the comparison is not between two zeros
    out = {}
    for ranks in (1, 2):
        res, meta = lammps_forces(t, field, tmp_path, ranks)
        assert meta["atom_types"] == 2
        err = np.linalg.norm(res["forces"] - ref, axis=1).max() / fchar
        assert err < TABLE_TOL, (ranks, err)
        out[ranks] = res["forces"]
    assert np.abs(out[1] - out[2]).max() < 1e-12 * fchar


@pytest.mark.parametrize("compression", ["none", "odd"])
def test_forces_contact_poisson_disc(tmp_path, compression):
    """Poisson-disc tissue, contact rest length, two layers and two radii: exact classes."""
    t = disc_tissue("contact")
    field = ab.ForceField(COEF, rest_length="contact", bond_compression=compression)
    res, _ = lammps_forces(t, field, tmp_path, 2)
    err = np.linalg.norm(res["forces"] - ab.tissue_forces(t, field), axis=1).max()
    assert err / ab.characteristic_force(field, t.radius) < TABLE_TOL


def test_initial_rest_classes_error(tmp_path):
    """Per-bond rest lengths of a Poisson-disc tissue classed into K geometric classes: the
    classing error falls with K (about 1/K) and LAMMPS's force error is the classing error
    plus the interpolation error."""
    t = disc_tissue("initial")
    field = ab.ForceField(COEF, rest_length="initial", bond_compression="none")
    errs = [prepare.classing_error(t, field, prepare.Classing(rest_classes=k))["agent_max_rel"]
            for k in (8, 32, 128)]
    assert errs[0] > 2.5 * errs[1] > 2.5 ** 2 * errs[2] > 0
    cl = prepare.Classing(rest_classes=8, bond_points=4001)
    res, meta = lammps_forces(t, field, tmp_path, 1, cl)
    fchar = ab.characteristic_force(field, t.radius)
    err = np.linalg.norm(res["forces"] - ab.tissue_forces(t, field), axis=1).max() / fchar
    assert 0.5 * errs[0] < err < errs[0] + 1e-5


def test_virial_stress_equal_radii(tmp_path):
    """compute stress/atom / agent volume equals ab_models' virial stress (paper eq. 4) for
    equal radii (lever arm d/2 on both sides, as LAMMPS splits a pair's virial)."""
    t = ab.make_tissue(fcc_tissue("contact").positions, R, cutoff=1.15)
    field = ab.ForceField(COEF[0], rest_length="contact", bond_compression="odd")
    res, _ = lammps_forces(t, field, tmp_path, 2)
    v = 1.3 * (4.0 / 3.0) * np.pi * R ** 3
    ref = ab.tissue_virial_stress(t, field, volume=v)
    got = runner.stress_mpa(res["stress_volume"], v)
    assert np.abs(ref).max() > 0
    assert np.abs(got - ref).max() < TABLE_TOL * np.abs(ref).max()


def _both_equilibria(t, field, tmp_path):
    """FIRE to 1e-7 x the characteristic force from t's positions: in LAMMPS on 1 and 2 ranks
    (each run checked to reach it) and in ab_models (t is left at its equilibrium). Returns
    (start positions, ab_models report, {ranks: (result arrays, attrs)})."""
    fchar = ab.characteristic_force(field, t.radius)
    start = t.positions.copy()
    prepare.prepare_system(t, field, tmp_path / "system")
    rep = ab.equilibrate(t, field, tol=1e-7, max_iterations=50000)
    assert rep.converged
    runs = {}
    for ranks in (1, 2):
        res, attrs = runner.run_worker(tmp_path / "system", "minimize", tmp_path / f"min{ranks}.h5", ranks=ranks,
                                       ftol=1e-7 * fchar, dmax=0.05 * R, maxiter=50000)
        assert attrs["max_force_n"] < 1e-7 * fchar * 1.0001, attrs
        runs[ranks] = (res, attrs)
    return start, rep, runs


def test_fire_equilibrium_matches(tmp_path):
    """FIRE in LAMMPS (fix setforce holding the agents of both x-ends, and every agent's z
    axis below the middle) reaches the equilibrium of ab_models.equilibrate from the same
    start, within 1e-4 R, on 1 and 2 ranks (fcc, "initial" rest length, "odd" compression:
    a single equilibrium near the lattice)."""
    t = fcc_tissue("initial")
    x = t.positions[:, 0]
    t.mobile[(x < x.min() + R) | (x > x.max() - R)] = False
    t.mobile[t.positions[:, 2] < t.positions[:, 2].mean(), 2] = False
    field = ab.ForceField(COEF, rest_length="initial", bond_compression="odd")
    start, rep, runs = _both_equilibria(t, field, tmp_path)
    for ranks, (res, attrs) in runs.items():
        held = ~t.mobile
        assert np.abs(res["positions"][held] - start[held]).max() == 0.0
        dev = np.linalg.norm(res["positions"] - t.positions, axis=1).max()
        moved = np.linalg.norm(t.positions - start, axis=1).max()
        assert moved > 0.05 * R and dev < 1e-4 * R, (ranks, dev, moved, attrs["iterations"], rep.iterations)


#: agent volume of the volumetric tests: the sphere of radius R (mm^3)
V_AGENT = 4.0 / 3.0 * np.pi * R ** 3


@pytest.mark.parametrize("make", [fcc_tissue, disc_tissue])
def test_volumetric_forces(tmp_path, make):
    """The volumetric many-body term (fix external, worker.Volumetric) on a strained tissue
    (x 1.03, y 0.99, so J != 1): LAMMPS's total forces equal ab_models' within the tables'
    interpolation, 1e-6 of the characteristic force, on 1 and 2 ranks; the term itself is
    at least 0.05 of it (measured 0.10 fcc, 0.33 disc; error 6.6e-9 / 4.7e-8)."""
    t = make("contact")
    t.positions[:] = t.positions * np.array([1.03, 0.99, 1.0])
    pair = ab.ForceField(COEF, B=0.2, rest_length="contact", bond_compression="odd")
    field = ab.ForceField(COEF, B=0.2, rest_length="contact", bond_compression="odd", volume_modulus=1.0,
                          agent_volume=V_AGENT)
    ref = ab.tissue_forces(t, field)
    fchar = ab.characteristic_force(field, t.radius)
    assert np.abs(ref - ab.tissue_forces(t, pair)).max() > 0.05 * fchar
    out = {}
    for ranks in (1, 2):
        res, meta = lammps_forces(t, field, tmp_path, ranks)
        err = np.linalg.norm(res["forces"] - ref, axis=1).max() / fchar
        assert err < TABLE_TOL, (ranks, err)
        out[ranks] = res["forces"]
    assert np.abs(out[1] - out[2]).max() < 1e-12 * fchar


def test_volumetric_fire_equilibrium(tmp_path):
    """FIRE honours the volumetric term (fix external in minimisation): the fcc tissue with
    x ends held and stretched 3 % along x relaxes to ab_models.equilibrate's equilibrium
    within 1e-4 R, on 1 and 2 ranks."""
    t = fcc_tissue("initial")
    x = t.positions[:, 0]
    t.mobile[(x < x.min() + R) | (x > x.max() - R)] = False
    t.positions[:, 0] *= 1.03
    field = ab.ForceField(COEF, rest_length="initial", bond_compression="odd", volume_modulus=1.0,
                          agent_volume=V_AGENT)
    start, rep, runs = _both_equilibria(t, field, tmp_path)
    for ranks, (res, attrs) in runs.items():
        dev = np.linalg.norm(res["positions"] - t.positions, axis=1).max()
        moved = np.linalg.norm(t.positions - start, axis=1).max()
        assert moved > 0.05 * R and dev < 1e-4 * R, (ranks, dev, moved, attrs["iterations"], rep.iterations)


def test_drive_step_then_equilibrium(tmp_path):
    """A drive step (a prescribed affine stretch of 2 % along x, every agent moved by it,
    in 2 substeps, each followed by FIRE with the x ends held) ends at the equilibrium
    ab_models reaches from the same start (follow_trajectory moving by the increment, then
    equilibrate), within 1e-4 R, on 2 ranks."""
    t = fcc_tissue("initial")
    x = t.positions[:, 0]
    t.mobile[(x < x.min() + R) | (x > x.max() - R)] = False
    field = ab.ForceField(COEF, rest_length="initial", bond_compression="odd")
    fchar = ab.characteristic_force(field, t.radius)
    ab.equilibrate(t, field, tol=1e-7)
    inc = np.zeros_like(t.positions)
    inc[:, 0] = 0.02 * (t.positions[:, 0] - x.min())
    start = t.positions.copy()
    prepare.prepare_system(t, field, tmp_path / "system")
    runner.write_increment(tmp_path / "inc.h5", inc)
    res, attrs = runner.run_worker(tmp_path / "system", "drive", tmp_path / "d.h5", ranks=2, ftol=1e-7 * fchar,
                                   dmax=0.05 * R, maxiter=50000, increment=tmp_path / "inc.h5", substeps=2)
    ab.follow_trajectory(t, field, inc, substeps=1, relax_iterations=0)
    assert ab.equilibrate(t, field, tol=1e-7).converged
    held = ~t.mobile
    assert np.abs(res["positions"][held] - (start + inc)[held]).max() < 1e-12
    assert attrs["max_force_n"] < 1e-7 * fchar * 1.0001
    dev = np.linalg.norm(res["positions"] - t.positions, axis=1).max()
    relaxed = np.linalg.norm(t.positions - (start + inc), axis=1).max()
    assert relaxed > 1e-3 * R and dev < 1e-4 * R, (dev, relaxed)


def test_failures_are_loud(tmp_path, monkeypatch):
    """A bond stretched beyond its table (strain > 1) stops LAMMPS: NumericalError naming
    the table; a missing venv: ABInputError naming make setup-lammps."""
    t = ab.make_tissue(np.array([[0.0, 0, 0], [0.03, 0, 0]]), R, cutoff=1.2)
    field = ab.ForceField(COEF[0])
    t.positions[1, 0] = 0.0305 + 2 * R * (1.0 + prepare.BOND_STRAIN_HI)
    prepare.prepare_system(t, field, tmp_path / "s")
    with pytest.raises(ab.NumericalError, match="Bond length > table outer cutoff"):
        runner.run_worker(tmp_path / "s", "forces", tmp_path / "f.h5")
    monkeypatch.setenv("AB_LAMMPS_VENV", str(tmp_path / "nowhere"))
    with pytest.raises(ab.ABInputError, match="make setup-lammps"):
        runner.run_worker(tmp_path / "s", "forces", tmp_path / "f.h5")


def test_virial_stress_unequal_radii(tmp_path):
    """Unequal radii (fcc, R and 1.1 R): eq. 4 from the worker's per-rank pair forces
    (``runner.virial_stress_eq4``) equals ab_models' virial stress on 2 ranks, while
    stress/atom (lever arm d/2) differs by more than the tolerance."""
    t = fcc_tissue("contact")
    field = ab.ForceField(COEF, rest_length="contact", bond_compression="odd")
    res, _ = lammps_forces(t, field, tmp_path, 2)
    v = 1.3 * (4.0 / 3.0) * np.pi * R ** 3
    ref = ab.tissue_virial_stress(t, field, volume=v)
    scale = np.abs(ref).max()
    got = runner.virial_stress_eq4(tmp_path / "forces2.h5", res["positions"], t.radius, v)
    assert np.abs(got - ref).max() < TABLE_TOL * scale
    assert np.abs(runner.stress_mpa(res["stress_volume"], v) - ref).max() > 100 * TABLE_TOL * scale


def test_virial_stress_volumetric(tmp_path):
    """With the volumetric term (strained fcc, x 1.03), eq. 4 plus the term's K V (J_i - 1)
    J_i on the diagonal (``runner.virial_stress_eq4``) equals ab_models' virial stress on
    2 ranks; without that diagonal it would not."""
    t = fcc_tissue("contact")
    t.positions[:, 0] *= 1.03
    field = ab.ForceField(COEF, rest_length="contact", bond_compression="odd", volume_modulus=1.0,
                          agent_volume=V_AGENT)
    res, _ = lammps_forces(t, field, tmp_path, 2)
    v = 1.3 * V_AGENT
    ref = ab.tissue_virial_stress(t, field, volume=v)
    pair = ab.tissue_virial_stress(t, ab.ForceField(COEF, rest_length="contact", bond_compression="odd"), volume=v)
    scale = np.abs(ref).max()
    got = runner.virial_stress_eq4(tmp_path / "forces2.h5", res["positions"], t.radius, v)
    assert np.abs(got - ref).max() < TABLE_TOL * scale
    assert np.abs(pair - ref).max() > 0.01 * scale
