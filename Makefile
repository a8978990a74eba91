# Two commands for a newcomer: `make demo` and `make test`.  Both create .venv on first use.
PYTHON ?= python3
VENV   ?= .venv
VPY    := $(VENV)/bin/python
STAMP  := $(VENV)/.cophy-installed
EXTRAS ?= dev
export HF_HUB_OFFLINE := 1
export TRANSFORMERS_OFFLINE := 1
export PYTHONUNBUFFERED := 1
# pytest-xdist workers for `make test` and `make test-navsim` (each test file stays on one worker, so its module
# fixtures are built once); PYTEST_WORKERS=1 runs the tests in one process, PYTEST_WORKERS=auto one per core
PYTEST_WORKERS ?= 2
PYTEST_PAR     := $(if $(filter-out 0 1,$(PYTEST_WORKERS)),-n $(PYTEST_WORKERS) --dist loadfile)

# `make test-navsim`: the NAVSIM tests against the real NAVSIM, main and then v1.1, in the environment NAVSIM_ENV
# built by scripts/setup_navsim_env.sh from ../shared/third_party (COPHY_THIRD_PARTY overrides it); the two
# versions need the same packages, so the script switches NAVSIM in place for the second one.  test_two_stage.py needs
# no NAVSIM, but its export checks need geopandas, which the NAVSIM environment has and .venv does not.
NAVSIM_VARIANTS ?= main v1.1
NAVSIM_ENV      ?= .navsim/env
NAVSIM_TESTS    := tests/test_navsim_path.py tests/test_navsim_scripts.py tests/test_navsim_integration.py \
                   tests/test_navsim_api.py tests/test_navsim_human.py tests/test_two_stage.py
# the official-score guard (CoPhy above constant velocity after NAVSIM's run_training.py): NAVSIM main only
NAVSIM_GUARD    := tests/test_navsim_official.py

.PHONY: setup demo test test-navsim lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install -q -r constraints.txt
	$(VPY) -m pip install -q -c constraints.txt -e ".[$(EXTRAS)]"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/cophy demo --out outputs/demo

test: $(STAMP)
	$(VPY) -m pytest -q $(PYTEST_PAR)

test-navsim:
	@set -e; for v in $(NAVSIM_VARIANTS); do \
	    PYTHON=$(PYTHON) bash scripts/setup_navsim_env.sh $$v $(NAVSIM_ENV) .navsim/src/$$v; \
	    echo "== NAVSIM $$v: $(NAVSIM_TESTS)"; \
	    extra=""; [ "$$v" = main ] && extra="$(NAVSIM_GUARD)"; \
	    $(NAVSIM_ENV)/bin/python -m pytest -q $(PYTEST_PAR) --junitxml=.navsim/junit-$$v.xml $(NAVSIM_TESTS) $$extra; \
	    $(NAVSIM_ENV)/bin/python scripts/check_junit.py .navsim/junit-$$v.xml --label navsim-$$v; \
	done

lint: $(STAMP)
	$(VENV)/bin/ruff check cophy_agent tests scripts
	$(VENV)/bin/ruff format --check cophy_agent tests scripts

clean:
	rm -rf $(VENV) .navsim outputs .pytest_cache .ruff_cache
