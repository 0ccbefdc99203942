# Every target creates the virtual environment first (idempotent), so each works on a fresh clone.
VENV ?= .venv
PY := $(VENV)/bin/python
export MUJOCO_GL ?= egl

.PHONY: setup test train lint bench

$(VENV)/.installed: setup.cfg pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --upgrade pip setuptools wheel
	$(PY) -m pip install -e '.[dev]'
	touch $@

setup: $(VENV)/.installed

test: setup
	$(PY) -m pytest -q

lint: setup
	$(PY) -m ruff check .

# The main job: for now the baseline evaluation on part1/pcb1 (7 test cases, 100 trials each).
train: setup
	$(PY) scripts/evaluate.py policy=straight_down,random_search,spiral_search -m

bench: setup
	$(PY) scripts/bench_env.py --json
