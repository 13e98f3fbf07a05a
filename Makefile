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

# The paper robot on the maze: the paper's baseline-2 and aug-DWA-2 beside our tracker.
demo: $(STAMP)
	$(BIN)/mpc4wis regions
	$(BIN)/mpc4wis planes -o $(OUT)/planes.png
	$(BIN)/mpc4wis experiment --scenarios maze --configs baseline-2,aug-DWA-2,mpc-osqp \
		--runs 1 --jobs 2 -o $(OUT)/demo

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
	$(BIN)/mpc4wis bench --json > $(OUT)/timing.json
	$(BIN)/python benchmarks/bench_budget.py --json $(OUT)/budget.json

experiments: $(STAMP)
	$(BIN)/pytest -m slow

# The figures README embeds (docs/), regenerated from the commands that make them.
figures: $(STAMP)
	$(BIN)/mpc4wis planes -o docs/planes.png
	$(BIN)/mpc4wis experiment --scenarios maze --configs baseline-2,aug-DWA-2,mpc-osqp \
		--runs 1 --jobs 2 -o docs/maze
	$(BIN)/mpc4wis bench --ticks 300 --rounds 5 --plot docs/timing.png | tee docs/timing.txt
	$(BIN)/python benchmarks/bench_budget.py --ticks 300 | tee docs/budget.txt

clean:
	rm -rf $(OUT) .pytest_cache .mypy_cache .ruff_cache .hypothesis
