# linmpc: `make demo` runs the study, `make test` runs the tests; both create .venv first.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
ROBOT  ?= baxter

.PHONY: install demo test test-quick generate bench tune clean

install: $(STAMP)

# pip byte-compiles what it installs one file after another; compileall does it on every core
# (PYTHONDONTWRITEBYTECODE=1 environments would otherwise compile each module at each import).
PIP_INSTALL = $(PY) -m pip install --quiet --no-compile
COMPILE_VENV = $(PY) -m compileall -q -j 0 $(VENV)/lib

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PIP_INSTALL) -e '.[test,tune,mujoco]'
	$(COMPILE_VENV)
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/linmpc demo --out results

# Every test, a test file per core (pytest-xdist); the libraries they build are kept in
# ~/.cache/linmpc/test-cache ($$LINMPC_TEST_CACHE) and reused while their code shape fits.
# The 20 slowest tests are listed at the end.
PYTEST := $(PY) -m pytest -q -n auto --dist loadfile
test: $(STAMP)
	$(PYTEST) --durations=20

# The tests that build no C library, a test file per core: LINMPC_TEST_QUICK=1 fails one that does.
test-quick: $(STAMP)
	LINMPC_TEST_QUICK=1 $(PYTEST) -m "not builds_c and not slow" --durations=10

# results/tune_study.{md,json,png}: is CT easier to tune? Every method of baxter, baxter7 and
# nightcrawler tuned by Optuna with the same budget, the sensitivity around each best, and baxter's
# weights fitted to the paper's Table I (~20 min on 2 cores at 100 trials; TRIALS=, JOBS=)
TRIALS ?= 100
JOBS   ?= 2
tune: $(STAMP)
	$(VENV)/bin/linmpc tune-study --trials $(TRIALS) --jobs $(JOBS) --out results

# generated/$(ROBOT)/: the robot's controllers as a compiled C library (make generate ROBOT=nightcrawler
# [METHODS=ct]: some methods only; NATIVE=1: compiled for this CPU only)
generate: $(STAMP)
	$(VENV)/bin/linmpc generate $(ROBOT) $(if $(METHODS),--methods $(METHODS)) $(if $(NATIVE),--native)

# results/bench.{json,md}, results/bench_scaling.png: every method's step in generated C, from Python
# and by the peers (OSQP Python, CasADi conic, CVXPY, cvxpygen) on recorded closed-loop data; the
# report becomes docs/benchmarks.md
BENCH_STAMP := $(VENV)/.bench-installed
$(BENCH_STAMP): $(STAMP)
	$(PIP_INSTALL) -e '.[test,tune,mujoco,bench]'
	$(COMPILE_VENV)
	touch $(BENCH_STAMP)

bench: $(BENCH_STAMP)
	$(VENV)/bin/linmpc bench --out results
	cp results/bench.md docs/benchmarks.md

# results/longrun_baxter7.json: 100,000 closed-loop steps per method of baxter7's generated C
# controllers against the plant: holds, NaN, memory, slowdown (~15 min; `make test` runs 2,000 on baxter)
.PHONY: longrun
longrun: $(STAMP)
	$(VENV)/bin/linmpc generate baxter7
	$(VENV)/bin/linmpc longrun baxter7 --steps 100000 --json results/longrun_baxter7.json

clean:
	rm -rf $(VENV) results build *.egg-info
