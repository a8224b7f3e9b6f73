"""Bond calibration: virtual uniaxial tension of an equilibrated agent block, with c_1..c_6
fitted by non-negative least squares so that the block's stress-stretch curve matches a
target (the FE material's incompressible uniaxial Cauchy stress, or a CSV curve).

Test (ISR3D's ``uniaxialStrainTest`` idea): a Poisson-disc block (lengths Lx, Ly, Lz mm)
is bonded and equilibrated free. The agents within ``grip`` x R of the two x-faces form
grips whose x-coordinate is prescribed (y, z free: lateral faces free). For each stretch
lambda (1.0 .. 1.3) the block is stretched affinely along x from the previous state and
equilibrated. Stress = boundary force / current cross-section: the force is the mean of
the x-reactions on the two grips, the cross-section A = Ly Lz (s_y / s_y0)(s_z / s_z0),
s = standard deviation of the y (z) coordinates of the agents between the grips.

Fit: for a fixed configuration the grip reaction is linear in c_k, F = H + sum_k c_k G_k
(H: repulsion plus the volumetric term of ``ab_models.volumetric`` if its modulus K > 0,
held fixed in the fit; G_k: bond term k with c_k = 1), so c >= 0 follows from NNLS of
G c = sigma_target A - H over the stretches; the block is re-equilibrated with the new
c and the fit repeated until the RMS error stops improving.

The volume-consistent virial of the same block (V_i = A L / M, L = distance between the
grips' mean x) is reported beside the boundary stress; by the virial theorem they agree
up to the grips' thickness over L. The lateral stretch of the block (s_y / s_y0, and
s_z / s_z0 when the z faces are free) gives its effective Poisson's ratio
-ln(lateral stretch) / ln(lambda).
"""
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import minimize, nnls

from .dynamics import equilibrate
from .errors import ABInputError
from .forcefield import MONOTONE_GRID, ForceField, bond_law_rows, monotone_violation
from .forces import tissue_forces, tissue_virial_stress
from .nlist import NeighbourList
from .seeding import default_min_distance, seed_poisson_disc
from .preparation import box_mirror_walls, relax_overlaps
from .tissue import make_tissue

#: the block's Poisson-disc sample extends this many min distances beyond each face (`make_block`)
SAMPLE_PADDING = 3.0
DEFAULT_C10 = 0.035  # MPa, neo-Hookean placeholder target until fe_models ships media_paper.json
MEDIA_JSON = Path(__file__).resolve().parents[1] / "fe_models" / "data" / "media_paper.json"


def uniaxial_cauchy_stress(coefficients, stretch):
    """Incompressible uniaxial Cauchy stress (MPa) of the reduced polynomial
    W = sum_i C_i0 (I1 - 3)^i: sigma = 2 (lambda^2 - 1/lambda) dW/dI1, I1 = lambda^2 + 2/lambda."""
    lam = np.asarray(stretch, np.float64)
    c = np.asarray(coefficients, np.float64).ravel()
    i1 = lam ** 2 + 2.0 / lam
    dw = sum((i + 1) * ci * (i1 - 3.0) ** i for i, ci in enumerate(c))
    return 2.0 * (lam ** 2 - 1.0 / lam) * dw


def plane_strain_cauchy_stress(coefficients, stretch):
    """Incompressible plane-strain (pure shear) Cauchy stress (MPa) along the stretch of the
    reduced polynomial, the other in-plane stress zero: sigma = 2 (lambda^2 - lambda^-2) dW/dI1,
    I1 = lambda^2 + lambda^-2 + 1. This is the tube wall's circumferential mode under
    pressure with constrained ends (lambda_z = 1, radial stress small)."""
    lam = np.asarray(stretch, np.float64)
    c = np.asarray(coefficients, np.float64).ravel()
    i1 = lam ** 2 + lam ** -2 + 1.0
    dw = sum((i + 1) * ci * (i1 - 3.0) ** i for i, ci in enumerate(c))
    return 2.0 * (lam ** 2 - lam ** -2) * dw


