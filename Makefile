# make run   — set up .venv, build the FMUs if missing or stale, run the default leg scenario
# make test  — the same set-up, then the test suite (two pytest-xdist workers, one BLAS thread
#              each: the machines have 2 cores; an idle worker steals queued tests from the
#              other, and the `slow` ones start first: tests/conftest.py; tests/kernels.sh
#              runs it per OpenBLAS kernel)
# make bench — the benchmarks under bench/ (print ratios measured in one run)

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: run test bench fmus setup clean

$(STAMP): pyproject.toml
	@command -v gcc >/dev/null 2>&1 || { apt-get update && apt-get install -y gcc; }
	$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "Python >= 3.11 needed"'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

fmus: $(STAMP)
	$(BIN)/python -m plant_models.build
	$(BIN)/python -m testbench.native_build  # build/native/libtbnative.so, the compiled loop
	$(BIN)/python -m controllers.hzd_native  # build/native/libhzd.so, the biped HZD step
	@# bytecode for every start-up (each CLI subprocess of the tests), even where the
	@# environment sets PYTHONDONTWRITEBYTECODE (Python then still reads .pyc files)
	$(BIN)/python -m compileall -q testbench rigs controllers hil plant_models >/dev/null

run: fmus
	$(BIN)/testbench run scenarios/leg_disturbance.toml --out runs/leg_disturbance.mcap

test: fmus
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -n 2 --dist worksteal --durations=15

bench: fmus
	$(BIN)/python bench/leg_master.py
	$(BIN)/python bench/mcap_logger.py
	$(BIN)/python bench/mu_synth.py

clean:
	rm -rf build runs $(VENV)
