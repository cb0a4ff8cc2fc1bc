# `make run` and `make test` do all set-up on a fresh machine.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# Without a GPU the CUDA backend runs on numba's CUDA simulator (small N only).
CUDASIM ?= $(shell nvidia-smi -L >/dev/null 2>&1 && echo 0 || echo 1)
export NUMBA_ENABLE_CUDASIM := $(CUDASIM)
# OpenMPI as root (CI and the dev machines run as root)
export OMPI_ALLOW_RUN_AS_ROOT := 1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM := 1

.PHONY: run test bench clean

$(STAMP): setup.cfg pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[cuda,mpi,plot,test]"
	touch $(STAMP)

run: $(STAMP)
	mkdir -p out
	$(VENV)/bin/particlesim run cube --out out/cube.h5 --overwrite

test: $(STAMP)
	$(PY) -m pytest -q tests

bench: $(STAMP)
	$(PY) -m particlesim.benchmarks

clean:
	rm -rf $(VENV) out .pytest_cache
