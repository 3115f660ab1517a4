# The two commands a user needs: `make test` and `make demo`. Both set up .venv on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: test test-suite test-kernels demo bench install clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

# Reinstall only when pyproject.toml changes (the stamp is newer otherwise).
$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e ".[test]"
	touch $(STAMP)

install: $(STAMP)

# The whole suite on this CPU's own kernels, then the numeric packages again on ATen's baseline and AVX2 kernels:
# their float comparisons (tests/_tolerance.py) must hold whichever kernels a user's CPU selects. Each capability
# gets its own inductor cache (one compiled under another vector ISA does not build).
NUMERIC_TESTS := tests/adapters tests/models tests/diffusion tests/metrics
CPU_CAPABILITIES := default avx2

KERNEL_RUNS := $(CPU_CAPABILITIES:%=test-kernels-%)
INDUCTOR_CACHE = $${TMPDIR:-/tmp}/torchinductor_$$(id -un)_$(1)
.PHONY: $(KERNEL_RUNS)

test: test-suite test-kernels

test-suite: $(STAMP)
	TORCHINDUCTOR_CACHE_DIR=$(call INDUCTOR_CACHE,$${ATEN_CPU_CAPABILITY:-native}) $(PY) -m pytest -q

test-kernels: $(KERNEL_RUNS)

$(KERNEL_RUNS): test-kernels-%: $(STAMP)
	ATEN_CPU_CAPABILITY=$* TORCHINDUCTOR_CACHE_DIR=$(call INDUCTOR_CACHE,$*) $(PY) -m pytest -q $(NUMERIC_TESTS)

# Offline demo: synthetic data, a small model trained 1200 steps on the CPU (about 6 min on a quiet 2-core machine,
# far longer on shared cores: docs/quickstart.md#how-long-it-takes), metrics and previews in outputs/demo.
demo: $(STAMP)
	$(PY) -m mamihoi.lightning.demo --output outputs/demo

# Benchmarks (not tests, not run by CI), every one, the sampler benchmark on a model it trains (under 30 min on
# 2 cores): a new benchmarks/results/<UTC time>-<rev>/ folder per run, rendered into docs/benchmarks.md.
bench: $(STAMP)
	$(PY) benchmarks/run_all.py

# The ablation study (4 variants x 3 seeds, about an hour on 2 cores; resumable: a rerun skips finished runs) into
# benchmarks/results/study-ablation/, rendered into docs/benchmarks-ablation.md.
.PHONY: study
study: $(STAMP)
	$(PY) benchmarks/study_ablation.py --docs docs/benchmarks-ablation.md

# Documentation site (mkdocs-material + mkdocstrings) into site/; the same build runs in tests/test_docs.py.
.PHONY: docs
docs: $(STAMP)
	$(VENV)/bin/mkdocs build --strict --site-dir site

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
