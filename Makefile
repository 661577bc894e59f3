# Two commands do all the set-up on a fresh machine:
#   make demo   -> builds .venv, synthesises a dive and tracks the fish end to end (out/demo)
#   make test   -> builds .venv and runs the test suite
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: venv demo test bench bench-scripts clean

$(BIN)/fishtrack: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	# The CPU build of torch first, so that nothing pulls a multi-GB CUDA build.
	$(BIN)/pip install torch==2.13.0
	$(BIN)/pip install -e '.[torch,dask,test]'
	touch $(BIN)/fishtrack

venv: $(BIN)/fishtrack

demo: venv
	$(BIN)/fishtrack demo --out out/demo

test: venv
	$(BIN)/python -m pytest -n 2 --dist loadfile -q -m "not slow"

# make bench: the installed suite (fishtrack bench), figures into benchmarks/results/bench.json
# and bench.png; make bench QUICK=1: tiny sizes, one repeat (a smoke run).
# make bench-scripts: every detailed benchmarks/bench_*.py (QUICK=1 likewise).
bench: venv
	$(BIN)/fishtrack bench $(if $(QUICK),--quick --json benchmarks/results/quick/bench.json,--json benchmarks/results/bench.json --plot benchmarks/results/bench.png)

bench-scripts: venv
	$(BIN)/python -m benchmarks $(if $(QUICK),--quick)

clean:
	rm -rf $(VENV) out
