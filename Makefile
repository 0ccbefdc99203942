# Every target creates the virtual environment first (idempotent), so each works on a fresh clone.
VENV ?= .venv
PY := $(VENV)/bin/python
export MUJOCO_GL ?= egl

.PHONY: setup test train baselines lint bench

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

# The main job: train the default pipeline (SAC with both cameras, CPU preset) on part1/pcb1, evaluate it
# on the 7 test cases and write report.md next to the baselines (run `make baselines` first for those).
PIPELINE ?= sac_cpu
SEED ?= 0
train: setup
	$(PY) scripts/train.py pipeline=$(PIPELINE) env.part=part1 seed=$(SEED)

# The three scripted baselines on part1/pcb1 (7 test cases, 100 trials each) and their comparison.
BASELINES_DIR ?= outputs/baselines/part1_pcb1
baselines: setup
	$(PY) scripts/evaluate.py -m policy=straight_down,random_search,spiral_search env.part=part1 \
		env.board=pcb1 eval.trials=100 hydra.sweep.dir=$(BASELINES_DIR)
	$(PY) scripts/report_baselines.py $(BASELINES_DIR)

bench: setup
	$(PY) scripts/bench_env.py --json