def equibiaxial_cauchy_stress(coefficients, stretch):
    """Incompressible equibiaxial Cauchy stress (MPa) of the reduced polynomial, stretch lambda
    along x and y, z free: sigma = 2 (lambda^2 - lambda^-4) dW/dI1, I1 = 2 lambda^2 + lambda^-4."""
    lam = np.asarray(stretch, np.float64)
    c = np.asarray(coefficients, np.float64).ravel()
    i1 = 2.0 * lam ** 2 + lam ** -4
    dw = sum((i + 1) * ci * (i1 - 3.0) ** i for i, ci in enumerate(c))
    return 2.0 * (lam ** 2 - lam ** -4) * dw


TARGETS = {"uniaxial": uniaxial_cauchy_stress, "plane_strain": plane_strain_cauchy_stress,
           "pure_shear": plane_strain_cauchy_stress, "equibiaxial": equibiaxial_cauchy_stress}


def read_material_json(path):
    """C_i0 (MPa) from a material JSON (keys tried: coefficients_mpa, C_i0, coefficients,
    possibly nested under 'material' or 'media')."""
    with open(path) as fh:
        data = json.load(fh)
    for node in (data, data.get("material", {}) if isinstance(data, dict) else {},
                 data.get("media", {}) if isinstance(data, dict) else {}):
        if isinstance(node, dict):
            for key in ("coefficients_mpa", "C_i0", "C_i0_mpa", "coefficients"):
                if key in node:
                    c = np.asarray(node[key], float).ravel()
                    if c.size and np.all(np.isfinite(c)):
                        return c
    raise ABInputError(f"{path}: no C_i0 coefficients found (expected key 'coefficients_mpa' or 'C_i0')")


def read_curve_csv(path):
    """Target curve (stretch, stress MPa) from a CSV with header 'stretch,stress_mpa'."""
    try:
        data = np.genfromtxt(path, delimiter=",", names=True)
        lam, sig = np.atleast_1d(data["stretch"]), np.atleast_1d(data["stress_mpa"])
    except (OSError, ValueError, KeyError) as exc:
        raise ABInputError(f"{path}: expected a CSV with columns stretch,stress_mpa ({exc})") from None
    if len(lam) < 2 or not np.all(np.isfinite(lam)) or not np.all(np.isfinite(sig)) or np.any(np.diff(lam) <= 0):
        raise ABInputError(f"{path}: need >= 2 rows with increasing finite stretch and finite stress")
    return lam, sig


@dataclass
class UniaxialBlock:
    """An equilibrated agent block prepared for the uniaxial test."""
    tissue: object
    left: np.ndarray    # bool (M,) grip agents at x_min
    right: np.ndarray   # bool (M,) grip agents at x_max
    middle: np.ndarray  # bool (M,) agents between the grips
    area0: float        # seeded cross-section Ly Lz (mm^2)
    sy0: float
    sz0: float
    seeded: np.ndarray = field(repr=False, default=None)
    area_y0: float = 0.0  # seeded y-face area Lx Lz (mm^2; pure shear's lateral reaction)


def make_block(size=(0.5, 0.3, 0.3), radius=0.015, min_distance=None, cutoff=1.5, seed=0, grip=2.0,
               rest_length="contact"):
    """Seed and bond a block [0, Lx] x [0, Ly] x [0, Lz] (mm) of agents of ``radius``;
    grips are the agents within grip x radius of x = 0 and x = Lx.

    The block is cut from a Poisson-disc sample of a larger box (SAMPLE_PADDING x the
    distance beyond every face), as the vessel's wall is cut from a sample of its bounding
    box. A sample bounded by the block's own faces packs its faces more densely (nothing
    competes from outside), and relaxing those agents away from the mirror walls crowds
    the interior: 7.87 against 9.0 R^3 per agent at r = 0.045 mm, a network ~20 % stiffer
    than the vessel's, which showed as a low agent stress in the vessel."""
    size = np.asarray(size, float)
    d = default_min_distance(radius) if not min_distance else float(min_distance)
    pad = SAMPLE_PADDING * d
    p = seed_poisson_disc(lambda q: np.all((q >= 0.0) & (q <= size), axis=1), -pad * np.ones(3), size + pad, d,
                          seed=seed)
    if rest_length != "contact":
        # As the pipeline prepares the vessel: overlaps resolved by repulsion alone inside
        # mirror walls, then bonds at their relaxed lengths (a stress-free reference block).
        p, _ = relax_overlaps(p, radius, box_mirror_walls(p, [0, 0, 0], size, 2 * radius))
    t = make_tissue(p, radius, cutoff=cutoff, rest_length="initial" if rest_length != "contact" else "contact")
    x = t.positions[:, 0]
    g = grip * radius
    left = x < g
    right = x > size[0] - g
    middle = ~(left | right)
    if left.sum() < 3 or right.sum() < 3 or middle.sum() < 10:
        raise ABInputError("calibration: block too small for grips; make it longer or the agents smaller")
    y, z = t.positions[middle, 1], t.positions[middle, 2]
    return UniaxialBlock(t, left, right, middle, float(size[1] * size[2]), float(y.std()), float(z.std()),
                         t.positions.copy(), float(size[0] * size[2]))


