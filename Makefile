# `make demo` runs the main job on built-in defaults; `make test` runs the tests.
# Both set themselves up first (scripts/setup_env.sh: libLLVM, .venv, CPU torch, the package).
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.ntdm-setup-stamp
DEMO_OUT ?= runs/demo

.PHONY: setup demo test test-kill test-all clean

$(STAMP): pyproject.toml scripts/setup_env.sh
	bash scripts/setup_env.sh
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/ntdm demo --out $(DEMO_OUT)

test: $(STAMP)
	$(PY) -m pytest -q

# SIGKILL-and-resume tests of the CLI stages (tests/test_kill_resume.py, about 2-3 minutes).
test-kill: $(STAMP)
	$(PY) -m pytest -q -m kill

test-all: $(STAMP)
	$(PY) -m pytest -q -m ""

clean:
	rm -rf $(VENV) runs .pytest_cache
