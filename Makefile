# uvd: two commands do everything on a fresh machine.
#   make demo   set-up, then the main job
#   make test   set-up, then every test (what CI runs, after make lint)
# For the edit-test loop:
#   make check  set-up, lint and types, then the fast tier (under 2 minutes)
#   make lint   ruff check, ruff format --check, mypy
# Set-up is idempotent: a second run checks and downloads nothing. Test tiers (pytest markers
# fast, slow, timing): tests/conftest.py.

SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.uvd-installed

.PHONY: setup sysdeps browser venv models demo test check lint clean

setup: sysdeps venv models

# open3d and pyrealsense2 need libusb-1.0 to import
sysdeps:
	@if ! ldconfig -p | grep -q 'libusb-1.0.so.0'; then \
	  echo "installing libusb-1.0-0 (apt-get)"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null; \
	fi

venv: $(STAMP)

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 11))' || { echo "uvd needs Python >= 3.11"; exit 2; }
	@[ -x $(BIN)/python ] || $(PYTHON) -m venv $(VENV)
	@$(BIN)/pip install -q --upgrade pip
	@$(BIN)/pip install -q -e '.[dev]'
	@touch $(STAMP)

models: $(STAMP)
	@$(BIN)/uvd fetch-models

# the main job: a dry run of the kiosk config end to end (controller simulator, simulated
# wrist camera); prints the report's path
demo: setup
	@$(BIN)/uvd run --config config/kiosk.yaml --dry-run

# the fleet's browser test (tests/fleet) drives Debian's chromium with chromium-driver;
# its namespace test needs iproute2 (ip netns)
browser:
	@if ! command -v chromium >/dev/null || ! command -v chromedriver >/dev/null; then \
	  echo "installing chromium and chromium-driver (apt-get)"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq chromium chromium-driver >/dev/null; \
	fi
	@if ! command -v ip >/dev/null; then \
	  echo "installing iproute2 (apt-get; the namespace test's ip netns)"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq iproute2 >/dev/null; \
	fi

test: setup browser
	@$(BIN)/python -m pytest -q

lint: venv
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

# the fast tier: unit tests in-process (no uvd subprocess, no simulator, no benchmark)
check: setup lint
	@$(BIN)/python -m pytest -q -m "not slow"

clean:
	rm -rf $(VENV) out runs .pytest_cache