def _section(block, mode="uniaxial", stretch=1.0):
    pm = block.tissue.positions[block.middle]
    if mode == "pure_shear":
        return block.area0 / stretch
    if mode == "equibiaxial":
        return block.area0 * stretch * pm[:, 2].std() / block.sz0
    lateral_z = 1.0 if mode == "plane_strain" else pm[:, 2].std() / block.sz0
    return block.area0 * (pm[:, 1].std() / block.sy0) * lateral_z


def _reaction(block, f):
    """Mean tensile grip reaction (N) from the agent forces f (M,3)."""
    return 0.5 * (f[block.left, 0].sum() - f[block.right, 0].sum())


def _lateral_reaction(faces, f):
    """Mean tensile reaction (N) on the held y faces (bottom, top) from the forces f (M,3)."""
    bottom, top = faces
    return 0.5 * (f[bottom, 1].sum() - f[top, 1].sum())


def _basis_row(block, field, nl, mode, faces, area, area_y):
    """The linear fit data at the current configuration: (H, G (6,)) MPa with the test's
    stress = H + G c (H: repulsion plus the volumetric term; G_k: bond term k at c_k = 1)."""
    t = block.tissue
    unit = [ForceField(np.eye(6)[k], B=field.B, rest_length=field.rest_length,
                       bond_compression=field.bond_compression) for k in range(6)]
    hertz_only = ForceField(np.zeros(6), B=field.B, rest_length=field.rest_length,
                            bond_compression=field.bond_compression)
    fixed_part = ForceField(np.zeros(6), B=field.B, rest_length=field.rest_length,
                            bond_compression=field.bond_compression, volume_modulus=field.volume_modulus,
                            agent_volume=field.agent_volume)

    def stress(ff):  # the test's stress (MPa) from forces ff
        s = _reaction(block, ff) / area
        return s - _lateral_reaction(faces, ff) / area_y if mode == "pure_shear" else s
    h0 = stress(tissue_forces(t, hertz_only, nlist=nl))
    h = stress(tissue_forces(t, fixed_part, nlist=nl)) if field.volumetric else h0
    return h, [stress(tissue_forces(t, u, nlist=nl)) - h0 for u in unit]


