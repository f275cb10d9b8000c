# Two commands do all the set-up on a fresh machine: `make trial` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SCENARIO ?= lab_2drone
OUT ?= runs/trial
# Ray is needed by the sweep tests (issue 8); it comes from the registry like everything else.
EXTRAS ?= test,ray

.PHONY: venv test lint format trial bench clean

venv: $(STAMP)

# Reinstall only when the project's metadata changes.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[$(EXTRAS)]'
	touch $(STAMP)

# The checks that hold the design: style, formatting, the dependency rule between the five
# packages (contracts in pyproject.toml) and the types (mypy with the pydantic plugin).
lint: venv
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports
	$(BIN)/mypy

format: venv
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

test: lint
	$(BIN)/python -m pytest -q

trial: venv
	$(BIN)/testbed trial $(SCENARIO) --out $(OUT)

bench: venv
	$(BIN)/testbed bench all --out runs/bench

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache .mypy_cache .import_linter_cache
