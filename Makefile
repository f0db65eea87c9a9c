# Two commands do everything on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: install demo test bench clean-venv

install: $(STAMP)

$(STAMP): pyproject.toml tools/check_system.sh
	@bash tools/check_system.sh
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet --progress-bar off -e ".[test]"
	@touch $(STAMP)

demo: install
	$(VENV)/bin/locnet-slam demo --out demo_output

test: install
	$(PY) -m pytest -q

bench: install
	$(VENV)/bin/locnet-slam bench

clean-venv:
	rm -rf $(VENV)
