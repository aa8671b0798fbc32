# The two set-up commands (README): `make repro` and `make test`. Both bootstrap .venv if missing.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# stages run `python ...`: make it the venv's
export PATH := $(CURDIR)/$(BIN):$(PATH)

.PHONY: repro test bench lint clean-venv

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# torch first, by exact version, so pip takes the CPU wheel and never a CUDA build
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[dev]'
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
	$(BIN)/python -m pytest -q -n 2 --dist loadfile --no-loadscope-reorder

# byte-compile first: the decode bench times whole processes, as an installed n2c runs them
bench: $(STAMP)
	$(BIN)/python -m compileall -q pipeline stages bench
	$(BIN)/python -m bench

lint: $(STAMP)
	$(BIN)/ruff check .

clean-venv:
	rm -rf $(VENV)
