# The two set-up commands (README): `make repro` and `make test`. Both bootstrap .venv if missing.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# stages run `python ...`: make it the venv's
export PATH := $(CURDIR)/$(BIN):$(PATH)

# The application's dependencies: requirements.lock pins every package by version and hash (Python 3.11,
# Linux x86-64, torch's CPU wheel, the dev, ray and mf4 extras). pyproject.toml keeps ranges for library users.
LOCK := requirements.lock
UV_VERSION := 0.13.15
# torch==2.13.0+cpu is not on PyPI: pip takes it from a local wheel folder ($$PIP_FIND_LINKS) when that holds
# it, else from PyTorch's CPU index (TORCH_INDEX=... to use a mirror).
TORCH_INDEX ?= $(if $(wildcard $(PIP_FIND_LINKS)/torch-2.13.0+cpu-*.whl),,https://download.pytorch.org/whl/cpu)

.PHONY: repro test bench lint lock clean-venv

# INSTALLER=uv (the default: uv installs the lock's wheels in parallel, ~30 s against pip's ~2.5 min on 2 cores,
# the same files by hash) or INSTALLER=pip (pip alone, e.g. where only pip's config reaches your mirror; uv reads
# UV_INDEX_URL / UV_EXTRA_INDEX_URL instead of pip.conf). --compile-bytecode, as pip does: where
# PYTHONDONTWRITEBYTECODE is set, an uncompiled torch costs every stage's process seconds to import
INSTALLER ?= uv
INSTALL_LOCK_uv = $(BIN)/python -m pip install --quiet uv==$(UV_VERSION) && $(BIN)/uv pip install --quiet \
  --python $(BIN)/python --require-hashes --no-deps --compile-bytecode \
  $(if $(TORCH_INDEX),--extra-index-url $(TORCH_INDEX),--find-links $(PIP_FIND_LINKS)) -r $(LOCK)
INSTALL_LOCK_pip = $(BIN)/python -m pip install --quiet --require-hashes --no-deps \
  $(if $(TORCH_INDEX),--extra-index-url $(TORCH_INDEX)) -r $(LOCK)

$(STAMP): $(LOCK) pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV) || python3 -m venv $(VENV)
	$(INSTALL_LOCK_$(INSTALLER))
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	$(BIN)/python -m pip check
	# byte-compile the editable package as pip does for installed ones (start-up of every n2c command)
	$(BIN)/python -m compileall -q pipeline stages bench
	touch $(STAMP)

# `make repro PROFILE=paper` applies profiles/paper.yaml to params.yaml first (`n2c profile apply smoke` to undo);
# `make repro ENGINE=ray` (or local) runs the per-drive stages on that engine (n2c fleet repro), then dvc repro
repro: $(STAMP)
	$(if $(PROFILE),$(BIN)/n2c profile apply $(PROFILE))
	$(if $(ENGINE),$(BIN)/n2c fleet repro --engine $(ENGINE),$(BIN)/dvc repro)

# two workers, one test file each at a time, in the order tests/conftest.py gives (the e2e files share one build)
test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile --no-loadscope-reorder --durations=10

# byte-compile first: the decode bench times whole processes, as an installed n2c runs them
bench: $(STAMP)
	$(BIN)/python -m compileall -q pipeline stages bench
	$(BIN)/python -m bench

# refresh requirements.lock from pyproject.toml's ranges (newest versions the registries serve), then reinstall
lock:
	test -x $(BIN)/python || $(PY) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/python -m pip install --quiet uv==$(UV_VERSION)
	$(BIN)/uv pip compile pyproject.toml --extra dev --extra ray --extra mf4 --generate-hashes \
	  --python-version 3.11 --python-platform x86_64-unknown-linux-gnu --override lock/overrides.txt \
	  $(if $(TORCH_INDEX),--extra-index-url $(TORCH_INDEX),--find-links $(PIP_FIND_LINKS)) \
	  --no-emit-index-url --no-emit-find-links --custom-compile-command 'make lock' -o $(LOCK)

lint: $(STAMP)
	$(BIN)/ruff check .

clean-venv:
	rm -rf $(VENV)