def run_uniaxial(block, field, stretches, tol=1e-3, max_iterations=20000, basis=False, mode="uniaxial"):
    """Stretch the block through ``stretches`` (first must be 1.0: free equilibration).
    Returns dict with per-stretch boundary stress (MPa), force (N), area (mm^2), virial
    stresses (sphere and volume-consistent, xx, MPa), and if ``basis`` the linear fit data
    H (MPa) and G (S,6) MPa: stress = H + G c at the equilibrated configurations.

    Pure shear: the y faces are held at 1/lambda, so they carry a reaction; the stress is
    the deviatoric sigma_xx - sigma_yy (the incompressible material's plane-strain stress,
    whatever the pressure), with sigma_yy = lateral reaction / (Lx lambda Lz)."""
    t = block.tissue
    t.positions[...] = block.seeded
    t.invalidate()
    t.mobile[...] = True
    nl = NeighbourList(t)  # one list for the whole test (rebuilt in place when the agents have moved)
    out = {k: [] for k in ("stretch", "stress_mpa", "sigma_xx_mpa", "sigma_yy_mpa", "force_n", "area_mm2",
                           "virial_sphere_xx_mpa",
                           "virial_volume_xx_mpa", "virial_bound_mpa", "lateral_stretch_y", "lateral_stretch_z",
                           "iterations", "converged")}
    H, G = [], []
    xl = None
    faces = None
    prev = 1.0
    for j, lam in enumerate(stretches):
        if j == 0:
            if abs(lam - 1.0) > 1e-12:
                raise ABInputError("calibration: the stretch list must start at 1.0")
            rep = equilibrate(t, field, tol=tol, max_iterations=max_iterations, nlist=nl)
            xl = t.positions[block.left, 0].mean()
            t.mobile[block.left | block.right, 0] = False
            g = 2.0 * float(t.radius.mean())
            if mode in ("plane_strain", "pure_shear"):
                # z faces held in their planes: lambda_z = 1
                z = t.positions[:, 2]
                t.mobile[(z < z.min() + g) | (z > z.max() - g), 2] = False
            if mode in ("pure_shear", "equibiaxial"):
                # y faces carried affinely to 1/lambda: the incompressible kinematics the FE
                # trajectories impose on the wall (lambda_theta = lambda, lambda_r = 1/lambda);
                # equibiaxial: to lambda, z free
                y = t.positions[:, 1]
                yc = float(y.mean())
                faces = (y < y.min() + g, y > y.max() - g)
                t.mobile[faces[0] | faces[1], 1] = False
        else:
            t.positions[:, 0] = xl + (lam / prev) * (t.positions[:, 0] - xl)
            if mode == "pure_shear":
                t.positions[:, 1] = yc + (prev / lam) * (t.positions[:, 1] - yc)
            elif mode == "equibiaxial":
                t.positions[:, 1] = yc + (lam / prev) * (t.positions[:, 1] - yc)
            rep = equilibrate(t, field, tol=tol, max_iterations=max_iterations, nlist=nl)
        prev = lam
        f = tissue_forces(t, field, nlist=nl)
        force = _reaction(block, f)
        area = _section(block, mode, lam)
        area_y = block.area_y0 * lam
        syy = _lateral_reaction(faces, f) / area_y if mode == "pure_shear" else 0.0
        length = t.positions[block.right, 0].mean() - t.positions[block.left, 0].mean()
        s_sph = tissue_virial_stress(t, field, nlist=nl)[:, 0, 0].mean()
        s_vol = tissue_virial_stress(t, field, volume=area * length / t.n_agents, nlist=nl)[:, 0, 0].mean()
        x = t.positions[:, 0]
        grip_spread = max(np.ptp(x[block.left]), np.ptp(x[block.right]))
        absreact = 0.5 * (np.abs(f[block.left, 0]).sum() + np.abs(f[block.right, 0]).sum())
        pm = t.positions[block.middle]
        for k, v in (("stretch", lam), ("stress_mpa", force / area - syy), ("sigma_xx_mpa", force / area),
                     ("sigma_yy_mpa", syy), ("force_n", force), ("area_mm2", area),
                     ("virial_sphere_xx_mpa", s_sph), ("virial_volume_xx_mpa", s_vol),
                     ("virial_bound_mpa", grip_spread * absreact / (area * length)),
                     ("lateral_stretch_y", pm[:, 1].std() / block.sy0), ("lateral_stretch_z", pm[:, 2].std() / block.sz0),
                     ("iterations", rep.iterations), ("converged", rep.converged)):
            out[k].append(float(v) if not isinstance(v, bool) else v)
        if basis:
            h, g = _basis_row(block, field, nl, mode, faces, area, area_y)
            H.append(h)
            G.append(g)
    if basis:
        out["H"] = np.array(H)
        out["G"] = np.array(G)
    return out


