# Two entry points for a fresh clone: `make demo` (set up + run the main job) and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.visgrasp-installed

.PHONY: demo test bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[all,dev]'
	touch $(STAMP)

demo: $(STAMP)
	mkdir -p out
	$(VENV)/bin/visgrasp run src/visgrasp/data/demo_fpv.jpg --imu src/visgrasp/data/demo_imu.json --overlay out/demo_overlay.png

test: $(STAMP)
	$(PY) -m pytest -q src tests

bench: $(STAMP)
	$(PY) benchmarks/pipeline_latency.py

clean:
	rm -rf $(VENV) out .pytest_cache
