# Quickstart targets; see README.md.
PYTHON ?= python3
HOST ?= 127.0.0.1
PORT ?= 8000

.PHONY: setup serve test test-all bench

setup:
	bash scripts/setup.sh

# Install what is needed, then run the job service with its embedded worker (SQLite + files).
serve: setup
	lasst serve --host $(HOST) --port $(PORT)

# The whole default test suite (slow tests and benchmarks excluded); starts PostgreSQL/Redis
# when they are down.
test: setup
	bash scripts/start-services.sh
	LASST_REQUIRE_BROWSER=1 $(PYTHON) -m pytest -q

test-all: setup
	bash scripts/start-services.sh
	LASST_REQUIRE_BROWSER=1 $(PYTHON) -m pytest -q -m ""

bench: setup
	$(PYTHON) benchmarks/bench_iteration.py