def calibrate(target_stretch, target_stress, size=(0.5, 0.3, 0.3), radius=0.015, min_distance=None,
              cutoff=1.5, seed=0, B=0.2, rest_length="contact", initial=(0.05, 0, 0, 0, 0, 180.0),
              stretches=None, max_fits=6, tol=1e-3, log=None, mode="uniaxial", bond_compression="none",
              volume_modulus=0.0):
    """Fit bond coefficients c_1..c_6 >= 0 (MPa) so that the block's uniaxial curve matches
    the target (arrays of stretch and Cauchy stress, MPa, interpolated linearly). The
    bond force is linear in c_k for either ``bond_compression`` mode ("none" or "odd", see
    ForceField), so each fit is one non-negative least-squares solve. ``volume_modulus``
    (MPa): the volumetric term's K, held fixed (its agent volume is the block's volume per
    agent). Returns a result dict (coefficients, curves, RMS error, history)."""
    lam_t = np.asarray(target_stretch, float)
    sig_t = np.asarray(target_stress, float)
    if stretches is None:
        stretches = np.linspace(1.0, min(1.3, lam_t.max()), 7)
    stretches = np.asarray(stretches, float)
    if stretches.min() < lam_t.min() - 1e-12 or stretches.max() > lam_t.max() + 1e-12:
        raise ABInputError("calibration: the target curve must cover the stretch range of the test")
    target = np.interp(stretches, lam_t, sig_t)
    smax = float(np.abs(target).max())
    if not smax > 0:
        raise ABInputError("calibration: the target stress is zero everywhere")
    block = make_block(size, radius, min_distance, cutoff, seed, rest_length=rest_length)
    agent_volume = float(np.prod(size)) / block.tissue.n_agents
    c = np.asarray(initial, float)
    history = []
    best = None
    t0 = time.perf_counter()
    for it in range(max_fits):
        field = ForceField(c, B=B, rest_length=rest_length, bond_compression=bond_compression,
                           volume_modulus=volume_modulus, agent_volume=agent_volume)
        res = run_uniaxial(block, field, stretches, tol=tol, basis=True, mode=mode)
        stress = np.asarray(res["stress_mpa"])
        rms = float(np.sqrt(np.mean((stress - target) ** 2)))
        history.append({"coefficients_mpa": c.tolist(), "rms_mpa": rms, "rms_pct_of_max": 100 * rms / smax})
        if log:
            log(f"fit {it}: c = {np.array2string(c, precision=4)}  RMS = {100 * rms / smax:.2f} % of max")
        if best is None or rms < best[0]:
            best = (rms, c.copy(), res)
        if it > 0 and (rms > 0.98 * history[-2]["rms_mpa"] or rms < 1e-3 * smax):
            break
        rhs = target - res["H"]
        scale = np.abs(res["G"]).max(axis=0)
        scale[scale == 0] = 1.0
        sol, _ = nnls(res["G"] / scale, rhs)
        c = sol / scale
    rms, c, res = best
    return {"coefficients_mpa": c.tolist(), "B_mpa": B, "rest_length": rest_length, "mode": mode,
            "bond_compression": bond_compression, "volume_modulus_mpa": float(volume_modulus),
            "agent_volume_mm3": agent_volume, "poisson_ratio": _poisson_ratio(res, mode),
            "volume_ratio": volume_ratio(res, mode).tolist(),
            "stretch": res["stretch"], "target_stress_mpa": target.tolist(), "block_stress_mpa": res["stress_mpa"],
            "sigma_xx_mpa": res["sigma_xx_mpa"], "sigma_yy_mpa": res["sigma_yy_mpa"],
            "virial_volume_xx_mpa": res["virial_volume_xx_mpa"], "virial_sphere_xx_mpa": res["virial_sphere_xx_mpa"],
            "virial_bound_mpa": res["virial_bound_mpa"], "lateral_stretch_y": res["lateral_stretch_y"],
            "lateral_stretch_z": res["lateral_stretch_z"], "area_mm2": res["area_mm2"], "force_n": res["force_n"],
            "converged": res["converged"], "rms_error_mpa": rms, "rms_pct_of_max": 100 * rms / smax,
            "target_max_mpa": smax, "history": history,
            "block": {"size_mm": list(map(float, size)), "radius_mm": radius, "agents": block.tissue.n_agents,
                      "bonds": block.tissue.n_bonds, "cutoff": cutoff, "seed": seed,
                      "min_distance_mm": default_min_distance(radius) if not min_distance else min_distance},
            "wall_s": time.perf_counter() - t0}


