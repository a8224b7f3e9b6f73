"""No Numba cache trap: a cached kernel that inlines code from another file is recompiled
when that file changes (ab_models.jit.cached_njit), where plain ``njit(cache=True)`` keeps
its stale machine code; the SELL kernels are built that way."""
import os
import subprocess
import sys

import pytest

from ab_models import jit, sell

DEP = """from numba import njit


@njit(inline="always")
def value():
    return {value}
"""

KERNELS = """import importlib.util
import sys

import dep
from numba import njit

spec = importlib.util.spec_from_file_location("jit", sys.argv[1])  # ab_models/jit.py alone (fast start)
jit = importlib.util.module_from_spec(spec)
spec.loader.exec_module(jit)
cached_njit = jit.cached_njit


def _keyed():
    return dep.value()


def _plain():
    return dep.value()


keyed = cached_njit(_keyed, (dep,))
plain = njit(cache=True)(_plain)
print(keyed(), plain())
"""


def _run(folder, cache):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(folder))
    r = subprocess.run([sys.executable, str(folder / "kernels.py"), jit.__file__], env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout.split()


@pytest.mark.slow
def test_editing_a_dependency_recompiles_the_keyed_kernel_only(tmp_path):
    (tmp_path / "kernels.py").write_text(KERNELS)
    (tmp_path / "dep.py").write_text(DEP.format(value=1))
    assert _run(tmp_path, tmp_path / "cache") == ["1", "1"]
    (tmp_path / "dep.py").write_text(DEP.format(value=2))
    # the plain cached kernel still returns the old value: the trap cached_njit avoids
    assert _run(tmp_path, tmp_path / "cache") == ["2", "1"]


def test_sell_kernels_are_keyed_on_sell_ir_and_kernels():
    stamp = ("source sha256", jit.source_digest([sell.__file__, sell.sell_ir.__file__, sell.kernels.__file__]))
    for kernel in (sell.forces_sell, sell.volumetric_terms_sell):
        assert kernel._cache._cache_file._source_stamp == stamp
