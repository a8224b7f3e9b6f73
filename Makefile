# The two commands of the README. Each does all of the set-up first (scripts/setup.sh).
PY := .venv/bin/python
OUT ?= out/paper-default
# One BLAS thread per process: Numba and MPI ranks own the two cores.
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1

.PHONY: setup run test bench

setup:
	bash scripts/setup.sh

run: setup
	$(PY) -m multiscale.experiments.pressurization --ends both --scale default --out $(OUT) --overwrite

test: setup
	$(PY) -m pytest -q

bench: setup
	$(PY) -m multiscale.experiments.benchmarks --fe-linear auto,gmg
