"""Equilibration checkpoints in HDF5: a writer to pass as ``equilibrate(checkpoint=...)``
and the reader that gives the state to resume from (``equilibrate(state=...)``).

File layout: datasets ``positions`` (M,3) mm and ``velocity`` (M,3); attributes
``iteration``, ``dt``, ``alpha``, ``n_pos`` (FIRE's state) and ``fingerprint`` (sha1 of the
tissue's reference, mobility and radii, the force field and the method: a checkpoint is
only resumed on the problem it was written for). The writer writes the path it is given;
callers that need an atomic file wrap it.
"""
import hashlib
from dataclasses import replace

import h5py
import numpy as np

from .errors import ABInputError
from .fire import fire_init

_STATE_ATTRS = ("iteration", "dt", "alpha", "n_pos")


def fingerprint(tissue, field, method):
    """sha1 hex digest identifying the relaxation problem (module docstring)."""
    h = hashlib.sha1()
    for a in (tissue.reference, tissue.mobile, tissue.radius, field.coefficients):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(f"{field.B}|{field.rest_length}|{field.bond_compression}|{field.volume_modulus}|{field.agent_volume}|"
             f"{method}".encode())
    return h.hexdigest()


def checkpoint_writer(path, tissue, field, method="fire"):
    """A ``checkpoint(tissue, state, iteration)`` callable for ``equilibrate`` that writes
    the tissue's positions and the FIRE state to ``path`` (HDF5, module docstring)."""
    fp = fingerprint(tissue, field, method)

    def write(tissue, state, iteration):
        with h5py.File(path, "w") as f:
            f.create_dataset("positions", data=tissue.positions)
            f.create_dataset("velocity", data=state.velocity)
            for k in _STATE_ATTRS:
                f.attrs[k] = getattr(state, k)
            f.attrs["fingerprint"] = fp
    return write


def load_checkpoint(path, tissue, field, method="fire", fire=None):
    """Read a checkpoint written by :func:`checkpoint_writer`: sets the tissue's positions
    (and invalidates its neighbour lists) and returns the ``fire.FireState`` to pass as
    ``equilibrate(state=...)``; ``fire`` as in ``equilibrate``. Raises ABInputError if the
    file belongs to another tissue, force field or method."""
    with h5py.File(path, "r") as f:
        if f.attrs.get("fingerprint") != fingerprint(tissue, field, method):
            raise ABInputError(f"checkpoint {path} belongs to another tissue/force field/method; "
                               "delete it or pass another checkpoint path")
        tissue.positions[...] = f["positions"][()]
        velocity = f["velocity"][()]
        values = {k: f.attrs[k].item() for k in _STATE_ATTRS}
    tissue.invalidate()
    return replace(fire_init(tissue, field, fire), velocity=velocity, **values)
