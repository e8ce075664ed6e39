# vbeam: install, test, demo, benchmarks.
PYTHON ?= python3
PIP ?= $(PYTHON) -m pip
APT_PACKAGES = flite sctk

.PHONY: install test lint typecheck unit bench

install:
	@if command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(APT_PACKAGES); \
	elif ! command -v flite >/dev/null 2>&1; then \
	  echo "note: install $(APT_PACKAGES) with your package manager (flite is needed by vbeam simulate)"; \
	fi
	$(PIP) install -q -e '.[dev]'

test: unit lint typecheck

unit:
	$(PYTHON) -m pytest -q

lint:
	$(PYTHON) -m ruff check vbcli tests benchmarks

typecheck:
	$(PYTHON) -m mypy vbcli

bench:
	$(PYTHON) benchmarks/run.py
