# Quickstart targets; see README.md.
# Python: the active virtual environment, else the project's .venv (made by `make setup`).
# `make test PYTHON=python3` uses another interpreter.
PYTHON ?= $(shell bash scripts/setup.sh --which-python)
export PYTHON
HOST ?= 127.0.0.1
PORT ?= 8000

.PHONY: setup installed installed-test serve test test-all check-shared-libs check-deploy bench

# Everything, step by step (each step says what it does).
setup:
	bash scripts/setup.sh

# The setup only when pyproject.toml, package-lock.json or scripts/system-packages.txt changed
# since the last one (their hashes are in .lasst-setup.stamp): a second `make serve` starts at once.
installed:
	bash scripts/setup.sh --if-changed

# The same with the test tools (pytest, Playwright, moto, ...), which running the service does not need.
installed-test:
	LASST_EXTRAS=server,test bash scripts/setup.sh --if-changed

# Install what is needed (no root once the Debian libraries are there), then run the job
# service with its embedded worker (SQLite + files).
serve: installed
	$(PYTHON) -m lasst serve --host $(HOST) --port $(PORT)

# The whole default test suite (slow tests and benchmarks excluded); installs Chromium for
# the browser tests and starts PostgreSQL/Redis when they are down.
test: installed-test
	bash scripts/install-chromium.sh
	bash scripts/start-services.sh
	LASST_REQUIRE_BROWSER=1 $(PYTHON) -m pytest -q

test-all: installed-test
	bash scripts/install-chromium.sh
	bash scripts/start-services.sh
	LASST_REQUIRE_BROWSER=1 $(PYTHON) -m pytest -q -m ""

# The study's smoke tests in WebKitGTK and Firefox ESR (installs them, and Xvfb, from Debian).
test-engines: installed
	bash scripts/install-other-browsers.sh
	bash scripts/start-services.sh
	LASST_REQUIRE_BROWSER=1 $(PYTHON) -m pytest -q -m engines tests/study_app/test_study_engines.py

# Every compiled extension finds its libraries; the Dockerfile installs their Debian packages.
check-shared-libs: installed
	$(PYTHON) scripts/check-shared-libs

# docker-compose.yml and the Dockerfile, as far as a machine without a Docker engine allows.
check-deploy:
	bash scripts/check-deploy

bench: installed
	$(PYTHON) benchmarks/bench_iteration.py
