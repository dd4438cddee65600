# Two entry points: `make demo` (set up + main job) and `make test` (set up + test suite), both from the lock.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
LOCK   := requirements/lock.txt
# The pip and pip-tools that made the lock (pip-compile's output depends on them).
PIP_VERSION      := 26.3.1
PIP_TOOLS_VERSION := 7.7.0
# `make test-latest` keeps torch at the CPU build on this project's machines' disk: any newer torch reachable here
# is a multi-GB CUDA build. tests/test_kernels.py runs the engine without the private torch APIs a newer torch
# may drop.
LATEST_TORCH ?= 2.13.0

.PHONY: demo test test-latest lock lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q pip==$(PIP_VERSION)

# Exactly the locked versions, hashes checked, nothing resolved; then hatrl itself (editable) without touching them.
$(STAMP): $(BIN)/python $(LOCK) pyproject.toml
	$(BIN)/pip install -q --require-hashes --no-deps -r $(LOCK)
	$(BIN)/pip install -q --no-deps --no-build-isolation -e .
	$(BIN)/pip check
	touch $(STAMP)

demo: $(STAMP)
	MUJOCO_GL=egl $(BIN)/hatrl demo --out demo

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 tests

# The suite on the newest versions pyproject.toml's ranges allow, in a venv of its own (not part of CI: landing
# must not depend on the registry's day). Prints the versions it got.
test-latest:
	rm -rf .venv-latest
	$(PYTHON) -m venv .venv-latest
	.venv-latest/bin/python -m pip install -q --upgrade pip
	echo "torch==$(LATEST_TORCH)" > .venv-latest/constraints.txt
	.venv-latest/bin/pip install -q --upgrade --upgrade-strategy eager -c .venv-latest/constraints.txt -e ".[dev]"
	.venv-latest/bin/pip check
	.venv-latest/bin/python -c "import importlib.metadata as m; print('test-latest:', ', '.join(f'{p} {m.version(p)}' for p in ('torch', 'numpy', 'mujoco', 'gymnasium', 'stable-baselines3', 'matplotlib', 'tensorboard', 'pytest')))"
	MUJOCO_GL=egl .venv-latest/bin/python -m pytest -n 2 tests

# Refresh the lock: the newest versions the ranges allow (torch as requirements/lock.in pins it), with hashes.
# Then `make test` reinstalls from it.
lock:
	rm -rf .venv-lock
	$(PYTHON) -m venv .venv-lock
	.venv-lock/bin/python -m pip install -q pip==$(PIP_VERSION) pip-tools==$(PIP_TOOLS_VERSION)
	.venv-lock/bin/pip-compile --quiet --upgrade --generate-hashes --allow-unsafe --strip-extras \
	  --no-emit-index-url --no-emit-find-links --extra dev --output-file $(LOCK) pyproject.toml requirements/lock.in

# ruff, and the import contracts (the layers; pyproject.toml's [tool.importlinter]).
lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks tools
	$(BIN)/lint-imports

bench: $(STAMP)
	$(BIN)/python benchmarks/ppo_vs_sb3.py

clean:
	rm -rf $(VENV) .venv-latest .venv-lock demo
