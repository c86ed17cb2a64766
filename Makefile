# Two commands do everything on a fresh clone: `make demo` and `make test`. Both create .venv and
# install the package (with its test extra) on first use; nothing but Python 3.11 and make is needed.
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
REPORT ?= out/demo

.PHONY: demo test bench clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/companion demo --report $(REPORT)

test: $(STAMP)
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/companion bench --out out/bench
	$(BIN)/sitl bench --out out/bench
	$(BIN)/mavlink-bridge bench --out out/bench

clean:
	rm -rf $(VENV) out .pytest_cache
