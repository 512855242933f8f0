# Two entry points: `make run` and `make test`. Both bootstrap .venv from nothing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint bench clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade "pip>=24.2"
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

# the compiled kernels first (~1 s when numba's cache holds them, ~1 min once on a fresh machine), compiled once
# here rather than by every worker at the same time
run: $(STAMP)
	$(BIN)/python -c "from servoplan.robot.checking.spheres import warm; warm(); from servoplan.planners.lazy_prm import load_kernels; load_kernels()"
	$(BIN)/servoplan serve --host 127.0.0.1 --port 8000

test: $(STAMP)
	bash tools/test.sh

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python tools/lint_imports.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
