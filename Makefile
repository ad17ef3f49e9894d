# make demo: the main job (emulated vehicle + live aligner + dashboard; ARGS="--headless" for JSON lines).
# make test: the whole suite. Both build or reuse .venv from pyproject.toml.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup test demo clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
	$(BIN)/python -m pip install -q -e '.[test]'
	@touch $(STAMP)

test: setup
	$(BIN)/python -m pytest -n 2 --dist loadgroup tests

demo: setup
	$(BIN)/aligner demo $(ARGS)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
