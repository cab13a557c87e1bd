# Everything runs inside .venv/ in the repository root; every target installs what it needs first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test bench docs clean

# setup.py builds the native kernel (src/dloshape/models/kernels/): its sources re-run the install.
$(STAMP): pyproject.toml constraints.txt setup.py src/dloshape/models/_fastlstm.c src/dloshape/models/kernel_build.py
	@bash scripts/ensure-gl.sh
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt -e ".[render,dev,ray,perception,gym,rerun,ros]"
	@touch $(STAMP)

install: $(STAMP)

demo: install
	$(BIN)/dloshape demo

test: install
	$(BIN)/ruff check src tests
	$(BIN)/mypy
	$(BIN)/lint-imports
	$(BIN)/pytest -q --durations=15

bench: install
	$(BIN)/dloshape bench sim --json --results docs/results
	$(BIN)/dloshape bench model --json --results docs/results
	$(BIN)/dloshape bench mpc --json --checkpoint src/dloshape/pretrained/default.pt --results docs/results
	$(BIN)/dloshape bench collect --json --episodes 40 --results docs/results

# docs/cli.md is rendered from the parser (a test fails when it is not current).
docs: install
	$(BIN)/python -m dloshape.cli.docs > docs/cli.md.tmp && mv docs/cli.md.tmp docs/cli.md

clean:
	rm -rf $(VENV) dloshape-demo .pytest_cache .mypy_cache .ruff_cache build src/dloshape/models/kernels
