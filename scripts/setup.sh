#!/usr/bin/env bash
# Installs everything the project needs on a fresh Debian 12/13 machine (run as root or
# with sudo available): Debian's dolfinx and scientific stack, OpenBLAS, Mesa's EGL (the
# off-screen renders of pyvista/vtk need no X server with it), then a virtual
# environment made by Debian's own /usr/bin/python3 with --system-site-packages, and the
# project in editable mode. Idempotent: a second run only checks.
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
cd "$here"

debs=(python3-dolfinx-real libopenblas0-pthread python3-numba python3-scipy python3-h5py
      python3-meshio python3-matplotlib python3-tqdm python3-pytest python3-venv python3-pip
      openmpi-bin libegl1 libegl-mesa0 libgl1-mesa-dri)
missing=()
for p in "${debs[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
    echo "setup: installing Debian packages: ${missing[*]}"
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
    $SUDO apt-get update -q
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q "${missing[@]}"
fi

SYS_PY=/usr/bin/python3
if [ ! -x .venv/bin/python ] || ! .venv/bin/python -c "import dolfinx" 2>/dev/null; then
    echo "setup: creating .venv with $SYS_PY --system-site-packages"
    rm -rf .venv
    "$SYS_PY" -m venv --system-site-packages .venv
fi
# pip must never replace Debian's numpy: pin every Debian-provided package to its version.
constraints=.venv/debian-constraints.txt
"$SYS_PY" - > "$constraints" <<'PY'
import importlib.metadata as md
for name in ["numpy", "scipy", "numba", "llvmlite", "h5py", "meshio", "matplotlib", "tqdm"]:
    try:
        print(f"{name}=={md.version(name)}")
    except md.PackageNotFoundError:
        pass
PY
if ! .venv/bin/python -c "import multiscale, pyvista, tomli_w" 2>/dev/null; then
    .venv/bin/python -m pip install -q --no-build-isolation -c "$constraints" -e ".[vtk]"
fi
# A PyPI h5py in the venv would shadow Debian's (built on dolfinx's HDF5) and crash after
# `import dolfinx`; remove it if an earlier install brought one in.
if [ -n "$(ls -d .venv/lib/python3*/site-packages/h5py-*.dist-info 2>/dev/null)" ]; then
    .venv/bin/python -m pip uninstall -q -y h5py
fi
.venv/bin/python -c "import dolfinx, h5py, numpy; assert h5py.__file__.startswith('/usr/lib/'), h5py.__file__"
.venv/bin/python -c "import numpy, dolfinx; print(f'setup: ok (dolfinx {dolfinx.__version__}, numpy {numpy.__version__})')"
