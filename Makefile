# motorsweep — every target sets itself up: `make demo` and `make test` work on a fresh clone.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# torch first, the CPU build: on Linux, PyPI's torch is the multi-GB CUDA build, so pip also looks in
# PyTorch's CPU index, whose 2.13.0+cpu wins over PyPI's 2.13.0 (as a local wheel of it does). Where that
# index cannot be reached, pip warns and retries for about 10 s, then goes on. TORCH_INDEX= skips it.
# torch's own dependencies then come from the usual index (a second install: torch itself is satisfied).
TORCH_SPEC ?= torch==2.13.0
TORCH_INDEX ?= https://download.pytorch.org/whl/cpu
PORT ?= 5000
# one server process is enough for one user, and it answers in ~10 s on 2 cores where the default 4 took 19-30 s
UI_WORKERS ?= 1
EXTRAS ?= dev,launchers,parquet
S ?= benchmarks
ARGS ?=
# SCALE=paper runs a sweep on the 100-h dataset with full training (a GPU machine); cpu is the default.
SCALE ?= cpu
SCALE_ARGS := scale=$(SCALE)
SWEEPS := benchmarks encdec loss finetune

.DEFAULT_GOAL := help
.PHONY: help install demo test test-slow test-all test-cluster cluster-stop bench bench-all gpu-check gpu-bf16 data plot ui sweep tables reproduce study lint clean

help: ## list the targets
	@grep -E '^[a-z0-9-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-13s %s\n", $$1, $$2}'

# pip shows its own progress (no --quiet); each stage prints its elapsed time.
$(VENV)/.installed: pyproject.toml
	@set -e; t0=$$(date +%s); \
	stage() { echo "== install [$$(( $$(date +%s) - t0 )) s] $$1"; }; \
	stage "1/4 virtual environment $(VENV) ($(PYTHON))"; $(PYTHON) -m venv $(VENV); \
	stage "2/4 pip itself"; $(PY) -m pip install --progress-bar on --upgrade pip; \
	stage "3/4 $(TORCH_SPEC) (the largest download)$(if $(TORCH_INDEX), from $(TORCH_INDEX) or PyPI; where that index cannot be reached pip retries for ~10 s and goes on; TORCH_INDEX= skips it)"; $(PY) -m pip install --progress-bar on --no-deps $(TORCH_SPEC) $(if $(TORCH_INDEX),--extra-index-url $(TORCH_INDEX)); \
	$(PY) -m pip install --progress-bar on $(TORCH_SPEC); \
	cuda=$$($(PY) -c 'import torch; print(torch.version.cuda or "")'); \
	stage "4/4 motorsweep and its extras [$(EXTRAS)]"; $(PY) -m pip install --progress-bar on -e ".[$(EXTRAS)]"; \
	touch $@; stage "done"; \
	test -z "$$cuda" || echo "warning: this torch is the CUDA $$cuda build (about 4 GB more in $(VENV)), as \
	PyPI serves it on Linux: right on a CUDA machine; on a CPU-only one, rm -rf $(VENV) and make install \
	again where $(TORCH_INDEX) answers, or with a folder of CPU wheels: PIP_FIND_LINKS=DIR make install"; \
	test -n "$${VIRTUAL_ENV}$(filter install,$(MAKECMDGOALS))" || echo "$(ACTIVATE_HINT)"

# said once: where the environment is made, and by `make install` itself
ACTIVATE_HINT := To use motorsweep's commands in this shell:  . $(VENV)/bin/activate   (make targets run .venv's python without it)
install: $(VENV)/.installed ## create .venv and install torch (CPU) + motorsweep with its extras
	@test -n "$$VIRTUAL_ENV" || test -z "$(filter install,$(MAKECMDGOALS))" || echo "$(ACTIVATE_HINT)"

demo: install ## the main job at the small scale: tiny dataset, a sweep of all 14 variants, tables and figures
	$(PY) -m motorsweep.data generate dataset=tiny
	$(PY) -m motorsweep.data info dataset=tiny
	$(PY) -m motorsweep.data plot dataset=tiny
	$(PY) -m motorsweep sweep=demo $(ARGS)
	$(PY) -m motorsweep.report --sweep demo

# The tests also run the diagonal RNN's CUDA kernels through Triton's interpreter on CPU: Triton (about
# 1 GB) is installed for them only, not for the demo.
$(VENV)/.installed-tests: $(VENV)/.installed
	$(PY) -m pip install --progress-bar on -e ".[$(EXTRAS),triton]"
	touch $@

# Most of the suite's time is subprocesses starting (each imports torch and MLflow: about 9 s on 2
# cores) and tiny training runs, which leave a core idle: two pytest-xdist workers ran it 1.6x faster
# on 2 cores. TEST_JOBS=0 runs it in one process (as `pytest` alone does).
TEST_JOBS ?= 2
test: $(VENV)/.installed-tests ## the default test suite (under 10 minutes on 2 cores)
	$(PY) -m pytest -q -n $(TEST_JOBS) $(ARGS)

test-slow: $(VENV)/.installed-tests ## the long tests only (marked slow)
	$(PY) -m pytest -q -m slow $(ARGS)

