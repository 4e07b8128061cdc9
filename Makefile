# The two commands a user needs: `make demo` and `make test`. Both depend on `make setup`.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.setup-done

.PHONY: setup demo test clean-venv

setup: $(STAMP)

# The stamp depends on the files that define the install, so editing them re-runs setup;
# otherwise a second `make setup` does nothing.
$(STAMP): requirements/constraints.txt requirements/build.txt requirements/weights.txt requirements/mmcv.txt requirements/runtime.txt setup.py tools/misc/check_install.py
	@bash tools/misc/setup_env.sh "$(PYTHON)" "$(VENV)"
	@touch $(STAMP)

# one pytest worker per core, at most 4 (each holds a few GB at its peak); TEST_WORKERS=0 runs
# the suite in one process
TEST_WORKERS ?= $(shell n=$$(nproc); echo $$(( n < 4 ? n : 4 )))
test: setup
	$(PY) -m pytest tests -q -p no:cacheprovider $(if $(filter-out 0 1,$(TEST_WORKERS)),-n $(TEST_WORKERS))

demo: setup
	$(PY) tools/demo.py $(DEMO_ARGS)

clean-venv:
	rm -rf $(VENV)
