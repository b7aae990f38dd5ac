# Detail Deform: every target sets up .venv itself (Python 3.11, pinned requirements.txt).
# PYTHON_VERSION is the one Python the bpy module of REQUIREMENTS is built for; PYTHON the interpreter
# that makes the venv: by default python<version> from PATH, or else pyenv's newest <version>.x.
PYTHON_VERSION ?= 3.11
PYTHON ?= $(call find_python,$(PYTHON_VERSION))
VENV   ?= .venv
REQUIREMENTS ?= requirements.txt
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-$(shell cksum < $(REQUIREMENTS) | cut -d' ' -f1)

# $(call find_python,3.13): the path of a working python3.13 (a pyenv shim alone fails when the pyenv
# version in force is another one), or plain python3.13 when none is found (the check below says so).
find_python = $(or $(shell { python$(1) -c 'import sys; print(sys.executable)' || \
  PYENV_VERSION=$$(pyenv versions --bare 2>/dev/null | grep -x '$(subst .,\.,$(1))\.[0-9]*' | sort -t. -k3 -n | tail -1) \
  python$(1) -c 'import sys; print(sys.executable)'; } 2>/dev/null),python$(1))

.PHONY: help venv lint test test-core test-fast demo bench package test-blender-4.2 test-blender-5.3 clean

help:
	@echo "make test      lint and run the whole test suite in background Blender (bpy module)"
	@echo "make test-core the bpy-free tests alone (tests/core: the core, the command line, the files), in about 90 s"
	@echo "make demo      bind and pose every sample blend; pictures, sheets and blends into out/"
	@echo "make bench     against Laplacian Deform (and libigl ARAP on real meshes): quality, then speed, into out/bench/; then docs/benchmarks.md"
	@echo "make package   fetch the wheels, validate and build one extension zip per Blender range and platform into dist/"
	@echo "make test-fast lint and the suite without the tests marked slow (the install test, the 640k mesh)"
	@echo "make test-blender-4.2  the suite on Blender 4.2's bpy module (in .venv-4.2)"
	@echo "make test-blender-5.3  the suite on Blender 5.3's bpy module (in .venv-5.3, Python 3.13)"
	@echo "make sample-blends     regenerate sample_blends/ (written by Blender 4.2's bpy, the oldest supported)"

venv: $(STAMP)

$(STAMP): $(REQUIREMENTS)
	@command -v $(PYTHON) >/dev/null 2>&1 || { \
	  echo "make: $(REQUIREMENTS) needs Python $(PYTHON_VERSION) (its bpy module is built for exactly $(PYTHON_VERSION))." >&2; \
	  echo "make: install it, or point PYTHON= at a python$(PYTHON_VERSION) (PYTHON=/path/to/python$(PYTHON_VERSION))." >&2; exit 2; }
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info[:2] != tuple(map(int, "$(PYTHON_VERSION)".split("."))))' || { \
	  echo "make: $(PYTHON) is Python $$($(PYTHON) -c 'import platform; print(platform.python_version())'), but bpy needs exactly $(PYTHON_VERSION); set PYTHON=/path/to/python$(PYTHON_VERSION)." >&2; exit 2; }
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r $(REQUIREMENTS)
	@rm -f $(VENV)/.installed-*; touch $@

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

test: lint
	$(PY) -m pytest

# tests/core imports no bpy, not even in a conftest: it passes in a venv without the bpy module.
test-core: $(STAMP)
	$(PY) -m pytest tests/core

demo: $(STAMP)
	$(PY) -m scripts.demo --out out/demo

bench: $(STAMP)
	$(PY) -m benchmarks.bench_quality --out out/bench
	$(PY) -m benchmarks.bench_real --out out/bench
	$(PY) -m benchmarks.bench_live --out out/bench
	$(PY) -m benchmarks.bench_rigid --out out/bench
	$(PY) -m benchmarks.bench_vs_laplacian --out out/bench
	$(PY) -m benchmarks.page --bench out/bench --page docs/benchmarks.md --images docs/images

package: $(STAMP)
	$(PY) -m scripts.package --dist dist

test-fast: lint
	$(PY) -m pytest -m "not slow"

test-blender-4.2:
	$(MAKE) test VENV=.venv-4.2 REQUIREMENTS=requirements-blender-4.2.txt PYTHON_VERSION=3.11

test-blender-5.3:
	$(MAKE) test VENV=.venv-5.3 REQUIREMENTS=requirements-blender-5.3.txt PYTHON_VERSION=3.13

clean:
	rm -rf out dist wheels .pytest_cache

# The committed sample blends are written by Blender 4.2's bpy, the oldest supported (4.2 cannot open 5.0 files).
.PHONY: sample-blends sample-blends-here
sample-blends:
	$(MAKE) sample-blends-here VENV=.venv-4.2 REQUIREMENTS=requirements-blender-4.2.txt

sample-blends-here: $(STAMP)
	$(PY) -m scripts.make_sample_blends --out sample_blends