def volume_ratio(res, mode):
    """Block volume ratio J per stretch: lambda x lateral stretch(es) (plane strain:
    lambda lambda_y; uniaxial: lambda lambda_y lambda_z; equibiaxial: lambda^2 lambda_z;
    pure shear: 1 by construction)."""
    lam = np.asarray(res["stretch"])
    if mode == "pure_shear":
        return np.ones_like(lam)
    if mode == "equibiaxial":
        return lam * lam * np.asarray(res["lateral_stretch_z"])
    j = lam * np.asarray(res["lateral_stretch_y"])
    return j * np.asarray(res["lateral_stretch_z"]) if mode == "uniaxial" else j


def _poisson_ratio(res, mode):
    """Small-strain Poisson's ratio at the first stretch above 1: r = -ln(lateral
    stretch)/ln(lambda) (y faces; the y and z mean in uniaxial mode) is nu in uniaxial
    tension and nu / (1 - nu) in plane strain; NaN in pure shear and equibiaxial tension."""
    lam = np.asarray(res["stretch"])
    k = int(np.argmax(lam > 1.0))
    if mode in ("pure_shear", "equibiaxial") or not lam[k] > 1.0:
        return float("nan")
    lat = res["lateral_stretch_y"][k]
    if mode == "uniaxial":
        lat = math.sqrt(lat * res["lateral_stretch_z"][k])
    r = -math.log(lat) / math.log(lam[k])
    return float(r if mode == "uniaxial" else r / (1.0 + r))


# ------------------------------------------------------------------ multi-test calibration
@dataclass
class VirtualTest:
    """One virtual test of a multi-test calibration: ``mode`` (a key of TARGETS), the
    stretches (first 1.0) and a weight of its rows in the fit."""
    mode: str
    stretches: tuple
    weight: float = 1.0


#: the wall's modes: plane strain to 1.2, uniaxial (free lateral faces: the Poisson effect),
#: equibiaxial, and the small-stretch range 1.0-1.1 where the outer wall sits, finer
DEFAULT_TESTS = (VirtualTest("plane_strain", (1.0, 1.05, 1.1, 1.15, 1.2)),
                 VirtualTest("uniaxial", (1.0, 1.05, 1.1, 1.15, 1.2)),
                 VirtualTest("equibiaxial", (1.0, 1.05, 1.1, 1.15)),
                 VirtualTest("plane_strain", (1.0, 1.025, 1.05, 1.075, 1.1)))


def stretch_weights(stretch, target, stretch_range, outside=0.25, floor=0.25):
    """Row weights (S,) of a test: 1 / max(|target|, floor x max|target|) (relative errors,
    as the binned inaccuracy measures them), times ``outside`` for stretches outside the
    scene's ``stretch_range`` (lo, hi)."""
    lam = np.asarray(stretch, float)
    t = np.abs(np.asarray(target, float))
    w = 1.0 / np.maximum(t, floor * t.max())
    lo, hi = stretch_range
    return w * np.where((lam >= lo - 1e-12) & (lam <= hi + 1e-12), 1.0, outside)


