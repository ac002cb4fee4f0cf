# The two commands a newcomer needs: `make run` and `make test`. Both install on first use.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Debian packages: the virtual environment needs venv; the tests need the packet-level
# fault backend's tools (network namespaces, nftables, ping), Debian's chromium and a font
# for the browser tests (driven by Playwright, never a downloaded browser), valgrind for
# `mrcf bench counts`, and the Docker engine and mmdebstrap for the compose test.
BASE_PACKAGES := python3.11-venv
TEST_PACKAGES := nftables iproute2 iputils-ping chromium fonts-dejavu-core valgrind docker.io mmdebstrap

.PHONY: install run test test-packages lint bench clean images compose-test sites-test

install: $(STAMP)

$(STAMP): pyproject.toml
	scripts/system-packages.sh $(BASE_PACKAGES)
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install -e '.[dev,bench]'
	touch $(STAMP)

# The full local deployment (compose.yaml as local processes); Ctrl-C stops it.
run: $(STAMP)
	$(BIN)/mrcf up

test: $(STAMP) test-packages
	$(BIN)/pytest

test-packages:
	scripts/system-packages.sh $(TEST_PACKAGES)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/mrcf experiment --mission missions/construction-9.json --loss 0,0.1,0.2,0.3,0.4,0.5 --failures 0,1,2 --seeds 100 --out out/construction-9

# The image of compose.yaml. Where no image registry is reachable, the base image is built
# from Debian's packages (scripts/build-base-image.sh) and the Python dependencies are
# wheels made here (scripts/build-wheels.sh); elsewhere `docker compose build` is enough.
MRCF_BASE_IMAGE ?= mrcf-base:bookworm

images: $(STAMP)
	scripts/system-packages.sh docker.io mmdebstrap
	scripts/docker-ready.sh
	MRCF_BASE_IMAGE=$(MRCF_BASE_IMAGE) scripts/build-base-image.sh
	scripts/build-wheels.sh $(BIN)/pip
	MRCF_BASE_IMAGE=$(MRCF_BASE_IMAGE) docker compose build

# The compose deployment in containers, alone (tests/test_compose.py; part of `make test`).
compose-test: images
	MRCF_BASE_IMAGE=$(MRCF_BASE_IMAGE) $(BIN)/pytest -s tests/test_compose.py

# Two sites in containers (compose.yaml with compose.sites.yaml: two linked routers, the
# routers' link cut, a router killed and its robots failing over; tests/test_sites.py;
# part of `make test`).
sites-test: images
	MRCF_BASE_IMAGE=$(MRCF_BASE_IMAGE) $(BIN)/pytest -s tests/test_sites.py

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