test-all: $(VENV)/.installed-tests ## every test, slow ones included (not the cluster ones: make test-cluster)
	$(PY) -m pytest -q -m "not cluster" $(ARGS)

$(VENV)/.installed-cluster: $(VENV)/.installed
	$(PY) -m pip install --quiet -e ".[$(EXTRAS),cluster]"
	touch $@

# As root: starts a one-node SLURM and an MLflow server on PostgreSQL (installing the Debian packages if
# missing) with their state under CLUSTER_DIR, runs sweeps on them, stops them. Skipped, saying why,
# without root or apt-get.
CLUSTER_DIR ?= /tmp/motorsweep-test-cluster
test-cluster: $(VENV)/.installed-cluster ## sweeps on a real one-node SLURM logging to an MLflow server on PostgreSQL (root)
	@start=$$(date +%s); status=0; \
	MOTORSWEEP_CLUSTER_TEST_DIR=$(CLUSTER_DIR) $(PY) -m pytest -q -m cluster tests/test_cluster.py $(ARGS) \
	  || status=$$?; echo "test-cluster: $$(( $$(date +%s) - start )) s"; exit $$status

cluster-stop: ## stop the scheduler and servers make test-cluster started (if its pytest was killed)
	-MOTORSWEEP_TRACKING_DIR=$(CLUSTER_DIR)/tracking scripts/tracking-server.sh stop
	-MOTORSWEEP_SLURM_DIR=$(CLUSTER_DIR)/slurm scripts/slurm-local.sh stop

bench: install ## one table: every model's training step vs the same run's SGEMM, 1 and 2 threads (ARGS=--quick)
	$(PY) bench/bench_models.py $(ARGS)

bench-all: install ## every bench script (simulator, data, models, tracking, report, runner, dead time)
	@for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

gpu-check: install ## on a CUDA machine: 14 models vs the CPU (outputs, gradients), windows/s at batch 512
	bash bench/gpu_check.sh $(ARGS)

gpu-bf16: install ## on a CUDA machine: the smoke sweep's test metrics under bf16 autocast vs float32
	$(PY) bench/gpu_bf16.py $(ARGS)

data: install ## generate a dataset: make data D=cpu (default tiny)
	$(PY) -m motorsweep.data generate dataset=$(or $(D),tiny) $(ARGS)

plot: install ## Figure 1 of a dataset: make plot D=tiny
	$(PY) -m motorsweep.data plot dataset=$(or $(D),tiny) $(ARGS)

# the store and artifact folder under the root, as motorsweep.paths names them
ui: install ## MLflow UI on 127.0.0.1:5000 against the store under the root (another port: PORT=5001)
	@echo "MLflow UI: starting on http://127.0.0.1:$(PORT) (it answers after about 10 s on 2 idle cores, longer under load; Ctrl-C stops it)"
	$(VENV)/bin/mlflow ui --host 127.0.0.1 --port $(PORT) --workers $(UI_WORKERS) \
	  --backend-store-uri "$$($(PY) -c 'from motorsweep import paths; print(paths.default_tracking_uri())')" \
	  --default-artifact-root "$$($(PY) -c 'from motorsweep import paths; print(paths.artifacts_dir())')"

sweep: install ## run one sweep of the study: make sweep S=benchmarks|encdec|loss|finetune|claims [SCALE=paper] [ARGS=seed=0,1,2] (the demo: make demo)
	$(PY) -m motorsweep sweep=$(S) $(SCALE_ARGS) $(ARGS)

tables: install ## rebuild the paper's tables and figures from the MLflow runs into reports/
	$(PY) -m motorsweep.report $(ARGS)

reproduce: install ## the CPU scale of every sweep of the study, then the tables (SCALE=paper for the full one)
	@set -e; start=$$(date +%s); \
	for s in $(SWEEPS); do $(MAKE) --no-print-directory sweep S=$$s SCALE=$(SCALE); done; \
	$(MAKE) --no-print-directory tables; \
	echo "reproduce ($(SCALE) scale): $$(( $$(date +%s) - start )) s"

# The claims study: on CPU its own scale (converged runs, 3 seeds, one multi-output model per arm); with
# SCALE=paper the paper's scale and protocol (one model per target) for a GPU machine.
comma := ,
STUDY_ARGS := $(if $(filter paper,$(SCALE)),scale=paper target=i_d$(comma)i_q$(comma)torque,)
study: install ## the claims sweep (3 seeds, 640 annealed steps a run), then reports/claims.md; resumable [SCALE=paper]
	@start=$$(date +%s); status=0; \
	$(PY) -m motorsweep sweep=claims $(STUDY_ARGS) $(ARGS) || status=$$?; \
	if [ $$status -eq 2 ]; then exit 2; fi; \
	$(PY) -m motorsweep.report --sweep claims || status=$$?; \
	echo "study ($(if $(filter paper,$(SCALE)),paper,study) scale): $$(( $$(date +%s) - start )) s; rerun the same command to finish what failed or was cut short"; \
	exit $$status

lint: install ## ruff over src, tests and bench
	$(VENV)/bin/ruff check src tests bench

clean: ## remove generated outputs under the repo (data, store, reports, run folders) and caches
	rm -rf data mlflow.db mlartifacts mlruns reports outputs multirun .pytest_cache .ruff_cache
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
