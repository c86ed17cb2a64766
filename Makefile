# Two commands do everything on a fresh clone: `make demo` and `make test`. Both create .venv and
# install the package (with its test extra) on first use; nothing but Python 3.11 and make is needed.
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
REPORT ?= out/demo

.PHONY: demo test test-fast lint bench fuzz clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/companion demo --report $(REPORT)

# lint first: CI (make test) enforces ruff and mypy
test: lint
	$(BIN)/python -m pytest

# the unit tier: no flights, no processes (under 30 s), on two workers (pytest-xdist); `make test` runs
# everything in one process, in order: the flights' real-time checks share the machine with nothing else
test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "not slow" -q -n 2

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

# every fuzz target at 10^5 inputs (seeded, bounded, in process); the table goes to out/bench/fuzz.md
fuzz: $(STAMP)
	$(BIN)/python -m tests.fuzz --inputs 100000 --out out/bench

bench: $(STAMP) fuzz
	$(BIN)/companion bench --out out/bench
	$(BIN)/sitl bench --out out/bench
	$(BIN)/mavlink-bridge bench --out out/bench

clean:
	rm -rf $(VENV) out .pytest_cache
