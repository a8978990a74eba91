# Two commands for a newcomer: `make demo` and `make test`.  Both create .venv on first use.
PYTHON ?= python3
VENV   ?= .venv
VPY    := $(VENV)/bin/python
STAMP  := $(VENV)/.cophy-installed
EXTRAS ?= dev
export HF_HUB_OFFLINE := 1
export TRANSFORMERS_OFFLINE := 1
export PYTHONUNBUFFERED := 1

.PHONY: setup demo test lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install -q -r constraints.txt
	$(VPY) -m pip install -q -c constraints.txt -e ".[$(EXTRAS)]"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/cophy demo --out outputs/demo

test: $(STAMP)
	$(VPY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check cophy_agent tests scripts
	$(VENV)/bin/ruff format --check cophy_agent tests scripts

clean:
	rm -rf $(VENV) outputs .pytest_cache .ruff_cache
