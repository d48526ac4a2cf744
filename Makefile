# Two commands on a fresh machine (see README.md):
#   make demo   set up, then run the main job (the embedded demo)
#   make test   set up, then run the test suite
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: setup demo test reproduce clean

setup: $(STAMP)

# torch is installed first and pinned: 2.13.0 is the CPU build on this project's machines, and any looser
# request could pull a multi-GB CUDA build. Reinstalls when pyproject.toml changes.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev,export]'
	touch $(STAMP)

demo: setup
	PATH="$(abspath $(BIN)):$$PATH" bash scripts/demo.sh

# The whole study at a chosen scale (docs/reproduce.md): make reproduce PROFILE=default SEEDS=3
# Two steps side by side by default: two one-thread PPO runs do more on two cores than one two-thread run.
PROFILE ?= default
SEEDS ?= 1
JOBS ?= 2
reproduce: setup
	$(BIN)/s2s reproduce --profile $(PROFILE) --seeds $(SEEDS) --jobs $(JOBS)

# One test process per core, each test file on one of them (its module fixtures are built once). The tests
# also run the Ray executor, an extra the demo does not need: installed here.
RAY_STAMP := $(VENV)/.installed-ray-stamp
$(RAY_STAMP): $(STAMP)
	$(BIN)/pip install --quiet -e '.[ray]'
	touch $(RAY_STAMP)

test: setup $(RAY_STAMP)
	$(BIN)/python -m pytest -q -n auto --dist loadfile

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
