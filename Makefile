# `make run` and `make test` do all set-up on a fresh machine.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# Without a GPU the CUDA backend runs on numba's CUDA simulator (small N only).
CUDASIM ?= $(shell nvidia-smi -L >/dev/null 2>&1 && echo 0 || echo 1)
export NUMBA_ENABLE_CUDASIM := $(CUDASIM)
# Compiled kernels are cached inside the checkout unless the caller chose a directory: always
# writable, shared by the pytest workers and the MPI ranks, removed by `make clean`.
export PARTICLESIM_CACHE_DIR ?= $(CURDIR)/.cache/particlesim
# OpenMPI as root (CI and the dev machines run as root)
export OMPI_ALLOW_RUN_AS_ROOT := 1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM := 1

.PHONY: run test test-mpi bench clean browser

$(STAMP): setup.cfg pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[cuda,mpi,plot,test]"
	touch $(STAMP)

run: $(STAMP)
	mkdir -p out
	$(VENV)/bin/particlesim run cube --out out/cube.h5 --overwrite --render out/cube.png

# The serial suite, then the MPI suite under every rank count the slab decomposition is
# tested with. The serial suite collects tests/mpi too: that is its P = 1 run (a singleton
# MPI world, as `mpirun -n 1` gives), so the rank counts here start at 2. Compiled kernels are
# cached on disk (particlesim/backend/cache.py), so the ranks and the later rank counts load
# what the earlier runs compiled.
# Every test process gets one numba thread (NUMBA_NUM_THREADS=1: two workers or up to four ranks
# on two cores), so its launchers compile as plain loops, 2.2x faster than parfors; the tests
# that compare thread counts run their 1- and 2-thread cases in a child with 2 threads.
MPI_RANKS ?= 2 3 4
test: export NUMBA_NUM_THREADS ?= 1
test: $(STAMP) browser
	$(PY) -m pytest -q -n 2 --dist loadfile --durations=25 tests
	for p in $(MPI_RANKS); do echo "== mpirun -n $$p"; OMPI_MCA_mpi_yield_when_idle=1 \
	    $(VENV)/bin/mpirun --oversubscribe -n $$p $(PY) -m pytest -q -p no:cacheprovider tests/mpi \
	    || exit 1; done

# The browser tests (tests/test_viewer.py) drive headless Chromium: installed here (Debian
# package chromium) when it is missing and apt-get may run; otherwise this says why and the
# browser tests skip, naming the reason, while the rest of the suite runs.
browser:
	@if command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; then :; \
	elif ! command -v apt-get >/dev/null 2>&1; then \
	    echo "browser: no chromium and no apt-get here: the browser tests will skip"; \
	elif [ "$$(id -u)" = 0 ]; then echo "== installing chromium (the browser tests)"; \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
	    || echo "browser: apt-get install chromium failed: the browser tests will skip"; \
	elif sudo -n true 2>/dev/null; then echo "== installing chromium (the browser tests)"; \
	    (sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
	    || echo "browser: apt-get install chromium failed: the browser tests will skip"; \
	else echo "browser: no chromium, and installing it needs root (apt-get install chromium): the browser tests will skip"; fi

bench: $(STAMP)
	$(PY) -m particlesim.benchmarks

clean:
	rm -rf $(VENV) out .pytest_cache .cache

# Only the MPI suite (e.g. `make test-mpi MPI_RANKS="2 8"`).
test-mpi: $(STAMP)
	for p in $(MPI_RANKS); do echo "== mpirun -n $$p"; OMPI_MCA_mpi_yield_when_idle=1 \
	    $(VENV)/bin/mpirun --oversubscribe -n $$p $(PY) -m pytest -q -p no:cacheprovider tests/mpi \
	    || exit 1; done
