# The TCU study. `make paper` regenerates every data set, model, figure and table; `make test` checks it.
# Both build the environment (.venv, from environment.lock) first when it is missing or older than the lock.
SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
EDITABLE := $(VENV)/.editable
# pip on this machine image lists extra local indexes that print a warning per package; hide only those lines.
QUIET  := grep -v "is ignored: it is neither a file nor a directory" || true
# Single-threaded BLAS/torch: reductions run in a fixed order, so results are byte-reproducible.
export OMP_NUM_THREADS := 1
export OPENBLAS_NUM_THREADS := 1
export MKL_NUM_THREADS := 1
export PYTHONHASHSEED := 0
# One instruction set on every x86-64 machine: numpy, OpenBLAS, torch (ATen, MKL) choose their kernels by the
# CPU, and AVX-512 kernels round differently in the last bit from AVX2 ones (measured: the committed data set,
# made on an AVX2 machine, differed from a run on an AVX-512 machine in the 16th digit of the cooler's heat
# flow). Pinned to AVX2, which every machine of this project's kind has, the study's bytes are the same on all
# (checked on an AVX-512 machine: data and NNARX as committed). MKL_ENABLE_INSTRUCTIONS caps MKL's dispatch;
# MKL_CBWR=AVX2 would not do: it switches MKL to other algorithms (a different NNARX in the last bits).
export OPENBLAS_CORETYPE := Haswell
export NPY_DISABLE_CPU_FEATURES := X86_V4 AVX512_ICL AVX512_SPR
export ATEN_CPU_CAPABILITY := avx2
export MKL_ENABLE_INSTRUCTIONS := AVX2
# Dask workers without the statistical profiler and with the blocked-loop check every second instead of every
# 20 ms: both are dashboard diagnostics that slowed a closed loop in a worker by 20-50 % (tcu_lib.study.sweep).
export DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED := False
export DASK_DISTRIBUTED__ADMIN__TICK__INTERVAL := 1s

.PHONY: help env lock paper sweep scheduler worker test test-fast typecheck mutation refs bench book lab strip hooks \
	clean dask-certs

help: ## List the targets
	@echo "TCU study: learning-based MPC of a temperature control unit"
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk 'BEGIN {FS = ":.*## "}; {printf "  make %-10s %s\n", $$1, $$2}'

env: $(STAMP) $(EDITABLE) ## Build .venv from environment.lock (only from it, hashes checked)

# The environment is rebuilt only when the lock changes; a change of pyproject.toml (tool settings, entry
# points) re-installs the project alone, in a few seconds.
$(STAMP): environment.lock
	@echo "==> building $(VENV) from environment.lock"
	@start=$$(date +%s); \
	rm -rf $(VENV); \
	$(PYTHON) -m venv $(VENV); \
	$(BIN)/pip install --quiet --require-hashes -r environment.lock 2>&1 | { $(QUIET); }; \
	touch $(STAMP); \
	echo "==> environment ready in $$(( $$(date +%s) - start )) s"

$(EDITABLE): pyproject.toml $(STAMP)
	@$(BIN)/pip install --quiet --no-deps --no-build-isolation -e . 2>&1 | { $(QUIET); }
	@touch $(EDITABLE)

lock: ## Re-resolve requirements.in into environment.lock (with hashes)
	@test -x build/lock-env/bin/uv || { $(PYTHON) -m venv build/lock-env && build/lock-env/bin/pip install --quiet uv 2>&1 | { $(QUIET); }; }
	build/lock-env/bin/uv pip compile --quiet --python-version 3.11.7 --generate-hashes \
	  $$(test -d /opt/wheels && echo --find-links /opt/wheels) requirements.in -o environment.lock
	@# pins for extras such as urllib3[socks], read from the metadata of the versions just locked: installed
	@# without dependencies into a scratch venv (.venv still holds the old lock's versions)
	rm -rf build/lock-check && $(PYTHON) -m venv build/lock-check
	build/lock-check/bin/pip install --quiet --no-deps --require-hashes -r environment.lock 2>&1 | { $(QUIET); }
	build/lock-check/bin/python tests/lock_extras.py environment.lock
	@echo "==> environment.lock updated; run 'make env'"

# `make paper VARIANT=oil ROOT=build/oil`: the study of another unit into its own folder (ROOT alone: the
# water study there). Without ROOT the committed folders are written, which only the water unit may do.
paper: env ## Run the whole study: notebooks 01.. in order into build/, outputs to data/ models/ figures/ results/
	$(BIN)/python -m tcu_lib.pipeline $(if $(ROOT),--root $(ROOT)) $(if $(VARIANT),-p variant $(VARIANT))
	$(if $(ROOT),,$(BIN)/python -m tcu_lib.perf page)

# The larger grid of notebook 07 (20 seeds per map cell, no reference grid beyond them, 5 per front point) into
# build/sweep, on the committed study's data and models; SCHEDULER=tcp://host:8786 runs it on your cluster.
sweep: env ## Notebook 07's sensitivity study on a larger grid, into build/sweep (see docs/sensitivity.md)
	$(if $(DASK_CERTS),TCU_DASK_CERTS=$(abspath $(DASK_CERTS))) $(BIN)/python -m tcu_lib.pipeline \
	  notebooks/07_sensitivity.ipynb --root build/sweep \
	  -p data_dir $(CURDIR)/data -p models_dir $(CURDIR)/models -p map_seeds 20 -p reference_seeds 0 \
	  -p front_seeds 5 \
	  $(if $(SCHEDULER),-p scheduler $(SCHEDULER))

