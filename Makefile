# The two commands a newcomer needs: `make run` and `make test`. Both install on first use.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install run test lint bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install -e '.[dev,bench]'
	touch $(STAMP)

# The full local deployment (compose.yaml as local processes); Ctrl-C stops it.
run: $(STAMP)
	$(BIN)/mrcf up

test: $(STAMP)
	$(BIN)/pytest

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/mrcf experiment --mission missions/construction-9.json --loss 0,0.1,0.2,0.3,0.4,0.5 --failures 0,1,2 --seeds 100 --out out/construction-9

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
