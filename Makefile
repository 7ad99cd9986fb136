# `make demo` runs the main job on built-in defaults; `make test` runs the tests; `make docs` builds
# the documentation site. All set themselves up first (scripts/setup_env.sh: libLLVM, .venv, torch,
# the package), with the exact versions of constraints.txt (pip reads PIP_CONSTRAINT).
# NTDM_TORCH=cpu (default) installs the CPU build of torch; NTDM_TORCH=cuda a CUDA build from
# TORCH_INDEX (see scripts/setup_env.sh), for a machine with an NVIDIA GPU: make setup NTDM_TORCH=cuda
VENV := .venv
PY := $(VENV)/bin/python
NTDM_TORCH ?= cpu
export NTDM_TORCH
ifdef TORCH_INDEX
export TORCH_INDEX
endif
STAMP := $(VENV)/.ntdm-setup-$(NTDM_TORCH)
DOCS_STAMP := $(VENV)/.ntdm-docs
DEMO_OUT ?= runs/demo
CONSTRAINTS := $(CURDIR)/constraints.txt

.PHONY: setup demo test test-kill test-all docs check-wheel clean

$(STAMP): pyproject.toml scripts/setup_env.sh constraints.txt
	PIP_CONSTRAINT=$(CONSTRAINTS) bash scripts/setup_env.sh
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/ntdm demo --out $(DEMO_OUT)

# ruff (rule set in pyproject.toml) first: a lint error fails the test run in seconds. The tests
# run on TEST_WORKERS pytest-xdist workers (default 2, one per core here; each gets one torch and
# one Dr.Jit thread, tests/conftest.py), a test file per worker at a time so that a module's
# fixtures are built once; TEST_WORKERS=0 runs them in this process.
TEST_WORKERS ?= 2
test: $(STAMP)
	$(VENV)/bin/ruff check ntdm tests scripts examples
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile

# SIGKILL-and-resume tests of the CLI stages (tests/test_kill_resume.py, about 2-3 minutes).
test-kill: $(STAMP)
	$(PY) -m pytest -q -m kill

test-all: $(STAMP)
	$(PY) -m pytest -q -m ""

# The documentation site (Sphinx, docs/conf.py) into docs/_build/html; warnings are errors. The doc
# tools are the package's `docs` extra, installed into .venv on first use. -E reads every page afresh:
# autodoc does not notice a changed docstring otherwise.
$(DOCS_STAMP): $(STAMP)
	PIP_CONSTRAINT=$(CONSTRAINTS) $(PY) -m pip install -q --disable-pip-version-check -e '.[docs]'
	touch $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	$(VENV)/bin/sphinx-build -E -W --keep-going -q -b html docs docs/_build/html

# Build the wheel, install it into a fresh venv beside an installed torch, run the README's example.
check-wheel: $(STAMP)
	bash scripts/check_wheel.sh

clean:
	rm -rf $(VENV) runs .pytest_cache docs/_build docs/reference/_generated
