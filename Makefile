# `make demo` and `make test` bootstrap everything on a fresh machine: they create .venv when
# it is missing and install the package with the dev tools and every extra the tests cover.
# torch is pinned by constraints.txt to the CPU build 2.13.0 (never let pip resolve a bare or
# newer torch).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Every extra of pyproject.toml that the test suite exercises.
EXTRAS := dev,scip,mp4,pettingzoo,torchrl,ray,wandb,mlflow,deploy,crazyflie

.PHONY: demo test test-isa lint bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml constraints.txt
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[$(EXTRAS)]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/lgtc demo

# The suite on every core (pytest-xdist; tests sharing a module-scoped fixture stay on one
# worker: tests/conftest.py).
test: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --dist loadgroup

# The tests that compare against figures recorded on another machine, once more with torch's
# scalar CPU kernels (a second instruction set on any machine); CI runs it after `make test`.
test-isa: $(STAMP)
	ATEN_CPU_CAPABILITY=default $(BIN)/python -m pytest -q -m recorded

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

bench: $(STAMP)
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[$(EXTRAS),bench]"
	$(BIN)/python benchmarks/env_throughput.py
	$(BIN)/python benchmarks/assign_speed.py
	$(BIN)/python benchmarks/model_latency.py
	$(BIN)/python benchmarks/expert_labels.py

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info
