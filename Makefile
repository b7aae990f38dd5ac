# Detail Deform: every target sets up .venv itself (Python 3.11, pinned requirements.txt).
PYTHON ?= python3.11
VENV   ?= .venv
REQUIREMENTS ?= requirements.txt
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-$(shell cksum < $(REQUIREMENTS) | cut -d' ' -f1)

.PHONY: help venv lint test test-fast demo bench package test-blender-4.2 clean

help:
	@echo "make test      lint and run the whole test suite in background Blender (bpy module)"
	@echo "make demo      bind and pose every sample blend; pictures, sheets and blends into out/"
	@echo "make bench     side-by-side benchmark against Laplacian Deform; table and plot into out/bench/"
	@echo "make package   fetch the wheels, validate and build one extension zip per platform into dist/"
	@echo "make test-fast lint and the suite without the tests marked slow (the install test, the 640k mesh)"
	@echo "make test-blender-4.2  the suite on Blender 4.2's bpy module (in .venv-4.2)"
	@echo "make sample-blends     regenerate sample_blends/ (written by Blender 4.2's bpy, the oldest supported)"

venv: $(STAMP)

$(STAMP): $(REQUIREMENTS)
	@command -v $(PYTHON) >/dev/null 2>&1 || { \
	  echo "make: Detail Deform needs Python 3.11 (the bpy module is built for exactly 3.11)." >&2; \
	  echo "make: install it, or point PYTHON= at a python3.11 (make test PYTHON=/path/to/python3.11)." >&2; exit 2; }
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' || { \
	  echo "make: $(PYTHON) is Python $$($(PYTHON) -c 'import platform; print(platform.python_version())'), but bpy needs exactly 3.11; set PYTHON=/path/to/python3.11." >&2; exit 2; }
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r $(REQUIREMENTS)
	@rm -f $(VENV)/.installed-*; touch $@

lint: $(STAMP)
	$(PY) -m ruff check .

test: lint
	$(PY) -m pytest

demo: $(STAMP)
	$(PY) -m scripts.demo --out out/demo

bench: $(STAMP)
	$(PY) -m benchmarks.bench_vs_laplacian --out out/bench

package: $(STAMP)
	$(PY) -m scripts.package --dist dist

test-fast: lint
	$(PY) -m pytest -m "not slow"

test-blender-4.2:
	$(MAKE) test VENV=.venv-4.2 REQUIREMENTS=requirements-blender-4.2.txt

clean:
	rm -rf out dist wheels .pytest_cache

# The committed sample blends are written by Blender 4.2's bpy, the oldest supported (4.2 cannot open 5.0 files).
.PHONY: sample-blends sample-blends-here
sample-blends:
	$(MAKE) sample-blends-here VENV=.venv-4.2 REQUIREMENTS=requirements-blender-4.2.txt

sample-blends-here: $(STAMP)
	$(PY) -m scripts.make_sample_blends --out sample_blends