def solve_bond_law(G, rhs, rule):
    """c (6,) minimising |G c - rhs| (rows already weighted) with every c_k >= 0 (``rule``
    "nonnegative": NNLS) or with the bond polynomial >= 0 and non-decreasing on the grid of
    ``forcefield.MONOTONE_GRID`` ("monotone": SLSQP from the NNLS solution)."""
    scale = np.abs(G).max(axis=0)
    scale[scale == 0] = 1.0
    a = G / scale
    y0, _ = nnls(a, rhs)
    if rule == "nonnegative":
        return y0 / scale
    p, d = bond_law_rows(MONOTONE_GRID)
    cons = np.vstack([p[1:], d]) / scale  # p(0) = 0 always
    norm = np.abs(cons).max(axis=1, keepdims=True)
    cons = cons / norm
    res = minimize(lambda y: 0.5 * np.sum((a @ y - rhs) ** 2), y0, jac=lambda y: a.T @ (a @ y - rhs),
                   constraints=[{"type": "ineq", "fun": lambda y: cons @ y, "jac": lambda y: cons}],
                   method="SLSQP", options={"maxiter": 500, "ftol": 1e-14})
    y = res.x if res.success and np.all(cons @ res.x >= -1e-10) else y0
    c = y / scale
    if monotone_violation(c) > 0:  # SLSQP's tolerance: pull back towards the feasible NNLS point
        for f in np.linspace(0.99, 0.0, 100):
            cf = (f * y + (1 - f) * y0) / scale
            if monotone_violation(cf) <= 1e-12:
                return cf
    return c


def _run_tests(block, field, tests, tol):
    """run_uniaxial with basis for every test on the same seeded block: list of results."""
    return [run_uniaxial(block, field, np.asarray(t.stretches, float), tol=tol, basis=True, mode=t.mode)
            for t in tests]


def _fit_rows(tests, runs, targets, weights):
    """Stacked weighted fit rows (G, rhs) and the weighted residual of the runs' stresses."""
    G = np.vstack([w[:, None] * t.weight * r["G"] for t, r, w in zip(tests, runs, weights)])
    rhs = np.concatenate([w * t.weight * (y - r["H"]) for t, r, y, w in zip(tests, runs, targets, weights)])
    res = np.concatenate([w * t.weight * (np.asarray(r["stress_mpa"]) - y)
                          for t, r, y, w in zip(tests, runs, targets, weights)])
    return G, rhs, res


def _lateral_error(tests, runs):
    """RMS relative error of the uniaxial tests' lateral strain against the incompressible
    lambda^-1/2 (the Poisson effect; 0 without a uniaxial test)."""
    err = []
    for t, r in zip(tests, runs):
        if t.mode == "uniaxial":
            lam = np.asarray(r["stretch"])[1:]
            lat = np.sqrt(np.asarray(r["lateral_stretch_y"]) * np.asarray(r["lateral_stretch_z"]))[1:]
            err.append((np.log(lat) + 0.5 * np.log(lam)) / (0.5 * np.log(lam)))
    return float(np.sqrt(np.mean(np.concatenate(err) ** 2))) if err else 0.0


def _fit_at_modulus(block, material, tests, rule, field_args, volume_modulus, stretch_range, max_fits, tol,
                    log):
    """Iterated fit of c at a fixed volume modulus: (score, c, runs, history)."""
    targets = [TARGETS[t.mode](material, t.stretches) for t in tests]
    weights = [stretch_weights(t.stretches, y, stretch_range) for t, y in zip(tests, targets)]
    c = np.asarray(field_args.pop("initial"), float)
    best, history = None, []
    for it in range(max_fits):
        field = ForceField(c, volume_modulus=volume_modulus, coefficient_rule=rule, **field_args)
        runs = _run_tests(block, field, tests, tol)
        G, rhs, res = _fit_rows(tests, runs, targets, weights)
        rms = float(np.sqrt(np.mean(res ** 2)))
        history.append({"coefficients_mpa": c.tolist(), "weighted_rms": rms})
        if log:
            log(f"K {volume_modulus:g}, fit {it}: c = {np.array2string(c, precision=4)}  weighted RMS {rms:.4f}")
        if best is None or rms < best[0]:
            best = (rms, c.copy(), runs)
        if it > 0 and rms > 0.98 * history[-2]["weighted_rms"]:
            break
        c = solve_bond_law(G, rhs, rule)
    field_args["initial"] = best[1]
    return best[0], best[1], best[2], history


