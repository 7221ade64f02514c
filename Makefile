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

.PHONY: demo test lint bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml constraints.txt
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[$(EXTRAS)]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/lgtc demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

bench: $(STAMP)
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[$(EXTRAS),bench]"
	$(BIN)/python benchmarks/env_throughput.py
	$(BIN)/python benchmarks/assign_speed.py
	$(BIN)/python benchmarks/model_latency.py

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info
