"""The virial's boundary term (`multiscale.measures.boundary_virial`) on a lattice whose
stress is known: a simple cubic block in uniaxial strain along y (x and z held) between two
held faces.

By force balance across any plane y = const the normal stress sigma_yy is the same in every
layer, so the held faces' corrected sigma_yy must equal the interior agents' (whose pair
virial is complete); the plain pair virial of a face agent has only its inward bonds, about
half of it."""
from types import SimpleNamespace

import ab_models
import numpy as np

from multiscale.measures import boundary_virial

R = 0.01          # agent radius, mm
A = 2.0 * R       # lattice spacing: agents in contact, no Hertz force
N = (6, 7, 6)     # agents along x, y, z


class _Slab:
    """The slab's two y faces as its 'lumen': the lever from a point to the nearer face
    plane y = -A/2 or y = top + A/2 (the material's surface, half a spacing outside)."""

    def __init__(self, top):
        self.top = top

    def lumen_offset(self, points, history):
        y = points[:, 1]
        lower = -0.5 * A * (1 - STRAIN)
        upper = self.top + 0.5 * A * (1 - STRAIN)
        out = np.zeros_like(points)
        out[:, 1] = np.where(y < 0.5 * self.top, lower - y, upper - y)
        return out


STRAIN = 0.02


def _compressed_slab():
    g = np.stack(np.meshgrid(*[np.arange(n) * A for n in N], indexing="ij"), -1).reshape(-1, 3)
    t = ab_models.make_tissue(g, R, cutoff=1.5, rest_length="initial")
    field = ab_models.ForceField([0.2, 0, 0, 0, 0, 0], B=0.2, rest_length="initial", bond_compression="odd")
    t.positions[:, 1] *= 1.0 - STRAIN
    y = t.positions[:, 1]
    top = float(y.max())
    faces = (y < 0.5 * A) | (y > top - 0.5 * A)
    t.mobile[faces] = False
    t.mobile[:, [0, 2]] = False  # uniaxial strain: the lateral faces do not bulge
    t.invalidate()
    ab_models.equilibrate(t, field, tol=1e-10, max_iterations=20000)
    return t, field, faces, top


def test_held_faces_carry_the_interior_normal_stress():
    t, field, faces, top = _compressed_slab()
    volume = A ** 3 * (1 - STRAIN)
    plain = ab_models.tissue_virial_stress(t, field, volume=volume)
    forces = ab_models.tissue_forces(t, field)
    history = SimpleNamespace(nodes=np.zeros((2, 3)) + [[-1.0, 0, 0], [1.0, 0, 0]], displacement=np.zeros((1, 2, 3)))
    extra = boundary_virial(_Slab(top), history, t.positions, forces, (faces, np.zeros_like(faces)), volume)
    p = t.positions
    inner = ((p[:, 1] > 1.5 * A) & (p[:, 1] < top - 1.5 * A) & (p[:, 0] > 0.5 * A) & (p[:, 0] < p[:, 0].max() - 0.5 * A)
             & (p[:, 2] > 0.5 * A) & (p[:, 2] < p[:, 2].max() - 0.5 * A))
    face_mid = faces & (p[:, 0] > 0.5 * A) & (p[:, 0] < p[:, 0].max() - 0.5 * A) & (p[:, 2] > 0.5 * A) \
        & (p[:, 2] < p[:, 2].max() - 0.5 * A)
    s_inner = plain[inner, 1, 1]
    assert s_inner.max() < 0 and np.ptp(s_inner) < 1e-9 * abs(s_inner.mean())  # uniform compression
    corrected = plain[face_mid, 1, 1] + extra[face_mid, 1, 1]
    np.testing.assert_allclose(corrected, s_inner.mean(), rtol=1e-8)
    # without the term a face agent has only its inward bonds
    assert np.all(plain[face_mid, 1, 1] > 0.6 * s_inner.mean())
    # the term is zero on the agents that are not held, and symmetric
    assert np.all(extra[~faces] == 0)
    np.testing.assert_allclose(extra, extra.transpose(0, 2, 1))


def test_end_agents_get_the_axial_term_only():
    """An end agent (held axially) gets its axial reaction times its distance to the end plane."""
    positions = np.array([[0.1, 1.5, 0.0], [0.9, 1.6, 0.0]])
    forces = np.array([[-2.0, 0.3, 0.1], [1.5, -0.2, 0.0]])
    history = SimpleNamespace(nodes=np.array([[0.0, 1.4, 0.0], [1.0, 1.4, 0.0]]), displacement=np.zeros((1, 2, 3)))
    ends = np.array([True, True])
    out = boundary_virial(_Slab(1.0), history, positions, forces, (np.zeros(2, bool), ends), 0.5)
    # agent 0: plane x = 0, lever -0.1, reaction +2.0 -> sigma_xx = -0.1 * 2.0 / 0.5
    np.testing.assert_allclose(out[0], np.diag([-0.4, 0.0, 0.0]), atol=1e-15)
    # agent 1: plane x = 1, lever +0.1, reaction -1.5 -> sigma_xx = 0.1 * -1.5 / 0.5
    np.testing.assert_allclose(out[1], np.diag([-0.3, 0.0, 0.0]), atol=1e-15)
