# make demo / make test work on a fresh machine with nothing but Python 3.11 and make.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-long test-all lint bench soak clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/topside demo

# The suite: spread over the cores (pytest-xdist; each test starts its own processes on free ports), then
# the tests that judge timing on a quiet machine (marker solo), alone. The long system tests (marker long:
# the seeded soak of the split system) are `make test-long`, which CI runs after this.
test: $(STAMP)
	$(BIN)/python -m pytest -q -n auto -m "not solo and not long"
	$(BIN)/python -m pytest -q -m "solo and not long"

test-long: $(STAMP)
	$(BIN)/python -m pytest -q -m long

# Every test, the long ones too, one at a time (for a machine where parallel runs disturb the timing-sensitive
# system tests).
test-all: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports

bench: $(STAMP)
	$(BIN)/topside bench

soak: $(STAMP)
	$(BIN)/topside soak --minutes 30 --calibrate --out soak-out

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
