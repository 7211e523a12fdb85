# Two entry points for a fresh clone: `make demo` (set up + run the main job) and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.visgrasp-installed

# what ruff lints and formats (mypy's files are in pyproject.toml: src/visgrasp)
LINT_PATHS := src tests benchmarks scripts

.PHONY: demo test lint fmt bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[all,dev]'
	touch $(STAMP)

demo: $(STAMP)
	mkdir -p out
	$(VENV)/bin/visgrasp run src/visgrasp/data/demo_fpv.jpg --imu src/visgrasp/data/demo_imu.json --overlay out/demo_overlay.png

# the same checks CI runs: lint (ruff, format, mypy) first, then the suite
test: lint
	$(PY) -m pytest -q src tests

lint: $(STAMP)
	$(PY) -m ruff check $(LINT_PATHS)
	$(PY) -m ruff format --check $(LINT_PATHS)
	$(PY) -m mypy

# rewrite: the formatter, then ruff's safe fixes (import order, ...); review the diff
fmt: $(STAMP)
	$(PY) -m ruff format $(LINT_PATHS)
	$(PY) -m ruff check --fix --exit-zero $(LINT_PATHS)

bench: $(STAMP)
	$(PY) benchmarks/pipeline_latency.py

clean:
	rm -rf $(VENV) out .pytest_cache
