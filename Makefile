# The two commands of the README, on a fresh clone:
#   make demo   set up everything (system packages where possible, .venv, CPU torch, the package, assets), then
#               run `cadgrasp demo` (the learned pipeline on the bundled held-out scene)
#   make test   the same set-up, then lint, the import contract and the test suite (what CI runs)
# Re-running is cheap: the set-up is redone only when pyproject.toml changes (stamp file .venv/.installed).

PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Headless OpenGL (EGL) for depth rendering; Chromium only for the HTML-view browser test.
APT_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri chromium

.PHONY: test-fast setup system-packages demo demo-oracle test lint bench

setup: $(STAMP)

# Installs the missing system packages when it can (root or passwordless sudo). Without them nothing breaks:
# rendering falls back to MuJoCo ray casting (it says so) and the browser test is skipped.
system-packages:
	@missing=$$(for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -z "$$missing" ]; then exit 0; fi; \
	if [ "$$(id -u)" = 0 ]; then SUDO=; elif sudo -n true 2>/dev/null; then SUDO="sudo -n"; else \
	  echo "note: cannot install $$missing (no root): rendering falls back to ray casting, the browser test is skipped"; \
	  exit 0; fi; \
	($$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq $$missing) || \
	  echo "note: apt-get could not install $$missing: rendering falls back to ray casting, the browser test is skipped"

$(STAMP): pyproject.toml
	$(MAKE) --no-print-directory system-packages
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --disable-pip-version-check torch==2.13.0
	$(BIN)/pip install -q --disable-pip-version-check -e ".[test,meshes]"
	$(BIN)/cadgrasp assets fetch
	touch $@

demo: $(STAMP)
	$(BIN)/cadgrasp demo

demo-oracle: $(STAMP)
	$(BIN)/cadgrasp demo --oracle

lint: $(STAMP)
	$(BIN)/ruff check src tests scripts
	$(BIN)/lint-imports
	$(BIN)/ruff format --check src tests scripts

test: lint
	$(BIN)/python -m pytest

test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "not slow"

bench: $(STAMP)
	$(BIN)/cadgrasp bench eval --trials 100
	$(BIN)/cadgrasp bench eval --trials 100 --mode strict