# A cluster of your own for `make sweep SCHEDULER=...`: `make scheduler` on one machine, `make worker
# SCHEDULER=tcp://HOST:8786` on each (one single-threaded worker per core, with the exports above). Across
# machines use TLS: `make dask-certs` once, copy ca.pem, node.pem and node-key.pem of DASK_CERTS to every
# machine (ca-key.pem stays), then `make scheduler DASK_CERTS=DIR`, `make worker DASK_CERTS=DIR
# SCHEDULER=tls://HOST:8786` and `make sweep DASK_CERTS=DIR SCHEDULER=tls://HOST:8786` (docs/sensitivity.md).
# Dashboards listen on 127.0.0.1 only (reach the scheduler's through `ssh -L 8787:127.0.0.1:8787 HOST`).
DASK_CERTS_DEFAULT := build/dask-certs
DASK_TLS = $(if $(DASK_CERTS),--tls-ca-file $(DASK_CERTS)/ca.pem --tls-cert $(DASK_CERTS)/node.pem \
  --tls-key $(DASK_CERTS)/node-key.pem)
dask-certs: env ## Make the TLS certificates of a Dask cluster in DASK_CERTS (default build/dask-certs)
	$(BIN)/python -m tcu_lib.study.cluster_certs $(or $(DASK_CERTS),$(DASK_CERTS_DEFAULT))

scheduler: env ## Start a Dask scheduler for make sweep (prints its address; tls:// with DASK_CERTS=DIR)
	$(BIN)/dask scheduler --dashboard-address 127.0.0.1:8787 $(if $(DASK_CERTS),--protocol tls $(DASK_TLS))

worker: env ## Start Dask workers on this machine for the scheduler SCHEDULER=tcp://HOST:8786 (or tls://)
	@test -n "$(SCHEDULER)" || { echo "make worker: give the scheduler's address, SCHEDULER=tcp://HOST:8786"; exit 2; }
	$(BIN)/dask worker $(SCHEDULER) --nworkers $$(nproc) --nthreads 1 --no-dashboard $(DASK_TLS)

test: env typecheck ## Type-check tcu_lib, then run the tests, the doctests and every notebook in quick mode
	$(BIN)/python -m pytest -n 2 --dist loadscope --no-loadscope-reorder

# The edit loop (CONTRIBUTING.md): every test but the notebooks, the browser, the book and the slow ones
test-fast: env ## The tests without the slow, notebook, browser and book ones (about 2 minutes; see CONTRIBUTING)
	$(BIN)/python -m pytest -n 2 --dist loadscope --no-loadscope-reorder -m "not slow and not notebook and not browser"

typecheck: env ## Check tcu_lib with mypy (settings in pyproject.toml)
	$(BIN)/mypy

mutation: env ## Mutation run on the modulator, the PI and the metrics (mutmut, ~5 min; see CONTRIBUTING.md)
	rm -rf mutants && mkdir -p build
	$(BIN)/mutmut run > build/mutmut.log 2>&1 || { tail -20 build/mutmut.log; exit 1; }
	$(BIN)/mutmut export-cicd-stats > /dev/null
	@$(BIN)/python -c "import json; s = json.load(open('mutants/mutmut-cicd-stats.json')); k, n = s['killed'], s['total']; \
	  print(f'mutation score: {k} of {n} mutants killed ({100 * k / n:.1f} %), {n - k} not (listed below: mutmut show NAME)')"
	@$(BIN)/mutmut results

refs: env ## Regenerate the stored reference trajectories of tests/reference (after an intended change)
	$(BIN)/python tests/reference/make_reference.py

BENCH_SITE := build/bench-site
bench: env ## Run the speed benchmarks (tables and ratios; no assertions); do-mpc goes to build/bench-site
	@test -d $(BENCH_SITE)/do_mpc || $(BIN)/pip install --quiet --no-deps --target $(BENCH_SITE) \
	  $$($(BIN)/python -c 'import tomllib; print(*tomllib.load(open("pyproject.toml", "rb"))["project"]["optional-dependencies"]["bench"])') \
	  2>&1 | { $(QUIET); }
	@for b in benchmarks/bench_*.py; do echo "==> $$b"; $(BIN)/python $$b; done
	$(BIN)/python -m tcu_lib.perf page

book: env ## Render README, docs/ and the executed notebooks of make paper as a book into build/book/html
	$(BIN)/python -m tcu_lib.book

strip: env ## Strip outputs and execution counts from notebooks/*.ipynb (what the git filter does on commit)
	$(BIN)/nbstripout notebooks/*.ipynb

hooks: env ## Install the git filter that strips notebook outputs when they are staged (nbstripout)
	@$(BIN)/nbstripout --install --attributes .gitattributes && echo "==> git filter nbstripout installed"

PORT ?= 8888
lab: env hooks ## Start JupyterLab on 127.0.0.1:$(PORT); prints the URL with its token and where outputs go
	@token=$$($(BIN)/python -c "import secrets; print(secrets.token_hex(16))"); \
	echo "==> JupyterLab: open http://127.0.0.1:$(PORT)/lab?token=$$token"; \
	echo "    Your runs write to build/work/ (data, models, figures, results); the committed study stays as it"; \
	echo "    is (only 'make paper' writes it). Outputs are stripped from notebooks/ when you stage them."; \
	$(BIN)/jupyter lab --no-browser --ip 127.0.0.1 --port $(PORT) --IdentityProvider.token=$$token \
	  $$( [ "$$(id -u)" = 0 ] && echo --allow-root )

clean: ## Remove build products and caches (keeps .venv and the committed outputs)
	rm -rf build .pytest_cache .ruff_cache .hypothesis
	find . -name __pycache__ -type d -prune -not -path "./$(VENV)/*" -exec rm -rf {} +
