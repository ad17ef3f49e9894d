# make demo: the main job (emulated vehicle + live aligner + dashboard; ARGS="--headless" for JSON lines).
# make test: the whole suite (what CI runs); make test-fast: all but the tests marked slow
# (under a minute, the loop while editing). All build or reuse .venv from pyproject.toml.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup test test-fast demo clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
	$(BIN)/python -m pip install -q -e '.[test]'
	@touch $(STAMP)

# --dist loadgroup: tests spread one by one, except a group (pytest.mark.xdist_group) that
# shares an expensive module fixture and runs on one worker (the quick bench in test_bench)
test: setup
	$(BIN)/python -m pytest -n 2 --dist loadgroup tests

test-fast: setup
	$(BIN)/python -m pytest -n 2 --dist loadgroup -m "not slow" tests

demo: setup
	$(BIN)/aligner demo $(ARGS)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
