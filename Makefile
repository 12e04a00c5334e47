# Set-up and the everyday commands. Everything installs into .venv on first use.
#   make test      install (first time) and run the tests (the fast tier)
#   make test-slow the slow tier: sweeps, launchers, the README's commands, reruns
#   make run       install (first time) and run the main job on the synthetic world
# TORCH picks the torch build: the default pins the release the project is tested with; for a
# specific CUDA or CPU build, pass e.g. TORCH="torch==2.13.0 --index-url <your wheel index>".
PYTHON ?= python3
VENV ?= .venv
TORCH ?= torch==2.13.0
BIN := $(VENV)/bin

.PHONY: install test test-slow lint run prepare
install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install $(TORCH)
	$(BIN)/pip install -e ".[dev,optuna]"
	touch $@

test: install
	$(BIN)/pytest -q --durations=15

test-slow: install
	$(BIN)/pytest -q -m slow --durations=15

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

prepare: install
	$(BIN)/python prepare.py

run: install
	$(BIN)/python train.py
	$(BIN)/python evaluate.py run_dir=outputs/synthetic/default
