# tmskills: every target creates (or reuses) the virtual environment itself.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
export MUJOCO_GL ?= egl

.PHONY: setup setup-rl lint test bench rollout collect collect-quick collect-paper train train-baselines evaluate demo rl rl-quick clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# The CPU build of torch first: an open range would fetch a multi-GB CUDA build.
	$(PY) -m pip install --quiet torch==2.13.0
	# The Ray extra too: the tests of `collect --backend ray` run on a local Ray instance.
	$(PY) -m pip install --quiet -e ".[dev,ray]"
	touch $@

setup: $(VENV)/.installed

# Stable-Baselines3 (the [rl] extra): scripts/train_rl.py, and the tests that run SB3's check_env;
# franky and franky-sim (the [franka] extra): the robot back end's tests against franky-sim.
$(VENV)/.rl-installed: $(VENV)/.installed
	$(PY) -m pip install --quiet -e ".[dev,rl]"
	# franky-control has wheels for CPython 3.11 on glibc >= 2.34 only: elsewhere say so and go on
	# (tests/test_hardware.py then skips, naming the extra).
	$(PY) -m pip install --quiet -e ".[franka]" || echo "tmskills: the [franka] extra could not be installed here; the robot tests will skip"
	touch $@

setup-rl: $(VENV)/.rl-installed

# ruff (lint and format) over the code, the scripts and the tests, then mypy over tmskills/ and
# envs/ (settings and why: pyproject.toml, [tool.ruff] and [tool.mypy]);
# `ruff format tmskills envs scripts tests` applies the format. `pre-commit install` runs the same
# before each commit (.pre-commit-config.yaml).
lint: setup
	$(VENV)/bin/ruff check tmskills envs scripts tests
	$(VENV)/bin/ruff format --check tmskills envs scripts tests
	$(VENV)/bin/mypy

test: setup-rl
	$(PY) -m pytest -q

bench: setup-rl
	$(PY) scripts/bench_env.py --surface all
	$(PY) scripts/bench_env.py --vector
	$(PY) scripts/bench_env.py --per-sim-second
	$(PY) scripts/bench_first_step.py
	$(PY) scripts/bench_estimator.py
	$(PY) scripts/bench_collect.py --backend ray
	$(PY) scripts/franka_timing.py

collect: setup
	$(VENV)/bin/tmskills collect --resume

collect-quick: setup
	$(VENV)/bin/tmskills collect --quick --resume

# The paper's protocol: the curved panel and the boxes only (data/paper), for the paper's rows.
collect-paper: setup
	$(VENV)/bin/tmskills collect --preset paper --resume

# --overwrite: `make train` again retrains (tmskills train alone refuses an existing run).
train: setup
	$(VENV)/bin/tmskills train --data data/default --model tcn --out runs/tcn --overwrite

# The paper's recipe on the paper's data (preset), the default recipe on the paper's data, the
# LSTM/GRU baselines and our friction-aware variant, for `make evaluate`'s extra rows.
train-baselines: setup collect-paper
	$(VENV)/bin/tmskills train --data data/paper --preset paper --out runs/tcn_paper --overwrite
	# The ablation's first row: the paper's recipe on half the training skills.
	$(VENV)/bin/tmskills train --data data/paper --preset paper --train-fraction 0.5 --out runs/tcn_paper_half --overwrite
	# The default recipe on the paper's data (30 epochs, the previous default): what the procedural
	# surfaces change; at 64 filters, the ablation's row before the width change.
	$(VENV)/bin/tmskills train --data data/paper --model tcn --epochs 30 --patience 30 --out runs/tcn_curved --overwrite
	$(VENV)/bin/tmskills train --data data/paper --model tcn --filters 64 --epochs 30 --patience 30 --out runs/tcn_f64 --overwrite
	# The recurrent baselines keep the paper's hidden size 64 (the default TCN has 48 filters).
	$(VENV)/bin/tmskills train --data data/default --model lstm --filters 64 --out runs/lstm --overwrite
	$(VENV)/bin/tmskills train --data data/default --model gru --filters 64 --out runs/gru --overwrite
	# Trained on all three frictions (the other two repeat half the curved panel's skills: 1.43x
	# the windows per epoch): 9 epochs, the optimiser steps it had over the paper's data.
	$(VENV)/bin/tmskills train --data data/default --model tcn --friction-input --epochs 9 --patience 9 --out runs/tcn_mu --overwrite

# Baselines and the friction-input model join the tables when `make train-baselines` made them.
BASELINES := $(patsubst %/model.pt,%,$(wildcard runs/tcn_paper/model.pt runs/tcn_paper_half/model.pt runs/tcn_f64/model.pt runs/tcn_curved/model.pt runs/lstm/model.pt runs/gru/model.pt))
FRICTION_MODEL := $(patsubst %/model.pt,%,$(wildcard runs/tcn_mu/model.pt))
evaluate: setup
	$(VENV)/bin/tmskills evaluate --model runs/tcn --data data/default --finetune 10 \
	  $(if $(BASELINES),--baselines $(BASELINES)) $(if $(FRICTION_MODEL),--friction-model $(FRICTION_MODEL))

# The whole method on a small scale: collect, train, evaluate, safety, pictures.
demo: setup
	$(VENV)/bin/tmskills demo --out runs/demo

# PPO on both tasks, 3 seeds, against the random, zero and scripted baselines (and the TCN
# schedule when `make train` has written runs/tcn): tables, curves and models in runs/rl/.
# 42 min on 2 cores before --randomise (measured);
# RL_ARGS="--update-readme" also writes the tables into docs/rl.md.
TCN_RUN := $(patsubst %/model.pt,%,$(wildcard runs/tcn/model.pt))
rl: setup-rl
	$(PY) scripts/train_rl.py $(if $(TCN_RUN),--estimator $(TCN_RUN)) --randomise --out runs/rl $(RL_ARGS)

# A smoke run in a few minutes: one seed, 4k steps per task, 4 evaluation episodes.
rl-quick: setup-rl
	$(PY) scripts/train_rl.py --quick $(if $(TCN_RUN),--estimator $(TCN_RUN)) --out runs/rl_quick $(RL_ARGS)

rollout: setup
	$(VENV)/bin/tmskills rollout --surface planar --friction 0.4 --force 5 --tank-energy 200 --json

.PHONY: safety
# The safety experiments on the model `make train` wrote: calibrate its margin on the val split
# (stored in runs/tcn/model.pt), then tracking, contact loss, ordinary wipes, coverage, the
# contact watch under noise and latency (JSON on stdout and in runs/tcn/safety/results.json).
safety: setup
	$(VENV)/bin/tmskills calibrate --model runs/tcn --data data/default
	$(VENV)/bin/tmskills safety --model runs/tcn --data data/default --json

.PHONY: reproduce
# Every published figure from scratch, in dependency order: collect, train, the baselines' runs,
# evaluate, calibrate, safety, area scenarios, RL, the control-loop benchmark, pictures and the
# docs' generated tables; a stage whose inputs are unchanged is skipped, an interrupted run
# resumes where it stopped (docs/reproducibility.md). REPRODUCE_ARGS: --list, --dry-run,
# --skip STAGE..., --only STAGE..., --until STAGE, --adopt STAGE...
reproduce: setup-rl
	$(VENV)/bin/tmskills reproduce $(REPRODUCE_ARGS)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
