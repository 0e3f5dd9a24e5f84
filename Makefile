# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
# Each creates .venv (pinned by constraints.txt, CPU torch) when it is missing.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench reliability soak clean

$(STAMP): pyproject.toml constraints.txt
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# The CPU build of torch first: from PyPI, torch on Linux is the multi-GB CUDA build. The
	# pin alone is the fallback where the CPU index is unreachable but a local CPU wheel is
	# configured (pip's find-links), as on our CI machines.
	$(BIN)/python -m pip install -q --retries 1 torch==2.13.0 \
		--index-url https://download.pytorch.org/whl/cpu \
		|| $(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[test]'
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/cathlab demo --tuner drl --policy policies/paper-drl.pt --duration 40 --record recordings/demo.rrd

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports

# The fault-injection suite, writing RELIABILITY.md from its figures.
reliability: $(STAMP)
	CATHLAB_RELIABILITY_REPORT=$(CURDIR)/RELIABILITY.md $(BIN)/python -m pytest -q -s \
		tests/test_faults.py tests/test_faults_hosts.py tests/test_broken_slaves.py
	@echo "wrote RELIABILITY.md"

# The soak (tests/soak.py): every process on namespace hosts for MINUTES minutes, with tuner
# restarts and link flaps; its figures go to docs/soak.json, which `make reliability` puts into
# RELIABILITY.md. Needs root (network namespaces). A 2-minute version runs in `make test`.
MINUTES ?= 30
soak: $(STAMP)
	$(BIN)/python tests/soak.py --minutes $(MINUTES) --out results/soak --json docs/soak.json

bench: $(STAMP)
	$(BIN)/python bench/lockstep.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
