# Every target creates .venv (python3 -m venv + pip install -e ".[dev]") when it is missing
# or older than pyproject.toml, so a fresh clone needs nothing else.
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= out

.PHONY: demo test lint bench experiments figures notebooks clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || python3 -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[dev]"
	touch $@

demo: $(STAMP)
	$(BIN)/mpc4wis regions
	$(BIN)/mpc4wis planes -o $(OUT)/planes.png
	$(BIN)/mpc4wis simulate --scenario maze --planner follow --seed 0 -o $(OUT)/maze.png

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy mpc4wis

test: lint
	$(BIN)/pytest
	MPC4WIS_NB_SIZE=ci $(BIN)/pytest --nbmake notebooks/*.ipynb -p no:cacheprovider

# Regenerate each notebook from its jupytext twin (outputs stay out of git).
notebooks: $(STAMP)
	$(BIN)/jupytext --sync notebooks/*.py

bench: $(STAMP)
	mkdir -p $(OUT)
	$(BIN)/pytest benchmarks --benchmark-only --benchmark-json=$(OUT)/bench.json -p no:randomly

experiments: $(STAMP)
	$(BIN)/pytest -m slow

clean:
	rm -rf $(OUT) .pytest_cache .mypy_cache .ruff_cache .hypothesis
