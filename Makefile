# Two commands do everything on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: install demo test lint bench clean-venv

# PyTorch's Linux wheel brings ~4 GB of CUDA libraries. pip keeps every wheel it downloaded until its
# command ends, so torch goes in first, on its own: the install's peak disk use drops by the size of
# torch's downloads. --no-cache-dir: no second copy of them in ~/.cache/pip.
TORCH_REQUIREMENT := $(shell sed -n 's/^ *"\(torch[<>=~! ][^"]*\)",/\1/p' pyproject.toml)
ifeq ($(TORCH_REQUIREMENT),)
$(error pyproject.toml lists no torch requirement for the Makefile to install first)
endif

install: $(STAMP)

$(STAMP): pyproject.toml tools/check_system.sh
	@bash tools/check_system.sh
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --no-cache-dir --upgrade pip
	$(PY) -m pip install --quiet --no-cache-dir --progress-bar off "$(TORCH_REQUIREMENT)"
	$(PY) -m pip install --quiet --no-cache-dir --progress-bar off -e ".[test]"
	@touch $(STAMP)

demo: install
	$(VENV)/bin/locnet-slam demo --out demo_output

test: install
	$(PY) -m pytest -q

lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

# The peers (KISS-SLAM, MapClosures) and faiss are only for the side-by-side and index-scaling rows.
bench: install
	$(PY) -m pip install --quiet --no-cache-dir --progress-bar off -e ".[peers,faiss]"
	$(VENV)/bin/locnet-slam bench

clean-venv:
	rm -rf $(VENV)
