# Quickstart targets; see README.md.
# Python: the active virtual environment, else the project's .venv (made by `make setup`).
# `make test PYTHON=python3` uses another interpreter.
PYTHON ?= $(shell bash scripts/setup.sh --which-python)
export PYTHON
HOST ?= 127.0.0.1
PORT ?= 8000

.PHONY: setup serve test test-all check-shared-libs check-deploy bench

setup:
	bash scripts/setup.sh

# Install what is needed (no root once the Debian libraries are there), then run the job
# service with its embedded worker (SQLite + files).
serve: setup
	$(PYTHON) -m lasst serve --host $(HOST) --port $(PORT)

# The whole default test suite (slow tests and benchmarks excluded); installs Chromium for
# the browser tests and starts PostgreSQL/Redis when they are down.
test: setup
	bash scripts/install-chromium.sh
	bash scripts/start-services.sh
	LASST_REQUIRE_BROWSER=1 $(PYTHON) -m pytest -q

test-all: setup
	bash scripts/install-chromium.sh
	bash scripts/start-services.sh
	LASST_REQUIRE_BROWSER=1 $(PYTHON) -m pytest -q -m ""

# Every compiled extension finds its libraries; the Dockerfile installs their Debian packages.
check-shared-libs: setup
	$(PYTHON) scripts/check-shared-libs

# docker-compose.yml and the Dockerfile, as far as a machine without a Docker engine allows.
check-deploy:
	bash scripts/check-deploy

bench: setup
	$(PYTHON) benchmarks/bench_iteration.py