def calibrate_tests(material, tests=DEFAULT_TESTS, rule="nonnegative", volume_moduli=(1.0,),
                    stretch_range=(1.0, 1.2), lateral_weight=0.25, size=(0.8, 0.5, 0.5), radius=0.015,
                    min_distance=None, cutoff=1.5, seed=0, B=0.2, rest_length="initial",
                    bond_compression="odd", initial=(0.15, 0, 0, 0, 0, 0), max_fits=6, tol=1e-3, log=None):
    """Fit c_1..c_6 (MPa, under ``rule``: "nonnegative" or "monotone", see ForceField) to the
    incompressible responses of the reduced polynomial with C_i0 ``material`` (MPa) in several
    virtual tests of one seeded block at once (rows weighted by ``stretch_weights``), for each
    volume modulus K of ``volume_moduli`` (MPa); K is then chosen by the weighted stress RMS
    plus ``lateral_weight`` x the RMS relative error of the uniaxial lateral strain against
    the incompressible lambda^-1/2. Returns a record (coefficients, K, per-test curves)."""
    t0 = time.perf_counter()
    material = np.asarray(material, float).ravel()
    block = make_block(size, radius, min_distance, cutoff, seed, rest_length=rest_length)
    agent_volume = float(np.prod(size)) / block.tissue.n_agents
    field_args = {"B": B, "rest_length": rest_length, "bond_compression": bond_compression,
                  "agent_volume": agent_volume, "initial": initial}
    candidates = []
    for k in volume_moduli:
        rms, c, runs, history = _fit_at_modulus(block, material, tests, rule, field_args, float(k),
                                                stretch_range, max_fits, tol, log)
        lateral = _lateral_error(tests, runs)
        candidates.append({"volume_modulus_mpa": float(k), "weighted_rms": rms, "lateral_error": lateral,
                           "score": rms + lateral_weight * lateral, "coefficients_mpa": c.tolist(),
                           "history": history, "runs": runs})
    best = min(candidates, key=lambda d: d["score"])
    return _multi_record(best, candidates, tests, material, rule, stretch_range, block, size, radius,
                         min_distance, cutoff, seed, B, rest_length, bond_compression, agent_volume,
                         time.perf_counter() - t0)


def _multi_record(best, candidates, tests, material, rule, stretch_range, block, size, radius, min_distance,
                  cutoff, seed, B, rest_length, bond_compression, agent_volume, wall_s):
    """The JSON record of calibrate_tests (readable by multiscale.bond_parameters)."""
    curves = []
    for t, r in zip(tests, best["runs"]):
        target = TARGETS[t.mode](material, t.stretches)
        stress = np.asarray(r["stress_mpa"])
        rel = np.abs(stress - target)[1:] / np.abs(target)[1:]
        curves.append({"mode": t.mode, "weight": t.weight, "stretch": list(map(float, t.stretches)),
                       "target_stress_mpa": target.tolist(), "block_stress_mpa": stress.tolist(),
                       "virial_volume_xx_mpa": r["virial_volume_xx_mpa"],
                       "lateral_stretch_y": r["lateral_stretch_y"], "lateral_stretch_z": r["lateral_stretch_z"],
                       "volume_ratio": volume_ratio(r, t.mode).tolist(), "poisson_ratio": _poisson_ratio(r, t.mode),
                       "max_relative_error_pct": float(100 * rel.max()),
                       "mean_relative_error_pct": float(100 * rel.mean()), "converged": r["converged"]})
    return {"coefficients_mpa": best["coefficients_mpa"], "coefficient_rule": rule,
            "volume_modulus_mpa": best["volume_modulus_mpa"], "B_mpa": B, "rest_length": rest_length,
            "bond_compression": bond_compression, "mode": "multi", "agent_volume_mm3": agent_volume,
            "target_C_i0_mpa": material.tolist(), "stretch_range": list(map(float, stretch_range)),
            "tests": curves, "lateral_error": best["lateral_error"], "weighted_rms": best["weighted_rms"],
            "candidates": [{k: v for k, v in c.items() if k != "runs"} for c in candidates],
            "block": {"size_mm": list(map(float, size)), "radius_mm": radius, "agents": block.tissue.n_agents,
                      "bonds": block.tissue.n_bonds, "cutoff": cutoff, "seed": seed,
                      "min_distance_mm": default_min_distance(radius) if not min_distance else min_distance},
            "wall_s": wall_s}
