# Everything runs inside .venv/ in the repository root; every target installs what it needs first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo lint test test-all bench docs figures clean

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

lint: install
	$(BIN)/ruff check src tests
	$(BIN)/mypy
	$(BIN)/lint-imports

# The loop to run while working: everything but the tests marked slow (referees, campaigns, end to end).
test: lint
	$(BIN)/pytest -q -m "not slow" --durations=15

# What CI runs: the same checks and the whole suite, slow tests included.
test-all: lint
	$(BIN)/pytest -q --durations=15

bench: install
	$(BIN)/dloshape bench sim --json --results docs/results
	$(BIN)/dloshape bench model --json --results docs/results
	$(BIN)/dloshape bench mpc --json --checkpoint src/dloshape/pretrained/default.pt --results docs/results
	$(BIN)/dloshape bench collect --json --episodes 40 --results docs/results
	$(BIN)/dloshape bench train --json --results docs/results

# docs/cli.md is rendered from the parser (a test fails when it is not current).
docs: install
	$(BIN)/python -m dloshape.cli.docs > docs/cli.md.tmp && mv docs/cli.md.tmp docs/cli.md

# The README's pictures: the cell (scripts/render_cell.py) and the demo's trial (`dloshape demo`'s
# control.png); about 25 s on 2 cores.
figures: install
	$(BIN)/python scripts/render_cell.py docs/cell.png
	tmp=$$(mktemp -d) && $(BIN)/dloshape demo --no-video --out $$tmp && cp $$tmp/control.png docs/control.png && rm -rf $$tmp

clean:
	rm -rf $(VENV) dloshape-demo .pytest_cache .mypy_cache .ruff_cache build src/dloshape/models/kernels
