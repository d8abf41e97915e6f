# dsreplay: `make demo` and `make test` set everything up on a machine with Python 3.11 + pip.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: demo test lint bench install clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[dev]"
	@touch $(STAMP)

# the numba kernels compiled ahead of time (a no-op when current; without a C compiler the
# kernels stay on numba's JIT path): python -m dsreplay.aot build
# and the package's bytecode written once (as pip does for a wheel; PYTHONDONTWRITEBYTECODE
# would otherwise make every run compile each module again)
install: $(STAMP)
	$(PY) -m dsreplay.aot build -q
	$(PY) -m compileall -q dsreplay

demo: install
	$(PY) -m dsreplay fit datasets/polishing.mcap --out reports/polishing

lint: install
	$(VENV)/bin/ruff check dsreplay tests benchmarks
	$(VENV)/bin/mypy

test: lint
	$(VENV)/bin/pytest -q

bench: install
	$(PY) benchmarks/run_all.py

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache
